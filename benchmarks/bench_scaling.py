"""Scaling of a Monte Carlo study in the number of runs: ``observe --runs N``, N up to 10^5.

Runs ``electroloc observe scenarios/diagonal.yaml --runs N --no-figures``
(2 observers x 2 initial estimates, 1,401 samples, ``--keep-runs`` off) as a
fresh subprocess for each N and reads its resource usage from ``wait4``:
wall time, CPU time (user + system) and peak resident memory. The fixed
cost (the median of three ``--runs 1``) is subtracted to give the time per
run, in wall time and in CPU time; the study scales linearly when that
time does not grow with N. The verdict is on the CPU time per run, which
other jobs on a shared machine do not stretch as they stretch the wall
time (CPU / wall below 1: the process waited for a core; above 1: more than
one thread at work). Also printed: the runs per second and electroloc's own
memory estimate (the peak of :func:`electroloc.resources.estimate_montecarlo`) against the
measured peak.

``--busy`` keeps the other core of a 2-core machine busy with a spinning
process for the whole measurement, as other users of a shared machine do:
that is where a multi-threaded BLAS call in the per-sample sums used to
wait for a thread on the busy core (``OPENBLAS_NUM_THREADS=1`` restored
linear scaling). ``--blas-threads K`` sets ``OPENBLAS_NUM_THREADS``,
``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` for the children; by default
they are unset and the console script runs BLAS on one thread
(:func:`electroloc.cli.run`), so ``--blas-threads 2 --busy`` is the test that
the per-sample sums scale linearly without that limit too.

Run from the repository, with electroloc installed (about 6 minutes for the
default sizes on a 2-core machine, 7 GB of memory at N = 10^5)::

    python benchmarks/bench_scaling.py [--sizes 1000 10000 50000 100000] [--busy] [--blas-threads K]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "diagonal.yaml"
#: Largest accepted growth of the time per run from the smallest N to the largest.
LINEAR_TOLERANCE = 1.25


def electroloc_command() -> list[str]:
    beside = Path(sys.executable).with_name("electroloc")
    if beside.exists():
        return [str(beside)]
    found = shutil.which("electroloc")
    return [found] if found else [sys.executable, "-m", "electroloc.cli"]


def measure(argv: list[str], env: dict) -> dict:
    """Wall s, CPU s and peak RSS (bytes) of one run of ``argv`` (from ``wait4``)."""
    start = time.perf_counter()
    proc = subprocess.Popen(argv, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    proc.returncode = os.waitstatus_to_exitcode(status)
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed ({proc.returncode}):\n{err}")
    return {"wall": wall, "cpu": usage.ru_utime + usage.ru_stime, "rss": usage.ru_maxrss * 1024}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 50000, 100000])
    parser.add_argument("--busy", action="store_true", help="keep another core busy while measuring")
    parser.add_argument("--blas-threads", type=int, default=None, metavar="K",
                        help="OPENBLAS/OMP/MKL_NUM_THREADS for the children (default: unset; the console script "
                             "then uses 1)")
    opts = parser.parse_args()

    from electroloc import load_scenario
    from electroloc.resources import estimate_montecarlo

    scenario = load_scenario(SCENARIO)
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        if opts.blas_threads is None:
            env.pop(var, None)
        else:
            env[var] = str(opts.blas_threads)
    base = electroloc_command()
    out = Path(tempfile.mkdtemp(prefix="bench-scaling-"))
    burner = None
    try:
        if opts.busy:
            burner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
        argv = lambda n: base + ["observe",  # noqa: E731 str(SCENARIO), "--runs", str(n), "--out", str(out / "o"), "--force",
                                 "--no-figures"]
        measure(argv(1), env)  # warm-up: the compiled-code cache, the disk cache
        fixed = [measure(argv(1), env) for _ in range(3)]
        fixed_wall = statistics.median(m["wall"] for m in fixed)
        fixed_cpu = statistics.median(m["cpu"] for m in fixed)
        print(f"command: {' '.join(argv('N'))}")
        print(f"busy core: {'yes' if opts.busy else 'no'}; BLAS threads: {opts.blas_threads or 'default (unset)'}; "
              f"fixed cost (--runs 1, median of 3): wall {fixed_wall:.2f} s, cpu {fixed_cpu:.2f} s")
        print(f"{'N':>7} {'wall s':>7} {'cpu s':>7} {'cpu/wall':>8} {'wall ms/run':>11} {'runs/s':>7} "
              f"{'cpu ms/run':>10} {'runs/cpu-s':>10} {'cpu vs first':>12} {'peak RSS':>9} {'estimate':>9}")
        per_run = []
        for n in opts.sizes:
            m = measure(argv(n), env)
            per = (m["wall"] - fixed_wall) / n
            per_cpu = (m["cpu"] - fixed_cpu) / n
            per_run.append(per_cpu)
            print(f"{n:7d} {m['wall']:7.1f} {m['cpu']:7.1f} {m['cpu'] / m['wall']:8.2f} {per * 1e3:11.2f} "
                  f"{1 / per:7.0f} {per_cpu * 1e3:10.2f} {1 / per_cpu:10.0f} {per_cpu / per_run[0]:12.2f} "
                  f"{m['rss'] / 2**20:6.0f} MB {estimate_montecarlo([scenario], n).peak / 2**20:6.0f} MB")
    finally:
        if burner is not None:
            burner.terminate()
            burner.wait()
        shutil.rmtree(out, ignore_errors=True)
    growth = per_run[-1] / per_run[0]
    verdict = "linear" if growth <= LINEAR_TOLERANCE else "NOT linear"
    print(f"CPU time per run at N = {opts.sizes[-1]} is {growth:.2f} x that at N = {opts.sizes[0]}: {verdict} "
          f"(tolerance {LINEAR_TOLERANCE:g})")
    return 0 if growth <= LINEAR_TOLERANCE else 1


if __name__ == "__main__":
    sys.exit(main())
