"""electroloc reproduce: a study file checked whole before any work, and entries that equal the commands by hand."""

from __future__ import annotations

import json
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import click
import pytest
import yaml
from click.testing import CliRunner

from conftest import ROOT
from electroloc.cli import _study_options, main
from electroloc.reproduce import load_study

SCENARIO = """
name: {name}
duration: 1.5
dt: 0.01
seed: 4
state: {{d: 2.0, alpha: 0.3}}
inputs: {{V: 1.0, psi_dot: 0.2}}
noise: {{I: 1.0e-8}}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[1.8, 0.1]]
"""
CONFIG = """
name: cfg
conductivity: 0.01
tension: 1.0
radius: 0.05
spacing: 1.0
noise: {I: 1.0e-8}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[1.8, 0.1]]
"""


def _inputs(tmp_path: Path) -> Path:
    """Two scenarios, a configuration and a log (simulated by hand) in ``tmp_path/in``."""
    folder = tmp_path / "in"
    folder.mkdir()
    for name in ("a", "b"):
        (folder / f"{name}.yaml").write_text(SCENARIO.format(name=name))
    (folder / "cfg.yaml").write_text(CONFIG)
    sim = CliRunner().invoke(main, ["simulate", str(folder / "a.yaml"), "--out", str(tmp_path / "sim"),
                                    "--no-figures"])
    assert sim.exit_code == 0, sim.output
    (folder / "log.csv").write_bytes((tmp_path / "sim" / "a" / "log-two-spheres.csv").read_bytes())
    return folder


STUDY = {
    "name": "tiny",
    "entries": [
        {"command": "simulate", "scenarios": ["a.yaml", "b.yaml"], "out": "simulate"},
        {"command": "observe", "scenarios": ["a.yaml"], "out": "observe"},
        {"command": "observe", "scenarios": ["a.yaml", "b.yaml"], "options": {"runs": 3, "no-figures": True},
         "out": "mc/observe"},
        {"command": "estimate", "log": "log.csv", "config": "cfg.yaml", "out": "mc/estimate"},
    ],
}
BY_HAND = [
    ["simulate", "{in}/a.yaml", "{in}/b.yaml", "--out", "{out}/simulate"],
    ["observe", "{in}/a.yaml", "--out", "{out}/observe"],
    ["observe", "{in}/a.yaml", "{in}/b.yaml", "--runs", "3", "--no-figures", "--out", "{out}/mc/observe"],
    ["estimate", "{in}/log.csv", "--config", "{in}/cfg.yaml", "--out", "{out}/mc/estimate"],
]


def _files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.mark.slow
def test_a_tiny_study_writes_what_the_commands_by_hand_write(tmp_path):
    inputs = _inputs(tmp_path)
    study = inputs / "study.yaml"
    study.write_text(yaml.safe_dump(STUDY))
    result = CliRunner().invoke(main, ["reproduce", str(study), "--out", str(tmp_path / "study")])
    assert result.exit_code == 0, result.output
    assert "[1/4] electroloc simulate" in result.output and "[4/4] electroloc estimate" in result.output
    for args in BY_HAND:
        typed = [a.format(**{"in": inputs, "out": tmp_path / "hand"}) for a in args]
        by_hand = CliRunner().invoke(main, typed)
        assert by_hand.exit_code == 0, by_hand.output
    for entry in STUDY["entries"]:
        ours, theirs = tmp_path / "study" / entry["out"], tmp_path / "hand" / entry["out"]
        got, expected = _files(ours), _files(theirs)
        assert got.keys() == expected.keys()
        assert len(got) > 2
        for name in got:
            if name != "run.json":
                assert got[name] == expected[name], f"{entry['out']}/{name} differs"
        record, hand = json.loads(got["run.json"]), json.loads(expected["run.json"])
        assert record["command"] == hand["command"] == entry["command"]
        assert {**record["params"], "out": None} == {**hand["params"], "out": None}
        assert record["params"]["out"] == str(ours)


@pytest.mark.slow
def test_an_entry_of_a_study_can_be_rerun_like_the_command(tmp_path):
    inputs = _inputs(tmp_path)
    study = inputs / "study.yaml"
    study.write_text(yaml.safe_dump({"entries": [STUDY["entries"][1]]}))
    assert CliRunner().invoke(main, ["reproduce", str(study), "--out", str(tmp_path / "s")]).exit_code == 0
    again = CliRunner().invoke(main, ["rerun", str(tmp_path / "s" / "observe"), "--out", str(tmp_path / "r")])
    assert again.exit_code == 0, again.output
    assert (tmp_path / "r" / "table2.csv").read_bytes() == (tmp_path / "s" / "observe" / "table2.csv").read_bytes()


@pytest.mark.parametrize("change, message", [
    (lambda s: s.update(entriez=s.pop("entries")), "unknown key 'entriez'; did you mean 'entries'?"),
    (lambda s: s["entries"][1].update(comand="observe"), "entries[1].comand: unknown key 'comand'; did you mean "
                                                          "'command'?"),
    (lambda s: s["entries"][2]["options"].update(runz=3), "entries[2].options.runz: unknown key 'runz'; did you mean "
                                                           "'runs'?"),
    (lambda s: s["entries"][2]["options"].update(runs=0), "entries[2]: Invalid value for '--runs'"),
    (lambda s: s["entries"][2]["options"].update({"no-figures": "yes"}), "is a switch: true or false"),
    (lambda s: s["entries"][0].update(command="simulat"), "entries[0].command: must be one of"),
    (lambda s: s["entries"][0].update(scenarios=["missing.yaml"]), "entries[0].scenarios[0]: 'missing.yaml' is not "
                                                                   "a file"),
    (lambda s: s["entries"][3].update(scenarios=["a.yaml"]), "entries[3].scenarios: 'estimate' reads a log"),
    (lambda s: s["entries"][3].pop("config"), "entries[3]: 'estimate' needs 'config'"),
    (lambda s: s["entries"][1].update(out="../elsewhere"), "entries[1].out: must be a relative folder"),
    (lambda s: s["entries"][1].update(out="/tmp/x"), "entries[1].out: must be a relative folder"),
    (lambda s: s["entries"][1].update(out="simulate"), "entries[1].out: 'simulate' is the same folder as entries[0]"),
    (lambda s: s["entries"][1].update(out="mc"), "entries[2].out: 'mc/observe' is inside the folder of entries[1]"),
    (lambda s: s["entries"][1]["scenarios"].append("bad.yaml"), "bad.yaml: duratoin: unknown key 'duratoin'"),
    (lambda s: s["entries"][0].update(options={"out": "x"}), "entries[0].options.out: unknown key 'out'"),
])
def test_a_bad_study_is_refused_in_one_line_and_writes_nothing(tmp_path, change, message):
    inputs = _inputs(tmp_path)
    (inputs / "bad.yaml").write_text(SCENARIO.format(name="bad").replace("duration", "duratoin"))
    study = json.loads(json.dumps(STUDY))
    change(study)
    path = inputs / "study.yaml"
    path.write_text(yaml.safe_dump(study))
    result = CliRunner().invoke(main, ["reproduce", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2, result.output
    assert message in result.output
    assert len(result.output.strip().splitlines()) == 1 and "Traceback" not in result.output
    assert not (tmp_path / "out").exists()


def test_a_study_refuses_to_replace_results_without_force(tmp_path):
    inputs = _inputs(tmp_path)
    path = inputs / "study.yaml"
    path.write_text(yaml.safe_dump({"entries": [STUDY["entries"][0], STUDY["entries"][1]]}))
    (tmp_path / "out" / "observe").mkdir(parents=True)
    (tmp_path / "out" / "observe" / "mine.txt").write_text("keep")
    result = CliRunner().invoke(main, ["reproduce", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "observe" in result.output
    assert not (tmp_path / "out" / "simulate").exists()  # refused before the first entry ran
    assert (tmp_path / "out" / "observe" / "mine.txt").read_text() == "keep"


def test_the_reproduction_study_lists_what_ci_checks():
    """scenarios/reproduction.yaml is valid and writes every file .ci/run expects, by folder."""
    study = load_study(ROOT / "scenarios" / "reproduction.yaml", _study_options(click.Context(main)))
    outs = {e.out for e in study.entries}
    ci = (ROOT / ".ci" / "run").read_text()
    expected = set(re.findall(r"results/([\w./-]+)/[\w.-]+\.(?:csv|md|png|yaml)", ci))
    assert expected and expected <= outs
    assert {e.command for e in study.entries} == {"simulate", "observe", "observability", "validate", "calibrate",
                                                 "estimate"}


@pytest.mark.slow
def test_the_reproductions_deliberate_false_detections_are_notes_not_warnings(tmp_path):
    """The entries of scenarios/reproduction.yaml that met an uncalibrated observer print no warning: line."""
    study = yaml.safe_load((ROOT / "scenarios" / "reproduction.yaml").read_text())
    chosen = [e for e in study["entries"] if e["command"] == "estimate"
              or any("uncalibrated" in s for s in e.get("scenarios", []))]
    assert [e["out"] for e in chosen] == ["exact/observe", "aquarium/estimate"]
    for e in chosen:  # absolute paths into the repository: the same files, from a study elsewhere
        for key in ("log", "config"):
            if key in e:
                e[key] = str((ROOT / "scenarios" / e[key]).resolve())
        if "scenarios" in e:
            e["scenarios"] = [str(ROOT / "scenarios" / s) for s in e["scenarios"] if "uncalibrated" in s]
            e["options"] = {"no-figures": True}
    path = tmp_path / "study.yaml"
    path.write_text(yaml.safe_dump({"entries": chosen}))
    result = CliRunner().invoke(main, ["reproduce", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 0, result.output
    assert "warning:" not in result.output
    notes = [line for line in result.output.splitlines() if "uncalibrated on purpose" in line]
    assert [n.split()[2] for n in notes] == ["Ofk1", "Ofk2", "Ofk1-raw"]
    assert all(n.startswith("note: ") for n in notes)


@pytest.mark.slow
def test_a_study_whose_work_cannot_fit_is_refused_before_any_entry_runs(tmp_path, monkeypatch):
    from electroloc import resources

    inputs = _inputs(tmp_path)
    path = inputs / "study.yaml"
    path.write_text(yaml.safe_dump(STUDY))
    ok = CliRunner().invoke(main, ["reproduce", str(path), "--out", str(tmp_path / "ok")])
    assert re.search(r"reproduce tiny: 4 commands into .*ok, about .* of work expected", ok.output)
    monkeypatch.setattr(resources, "available_memory", lambda: resources.Memory(10_000_000, "test"))
    result = CliRunner().invoke(main, ["reproduce", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "memory" in result.output, result.output
    assert not (tmp_path / "out").exists()
