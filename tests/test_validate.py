"""Validation of a model against a reference: the error map, errors along a trajectory, the command."""

from __future__ import annotations

import math

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from _tiny import PHYS, TINY, TINY_YAML, eq6, use_exact_cache
from electroloc import ParameterError
from electroloc.cli import main
from electroloc.plotting.physics import error_map_figure
from electroloc.validate import MAP_COLUMNS, error_along, error_map

FULL = {**PHYS, "wall_reflection": 1.0}


def tiny_args(**changes) -> list[str]:
    """``--param`` options of the tiny table, with ``changes``."""
    return [a for k, v in {**TINY, **changes}.items() for a in ("--param", f"{k}={v:g}")]


def point_charge(d, alpha, p):
    """The point-charge current of eqs. (1)-(4) unexpanded, in numpy (A)."""
    g, e, R, L = (p[k] for k in ("conductivity", "tension", "radius", "spacing"))
    dt = d - L / 2 * np.cos(alpha)
    dq = d + L / 2 * np.cos(alpha)
    with np.errstate(divide="ignore"):
        wall = np.where(np.isinf(d), 0.0, 1 / (2 * dt) + 1 / (2 * dq) - 2 / np.sqrt(4 * dt * dq + L * L))
    return 4 * math.pi * g * e / (2 / R - 2 / L + wall)


def test_the_error_map_of_eq6_against_the_point_charge_model():
    gaps, alphas = (0.5, 2.0, 16.0), (0.0, 45.0, 90.0, 135.0)
    emap = error_map("two-spheres", "point-charge", PHYS, {"I": 1e-8}, gaps, alphas)
    assert emap.channels == ("I",)
    G, A = np.meshgrid(gaps, np.radians(alphas), indexing="ij")
    D = 0.05 * (1 + G) + 0.5 * np.abs(np.cos(A))
    m, r = eq6(D, A, PHYS), point_charge(D, A, PHYS)
    fm, fr = eq6(np.inf, 0.0, PHYS), point_charge(np.inf, 0.0, PHYS)
    v = emap.values["I"]
    np.testing.assert_allclose(v["model"], m, rtol=1e-13)
    np.testing.assert_allclose(v["reference"], r, rtol=1e-13)
    np.testing.assert_allclose(v["abs_error"], m - r, rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(v["rel_error"], (m - r) / r, rtol=1e-9)
    np.testing.assert_allclose(v["sigmas"], (m - r) / 1e-8, rtol=1e-9)
    np.testing.assert_allclose(v["wall_rel_error"], (m - fm) / (r - fr) - 1, rtol=1e-8)
    np.testing.assert_allclose(v["wall_abs_error"], (m - fm) - (r - fr), rtol=1e-8, atol=1e-18)
    np.testing.assert_allclose(v["wall_sigmas"], ((m - fm) - (r - fr)) / 1e-8, rtol=1e-8, atol=1e-9)
    assert emap.free["I"] == (pytest.approx(fm, rel=1e-14), pytest.approx(fr, rel=1e-14))
    frame = emap.to_frame()
    assert list(frame.columns) == list(MAP_COLUMNS) and len(frame) == 12
    assert {"abs_error", "rel_error", "sigmas", "wall_abs_error", "wall_rel_error", "wall_sigmas"} <= set(frame)
    summary = emap.summary()
    assert summary.free_sigmas.item() == pytest.approx((fm - fr) / 1e-8, rel=1e-9)
    fig = error_map_figure(emap)
    assert [a.get_xlabel() for a in fig.axes[:2]] == ["", "gap to the wall / R"]
    assert all(a.get_xscale() == "log" for a in fig.axes[:2])


def test_unknown_parameters_are_refused():
    with pytest.raises(ParameterError, match="radiuss") as info:
        error_map("two-spheres", "point-charge", {**PHYS, "radiuss": 0.06})
    assert info.value.key == "radiuss"


@pytest.mark.slow
def test_outside_either_domain_the_map_is_empty(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)
    emap = error_map("four-hemispheres", "four-hemispheres-exact", {**PHYS, **TINY}, {c: 1e-8 for c in
                     ("I", "dI_front", "dI_rear")}, (0.5, 4.0, 8.0), (0.0, 90.0))
    v = emap.values["I"]
    assert np.isnan(v["reference"][0]).all() and np.isfinite(v["reference"][1:]).all()  # the table starts at 1 R
    # The reference states its error (solver and interpolation), per channel.
    accuracy = electroloc.load_sensor("four-hemispheres-exact").accuracy({**PHYS, **TINY})
    assert emap.reference_error["I"] == pytest.approx(max(accuracy["solver_error"][0],
                                                          accuracy["interpolation_error"][0]))
    # dI is zero far away: no relative error of the free value, and 0 sigmas.
    s = emap.summary().set_index("channel")
    assert s.loc["dI_front", "free_model"] == 0 and s.loc["dI_front", "free_reference"] == 0
    assert math.isnan(s.loc["dI_front", "free_rel_error"])


def test_the_error_along_a_trajectory_is_in_noise_sigmas(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text("name: s\nduration: 2.0\ndt: 0.1\nstate: {d: 2.0, alpha: 0.5}\ninputs: {V: 0.5}\n"
                    "noise: {I: 2.0e-8}\n"
                    "truth: {two-spheres: point-charge}\nobservers:\n"
                    "  - {name: O, sensor: two-spheres, initial_estimates: [[1.5, 0.1]]}\n")
    sc = electroloc.load_scenario(path)
    along = error_along(sc, "two-spheres", "two-spheres", "point-charge")
    tr = electroloc.simulate(sc).trajectory
    m, r = eq6(tr.d, tr.alpha, PHYS), point_charge(tr.d, tr.alpha, PHYS)
    np.testing.assert_allclose(along.sigmas[:, 0], (m - r) / 2e-8, rtol=1e-8)
    fm, fr = eq6(np.inf, 0.0, PHYS), point_charge(np.inf, 0.0, PHYS)
    np.testing.assert_allclose(along.wall_sigmas[:, 0], ((m - fm) - (r - fr)) / 2e-8, rtol=1e-7)
    assert list(along.to_frame().columns) == ["t", "d", "alpha", "I_model", "I_reference", "I_sigmas",
                                              "I_wall_sigmas"]


# ----------------------------------------------------------------- the command
@pytest.mark.slow
def test_validate_writes_the_map_and_its_figure(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["validate", "--model", "two-spheres", "--reference", "two-spheres-exact",
                                       *tiny_args(), "--out", str(out)])
    assert result.exit_code == 0, result.output
    stem = "error_map-two-spheres-vs-two-spheres-exact"
    assert {f"{stem}.csv", f"{stem}.png", "summary.csv", "run.json"} <= {p.name for p in out.iterdir()}
    frame = pd.read_csv(out / f"{stem}.csv")
    inside = frame.dropna(subset=["reference"])
    assert inside.gap_over_R.min() >= 1.0 and len(inside) > 100
    # Eq. (6) against exact physics: its wall part is too weak by several % at a few radii.
    mid = inside[(inside.gap_over_R >= 2) & (inside.gap_over_R < 16)]
    assert -0.15 < mid.wall_rel_error.median() < -0.02


@pytest.mark.parametrize("args, message", [
    (["--reference", "two-spheres-exact", *tiny_args(), "--param", "radiuss=0.06"], "radiuss"),
    (["--reference", "two-spheres-exact", *tiny_args(table_tolerance=1e-5)], "too coarse for table_tolerance 1e-05"),
    (["--model", "four-hemispheres", "--reference", "two-spheres"], "has no channel dI_front, dI_rear"),
])
def test_validate_refuses_bad_input_with_exit_2_and_writes_nothing(monkeypatch, tmp_path, args, message):
    use_exact_cache(monkeypatch, tmp_path)
    model = [] if "--model" in args else ["--model", "two-spheres"]
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["validate", *model, *args, "--out", str(out)])
    assert result.exit_code == 2, result.output
    errors = [line for line in result.output.splitlines() if line.startswith("electroloc: error:")]
    assert len(errors) == 1 and message in errors[0] and "Traceback" not in result.output
    assert not out.exists()


def test_validate_with_an_unwritable_cache_folder_exits_2(monkeypatch, tmp_path):
    (tmp_path / "file").write_text("")
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "file" / "cache"))
    electroloc.plugins.refresh()
    out = tmp_path / "out"
    args = ["--param", "table_gap_points=8", "--param", "table_angle_points=16", "--param", "table_min_gap=1",
            "--param", "solver_tolerance=1e-4", "--param", "max_degree=16", "--param", "table_tolerance=1"]
    result = CliRunner().invoke(main, ["validate", "--model", "two-spheres", "--reference", "two-spheres-exact",
                                       *args, "--out", str(out)])
    assert result.exit_code == 2
    assert f"cache folder {tmp_path / 'file' / 'cache' / 'tables'}: cannot be written" in result.output
    assert "ELECTROLOC_CACHE_DIR" in result.output and not out.exists()


@pytest.mark.slow
def test_validate_on_scenarios_maps_each_parameter_set_and_the_trajectories(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)
    body = ("duration: 2.0\ndt: 0.1\nstate: {d: 2.0, alpha: 0.5}\ninputs: {V: 0.5}\nnoise: {I: 1.0e-8}\n"
            "radius: RADIUS\n"
            f"sensor_parameters:\n  two-spheres-exact: {TINY_YAML}\n"
            "truth: {two-spheres: two-spheres-exact}\n"
            "observers:\n  - {name: O, sensor: two-spheres, initial_estimates: [[1.5, 0.1]]}\n")
    (tmp_path / "a.yaml").write_text("name: a\n" + body.replace("RADIUS", "0.05"))
    (tmp_path / "b.yaml").write_text("name: b\n" + body.replace("RADIUS", "0.06"))
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["validate", str(tmp_path / "a.yaml"), str(tmp_path / "b.yaml"),
                                       "--out", str(out)])
    assert result.exit_code == 0, result.output
    maps = sorted(p.name for p in out.glob("error_map-*.csv"))
    assert len(maps) == 2, maps  # two parameter sets: two maps, neither overwriting the other
    radii = set()
    for name in maps:
        frame = pd.read_csv(out / name)
        radii.add(round(float(((frame.d - 0.5 * np.abs(np.cos(frame.alpha))) / (1 + frame.gap_over_R)).mean()), 9))
    assert radii == {0.05, 0.06}
    summary = pd.read_csv(out / "summary.csv")
    assert sorted(summary.error_map) == sorted(maps)
    for name in ("a", "b"):
        along = pd.read_csv(out / name / "along-two-spheres.csv")
        assert {"I_sigmas", "I_wall_sigmas"} <= set(along) and len(along) == 21
        assert (out / name / "along-two-spheres.png").exists()
    # A scenario whose truth is the observer's own model has nothing to validate against.
    plain = body.replace("RADIUS", "0.05").replace("truth: {two-spheres: two-spheres-exact}\n", "")
    (tmp_path / "c.yaml").write_text("name: c\n" + plain.split("sensor_parameters")[0] + "observers" +
                                     plain.split("observers")[1])
    result = CliRunner().invoke(main, ["validate", str(tmp_path / "c.yaml"), "--out", str(tmp_path / "out3")])
    assert result.exit_code == 2 and "give --reference" in result.output
