"""electroloc sweep: the file format, every cell validated first, statistics against an independent
Monte Carlo, byte-identical results whatever the chunking and engine, resumption, lost workers,
the outputs and the maps."""

from __future__ import annotations

import io
import json
import re
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import ROOT, SCENARIOS
from electroloc import montecarlo as mc
from electroloc.cli import main
from electroloc.errors import ElectrolocError, ScenarioError
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate
from electroloc.sweep import (
    CellStore,
    InProcess,
    LocalProcesses,
    SweepResult,
    load_sweep,
    map_values,
    parse_sweep,
    plan_sweep,
    run_sweep,
)
from electroloc.sweep import run as sweep_run
from electroloc.sweep.figures import DEFAULT_METRICS, default_figures, heatmap_figure, line_figure
from electroloc.sweep.spec import FigureSpec


# ------------------------------------------------------------------ fixtures
def _base(tmp_path: Path) -> Path:
    """The diagonal test, shortened (121 samples; detection at about 2.7 s) so that a run is cheap."""
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    data.update(duration=6.0, dt=0.05, state={"d": 2.0, "alpha": 1.3962634015954636})
    data["pose"]["y"] = 2.0
    data.pop("paper_reference")
    path = tmp_path / "base.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _sweep(tmp_path: Path, name: str = "sweep.yaml", **fields) -> Path:
    data = {"name": "t", "scenario": "base.yaml", "runs": 8, "figures": [],
            "axes": [{"name": "noise", "keys": ["noise.I", "noise.dI_front", "noise.dI_rear"],
                      "values": [1.0e-8, 1.0e-6]},
                     {"key": "detection.threshold", "values": [4.0e-4, 8.0e-4]}]}
    data.update(fields)
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


#: One axis of two cells, for the tests of engines and chunking.
ONE_AXIS = [{"name": "noise", "keys": ["noise.I", "noise.dI_front", "noise.dI_rear"], "values": [1.0e-8, 1.0e-6]}]


@pytest.fixture
def base(tmp_path):
    return _base(tmp_path)


def _cli(args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _files(folder: Path) -> dict[str, bytes]:
    """The result files whose bytes must not depend on chunking or engine."""
    out = {name: (folder / name).read_bytes() for name in ("sweep.csv", "sweep.nc")}
    out.update({f"cells/{p.name}": p.read_bytes() for p in sorted((folder / "cells").glob("*.json"))})
    return out


def _run_api(sweep_file: Path, out: Path, engine=None, **kwargs):
    plan = plan_sweep(load_sweep(sweep_file))
    done = run_sweep(plan, CellStore(out), engine or InProcess(), stream=io.StringIO(), **kwargs)
    return plan, done


class _Counting:
    """Wraps run_task to count the tasks run, per observer."""

    def __init__(self, fail_after: int | None = None):
        self.tasks: list[tuple[int, str, int]] = []
        self.fail_after = fail_after

    def __call__(self, task, on_step=None):
        if self.fail_after is not None and len(self.tasks) >= self.fail_after:
            raise ElectrolocError("test: this task fails")
        self.tasks.append((task.unit, task.observer, task.first_run))
        return _real_run_task(task, on_step)


_real_run_task = sweep_run.run_task


# ----------------------------------------------------------------- the file
def test_values_list_linspace_logspace(tmp_path):
    spec = parse_sweep({"scenario": "b.yaml", "runs": 3, "axes": [
        {"key": "spacing", "values": {"linspace": [0.5, 1.5, 5]}},
        {"key": "noise.I", "values": {"logspace": {"start": 1e-9, "stop": 1e-6, "num": 4}}},
        {"key": "observers[Ofk2].P0", "values": [[1.0, 1.0], [0.1, 0.1]]},
    ]}, str(tmp_path / "s.yaml"))
    spacing, noise, p0 = spec.axes
    assert spacing.values == (0.5, 0.75, 1.0, 1.25, 1.5)
    # logspace ends are the values written, the inner ones a geometric progression
    assert noise.values[0] == 1e-9 and noise.values[-1] == 1e-6
    assert np.allclose(np.diff(np.log10(noise.values)), 1.0, rtol=1e-12)
    assert noise.spacing == "logspace" and noise.numeric
    assert p0.name == "observers.Ofk2.P0" and not p0.numeric and p0.labels() == ["[1, 1]", "[0.1, 0.1]"]
    assert spec.shape == (5, 4, 2) and spec.n_cells == 40 and spec.chunk == 1000
    assert spec.scenario == str(tmp_path / "b.yaml")
    # units from the scenario schema, for labels and netCDF attributes
    assert (spacing.unit, noise.unit, p0.unit) == ("m", "A", "")
    assert (spacing.label, noise.label, p0.label) == ("spacing (m)", "noise.I (A)", "observers.Ofk2.P0")


def test_axis_units_given_derived_and_mixed(tmp_path):
    spec = parse_sweep({"scenario": "b.yaml", "runs": 3, "axes": [
        {"name": "noise", "keys": ["noise.I", "noise.dI_front"], "values": [1e-8]},
        {"name": "mixed", "keys": ["spacing", "dt"], "values": [0.01]},
        {"key": "observers[Ofk2].P0", "unit": "m^2", "values": [[1.0, 1.0]]},
        {"key": "detection.threshold", "values": [8e-4]},
    ]}, "s.yaml")
    assert [a.unit for a in spec.axes] == ["A", "", "m^2", "1"]
    assert [a.label for a in spec.axes] == ["noise (A)", "mixed", "observers.Ofk2.P0 (m^2)", "detection.threshold"]
    with pytest.raises(ScenarioError) as err:
        parse_sweep({"scenario": "b.yaml", "runs": 3, "axes": [{"key": "spacing", "unit": "m" * 40, "values": [1]}]},
                    "s.yaml")
    assert err.value.key == "axes[0].unit" and "short unit" in err.value.reason
    for bad in ("$\\bogus$", "m\\s"):  # matplotlib math text would fail when the maps are drawn
        with pytest.raises(ScenarioError, match="no '\\$'") as err:
            parse_sweep({"scenario": "b.yaml", "runs": 3, "axes": [{"key": "spacing", "unit": bad, "values": [1]}]},
                        "s.yaml")
        assert err.value.key == "axes[0].unit"


@pytest.mark.parametrize("fields, where, message", [
    ({"axes": []}, "axes", "non-empty list"),
    ({"axes": [{"key": "spacing", "values": []}]}, "axes[0].values", "empty list"),
    ({"axes": [{"key": "spacing", "values": {"logspace": [0, 1, 3]}}]}, "axes[0].values.logspace", "> 0"),
    ({"axes": [{"key": "spacing", "values": {"linspace": [1, 2, 0]}}]}, "axes[0].values.linspace.num", ">= 1"),
    ({"axes": [{"key": "spacing", "values": {"range": [1, 2]}}]}, "axes[0].values", "linspace"),
    ({"axes": [{"key": "spacing", "keys": ["radius"], "values": [1]}]}, "axes[0]", "either 'key'"),
    ({"axes": [{"keys": ["noise.I", "noise.dI_front"], "values": [1e-8]}]}, "axes[0].name", "needs a 'name'"),
    ({"axes": [{"key": "spacing", "name": "start", "values": [1]}]}, "axes[0].name", "dimension"),
    ({"axes": [{"key": "spacing", "values": [1]}, {"key": "spacing", "name": "s2", "values": [2]}]}, "axes[1]",
     "sets 'spacing'"),
    ({"combine": "zip", "axes": [{"key": "spacing", "values": [1, 2]}, {"key": "radius", "values": [0.05]}]},
     "axes", "one length"),
    ({"runz": 3}, "runz", "did you mean 'runs'"),
    ({"chunk": 1}, "chunk", ">= 2"),
    ({"figures": [{"x": "spacing", "y": "nope"}]}, "figures[0].y", "no axis is named"),
    ({"figures": [{"x": "spacing", "metrics": ["share_truth"]}]}, "figures[0].metrics[0]", "unknown metric"),
])
def test_bad_sweep_files(tmp_path, fields, where, message):
    data = {"scenario": "b.yaml", "runs": 3, "axes": [{"key": "spacing", "values": [1.0]}], **fields}
    with pytest.raises(ScenarioError) as err:
        parse_sweep(data, "s.yaml")
    assert err.value.key == where and message in err.value.reason
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("axes, where, message", [
    ([{"key": "nois.I", "values": [1e-8]}], "axes[0]", "unknown key 'nois'"),
    ([{"key": "noise.Ix", "values": [1e-8]}], "axes[0]", "did you mean 'I'"),
    ([{"key": "observers[Ofk3].P0", "values": [[1, 1]]}], "axes[0]", "no entry named 'Ofk3'"),
    ([{"key": "noise.I", "values": [1e-8, 2.0]}], "cell 1 of 2", "(noise.I=2) "),
    ([{"key": "spacing", "values": [1.0, 30.0]}], "cell 1 of 2", "(spacing=30)"),
])
def test_cli_refuses_bad_axes_before_any_work(tmp_path, base, axes, where, message):
    sweep_file = _sweep(tmp_path, axes=axes)
    out = tmp_path / "out"
    res = _cli(["sweep", sweep_file, "--out", out])
    assert res.exit_code == 2, res.output
    line = res.output.strip()
    assert "\n" not in line and line.startswith("electroloc: error: ") and "Traceback" not in line
    assert f"{sweep_file}: {where}: " in line and message in line
    assert not out.exists()


def test_cli_refuses_an_unknown_observer_and_a_foreign_folder(tmp_path, base):
    res = _cli(["sweep", _sweep(tmp_path, observers=["Ofk9"]), "--out", tmp_path / "o"])
    assert res.exit_code == 2 and "observers[0]: " in res.output and "no observer 'Ofk9'" in res.output
    foreign = tmp_path / "mine"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    res = _cli(["sweep", _sweep(tmp_path), "--out", foreign])
    assert res.exit_code == 2 and "is not a sweep folder" in res.output
    assert (foreign / "notes.txt").read_text() == "mine"


# ------------------------------------------------------------ the statistics
@pytest.mark.slow
def test_statistics_match_an_independent_monte_carlo(tmp_path, base):
    """One cell at the base's own values: the sweep's numbers are table2_mc's, computed another way."""
    runs = 24
    sweep_file = _sweep(tmp_path, runs=runs, chunk=5, axes=[{"key": "spacing", "values": [1.0]}])
    plan, done = _run_api(sweep_file, tmp_path / "out")
    frame = done.result.to_frame()
    study = mc.monte_carlo(simulate(load_scenario(base)), runs)
    table = mc.table2_mc([study])
    assert len(frame) == len(table) == 4
    for (_, got), (_, want), run in zip(frame.iterrows(), table.iterrows(), study.runs):
        assert (got.observer, got.start) == (want.observer, want.init)
        for col in ("share_true", "share_mirror", "share_none", "share_diverged", "share_false_detection",
                    "detection_time_median", "convergence_time_median"):
            assert got[col] == want[col] or (np.isnan(got[col]) and np.isnan(want[col])), col
        conv = run.per_run["convergence_time"][np.isfinite(run.per_run["convergence_time"])]
        if conv.size:  # exact quantiles over every converged run, whatever the chunks
            assert got.convergence_time_q75 - got.convergence_time_q25 == pytest.approx(want.convergence_time_iqr,
                                                                                         abs=1e-12)
            assert got.convergence_time_q05 == np.quantile(conv, 0.05)
            assert got.convergence_time_q95 == np.quantile(conv, 0.95)
        for col in ("rmse_d_final", "rmse_alpha_final", "efficiency_d", "efficiency_alpha", "pcrb_d_final"):
            assert got[col] == pytest.approx(want[col], rel=1e-12), col
        assert got.anees_final == pytest.approx(run.consistency.anees[-1], rel=1e-12)
        assert got.anees_lower == pytest.approx(run.consistency.anees_lower[-1], rel=1e-12)
        assert got.live_final == run.consistency.runs[-1] and got.runs == runs


@pytest.mark.slow
def test_chunked_unchunked_and_local_workers_are_byte_identical(tmp_path, base):
    whole = _sweep(tmp_path, "whole.yaml", runs=7, axes=ONE_AXIS)
    chunked = _sweep(tmp_path, "chunked.yaml", runs=7, chunk=3, axes=ONE_AXIS)  # 3 + 2 + 2
    single = _sweep(tmp_path, "single.yaml", runs=7, chunk=2, axes=ONE_AXIS)  # 2 + 2 + 2 + 1: a one-run chunk
    outs = []
    for i, (sweep_file, workers) in enumerate([(whole, None), (chunked, None), (single, None), (chunked, 2)]):
        out = tmp_path / f"out{i}"
        res = _cli(["sweep", sweep_file, "--out", out] + (["--workers", workers] if workers else []))
        assert res.exit_code == 0, res.output
        outs.append(_files(out))
    assert len([k for k in outs[0] if k.startswith("cells/")]) == 4  # 2 cells x 2 observers
    for other in outs[1:]:
        assert other == outs[0]


# ----------------------------------------------------------- resumption
@pytest.mark.slow
def test_resume_reuses_cells_and_a_changed_base_recomputes_what_it_changes(tmp_path, base, monkeypatch):
    sweep_file = _sweep(tmp_path, runs=3)
    out = tmp_path / "out"
    counter = _Counting()
    monkeypatch.setattr(sweep_run, "run_task", counter)
    assert _cli(["sweep", sweep_file, "--out", out]).exit_code == 0
    assert len(counter.tasks) == 8
    first = _files(out)
    # Everything stored: nothing to do, the same bytes.
    counter.tasks.clear()
    res = _cli(["sweep", sweep_file, "--out", out])
    assert res.exit_code == 0 and counter.tasks == [] and "8 of 8 (cell, observer) results reused" in res.output
    assert _files(out) == first
    # A lost cell file: only that unit again.
    lost = sorted((out / "cells").glob("*.json"))[3]
    lost.unlink()
    assert _cli(["sweep", sweep_file, "--out", out]).exit_code == 0
    assert len(counter.tasks) == 1 and _files(out) == first
    # The base changes O_fk,2's Q only: O_fk,2's four units again, O_fk,1's kept.
    counter.tasks.clear()
    data = yaml.safe_load(base.read_text())
    data["observers"][1]["Q"] = [2.0e-4, 2.0e-4]
    data["description"] = "changed words change no result"
    base.write_text(yaml.safe_dump(data, sort_keys=False))
    assert _cli(["sweep", sweep_file, "--out", out]).exit_code == 0
    assert sorted({o for _, o, _ in counter.tasks}) == ["Ofk2"] and len(counter.tasks) == 4
    frame = pd.read_csv(out / "sweep.csv")
    assert len(list((out / "cells").glob("*.json"))) == 8  # stale units are not published
    before = pd.read_csv(io.BytesIO(first["sweep.csv"]))
    ofk1 = frame.observer == "Ofk1"
    pd.testing.assert_frame_equal(frame[ofk1].reset_index(drop=True), before[ofk1].reset_index(drop=True))
    # --force starts afresh.
    counter.tasks.clear()
    assert _cli(["sweep", sweep_file, "--out", out, "--force"]).exit_code == 0
    assert len(counter.tasks) == 8


@pytest.mark.slow
def test_a_failing_task_names_its_cell_and_keeps_the_completed_ones(tmp_path, base, monkeypatch):
    sweep_file = _sweep(tmp_path, runs=3)
    out = tmp_path / "out"
    monkeypatch.setattr(sweep_run, "run_task", _Counting(fail_after=3))
    res = _cli(["sweep", sweep_file, "--out", out])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert lines[-1] == ("electroloc: error: cell 1 (noise=1e-08, detection.threshold=0.0008), observer Ofk2: "
                         "test: this task fails")
    assert "3 of 8 (cell, observer) results are kept" in res.output
    assert len(list((out / "cells").glob("*.json"))) == 3 and not (out / "sweep.csv").exists()
    counter = _Counting()
    monkeypatch.setattr(sweep_run, "run_task", counter)
    res = _cli(["sweep", sweep_file, "--out", out])
    assert res.exit_code == 0 and len(counter.tasks) == 5 and "3 of 8" in res.output


@pytest.mark.slow
def test_a_dead_worker_is_retried_then_named(tmp_path, base, monkeypatch):
    sweep_file = _sweep(tmp_path, runs=4, axes=ONE_AXIS)
    reference = tmp_path / "ref"
    _run_api(sweep_file, reference)
    # Unit 2's worker dies once: the task is retried alone and the results are those of one process.
    monkeypatch.setenv("ELECTROLOC_TEST_SWEEP_KILL", f"2:{tmp_path / 'killed-once'}")
    out = tmp_path / "once"
    plan, _ = _run_api(sweep_file, out, LocalProcesses(2))
    assert (tmp_path / "killed-once").exists()
    assert sorted(p.read_bytes() for p in (out / "cells").glob("*.json")) == \
        sorted(p.read_bytes() for p in (reference / "cells").glob("*.json"))
    # Unit 2's worker always dies: an error naming its cell after the retries; the others are kept.
    monkeypatch.setenv("ELECTROLOC_TEST_SWEEP_KILL", "2:always")
    out = tmp_path / "always"
    with pytest.raises(ElectrolocError) as err:
        _run_api(sweep_file, out, LocalProcesses(2, retries=1))
    assert str(err.value).startswith("cell 1 (noise=1e-06), observer Ofk1: its worker process died 2 times")
    kept = CellStore(out).keys()
    assert plan.units[2].key not in kept and len(kept) >= 1


# ------------------------------------------------------------------- Dask
@pytest.fixture(scope="module")
def dask_cluster():
    distributed = pytest.importorskip("distributed")
    import dask

    with dask.config.set({"distributed.scheduler.allowed-failures": 1}):
        cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                           dashboard_address=None)
    yield cluster
    cluster.close()


@pytest.mark.slow
def test_dask_gives_the_same_bytes(tmp_path, base, dask_cluster):
    sweep_file = _sweep(tmp_path, runs=5, chunk=3, axes=ONE_AXIS)
    reference, out = tmp_path / "ref", tmp_path / "dask"
    assert _cli(["sweep", sweep_file, "--out", reference]).exit_code == 0
    res = _cli(["sweep", sweep_file, "--out", out, "--scheduler", dask_cluster.scheduler_address])
    assert res.exit_code == 0, res.output
    assert "on Dask (2 workers)" in res.output
    assert _files(out) == _files(reference)


@pytest.mark.slow
def test_dask_lost_worker_and_unreachable_scheduler(tmp_path, base, dask_cluster, monkeypatch):
    from electroloc.sweep import DaskEngine, engines

    sweep_file = _sweep(tmp_path, runs=3, axes=ONE_AXIS)
    monkeypatch.setenv("ELECTROLOC_TEST_SWEEP_KILL", "1:always")
    # The cluster's workers were started before the variable was set: the hook must reach them.
    dask_cluster.get_client().run(lambda: __import__("os").environ.__setitem__("ELECTROLOC_TEST_SWEEP_KILL",
                                                                             "1:always"))
    out = tmp_path / "out"
    res = _cli(["sweep", sweep_file, "--out", out, "--scheduler", dask_cluster.scheduler_address])
    assert res.exit_code == 2
    assert ("electroloc: error: cell 0 (noise=1e-08), observer Ofk2: the Dask workers running it died "
            "repeatedly") in res.output
    assert (out / "cells").is_dir()
    dask_cluster.get_client().run(lambda: __import__("os").environ.pop("ELECTROLOC_TEST_SWEEP_KILL", None))
    monkeypatch.setattr(engines, "DEFAULT_TIMEOUT", 1.0)
    res = _cli(["sweep", sweep_file, "--out", tmp_path / "o2", "--scheduler", "tcp://127.0.0.1:9"])
    assert res.exit_code == 2 and res.output.count("\n") == 1
    assert "--scheduler tcp://127.0.0.1:9: cannot reach the Dask scheduler" in res.output
    with pytest.raises(ElectrolocError, match="give one of them"):
        engines.make_engine(2, "tcp://127.0.0.1:9")
    # Workers on other versions would break the cells' keys: refused before any work. (Only this
    # process's numpy claims another version; the workers import their own.)
    monkeypatch.setattr(np, "__version__", "0.0-test")
    with pytest.raises(ElectrolocError, match=r"worker tcp://.* has numpy \d.*, this process 0.0-test"):
        DaskEngine(dask_cluster.scheduler_address)


# ---------------------------------------------------------------- outputs
@pytest.mark.slow
def test_outputs_tidy_netcdf_and_maps(tmp_path, base):
    xr = pytest.importorskip("xarray")
    out = tmp_path / "out"
    sweep_file = _sweep(tmp_path, runs=4, figures=[{"x": "noise", "y": "detection.threshold",
                                                    "metrics": ["share_true", "efficiency_d"]}])
    res = _cli(["sweep", sweep_file, "--out", out])
    assert res.exit_code == 0, res.output
    frame = pd.read_csv(out / "sweep.csv")
    assert list(frame.columns[:8]) == ["cell", "noise", "detection.threshold", "observer", "filter", "start",
                                       "init_d", "init_alpha"]
    assert len(frame) == 4 * 2 * 2 and set(frame.observer) == {"Ofk1", "Ofk2"}
    ds = xr.open_dataset(out / "sweep.nc", engine="scipy")
    # netCDF dimensions are identifiers (ds.detection_threshold works); the axis and its key paths are attributes.
    assert dict(ds.sizes) == {"noise": 2, "detection_threshold": 2, "observer": 2, "start": 2}
    assert all(name.isidentifier() for name in ds.dims)
    assert list(ds["noise"].values) == [1e-8, 1e-6] and ds["noise"].attrs["keys"] == \
        "noise.I noise.dI_front noise.dI_rear"
    assert ds["share_true"].attrs["units"] == "1" and ds["noise"].attrs["units"] == "A"
    assert ds.detection_threshold.attrs["units"] == "1"
    assert ds.detection_threshold.attrs["keys"] == "detection.threshold"
    assert ds.detection_threshold.attrs["axis"] == "detection.threshold"  # the column of sweep.csv
    assert "runs_in_file" not in ds.attrs and ds.attrs["runs"] == 4
    for row in frame.itertuples():
        got = ds["share_true"].sel(noise=row.noise, detection_threshold=row._3, observer=row.observer,
                                   start=row.start).item()
        assert got == row.share_true
    maps = sorted(p.name for p in (out / "maps").iterdir())
    assert maps == ["efficiency_d-noise-detection.threshold.png", "share_true-noise-detection.threshold.png"]
    run = json.loads((out / "run.json").read_text())
    assert run["command"] == "sweep" and run["sweep"]["cells"] == 4
    assert {i["role"] for i in run["inputs"]} == {"sweep", "scenario"}
    # electroloc rerun makes it again, from the stored copies
    res = _cli(["rerun", out, "--out", tmp_path / "again"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()


def test_core_runs_without_xarray(tmp_path, base, monkeypatch):
    monkeypatch.setitem(sys.modules, "xarray", None)  # import xarray now fails
    out = tmp_path / "out"
    res = _cli(["sweep", _sweep(tmp_path, runs=2, axes=[{"key": "spacing", "values": [0.8, 1.0]}],
                                figures=[{"x": "spacing", "metrics": ["anees_final"]}]), "--out", out])
    assert res.exit_code == 0, res.output
    assert "sweep.nc not written: the netCDF dataset needs xarray" in res.output
    assert (out / "sweep.csv").is_file() and not (out / "sweep.nc").exists()
    assert sorted(p.name for p in (out / "maps").iterdir())[0] == "anees_final-spacing.png"  # line figures


@pytest.mark.slow
def test_progress_lines_off_a_terminal(tmp_path, base):
    stream = io.StringIO()
    plan = plan_sweep(load_sweep(_sweep(tmp_path, runs=3)))
    run_sweep(plan, CellStore(tmp_path / "out"), InProcess(), stream=stream, interval=0.0)
    lines = stream.getvalue().splitlines()
    assert lines[0] == "sweep t (0/4 cells): 5,808 filter steps"  # 4 cells x 2 observers x 2 starts x 3 runs x 121
    assert any("about" in line and "left" in line and "cells)" in line for line in lines[1:])
    assert lines[-1].startswith("sweep t (4/4 cells): done in ")


# ------------------------------------------------------------------ figures
def _synthetic(axes_values: list[list[float]], n_starts: int = 2) -> SweepResult:
    """A result whose share_true at grid position (i, j, k), observer o, start s is known by formula."""
    import itertools

    spec = parse_sweep({"scenario": "b.yaml", "runs": 10, "axes": [
        {"key": k, "values": v} for k, v in zip(("spacing", "radius", "tension"), axes_values)]}, "s.yaml")
    positions = tuple(itertools.product(*(range(len(v)) for v in axes_values)))
    records = {}
    for c, pos in enumerate(positions):
        for o, obs in enumerate(("A", "B")):
            metrics = []
            for s in range(n_starts):
                value = (sum(p * 10 ** k for k, p in enumerate(pos)) + 1000 * o + 10000 * s) / 1e5
                metrics.append({"share_true": value})
            records[(c, obs)] = {"metrics": metrics, "inits": [[2.5, 0.1 * (s + 1)] for s in range(n_starts)]}
    return SweepResult(spec, ("A", "B"), {"A": "ekf", "B": "ekf"}, positions, records)


def test_map_values_fix_and_reduce():
    result = _synthetic([[1.0, 2.0], [0.01, 0.02, 0.03], [1.0, 2.0, 3.0, 4.0]])
    values = result.array("share_true")
    assert values.shape == (2, 3, 4, 2, 2)
    # x = tension, y = spacing, radius held at its second value
    fixed = map_values(result, "share_true", "tension", "spacing", {"radius": 0.02})
    assert fixed.shape == (4, 2, 2, 2)
    assert fixed[3, 1, 0, 1] == (1 + 1 * 10 + 3 * 100 + 10000) / 1e5
    reduced = map_values(result, "share_true", "spacing", "tension", reduce="max")
    assert np.array_equal(reduced, values.max(axis=1))  # over radius


def test_heatmap_and_line_figures():
    result = _synthetic([[1.0, 2.0], [0.01, 0.02, 0.03], [1.0, 2.0]])
    fig = heatmap_figure(result, FigureSpec("radius", "spacing", ("share_true",), {"tension": 2.0}), "share_true")
    panels = [a for a in fig.axes if a.get_label() != "<colorbar>"]
    assert len(panels) == 4 and len(fig.axes) == 5
    assert panels[1].get_title() == "A, start 1 [2.5 m, +0.2 rad]"
    assert [t.get_text() for t in panels[2].get_xticklabels()] == ["0.01", "0.02", "0.03"]
    assert [t.get_text() for t in panels[0].get_yticklabels()] == ["1", "2"]
    assert panels[2].get_xlabel() == "radius (m)" and panels[0].get_ylabel() == "spacing (m)"
    mesh = panels[3].collections[0]
    expected = map_values(result, "share_true", "radius", "spacing", {"tension": 2.0})[:, :, 1, 1].T
    assert np.allclose(np.asarray(mesh.get_array()).reshape(expected.shape), expected)
    assert "tension = 2" in fig._suptitle.get_text()
    # Without figures: maps of the default statistics over the first two axes; one axis: lines.
    (default,) = default_figures(result)
    assert (default.x, default.y, default.metrics) == ("spacing", "radius", DEFAULT_METRICS)
    line = line_figure(result, FigureSpec("spacing", None, ("share_true",)), "share_true")
    (ax,) = line.axes
    assert len(ax.lines) == 4 and ax.get_ylim() == (-0.03, 1.03) and ax.get_xlabel() == "spacing (m)"
    assert "mean over radius, tension" in ax.get_title()


# ------------------------------------------------------- the shipped sweeps
@pytest.mark.slow
@pytest.mark.parametrize("name, cell_values, observer", [
    ("diagonal-noise-threshold", {"noise": 1e-6, "detection.threshold": 8e-4}, "Ofk2"),
    ("diagonal-spacing-noise", {"spacing": 0.5, "noise": 1e-7}, "Ofk1"),
])
def test_committed_sweep_results_are_what_the_code_computes(name, cell_values, observer):
    """The committed maps' numbers (docs/results.md) come from the code: one unit recomputed in full, exactly."""
    committed = ROOT / "docs" / "sweeps" / name / "sweep.csv"
    frame = pd.read_csv(committed)
    plan = plan_sweep(load_sweep(ROOT / "scenarios" / "sweeps" / f"{name}.yaml", allow=[ROOT / "scenarios"]),
                      check_domain=False)
    cell = next(c for c in plan.cells if all(
        np.isclose(plan.spec.axis(k).values[p], v, rtol=1e-9)
        for k, v in cell_values.items() for a, p in zip(plan.spec.axes, c.position) if a.name == k))
    unit = plan.unit(cell.index, observer)
    parts = {t.first_run: _real_run_task(t) for t in plan.tasks([unit])}
    record = sweep_run._unit_record(plan, unit, parts)
    rows = frame[(frame.cell == cell.index) & (frame.observer == observer)]
    assert len(rows) == len(record["metrics"]) == 2
    for row, metrics in zip(rows.itertuples(), record["metrics"]):
        for key, value in metrics.items():
            stored = getattr(row, key)
            assert (np.isnan(stored) and np.isnan(value)) or float(f"{value:.12g}") == stored, key


@pytest.mark.parametrize("name", ["diagonal-noise-threshold", "diagonal-spacing-noise"])
def test_committed_sweep_folders_can_be_rewritten_as_documented(name):
    """docs/sweeps.md's `electroloc sweep ... --out docs/sweeps/NAME --force` works from a fresh clone.

    --force replaces only a folder that electroloc wrote: its marker must be
    committed with the tables (a gitignored marker makes the command refuse).
    """
    from electroloc.publish import MARKER, check_out_dir

    folder = ROOT / "docs" / "sweeps" / name
    assert (folder / MARKER).is_file()
    assert f"--out docs/sweeps/{name} --workers 2 --force" in (ROOT / "docs" / "sweeps.md").read_text(encoding="utf-8")
    assert check_out_dir(folder, force=True) == folder
    ignored = (ROOT / "docs" / "sweeps" / ".gitignore").read_text(encoding="utf-8")
    assert MARKER not in [line.strip().lstrip("*/") for line in ignored.splitlines()]


def test_a_chunk_too_large_for_memory_is_refused_with_one_that_fits(tmp_path, monkeypatch):
    """The advice comes from the estimate itself (bisection: the need is not proportional to the chunk)."""
    from electroloc import resources
    from electroloc.errors import ResourceError
    from electroloc.sweep.plan import check_resources

    base = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    base.update(dt=1e-3)
    (tmp_path / "b.yaml").write_text(yaml.safe_dump(base))
    sweep = {"scenario": "b.yaml", "runs": 1000, "chunk": 1000, "axes": [{"key": "noise.I", "values": [1e-8, 1e-7]}]}
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(sweep))
    plan = plan_sweep(load_sweep(path))
    sc, observer = plan.units[0].cell.scenario, plan.units[0].observer
    fixed = resources.estimate_montecarlo([sc], 2, [observer]).peak
    full = resources.estimate_montecarlo([sc], 1000, [observer]).peak
    memory = resources.Memory(int((fixed + full) / resources.USABLE_FRACTION), "test")  # 2 tasks of about half
    monkeypatch.setattr(resources, "available_memory", lambda: memory)
    with pytest.raises(ResourceError) as info:
        check_resources(plan, workers=2)
    most = int(re.search(r"set chunk to at most (\d+) or use fewer --workers", str(info.value)).group(1))
    assert 2 <= most < 1000 and info.value.key == "chunk"
    sweep["chunk"] = most
    path.write_text(yaml.safe_dump(sweep))
    check_resources(plan_sweep(load_sweep(path)), workers=2)  # the advice fits
    monkeypatch.setattr(resources, "available_memory", lambda: resources.Memory(fixed // 4, "test"))
    with pytest.raises(ResourceError, match="even 2 task.s. of 2 runs do not fit: cell [01]'s scenario is too long"):
        check_resources(plan, workers=2)


# ------------------------------------------------------------ everyday use
@pytest.mark.slow
def test_runs_overrides_the_files_runs_for_a_quick_look_and_says_so(tmp_path, base):
    xr = pytest.importorskip("xarray")
    sweep_file = _sweep(tmp_path, axes=ONE_AXIS)  # runs: 8 in the file
    out = tmp_path / "quick"
    res = _cli(["sweep", sweep_file, "--out", out, "--runs", 3])
    assert res.exit_code == 0, res.output
    assert "note: --runs 3 replaces the sweep file's runs: 8" in res.output
    frame = pd.read_csv(out / "sweep.csv")
    assert set(frame["runs"]) == {3}
    ds = xr.open_dataset(out / "sweep.nc", engine="scipy")
    assert (ds.attrs["runs"], ds.attrs["runs_in_file"]) == (3, 8)
    run = json.loads((out / "run.json").read_text())
    assert run["params"]["runs"] == 3 and (run["sweep"]["runs"], run["sweep"]["runs_in_file"]) == (3, 8)
    # The same numbers as a file that says runs: 3 (the override is the file's runs, nothing else).
    (tmp_path / "three").mkdir()
    (tmp_path / "three" / "base.yaml").write_text(base.read_text())
    three = _sweep(tmp_path / "three", axes=ONE_AXIS, runs=3)
    assert _cli(["sweep", three, "--out", tmp_path / "three-out"]).exit_code == 0
    theirs = pd.read_csv(tmp_path / "three-out" / "sweep.csv")
    pd.testing.assert_frame_equal(frame, theirs)
    # electroloc rerun replays the override.
    again = _cli(["rerun", out, "--out", tmp_path / "again"])
    assert again.exit_code == 0, again.output
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()
    # The file's own runs: the record says so.
    full = _cli(["sweep", sweep_file, "--out", tmp_path / "full"])
    assert full.exit_code == 0 and "replaces the sweep file's runs" not in full.output
    assert json.loads((tmp_path / "full" / "run.json").read_text())["sweep"]["runs_in_file"] is None
    assert _cli(["sweep", sweep_file, "--out", tmp_path / "x", "--runs", 0]).exit_code == 2


@pytest.mark.slow
def test_a_copied_sweep_file_reads_its_scenario_relative_to_itself(tmp_path, base, monkeypatch):
    """A copy beside a copy of its scenario works from any working folder; a copy elsewhere is refused."""
    copy = tmp_path / "mine"
    copy.mkdir()
    (copy / "base.yaml").write_text(base.read_text())
    sweep_file = _sweep(copy, axes=ONE_AXIS, runs=2)
    monkeypatch.chdir(tmp_path.parent)
    spec = load_sweep(sweep_file)
    assert spec.scenario == str(copy / "base.yaml")
    assert _cli(["sweep", sweep_file, "--out", tmp_path / "o"]).exit_code == 0
    # Moved away from its scenario, the relative name no longer resolves there: refused, or allowed explicitly.
    away = tmp_path / "away"
    away.mkdir()
    moved = away / "sweep.yaml"
    moved.write_text(sweep_file.read_text().replace("scenario: base.yaml", "scenario: ../mine/base.yaml"))
    res = _cli(["sweep", moved, "--out", tmp_path / "o2"])
    assert res.exit_code == 2 and "outside the sweep file's folder" in res.output
    ok = _cli(["sweep", moved, "--out", tmp_path / "o2", "--allow-scenarios", copy, "--runs", 2])
    assert ok.exit_code == 0, ok.output


def test_axis_names_that_make_one_netcdf_dimension_are_refused(tmp_path):
    axes = [{"key": "noise.I", "values": [1e-8]}, {"name": "noise_I", "key": "spacing", "values": [1.0]}]
    with pytest.raises(ScenarioError, match=r"axes\[1\]\.name: 'noise_I' is the netCDF dimension 'noise_I', as is "
                                            r"axes\[0\] \('noise.I'\)"):
        parse_sweep({"scenario": "base.yaml", "runs": 2, "axes": axes}, str(tmp_path / "s.yaml"))
