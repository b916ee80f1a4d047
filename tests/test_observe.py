"""`electroloc observe`: Table II and the estimates against goldens, the paper's findings, bad input, figures."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import PAPER_SCENARIOS, SCENARIOS
from electroloc import metrics
from electroloc.cli import main
from electroloc.observe import estimates_table, observe, table2
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate

TABLE2_TOL = {
    "detection_time": (0.0, 1e-9),
    "convergence_time": (0.0, 1e-9),
    "convergence_distance": (1e-9, 1e-12),
}
ESTIMATES_TOL = {
    "t": (0.0, 1e-12),
    "d": (1e-10, 1e-12),
    "alpha": (1e-10, 1e-12),
    "d_hat": (1e-6, 1e-7),
    "alpha_hat": (1e-6, 1e-7),
    "P_dd": (1e-5, 1e-14),
    "P_da": (1e-5, 1e-14),
    "P_aa": (1e-5, 1e-14),
}


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    """The CLI's output folder for the three paper scenarios, and its stderr."""
    out = tmp_path_factory.mktemp("observe") / "results"
    args = ["observe", *(str(SCENARIOS / f"{n}.yaml") for n in PAPER_SCENARIOS), "--out", str(out)]
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 0, res.output
    return out, res.stderr


@pytest.fixture(scope="module")
def table(results):
    return pd.read_csv(results[0] / "table2.csv", keep_default_na=False, na_values=[""])


def row(table, test, observer, init=0):
    r = table[(table.test == test) & (table.observer == observer) & (table.init == init)]
    assert len(r) == 1
    return r.iloc[0]


@pytest.mark.slow
def test_outputs_written(results):
    out, stderr = results
    for name in PAPER_SCENARIOS:
        assert (out / name / "estimates.csv").stat().st_size > 0
        assert (out / name / "estimates.png").stat().st_size > 10_000
    for f in ("table2.csv", "table2.md", "paths.png"):
        assert (out / f).stat().st_size > 0
    assert "observed diagonal/Ofk1 (ekf on two-spheres, 2 initial estimate(s)): detection at t = 8.30 s" in stderr
    est = pd.read_csv(out / "diagonal" / "estimates.csv")
    assert list(est.columns) == ["t", "observer", "init", "d", "alpha", "d_hat", "alpha_hat",
                                 "P_dd", "P_da", "P_aa", "active", "diverged"]
    assert len(est) == 4 * 1401 and set(est.init) == {0, 1}


@pytest.mark.slow
def test_table2_golden(table, golden):
    golden.check(table, "observe/table2", TABLE2_TOL)


@pytest.mark.parametrize("name", PAPER_SCENARIOS)
def test_estimates_golden(results, golden, name):
    est = pd.read_csv(results[0] / name / "estimates.csv")
    golden.check(est.iloc[::10].reset_index(drop=True), f"observe/estimates-{name}", ESTIMATES_TOL)


def test_table2_markdown_beside_paper(results):
    md = (results[0] / "table2.md").read_text()
    assert "| diagonal | Ofk1 | [2.5, -0.1] | 8.30 |" in md
    lines = [ln for ln in md.splitlines() if ln.startswith("| slalom | Ofk2")]
    assert len(lines) == 1 and "| 0.3 |" in lines[0] and "| 1.4 |" in lines[0]


# ------------------------------------------------------------- paper findings
@pytest.mark.parametrize("test,expected", [("perpendicular", 2.0), ("diagonal", 8.3), ("slalom", 4.0)])
def test_detection_times_as_in_paper(table, test, expected):
    times = table[table.test == test].detection_time
    assert np.all(np.abs(times - expected) <= 0.1), list(times)


@pytest.mark.parametrize("test", ["slalom", "diagonal"])
def test_ofk2_faster_than_ofk1_or_ofk1_never(table, test):
    for init in sorted(set(table[table.test == test].init)):
        t1 = row(table, test, "Ofk1", init).convergence_time
        t2 = row(table, test, "Ofk2", init).convergence_time
        assert not math.isnan(t2)
        assert math.isnan(t1) or t2 < t1, (test, init, t1, t2)


def test_perpendicular_ofk2_converges_within_half_a_second(table):
    r = row(table, "perpendicular", "Ofk2")
    assert r.converged_to == "true" and 0 <= r.convergence_time <= 0.5


def test_diagonal_ofk1_true_from_one_mirror_from_other_ofk2_true_from_both(table):
    ofk1 = sorted(table[(table.test == "diagonal") & (table.observer == "Ofk1")].converged_to)
    ofk2 = list(table[(table.test == "diagonal") & (table.observer == "Ofk2")].converged_to)
    assert ofk1 == ["mirror", "true"]
    assert ofk2 == ["true", "true"]
    assert not table.diverged.any()


# ------------------------------------------------------------------- metrics
def test_convergence_definition_on_hand_made_series():
    t = np.arange(8) * 0.5
    ok = np.array([0, 1, 1, 0, 1, 1, 1, 1], bool)
    assert metrics.convergence_index(ok, 0) == 4  # the tail of successes, not the first success
    assert metrics.convergence_time(t, 1, 4) == pytest.approx(1.5)
    assert metrics.convergence_index(ok, 5) == 5  # counted from detection at the earliest
    never = ok.copy()
    never[-1] = False
    assert metrics.convergence_index(never, 0) == 8
    assert np.isnan(metrics.convergence_time(t, 1, 8)) and np.isnan(metrics.convergence_distance(t, 8))
    np.testing.assert_array_equal(metrics.convergence_index(np.stack([ok, never], 1), np.array([0, 0])), [4, 8])
    d = np.linspace(2, 1, 8)
    assert metrics.convergence_distance(d, 4) == pytest.approx(d[4])


def test_in_tolerance_wraps_and_mirror_classification():
    # alpha_hat just across the +-pi cut from alpha: 0.02 rad apart, not 2 pi.
    assert metrics.in_tolerance(1.0, -math.pi + 0.01, 1.0, math.pi - 0.01, 0.05, 0.05)
    assert metrics.in_tolerance(1.0, 1.4, 1.02, -1.41, 0.05, 0.05, mirror=True)
    assert not metrics.in_tolerance(1.0, 1.4, 1.02, -1.41, 0.05, 0.05)
    assert not metrics.in_tolerance(1.0, 1.4, 1.2, -1.4, 0.05, 0.05, mirror=True)  # d off: neither
    labels = metrics.converged_to(np.array([True, False, False, True]), np.array([False, True, False, True]))
    assert list(labels) == ["true", "mirror", "none", "true"]  # alpha ~ 0 is its own mirror: true


def test_observe_selects_observers_and_reports_never_detected(tmp_path):
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data["duration"] = 1.0  # ends at d = 3 m, before the wall is detected
    path = tmp_path / "short.yaml"
    path.write_text(yaml.safe_dump(data))
    obs = observe(simulate(load_scenario(path)), ["Ofk2"])
    assert list(obs.runs) == ["Ofk2"]
    tab = table2([obs])
    assert len(tab) == 2 and tab.detection_time.isna().all() and (tab.converged_to == "none").all()
    assert not obs.runs["Ofk2"].result.active.any()


# ------------------------------------------------------------------ bad input
def _write(tmp_path, edit):
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    edit(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _set(key, value, observer=0):
    def edit(data):
        data["observers"][observer][key] = value
    return edit


@pytest.mark.parametrize("edit,needle", [
    (_set("filter", "kalman"), "observers[0].filter: unknown filter 'kalman'; installed: ekf"),
    (_set("sensor", "three-cubes"), "observers[0].sensor: unknown sensor 'three-cubes'"),
    (_set("initial_estimates", [[2.5, 0.1], [0.3, 0.0]]),
     "observers[0].initial_estimates[1]: [0.3, 0] is outside the domain"),
    (_set("P0", [[1.0, 0.5], [0.2, 1.0]]), "observers[0].P0: must be symmetric"),
    (_set("P0", [[1.0, 2.0], [2.0, 1.0]]), "observers[0].P0: must be positive definite"),
    (_set("P0", [1.0, 1.0, 1.0]), "observers[0].P0: diagonal must have 2 entries, got 3"),
    (_set("Q", [1.0e-4, -1.0e-4]), "observers[0].Q: must be positive definite"),
    (_set("Q", [[1e-4, 0.0], [1e-3, 1e-4]]), "observers[0].Q: must be symmetric"),
    (_set("R", [1.0e-16, 1.0e-16]), "observers[0].R: diagonal must have 1 entries, got 2"),
    (_set("R", [0.0, 1e-16, 1e-16], 1), "observers[1].R: must be positive definite"),
    (_set("R", [[1e-16, 2e-16, 0], [2e-16, 1e-16, 0], [0, 0, 1e-16]], 1), "observers[1].R: must be positive definite"),
    (_set("options", {"domain_margin": -0.1}), "observers[0].options: domain_margin: must be >= 0"),
])
def test_bad_scenario_one_line_error_no_output(tmp_path, edit, needle):
    path = _write(tmp_path, edit)
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observe", str(path), "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("electroloc: error: ")
    assert needle in lines[0], lines[0]
    assert not out.exists()
    assert not list(tmp_path.glob(".out.tmp-*"))


def test_unknown_observer_option(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observe", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out),
                                    "--observer", "Ofk2", "--observer", "Ofk3"])
    assert res.exit_code == 2
    assert res.stderr.strip() == ("electroloc: error: --observer: unknown observer 'Ofk3'; "
                                  "the scenarios declare: Ofk1, Ofk2")
    assert not out.exists()


@pytest.mark.slow
def test_observer_option_selects(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observe", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out),
                                    "--observer", "Ofk1"])
    assert res.exit_code == 0, res.output
    tab = pd.read_csv(out / "table2.csv")
    assert list(tab.observer) == ["Ofk1", "Ofk1"] and list(tab["init"]) == [0, 1]
    assert set(pd.read_csv(out / "perpendicular" / "estimates.csv").observer) == {"Ofk1"}
    # An existing folder is not replaced without --force.
    again = CliRunner().invoke(main, ["observe", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out)])
    assert again.exit_code == 2 and "pass --force" in again.stderr
    assert list(pd.read_csv(out / "table2.csv").observer) == ["Ofk1", "Ofk1"]


def test_observe_refuses_a_scenario_with_nothing_to_observe(tmp_path):
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.pop("observers")
    data.pop("paper_reference")
    data["sensors"] = ["two-spheres"]
    data["noise"] = {"I": 1.0e-8}
    path = tmp_path / "none.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observe", str(path), "--out", str(out)])
    assert res.exit_code == 2
    assert res.stderr.strip() == (f"electroloc: error: {path}: observers: declares no observer, "
                                  "so there is nothing to observe")
    assert not out.exists()


def test_observe_refuses_when_an_observer_filter_leaves_a_scenario_empty(tmp_path):
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    data["name"] = "diagonal-ofk2-only"
    data["observers"] = [o for o in data["observers"] if o["name"] == "Ofk2"]
    data["paper_reference"].pop("Ofk1")
    path = tmp_path / "only2.yaml"
    path.write_text(yaml.safe_dump(data))
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["observe", str(SCENARIOS / "perpendicular.yaml"), str(path), "--out", str(out),
                                    "--observer", "Ofk1"])
    assert res.exit_code == 2
    assert res.stderr.strip() == (f"electroloc: error: {path}: observers: "
                                  "declares none of the observers asked for (Ofk1); it declares Ofk2")
    assert not out.exists()


def test_estimates_compare_wrapped_angles_when_the_robot_circles(tmp_path):
    """A robot turning on the spot-ish: true alpha grows past pi; the table and figure wrap it like alpha_hat."""
    from electroloc import plotting

    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(duration=10.0, state={"d": 1.8, "alpha": 0.0}, inputs={"V": 0.2, "psi_dot": 1.0})
    data["pose"] = {"x": 0.0, "y": 1.8, "psi": -math.pi / 2}
    path = tmp_path / "circle.yaml"
    path.write_text(yaml.safe_dump(data))
    obs = observe(simulate(load_scenario(path)))
    tab = estimates_table(obs)
    assert obs.simulation.trajectory.alpha.max() > 9.0  # unwrapped in the trajectory
    assert tab.alpha.max() <= math.pi and tab.alpha.min() > -math.pi
    np.testing.assert_allclose(np.cos(tab.alpha[(tab.observer == "Ofk1") & (tab["init"] == 0)]),
                               np.cos(obs.simulation.trajectory.alpha))
    fig = plotting.estimates_figure(obs)
    truth = fig.axes[1].get_lines()[0].get_ydata()
    assert np.nanmax(np.abs(truth)) <= math.pi and np.isnan(truth).sum() >= 1  # broken where it wraps
