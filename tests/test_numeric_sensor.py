"""Numeric sensor models: tabulation, the on-disk cache, the interpolant, the domain, own parameters.

Most tests use a toy numeric model whose forward model is eq. (6) written in
numpy (``tests/_tiny.py``), so the table's true error is known exactly and
the tabulation costs milliseconds; the exact-physics plugins are checked on
a tiny table and against the multipole solver called directly.
"""

from __future__ import annotations

import json
import math
import warnings

import numpy as np
import pytest

import electroloc
from _tiny import PHYS, TINY, TINY_YAML, eq6, use_exact_cache
from electroloc import CacheError, DomainError, NumericSensor, ParameterError, ParameterSpec
from electroloc.sensor.cache import CacheWarning


class Toy(NumericSensor):
    """Eq. (6) as a numeric forward model, with an own parameter that scales it."""

    name = "toy-eq6"
    description = "eq. (6) in numpy, for the tests"
    channels = ("I",)
    parameters = (ParameterSpec("scale", "1", "a factor on the current", 1.0, minimum=0.0, exclusive_minimum=True,
                                maximum=10.0),)
    calls = 0

    def forward(self, d, alpha, params):
        type(self).calls += len(d)
        return (params["scale"] * eq6(d, alpha, params))[:, None], np.zeros(len(d))


GRID = {"table_gap_points": 32, "table_angle_points": 64, "table_min_gap": 1.0, "table_tolerance": 1.0}


@pytest.fixture
def cache(monkeypatch, tmp_path):
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("ELECTROLOC_WORKERS", "1")  # the toy class lives in this module: tabulate in-process
    return tmp_path / "cache"


def inside_states(geometry, n: int, seed: int = 0):
    """Random states inside the table: gaps from 1 to 100 radii, every heading."""
    rng = np.random.default_rng(seed)
    alpha = rng.uniform(-math.pi, math.pi, n)
    w = geometry.radius * np.exp(rng.uniform(0.0, math.log(100.0), n))
    return geometry.boundary(alpha)[0] + w, alpha


# ------------------------------------------------------------------ interpolant
def test_the_stated_interpolation_error_bounds_the_true_error(cache):
    model = Toy()
    params = {**PHYS, **GRID}
    bound = model.bind(params)
    d, alpha = inside_states(bound.geometry, 20_000)
    true = eq6(d, alpha, params)
    error = np.abs(model.measure(d, alpha, params)[:, 0] - true).max()
    stated = bound.table.interpolation_error[0]
    # Measured at cell midpoints the table never saw, the statement holds over
    # the whole table to within the midpoints' sampling (every 4th alpha cell).
    assert 0 < error <= 2.0 * stated
    assert stated < 1e-4 * abs(true).max()
    accuracy = model.accuracy(params)
    assert accuracy["interpolation_error"] == [float(stated)] and accuracy["check_points"] == 32 * 16
    # The free value is the s = 0 row: exactly eq. (6) at d = inf, 2 pi gamma R e (1 + R/L).
    free = 2 * math.pi * 0.01 * 0.05 * 1.0 * (1 + 0.05)
    assert model.free_value("I", params) == pytest.approx(free, rel=1e-13)


def test_the_jacobian_is_the_derivative_of_the_interpolant_and_of_eq6(cache):
    model = Toy()
    params = {**PHYS, **GRID, "table_gap_points": 64, "table_angle_points": 128}
    d, alpha = inside_states(model.bind(params).geometry, 7, seed=1)
    J = model.jacobian(d, alpha, params)
    assert J.shape == (7, 1, 2)
    h = 1e-6
    fd = np.stack([
        (model.measure(d + h, alpha, params) - model.measure(d - h, alpha, params)) / (2 * h),
        (model.measure(d, alpha + h, params) - model.measure(d, alpha - h, params)) / (2 * h),
    ], axis=-1)
    np.testing.assert_allclose(J, fd, rtol=1e-6, atol=1e-9 * np.abs(J).max())
    # ... and close to the derivative of eq. (6) itself, by finite differences of the formula.
    exact = np.stack([(eq6(d + h, alpha, params) - eq6(d - h, alpha, params)) / (2 * h),
                      (eq6(d, alpha + h, params) - eq6(d, alpha - h, params)) / (2 * h)], axis=-1)[:, None, :]
    assert np.abs(J - exact).max() <= 1e-3 * np.abs(exact).max()


def test_measure_and_jacobian_outside_the_table_raise_domain_error(cache):
    model = Toy()
    params = {**PHYS, **GRID}
    # Gap of 0.5 R at alpha = 0: inside eq. (6)'s domain, outside a table from 1 R.
    d = 0.05 * 1.5 + 0.5
    assert electroloc.load_sensor("two-spheres").measure(d, 0.0, PHYS).shape == (1,)
    for call in (model.measure, model.jacobian):
        with pytest.raises(DomainError, match="outside the table.*table_min_gap"):
            call(d, 0.0, params)
        with pytest.raises(DomainError):
            call([3.0, np.nan], 0.3, params)
    assert model.margin(d, 0.0, params) < 0 < model.margin(3.0, 0.3, params)
    # The domain needs only the geometry: refusing states never built the table.
    assert model.bind(params)._table is None


# ------------------------------------------------------------------------ cache
def test_a_table_is_built_once_per_parameter_set_and_then_read_from_the_cache(cache):
    params = {**PHYS, **GRID}
    Toy.calls = 0
    Toy().bind(params).table  # noqa: B018 - builds or reads it
    built = Toy.calls
    assert built > 0
    files = sorted((cache / "tables").glob("toy-eq6-*.npz"))
    assert len(files) == 1
    # A new instance (a new process, in effect) reads the file: no forward call.
    table = Toy().bind(params).table
    assert Toy.calls == built and table.seconds == 0.0 and table.path == str(files[0])
    # Another parameter value (physical or own) is another table.
    Toy().bind({**params, "conductivity": 0.02}).table  # noqa: B018 - builds or reads it
    Toy().bind({**params, "scale": 2.0}).table  # noqa: B018 - builds or reads it
    assert Toy.calls == 3 * built
    assert len(list((cache / "tables").glob("toy-eq6-*.npz"))) == 3
    np.testing.assert_allclose(Toy().measure(2.0, 0.4, {**params, "scale": 2.0}),
                               2 * Toy().measure(2.0, 0.4, params), rtol=1e-12)


def test_a_new_plugin_version_never_reuses_an_old_table(cache):
    params = {**PHYS, **GRID}
    old = Toy()
    old.version = "1.0"
    old.bind(params).table  # noqa: B018 - builds or reads it
    Toy.calls = 0
    new = Toy()
    new.version = "1.1"
    new.bind(params).table  # noqa: B018 - builds or reads it
    assert Toy.calls > 0
    assert len(list((cache / "tables").glob("toy-eq6-*.npz"))) == 2


@pytest.mark.parametrize("damage", ["truncate", "garbage", "values", "key"])
def test_a_stale_or_corrupt_table_is_rebuilt_never_trusted(cache, damage):
    params = {**PHYS, **GRID}
    Toy().bind(params).table  # noqa: B018 - builds or reads it
    (path,) = (cache / "tables").glob("toy-eq6-*.npz")
    good = Toy().measure(2.0, 0.4, params)
    if damage == "truncate":
        path.write_bytes(path.read_bytes()[:200])
    elif damage == "garbage":
        path.write_bytes(b"not a table at all")
    else:
        with np.load(path) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(str(arrays["__meta__"]))
        if damage == "values":  # edited numbers under the original checksum
            arrays["values"] = arrays["values"] * 1.5
        else:  # the stored key says another parameter set
            meta["key"]["params"]["conductivity"] = 0.5
            arrays["__meta__"] = np.array(json.dumps(meta, sort_keys=True))
        with open(path, "wb") as fh:
            np.savez(fh, **arrays)
    Toy.calls = 0
    with pytest.warns(CacheWarning, match="stale or corrupt.*rebuilding"):
        fresh = Toy().measure(2.0, 0.4, params)
    assert Toy.calls > 0
    np.testing.assert_array_equal(fresh, good)
    # The rebuilt file is sound: read again without a warning or a forward call.
    Toy.calls = 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        Toy().bind(params).table  # noqa: B018 - builds or reads it
    assert Toy.calls == 0


def test_a_cache_folder_that_cannot_be_written_is_a_cache_error(monkeypatch, tmp_path):
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(blocker / "cache"))
    monkeypatch.setenv("ELECTROLOC_WORKERS", "1")
    with pytest.raises(CacheError, match=r"a-file/cache/tables.*cannot be written.*ELECTROLOC_CACHE_DIR") as info:
        Toy().measure(2.0, 0.4, {**PHYS, **GRID})
    assert "\n" not in str(info.value)


def test_a_table_too_coarse_for_its_tolerance_is_refused(cache):
    params = {**PHYS, **GRID, "table_gap_points": 8, "table_angle_points": 16, "table_tolerance": 1e-5}
    with pytest.raises(ParameterError, match=r"too coarse for table_tolerance 1e-05.*table_gap_points \(8\)") as info:
        Toy().measure(2.0, 0.4, params)
    assert info.value.key == "table_gap_points"
    # A finer grid passes the same tolerance.
    fine = {**params, "table_gap_points": 64, "table_angle_points": 128}
    assert Toy().measure(2.0, 0.4, fine).shape == (1,)


# ------------------------------------------------------------- own parameters
def test_own_parameters_have_unit_default_and_constraint(cache):
    model = Toy()
    keys = [s.key for s in model.own_parameters()]
    assert keys[0] == "scale" and {"table_gap_points", "table_angle_points", "table_min_gap",
                                   "table_tolerance"} <= set(keys)
    values = model.check_params(PHYS)
    assert values["scale"] == 1.0 and values["table_gap_points"] == 96  # defaults fill in
    with pytest.raises(ParameterError, match="unknown sensor parameter.*scal") as info:
        model.check_params({**PHYS, "scal": 2.0})
    assert info.value.key == "scal"
    with pytest.raises(ParameterError, match=r"'scale' must be in \(0, 10\] \(1\), got 11"):
        model.check_params({**PHYS, "scale": 11.0})
    with pytest.raises(ParameterError, match="'table_gap_points' must be an integer"):
        model.check_params({**PHYS, "table_gap_points": 8.5})


def test_an_odd_angle_count_is_refused_when_the_parameters_are_checked():
    # The grid is mirrored about alpha = 0: an odd count must be refused by
    # check_params, where the scenario loader names the file and the key.
    with pytest.raises(ParameterError, match="'table_angle_points' must be even") as info:
        Toy().check_params({**PHYS, "table_angle_points": 17})
    assert info.value.key == "table_angle_points"


# -------------------------------------------------------------- exact physics
@pytest.mark.slow
def test_the_exact_plugins_share_a_table_and_have_the_paper_channels(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)
    four = electroloc.load_sensor("four-hemispheres-exact")
    two = electroloc.load_sensor("two-spheres-exact")
    assert four.channels == electroloc.load_sensor("four-hemispheres").channels
    assert two.channels == electroloc.load_sensor("two-spheres").channels
    assert four.supports("tabulated") and not four.supports("symbolic")
    params = {**PHYS, **TINY}
    before = sorted((tmp_path / "cache" / "tables").iterdir())
    assert len(before) == 1
    d, alpha = np.array([1.2, 1.2, 2.0]), np.array([0.4, -0.4, 2.5])
    y4 = four.measure(d, alpha, params)
    y2 = two.measure(d, alpha, params)
    assert sorted((tmp_path / "cache" / "tables").iterdir()) == before  # one table serves both
    np.testing.assert_array_equal(y2[:, 0], y4[:, 0])
    # Mirror symmetry: I is even in alpha, the differences odd.
    assert y4[0, 0] == pytest.approx(y4[1, 0], rel=1e-12)
    np.testing.assert_allclose(y4[0, 1:], -y4[1, 1:], rtol=1e-12)
    # Within the tiny table's stated error of eq. (6) plus eq. (6)'s own error (about (R/L)^2 and R/d).
    stated = four.accuracy(params)["interpolation_error"][0]
    assert np.all(np.abs(y4[:, 0] - eq6(d, alpha, PHYS)) < 0.005 * eq6(d, alpha, PHYS) + stated)


def test_the_point_charge_plugin_matches_the_solver_far_from_the_wall():
    """The built-in point-charge model, against the multipole solver called directly (no table)."""
    from electroloc.physics import dipole_currents_converged

    model = electroloc.load_sensor("point-charge")
    assert model.supports("symbolic") and model.channels == ("I",)
    R, L = PHYS["radius"], PHYS["spacing"]
    free_exact = dipole_currents_converged(1e6, 0.3, tolerance=1e-10, max_degree=64, **PHYS, wall_reflection=1.0).I
    free = model.free_value("I", PHYS)
    assert free == pytest.approx(2 * math.pi * 0.01 * R * 1.0 / (1 - R / L), rel=1e-12)
    assert abs(free / free_exact - 1) < (R / L) ** 2
    for gap in (8.0, 16.0):
        for alpha in (0.0, 0.7):
            d = R * (1 + gap) + 0.5 * L * abs(math.cos(alpha))
            exact = dipole_currents_converged(d, alpha, tolerance=1e-10, max_degree=64, **PHYS,
                                              wall_reflection=1.0).I - free_exact
            wall = float(model.measure(d, alpha, PHYS)[0]) - free
            assert abs(wall / exact - 1) < 2e-3, (gap, alpha)


def test_numeric_models_serve_the_fisher_information_and_the_pcrb(cache):
    from electroloc.pcrb import measurement_information

    toy = Toy().bind({**PHYS, **GRID, "table_gap_points": 64, "table_angle_points": 128})
    sym = electroloc.load_sensor("two-spheres").bind(PHYS)
    d, alpha = np.array([1.0, 1.5, 2.2]), np.array([0.3, 1.0, 2.0])
    R = np.array([[1e-16]])
    np.testing.assert_allclose(measurement_information(toy, d, alpha, R), measurement_information(sym, d, alpha, R),
                               rtol=2e-3)


def test_observability_of_a_numeric_observer_skips_what_needs_a_symbolic_model(monkeypatch, tmp_path):
    """The rank and the symmetry proofs need sympy; the Fisher information and the search do not."""
    from electroloc.observability import analyse
    from electroloc.observability.lie import require_symbolic

    use_exact_cache(monkeypatch, tmp_path)
    path = tmp_path / "ex.yaml"
    path.write_text(f"""
name: ex
duration: 2.0
dt: 0.05
state: {{d: 2.5, alpha: 0.3}}
inputs: {{V: 0.5, psi_dot: 0.2}}
noise: {{I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}}
sensor_parameters:
  four-hemispheres-exact: {TINY_YAML}
observability: {{window: 1.0, search_starts: 2}}
observers:
  - {{name: E, sensor: four-hemispheres-exact, initial_estimates: [[2.0, 0.1]]}}
""")
    with pytest.raises(electroloc.PluginError, match="numeric model.*needs a symbolic one"):
        require_symbolic(electroloc.load_sensor("four-hemispheres-exact"), "the Lie-derivative rank")
    result = analyse(electroloc.load_scenario(path))
    (ob,) = result.observers
    assert np.isnan(ob.ranks.rank).all() and ob.symmetries == ()
    assert np.isfinite(ob.fisher.crb_d).any() and np.isfinite(ob.fisher.eig_min).any()
    # No default-size table was built for the search: the scenario's grid served every analysis.
    assert len(list((tmp_path / "cache" / "tables").iterdir())) == 1



@pytest.mark.slow
def test_the_observability_command_on_a_numeric_observer_leaves_the_rank_empty(monkeypatch, tmp_path):
    import pandas as pd
    from click.testing import CliRunner

    from electroloc.cli import main

    use_exact_cache(monkeypatch, tmp_path)
    path = tmp_path / "ex.yaml"
    path.write_text(f"""
name: ex
duration: 2.0
dt: 0.05
state: {{d: 2.5, alpha: 0.3}}
inputs: {{V: 0.5, psi_dot: 0.2}}
noise: {{I: 1.0e-8}}
sensor_parameters:
  two-spheres-exact: {TINY_YAML}
observability: {{window: 1.0, search_starts: 2}}
observers:
  - {{name: E, sensor: two-spheres-exact, initial_estimates: [[2.0, 0.1]]}}
  - {{name: S, sensor: two-spheres, initial_estimates: [[2.0, 0.1]]}}
""")
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["observability", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = pd.read_csv(out / "observability_summary.csv").set_index("observer")
    assert np.isnan(summary.loc["E", "rank_min"]) and np.isnan(summary.loc["E", "share_full_rank"])
    assert summary.loc["S", "rank_max"] >= 1
    # The Cramer-Rao bounds of the exact model and of eq. (6) agree to the model error (a few %).
    assert summary.loc["E", "crb_d_median"] == pytest.approx(summary.loc["S", "crb_d_median"], rel=0.2)
    table = pd.read_csv(out / "ex" / "observability.csv")
    assert table.loc[table.observer == "E", "rank"].isna().all()
    assert table.loc[table.observer == "E", "crb_d"].notna().any()
