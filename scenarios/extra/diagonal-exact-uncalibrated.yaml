# scenarios/extra/diagonal-exact.yaml without the calibration of I_0: the
# observers compare the measured current with eq. (6)'s free current, which
# is 0.25 % (8.3e-6 A) below the exact one, three times the 8e-4 detection
# threshold. The wall is 'detected' at the earliest sample detection can
# latch at, 3 m away: on purpose, so each observer says so
# (expect_false_detection), and the run reports it as a note, not a warning.
name: diagonal-exact-uncalibrated
description: "Test 3: diagonal approach, alpha = 80 deg, psi_dot = 0 (paper Fig. 11) on exact physics, I_0 from eq. (6)"
duration: 14.0       # s
dt: 0.01             # s
seed: 3
conductivity: 0.01   # S/m
tension: 1.0         # V
radius: 0.05         # m
spacing: 1.0         # m
wall_reflection: 1.0
state: {d: 2.97, alpha: 1.3962634015954636}   # m, rad (80 deg)
pose: {x: 0.0, y: 2.97, psi: -0.17453292519943295}   # wall along y = 0
inputs: {V: 1.0, psi_dot: 0.0}
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}   # A
detection: {mode: relative, threshold: 8.0e-4}
# The currents come from the exact solution of Laplace's equation (the
# multipole solver, tabulated), not from the observers' eqs. (6)-(7).
truth: {two-spheres: two-spheres-exact, four-hemispheres: four-hemispheres-exact}
convergence: {tol_d: 0.05, tol_alpha: 0.05}   # m, rad
# The paper's two initial estimates (Sec. IV): [2.5 m, +0.1 rad] and
# [2.5 m, -0.1 rad]. P0, Q as in the other tests; R = diag(noise^2).
observers:
  - name: Ofk1
    sensor: two-spheres
    free_value: model   # eq. (6)'s own I_0, 0.25 % below the exact one
    expect_false_detection: true   # uncalibrated on purpose: detection at once is expected
    initial_estimates: [[2.5, 0.1], [2.5, -0.1]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
  - name: Ofk2
    sensor: four-hemispheres
    free_value: model   # eq. (6)'s own I_0, 0.25 % below the exact one
    expect_false_detection: true   # uncalibrated on purpose: detection at once is expected
    initial_estimates: [[2.5, 0.1], [2.5, -0.1]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
paper_reference:
  Ofk1: {convergence_time: 8.0, convergence_distance: 0.65}
  Ofk2: {convergence_time: 1.1, convergence_distance: 1.3}
