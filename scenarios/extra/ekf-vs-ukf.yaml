# EKF against UKF on the same sensor: the paper's test 3 geometry (diagonal
# approach at alpha = 80 deg, no yaw rate, V = 1 m/s), with the same
# parameters, noise, detection and tuning as scenarios/diagonal.yaml, and the
# same two initial estimates, [2.5 m, +0.1 rad] and [2.5 m, -0.1 rad].
#
# Both observers use the 4-hemispheres sensor (the paper's O_fk,2), so with
# `electroloc observe ... --runs N` they see identical noise realisations
# (common random numbers): every difference in table2_mc.csv is the filters'.
# The UKF's sigma-point parameters are its documented defaults, written out.
name: ekf-vs-ukf
description: "EKF vs UKF on the 4-hemispheres sensor, test 3 geometry (alpha = 80 deg, psi_dot = 0)"
duration: 14.0       # s
dt: 0.01             # s
seed: 5
conductivity: 0.01   # S/m
tension: 1.0         # V
radius: 0.05         # m
spacing: 1.0         # m
wall_reflection: 1.0
state: {d: 2.97, alpha: 1.3962634015954636}   # m, rad (80 deg)
pose: {x: 0.0, y: 2.97, psi: -0.17453292519943295}
inputs: {V: 1.0, psi_dot: 0.0}
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}   # A
detection: {mode: relative, threshold: 8.0e-4}
convergence: {tol_d: 0.05, tol_alpha: 0.05}   # m, rad
observers:
  - name: EKF2
    sensor: four-hemispheres
    filter: ekf
    initial_estimates: [[2.5, 0.1], [2.5, -0.1]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
  - name: UKF2
    sensor: four-hemispheres
    filter: ukf
    initial_estimates: [[2.5, 0.1], [2.5, -0.1]]
    P0: [1.0, 1.0]
    Q: [1.0e-4, 1.0e-4]
    options: {alpha: 1.0, beta: 2.0, kappa: 1.0}
