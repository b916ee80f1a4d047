"""Simulation speed: 10^6 time steps of eq. (8) with both sensors.

The scenario is the slalom's set-up run for 10^6 steps of 0.01 s
(10,000 s): a sine yaw rate that weaves the robot along the wall
(``alpha = pi/2 - c cos(2 pi f t)``, so ``d`` oscillates and never drifts
into the wall) and the observers' two sensors, ``two-spheres`` and
``four-hemispheres``, clean and noisy. Timed separately:

* loading the YAML (not part of the target);
* ``simulate()`` the first time (includes compiling the sympy expressions to
  numpy, once per process);
* ``simulate()`` again, median of several runs: **target < 2 s** (issue #2);
* writing the CSVs (``trajectory.csv`` and both ``measurements-*.csv``);
* drawing and saving ``path.png`` and ``paths.png``.

Run from the repository, with electroloc installed::

    python benchmarks/bench_simulate.py [--steps 1000000] [--runs 5]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
TARGET_S = 2.0
DT = 0.01  # s
AMPLITUDE = 0.2  # rad/s, yaw-rate amplitude
FREQUENCY = 0.2  # Hz


def scenario_dict(steps: int) -> dict:
    """The benchmark scenario: the slalom file with a long, weaving, wall-parallel run."""
    data = yaml.safe_load((ROOT / "scenarios" / "slalom.yaml").read_text(encoding="utf-8"))
    # alpha = alpha0 + c (1 - cos wt) with c = A / w; alpha0 = pi/2 - c centres the
    # weave on pi/2, so cos(alpha) averages to zero and d stays bounded.
    c = AMPLITUDE / (2 * math.pi * FREQUENCY)
    alpha0 = math.pi / 2 - c
    data.update(
        name="bench-simulate",
        duration=steps * DT,
        dt=DT,
        state={"d": 3.0, "alpha": alpha0},
        pose={"x": 0.0, "y": 3.0, "psi": alpha0 - math.pi / 2},
        inputs={"V": 1.0, "psi_dot": {"kind": "sine", "amplitude": AMPLITUDE, "frequency": FREQUENCY}},
    )
    data.pop("paper_reference", None)
    return data


def timed(fn):
    start = time.perf_counter()
    value = fn()
    return value, time.perf_counter() - start


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1_000_000, help="time steps (default 10^6)")
    parser.add_argument("--runs", type=int, default=5, help="timed simulate() runs after the first (default 5)")
    opts = parser.parse_args()

    from electroloc import plotting
    from electroloc.outputs import write_csv
    from electroloc.scenario import load_scenario
    from electroloc.simulate import measurements_table, simulate, trajectory_table

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench.yaml"
        path.write_text(yaml.safe_dump(scenario_dict(opts.steps)), encoding="utf-8")
        scenario, t_load = timed(lambda: load_scenario(path))
        print(f"{scenario.n_steps:,} steps of {scenario.dt:g} s, sensors {', '.join(scenario.sensors)}")
        print(f"load YAML + validate      {t_load:7.3f} s   (not in the target)")

        sim, t_first = timed(lambda: simulate(scenario))
        print(f"simulate, first call      {t_first:7.3f} s   (includes compiling sympy -> numpy)")
        times = [timed(lambda: simulate(scenario))[1] for _ in range(opts.runs)]
        median = statistics.median(times)
        verdict = "ok" if median < TARGET_S else "MISSED"
        print(f"simulate, median of {opts.runs}     {median:7.3f} s   (min {min(times):.3f}, max {max(times):.3f}); "
              f"target < {TARGET_S:g} s [{verdict}]")
        d = sim.trajectory.d
        print(f"  sanity: d stays in [{d.min():.3f}, {d.max():.3f}] m")

        out = Path(tmp) / "out"

        def write_all_csv():
            write_csv(trajectory_table(sim.trajectory), out / "trajectory.csv")
            for sensor, m in sim.measurements.items():
                write_csv(measurements_table(sim.trajectory.t, m), out / f"measurements-{sensor}.csv")

        _, t_csv = timed(write_all_csv)
        size = sum(p.stat().st_size for p in out.glob("*.csv")) / 1e6
        print(f"write the 3 CSVs          {t_csv:7.3f} s   ({size:.0f} MB)")

        def write_figures():
            plotting.save(plotting.path_figure(sim), out / "path.png")
            plotting.save(plotting.paths_figure([sim]), out / "paths.png")

        _, t_png = timed(write_figures)
        print(f"draw + save the 2 PNGs    {t_png:7.3f} s")
        print(f"simulate + CSVs           {median + t_csv:7.3f} s")
    return 0 if median < TARGET_S else 1


if __name__ == "__main__":
    sys.exit(main())
