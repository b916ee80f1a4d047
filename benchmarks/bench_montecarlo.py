"""Monte Carlo speed: the batch EKF against FilterPy, ``observe --runs`` wall time, peak memory.

Measured on the diagonal scenario's O_fk,2 (4-hemispheres sensor, 3
channels, 1,401 samples), every run started at sample 0 so that every
sample is a prediction and an update:

* filter-steps per second (runs x samples / s) of electroloc's batch EKF,
  :func:`electroloc.observers.base.run_filter` with no callback, at
  N = 1, 100, 2,000 and 10,000 runs;
* the same for FilterPy's ``ExtendedKalmanFilter`` on the same model, in
  the same process: the plugin's own measurement function and Jacobian
  (``BoundSensor.measure_and_jacobian``), the same RK4 prediction and ``F``,
  the same ``Q dt`` and ``R``; FilterPy runs one run at a time, so its rate
  does not depend on N and is measured on a few runs;
* the ratio at N = 2,000: **target >= 50x**;
* wall time of ``electroloc observe scenarios/diagonal.yaml --runs 2000``
  (both observers, both initial estimates, every output and figure), as a
  subprocess: **target < 10 s**;
* peak resident memory of ``electroloc observe scenarios/diagonal.yaml
  --runs 10000`` (``getrusage`` of the child): **target < 1 GB**.

FilterPy is a benchmark-only extra (``pip install electroloc[bench]``).
Run from the repository::

    python benchmarks/bench_montecarlo.py [--filterpy-runs 3] [--repeats 3]
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
SCENARIO = ROOT / "scenarios" / "diagonal.yaml"
RATIO_TARGET = 50.0
WALL_TARGET_S = 10.0
RSS_TARGET_MB = 1024.0


def electroloc_command() -> list[str]:
    beside = Path(sys.executable).with_name("electroloc")
    return [str(beside)] if beside.exists() else [sys.executable, "-m", "electroloc.cli"]


def setup():
    from electroloc.observe import build_filter
    from electroloc.scenario import load_scenario
    from electroloc.simulate import simulate

    sc = load_scenario(SCENARIO)
    sim = simulate(sc)
    spec = next(o for o in sc.observers if o.sensor == "four-hemispheres")
    return sc, sim, spec, build_filter(sc, spec)


def electroloc_rate(sc, sim, spec, filt, n_runs: int, repeats: int) -> float:
    """Filter-steps per second of the batch EKF at ``n_runs`` (best of ``repeats``)."""
    from electroloc.montecarlo import noise_realisations
    from electroloc.observers.base import run_filter

    y = noise_realisations(sc, spec.sensor, sim.measurements[spec.sensor].clean, range(n_runs))
    x0 = np.tile(spec.initial_estimates[0], (n_runs, 1))
    start = np.zeros(n_runs, dtype=int)
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run_filter(filt, y if n_runs > 1 else y[:, 0, :], x0, spec.matrix("P0"), start, keep=False)
        best = min(best, time.perf_counter() - t0)
    return n_runs * y.shape[0] / best


def filterpy_rate(sc, sim, spec, filt, n_runs: int) -> float:
    """Filter-steps per second of FilterPy's ExtendedKalmanFilter on the same model, one run at a time."""
    from filterpy.kalman import ExtendedKalmanFilter

    from electroloc.montecarlo import noise_realisations
    from electroloc.motion import rk4_increment

    sensor = filt.sensor
    steps = filt.problem.steps
    n_steps = np.asarray(steps.V0).size
    dd0, dalpha, f0 = rk4_increment(np.zeros(n_steps), steps, sc.dt)
    dalpha = np.broadcast_to(dalpha, (n_steps,))
    Qdt = spec.matrix("Q") * sc.dt
    R = spec.matrix("R")
    m = len(sensor.channels)

    # FilterPy asks for H(x) then h(x) at the same x in each update: evaluate
    # the fused measurement-and-Jacobian once and hand out both halves, so
    # FilterPy is not charged for a second evaluation electroloc never makes.
    cache = {}

    def jacobian(x):
        g, H = sensor.measure_and_jacobian(x[0, 0], x[1, 0])
        cache["key"], cache["g"] = (x[0, 0], x[1, 0]), g
        return H

    def hx(x):
        if cache.get("key") == (x[0, 0], x[1, 0]):
            return cache["g"].reshape(m, 1)
        return sensor.measure(x[0, 0], x[1, 0]).reshape(m, 1)

    class RK4EKF(ExtendedKalmanFilter):
        """FilterPy's EKF with eq. (8)'s RK4 step as the (nonlinear) state prediction."""

        k = 0

        def predict_x(self, u=0):
            c, s = np.cos(self.x[1, 0]), np.sin(self.x[1, 0])
            self.x = self.x + np.array([[dd0[self.k] * c + f0[self.k] * s], [dalpha[self.k]]])

    y = noise_realisations(sc, spec.sensor, sim.measurements[spec.sensor].clean, range(n_runs))
    T = y.shape[0]
    t0 = time.perf_counter()
    for i in range(n_runs):
        ekf = RK4EKF(dim_x=2, dim_z=m)
        ekf.x = np.array([[spec.initial_estimates[0][0]], [spec.initial_estimates[0][1]]])
        ekf.P = spec.matrix("P0").copy()
        ekf.Q = Qdt
        ekf.R = R
        for k in range(T):
            if k > 0:
                ekf.k = k - 1
                c, s = np.cos(ekf.x[1, 0]), np.sin(ekf.x[1, 0])
                ekf.F = np.array([[1.0, f0[k - 1] * c - dd0[k - 1] * s], [0.0, 1.0]])
                ekf.predict()
            ekf.update(y[k, i].reshape(m, 1), jacobian, hx)
    return n_runs * T / (time.perf_counter() - t0)


def observe_wall_time(runs: int, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        out = Path(tempfile.mkdtemp(prefix="bench-mc-"))
        try:
            t0 = time.perf_counter()
            subprocess.run([*electroloc_command(), "observe", str(SCENARIO), "--runs", str(runs),
                            "--out", str(out / "o")], check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        finally:
            shutil.rmtree(out, ignore_errors=True)
    return times


def observe_peak_rss_mb(runs: int) -> float:
    """Peak RSS (MB) of one ``observe --runs`` subprocess, from a fresh wrapper so no other child counts."""
    code = (
        "import resource, subprocess, sys, tempfile\n"
        "out = tempfile.mkdtemp(prefix='bench-rss-')\n"
        f"subprocess.run({electroloc_command()!r} + ['observe', {str(SCENARIO)!r}, '--runs', '{runs}', "
        "'--out', out + '/o'], check=True, capture_output=True)\n"
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)\n"
        "import shutil; shutil.rmtree(out)\n"
    )
    kb = int(subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout.strip())
    return kb / 1024.0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--filterpy-runs", type=int, default=3)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    sc, sim, spec, filt = setup()
    print(f"scenario {sc.name}, observer {spec.name} ({spec.filter} on {spec.sensor}), "
          f"{sc.n_steps + 1} samples, every sample an update")
    rates = {}
    for n in (1, 100, 2000, 10000):
        rates[n] = electroloc_rate(sc, sim, spec, filt, n, args.repeats if n < 10000 else 1)
        print(f"  electroloc batch EKF, N = {n:>6}: {rates[n]:>12,.0f} filter-steps/s")
    try:
        fp = filterpy_rate(sc, sim, spec, filt, args.filterpy_runs)
    except ImportError:
        print("  FilterPy not installed (pip install electroloc[bench]); no comparison")
        fp = None
    ok = True
    if fp is not None:
        print(f"  FilterPy ExtendedKalmanFilter ({args.filterpy_runs} runs, one at a time): "
              f"{fp:>12,.0f} filter-steps/s")
        for n in (1, 100, 2000, 10000):
            print(f"  ratio at N = {n:>6}: {rates[n] / fp:8.1f}x")
        ratio = rates[2000] / fp
        ok &= ratio >= RATIO_TARGET
        print(f"  target at N = 2000: >= {RATIO_TARGET:g}x -> {'met' if ratio >= RATIO_TARGET else 'MISSED'}")

    times = observe_wall_time(2000, args.repeats)
    median = statistics.median(times)
    print(f"electroloc observe {SCENARIO.relative_to(ROOT)} --runs 2000: median {median:.2f} s "
          f"(min {min(times):.2f}, max {max(times):.2f}, {len(times)} runs); "
          f"target < {WALL_TARGET_S:g} s -> {'met' if median < WALL_TARGET_S else 'MISSED'}")
    ok &= median < WALL_TARGET_S
    rss = observe_peak_rss_mb(10000)
    print(f"electroloc observe {SCENARIO.relative_to(ROOT)} --runs 10000: peak RSS {rss:.0f} MB; "
          f"target < {RSS_TARGET_MB:g} MB -> {'met' if rss < RSS_TARGET_MB else 'MISSED'}")
    ok &= rss < RSS_TARGET_MB
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
