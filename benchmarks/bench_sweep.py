"""Sweep engines: one worker against two, and the Dask path against in-process (benchmarks/README.md).

The sweep: the diagonal test over a 10 x 10 grid of noise level and
detection threshold, both observers and both initial estimates (4 starts
per cell), 1,000 runs each: 400,000 filter runs, 5.6 x 10^8 filter steps.
Each engine computes the whole sweep into a fresh folder (nothing reused);
the time is that of :func:`electroloc.sweep.run_sweep` (planning and
writing the outputs are the same for every engine and are timed apart).
The results of every engine are checked to be byte-identical.

Targets (exit status 1 if missed, on an otherwise idle machine): two local
workers at least 1.5x faster than one; the Dask path with one worker
within 10 % of in-process.

    python benchmarks/bench_sweep.py                  # the full benchmark (about 20 min on 2 cores)
    python benchmarks/bench_sweep.py --cells 4 --runs 200   # a quick look

Needs the dask extra for the Dask rows (pip install "./[dask]").
"""

from __future__ import annotations

import argparse
import io
import os
import platform
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def sweep_file(folder: Path, side: int, runs: int) -> Path:
    path = folder / "bench.yaml"
    path.write_text(f"""name: bench
scenario: {ROOT / 'scenarios' / 'diagonal.yaml'}
runs: {runs}
figures: []
axes:
  - name: noise
    keys: [noise.I, noise.dI_front, noise.dI_rear]
    values: {{logspace: [1.0e-9, 1.0e-7, {side}]}}
  - key: detection.threshold
    values: {{logspace: [4.0e-4, 1.6e-3, {side}]}}
""")
    return path


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, default=100, help="cells (a square grid; default 100)")
    parser.add_argument("--runs", type=int, default=1000, help="runs per initial estimate (default 1000)")
    parser.add_argument("--engines", default="in-process,workers-1,workers-2,dask-1,dask-2")
    args = parser.parse_args()
    side = int(round(args.cells ** 0.5))

    from electroloc.sweep import CellStore, InProcess, LocalProcesses, load_sweep, plan_sweep, run_sweep
    from electroloc.sweep.run import write_outputs

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        spec = load_sweep(sweep_file(tmp, side, args.runs), allow=[ROOT / "scenarios"])
        t0 = time.perf_counter()
        plan = plan_sweep(spec)
        plan_time = time.perf_counter() - t0
        starts = sum(u.n_starts for u in plan.units)
        print(f"# {spec.n_cells} cells, {starts} (cell, start) pairs x {spec.runs} runs; "
              f"{len(plan.tasks(plan.units))} tasks of up to {spec.chunk} runs; "
              f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores")
        print(f"# planning (every cell validated and simulated): {plan_time:.1f} s")
        print("| engine | time (s) | filter runs / s | vs in-process |")
        print("|---|---|---|---|")
        reference = None
        base_time = None
        times: dict[str, float] = {}
        for name in args.engines.split(","):
            cluster = None
            if name == "in-process":
                engine = InProcess()
            elif name.startswith("workers-"):
                engine = LocalProcesses(int(name.split("-")[1]))
            elif name.startswith("dask-"):
                from distributed import LocalCluster

                from electroloc.sweep import DaskEngine

                cluster = LocalCluster(n_workers=int(name.split("-")[1]), threads_per_worker=1, processes=True,
                                       dashboard_address=None)
                engine = DaskEngine(cluster)
            else:
                raise SystemExit(f"unknown engine {name}")
            out = tmp / name
            t0 = time.perf_counter()
            done = run_sweep(plan, CellStore(out), engine, stream=io.StringIO())
            elapsed = time.perf_counter() - t0
            engine.close()
            if cluster is not None:
                cluster.close()
            files = {p.name: p.read_bytes() for p in (out / "cells").glob("*.json")}
            if reference is None:
                reference = files
                t1 = time.perf_counter()
                write_outputs(done.result, tmp / "outputs")
                print(f"# writing sweep.csv and sweep.nc: {time.perf_counter() - t1:.1f} s")
            assert files == reference, f"{name}: the cells differ from the first engine's"
            times[name] = elapsed
            base_time = base_time or (elapsed if name == "in-process" else None)
            ratio = f"{elapsed / base_time:.2f}" if base_time else "-"
            print(f"| {name} | {elapsed:.1f} | {starts * spec.runs / elapsed:,.0f} | {ratio} |", flush=True)
        print("# every engine's cells are byte-identical")
        missed = []
        if "workers-1" in times and "workers-2" in times:
            speedup = times["workers-1"] / times["workers-2"]
            print(f"# 2 workers against 1: {speedup:.2f}x faster (target >= 1.5x)")
            missed += [] if speedup >= 1.5 else ["2 workers"]
        if "in-process" in times and "dask-1" in times:
            overhead = times["dask-1"] / times["in-process"] - 1
            print(f"# Dask (1 worker) against in-process: {overhead:+.0%} (target <= +10 %)")
            missed += [] if overhead <= 0.10 else ["Dask overhead"]
        if missed:
            raise SystemExit(f"target missed: {', '.join(missed)}")


if __name__ == "__main__":
    main()
