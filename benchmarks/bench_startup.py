"""Start-up time of the command line: ``electroloc --help`` and ``electroloc sensors``.

Each command runs as a fresh subprocess, the way a user runs it, several
times; the script prints the median, the fastest and the slowest wall-clock
time, and which heavy libraries the command imported (they should be none:
sympy, matplotlib, pandas and scipy are imported lazily). Target: median
under 1 s for both (issue #2).

Run from the repository, with electroloc installed::

    python benchmarks/bench_startup.py [--runs 9]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

TARGET_S = 1.0
HEAVY = ("sympy", "matplotlib", "pandas", "scipy")


def electroloc_command() -> list[str]:
    """The installed console script beside this interpreter, else ``python -m electroloc.cli``."""
    beside = Path(sys.executable).with_name("electroloc")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("electroloc")
    return [found] if found else [sys.executable, "-m", "electroloc.cli"]


def time_command(argv: list[str], runs: int) -> list[float]:
    """Wall-clock seconds of ``runs`` subprocess runs of ``argv`` (after one warm-up for the disk cache)."""
    subprocess.run(argv, check=True, capture_output=True)
    times = []
    for _ in range(runs):
        start = time.perf_counter()
        subprocess.run(argv, check=True, capture_output=True)
        times.append(time.perf_counter() - start)
    return times


def heavy_imports(args: list[str]) -> list[str]:
    """Which of the heavy libraries running the command ``args`` in-process imports."""
    code = (
        "import sys\n"
        "from electroloc.cli import main\n"
        f"try:\n    main({args!r}, standalone_mode=False)\nexcept SystemExit:\n    pass\n"
        f"print(','.join(m for m in {HEAVY!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    last = out.strip().splitlines()[-1] if out.strip() else ""
    return [m for m in last.split(",") if m in HEAVY]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=9, help="timed runs per command (default 9)")
    opts = parser.parse_args()
    base = electroloc_command()
    print(f"command: {' '.join(base)}; {opts.runs} runs each; target median < {TARGET_S:g} s")
    failed = False
    for args in (["--help"], ["sensors"]):
        times = time_command(base + args, opts.runs)
        median = statistics.median(times)
        heavy = heavy_imports(args)
        verdict = "ok" if median < TARGET_S else "MISSED"
        failed |= median >= TARGET_S
        print(
            f"electroloc {' '.join(args):8s}  median {median:.3f} s  (min {min(times):.3f}, max {max(times):.3f})  "
            f"heavy imports: {', '.join(heavy) or 'none'}  [{verdict}]"
        )
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
