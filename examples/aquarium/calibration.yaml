# electroloc calibration (docs/calibration.md): y = gain * model + offset per channel.
# Written by `electroloc calibrate`; apply it with `calibration: <this file>` in an observer.
electroloc_calibration: 2
sensor: "two-spheres"
provider:
  distribution: "electroloc-two-spheres"
  version: "0.2.0"
fitted:
- "gain"
- "offset"
parameters:
  conductivity: 0.01
  tension: 1.0
  radius: 0.05
  spacing: 1.0
  wall_reflection: 1.0
parameter_se: {}
channels:
  I:
    gain: 1.1097358102036905
    gain_se: 0.0071402711246402505
    offset: -0.0002873628998995488
    offset_se: 2.3548280320403055e-05
free_value:
  value:
    I: 0.003373291862299955
  se:
    I: 1.1044546925478349e-08
covariance:
  unknowns:
  - "gain[I]"
  - "offset[I]"
  matrix:
  - - 5.098347173337135e-05
    - -1.681410915126236e-07
  - - -1.681410915126236e-07
    - 5.545215060482817e-10
far_field:
  samples: 270
  free:
    I: 0.003373310998500781
  free_se:
    I: 2.0083160441856093e-08
  wall_correction:
    I: -3.02900625590983e-08
fit:
  samples: 1151
  reduced_chi2: 1.010445043863876
  residual_rms:
    I: 3.314306292961392e-07
log:
  file: "calibration-log.csv"
  sha256: "4b50c0603265ce8da1dcafeb223661e99f14ef88159e935fd94d4b78f36e242c"
