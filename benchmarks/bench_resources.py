"""Peak memory and wall time of each command against electroloc.resources' estimates.

Each case runs ``electroloc`` in a fresh process (under an 8 GB address-space
limit, so a wrong estimate cannot take the machine down) on a variant of
``scenarios/perpendicular.yaml``, at a tiny size and at the size of the case;
the growth of the peak RSS between the two is compared with the estimate's
growth (``Plan.peak``), and the wall time with ``Plan.seconds``. The target:
every memory estimate between 1x and 3x the measured growth (an upper
estimate, not a wild one), judged where the growth is at least 50 MiB (at
``--quick`` sizes most cases grow less, and are only printed). Exit status 1
if one misses it.

Run from the repository root: ``python benchmarks/bench_resources.py [--quick]``.
"""

from __future__ import annotations

import argparse
import copy
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
BASE = yaml.safe_load((ROOT / "scenarios" / "perpendicular.yaml").read_text())
LIMIT = 8_000_000_000


def scenario(folder: Path, name: str, **changes) -> Path:
    data = copy.deepcopy(BASE)
    data.pop("paper_reference", None)
    data.update(changes)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


PEAK_CODE = """
import atexit, sys
def _peak(path=sys.argv.pop(1)):
    with open('/proc/self/status') as fh:
        kb = next(int(line.split()[1]) for line in fh if line.startswith('VmHWM:'))
    with open(path, 'w') as out:
        out.write(str(kb * 1024))
atexit.register(_peak)
from electroloc.cli import main
sys.argv[0] = 'electroloc'
main()
"""


def measure(args: list[str]) -> tuple[int, float, int]:
    """Peak RSS (VmHWM, bytes), wall time (s) and exit status of ``electroloc ARGS`` in a fresh process."""
    def limit():
        resource.setrlimit(resource.RLIMIT_AS, (LIMIT, LIMIT))

    with tempfile.NamedTemporaryFile("r", suffix=".peak") as record:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", PEAK_CODE, record.name, *args], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, preexec_fn=limit)
        seconds = time.perf_counter() - t0
        text = Path(record.name).read_text().strip()
    return (int(text) if text else 0), seconds, proc.returncode


def plan_for(command: str, paths: list[Path], options: dict):
    from electroloc import resources
    from electroloc.scenario import load_scenario

    scs = [load_scenario(p) for p in paths]
    if command == "simulate":
        return resources.estimate_simulate(scs)
    if command == "observe" and "runs" in options:
        return resources.estimate_montecarlo(scs, options["runs"], None, options.get("keep", False))
    if command == "observe":
        return resources.estimate_observe(scs)
    return resources.estimate_observability(scs, options.get("order"))


def args_for(command: str, paths: list[Path], out: Path, options: dict) -> list[str]:
    args = [command, *map(str, paths), "--out", str(out), "--force"]
    if "runs" in options:
        args += ["--runs", str(options["runs"])] + (["--keep-runs"] if options.get("keep") else [])
    if "order" in options:
        args += ["--order", str(options["order"])]
    return args


#: The smallest growth of the peak RSS that a case is judged on (bytes).
JUDGED = 50 * 2**20


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller sizes (about 2 min in all)")
    ns = parser.parse_args()
    q = 10 if ns.quick else 1
    two = [BASE["observers"][0]]
    four_inits = copy.deepcopy(BASE["observers"][1])
    four_inits["initial_estimates"] = [[2.5, 0.0], [2.5, 0.1], [2.6, 0.0], [2.4, -0.1]]
    one_batch = copy.deepcopy(BASE["observers"][1])
    one_batch["initial_estimates"] = [[2.5, 0.0]]
    cases = [
        ("simulate, both sensors", "simulate", dict(dt=3.4e-6 * q), {}),
        ("simulate, two-spheres", "simulate", dict(dt=3.4e-6 * q, observers=two, noise={"I": 1e-8}), {}),
        ("observe, 1 observer x 4 inits", "observe", dict(dt=1e-5 * q, observers=[four_inits]), {}),
        ("observe, 2 observers x 2 inits", "observe", dict(dt=1e-5 * q), {}),
        ("observe --runs 8000, 1 batch", "observe", dict(dt=1e-3, observers=[one_batch]), {"runs": 8000 // q}),
        ("observe --runs 300 --keep-runs, 4 batches", "observe", dict(dt=1e-3), {"runs": 300 // q, "keep": True}),
        ("observability, window 0.1 s", "observability", dict(dt=1e-4 * q, observability={"window": 0.1}), {}),
        ("observability, window 1 s (3 windows)", "observability", dict(dt=1e-4 * q), {}),
    ]
    failures = 0
    print(f"{'case':45s} {'growth':>9s} {'estimate':>9s} {'ratio':>6s} {'time':>7s} {'est. time':>9s}")
    with tempfile.TemporaryDirectory() as scratch:
        folder = Path(scratch)
        for label, command, changes, options in cases:
            tiny_changes = {**changes, "dt": 0.01}
            if command == "observability":
                tiny_changes["observability"] = {"window": 1.0}
            tiny = scenario(folder, "tiny", **tiny_changes)
            big = scenario(folder, "big", **changes)
            small_options = {**options, "runs": 2} if "runs" in options else options
            rss0, _, rc0 = measure(args_for(command, [tiny], folder / "out0", small_options))
            rss1, seconds, rc1 = measure(args_for(command, [big], folder / "out1", options))
            from electroloc import resources

            estimate = plan_for(command, [big], options).peak - resources.BASE_BYTES
            est_seconds = plan_for(command, [big], options).seconds
            growth = rss1 - rss0
            ratio = estimate / growth if growth > 0 else float("inf")
            # Below JUDGED bytes of growth, the interpreter's and allocator's own noise is the same size as the
            # work (the --quick sizes): such a case is printed, not judged.
            judged = growth >= JUDGED
            ok = rc0 == rc1 == 0 and (not judged or 1.0 <= ratio <= 3.0)
            failures += not ok
            verdict = "" if ok else "  MISSED" + (f" (exit {rc0}, {rc1})" if rc0 or rc1 else "")
            print(f"{label:45s} {growth / 2**20:8.0f}M {estimate / 2**20:8.0f}M {ratio:6.2f} {seconds:6.1f}s "
                  f"{est_seconds:8.1f}s{verdict}{'' if judged else '  (growth too small to judge)'}", flush=True)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
