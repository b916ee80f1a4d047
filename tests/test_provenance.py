"""Provenance: run.json in every output folder, and `electroloc rerun` from it."""

from __future__ import annotations

import hashlib
import json
import sys
from importlib import metadata
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import provenance
from electroloc.cli import main
from electroloc.provenance import InputFile, run_record


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _csvs(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*.csv"))}


def _scenario_with_inputs_csv(folder: Path) -> tuple[Path, Path]:
    """A short run whose inputs come from a CSV in a subfolder of the scenario's (a relative path)."""
    (folder / "scen" / "data").mkdir(parents=True)
    table = folder / "scen" / "data" / "drive.csv"
    table.write_text("t,V,psi_dot\n0,1.0,0\n1,0.8,0.2\n3,0.8,-0.1\n")
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(name="driven", duration=2.5, inputs={"file": "data/drive.csv"})
    scenario = folder / "scen" / "driven.yaml"
    scenario.write_text(yaml.safe_dump(data))
    return scenario, table


@pytest.mark.slow
def test_every_command_writes_a_record(tmp_path, monkeypatch):
    scenario, table = _scenario_with_inputs_csv(tmp_path / "in")
    monkeypatch.chdir(tmp_path)
    res = _run("observe", "in/scen/driven.yaml", "--out", "obs", "--observer", "Ofk1")
    assert res.exit_code == 0, res.output
    record = json.loads((tmp_path / "obs" / "run.json").read_text(encoding="utf-8"))
    assert record["format"] == "electroloc-run/1" and record["command"] == "observe"
    assert record["params"] == {"scenarios": ["in/scen/driven.yaml"], "out": "obs", "observers": ["Ofk1"],
                                "force": False, "runs": None, "keep_runs": False, "table_format": "csv",
                                "figure_format": "png", "no_figures": False}
    assert record["cwd"] == str(tmp_path) and isinstance(record["argv"], list)
    assert record["started_utc"].endswith("Z") and record["written_utc"] >= record["started_utc"]
    assert record["seeds"] == [{"scenario": "driven", "file": "in/scen/driven.yaml", "seed": 2}]
    # Versions from the installed metadata, looked up here independently.
    versions = record["versions"]
    for name in ("electroloc", "numpy", "scipy", "sympy"):
        assert versions[name] == metadata.version(name)
    assert versions["python"] == ".".join(map(str, sys.version_info[:3]))
    sensors = {e["name"]: e for e in record["plugins"]["electroloc.sensors"]}
    assert sensors["two-spheres"]["distribution"] == "electroloc-two-spheres"
    assert sensors["two-spheres"]["version"] == metadata.version("electroloc-two-spheres")
    observers = {e["name"]: e for e in record["plugins"]["electroloc.observers"]}
    assert observers["ekf"] == {"name": "ekf", "value": "electroloc.observers.ekf:EKF", "distribution": "electroloc",
                                "version": metadata.version("electroloc")}
    # The inputs: each file's bytes and SHA-256, the scenario with its place on the command line.
    inputs = record["inputs"]
    assert [(i["role"], i["path"]) for i in inputs] == [("scenario", str(scenario)), ("inputs", str(table))]
    assert inputs[0]["given"] == "in/scen/driven.yaml" and (inputs[0]["param"], inputs[0]["index"]) == ("scenarios", 0)
    for entry, path in zip(inputs, (scenario, table)):
        assert entry["content"].encode("utf-8") == path.read_bytes()
        assert entry["sha256"] == hashlib.sha256(path.read_bytes()).hexdigest()
        assert entry["bytes"] == path.stat().st_size and entry["encoding"] == "utf-8"


@pytest.mark.slow
@pytest.mark.parametrize("command", [
    ["simulate"],
    ["observe", "--runs", "3", "--keep-runs", "--observer", "Ofk2"],
])
def test_rerun_reproduces_byte_identical_csvs_even_when_the_originals_change(tmp_path, command):
    scenario, table = _scenario_with_inputs_csv(tmp_path / "in")
    first = tmp_path / "first"
    res = _run(*command[:1], scenario, *command[1:], "--out", first)
    assert res.exit_code == 0, res.output
    original = _csvs(first)
    assert len(original) >= 2
    # The inputs change after the run (and one is deleted): the re-run uses the stored copies.
    scenario.write_text(scenario.read_text().replace("seed: 2", "seed: 99"))
    table.unlink()
    again = tmp_path / "again"
    res = _run("rerun", first, "--out", again)
    assert res.exit_code == 0, res.output
    assert _csvs(again) == original
    assert f"note: {scenario} changed since the recorded run (sha256 " in res.stderr
    assert f"note: {table} is gone; re-running from the copy stored in run.json" in res.stderr
    # The new record names the original files, the original run, and the recorded command.
    before = json.loads((first / "run.json").read_text())
    after = json.loads((again / "run.json").read_text())
    assert after["command"] == before["command"]
    assert after["params"] == {**before["params"], "out": str(again)}
    assert [i["path"] for i in after["inputs"]] == [i["path"] for i in before["inputs"]]
    assert [i["sha256"] for i in after["inputs"]] == [i["sha256"] for i in before["inputs"]]
    assert after["seeds"] == before["seeds"]
    assert after["rerun_of"] == {"folder": str(first.resolve()),
                                 "run_json_sha256": hashlib.sha256((first / "run.json").read_bytes()).hexdigest()}


def test_an_inputs_csv_named_by_an_absolute_path_is_refused(tmp_path):
    """A scenario reads files only inside its own folder (no absolute paths, no '..')."""
    scenario, table = _scenario_with_inputs_csv(tmp_path / "in")
    scenario.write_text(scenario.read_text().replace("data/drive.csv", str(table)))
    res = _run("simulate", scenario, "--out", tmp_path / "first")
    assert res.exit_code == 2
    line = res.stderr.strip()
    assert line.startswith(f"electroloc: error: {scenario}: inputs.file: '") and len(line.splitlines()) == 1
    assert line.endswith("is an absolute path; name a file in the scenario's folder (relative to it)")
    assert not (tmp_path / "first").exists()


@pytest.mark.slow
def test_rerun_can_replace_its_own_folder(tmp_path):
    out = tmp_path / "out"
    assert _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    before = _csvs(out)
    res = _run("rerun", out, "--out", out)
    assert res.exit_code == 2 and "pass --force" in res.stderr
    res = _run("rerun", out, "--out", out, "--force")
    assert res.exit_code == 0, res.output
    assert _csvs(out) == before and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.slow
def test_rerun_refuses_a_folder_without_a_record_or_with_an_edited_one(tmp_path):
    (tmp_path / "plain").mkdir()
    res = _run("rerun", tmp_path / "plain", "--out", tmp_path / "new")
    assert res.exit_code == 2
    assert res.stderr.strip() == (f"electroloc: error: {tmp_path / 'plain'}: holds no run.json, so there is no record "
                                  "to re-run (it was not written by electroloc, or by a version before 0.2)")
    out = tmp_path / "out"
    assert _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    record = json.loads((out / "run.json").read_text())
    record["inputs"][0]["content"] = record["inputs"][0]["content"].replace("seed: 2", "seed: 3")
    (out / "run.json").write_text(json.dumps(record))
    res = _run("rerun", out, "--out", tmp_path / "new")
    assert res.exit_code == 2
    assert res.stderr.strip() == (f"electroloc: error: {out / 'run.json'}: the stored copy of "
                                  f"{SCENARIOS / 'perpendicular.yaml'} does not match its sha256; "
                                  "the record was edited or damaged")
    (out / "run.json").write_text("{not json")
    res = _run("rerun", out, "--out", tmp_path / "new")
    assert res.exit_code == 2 and "run.json: is not valid JSON (line 1" in res.stderr
    assert not (tmp_path / "new").exists()


@pytest.mark.slow
def test_rerun_of_an_option_this_version_lacks_is_one_line(tmp_path):
    out = tmp_path / "out"
    assert _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    record = json.loads((out / "run.json").read_text())
    record["params"]["warp"] = 9
    (out / "run.json").write_text(json.dumps(record))
    res = _run("rerun", out, "--out", tmp_path / "new")
    assert res.exit_code == 2
    assert res.stderr.strip().splitlines()[-1] == (f"electroloc: error: {out}: run.json records option(s) warp that "
                                                   "'electroloc simulate' of this version does not have")


@pytest.mark.slow
def test_rerun_notes_a_different_version(tmp_path):
    out = tmp_path / "out"
    assert _run("simulate", SCENARIOS / "perpendicular.yaml", "--out", out).exit_code == 0
    record = json.loads((out / "run.json").read_text())
    record["versions"]["numpy"] = "1.0.0"
    (out / "run.json").write_text(json.dumps(record))
    res = _run("rerun", out, "--out", tmp_path / "new")
    assert res.exit_code == 0, res.output
    assert f"note: recorded with numpy 1.0.0, now {metadata.version('numpy')}; results may differ" in res.stderr


def test_run_record_takes_extra_fields_but_not_reserved_ones(tmp_path):
    f = tmp_path / "x.bin"
    f.write_bytes(b"\x00\xff binary")
    record = run_record([InputFile(f, "calibration")], command="calibrate",
                        extra={"sensor_distributions": {"two-spheres": "electroloc-two-spheres 0.1.0"}})
    assert record["sensor_distributions"] == {"two-spheres": "electroloc-two-spheres 0.1.0"}
    (entry,) = record["inputs"]
    assert entry["encoding"] == "base64" and entry["role"] == "calibration"
    import base64

    assert base64.b64decode(entry["content"]) == f.read_bytes()
    with pytest.raises(ValueError, match="reserved keys \\['inputs'\\]"):
        run_record([], extra={"inputs": []})


def test_a_stored_binary_input_round_trips_through_a_rerun_plan(tmp_path):
    f = tmp_path / "cal.bin"
    f.write_bytes(bytes(range(256)))
    folder = tmp_path / "out"
    folder.mkdir()
    provenance.write_run_record(folder, run_record([InputFile(f, "calibration", "calibration", None)],
                                                   command="simulate", params={"calibration": str(f)}))
    plan = provenance.prepare_rerun(folder, tmp_path / "scratch")
    copy = Path(plan.params["calibration"])
    assert copy != f and copy.read_bytes() == f.read_bytes() and plan.notes == []
    assert plan.aliases == {str(copy): str(f)}
