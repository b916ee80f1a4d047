"""How biased is the calibration's far-field value, and is its standard error right?

Simulates the aquarium bench's calibration run (examples/aquarium/calibration-run.yaml:
exact physics, an amplifier 2 % high with a 2e-7 A offset, 3.3e-7 A of noise) with
``--seeds`` fresh noise seeds, calibrates eq. (6) on each log as `electroloc calibrate`
does, and compares with the truth's own free current (``gain * I_0,exact + offset``):

- the far-field segment's value (the mean of the samples where the model's wall
  signal is below a tenth of the noise, with that signal taken out), and the same
  mean without the correction (what electroloc 0.2.0 reported), and
- the calibrated free value ``gain * g(inf) + offset`` of the joint fit,

each as mean error over the seeds in units of its stated standard error, and the
spread of the errors against the stated standard error (a ratio near 1 says the
stated error is right). The first run builds the exact model's table (2-3 min).

    python benchmarks/calibration_bias.py --seeds 20
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

import electroloc
from electroloc.calibration import calibrate

SCENARIO = "examples/aquarium/calibration-run.yaml"
CONFIG = "examples/aquarium/config.yaml"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=20, help="noise seeds (default 20)")
    args = parser.parse_args()
    base = electroloc.load_scenario(SCENARIO)
    config = electroloc.load_config(CONFIG, sensor="two-spheres")
    exact = electroloc.load_sensor("two-spheres-exact").bind(dict(base.sensor_params("two-spheres")))
    truth_free = 1.02 * float(np.asarray(exact.free_values())[0]) + 2.0e-7
    far_err, far_se, joint_err, joint_se, raw_err = [], [], [], [], []
    start = time.perf_counter()
    for seed in range(args.seeds):
        scenario = electroloc.override(base, {"seed": 1000 + seed})
        log = electroloc.simulate(scenario).log("two-spheres")
        cal = calibrate(log, config, "two-spheres")
        far_err.append(cal.far_field["free"][0] - truth_free)
        far_se.append(cal.far_field["free_se"][0])
        raw_err.append(cal.far_field["free"][0] + cal.far_field["wall_correction"][0] - truth_free)
        joint_err.append(cal.free_value[0] - truth_free)
        joint_se.append(cal.free_value_se[0])
    n = args.seeds
    print(f"{n} seeds in {time.perf_counter() - start:.0f} s; truth's free value {truth_free:.9g} A")
    for name, err, se in (("far-field, uncorrected", raw_err, far_se), ("far-field segment", far_err, far_se),
                          ("calibrated free value", joint_err, joint_se)):
        err, se = np.array(err), float(np.mean(se))
        mean = float(err.mean())
        print(f"{name:22s}: mean error {mean:+.2e} A = {mean / se:+.2f} stated SE "
              f"(+- {1 / math.sqrt(n):.2f} for {n} seeds); spread {err.std(ddof=1):.2e} A = "
              f"{err.std(ddof=1) / se:.2f} x the stated SE {se:.2e} A")


if __name__ == "__main__":
    main()
