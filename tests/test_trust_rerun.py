"""Issue 16: files electroloc did not write are never trusted -- `rerun`, the staging folder, a log read once.

A run record (run.json) is a file anyone may have written: its paths are
names, not places. `rerun` checks the whole record before writing anything,
and writes each stored input only below its scratch folder, at a name it
chooses. The staging folder of an output is published only if it is the
one made for the run; and the record of `estimate` stores the bytes of the
log the results were computed from.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

import electroloc
from conftest import SCENARIOS
from electroloc import provenance
from electroloc.cli import main
from electroloc.logs import write_log

SCENARIO = (SCENARIOS / "perpendicular.yaml").read_text()


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _cli(*args, cwd: Path, timeout: float = 60):
    """electroloc in a child process, so that a hang fails the test instead of stopping the suite."""
    return subprocess.run([sys.executable, "-m", "electroloc.cli", *map(str, args)], capture_output=True,
                          text=True, timeout=timeout, cwd=cwd)


def _entry(path: str, content: bytes, **fields) -> dict:
    """An input entry as a writer of run.json makes it, with a correct sha256 (anyone can compute one)."""
    try:
        text, encoding = content.decode("utf-8"), "utf-8"
    except UnicodeDecodeError:
        text, encoding = base64.b64encode(content).decode("ascii"), "base64"
    entry = {"role": "scenario", "given": path, "path": path, "param": "scenarios", "index": 0,
             "sha256": hashlib.sha256(content).hexdigest(), "bytes": len(content), "encoding": encoding,
             "content": text}
    entry.update(fields)
    return {k: v for k, v in entry.items() if v is not ...}


def _record(folder: Path, inputs: list[dict], command: str = "simulate", params: dict | None = None,
            **fields) -> Path:
    """A run record in ``folder`` (made if missing), built as electroloc builds one, with these inputs."""
    folder.mkdir(parents=True, exist_ok=True)
    if params is None:
        params = {"scenarios": [e["path"] for e in inputs if e.get("param") == "scenarios"], "out": "x",
                  "force": False, "figure_format": "png", "table_format": "csv", "no_figures": True}
    record = provenance.run_record([], command=command, params=params)
    record["inputs"] = inputs
    record.update(fields)
    (folder / "run.json").write_text(json.dumps(record), encoding="utf-8")
    return folder


def _files(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


class _KeptScratch(tempfile.TemporaryDirectory):
    """A TemporaryDirectory under the test's folder that is not removed: the test looks at what was written."""

    made: list[Path] = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, dir=_KeptScratch.root, **{k: v for k, v in kwargs.items() if k != "dir"})
        self._finalizer.detach()
        _KeptScratch.made.append(Path(self.name))

    def __exit__(self, *exc):
        return None

    root: str = ""


@pytest.fixture
def kept(tmp_path, monkeypatch) -> Path:
    """Every scratch folder `rerun` makes is kept, under the returned folder."""
    root = tmp_path / "scratch-root"
    root.mkdir()
    monkeypatch.setattr(_KeptScratch, "root", str(root))
    monkeypatch.setattr(_KeptScratch, "made", [])
    monkeypatch.setattr(tempfile, "TemporaryDirectory", _KeptScratch)
    return root


# ------------------------------------------------------- rerun: paths are names, not places
def _escape(target: Path) -> str:
    """A recorded path that, joined below any scratch folder, leads to ``target`` (enough '..' to reach /)."""
    return "/" + "../" * 40 + str(target).lstrip("/")


@pytest.mark.parametrize("kind", ["dotdot", "command", "relative", "empty", "nul", "newline", "dot", "double-slash"])
def test_a_hostile_record_writes_nothing_anywhere(tmp_path, kept, kind):
    """The attack of the issue: a record whose stored input is a .pth file for site-packages (which the
    next start of Python would run). It is refused in one line, and no file at all is written."""
    site = tmp_path / "lib" / "site-packages"
    site.mkdir(parents=True)
    payload = b"import os; open(os.path.expanduser('~/pwned'), 'w')\n"
    path, command, key = {
        "dotdot": (_escape(site / "evil.pth"), "simulate", "inputs[0].path"),
        "command": (_escape(site / "evil.pth"), "sensors", "command"),  # refused command: still nothing written
        "relative": ("lib/site-packages/evil.pth", "simulate", "inputs[0].path"),
        "empty": ("", "simulate", "inputs[0].path"),
        "nul": (str(site / "evil\x00.pth"), "simulate", "inputs[0].path"),
        "newline": (str(site / "evil\n.pth"), "simulate", "inputs[0].path"),
        "dot": (f"{tmp_path}/./evil.pth", "simulate", "inputs[0].path"),
        "double-slash": ("//" + str(site / "evil.pth").lstrip("/"), "simulate", "inputs[0].path"),
    }[kind]
    folder = _record(tmp_path / "rec", [_entry(path, payload)], command=command)
    before = _files(tmp_path)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"electroloc: error: {folder / 'run.json'}: {key}: "), lines
    assert res.exception is None or isinstance(res.exception, SystemExit)
    assert not (site / "evil.pth").exists()
    assert _files(tmp_path) == before  # not in site-packages, not in a scratch folder, not OUT: nothing


@pytest.mark.parametrize("kind", ["twice", "inside", "same-slot"])
def test_inputs_that_would_collide_are_refused_before_writing(tmp_path, kept, kind):
    """A file recorded twice, a file recorded inside another (a/b and a/b/c: a folder trick), or two
    entries for one option value: one line, nothing written (before, the second gave a traceback)."""
    first = str(tmp_path / "in" / "a.yaml")
    second = {"twice": first, "inside": first + "/b.yaml", "same-slot": str(tmp_path / "in" / "c.yaml")}[kind]
    entries = [_entry(first, b"one\n"), _entry(second, b"two\n", **({} if kind == "same-slot" else
                                                                    {"param": ..., "index": ...}))]
    folder = _record(tmp_path / "rec", entries)
    before = _files(tmp_path)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith(f"electroloc: error: {folder / 'run.json'}: inputs[1]")
    assert _files(tmp_path) == before


@pytest.mark.parametrize("change, key", [
    ({"plugins": ["not", "a", "mapping"]}, "plugins"),
    ({"versions": {"numpy": 1}}, "versions"),
    ({"argv": "electroloc simulate"}, "argv"),
    ({"inputs": "x"}, "inputs"),
    ({"index": True}, None),
    ({"index": "0"}, None),
    ({"bytes": 3}, "inputs[0].bytes"),
    ({"sha256": "A" * 64}, "inputs[0].sha256"),
    ({"mode": 0o755}, "inputs[0]."),
    ({"path": 7}, "inputs[0].path"),
])
def test_every_field_of_a_record_is_type_checked(tmp_path, kept, change, key):
    scenario = tmp_path / "in" / "s.yaml"
    entry = _entry(str(scenario), SCENARIO.encode())
    fields = {}
    for name, value in change.items():
        if name in ("plugins", "versions", "argv", "inputs"):
            fields[name] = value
        else:
            entry[name] = value
    folder = _record(tmp_path / "rec", [entry], params={"scenarios": [str(scenario)], "out": "x", "force": False,
                                                        "no_figures": True})
    if fields:
        record = json.loads((folder / "run.json").read_text())
        record.update(fields)
        (folder / "run.json").write_text(json.dumps(record))
    before = _files(tmp_path)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    line = res.stderr.strip()
    assert len(line.splitlines()) == 1 and line.startswith(f"electroloc: error: {folder / 'run.json'}: "), line
    if key is not None:
        assert line.startswith(f"electroloc: error: {folder / 'run.json'}: {key}"), line
    assert _files(tmp_path) == before


@pytest.mark.parametrize("text, what", [
    ('{"format": "electroloc-run/1", "command": "simulate", "command": "sensors", "params": {}, "inputs": []}',
     "appears twice"),
    ('{"format": "electroloc-run/1", "command": "simulate", "params": {"runs": ' + "9" * 5000 + '}, "inputs": []}',
     "is not valid JSON"),
])
def test_a_record_that_json_reads_two_ways_or_not_at_all_is_refused(tmp_path, text, what):
    (tmp_path / "rec").mkdir()
    (tmp_path / "rec" / "run.json").write_text(text)
    res = _run("rerun", tmp_path / "rec", "--out", tmp_path / "new")
    assert res.exit_code == 2 and what in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.output


def test_a_path_option_without_a_stored_copy_is_refused(tmp_path, kept):
    """A record may not make the re-run read a file it does not store (here, any file of the machine)."""
    config = tmp_path / "cfg.yaml"
    params = {"log": "/etc/passwd", "config": str(config), "out": "x", "observers": [], "sensor": None,
              "force": False, "figure_format": "png"}
    folder = _record(tmp_path / "rec", [_entry(str(config), b"name: c\n", role="config", param="config",
                                               index=None)], command="estimate", params=params)
    before = _files(tmp_path)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == (f"electroloc: error: {folder / 'run.json'}: params.log: names '/etc/passwd', a "
                                  "file of which the record stores no copy; a re-run reads only the stored copies")
    assert _files(tmp_path) == before


@pytest.mark.parametrize("command, param, slot", [
    ("sweep", "allow_scenarios", ["/somewhere"]),  # a folder option the re-run empties: an IndexError traceback
    ("simulate", "figure_format", "png"),  # not a file option at all
    ("simulate", "out", "x"),
])
def test_a_stored_input_in_the_place_of_an_option_that_is_not_an_input_file_is_refused(tmp_path, kept, command,
                                                                                      param, slot):
    sweep_file = tmp_path / "in" / "s.yaml"
    scenario = tmp_path / "in" / "base.yaml"
    other = tmp_path / "in" / "other.yaml"
    if command == "sweep":
        params = {"sweep_file": str(sweep_file), "allow_scenarios": [], "out": "x", "force": False, "workers": None,
                  "scheduler": None, "figure_format": "png"}
        inputs = [_entry(str(sweep_file), b"name: t\n", role="sweep", param="sweep_file", index=None),
                  _entry(str(scenario), SCENARIO.encode(), role="scenario", param=None, index=None)]
    else:
        params = None
        inputs = [_entry(str(scenario), SCENARIO.encode())]
    folder = _record(tmp_path / "rec", inputs, command=command, params=params)
    record = json.loads((folder / "run.json").read_text(encoding="utf-8"))
    record["params"][param] = slot
    record["inputs"].append(_entry(str(other), b"x: 1\n", role="input", param=param,
                                   index=0 if isinstance(slot, list) else None))
    (folder / "run.json").write_text(json.dumps(record), encoding="utf-8")
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == (f"electroloc: error: {folder / 'run.json'}: inputs[{len(inputs)}].param: "
                                  f"'{param}' is not an option of 'electroloc {command}' that names an input file; "
                                  "a re-run replaces only those with stored copies")
    assert _KeptScratch.made == [] and _files(kept) == set() and not (tmp_path / "new").exists()


def test_a_refused_option_writes_nothing(tmp_path, kept):
    scenario = tmp_path / "in" / "s.yaml"
    params = {"scenarios": [str(scenario)], "out": "x", "force": False, "figure_format": "tiff-or-so",
              "no_figures": True}
    folder = _record(tmp_path / "rec", [_entry(str(scenario), SCENARIO.encode())], params=params)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2 and "option 'figure_format'" in res.stderr, res.output
    assert _KeptScratch.made == [] and _files(kept) == set()


def test_the_copies_go_only_below_the_scratch_folder_at_names_electroloc_chooses(tmp_path, kept):
    """A valid re-run: the scenario and the inputs CSV it names relatively are written below
    scratch/inputs, keeping their relative places, and nothing else is written there."""
    folder = tmp_path / "in" / "scen"
    (folder / "data").mkdir(parents=True)
    (folder / "data" / "drive.csv").write_text("t,V,psi_dot\n0,1.0,0\n1,0.8,0.2\n3,0.8,-0.1\n")
    data = yaml.safe_load(SCENARIO)
    data.update(name="driven", duration=1.0, inputs={"file": "data/drive.csv"})
    (folder / "driven.yaml").write_text(yaml.safe_dump(data))
    first = tmp_path / "first"
    assert _run("simulate", folder / "driven.yaml", "--no-figures", "--out", first).exit_code == 0
    res = _run("rerun", first, "--out", tmp_path / "again")
    assert res.exit_code == 0, res.output
    (scratch,) = _KeptScratch.made
    assert _files(scratch) == {"inputs", "inputs/driven.yaml", "inputs/data", "inputs/data/drive.csv"}
    assert (scratch / "inputs" / "data" / "drive.csv").read_bytes() == (folder / "data" / "drive.csv").read_bytes()
    record = json.loads((tmp_path / "again" / "run.json").read_text())
    assert [i["path"] for i in record["inputs"]] == [str(folder / "driven.yaml"), str(folder / "data" / "drive.csv")]


def test_the_library_writes_copies_one_name_at_a_time_and_never_through_a_link(tmp_path):
    """write_rerun_inputs refuses a scratch folder that is not new, and a planted link is not followed."""
    scenario = tmp_path / "in" / "sub" / "s.yaml"
    folder = _record(tmp_path / "rec", [_entry(str(scenario), b"x\n"),
                                        _entry(str(tmp_path / "in" / "t.yaml"), b"y\n", param=..., index=...)])
    plan = provenance.read_rerun(folder)
    assert [s.name for s in plan.stored] == ["sub/s.yaml", "t.yaml"] and plan.scratch is None
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "inputs").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    with pytest.raises(electroloc.errors.OutputError, match="must be a new, empty folder"):
        provenance.write_rerun_inputs(plan, busy)
    assert not (tmp_path / "elsewhere").exists()
    provenance.write_rerun_inputs(plan, tmp_path / "fresh")
    assert plan.params["scenarios"] == [str(tmp_path / "fresh" / "inputs" / "sub" / "s.yaml")]
    assert (tmp_path / "fresh" / "inputs" / "sub" / "s.yaml").read_bytes() == b"x\n"


# ------------------------------------------------------- rerun: special files never hang it
@pytest.mark.parametrize("kind", ["fifo", "device"])
def test_run_json_must_be_a_regular_file(tmp_path, kind):
    """A FIFO as run.json blocked `rerun` forever (and /dev/zero read without end): now one line at once."""
    folder = tmp_path / "rec"
    folder.mkdir()
    if kind == "fifo":
        os.mkfifo(folder / "run.json")
    else:
        (folder / "run.json").symlink_to("/dev/zero")
    res = _cli("rerun", folder, "--out", tmp_path / "new", cwd=tmp_path, timeout=30)
    assert res.returncode == 2, res.stderr
    what = "a named pipe (FIFO)" if kind == "fifo" else "a character device"
    assert res.stderr.strip() == (f"electroloc: error: {folder / 'run.json'}: is {what}, not a regular file; "
                                  "a run record is one electroloc wrote")


def test_a_recorded_original_that_is_a_fifo_is_noted_not_waited_on(tmp_path):
    """rerun compares each recorded original with its copy: a FIFO at that path blocked it forever."""
    fifo = tmp_path / "s.yaml"
    os.mkfifo(fifo)
    folder = _record(tmp_path / "rec", [_entry(str(fifo), SCENARIO.encode())])
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep").write_text("not electroloc's")
    res = _cli("rerun", folder, "--out", busy, cwd=tmp_path, timeout=60)  # refused at --out, after the notes
    assert f"note: {fifo} is a named pipe (FIFO), not a regular file; re-running from the copy stored in " \
           "run.json" in res.stderr
    assert res.returncode == 2 and "folder exists and is not empty" in res.stderr.strip().splitlines()[-1]


# ------------------------------------------------------- the staging folder
def test_a_staging_folder_removed_mid_write_is_not_published(tmp_path, monkeypatch):
    """Removed after the first table: the writers' mkdir(parents=True) made it again, empty, and the run
    published a folder without trajectory.csv and its marker, with exit 0."""
    import shutil

    from electroloc import outputs

    real = outputs.write_table
    calls = []

    def write_then_remove_the_stage(frame, stem, *args, **kwargs):
        path = real(frame, stem, *args, **kwargs)
        calls.append(path)
        if len(calls) == 1:
            shutil.rmtree(Path(path).parent.parent)  # OUT's staging folder
        return path

    monkeypatch.setattr(outputs, "write_table", write_then_remove_the_stage)
    out = tmp_path / "out"
    res = _run("simulate", SCENARIOS / "perpendicular.yaml", "--no-figures", "--out", out)
    assert len(calls) >= 2
    assert res.exit_code == 2, res.output
    assert res.stderr.strip().splitlines()[-1] == (
        f"electroloc: error: {out}: the staging folder {calls[0].parent.parent.name} was "
                                  "removed or replaced while the results were written, so some would be missing; "
                                  f"{out} not created")
    assert sorted(p.name for p in tmp_path.iterdir()) == []


# ------------------------------------------------------- estimate: the record stores the bytes it used
CONFIG = """
name: cfg
noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}
observers:
  - name: F
    sensor: four-hemispheres
    initial_estimates: [[2.0, 0.1]]
    P0: [1.0, 1.0]
"""
RUN = """
name: run
duration: 1.0
dt: 0.01
seed: {seed}
state: {{d: 3.0, alpha: 0.4}}
inputs: {{V: 1.0, psi_dot: 0.25}}
noise: {{I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}}
observers:
  - name: F
    sensor: four-hemispheres
    initial_estimates: [[2.0, 0.1]]
    P0: [1.0, 1.0]
"""


@pytest.fixture
def two_logs(tmp_path) -> tuple[Path, Path, Path]:
    """Two different logs of the same sensor, and a configuration that reads them."""
    logs = []
    for seed in (1, 2):
        (tmp_path / f"run{seed}.yaml").write_text(RUN.format(seed=seed))
        sim = electroloc.simulate(electroloc.load_scenario(tmp_path / f"run{seed}.yaml"))
        logs.append(write_log(sim.log("four-hemispheres"), tmp_path / f"log{seed}"))
    (tmp_path / "cfg.yaml").write_text(CONFIG)
    return logs[0], logs[1], tmp_path / "cfg.yaml"


def _logged(out: Path) -> dict:
    return next(i for i in json.loads((out / "run.json").read_text())["inputs"] if i["role"] == "log")


@pytest.mark.slow
def test_a_log_swapped_while_estimate_runs_is_recorded_as_the_bytes_used(tmp_path, two_logs, monkeypatch):
    """The log is replaced by another (a rename) once it has been read: the record stored the other one,
    though the results came from the first. Now the record holds the bytes the results came from."""
    log, other, cfg = two_logs
    reference = tmp_path / "reference"
    assert _run("estimate", log, "--config", cfg, "--out", reference).exit_code == 0
    original = log.read_bytes()

    from electroloc import logs

    real = logs.read_log

    def read_then_swap(path, *args, **kwargs):
        result = real(path, *args, **kwargs)
        os.replace(other, log)
        return result

    monkeypatch.setattr(logs, "read_log", read_then_swap)
    out = tmp_path / "out"
    res = _run("estimate", log, "--config", cfg, "--out", out)
    assert res.exit_code == 0, res.output
    assert log.read_bytes() != original  # the swap happened
    entry = _logged(out)
    assert entry["sha256"] == hashlib.sha256(original).hexdigest() and entry["content"].encode() == original
    assert entry["path"] == str(log.resolve())
    assert (out / "estimates.csv").read_bytes() == (reference / "estimates.csv").read_bytes()


@pytest.mark.slow
def test_a_log_swapped_before_it_is_parsed_is_read_as_recorded(tmp_path, two_logs, monkeypatch):
    """Swapped (a rename) after it was hashed and before it was parsed: the parser still reads the file that
    was hashed, through its descriptor, and the record matches it."""
    if not os.path.isdir("/proc/self/fd"):
        pytest.skip("needs /proc/self/fd")
    log, other, cfg = two_logs
    original = log.read_bytes()
    reference = tmp_path / "reference"
    assert _run("estimate", log, "--config", cfg, "--out", reference).exit_code == 0

    from electroloc import logs

    real = logs.read_log

    def swap_then_read(path, *args, **kwargs):
        os.replace(other, log)
        return real(path, *args, **kwargs)

    monkeypatch.setattr(logs, "read_log", swap_then_read)
    out = tmp_path / "out"
    res = _run("estimate", log, "--config", cfg, "--out", out)
    assert res.exit_code == 0, res.output
    assert _logged(out)["sha256"] == hashlib.sha256(original).hexdigest()
    assert (out / "estimates.csv").read_bytes() == (reference / "estimates.csv").read_bytes()
    assert f"read {log}: " in res.stderr  # the messages name the log as given, not the private link


def test_a_log_rewritten_in_place_while_it_is_read_is_refused(tmp_path, two_logs, monkeypatch):
    """Rewritten in place (the same file) during the read: what was parsed is not what was hashed; refused."""
    log, other, cfg = two_logs

    from electroloc import logs

    real = logs.read_log

    def rewrite_then_read(path, *args, **kwargs):
        with open(log, "r+b") as fh:
            fh.write(other.read_bytes())
        return real(path, *args, **kwargs)

    monkeypatch.setattr(logs, "read_log", rewrite_then_read)
    out = tmp_path / "out"
    res = _run("estimate", log, "--config", cfg, "--out", out)
    assert res.exit_code == 2, res.output
    # The reader's own check (its size and times since the memory check) finds it first; the pinned
    # read's hash check behind it would refuse it too.
    assert res.stderr.strip().splitlines()[-1] == (
        f"electroloc: error: {log}: changed after it was sized for the memory check (replaced or written to); run "
        "the command again once the log is complete")
    assert not out.exists()


def test_an_error_in_a_pinned_log_names_the_log_as_given(tmp_path, two_logs):
    log, _, cfg = two_logs
    text = log.read_text().splitlines()
    text[3] = text[3].replace(text[3].split(",")[0], "oops", 1)
    log.write_text("\n".join(text) + "\n")
    res = _run("estimate", log, "--config", cfg, "--out", tmp_path / "out")
    assert res.exit_code == 2
    assert res.stderr.strip().startswith(f"electroloc: error: {log}: line 4, column t: is not a number"), res.output


def test_a_recorded_scheduler_is_not_contacted(tmp_path, monkeypatch):
    """A record of a sweep names the Dask scheduler it ran on: a re-run that connected to it would take
    pickles from an address the record chose. It runs here instead, and says so."""
    base = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    base.pop("paper_reference", None)
    base_text = yaml.safe_dump(base).encode()
    sweep_text = yaml.safe_dump({"name": "t", "scenario": "base.yaml", "runs": 2, "figures": [],
                                 "axes": [{"key": "spacing", "values": [0.8, 1.0]}]}).encode()
    sweep_file, base_file = tmp_path / "in" / "sweep.yaml", tmp_path / "in" / "base.yaml"
    params = {"sweep_file": str(sweep_file), "out": "x", "workers": None, "scheduler": "tcp://198.51.100.7:8786",
              "force": False, "figure_format": "png"}
    folder = _record(tmp_path / "rec", [_entry(str(sweep_file), sweep_text, role="sweep", param="sweep_file",
                                               index=None),
                                        _entry(str(base_file), base_text, param=..., index=...)],
                     command="sweep", params=params)
    import electroloc.sweep

    engines = []

    def no_engine(workers=None, scheduler=None):
        engines.append((workers, scheduler))
        raise electroloc.errors.ElectrolocError("test: stopped before any work")

    monkeypatch.setattr(electroloc.sweep, "make_engine", no_engine)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert engines == [(None, None)], res.output
    assert ("note: the sweep ran on the Dask scheduler 'tcp://198.51.100.7:8786'; the re-run runs here instead, "
            "with the recorded --workers (a cluster: `electroloc sweep --scheduler`)") in res.stderr
    assert res.exit_code == 2 and res.stderr.strip().endswith("test: stopped before any work")


@pytest.mark.parametrize("command, name, value, message", [
    ("simulate", "no_figures", 1.5, "option 'no_figures': 1.5 is not a value it takes"),
    ("simulate", "figure_format", {"a": 1}, "option 'figure_format': a dict of 1 item(s) is not a value it takes"),
    ("observability", "order", [], "option 'order': a list of 0 item(s) is not a value it takes"),
    ("observe", "runs", {}, "option 'runs': a dict of 0 item(s) is not a value it takes"),
    ("simulate", "scenarios", [], "option 'scenarios' is required, and the record gives it no value"),
])
def test_an_option_of_the_wrong_shape_is_one_line_and_writes_nothing(tmp_path, kept, command, name, value,
                                                                     message):
    """Before, a mapping for an integer option (TypeError), a number for a flag (AttributeError) or no
    scenario at all (ZeroDivisionError in the figure) gave a traceback."""
    scenario = str(tmp_path / "in" / "s.yaml")
    params = {"scenarios": [scenario], "out": "x", "force": False}
    params[name] = value
    entries = [_entry(scenario, SCENARIO.encode())] if params["scenarios"] else []
    folder = _record(tmp_path / "rec", entries, command=command, params=params)
    res = _run("rerun", folder, "--out", tmp_path / "new")
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == f"electroloc: error: {folder}: run.json: {message}"
    assert _KeptScratch.made == []


def test_a_scenario_swapped_after_it_was_loaded_is_not_recorded_as_the_one_used(tmp_path, monkeypatch):
    """The record must hold what the run read: a scenario file replaced between its loading and its
    recording (the record would hold the other file, seed 99) is refused in one line."""
    scenario, other = tmp_path / "s.yaml", tmp_path / "other.yaml"
    scenario.write_text(SCENARIO)
    other.write_text(SCENARIO.replace("seed: 2", "seed: 99"))
    import electroloc.scenario

    real = electroloc.scenario.load_scenario

    def load_then_swap(path):
        loaded = real(path)
        os.replace(other, scenario)
        return loaded

    monkeypatch.setattr(electroloc.scenario, "load_scenario", load_then_swap)
    out = tmp_path / "out"
    res = _run("simulate", scenario, "--no-figures", "--out", out)
    assert res.exit_code == 2, res.output
    assert res.stderr.strip() == (f"electroloc: error: {scenario}: changed while electroloc ran (it was replaced or "
                                  "rewritten after the run first looked at it), so the record might not hold what "
                                  "the run read: run again")
    assert not out.exists()
