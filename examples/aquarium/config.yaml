# The observer configuration for the bench: what an observer knows without
# a true state. The sensor's nominal parameters, its noise, detection, and
# the observers (O_fk,1 on the 2-spheres sensor, as in the paper), with the
# calibration file that `electroloc calibrate` writes. docs/logs.md
# documents every key; they are a scenario's, without its world.
name: bench
description: "Observers for the aquarium bench's 2-spheres sensor"
conductivity: 0.01   # S/m (measured with a conductivity meter)
tension: 1.0         # V
radius: 0.05         # m
spacing: 1.0         # m
wall_reflection: 1.0 # glass
noise: {I: 3.3e-7}   # A, the bench's measured noise
# 5 noise standard deviations, for 3 samples in a row: false detections
# from noise alone become negligible (electroloc warns otherwise).
detection: {mode: sigma, threshold: 5.0, persistence: 3}
convergence: {tol_d: 0.05, tol_alpha: 0.05}
odometry:           # the carriage's odometry noise, for the filters' prediction
  V: {sigma: 0.02}
  psi_dot: {sigma: 0.01}
observers:
  - name: Ofk1
    sensor: two-spheres
    calibration: calibration.yaml
    initial_estimates: [[2.5, 0.5], [2.5, -0.5]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
  - name: Ofk1-raw       # the same observer without the calibration, for comparison
    sensor: two-spheres
    expect_false_detection: true   # uncalibrated on purpose: its I_0 is off, so it 'detects' at once
    initial_estimates: [[2.5, 0.5], [2.5, -0.5]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
