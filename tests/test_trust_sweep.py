"""Sweeps trust nothing they did not write (issue 16, item 5), through the command line.

* an axis over one observer's key (``observers[Ofk2].P0``, ``observers[Ofk1].Q``)
  runs, gives the values a plain sweep of the changed base gives, and
  resumes with nothing to compute;
* ``scenario:`` is confined to the sweep file's folder (or ``--allow-scenarios``),
  links followed, refused without a word of the file's content; a pipe is
  refused before it is read;
* one key under two spellings is refused before any work, naming both;
* a cell file changed by hand (``share_true = 123`` and its kin) is refused
  in one line naming the file and its key, before any work, and nothing is
  published.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import ROOT, SCENARIOS
from electroloc.cli import main
from electroloc.errors import CellError
from electroloc.sweep import CellStore, load_sweep, plan_sweep
from electroloc.sweep import run as sweep_run
from electroloc.sweep.run import collect

_real_run_task = sweep_run.run_task


def _base_data() -> dict:
    """The diagonal test cut to 6 s at dt = 0.05 (121 samples): a run costs about a millisecond."""
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text(encoding="utf-8"))
    data.update(duration=6.0, dt=0.05, state={"d": 2.0, "alpha": 1.3962634015954636})
    data["pose"]["y"] = 2.0
    data.pop("paper_reference")
    return data


def _write(path: Path, data) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _sweep(path: Path, axes: list, scenario: str = "base.yaml", runs: int = 2) -> Path:
    return _write(path, {"name": "t", "scenario": scenario, "runs": runs, "figures": [], "axes": axes})


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _one_error_line(result, *fragments: str) -> str:
    """Exit 2, one ``electroloc: error:`` line holding every fragment, no traceback."""
    assert result.exit_code == 2, (result.exit_code, result.output[-2000:])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if not line.startswith("note:")]
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("electroloc: error: "), lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


class _Counting:
    """Stands for run_task and counts the tasks run."""

    def __init__(self):
        self.tasks: list[tuple[str, int]] = []

    def __call__(self, task, on_step=None):
        self.tasks.append((task.observer, task.first_run))
        return _real_run_task(task, on_step)


def _cell_files(out: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted((out / "cells").glob("*.json"))}


# ------------------------------------------------ axes over an observer's key
@pytest.mark.slow
@pytest.mark.parametrize("key, values, changed, other", [
    ("observers[Ofk2].P0", [[1.0, 1.0], [0.25, 0.25]], 1, "Ofk1"),
    ("observers[Ofk1].Q", [[1.0e-4, 1.0e-4], [1.0e-2, 1.0e-2]], 0, "Ofk2"),
])
def test_an_axis_over_one_observers_key_runs_resumes_and_gives_the_plain_values(tmp_path, monkeypatch, key, values,
                                                                                 changed, other):
    """The other observer's units are one result (same key) in both cells: computed once, stored once."""
    _write(tmp_path / "base.yaml", _base_data())
    sweep_file = _sweep(tmp_path / "s.yaml", [{"key": key, "values": values}])
    out = tmp_path / "out"
    counter = _Counting()
    monkeypatch.setattr(sweep_run, "run_task", counter)
    res = _cli("sweep", sweep_file, "--out", out)
    assert res.exit_code == 0, res.output
    # 2 cells x 2 observers = 4 units, 3 results: the other observer's is the same in both cells.
    assert sorted(o for o, _ in counter.tasks) == sorted(["Ofk1", "Ofk2", ["Ofk1", "Ofk2"][changed]])
    assert len(_cell_files(out)) == 3
    frame = pd.read_csv(out / "sweep.csv")
    assert len(frame) == 2 * 2 * 2  # cells x observers x starts
    # The same values a plain sweep of the base with the second value written in gives.
    data = _base_data()
    data["observers"][changed][key.split(".")[-1]] = values[1]
    _write(tmp_path / "plain" / "base.yaml", data)
    plain_file = _sweep(tmp_path / "plain" / "s.yaml", [{"key": "spacing", "values": [1.0]}])
    assert _cli("sweep", plain_file, "--out", tmp_path / "plain-out").exit_code == 0
    plain = pd.read_csv(tmp_path / "plain-out" / "sweep.csv")
    stats = [c for c in plain.columns if c not in ("cell", "spacing")]
    got = frame[frame.cell == 1][stats].reset_index(drop=True)
    pd.testing.assert_frame_equal(got, plain[stats].reset_index(drop=True))
    # The axis changes its observer's results (the PCRB follows P0; Q changes the filter), not the other's.
    first, second = frame[frame.cell == 0], frame[frame.cell == 1]
    mine = ["Ofk1", "Ofk2"][changed]
    pd.testing.assert_frame_equal(first[first.observer == other][stats].reset_index(drop=True),
                                  second[second.observer == other][stats].reset_index(drop=True))
    assert not first[first.observer == mine][stats].reset_index(drop=True).equals(
        second[second.observer == mine][stats].reset_index(drop=True))
    # Resumed: every unit reused, nothing computed, the same bytes.
    before = (_cell_files(out), (out / "sweep.csv").read_bytes())
    counter.tasks.clear()
    res = _cli("sweep", sweep_file, "--out", out)
    assert res.exit_code == 0, res.output
    assert counter.tasks == [] and "4 of 4 (cell, observer) results reused" in res.output
    assert (_cell_files(out), (out / "sweep.csv").read_bytes()) == before


@pytest.mark.slow
def test_an_axis_with_a_repeated_value_runs_and_resumes(tmp_path):
    """Two cells of one scenario have equal keys for every observer: still one result each, published once."""
    _write(tmp_path / "base.yaml", _base_data())
    sweep_file = _sweep(tmp_path / "s.yaml", [{"key": "detection.threshold", "values": [8.0e-4, 8.0e-4]}])
    out = tmp_path / "out"
    assert _cli("sweep", sweep_file, "--out", out).exit_code == 0
    frame = pd.read_csv(out / "sweep.csv")
    assert len(frame) == 8 and len(_cell_files(out)) == 2
    res = _cli("sweep", sweep_file, "--out", out)
    assert res.exit_code == 0 and "4 of 4 (cell, observer) results reused" in res.output


# -------------------------------------------------------- scenario: confined
SECRET = "admin: $6$rounds=5000$Zm9vYmFyc2FsdCBzZWNyZXQgaGFzaCBoZXJl$abcdefgh\n"


@pytest.mark.parametrize("how", ["absolute", "dotdot", "link"])
def test_a_scenario_outside_the_sweep_folder_is_refused_without_its_content(tmp_path, how):
    secret = _write(tmp_path / "private" / "shadow", SECRET)
    folder = tmp_path / "sweeps"
    folder.mkdir()
    if how == "absolute":
        written = str(secret)
    elif how == "dotdot":
        written = "../private/shadow"
    else:
        (folder / "base.yaml").symlink_to(secret)
        written = "base.yaml"
    sweep_file = _sweep(folder / "s.yaml", [{"key": "spacing", "values": [1.0]}], scenario=written)
    out = tmp_path / "out"
    line = _one_error_line(_cli("sweep", sweep_file, "--out", out), f"{sweep_file}: scenario: ",
                           "is outside the sweep file's folder", "--allow-scenarios")
    assert "admin" not in line and "$6$" not in line and "Zm9v" not in line
    assert not out.exists()
    # A missing file outside is refused the same way: the refusal tells nothing of what is there.
    missing = _sweep(folder / "m.yaml", [{"key": "spacing", "values": [1.0]}], scenario=str(tmp_path / "none.yaml"))
    assert "is outside the sweep file's folder" in _one_error_line(_cli("sweep", missing, "--out", out))


@pytest.mark.slow
def test_a_base_outside_the_folder_runs_when_allowed_and_reruns(tmp_path):
    _write(tmp_path / "scenarios" / "base.yaml", _base_data())
    sweep_file = _sweep(tmp_path / "scenarios" / "sweeps" / "s.yaml", [{"key": "spacing", "values": [1.0]}],
                        scenario="../base.yaml")
    out = tmp_path / "out"
    _one_error_line(_cli("sweep", sweep_file, "--out", out), "'../base.yaml' is outside")
    res = _cli("sweep", sweep_file, "--allow-scenarios", tmp_path / "scenarios", "--out", out)
    assert res.exit_code == 0, res.output
    # rerun reads the copies it wrote from run.json: they are allowed, and give the same table.
    res = _cli("rerun", out, "--out", tmp_path / "again")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()


def test_a_base_named_by_an_absolute_path_when_allowed_reruns_from_its_copy(tmp_path):
    base = _write(tmp_path / "scenarios" / "base.yaml", _base_data())
    sweep_file = _sweep(tmp_path / "sweeps" / "s.yaml", [{"key": "spacing", "values": [1.0]}], scenario=str(base))
    out = tmp_path / "out"
    res = _cli("sweep", sweep_file, "--allow-scenarios", tmp_path / "scenarios", "--out", out)
    assert res.exit_code == 0, res.output
    # The re-run replays no --allow-scenarios: it reads the stored copy of the base, not the file at its path,
    # even once the original changed.
    data = _base_data()
    data["spacing"] = 2.0
    _write(base, data)
    res = _cli("rerun", out, "--out", tmp_path / "again")
    assert res.exit_code == 0, res.output
    assert (tmp_path / "again" / "sweep.csv").read_bytes() == (out / "sweep.csv").read_bytes()
    record = json.loads((tmp_path / "again" / "run.json").read_text(encoding="utf-8"))
    assert str(base) in [entry["path"] for entry in record["inputs"]]


def test_the_shipped_sweeps_load_with_their_documented_allowance():
    for name in ("diagonal-noise-threshold", "diagonal-spacing-noise"):
        path = ROOT / "scenarios" / "sweeps" / f"{name}.yaml"
        assert f"{path.relative_to(ROOT)} --allow-scenarios scenarios --out" in \
            (ROOT / "docs" / "sweeps.md").read_text(encoding="utf-8")
        spec = load_sweep(path, allow=[ROOT / "scenarios"])
        assert Path(spec.scenario).resolve() == (SCENARIOS / "diagonal.yaml").resolve()


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs named pipes")
def test_a_pipe_as_base_scenario_or_sweep_file_is_refused_before_it_is_read(tmp_path):
    os.mkfifo(tmp_path / "base.yaml")
    sweep_file = _sweep(tmp_path / "s.yaml", [{"key": "spacing", "values": [1.0]}])
    os.mkfifo(tmp_path / "pipe.yaml")
    for target, message in ((sweep_file, "scenario: "), (tmp_path / "pipe.yaml", "pipe.yaml: ")):
        proc = subprocess.run([sys.executable, "-m", "electroloc.cli", "sweep", str(target), "--out",
                               str(tmp_path / "out")], capture_output=True, text=True, timeout=30, cwd=tmp_path,
                              env={**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)})
        assert proc.returncode == 2, proc.stderr
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and message in lines[0], proc.stderr
        assert "is a named pipe (FIFO), not a regular file" in lines[0], proc.stderr
        assert not (tmp_path / "out").exists()


# ------------------------------------------------ one key, two spellings
@pytest.mark.parametrize("first, second, how", [
    ("observers[Ofk2].P0", "observers[1].P0", "is the same key as"),
    ("observers[Ofk2].P0", "observers.Ofk2.P0", "is the same key as"),
    ("noise.I", "noise[I]", "is the same key as"),
    ("observers[Ofk2]", "observers[1].P0", "lies inside"),
])
def test_one_key_under_two_spellings_is_refused_before_any_work(tmp_path, monkeypatch, first, second, how):
    _write(tmp_path / "base.yaml", _base_data())
    value = {"noise.I": 1.0e-8}.get(first, [1.0, 1.0])
    first_value = value if first != "observers[Ofk2]" else _base_data()["observers"][1]
    counter = _Counting()
    monkeypatch.setattr(sweep_run, "run_task", counter)
    out = tmp_path / "out"
    two_axes = [{"key": first, "name": "a", "values": [first_value]}, {"key": second, "name": "b", "values": [value]}]
    one_axis = [{"name": "both", "keys": [first, second], "values": [value]}]
    for axes, where in ((two_axes, "axes[1]"), (one_axis, "axes[0]")):
        if len(axes) == 1 and first == "observers[Ofk2]":
            continue  # a whole observer and one of its keys cannot take one value
        sweep_file = _sweep(tmp_path / "s.yaml", axes)
        _one_error_line(_cli("sweep", sweep_file, "--out", out), f"{sweep_file}: {where}: ",
                        f"'{second}' {how} '{first}'", "two spellings")
        assert counter.tasks == [] and not out.exists()


# ------------------------------------------------------- tampered cell files
def _finished(tmp_path: Path) -> tuple[Path, Path]:
    """A finished sweep of 2 cells: the second detects nothing (its statistics of the detected runs are NaN)."""
    _write(tmp_path / "base.yaml", _base_data())
    sweep_file = _sweep(tmp_path / "s.yaml", [{"key": "detection.threshold", "values": [8.0e-4, 0.9]}])
    out = tmp_path / "out"
    assert _cli("sweep", sweep_file, "--out", out).exit_code == 0
    return sweep_file, out


def _set(path: Path, change) -> None:
    record = json.loads(path.read_text(encoding="utf-8"))
    change(record)
    path.write_text(json.dumps(record, indent=1) + "\n", encoding="utf-8")


TAMPERING = {
    "share_true = 123": (lambda r: r["metrics"][0].update(share_true=123), "metrics[0].share_true is 123"),
    "share not k/runs": (lambda r: r["metrics"][0].update(share_mirror=0.3), "not a share of 2 runs"),
    "shares do not add up": (lambda r: r["metrics"][1].update(share_true=0.0, share_mirror=0.0, share_none=0.0,
                                                             converged=0), "do not add up to 1"),
    "count not whole": (lambda r: r["metrics"][0].update(live_final=1.5), "live_final is 1.5, not a whole"),
    "negative rmse": (lambda r: r["metrics"][0].update(rmse_d_final=-1.0), "rmse_d_final is -1.0"),
    "infinite time": (lambda r: r["metrics"][0].update(detection_time_median=float("inf")),
                      "detection_time_median is inf"),
    "efficiency made up": (lambda r: r["metrics"][0].update(efficiency_d=0.5), "efficiency_d is 0.5, not"),
    "other runs": (lambda r: r.update(runs=1000), "runs is 1000; this sweep's unit has 2"),
    "other observer": (lambda r: r.update(observer="Ofk9"), "observer is 'Ofk9'"),
    "extra field": (lambda r: r.update(note="hi"), "field 'note', which electroloc does not write"),
    "other key": (lambda r: r.update(key="0" * 64), "the key it holds is not the one in its name"),
}


@pytest.mark.parametrize("case", sorted(TAMPERING))
def test_a_tampered_cell_file_is_refused_and_nothing_published(tmp_path, monkeypatch, case):
    sweep_file, out = _finished(tmp_path)
    published = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    target = sorted((out / "cells").glob("*.json"))[1]
    change, message = TAMPERING[case]
    _set(target, change)
    tampered = target.read_bytes()
    counter = _Counting()
    monkeypatch.setattr(sweep_run, "run_task", counter)
    line = _one_error_line(_cli("sweep", sweep_file, "--out", out), f"{target}: ", f"key {target.stem} ", message)
    assert "was not written by electroloc for this sweep, or was changed since" in line
    assert counter.tasks == []  # refused before any work
    after = {p: p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == {**published, target: tampered}  # nothing published, nothing recomputed over it
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


@pytest.mark.slow
@pytest.mark.parametrize("how", ["not json", "a link", "a folder", "too large"])
def test_a_cell_file_that_is_not_a_record_is_refused(tmp_path, how):
    sweep_file, out = _finished(tmp_path)
    target = sorted((out / "cells").glob("*.json"))[0]
    target.unlink()
    if how == "not json":
        target.write_text('{"format": "electroloc-sweep-cell/1", "key"', encoding="utf-8")
        message = "it is not UTF-8 JSON"
    elif how == "a link":
        _write(tmp_path / "elsewhere.json", SECRET)
        target.symlink_to(tmp_path / "elsewhere.json")
        message = "it is a symbolic link"
    elif how == "a folder":
        target.mkdir()
        message = "it is not a regular file"
    else:
        target.write_bytes(b" " * (2**20 + 1))
        message = "a cell file is at most"
    before = (out / "sweep.csv").read_bytes()
    line = _one_error_line(_cli("sweep", sweep_file, "--out", out), f"{target}: ", target.stem, message)
    assert "admin" not in line
    assert (out / "sweep.csv").read_bytes() == before
    # --force, as the line advises, starts afresh whatever stands there (a link is removed, not followed).
    res = _cli("sweep", sweep_file, "--out", out, "--force")
    assert res.exit_code == 0, res.output
    assert (out / "sweep.csv").read_bytes() == before and target.is_file() and not target.is_symlink()
    if how == "a link":
        assert (tmp_path / "elsewhere.json").read_text(encoding="utf-8") == SECRET


def test_the_records_are_checked_again_when_published(tmp_path):
    """collect (what publishing uses) reads every record anew: a file changed after the work is refused."""
    sweep_file, out = _finished(tmp_path)
    plan = plan_sweep(load_sweep(sweep_file))
    store = CellStore(out)
    assert len(collect(plan, store).to_frame()) == 8
    target = store.file(plan.units[3].key)
    _set(target, lambda r: r["metrics"][0].update(share_true=123))
    with pytest.raises(CellError) as info:
        collect(plan, store)
    assert info.value.file == str(target) and info.value.key == plan.units[3].key
    assert "\n" not in str(info.value)


def test_any_change_to_a_record_is_a_valid_record_or_one_line(tmp_path):
    """Random edits of every field (types, huge integers, NaN, inf, nesting): CellError or accepted, never a crash."""
    import copy
    import random

    from electroloc.sweep.verify import check_record

    sweep_file, out = _finished(tmp_path)
    plan = plan_sweep(load_sweep(sweep_file))
    store = CellStore(out)
    originals = [(u, store.read(u.key)) for u in plan.units]
    pool = [None, True, 0, 1, -1, 2, 10**400, 0.5, -0.0, float("nan"), float("inf"), -float("inf"), 1e308, "x",
            "", [], [1.0], {}, {"a": 1}, [[2.5, 0.1]], "NaN"]
    rng = random.Random(16)
    refused = 0
    for _ in range(600):
        unit, original = rng.choice(originals)
        record = copy.deepcopy(original)
        for _ in range(rng.choice((1, 1, 2, 3))):
            node, path = record, []
            while isinstance(node, (dict, list)) and node and rng.random() < 0.7:
                key = rng.choice(list(node)) if isinstance(node, dict) else rng.randrange(len(node))
                if not isinstance(node[key], (dict, list)):
                    break
                path.append(key)
                node = node[key]
            if isinstance(node, dict) and node:
                node[rng.choice(list(node))] = rng.choice(pool)
            elif isinstance(node, list) and node:
                node[rng.randrange(len(node))] = rng.choice(pool)
        try:
            check_record(record, unit.key, unit, plan.spec.runs, "f.json")
        except CellError as exc:
            assert "\n" not in str(exc) and len(str(exc)) < 600, str(exc)
            refused += 1
    assert refused > 500  # nearly every random edit is an impossible record
