"""Peak memory of the observability analysis against the trajectory's length.

Run: ``python benchmarks/bench_observability_memory.py [--samples 100000 1000000] [--search-windows 40]``;
exits 1 if a target is missed. Each measurement runs in a fresh interpreter
and reads its peak resident set size (``ru_maxrss``):

* ``analyse()`` of a long run (the robot circling at 0.3 m/s and 0.3 rad/s
  between 1.6 m and 4.4 m from the wall, dt = 0.01 s, both paper sensors,
  the default settings: order 1, 1 s window), and of one at rest 3 m from
  the wall (where the two-spheres sensor's three symmetries hold over the
  whole run, so their pairs are simulated over all of it), then the tables
  (``observability.csv`` and the summary as DataFrames), with the numerical
  pair search left out: it works one window at a time, costs about 0.1 s
  per window and observer (half an hour at 10^6 samples), and is measured
  on its own below. Target at 10^6 samples: under 1 GB.
* the pair search on the first ``--search-windows`` windows of the
  10^6-sample run, to show that its memory does not depend on the run.

The peak is the process' ``VmHWM``, reset (``/proc/self/clear_refs``)
after the imports, the scenario and the simulated trajectory, so it is the
analysis' peak on top of them; the RSS before the analysis and the
simulation's own peak are printed beside it, so that the analysis' share
and its bytes per sample can be read off. Linux only.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

TARGET_MB_AT_1E6 = 1000.0  # the release issue: under 1 GB at 10^6 samples

SCENARIO = """\
name: {name}
description: "Benchmark: V = {V} m/s, psi_dot = {psi_dot} rad/s from d = 3 m"
duration: {duration}
dt: 0.01
seed: 1
conductivity: 0.01
tension: 1.0
radius: 0.05
spacing: 1.0
wall_reflection: 1.0
state: {{d: 3.0, alpha: 1.5707963267948966}}
pose: {{x: 0.0, y: 3.0, psi: 0.0}}
inputs: {{V: {V}, psi_dot: {psi_dot}}}
noise: {{I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}}
detection: {{mode: relative, threshold: 8.0e-4}}
convergence: {{tol_d: 0.05, tol_alpha: 0.05}}
observers:
  - name: Ofk1
    sensor: two-spheres
    initial_estimates: [[2.5, 1.4]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
  - name: Ofk2
    sensor: four-hemispheres
    initial_estimates: [[2.5, 1.4]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
"""

CHILD = r"""
import json, resource, sys, time
import numpy as np
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate
try:
    import electroloc.observability.analysis as analysis
except ImportError:  # a version from before the subpackage (PYTHONPATH=old checkout), for comparison
    import electroloc.observability as analysis
from electroloc.observability import search_pairs
from electroloc.plugins import load_sensor

def status_mb(key):
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0

def reset_peak():
    # Linux: writing 5 to clear_refs resets VmHWM (the peak RSS) to the current RSS.
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")

mode, path, windows = sys.argv[1], sys.argv[2], int(sys.argv[3])
sc = load_scenario(path)
trajectory = simulate(sc).trajectory
for name in ("two-spheres", "four-hemispheres"):
    load_sensor(name)
setup_peak = status_mb("VmHWM")
reset_peak()
before = status_mb("VmRSS")
t0 = time.perf_counter()
if mode == "analyse":
    analysis.search_pairs = lambda *args, **kwargs: []  # measured on its own
    result = analysis.analyse(sc, trajectory=trajectory)
    table, summary = result.table(), result.summary()
    extra = {"rows": len(table), "summary_rows": len(summary)}
else:
    settings = sc.observability
    n = windows * int(round(settings.window / sc.dt))
    from electroloc.motion import Trajectory
    short = Trajectory(*(getattr(trajectory, f)[: n + 1] if isinstance(getattr(trajectory, f), np.ndarray)
                         else getattr(trajectory, f)
                         for f in trajectory.__dataclass_fields__))
    found = [search_pairs(sc, settings, short, ob.name, load_sensor(ob.sensor)) for ob in sc.observers]
    extra = {"windows": windows, "pairs": sum(len(f) for f in found)}
print(json.dumps({"samples": len(trajectory.t), "before_mb": before, "peak_mb": status_mb("VmHWM"),
                  "setup_peak_mb": setup_peak,
                  "process_peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
                  "seconds": time.perf_counter() - t0, **extra}))
"""


#: The runs measured: circling (no symmetry holds anywhere) and at rest
#: (the two-spheres sensor's three symmetries hold over the whole run, so
#: their pairs are simulated and compared over all of it).
RUNS = {"circling": (0.3, 0.3), "still": (0.0, 0.0)}


def measure(mode: str, samples: int, windows: int, folder: Path, run: str = "circling") -> dict:
    path = folder / f"{run}-{samples}.yaml"
    V, psi_dot = RUNS[run]
    path.write_text(SCENARIO.format(name=run, V=V, psi_dot=psi_dot, duration=(samples - 1) * 0.01), encoding="utf-8")
    out = subprocess.run([sys.executable, "-c", CHILD, mode, str(path), str(windows)],
                         capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"child failed ({mode}, {samples} samples):\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=int, nargs="+", default=[100_000, 1_000_000])
    parser.add_argument("--search-windows", type=int, default=40)
    args = parser.parse_args()
    missed = []
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        rows = []
        print("analyse() + tables, pair search left out; peak RSS of a fresh process")
        for n in args.samples:
            r = measure("analyse", n, 0, folder, "still")
            print(f"  at rest, {r['samples']:>9,} samples: peak {r['peak_mb']:7.1f} MB during the analysis "
                  f"(RSS before it {r['before_mb']:6.1f} MB), {r['seconds']:.1f} s")
            if r["samples"] >= 1_000_000 and r["peak_mb"] > TARGET_MB_AT_1E6:
                missed.append(f"at rest, {r['samples']} samples: {r['peak_mb']:.0f} MB > {TARGET_MB_AT_1E6:.0f} MB")
            r = measure("analyse", n, 0, folder)
            rows.append(r)
            print(f"  circling, {r['samples']:>9,} samples: peak {r['peak_mb']:7.1f} MB during the analysis "
                  f"(RSS before it "
                  f"{r['before_mb']:6.1f} MB; simulating the run peaked at {r['setup_peak_mb']:.1f} MB), "
                  f"{r['seconds']:.1f} s, {r['rows']:,} table rows")
            if r["samples"] >= 1_000_000 and r["peak_mb"] > TARGET_MB_AT_1E6:
                missed.append(f"{r['samples']} samples: {r['peak_mb']:.0f} MB > {TARGET_MB_AT_1E6:.0f} MB")
        if len(rows) >= 2:
            a, b = rows[0], rows[-1]
            slope = ((b["peak_mb"] - b["before_mb"]) - (a["peak_mb"] - a["before_mb"])) / (b["samples"] - a["samples"])
            print(f"  the analysis' own share grows by {slope * 1024 * 1024:.0f} bytes per sample "
                  "(the result arrays and the table of 2 observers)")
        big = max(args.samples)
        r = measure("search", big, args.search_windows, folder)
        print(f"pair search, first {r['windows']} windows of the {r['samples']:,}-sample run, both observers: "
              f"peak {r['peak_mb']:.1f} MB (before {r['before_mb']:.1f} MB), {r['seconds']:.1f} s, {r['pairs']} pairs")
    if missed:
        print("MISSED: " + "; ".join(missed))
        sys.exit(1)


if __name__ == "__main__":
    main()
