"""Per-step latency of the online estimator (``electroloc.OnlineEstimator.step``), one sample at a time.

Run: ``python benchmarks/bench_online.py [--repeats 5]``; exits 1 if a
target is missed. The slalom test (15 s, 1,501 samples, detection at
3.9 s) is simulated once; then for each case a fresh estimator takes every
sample in turn, as a control loop would, and each ``step`` call is timed
alone (``perf_counter_ns``). Printed per case: the median, 99th percentile
and largest step time over the samples after detection (a prediction and
an update each), the median before detection (gated: only the detection
test), the best median over the repeats, and for comparison the batch
``estimate``'s time per sample on the same log. Targets (issue 20), on the
median after detection: under 100 us for the EKF on a symbolic model, under
1 ms on a tabulated one.

The tabulated models (``two-spheres-exact``, ``four-hemispheres-exact``)
need their table at the scenario's parameters: read from the user's cache
if it is there, else built once into it (about 3 minutes; ``--no-tables``
skips these cases).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

import electroloc
from electroloc.estimate import estimate
from electroloc.online import OnlineEstimator
from electroloc.scenario import load_config, override

SCENARIO = Path(__file__).resolve().parent.parent / "scenarios" / "slalom.yaml"
SYMBOLIC_TARGET_US = 100.0
TABULATED_TARGET_US = 1000.0

CONFIG = """
name: bench
noise: {noise}
detection: {{mode: relative, threshold: 8.0e-4}}
observers:
  - name: O
    sensor: {sensor}
    filter: {filter}
    initial_estimates: {inits}
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
"""

#: (label, observer's sensor, filter, initial estimates, the log's sensor, target in us or None)
CASES = [
    ("two-spheres EKF, N = 1", "two-spheres", "ekf", [[2.5, 0.1]], "two-spheres", SYMBOLIC_TARGET_US),
    ("four-hemispheres EKF, N = 1", "four-hemispheres", "ekf", [[2.5, 0.1]], "four-hemispheres", SYMBOLIC_TARGET_US),
    ("two-spheres EKF, N = 2 (batch path)", "two-spheres", "ekf", [[2.5, 0.1], [3.0, -0.5]], "two-spheres", None),
    ("two-spheres UKF, N = 1", "two-spheres", "ukf", [[2.5, 0.1]], "two-spheres", None),
    ("four-hemispheres UKF, N = 1", "four-hemispheres", "ukf", [[2.5, 0.1]], "four-hemispheres", None),
    ("two-spheres-exact EKF, N = 1 (tabulated)", "two-spheres-exact", "ekf", [[2.5, 0.1]], "two-spheres",
     TABULATED_TARGET_US),
    ("four-hemispheres-exact EKF, N = 1 (tabulated)", "four-hemispheres-exact", "ekf", [[2.5, 0.1]],
     "four-hemispheres", TABULATED_TARGET_US),
]


def one_pass(cfg, log) -> tuple[np.ndarray, np.ndarray]:
    """Every step's wall time (ns) of a fresh estimator over the log, and whether the wall was detected by then."""
    est = OnlineEstimator(cfg)
    rows = [(float(log.t[k]), float(log.V[k]), float(log.psi_dot[k]), log.y[k].tolist()) for k in range(log.n_samples)]
    step = est.step
    clock = time.perf_counter_ns
    times = np.empty(len(rows), dtype=np.int64)
    active = np.empty(len(rows), dtype=bool)
    for k, row in enumerate(rows):
        t0 = clock()
        result = step(*row)
        times[k] = clock() - t0
        active[k] = result.active
    return times, active


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--no-tables", action="store_true", help="skip the tabulated models")
    args = parser.parse_args()
    scenario = electroloc.load_scenario(SCENARIO)
    sim = electroloc.simulate(scenario)
    exact = None
    missed = []
    print(f"slalom: {sim.log('two-spheres').n_samples} samples; each step timed alone, best of {args.repeats} "
          "passes (by median)")
    with tempfile.TemporaryDirectory() as folder:
        for label, sensor, filter_name, inits, log_sensor, target in CASES:
            if args.no_tables and sensor.endswith("-exact"):
                continue
            path = Path(folder) / f"{sensor}-{filter_name}-{len(inits)}.yaml"
            noise = "{I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}" if "four" in sensor else "{I: 1.0e-8}"
            path.write_text(CONFIG.format(sensor=sensor, filter=filter_name, inits=inits, noise=noise))
            cfg = load_config(path)
            log = sim.log(log_sensor)
            if sensor.endswith("-exact"):
                began = time.perf_counter()
                cfg.observers[0].bound_sensor().table  # noqa: B018 - read from the cache, or built into it
                print(f"  ({sensor}: table ready in {time.perf_counter() - began:.1f} s)")
                if exact is None:  # the same run with the exact physics as truth, so that the far field matches
                    exact = electroloc.simulate(override(scenario, {"truth": {
                        s: {"model": f"{s}-exact"} for s in ("two-spheres", "four-hemispheres")}}))
                log = replace(exact.log(log_sensor), sensor=sensor)
            one_pass(cfg, log)  # warm-up: compiled functions, caches
            best = None
            for _ in range(args.repeats):
                times, active = one_pass(cfg, log)
                after = times[active][1:] / 1e3  # us; the detection sample itself makes no prediction
                before = times[~active] / 1e3
                summary = (float(np.median(after)), float(np.percentile(after, 99)), float(after.max()),
                           float(np.median(before)))
                if best is None or summary[0] < best[0]:
                    best = summary
            began = time.perf_counter()
            for _ in range(3):
                estimate(log, cfg)
            batch = (time.perf_counter() - began) / 3 / log.n_samples * 1e6
            assert best is not None
            median, p99, largest, gated = best
            verdict = ""
            if target is not None:
                ok = median < target
                verdict = f"; target < {target:g} us: {'met' if ok else 'MISSED'}"
                if not ok:
                    missed.append(label)
            print(f"  {label}: after detection median {median:.1f} us, p99 {p99:.1f} us, max {largest:.0f} us "
                  f"({int(active.sum()) - 1} steps); before detection median {gated:.1f} us; "
                  f"batch estimate {batch:.1f} us per sample{verdict}")
    if missed:
        print("missed: " + "; ".join(missed))
        sys.exit(1)
    print("every target met")


if __name__ == "__main__":
    main()
