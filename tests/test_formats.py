"""Table formats: CSV (default, golden) and Parquet (optional, through pyarrow) for the large tables."""

from __future__ import annotations

import sys

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc.cli import main
from electroloc.errors import OutputError
from electroloc.outputs import write_csv, write_table

EKF_VS_UKF = SCENARIOS / "extra" / "ekf-vs-ukf.yaml"
PARQUET_ERROR = ('electroloc: error: format parquet needs pyarrow, which is not installed: '
                 'pip install "electroloc[parquet]"')


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _frame() -> pd.DataFrame:
    rng = np.random.default_rng(3)
    return pd.DataFrame({
        "t": np.arange(6) * 0.01, "observer": ["Ofk1"] * 3 + ["Ofk2"] * 3, "init": np.arange(6) % 2,
        "d_hat": np.r_[-0.0, 1.5 + rng.standard_normal(5)], "active": np.array([0, 1, 1, 0, 1, 1]),
    })


def test_write_table_csv_is_write_csv(tmp_path):
    frame = _frame()
    path = write_table(frame, tmp_path / "sub" / "runs")
    assert path == tmp_path / "sub" / "runs.csv"
    write_csv(frame, tmp_path / "plain.csv")
    assert path.read_bytes() == (tmp_path / "plain.csv").read_bytes()


def test_write_table_parquet_round_trips_every_column(tmp_path):
    pytest.importorskip("pyarrow")
    frame = _frame()
    path = write_table(frame, tmp_path / "runs", "parquet")
    assert path == tmp_path / "runs.parquet" and path.read_bytes()[:4] == b"PAR1"
    back = pd.read_parquet(path)
    expected = frame.assign(d_hat=frame["d_hat"] + 0.0)  # no negative zero, as in CSV
    pd.testing.assert_frame_equal(back, expected, check_dtype=False)
    assert [back[c].dtype.kind for c in ("t", "init", "d_hat", "active")] == ["f", "i", "f", "i"]
    assert not np.signbit(back["d_hat"].to_numpy()[0])
    # Byte-stable: the same table gives the same file.
    again = write_table(frame, tmp_path / "again", "parquet")
    assert again.read_bytes() == path.read_bytes()


def test_unknown_format_is_refused(tmp_path):
    with pytest.raises(OutputError, match="unknown table format 'xlsx'; choose one of csv, parquet"):
        write_table(_frame(), tmp_path / "x", "xlsx")


@pytest.mark.slow
def test_simulate_parquet_holds_the_csv_values(tmp_path):
    pytest.importorskip("pyarrow")
    assert _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", tmp_path / "csv").exit_code == 0
    res = _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", tmp_path / "pq", "--format", "parquet")
    assert res.exit_code == 0, res.output
    folder = tmp_path / "pq" / "perpendicular"
    assert sorted(p.name for p in folder.iterdir()) == [
        "log-four-hemispheres.parquet", "log-two-spheres.parquet", "measurements-four-hemispheres.parquet",
        "measurements-two-spheres.parquet", "path.png", "trajectory.parquet"]
    for stem in ("trajectory", "measurements-two-spheres", "measurements-four-hemispheres"):
        csv = pd.read_csv(tmp_path / "csv" / "perpendicular" / f"{stem}.csv")
        pq = pd.read_parquet(folder / f"{stem}.parquet")
        assert list(pq.columns) == list(csv.columns) and len(pq) == len(csv) == 341
        # CSV keeps 12 significant digits; Parquet the float64 itself.
        np.testing.assert_allclose(pq.to_numpy(), csv.to_numpy(), rtol=1e-11, atol=1e-300)


@pytest.mark.slow
def test_observe_keep_runs_parquet(tmp_path):
    pytest.importorskip("pyarrow")
    args = ["observe", EKF_VS_UKF, "--runs", "2", "--keep-runs", "--observer", "EKF2"]
    assert _run(*args, "--out", tmp_path / "csv").exit_code == 0
    res = _run(*args, "--out", tmp_path / "pq", "--format", "parquet")
    assert res.exit_code == 0, res.output
    sub = tmp_path / "pq" / "ekf-vs-ukf"
    assert (sub / "runs.parquet").is_file() and not (sub / "runs.csv").exists()
    assert (sub / "montecarlo.csv").is_file() and (sub / "consistency.csv").is_file()  # small tables stay CSV
    csv = pd.read_csv(tmp_path / "csv" / "ekf-vs-ukf" / "runs.csv")
    pq = pd.read_parquet(sub / "runs.parquet")
    assert list(pq.columns) == list(csv.columns) and len(pq) == 2 * 2 * 1401
    assert (pq["observer"] == csv["observer"]).all()
    np.testing.assert_allclose(pq.drop(columns="observer").to_numpy(float),
                               csv.drop(columns="observer").to_numpy(float), rtol=1e-11)


def test_parquet_without_pyarrow_is_one_line_before_any_work(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow now raises ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    for args in (["simulate", SCENARIOS / "perpendicular.yaml"],
                 ["observe", EKF_VS_UKF, "--runs", "2", "--keep-runs"]):
        res = _run(*args, "--out", tmp_path / "out", "--format", "parquet")
        assert res.exit_code == 2
        assert res.stderr.strip().splitlines() == [PARQUET_ERROR]
        assert not (tmp_path / "out").exists() and list(tmp_path.iterdir()) == []


def test_observe_parquet_needs_keep_runs(tmp_path):
    res = _run("observe", EKF_VS_UKF, "--out", tmp_path / "out", "--format", "parquet")
    assert res.exit_code == 2 and "--format parquet applies to the runs table of --keep-runs" in res.output
    assert list(tmp_path.iterdir()) == []
