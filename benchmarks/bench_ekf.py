"""Time one EKF run of the diagonal scenario (1,400 steps), start-up excluded.

Run: ``python benchmarks/bench_ekf.py [--repeats 21]``; exits 1 if the
target (one run of all 1,400 steps under 50 ms) is missed. Prints, for each of
the scenario's observers, the median wall time of one single-run EKF
(N = 1, from detection gating to the last sample) over the repeats, and the
same with every step filtered (the gate open from t = 0), and the batch
of its initial estimates. Compilation (sympy lambdify),
simulation and filter set-up are done once before timing.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from electroloc.observe import build_filter, detection_start
from electroloc.observers.base import run_filter
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "diagonal.yaml"
TARGET_MS = 50.0  # issue #3: one run of the diagonal scenario's 1,400 steps


def median_ms(fn, repeats: int) -> float:
    fn()  # warm caches (first call of each compiled function)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    sc = load_scenario(SCENARIO)
    sim = simulate(sc)
    missed = []
    print(f"scenario {sc.name}: {sc.n_steps} steps, dt = {sc.dt:g} s; median of {args.repeats} repeats")
    for spec in sc.observers:
        filt = build_filter(sc, spec)
        y = sim.measurements[spec.sensor].noisy
        start = detection_start(sc, spec, y)
        x0 = np.array(spec.initial_estimates)
        P0 = spec.matrix("P0")
        # The closures below are timed at once, in this iteration (B023 cannot see that).
        single = median_ms(lambda: run_filter(filt, y, x0[:1], P0, start[:1]), args.repeats)  # noqa: B023
        # Every one of the 1,400 steps filtered (gate open from t = 0): the worst case.
        full = median_ms(lambda: run_filter(filt, y, x0[:1], P0, np.zeros(1, int)), args.repeats)  # noqa: B023
        batch = median_ms(lambda: run_filter(filt, y, x0, P0, np.repeat(start[:1], len(x0))), args.repeats)  # noqa: B023
        channels = len(sim.measurements[spec.sensor].channels)
        print(f"  {spec.name} ({spec.sensor}, {channels} channel(s)): one run, gated as in the scenario "
              f"{single:.1f} ms; one run, all {sc.n_steps} steps filtered {full:.1f} ms; "
              f"batch of N = {len(x0)} runs, gated {batch:.1f} ms")
        if full > TARGET_MS:
            missed.append(spec.name)
    verdict = "missed by " + ", ".join(missed) if missed else "met"
    print(f"target: one run of all {sc.n_steps} steps < {TARGET_MS:g} ms: {verdict}")
    if missed:
        sys.exit(1)

if __name__ == "__main__":
    main()
