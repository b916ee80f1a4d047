"""The EKF and its driver: exact Kalman filter on a linear problem, batching, wrapping, projection, gating, health."""

from __future__ import annotations

import math

import numpy as np
import pytest

from electroloc import PluginError, metrics
from electroloc.motion import StepInputs, rk4_increment
from electroloc.observers.base import FilterProblem, FilterState, run_filter, wrap_angle
from electroloc.observers.ekf import EKF
from electroloc.plugins import load_observer, load_sensor
from electroloc.scenario import PARAMETER_DEFAULTS, load_scenario
from electroloc.sensor import SymbolicSensor
from electroloc.simulate import simulate

PARAMS = dict(PARAMETER_DEFAULTS)


class LinearSensor(SymbolicSensor):
    """Test-only: two channels linear in the state, so with V = 0 the EKF is the exact KF."""

    name = "linear-test"
    channels = ("y1", "y2")

    def expressions(self, s):
        # Coefficients made of parameters (the only symbols allowed): gamma = 0.01, e = 1, R = 0.05, L = 1.
        return {"y1": s.gamma * s.d + s.e * s.alpha, "y2": s.R * s.d - s.L * s.alpha / 4}

    def domain_expression(self, s):
        return s.d + 100 * s.L  # always inside: the projection never acts


class AngleSensor(SymbolicSensor):
    """Test-only: measures alpha itself, declared angular."""

    name = "angle-test"
    channels = ("theta",)
    angular_channels = ("theta",)

    def expressions(self, s):
        return {"theta": s.alpha + 0 * s.d}

    def domain_expression(self, s):
        return s.d + 100 * s.L


def constant_steps(n: int, V: float, w: float) -> StepInputs:
    full = lambda v: np.full(n, float(v))  # noqa: E731
    return StepInputs(full(V), full(V), full(V), full(w), full(w), full(w))


def linear_problem(seed: int = 7, T: int = 60):
    dt, w = 0.05, 0.2
    Q = np.array([[2e-3, 5e-4], [5e-4, 1e-3]])
    R = np.array([[4e-4, 1e-4], [1e-4, 2.5e-4]])  # correlated, to exercise the whitening
    sensor = LinearSensor().bind(PARAMS)
    problem = FilterProblem(sensor, dt, constant_steps(T - 1, 0.0, w), Q, R)
    H = np.array([[0.01, 1.0], [0.05, -0.25]])
    rng = np.random.default_rng(seed)
    x = np.array([2.0, 0.3])
    ys = []
    for k in range(T):
        if k:
            x = x + np.array([0.0, w * dt]) + rng.multivariate_normal(np.zeros(2), Q * dt)
        ys.append(H @ x + rng.multivariate_normal(np.zeros(2), R))
    return problem, H, np.array(ys)


def textbook_kf(H, Q, R, dt, w, y, x0, P0):
    """The Kalman filter as printed in textbooks: S, solve, Joseph form."""
    x, P = np.array(x0, float), np.array(P0, float)
    xs, Ps, nis = [], [], []
    for k in range(len(y)):
        if k:
            x = x + np.array([0.0, w * dt])
            P = P + Q * dt
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        nu = y[k] - H @ x
        nis.append(nu @ np.linalg.solve(S, nu))
        x = x + K @ nu
        IKH = np.eye(2) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        xs.append(x)
        Ps.append(P)
    return np.array(xs), np.array(Ps), np.array(nis)


@pytest.mark.parametrize("n_runs", [1, 3])
def test_linear_gaussian_matches_exact_kalman_filter(n_runs):
    problem, H, y = linear_problem()
    x0s = np.array([[1.5, 0.0], [2.5, 0.6], [1.0, -0.2]])[:n_runs]
    P0 = np.array([[0.5, 0.1], [0.1, 0.3]])
    res = run_filter(EKF(problem), y, x0s, P0, np.zeros(n_runs, int))
    for i in range(n_runs):
        xs, Ps, nis = textbook_kf(H, problem.Q, problem.R, problem.dt, 0.2, y, x0s[i], P0)
        np.testing.assert_allclose(res.x[:, i], xs, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(res.P[:, i], Ps, rtol=1e-10, atol=1e-14)
        np.testing.assert_allclose(res.nis[:, i], nis, rtol=1e-10, atol=1e-12)
    # The covariance shrinks from P0 to a steady state well below it.
    assert res.P[-1, 0, 0, 0] < 0.1 * P0[0, 0]


def test_filter_plugin_is_registered_and_validates_options():
    assert load_observer("ekf") is EKF
    assert EKF.check_options({}) == {"domain_margin": 0.01}
    assert EKF.check_options({"domain_margin": 0}) == {"domain_margin": 0.0}
    with pytest.raises(ValueError, match="^unknown option 'margin'"):
        EKF.check_options({"margin": 0.1})
    with pytest.raises(ValueError, match="^domain_margin: must be >= 0"):
        EKF.check_options({"domain_margin": -1})


def test_prediction_is_the_rk4_step():
    """The angle-addition form of the prediction equals rk4_increment at the estimate."""
    sensor = load_sensor("two-spheres").bind(PARAMS)
    t = np.arange(11) * 0.1
    steps = StepInputs.sample(lambda tt: (1.0 + 0.3 * np.sin(tt), 0.7 * np.cos(2 * tt)), t[:-1], 0.1)
    ekf = EKF(FilterProblem(sensor, 0.1, steps, np.diag([1e-3, 2e-3]), np.eye(1) * 1e-16))
    alpha = np.array([-2.9, -0.4, 0.0, 0.8, 1.4])
    state = FilterState(np.full(5, 3.0), alpha, np.full(5, 0.2), np.full(5, 0.05), np.full(5, 0.1))
    for k in (0, 4, 9):
        new = ekf.predict(state, k)
        dd, da, f = rk4_increment(alpha, steps.at(k), 0.1)
        np.testing.assert_allclose(new.d, 3.0 + dd, rtol=0, atol=1e-15)
        np.testing.assert_allclose(new.alpha, wrap_angle(alpha + da), rtol=0, atol=1e-15)
        F = np.stack([np.stack([np.ones(5), f], -1), np.stack([np.zeros(5), np.ones(5)], -1)], -2)
        P = F @ state.P @ np.swapaxes(F, -1, -2) + np.diag([1e-3, 2e-3]) * 0.1
        np.testing.assert_allclose(new.P, P, rtol=1e-14, atol=1e-16)


@pytest.fixture(scope="module")
def diagonal():
    sc = load_scenario("scenarios/diagonal.yaml")
    return sc, simulate(sc)


def _problem(sc, spec):
    sensor = load_sensor(spec.sensor).bind(sc.params)
    steps = StepInputs.sample(sc.inputs, sc.times[:-1], sc.dt)
    return FilterProblem(sensor, sc.dt, steps, spec.matrix("Q"), spec.matrix("R"))


def test_ekf_matches_textbook_ekf_on_the_nonlinear_model(diagonal):
    sc, sim = diagonal
    spec = sc.observers[1]  # Ofk2, four-hemispheres
    model = load_sensor(spec.sensor)
    problem = _problem(sc, spec)
    y = sim.measurements[spec.sensor].noisy
    k0, k1 = 830, 1030
    x0 = np.array(spec.initial_estimates[1])
    res = run_filter(EKF(problem), y[k0:k1], x0[None], spec.matrix("P0"), np.array([0]))
    x, P = x0.copy(), spec.matrix("P0")
    Q, R = problem.Q, problem.R
    for k in range(k0, k1):
        if k > k0:
            dd, da, f = rk4_increment(np.array(x[1]), problem.steps.at(k - 1), sc.dt)
            x = np.array([x[0] + dd, wrap_angle(x[1] + da)])
            F = np.array([[1.0, f], [0.0, 1.0]])
            P = F @ P @ F.T + Q * sc.dt
        h, H = model.measure(*x, sc.params), model.jacobian(*x, sc.params)
        S = H @ P @ H.T + R
        K = np.linalg.solve(S, H @ P).T
        x = x + K @ (y[k] - h)
        x[1] = wrap_angle(x[1])
        IKH = np.eye(2) - K @ H
        P = IKH @ P @ IKH.T + K @ R @ K.T
        np.testing.assert_allclose(res.x[k - k0, 0], x, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(res.P[k - k0, 0], P, rtol=1e-8, atol=1e-18)


def test_textbook_ekf_also_ends_ofk1_at_the_mirror_from_plus_point_one(diagonal):
    """The diagonal test's pairing (init +0.1 -> mirror, -0.1 -> truth) is the EKF's, not our update's.

    A textbook EKF (S, solve, Joseph form), written here, on the same noisy
    current from detection to the end, ends where ours does.
    """
    sc, sim = diagonal
    spec = sc.observers[0]  # Ofk1, two-spheres
    model = load_sensor(spec.sensor)
    problem = _problem(sc, spec)
    y = sim.measurements[spec.sensor].noisy
    k0 = 830  # detection at t = 8.30 s
    true_alpha = sim.trajectory.alpha[-1]
    for init, expected in ((0, -true_alpha), (1, true_alpha)):
        x, P = np.array(spec.initial_estimates[init]), spec.matrix("P0")
        for k in range(k0, len(y)):
            if k > k0:
                dd, da, f = rk4_increment(np.array(x[1]), problem.steps.at(k - 1), sc.dt)
                x = np.array([x[0] + dd, wrap_angle(x[1] + da)])
                F = np.array([[1.0, f], [0.0, 1.0]])
                P = F @ P @ F.T + problem.Q * sc.dt
            h, H = model.measure(*x, sc.params), model.jacobian(*x, sc.params)
            S = H @ P @ H.T + problem.R
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (y[k] - h)
            x[1] = wrap_angle(x[1])
            IKH = np.eye(2) - K @ H
            P = IKH @ P @ IKH.T + K @ problem.R @ K.T
        ours = run_filter(EKF(problem), y[k0:], np.array(spec.initial_estimates[init])[None], spec.matrix("P0"),
                          np.array([0]))
        assert abs(wrap_angle(x[1] - expected)) < sc.convergence.tol_alpha
        np.testing.assert_allclose(ours.x[-1, 0], x, rtol=1e-6, atol=1e-9)


def test_batch_run_equals_single_runs(diagonal):
    """Run i of a batch (numpy) equals a single run (floats, math) fed the same data, starts staggered."""
    sc, sim = diagonal
    spec = sc.observers[0]
    ekf = EKF(_problem(sc, spec))
    y = sim.measurements[spec.sensor].noisy
    x0 = np.array([[2.5, 0.1], [2.5, -0.1], [3.0, 1.0]])
    start = np.array([830, 830, 900])
    batch = run_filter(ekf, y, x0, spec.matrix("P0"), start)
    for i in range(3):
        single = run_filter(ekf, y, x0[i:i + 1], spec.matrix("P0"), start[i:i + 1])
        np.testing.assert_allclose(batch.x[:, i], single.x[:, 0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(batch.P[:, i], single.P[:, 0], rtol=1e-7, atol=1e-20)
        np.testing.assert_array_equal(batch.active[:, i], single.active[:, 0])
    # The runs really differ: the two Ofk1 runs end at opposite angles.
    assert np.sign(batch.x[-1, 0, 1]) == -np.sign(batch.x[-1, 1, 1])


def test_wrap_angle():
    values = np.array([math.pi, -math.pi, 3 * math.pi / 2, -3 * math.pi / 2, 0.5, 7.0, -7.0])
    expected = np.array([math.pi, math.pi, -math.pi / 2, math.pi / 2, 0.5, 7.0 - 2 * math.pi, -7.0 + 2 * math.pi])
    np.testing.assert_allclose(wrap_angle(values), expected, rtol=0, atol=1e-15)
    assert [wrap_angle(float(v)) for v in values] == pytest.approx(list(expected), abs=1e-15)
    assert np.all((wrap_angle(np.linspace(-20, 20, 1001)) > -math.pi)
                  & (wrap_angle(np.linspace(-20, 20, 1001)) <= math.pi))
    # Inside values come back bit for bit; -0.0 becomes 0.0; 3 pi and -3 pi go to pi.
    inside = np.array([-3.0, -1e-300, 1.2345678901234567, 3.0])
    assert np.array_equal(wrap_angle(inside), inside) and all(wrap_angle(float(v)) == v for v in inside)
    assert math.copysign(1.0, wrap_angle(-0.0)) == 1.0 and math.copysign(1.0, float(wrap_angle(np.array(-0.0)))) == 1.0
    assert (wrap_angle(3 * math.pi) == pytest.approx(math.pi, abs=1e-15)
            and wrap_angle(-3 * math.pi) == pytest.approx(math.pi, abs=1e-15))


def test_state_and_angular_innovation_are_wrapped():
    sensor = AngleSensor().bind(PARAMS)
    T = 40
    # A yaw rate of 2 rad/s drives alpha across +-pi within the run.
    problem = FilterProblem(sensor, 0.05, constant_steps(T - 1, 0.0, 2.0), np.diag([1e-4, 1e-4]), np.eye(1) * 1e-4)
    truth = wrap_angle(2.5 + 2.0 * 0.05 * np.arange(T))
    res = run_filter(EKF(problem), truth[:, None], np.array([[2.0, 2.5]]), np.diag([1.0, 0.01]), np.array([0]))
    alpha_hat = res.x[:, 0, 1]
    assert np.all((alpha_hat > -math.pi) & (alpha_hat <= math.pi))
    assert np.max(np.abs(wrap_angle(alpha_hat - truth))) < 1e-2  # tracks through the wrap, no 2 pi jumps
    # One update across the cut: estimate -pi + 0.01, measurement pi - 0.01. The wrapped
    # innovation is -0.02 rad, so the estimate moves by a fraction of that, not by ~2 pi.
    ekf = EKF(FilterProblem(sensor, 0.05, constant_steps(1, 0.0, 0.0), np.zeros((2, 2)), np.eye(1) * 1e-4))
    state = FilterState(2.0, -math.pi + 0.01, 1.0, 0.0, 1e-4)
    new = ekf.update(state, [math.pi - 0.01])
    assert abs(wrap_angle(new.alpha - (-math.pi + 0.01)) + 0.01) < 1e-9  # halfway, P_aa = R
    assert new.alpha == pytest.approx(math.pi, abs=1e-9) or new.alpha == pytest.approx(-math.pi, abs=1e-9)


def test_projection_keeps_estimate_in_domain():
    sensor = load_sensor("two-spheres").bind(PARAMS)
    ekf = EKF(FilterProblem(sensor, 0.01, constant_steps(1, 1.0, 0.0), np.zeros((2, 2)), np.eye(1) * 1e-16),
              {"domain_margin": 0.02})
    # Floor: (L/2)|cos alpha| + R + margin = 0.5 |cos alpha| + 0.05 + 0.02.
    assert ekf.project(0.3, 0.0) == pytest.approx(0.57, abs=1e-15)
    assert ekf.project(0.3, math.pi) == pytest.approx(0.57, abs=1e-15)
    assert ekf.project(0.01, math.pi / 2) == pytest.approx(0.07, abs=1e-15)
    assert ekf.project(2.0, 0.3) == 2.0
    np.testing.assert_allclose(ekf.project(np.array([0.3, 0.01, 2.0]), np.array([0.0, math.pi / 2, 0.3])),
                               [0.57, 0.07, 2.0], rtol=0, atol=1e-15)
    # An update that would put the head through the wall: a current far above any the
    # model can give at this distance pulls d_hat down hard; it stops at the floor.
    state = FilterState(0.8, 0.0, 1.0, 0.0, 1e-6)
    I_near = float(sensor.measure(0.56, 0.0)[0])
    new = ekf.update(state, [I_near * 1.01])
    assert new.d == pytest.approx(0.57, abs=1e-12)
    assert float(sensor.margin(new.d, new.alpha)) == pytest.approx(0.02, abs=1e-12)


def test_detection_thresholds():
    I0, sigma = 3.3e-3, 1e-8
    series = I0 * np.array([1.0, 1 + 5e-4, 1 - 7.9e-4, 1 - 8.1e-4, 1.0, 1 + 2e-3])
    assert metrics.detection_index(series, I0, 8e-4, "relative") == 3
    assert metrics.detection_index(series, I0, 3e-3, "relative") == 6  # never: T
    noisy = I0 + sigma * np.array([0.0, 3.0, -4.9, 5.1, 0.0])
    assert metrics.detection_index(noisy, I0, 5.0, "sigma", sigma) == 3
    assert metrics.detection_index(noisy, I0, 2.0, "sigma", sigma) == 1
    batch = np.stack([series[:5], noisy], axis=1)
    np.testing.assert_array_equal(metrics.detection_index(batch, I0, 1e-6, "relative"), [1, 1])
    with pytest.raises(ValueError, match="non-zero free value"):
        metrics.detection_index(series, 0.0, 8e-4, "relative")


def test_gating_freezes_estimate_before_detection_and_latches(diagonal):
    sc, sim = diagonal
    spec = sc.observers[0]
    ekf = EKF(_problem(sc, spec))
    y = sim.measurements[spec.sensor].noisy.copy()
    I0 = load_sensor(spec.sensor).free_values(sc.params)[0]
    # After detection the current returns to I_0 for a while: the gate stays open.
    k_det = int(metrics.detection_index(y[:, 0], I0, 8e-4, "relative"))
    assert k_det == 830
    y[k_det + 5:k_det + 50, 0] = I0
    start = metrics.detection_index(y[:, 0], I0, 8e-4, "relative")
    x0, P0 = np.array([[2.5, 0.1]]), spec.matrix("P0")
    res = run_filter(ekf, y, x0, P0, np.atleast_1d(start))
    assert np.all(res.x[:k_det, 0] == x0[0])
    assert np.all(res.P[:k_det, 0] == P0)
    assert not res.active[:k_det].any() and res.active[k_det:].all()
    assert np.all(np.abs(np.diff(res.x[k_det:k_det + 60, 0, 0])) > 0)  # it keeps estimating
    assert res.x[k_det, 0, 0] != 2.5


def test_divergence_is_flagged_not_silent_nan(diagonal):
    sc, sim = diagonal
    spec = sc.observers[1]
    ekf = EKF(_problem(sc, spec))
    y = np.repeat(sim.measurements[spec.sensor].noisy[:, None, :], 2, axis=1)
    y[900, 0, 1] = np.inf  # run 0 gets a corrupt sample; run 1 does not
    res = run_filter(ekf, y, np.array([[2.5, 0.1], [2.5, 0.1]]), spec.matrix("P0"), np.array([830, 830]))
    assert np.isfinite(res.x).all() and np.isfinite(res.P).all()
    np.testing.assert_array_equal(res.diverged[:, 0], np.arange(len(y)) >= 900)
    assert not res.diverged[:, 1].any()
    assert np.all(res.x[900:, 0] == res.x[899, 0])  # frozen at its last healthy state
    np.testing.assert_allclose(res.x[:900, 0], res.x[:900, 1], rtol=0, atol=0)
    # A covariance that is not positive definite is caught at the first update (single-run path).
    bad = run_filter(ekf, y[:, 1], np.array([[2.5, 0.1]]), np.array([[-1.0, 0.0], [0.0, 1.0]]), np.array([830]))
    assert bad.diverged[830:, 0].all() and not bad.diverged[:830, 0].any()
    assert np.all(bad.x[:, 0] == [2.5, 0.1])


def test_a_missing_measurement_is_predicted_through_not_flagged(diagonal):
    sc, sim = diagonal
    spec = sc.observers[1]
    ekf = EKF(_problem(sc, spec))
    y = np.repeat(sim.measurements[spec.sensor].noisy[:, None, :], 2, axis=1)
    y[900, 0, 1] = np.nan  # run 0 misses one channel of one sample (a NaN cell in a log)
    res = run_filter(ekf, y, np.array([[2.5, 0.1], [2.5, 0.1]]), spec.matrix("P0"), np.array([830, 830]))
    assert not res.diverged.any()
    # At 900 run 0 is the prediction from 899 without an update, so it differs from run 1 there...
    manual = ekf.predict(FilterState(*(float(v) for v in (res.x[899, 0, 0], res.x[899, 0, 1], res.P[899, 0, 0, 0],
                                                           res.P[899, 0, 0, 1], res.P[899, 0, 1, 1]))), 899)
    assert (res.x[900, 0, 0] == pytest.approx(manual.d, rel=1e-12)
            and res.P[900, 0, 0, 0] == pytest.approx(manual.P_dd, rel=1e-12))
    assert res.P[900, 0, 0, 0] > res.P[900, 1, 0, 0]  # no information came in
    np.testing.assert_array_equal(res.x[:900, 0], res.x[:900, 1])


def test_bound_sensor_matches_model():
    for name in ("two-spheres", "four-hemispheres"):
        model = load_sensor(name)
        bound = model.bind(PARAMS)
        d, a = np.array([0.9, 1.5, 3.0]), np.array([0.2, -1.3, 2.9])
        g, J = bound.measure_and_jacobian(d, a)
        np.testing.assert_allclose(g, model.measure(d, a, PARAMS), rtol=1e-13, atol=0)
        np.testing.assert_allclose(J, model.jacobian(d, a, PARAMS), rtol=1e-12, atol=1e-25)
        for i in range(3):
            scalar = np.array(bound.fused_scalar(float(d[i]), float(a[i])), dtype=float)
            np.testing.assert_allclose(scalar, np.concatenate([g[i], J[i].ravel()]), rtol=1e-13, atol=1e-25)
        # Finite differences of the fused Jacobian.
        h = 1e-6
        fd_d = (bound.measure(d + h, a) - bound.measure(d - h, a)) / (2 * h)
        fd_a = (bound.measure(d, a + h) - bound.measure(d, a - h)) / (2 * h)
        np.testing.assert_allclose(J[..., 0], fd_d, rtol=1e-6, atol=1e-14)
        np.testing.assert_allclose(J[..., 1], fd_a, rtol=1e-6, atol=1e-14)


@pytest.mark.parametrize("sensor", ["two-spheres", "four-hemispheres"])
@pytest.mark.parametrize("sigma", [1e-8, 1e-10, 1e-12, 1e-13])
def test_update_stays_exact_at_small_noise(sensor, sigma):
    """The Joseph update against a 50-digit textbook update (S, Joseph form).

    With one channel and small noise the textbook float expression loses
    most of its digits (the new P is the small difference of large numbers);
    the update must not, and P must stay positive definite.
    """
    import mpmath as mp

    from electroloc.motion import StepInputs

    params = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}
    bound = load_sensor(sensor).bind(params)
    m = len(bound.channels)
    steps = StepInputs(*(np.zeros(3) for _ in range(6)))
    R = np.eye(m) * sigma**2
    ekf = EKF(FilterProblem(bound, 0.01, steps, np.eye(2) * 1e-4, R))
    with mp.workdps(50):
        for d, a, P in [(1.6, 1.2, [[1.0, 0.0], [0.0, 1.0]]), (1.5, 1.39, [[1e-6, 2e-7], [2e-7, 1e-6]])]:
            out = bound.fused_scalar(d, a)
            y = [out[j] + 3 * sigma for j in range(m)]
            new = ekf.update(FilterState(d, a, P[0][0], P[0][1], P[1][1]), y)
            H = mp.matrix([[out[m + 2 * j], out[m + 2 * j + 1]] for j in range(m)])
            Pm, Rm = mp.matrix(P), mp.matrix(R.tolist())
            S = H * Pm * H.T + Rm
            K = Pm * H.T * S**-1
            IKH = mp.eye(2) - K * H
            ref = np.array((IKH * Pm * IKH.T + K * Rm * K.T).tolist(), dtype=float)
            got = np.array([[new.P_dd, new.P_da], [new.P_da, new.P_aa]])
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=0)
            assert new.healthy()
            # The innovation as the filter sees it (y - g rounds at 1e-19 A).
            nu = mp.matrix([mp.mpf(y[j] - out[j]) for j in range(m)])
            assert new.nis == pytest.approx(float((nu.T * S**-1 * nu)[0]), rel=1e-10)


def test_a_single_run_that_overflows_is_flagged_diverged_as_in_a_batch(diagonal):
    """The single-run path computes with Python floats, which raise (OverflowError) where numpy gives inf:
    the run is flagged diverged and frozen, as the batch path does, never a traceback."""
    sc, sim = diagonal
    spec = sc.observers[0]
    ekf = EKF(_problem(sc, spec))
    y = sim.measurements[spec.sensor].noisy[:50]
    x0 = np.array([[1e160, 0.1]])
    single = run_filter(ekf, y, x0, spec.matrix("P0"), np.array([0]))
    batch = run_filter(ekf, y, np.repeat(x0, 2, axis=0), spec.matrix("P0"), np.array([0, 0]))
    assert single.diverged[-1, 0] and batch.diverged[-1].all()
    np.testing.assert_array_equal(single.x[-1, 0], x0[0])  # frozen at its last healthy state


def test_a_plugin_error_in_a_single_run_is_raised_not_taken_for_divergence(diagonal):
    """Only arithmetic (overflow, division by zero, math domain) counts as divergence; any other error is
    a fault to report, on the single-run path as on the batch path."""
    sc, sim = diagonal
    spec = sc.observers[0]

    class Faulty(EKF):
        def update(self, state, y):
            raise ValueError("the plugin's own mistake")

    y = sim.measurements[spec.sensor].noisy[:5]
    for batch in (False, True):
        # One line naming the filter (a PluginError), the original exception chained for --debug.
        with pytest.raises(PluginError, match=r"^filter Faulty failed in update\(\): ValueError: the plugin's own "
                                              r"mistake$") as info:
            run_filter(Faulty(_problem(sc, spec)), y, np.array([[2.5, 0.1]]), spec.matrix("P0"), np.array([0]),
                       batch=batch)
        assert isinstance(info.value.__cause__, ValueError)
