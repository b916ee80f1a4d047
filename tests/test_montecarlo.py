"""Monte Carlo studies (electroloc.montecarlo) and `electroloc observe --runs`."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import montecarlo as mc
from electroloc.cli import main
from electroloc.errors import ElectrolocError
from electroloc.observe import build_filter, detection_start
from electroloc.observers.base import run_filter
from electroloc.scenario import load_scenario
from electroloc.simulate import noise_sigmas, sensor_rng, simulate

EKF_VS_UKF = SCENARIOS / "extra" / "ekf-vs-ukf.yaml"


@pytest.fixture(scope="module")
def sim():
    return simulate(load_scenario(EKF_VS_UKF))


@pytest.mark.slow
def test_run_i_of_a_batch_equals_a_single_run_fed_the_same_noise_stream(sim):
    sc = sim.scenario
    study = mc.monte_carlo(sim, 4, keep_runs=True)
    T = len(sim.trajectory.t)
    for run in study.runs:
        spec = run.spec
        clean = sim.measurements[spec.sensor].clean
        sigma = noise_sigmas(sc, sim.measurements[spec.sensor].channels)
        filt = build_filter(sc, spec)
        for i in (0, 3):
            # The stream as the issue defines it: child i of the sensor's SeedSequence.
            y = clean + sensor_rng(sc.seed, spec.sensor, i).standard_normal(clean.shape) * sigma
            start = detection_start(sc, spec, y)
            single = run_filter(filt, y, np.array([spec.initial_estimates[run.init]]), spec.matrix("P0"), start)
            assert run.result.start[i] == single.start[0]
            np.testing.assert_allclose(run.result.x[:, i], single.x[:, 0], rtol=1e-12, atol=0)
            np.testing.assert_allclose(run.result.P[:, i], single.P[:, 0], rtol=1e-12, atol=0)
            assert run.per_run["final_d_err"][i] == pytest.approx(single.x[-1, 0, 0] - sim.trajectory.d[-1], rel=1e-12)
            assert run.result.x.shape == (T, 4, 2)


@pytest.mark.slow
def test_run_i_does_not_change_when_n_grows(sim):
    small = mc.montecarlo_table(mc.monte_carlo(sim, 3))
    large = mc.montecarlo_table(mc.monte_carlo(sim, 7))
    assert len(small) == 3 * 4 and len(large) == 7 * 4
    same = large[large["run"] < 3].reset_index(drop=True)
    assert same.equals(small)


def test_noise_realisations_are_the_sensor_streams():
    sc = load_scenario(EKF_VS_UKF)
    clean = np.zeros((5, 3))
    y = mc.noise_realisations(sc, "four-hemispheres", clean, [0, 5, 2])
    expected = sensor_rng(sc.seed, "four-hemispheres", 5).standard_normal((5, 3)) * 1e-8
    np.testing.assert_array_equal(y[:, 1, :], expected)
    assert not np.allclose(y[:, 0, :], y[:, 2, :])


@pytest.mark.slow
def test_table2_mc_golden(sim, golden):
    study = mc.monte_carlo(sim, 20)
    table = mc.table2_mc([study])
    assert list(table.columns) == list(mc.TABLE2_MC_COLUMNS)
    shares = table[["share_true", "share_mirror", "share_none"]].sum(axis=1)
    np.testing.assert_allclose(shares, 1.0)
    golden.check(table, "montecarlo/ekf-vs-ukf-table2_mc", default=(1e-6, 1e-12))


def test_consistency_table_columns_and_pcrb(sim):
    study = mc.monte_carlo(sim, 5, names=["EKF2"])
    table = mc.consistency_table(study)
    assert list(table.columns[:13]) == ["t", "observer", "init", "rmse_d", "rmse_alpha", "anees", "anees_lower",
                                        "anees_upper", "anis", "anis_lower", "anis_upper", "pcrb_d", "pcrb_alpha"]
    assert len(table) == 2 * len(sim.trajectory.t)
    live = table[table["runs"] > 0]
    assert (live["anees_lower"] < live["anees_upper"]).all()
    assert table[table["runs"] == 0]["rmse_d"].isna().all()
    # The PCRB starts at the noise-free detection sample and tightens as the robot nears the wall.
    bound = table["pcrb_d"].dropna()
    assert 0 < len(bound) < len(table) and bound.iloc[-1] < 0.1 * bound.iloc[0]


@pytest.mark.parametrize("bad", [0, -1, 2.5, True])
def test_monte_carlo_rejects_a_bad_run_count(sim, bad):
    with pytest.raises(ElectrolocError, match="runs"):
        mc.monte_carlo(sim, bad)


# ------------------------------------------------------------------ the CLI
@pytest.mark.slow
def test_observe_runs_writes_outputs_byte_identically(tmp_path):
    runner = CliRunner()
    outs = []
    for name in ("a", "b"):
        out = tmp_path / name
        result = runner.invoke(main, ["observe", str(EKF_VS_UKF), "--runs", "6", "--out", str(out)])
        assert result.exit_code == 0, result.output
        outs.append(out)
    files = sorted(p.relative_to(outs[0]) for p in outs[0].rglob("*") if p.is_file())
    assert [str(f) for f in files] == [".electroloc-output", "ekf-vs-ukf/anees.png", "ekf-vs-ukf/consistency.csv",
                                       "ekf-vs-ukf/montecarlo.csv", "ekf-vs-ukf/rmse.png", "run.json", "table2_mc.csv"]
    for f in files:
        if f.name != "run.json":  # the record holds the time and the --out of its run
            assert (outs[0] / f).read_bytes() == (outs[1] / f).read_bytes(), f
    import pandas as pd

    table = pd.read_csv(outs[0] / "ekf-vs-ukf" / "montecarlo.csv")
    assert list(table.columns) == list(mc.MONTECARLO_COLUMNS)
    assert len(table) == 6 * 4


@pytest.mark.slow
def test_observe_keep_runs_writes_every_run(tmp_path):
    out = tmp_path / "k"
    result = CliRunner().invoke(main, ["observe", str(EKF_VS_UKF), "--runs", "2", "--keep-runs",
                                       "--observer", "EKF2", "--out", str(out)])
    assert result.exit_code == 0, result.output
    import pandas as pd

    runs = pd.read_csv(out / "ekf-vs-ukf" / "runs.csv")
    assert len(runs) == 2 * 2 * 1401 and set(runs["observer"]) == {"EKF2"}


@pytest.mark.parametrize("value, message", [
    ("0", "0 is not in the range x>=1"), ("-3", "-3 is not in the range x>=1"),
    ("2.5", "'2.5' is not a valid integer"), ("many", "'many' is not a valid integer"),
])
def test_observe_rejects_bad_runs_with_exit_2_and_no_output(tmp_path, value, message):
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["observe", str(EKF_VS_UKF), "--runs", value, "--out", str(out)])
    assert result.exit_code == 2
    assert "--runs" in result.output and message in result.output
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_keep_runs_without_runs_is_an_error(tmp_path):
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["observe", str(EKF_VS_UKF), "--keep-runs", "--out", str(out)])
    assert result.exit_code == 2 and "--keep-runs needs --runs" in result.output
    assert not out.exists()


@pytest.mark.slow
def test_pcrb_is_the_experiments_bound_not_the_filters_model(tmp_path):
    """The PCRB uses the scenario's noise and the noise-free truth: an observer's Q and R do not change it."""
    from electroloc.montecarlo import monte_carlo
    from electroloc.scenario import load_scenario
    from electroloc.simulate import simulate

    base = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    bounds = []
    for Q, R in (([1.0e-4, 1.0e-4], None), ([1.0e-1, 1.0e-1], [1.0e-14])):
        data = dict(base)
        data["observers"] = [dict(base["observers"][0], Q=Q, **({"R": R} if R else {}))]
        data["paper_reference"] = {"Ofk1": base["paper_reference"]["Ofk1"]}
        data["noise"] = {"I": base["noise"]["I"]}
        path = tmp_path / f"q{Q[0]}.yaml"
        path.write_text(yaml.safe_dump(data))
        study = monte_carlo(simulate(load_scenario(path)), 3, None)
        bounds.append(study.runs[0].bound)
    np.testing.assert_array_equal(bounds[0].sqrt_d, bounds[1].sqrt_d)
    np.testing.assert_array_equal(bounds[0].sqrt_alpha, bounds[1].sqrt_alpha)
    # With no process noise the information only grows: the bound never rises after detection.
    live = np.isfinite(bounds[0].sqrt_d)
    assert np.all(np.diff(bounds[0].sqrt_d[live]) <= 1e-15)


def test_out_of_memory_is_one_line(tmp_path, monkeypatch):
    def boom(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(mc, "monte_carlo", boom)
    res = CliRunner().invoke(main, ["observe", str(SCENARIOS / "perpendicular.yaml"), "--runs", "2",
                                    "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and res.stderr.strip().splitlines()[-1].startswith("electroloc: error: out of memory")
    assert not (tmp_path / "o").exists()
