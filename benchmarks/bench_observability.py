"""Time the observability analysis: the matrix and its SVD at 10^5 states, and the pair search.

Run: ``python benchmarks/bench_observability.py [--states 100000] [--repeats 5]``;
exits 1 if a target is missed. Prints:

* evaluating the compiled observability matrix (order 1) and its scaled SVD
  (rank, tolerance, singular values, weakest direction) at ``--states``
  random states and inputs inside the domain, per sensor; median of the
  repeats after a warm-up, the one-off sympy build and lambdify excluded
  (printed separately). Target: under 1 s.
* the numerical search for indistinguishable pairs over every window of the
  slalom scenario (15 s, 15 windows of 1 s) for both observers, with the
  scenario's settings (8 starts), single process. Target: under 30 s.
* the whole ``analyse()`` of each paper scenario, for information.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from electroloc.observability import analyse, lie_matrix, scaled_rank, search_pairs
from electroloc.plugins import load_sensor
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate

SCENARIOS = Path(__file__).resolve().parent.parent / "scenarios"
TARGET_SVD_S = 1.0  # issue #4: matrix + SVD at 10^5 states
TARGET_SEARCH_S = 30.0  # issue #4: the pair search on one scenario


def median_s(fn, repeats: int) -> tuple[float, float, float]:
    fn()  # warm-up: first call of each compiled function
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--states", type=int, default=100_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    missed = []

    sc = load_scenario(SCENARIOS / "slalom.yaml")
    rng = np.random.default_rng(4)
    n = args.states
    d = rng.uniform(0.7, 4.0, n)
    alpha = rng.uniform(-np.pi, np.pi, n)
    inputs = {("V", 0): rng.uniform(0.5, 1.5, n), ("psi_dot", 0): rng.uniform(-1.0, 1.0, n)}
    refs = np.ones(2)
    print(f"observability matrix (order 1) + scaled SVD at {n} states; median of {args.repeats}")
    for sensor in ("two-spheres", "four-hemispheres"):
        model = load_sensor(sensor)
        t0 = time.perf_counter()
        lie = lie_matrix(model, 1)
        build = time.perf_counter() - t0
        sigma = np.array([sc.noise[c] for c in model.channels])
        row_scale = 1.0 ** lie.row_order / np.tile(sigma, 2)

        def run():  # timed at once, in this iteration (B023 cannot see that)
            O = lie.evaluate(d, alpha, inputs, sc.params)  # noqa: B023
            return scaled_rank(O, row_scale, refs, 1e-6)  # noqa: B023

        med, lo, hi = median_s(run, args.repeats)
        print(f"  {sensor} ({lie.n_rows}x2): {med:.3f} s ({lo:.3f}-{hi:.3f}); "
              f"sympy build + lambdify once {build:.2f} s")
        if med > TARGET_SVD_S:
            missed.append(f"{sensor} matrix + SVD {med:.3f} s > {TARGET_SVD_S} s")

    trajectory = simulate(sc).trajectory
    settings = sc.observability
    print(f"pair search, {sc.name} ({sc.duration:g} s, windows of {settings.window:g} s, "
          f"{settings.search_starts} starts), one process")
    total = 0.0
    for spec in sc.observers:
        model = load_sensor(spec.sensor)
        t0 = time.perf_counter()
        pairs = search_pairs(sc, settings, trajectory, spec.name, model)
        elapsed = time.perf_counter() - t0
        total += elapsed
        print(f"  {spec.name} ({spec.sensor}): {elapsed:.2f} s, {len(pairs)} pair(s) within the noise")
    print(f"  both observers: {total:.2f} s")
    if total > TARGET_SEARCH_S:
        missed.append(f"pair search {total:.2f} s > {TARGET_SEARCH_S} s")

    print("whole analyse() per scenario (symmetries, exact ranks and lambdify cached after the first)")
    for name in ("slalom", "perpendicular", "diagonal"):
        scenario = load_scenario(SCENARIOS / f"{name}.yaml")
        t0 = time.perf_counter()
        analyse(scenario)
        print(f"  {name}: {time.perf_counter() - t0:.2f} s")

    if missed:
        print("MISSED: " + "; ".join(missed))
        sys.exit(1)
    print("all targets met")


if __name__ == "__main__":
    main()
