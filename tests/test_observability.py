"""Observability: Lie-derivative ranks, Fisher information, symmetries and the pair search.

Numbers checked here are derived independently of the code: Lie
derivatives of toy sensors written out by hand, singular values of
matrices whose SVD is obvious, a Fisher information rebuilt from finite
differences of the real integrator, and the paper's findings (Sec. IV-A).
"""

from __future__ import annotations

import math
import sys
from importlib import metadata

import numpy as np
import pandas as pd
import pytest
import sympy as sp
from click.testing import CliRunner

from conftest import PAPER_SCENARIOS, SCENARIOS
from electroloc import PluginError, ScenarioError, SymbolicSensor, plugins
from electroloc.cli import main
from electroloc.motion import StepInputs, integrate
from electroloc.motion import wrap_angle as wrap
from electroloc.observability import (
    GAP_LIMIT,
    PRACTICAL_ALPHA,
    PRACTICAL_D_FRACTION,
    FisherResult,
    WindowPaths,
    _grid_starts,
    _lowest_valid_distance,
    analyse,
    exact_rank,
    fisher_along,
    fisher_information,
    gap_of,
    input_derivatives,
    lie_matrix,
    output_gap,
    practical_observability,
    rank_along,
    scaled_rank,
    search_window,
    stabiliser,
    windowed_fim,
)
from electroloc.scenario import load_scenario
from electroloc.sensor import symbols
from electroloc.simulate import simulate
from electroloc.symmetry import find_symmetries, zero_runs

PARAMS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}


# --------------------------------------------------------------- toy sensors
class QuadraticToy(SymbolicSensor):
    """g = d + 3 alpha^2: even in alpha, with hand-derivable Lie derivatives."""

    name = "toy-quadratic"
    channels = ("y",)

    def expressions(self, s):
        return {"y": s.d + 3 * s.alpha**2}


class CosineToy(SymbolicSensor):
    """g = d cos(alpha): for the second-order (input-derivative) terms."""

    name = "toy-cosine"
    channels = ("y",)

    def expressions(self, s):
        import sympy as sp

        return {"y": s.d * sp.cos(s.alpha)}


class ChiralToy(SymbolicSensor):
    """g = [cos(alpha)/d, sin(alpha)/d]: sees the full angle, so no symmetry at all."""

    name = "toy-chiral"
    channels = ("c", "s")

    def expressions(self, s):
        import sympy as sp

        return {"c": sp.cos(s.alpha) / s.d, "s": sp.sin(s.alpha) / s.d}


class ThreeFoldToy(SymbolicSensor):
    """g = [d + cos(3 alpha), sin(3 alpha)]: invariant under exactly two maps, the 1/3 turns."""

    name = "toy-threefold"
    channels = ("c", "s")

    def expressions(self, s):
        import sympy as sp

        return {"c": s.d + sp.cos(3 * s.alpha), "s": sp.sin(3 * s.alpha)}


class FlatSensor(SymbolicSensor):
    """A current that depends on d only: the angle is invisible to it."""

    name = "flat"
    channels = ("I",)

    def expressions(self, s):
        return {"I": 2 * 3.141592653589793 * s.gamma * s.R * s.e * (1 + s.R / s.L - s.k * s.R / (2 * s.d))}


def _symbolic_equal(a, b) -> bool:
    return sp.simplify(a - b) == 0


# ---------------------------------------------------------- the Lie derivatives
def test_first_order_matrix_matches_hand_derivation():
    s = symbols()
    lie = lie_matrix(QuadraticToy(), 1)
    # g = d + 3a^2; L_f g = -V cos(a) + 6 a psi_dot.
    expected = sp.Matrix([[1, 6 * s.alpha], [0, s.V * sp.sin(s.alpha) + 6 * s.psi_dot]])
    assert lie.matrix.shape == (2, 2)
    assert all(_symbolic_equal(lie.matrix[i, j], expected[i, j]) for i in range(2) for j in range(2))
    assert lie.inputs == (("V", 0), ("psi_dot", 0))
    # The compiled form agrees with the hand formula at arbitrary numbers.
    d, a, V, w = np.array([2.0, 3.0]), np.array([0.3, -1.1]), np.array([1.0, 0.5]), np.array([0.2, -0.7])
    O = lie.evaluate(d, a, {("V", 0): V, ("psi_dot", 0): w}, PARAMS)
    np.testing.assert_allclose(O[:, 0, :], np.stack([np.ones(2), 6 * a], -1), rtol=1e-14)
    np.testing.assert_allclose(O[:, 1, :], np.stack([np.zeros(2), V * np.sin(a) + 6 * w], -1), rtol=1e-14)


def test_second_order_includes_input_derivatives():
    s = symbols()
    lie = lie_matrix(CosineToy(), 2)
    Vd, wd = sp.Symbol("V_d1", real=True), sp.Symbol("psi_dot_d1", real=True)
    d, a, V, w = s.d, s.alpha, s.V, s.psi_dot
    # By hand: L1 = -V cos^2 a - d w sin a;
    # L2 = dL1/dd * (-V cos a) + dL1/da * w + dL1/dV * V' + dL1/dw * w'
    #    = (w sin a V cos a) + (2 V cos a sin a - d w cos a) w - cos^2 a V' - d sin a w'.
    L2 = w * sp.sin(a) * V * sp.cos(a) + (2 * V * sp.cos(a) * sp.sin(a) - d * w * sp.cos(a)) * w \
        - sp.cos(a) ** 2 * Vd - d * sp.sin(a) * wd
    expected_rows = [
        [sp.cos(a), -d * sp.sin(a)],
        [-w * sp.sin(a), 2 * V * sp.cos(a) * sp.sin(a) - d * w * sp.cos(a)],
        [sp.diff(L2, d), sp.diff(L2, a)],
    ]
    assert lie.matrix.shape == (3, 2)
    for i, row in enumerate(expected_rows):
        for j, entry in enumerate(row):
            assert _symbolic_equal(lie.matrix[i, j], entry), (i, j)
    assert set(lie.inputs) == {("V", 0), ("psi_dot", 0), ("V", 1), ("psi_dot", 1)}
    assert list(lie.row_order) == [0, 1, 2]


def test_order_below_one_is_rejected():
    with pytest.raises(ScenarioError, match="observability.order: must be an integer >= 1, got 0"):
        lie_matrix(QuadraticToy(), 0)


def test_sensor_without_alpha_is_a_clear_error():
    with pytest.raises(PluginError, match="sensor 'flat': no channel depends on alpha"):
        lie_matrix(FlatSensor(), 1)


# ------------------------------------------------------------------- the rank
def test_rank_drops_at_alpha_zero_without_yaw_and_is_full_with_yaw():
    lie = lie_matrix(QuadraticToy(), 1)
    a = np.array([0.0, 0.0])
    w = np.array([0.0, 0.3])
    O = lie.evaluate(np.array([2.0, 2.0]), a, {("V", 0): np.ones(2), ("psi_dot", 0): w}, PARAMS)
    r = scaled_rank(O, np.ones(2), np.ones(2), 1e-6)
    # O = [[1, 0], [0, 6 w]]: singular values {1, 0} then {1.8, 1}.
    assert list(r.rank) == [1, 2]
    np.testing.assert_allclose(r.sigma_max, [1.0, 1.8], rtol=1e-14)
    np.testing.assert_allclose(r.sigma_min, [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(r.tol, [1e-6, 1.8e-6], rtol=1e-14)
    assert r.cond[0] == np.inf and r.cond[1] == pytest.approx(1.8)
    # Weakest direction: alpha without yaw, d with it (its singular value is 1 < 1.8).
    np.testing.assert_allclose([r.weak_d[0], r.weak_alpha[0]], [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose([r.weak_d[1], r.weak_alpha[1]], [1.0, 0.0], atol=1e-15)
    # And exactly, with d, V and the parameters left symbolic:
    assert exact_rank(lie, 0) == 1


def test_scaling_of_rows_and_columns():
    # O = diag(2, 1e-3); noise 2 on row 0 and time_scale 10 on row 1 (order 1),
    # d_ref = 1, alpha_ref = 0.5: scaled = diag(2/2 * 1, 1e-3 * 10 * 0.5) = diag(1, 5e-3).
    O = np.array([[[2.0, 0.0], [0.0, 1e-3]]])
    r = scaled_rank(O, np.array([1 / 2.0, 10.0]), np.array([1.0, 0.5]), 1e-2)
    np.testing.assert_allclose([r.sigma_max[0], r.sigma_min[0]], [1.0, 5e-3], rtol=1e-14)
    assert r.rank[0] == 1  # 5e-3 < 1e-2 * 1
    r = scaled_rank(O, np.array([1 / 2.0, 10.0]), np.array([1.0, 0.5]), 1e-3)
    assert r.rank[0] == 2


def test_input_derivatives_are_exact_for_a_linear_input():
    t = np.linspace(0.0, 2.0, 21)
    u = input_derivatives(t, 1.0 + 0.0 * t, 0.5 * t - 0.2, 2)
    np.testing.assert_allclose(u[("psi_dot", 1)], 0.5, rtol=1e-12)
    np.testing.assert_allclose(u[("psi_dot", 2)], 0.0, atol=1e-12)
    np.testing.assert_allclose(u[("V", 1)], 0.0, atol=1e-12)  # rounding of the spacing only


# ------------------------------------------------------------------ symmetries
def test_symmetry_finder_on_models_with_none_and_with_two():
    assert find_symmetries(ChiralToy()) == ()
    found = find_symmetries(ThreeFoldToy())
    assert [s.label for s in found] == ["alpha -> alpha + 2*pi/3", "alpha -> alpha + 4*pi/3"]
    # A rotation changes cos(alpha), hence d_dot: consistent only when V == 0.
    assert [s.required_zero for s in found] == [("V",), ("V",)]


def test_symmetries_of_the_paper_sensors():
    two = find_symmetries(plugins.load_sensor("two-spheres"))
    # I depends on cos^2 and sin^2 only: the three maps of the Klein group.
    assert {s.label: s.required_zero for s in two} == {
        "alpha -> -alpha": ("psi_dot",),  # the paper's mirror, while psi_dot == 0
        "alpha -> pi - alpha": ("V", "psi_dot"),
        "alpha -> alpha + pi": ("V",),
    }
    # The differences are odd in alpha and swap under pi - alpha: no symmetry.
    assert find_symmetries(plugins.load_sensor("four-hemispheres")) == ()


def test_zero_runs_are_maximal_and_of_positive_length():
    t = np.arange(0, 10.01, 0.5)
    w = np.where(t < 4, 0.0, np.sin(t - 4.0))  # zero until 4 s, then a sine with zeros near 7.1 s
    runs = zero_runs(t, {"psi_dot": w, "V": np.ones_like(t)}, ("psi_dot",))
    assert runs == [(0, 8)]  # t = 0 .. 4.0 inclusive; isolated zero crossings are no window
    assert zero_runs(t, {"psi_dot": w, "V": np.ones_like(t)}, ("V", "psi_dot")) == []


# ------------------------------------------------------------------- the search
def _window(name: str, start: float, length: float = 1.0):
    sc = load_scenario(SCENARIOS / f"{name}.yaml")
    tr = simulate(sc).trajectory
    steps = StepInputs.sample(sc.inputs, tr.t[:-1], sc.dt)
    first = int(round(start / sc.dt))
    n = int(round(length / sc.dt))
    paths = WindowPaths.build(tr.alpha[first:first + n + 1] - tr.alpha[first], steps.at(slice(first, first + n)), sc.dt)
    return sc, tr, paths, first


def test_window_paths_match_the_integrator():
    sc, tr, paths, first = _window("slalom", 5.0)
    # From a different state than the trajectory's: integrate eq. (8) afresh.
    shifted = lambda t: sc.inputs(t + tr.t[first])  # noqa: E731
    ref = integrate(shifted, tr.t[first:first + 101] - tr.t[first], 1.7, -0.4)
    d, alpha, A = paths.path(1.7, -0.4)
    np.testing.assert_allclose(d, ref.d, rtol=0, atol=1e-12)
    np.testing.assert_allclose(alpha, ref.alpha, rtol=0, atol=1e-12)
    # d d_k / d alpha_0 by central differences of the integrator.
    h = 1e-6
    up = integrate(shifted, ref.t, 1.7, -0.4 + h).d
    down = integrate(shifted, ref.t, 1.7, -0.4 - h).d
    np.testing.assert_allclose(A, (up - down) / (2 * h), rtol=0, atol=1e-8)


def test_output_gap_in_blocks_equals_the_gap_of_whole_outputs():
    sc, tr, paths, first = _window("slalom", 5.0)
    model = plugins.load_sensor("four-hemispheres")
    sigma = np.array([sc.noise[c] for c in model.channels])
    p1, p2 = paths.path(1.7, -0.4)[:2], paths.path(1.75, -0.35)[:2]
    whole = gap_of(model.measure(*p1, sc.params), model.measure(*p2, sc.params), sigma)
    assert output_gap(model, sc.params, sigma, p1, p2, chunk=7) == pytest.approx(float(whole), rel=1e-12)


def test_search_rediscovers_the_mirror_without_being_told():
    sc, tr, paths, first = _window("diagonal", 6.0)
    model = plugins.load_sensor("two-spheres")
    sigma = np.array([sc.noise["I"]])
    x1 = np.array([tr.d[first], tr.alpha[first]])
    refs = np.ones(2)
    d_low = _lowest_valid_distance(model, sc.params)
    # The starts come from a grid, none of them at the mirror state.
    y1 = model.measure(*paths.path(*x1)[:2], sc.params)
    lo, hi = np.array([d_low, x1[1] - np.pi]), np.array([2 * x1[0] + 1, x1[1] + np.pi])
    starts = _grid_starts(model, sc.params, sigma, y1, paths, x1, lo, hi, refs, 0.2, 8)
    mirror = np.array([x1[0], -x1[1]])
    assert min(np.linalg.norm(z - mirror) for z in starts) > 0.02
    d2, a2, gap = search_window(model, sc.params, sigma, tuple(x1), paths, refs, 0.2, 8, d_low)
    assert d2 == pytest.approx(x1[0], abs=1e-6)
    assert a2 == pytest.approx(-x1[1], abs=1e-6)
    assert gap < 1e-6


def test_search_respects_the_excluded_ball():
    # Perpendicular, far from the wall: Ofk1's best match lies on the ball.
    sc, tr, paths, first = _window("perpendicular", 0.0)
    model = plugins.load_sensor("two-spheres")
    x1 = (tr.d[first], tr.alpha[first])
    for sep in (0.2, 0.35):
        d2, a2, gap = search_window(model, sc.params, np.array([1e-8]), x1, paths, np.ones(2), sep, 8,
                                    _lowest_valid_distance(model, sc.params))
        assert math.hypot(d2 - x1[0], a2 - x1[1]) == pytest.approx(sep, rel=1e-9)
        assert gap > 0


def test_stabiliser_keeps_the_symmetries_that_hold_and_fix_the_state():
    by_label = {sym.label: sym for sym in find_symmetries(plugins.load_sensor("two-spheres"))}
    mirror, flip, turn = by_label["alpha -> -alpha"], by_label["alpha -> pi - alpha"], by_label["alpha -> alpha + pi"]
    syms = (mirror, flip, turn)
    assert stabiliser(syms, (2.0, 0.0), [True, True, True]) == (mirror.map,)
    assert stabiliser(syms, (2.0, np.pi), [True, False, False]) == (mirror.map,)
    assert stabiliser(syms, (2.0, -np.pi / 2), [True, True, True]) == (flip.map,)
    assert stabiliser(syms, (2.0, 0.0), [False, True, True]) == ()  # the mirror's condition fails on the window
    assert stabiliser(syms, (2.0, 0.3), [True, True, True]) == ()  # a rotation by pi fixes no angle


def test_a_mirror_tie_is_decided_by_the_rule_not_by_the_optimiser(monkeypatch):
    # Perpendicular, Ofk1, first window: alpha1 = 0 is the mirror's fixed point,
    # so (d2, alpha2) and (d2, -alpha2) match X1's output equally well.
    from electroloc.observability import pairs as pairs_module

    sc, tr, paths, first = _window("perpendicular", 0.0)
    model = plugins.load_sensor("two-spheres")
    sigma = np.array([sc.noise["I"]])
    x1 = (float(tr.d[first]), float(tr.alpha[first]))
    assert x1[1] == 0.0
    maps = stabiliser(find_symmetries(model), x1, [True, False, False])
    args = (model, sc.params, sigma, x1, paths, np.ones(2), 0.2, 8, _lowest_valid_distance(model, sc.params))
    found = search_window(*args, maps)
    assert found[1] > 0  # the documented representative: alpha2 - alpha1 in [0, pi]
    # One start per basin: no start is the mirror image of another.
    y1 = model.measure(*paths.path(*x1)[:2], sc.params)
    lo, hi = np.array([args[-1], -np.pi]), np.array([2 * x1[0] + 1, np.pi])
    starts = _grid_starts(model, sc.params, sigma, y1, paths, np.array(x1), lo, hi, np.ones(2), 0.2, 8, maps)
    assert all(np.linalg.norm(a - b * np.array([1, -1])) > 1e-6 for i, a in enumerate(starts) for b in starts[i + 1:])
    # The other image is exactly as good: a tie only a rule can break.
    d2, a2 = paths.path(found[0], -found[1])[:2]
    assert gap_of(y1, model.measure(d2, a2, sc.params), sigma) == pytest.approx(found[2], rel=1e-9)
    # An optimiser that only ever lands in the other basin (every start on the
    # negative side) changes nothing: the symmetry's image is a candidate too.
    original = pairs_module._grid_starts
    monkeypatch.setattr(pairs_module, "_grid_starts",
                        lambda *a, **k: [np.array([z[0], -abs(z[1])]) for z in original(*a)])
    again = search_window(*args, maps)
    assert again[0] == pytest.approx(found[0], abs=1e-6) and again[1] == pytest.approx(found[1], abs=1e-6)


# ------------------------------------------------------------ Fisher information
def test_fisher_information_matches_finite_differences_of_the_integrator():
    sc, tr, paths, first = _window("slalom", 6.0, length=0.5)
    model = plugins.load_sensor("four-hemispheres")
    sigma = np.array([sc.noise[c] for c in model.channels])
    n = 50
    t_win = tr.t[first:first + n + 1] - tr.t[first]
    shifted = lambda t: sc.inputs(t + tr.t[first])  # noqa: E731
    x0 = np.array([tr.d[first], tr.alpha[first]])
    # Independent: J by central differences of integrate() + measure().
    cols = []
    for j, h in enumerate((1e-6, 1e-7)):
        e = np.zeros(2)
        e[j] = h
        up = integrate(shifted, t_win, *(x0 + e))
        dn = integrate(shifted, t_win, *(x0 - e))
        cols.append((model.measure(up.d, up.alpha, sc.params) - model.measure(dn.d, dn.alpha, sc.params)) / (2 * h))
    J = np.stack(cols, axis=-1) / sigma[None, :, None]  # (n+1, m, 2)
    fim = np.einsum("kmi,kmj->ij", J, J)
    expected_crb = np.sqrt(np.diag(np.linalg.inv(fim)))
    # The code's, on the same window: d_ref = 2 m, alpha_ref = 0.5 rad.
    refs = np.array([2.0, 0.5])
    H = model.jacobian(tr.d[first:first + n + 1], tr.alpha[first:first + n + 1], sc.params)
    steps = StepInputs.sample(sc.inputs, tr.t[first:first + n], sc.dt)
    from electroloc.motion import rk4_increment

    _, _, a = rk4_increment(tr.alpha[first:first + n], steps, sc.dt)
    res = fisher_information(H, a, sigma, n, refs, 1e-6)
    scaled = fim * np.outer(refs, refs)
    eig = np.linalg.eigvalsh(scaled)
    assert res.eig_min[0] == pytest.approx(eig[0], rel=1e-5)
    assert res.eig_max[0] == pytest.approx(eig[1], rel=1e-5)
    assert res.crb_d[0] == pytest.approx(expected_crb[0], rel=1e-5)
    assert res.crb_alpha[0] == pytest.approx(expected_crb[1], rel=1e-5)
    # Only one full window fits in n + 1 samples: the rest are empty.
    assert np.isnan(res.crb_d[1:]).all()


def _direct_fim(H, transition, sigma, n, starts):
    """The windowed FIM entries summed term by term, each window from its own origin (no cumulative sums)."""
    idx = starts[:, None] + np.arange(n + 1)
    hd, ha = H[idx, :, 0] / sigma, H[idx, :, 1] / sigma  # (k, n+1, m)
    shift = np.concatenate([np.zeros((len(starts), 1)), np.cumsum(transition[starts[:, None] + np.arange(n)], axis=1)],
                           axis=1)
    ja = hd * shift[..., None] + ha
    return np.stack([np.sum(hd * hd, (1, 2)), np.sum(hd * ja, (1, 2)), np.sum(ja * ja, (1, 2))], axis=1)


def _relative_error(F, ref):
    return float(np.max(np.abs(F - ref) / np.linalg.norm(ref, axis=1, keepdims=True)))


def test_cumulative_fim_equals_the_direct_windowed_sum():
    rng = np.random.default_rng(11)
    N, n, m = 700, 23, 3
    H = rng.normal(size=(N, m, 2)) * np.array([2e-8, 5e-9])
    transition = rng.uniform(-0.02, 0.03, N - 1)
    sigma = np.array([1e-8, 2e-8, 1e-8])
    starts = np.arange(N - n)
    ref = _direct_fim(H, transition, sigma, n, starts)
    # Several blocks (4 windows' length = 92 windows each), and one block for the whole run.
    for block in (1, 10**6):
        F = windowed_fim(H, transition, sigma, n, block_windows=block)
        assert F.shape == (N - n, 3)
        assert _relative_error(F, ref) < 1e-12
    # The bounds follow from those sums: rebuilt here with numpy's inverse.
    refs = np.array([2.0, 0.5])
    res = fisher_information(H, transition, sigma, n, refs, 1e-6, block_windows=1)
    fim = np.stack([np.stack([ref[:, 0], ref[:, 1]], -1), np.stack([ref[:, 1], ref[:, 2]], -1)], -2)
    inv = np.linalg.inv(fim)
    np.testing.assert_allclose(res.crb_d[: N - n], np.sqrt(inv[:, 0, 0]), rtol=1e-10)
    np.testing.assert_allclose(res.crb_alpha[: N - n], np.sqrt(inv[:, 1, 1]), rtol=1e-10)
    np.testing.assert_allclose(res.eig_max[: N - n], np.linalg.eigvalsh(fim * np.outer(refs, refs))[:, 1], rtol=1e-12)
    assert np.isnan(res.crb_d[N - n:]).all() and np.isnan(res.eig_min[N - n:]).all()


@pytest.mark.slow
def test_blockwise_fim_keeps_its_digits_over_a_million_samples():
    # A long run whose A (the integral of ddelta_d/dalpha) drifts to 8e3 m/rad:
    # one origin for the whole run would lose most of the digits.
    rng = np.random.default_rng(12)
    N, n = 10**6, 100
    t = np.arange(N) * 0.01
    H = np.stack([1.0 + 0.5 * np.sin(t / 7) + 0.1 * rng.standard_normal(N),
                  0.3 * np.cos(t / 3) + 0.1 * rng.standard_normal(N)], -1)[:, None, :]
    transition = 0.01 * (0.8 + 0.2 * np.sin(t[:-1] / 50))
    sigma = np.ones(1)
    starts = np.concatenate([np.arange(0, N - n, 997), np.arange(N - n - 5, N - n)])  # to the very last window
    ref = _direct_fim(H, transition, sigma, n, starts)
    assert _relative_error(windowed_fim(H, transition, sigma, n)[starts], ref) < 1e-12
    # The same cumulative sums with a single origin: the scheme is what keeps the digits.
    assert _relative_error(windowed_fim(H, transition, sigma, n, block_windows=N)[starts], ref) > 1e-6


def test_fisher_along_a_trajectory_equals_the_whole_array_form():
    sc = load_scenario(SCENARIOS / "slalom.yaml")
    tr = simulate(sc).trajectory
    model = plugins.load_sensor("four-hemispheres")
    sigma = np.array([sc.noise[c] for c in model.channels])
    steps = StepInputs.sample(sc.inputs, tr.t[:-1], sc.dt)
    from electroloc.motion import rk4_increment

    _, _, a = rk4_increment(tr.alpha[:-1], steps, sc.dt)
    H = model.jacobian(tr.d, tr.alpha, sc.params)
    whole = fisher_information(H, a, sigma, 100, np.ones(2), 1e-6, block_windows=10**6)
    blocks = fisher_along(model, sc.params, tr, steps, sc.dt, sigma, 100, np.ones(2), 1e-6, block_windows=1)
    for name in ("eig_min", "eig_max", "crb_d", "crb_alpha"):
        np.testing.assert_allclose(getattr(blocks, name), getattr(whole, name), rtol=1e-9, equal_nan=True)


@pytest.mark.slow
def test_rank_along_in_blocks_equals_one_evaluation():
    lie = lie_matrix(plugins.load_sensor("four-hemispheres"), 2)
    rng = np.random.default_rng(3)
    n = 101
    d, a = rng.uniform(1.0, 3.0, n), rng.uniform(-np.pi, np.pi, n)
    u = {key: rng.uniform(-1.0, 1.0, n) for key in lie.inputs}
    row_scale = np.full(lie.n_rows, 1e8)
    one = scaled_rank(lie.evaluate(d, a, u, PARAMS), row_scale, np.ones(2), 1e-6)
    blocks = rank_along(lie, d, a, u, PARAMS, row_scale, np.ones(2), 1e-6, chunk=7)
    for name in ("rank", "tol", "sigma_min", "sigma_max", "cond", "weak_d", "weak_alpha"):
        np.testing.assert_array_equal(getattr(blocks, name), getattr(one, name))


def test_no_weakest_direction_when_every_direction_is_equally_weak():
    O = np.array([[[1.0, 0.0], [0.0, 1.0]], [[0.0, 0.0], [0.0, 0.0]], [[3.0, 0.0], [0.0, 1.0]]])
    r = scaled_rank(O, np.ones(2), np.ones(2), 1e-6)
    assert list(r.rank) == [2, 0, 2]
    # Identity and zero: the SVD's vector would be arbitrary, so none is reported.
    assert np.isnan(r.weak_d[:2]).all() and np.isnan(r.weak_alpha[:2]).all()
    assert (r.weak_d[2], r.weak_alpha[2]) == (0.0, 1.0)
    # A direction along d up to rounding takes d's sign, whichever way the rounding went.
    for eps in (1e-17, -1e-17):
        r = scaled_rank(np.array([[[1.0, eps], [0.0, 3.0]]]), np.ones(2), np.ones(2), 1e-6)
        assert r.weak_d[0] == pytest.approx(1.0) and abs(r.weak_alpha[0]) < 1e-12


# ----------------------------------------------------------------- the scenarios
@pytest.fixture(scope="module")
def results():
    return {name: analyse(load_scenario(SCENARIOS / f"{name}.yaml")) for name in PAPER_SCENARIOS}


def _observer(result, name):
    return next(ob for ob in result.observers if ob.observer == name)


@pytest.mark.slow
@pytest.mark.parametrize(
    "scenario, observer, rank",
    [("slalom", "Ofk1", 2), ("slalom", "Ofk2", 2), ("diagonal", "Ofk1", 2), ("diagonal", "Ofk2", 2),
     ("perpendicular", "Ofk1", 1), ("perpendicular", "Ofk2", 2)],
)
def test_paper_ranks(results, scenario, observer, rank):
    ob = _observer(results[scenario], observer)
    assert ob.ranks.rank.min() == rank and ob.ranks.rank.max() == rank


@pytest.mark.slow
def test_perpendicular_rank_drop_is_structural(results):
    ofk1 = _observer(results["perpendicular"], "Ofk1")
    ofk2 = _observer(results["perpendicular"], "Ofk2")
    # alpha = 0 and psi_dot = 0 at every sample: the exact check runs everywhere.
    assert (ofk1.rank_exact == 1).all() and (ofk2.rank_exact == 2).all()
    assert (ofk1.ranks.sigma_min == 0).all()
    np.testing.assert_allclose(ofk1.ranks.weak_alpha, 1.0)  # the unobservable direction is alpha
    assert np.isinf(ofk1.fisher.crb_alpha[np.isfinite(ofk1.fisher.eig_max)]).all()
    assert np.isfinite(ofk2.fisher.crb_alpha[np.isfinite(ofk2.fisher.eig_max)]).all()
    # Nowhere else is alpha a multiple of pi with psi_dot = 0.
    assert np.isnan(_observer(results["slalom"], "Ofk1").rank_exact).all()


def _is_mirror(p) -> bool:
    return abs(p.d2 - p.d1) < 0.05 and abs(float(wrap(p.alpha2 + p.alpha1))) < 0.05


@pytest.mark.slow
def test_mirror_pair_for_ofk1_with_psi_dot_zero(results):
    for name, t_end in (("perpendicular", 3.4), ("diagonal", 14.0)):
        pairs = _observer(results[name], "Ofk1").pairs
        sym = [p for p in pairs if p.kind == "symmetry"]
        assert [(p.map, p.t_start, p.t_end) for p in sym] == [("alpha -> -alpha", 0.0, t_end)]
        assert all(_is_mirror(p) and p.output_gap < 1e-8 for p in sym)
    # Perpendicular: the truth (alpha = 0) is the mirror's fixed point, so the
    # pair reported is the paper's Fig. 12 neighbours X1, X2 at +-xi/2.
    (fixed,) = [p for p in _observer(results["perpendicular"], "Ofk1").pairs if p.kind == "symmetry"]
    assert (fixed.d1, fixed.d2) == (4.0, 4.0)
    assert fixed.alpha1 == pytest.approx(0.1, abs=1e-12) and fixed.alpha2 == pytest.approx(-0.1, abs=1e-12)
    # In the diagonal test the search finds the mirror in every window, untold.
    search = [p for p in _observer(results["diagonal"], "Ofk1").pairs if p.kind == "search"]
    assert len(search) == 14 and all(_is_mirror(p) and p.output_gap < 1e-6 for p in search)


@pytest.mark.slow
def test_mirror_pair_never_for_ofk2(results):
    for name in PAPER_SCENARIOS:
        pairs = _observer(results[name], "Ofk2").pairs
        assert not [p for p in pairs if p.kind == "symmetry"]
        # A pair at the mirror of a state off the axis (alpha1 != 0) would be the paper's ambiguity.
        assert not [p for p in pairs if _is_mirror(p) and abs(p.alpha1) > 0.2]
        assert all(p.output_gap <= GAP_LIMIT for p in pairs)


@pytest.mark.slow
def test_slalom_mirror_only_while_the_yaw_rate_is_zero(results):
    pairs = _observer(results["slalom"], "Ofk1").pairs
    sym = [p for p in pairs if p.kind == "symmetry"]
    assert [(p.t_start, p.t_end) for p in sym] == [(0.0, 4.0)]
    mirror = [p for p in pairs if _is_mirror(p)]
    assert mirror and all(p.t_end <= 4.0 for p in mirror)


# --------------------------------------------------------------------- goldens
OBS_TOL = {
    "tol": (1e-6, 0.0), "sigma_min": (1e-6, 1e-12), "sigma_max": (1e-6, 0.0), "cond": (1e-6, 0.0),
    "weak_d": (0.0, 1e-6), "weak_alpha": (0.0, 1e-6),
    "fim_eig_min": (1e-6, 1e-9), "fim_eig_max": (1e-6, 0.0), "crb_d": (1e-6, 0.0), "crb_alpha": (1e-6, 0.0),
}
# Search results come out of least squares: their positions and gaps may wobble.
PAIR_TOL = {"d2": (0.0, 1e-4), "alpha2": (0.0, 1e-4), "output_gap": (0.0, 0.02)}


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_golden_observability(results, golden, name):
    result = results[name]
    table = result.table()
    # Every 20th sample of each observer: 0.2 s apart.
    decimated = table[(np.round(table["t"] / result.scenario.dt).astype(int) % 20) == 0].reset_index(drop=True)
    golden.check(decimated, f"observability/{name}-observability", OBS_TOL)


@pytest.mark.slow
@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_golden_indistinguishable(results, golden, name):
    golden.check(results[name].pairs_table(), f"observability/{name}-indistinguishable", PAIR_TOL)


@pytest.mark.slow
def test_golden_summary(results, golden):
    summary = pd.concat([results[n].summary() for n in PAPER_SCENARIOS], ignore_index=True)
    golden.check(summary, "observability/summary",
                 {c: OBS_TOL["crb_d"] for c in ("crb_d_median", "crb_d_worst", "crb_alpha_median", "crb_alpha_worst")})


# ------------------------------------------------------------------ CLI, errors
def _write(tmp_path, name, text):
    path = tmp_path / f"{name}.yaml"
    path.write_text(text, encoding="utf-8")
    return path


BASE = (SCENARIOS / "perpendicular.yaml").read_text(encoding="utf-8")


@pytest.mark.slow
def test_cli_writes_every_file(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observability", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "observability perpendicular Ofk1: rank 1..1, 1 symmetry" in res.output
    table = pd.read_csv(out / "perpendicular" / "observability.csv")
    assert list(table.columns[:7]) == ["t", "observer", "rank", "tol", "sigma_min", "sigma_max", "cond"]
    assert ({"weak_d", "weak_alpha", "fim_eig_min", "fim_eig_max", "crb_d", "crb_alpha", "rank_exact"}
            <= set(table.columns))
    assert len(table) == 2 * 341
    pairs = pd.read_csv(out / "perpendicular" / "indistinguishable.csv")
    assert list(pairs.columns[:9]) == ["observer", "t_start", "t_end", "d1", "alpha1", "d2", "alpha2", "output_gap",
                                       "kind"]
    assert set(pairs["kind"]) <= {"symmetry", "search"} and "symmetry" in set(pairs["kind"])
    summary = pd.read_csv(out / "observability_summary.csv")
    assert summary[["test", "observer", "rank_min", "rank_max", "share_full_rank"]].to_dict("records") == [
        {"test": "perpendicular", "observer": "Ofk1", "rank_min": 1, "rank_max": 1, "share_full_rank": 0.0},
        {"test": "perpendicular", "observer": "Ofk2", "rank_min": 2, "rank_max": 2, "share_full_rank": 1.0},
    ]
    # Beside each rank, what it means: Ofk1 cannot bound alpha at all, Ofk2 pins both to well under 5 %.
    ofk1, ofk2 = summary.to_dict("records")
    assert all(ofk1[c] == math.inf for c in ("crb_d_median", "crb_d_worst", "crb_alpha_median", "crb_alpha_worst"))
    assert ofk1["share_practically_observable"] == 0.0
    assert 0 < ofk2["crb_d_median"] <= ofk2["crb_d_worst"] < 0.01 and 0 < ofk2["crb_alpha_worst"] < 0.05
    assert ofk2["share_practically_observable"] == 1.0
    png = out / "perpendicular" / "observability.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


@pytest.mark.slow
def test_cli_order_two_keeps_the_mirror_rank_drop(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observability", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out),
                                    "--order", "2"])
    assert res.exit_code == 0, res.output
    table = pd.read_csv(out / "perpendicular" / "observability.csv")
    # The mirror symmetry holds at every order, so no Lie derivative restores the rank.
    ofk1 = table[table["observer"] == "Ofk1"]
    assert (ofk1["rank"] == 1).all() and (ofk1["rank_exact"] == 1).all()
    assert (table[table["observer"] == "Ofk2"]["rank"] == 2).all()


def test_cli_rejects_order_below_one(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observability", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out),
                                    "--order", "0"])
    assert res.exit_code == 2
    # A command-line value is reported as the option, not as a file's key.
    assert "Invalid value for '--order': 0 is not in the range x>=1" in res.output
    assert "perpendicular.yaml" not in res.output and "Traceback" not in res.output
    assert not out.exists()


@pytest.mark.parametrize(
    "block, message",
    [("observability: {order: 0}", "observability.order: must be >= 1, got 0"),
     ("observability: {window: 0}", "observability.window: must be >= dt (0.01 s), got 0")],
)
def test_bad_settings_in_the_scenario(tmp_path, block, message):
    path = _write(tmp_path, "bad", BASE + "\n" + block + "\n")
    with pytest.raises(ScenarioError, match=message.replace("(", r"\(").replace(")", r"\)")):
        load_scenario(path)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observability", str(path), "--out", str(out)])
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1] == f"electroloc: error: {path}: {message}"
    assert not out.exists()


@pytest.fixture
def flat_installed(monkeypatch):
    """Install FlatSensor as the sensor plugin 'flat', through a real entry point."""
    original = plugins._entry_points
    ep = metadata.EntryPoint(name="flat", value=f"{__name__}:FlatSensor", group=plugins.SENSOR_GROUP)
    assert sys.modules[__name__].FlatSensor is FlatSensor
    monkeypatch.setattr(
        plugins, "_entry_points",
        lambda group: [*original(group), ep] if group == plugins.SENSOR_GROUP else list(original(group)),
    )
    plugins.refresh()
    yield
    monkeypatch.undo()
    plugins.refresh()


@pytest.mark.slow
def test_cli_sensor_without_alpha_fails_cleanly_and_writes_nothing(tmp_path, flat_installed):
    text = BASE.replace("sensor: four-hemispheres", "sensor: flat").replace(
        "noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}", "noise: {I: 1.0e-8}")
    path = _write(tmp_path, "flat", text.replace("name: perpendicular", "name: flat"))
    out = tmp_path / "out"
    # The good scenario first: its analysis completes, yet nothing may be published.
    res = CliRunner().invoke(main, ["observability", str(SCENARIOS / "perpendicular.yaml"), str(path),
                                    "--out", str(out)])
    assert res.exit_code == 2
    assert res.output.strip().splitlines()[-1] == (
        "electroloc: error: sensor 'flat': no channel depends on alpha, so the wall's angle is invisible "
        "to it and its observability cannot be analysed"
    )
    assert not out.exists()
    assert not list(tmp_path.glob(".out*"))


@pytest.mark.slow
def test_a_far_wall_is_full_rank_but_not_practically_observable(tmp_path):
    # 150 m from the wall: the rank is 2 throughout, yet the data of a window
    # cannot place the wall to within kilometres.
    text = (BASE.replace("duration: 3.4 ", "duration: 2.0 ")
            .replace("state: {d: 4.0, alpha: 0.0}", "state: {d: 150.0, alpha: 0.5}")
            .replace("pose: {x: 0.0, y: 4.0,", "pose: {x: 0.0, y: 150.0,")
            .replace("[[2.5, 0.0], [2.5, 0.1]]", "[[140.0, 0.4]]"))
    result = analyse(load_scenario(_write(tmp_path, "far", text)))
    for row in result.summary().to_dict("records"):
        assert row["rank_min"] == 2 and row["share_full_rank"] == 1.0
        assert row["crb_d_median"] > 1e4 and row["crb_alpha_median"] > 100  # m, rad
        assert row["crb_d_worst"] >= row["crb_d_median"] and row["crb_alpha_worst"] >= row["crb_alpha_median"]
        assert row["share_practically_observable"] == 0.0


def test_practical_observability_counts_by_the_stated_criterion():
    # Four samples with a full window, the last without: d = 2 m, so crb_d <= 0.1 m and crb_alpha <= 0.05 rad.
    nan = np.nan
    fisher = FisherResult(np.ones(5), np.ones(5), np.array([0.05, 0.1, 0.11, np.inf, nan]),
                          np.array([0.05, 0.04, 0.01, 0.01, nan]))
    got = practical_observability(fisher, np.full(5, 2.0))
    assert got["share_practically_observable"] == 0.5  # the first two of four
    assert got["crb_d_median"] == pytest.approx(0.105) and got["crb_d_worst"] == np.inf
    assert got["crb_alpha_median"] == pytest.approx(0.025) and got["crb_alpha_worst"] == 0.05
    assert (PRACTICAL_D_FRACTION, PRACTICAL_ALPHA) == (0.05, 0.05)
    empty = practical_observability(FisherResult(*(np.full(3, nan) for _ in range(4))), np.ones(3))
    assert all(np.isnan(v) for v in empty.values())


def test_observers_on_one_sensor_share_the_analysis_under_their_own_names(tmp_path):
    text = BASE.replace("sensor: four-hemispheres", "sensor: two-spheres").replace(
        "noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}", "noise: {I: 1.0e-8}")
    path = _write(tmp_path, "twins", text)
    result = analyse(load_scenario(path))
    ofk1, ofk2 = result.observers
    assert (ofk1.observer, ofk2.observer) == ("Ofk1", "Ofk2")
    np.testing.assert_array_equal(ofk1.ranks.rank, ofk2.ranks.rank)
    assert (ofk2.ranks.rank == 1).all()
    assert [p.observer for p in ofk2.pairs] == ["Ofk2"] * len(ofk1.pairs) and ofk2.pairs
    assert [(p.t_start, p.kind) for p in ofk2.pairs] == [(p.t_start, p.kind) for p in ofk1.pairs]
