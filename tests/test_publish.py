"""Publishing output folders under signals, kills, concurrent writers and hostile paths.

The signal tests run real child processes of ``electroloc simulate`` and
stop them in the publishing window (widened by the ``ELECTROLOC_TEST_PAUSE``
hook), then look at what is on disk: ``--out`` must hold the complete old
or the complete new result, the exit status and message must say which,
and whatever a SIGKILL left must be cleared by the next run.
"""

from __future__ import annotations

import fcntl
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import publish
from electroloc.cli import main
from electroloc.errors import OutputError
from electroloc.outputs import MARKER, claim_output, staged_output

ROOT = Path(__file__).resolve().parent.parent


def _scenario(folder: Path, name: str, **changes) -> Path:
    """A short perpendicular approach (fast to simulate) under another name."""
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(name=name, duration=2.5, **changes)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _run(args, cwd: Path | None = None, monkeypatch=None):
    if cwd is not None:
        monkeypatch.chdir(cwd)
    return CliRunner().invoke(main, [str(a) for a in args])


def _listing(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


def _holds(out: Path) -> str:
    """Which result ``out`` holds: 'old', 'new', or a description of something else."""
    if not out.exists():
        return "absent"
    subs = sorted(p.name for p in out.iterdir() if p.is_dir())
    complete = all((out / s / "trajectory.csv").is_file() for s in subs) and (out / "run.json").is_file() \
        and (out / MARKER).is_file() and (out / "paths.png").is_file()
    return subs[0] if len(subs) == 1 and complete else f"incomplete {subs}"


# ------------------------------------------------------ the signal tests
#: case -> (signal, pause point, use the two-rename fallback)
CASES = {
    "SIGINT-while-writing": (signal.SIGINT, "staged", False),
    "SIGTERM-while-writing": (signal.SIGTERM, "staged", False),
    "SIGHUP-while-writing": (signal.SIGHUP, "staged", False),
    "SIGKILL-while-writing": (signal.SIGKILL, "staged", False),
    "SIGINT-during-swap": (signal.SIGINT, "published", False),
    "SIGKILL-during-swap": (signal.SIGKILL, "published", False),
    "SIGTERM-between-renames": (signal.SIGTERM, "moved-aside", True),
    "SIGKILL-between-renames": (signal.SIGKILL, "moved-aside", True),
    "second-writer": (None, "staged", False),
}


def _child_env(point: str, flag: Path, fallback: bool) -> dict:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ELECTROLOC_TEST_")}
    env.update(MPLBACKEND="Agg", ELECTROLOC_TEST_PAUSE=f"{point}={flag}")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    if fallback:
        env["ELECTROLOC_TEST_NO_EXCHANGE"] = "1"
    return env


@pytest.fixture(scope="module")
def signalled(tmp_path_factory):
    """Run every case's child at once (they spend most of their time importing), signal each at its pause."""
    base = tmp_path_factory.mktemp("signals")
    old, new = _scenario(base / "in", "old"), _scenario(base / "in", "new", seed=7)
    template = base / "template"
    res = CliRunner().invoke(main, ["simulate", str(old), "--out", str(template / "out")])
    assert res.exit_code == 0, res.output
    children = {}
    for case, (_sig, point, fallback) in CASES.items():
        folder = base / case
        shutil.copytree(template, folder)
        flag = base / f"{case}.flag"
        proc = subprocess.Popen(
            [sys.executable, "-m", "electroloc.cli", "simulate", str(new), "--out", "out", "--force"],
            cwd=folder, env=_child_env(point, flag, fallback), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
            text=True,
        )
        children[case] = (proc, flag, folder)
    results = {}
    deadline = time.monotonic() + 240
    for case, (proc, flag, folder) in children.items():
        while not flag.exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.02)
        assert flag.exists(), f"{case}: the child never reached its pause: {proc.communicate()[1]}"
        sig, point, fallback = CASES[case]
        extra = None
        if sig is None:  # a second writer while the first holds the folder
            extra = CliRunner().invoke(main, ["simulate", str(old), "--out", str(folder / "out"), "--force"])
            Path(f"{flag}.go").write_text("")
        else:
            proc.send_signal(sig)
            if point != "staged" and sig != signal.SIGKILL:
                time.sleep(0.2)  # let the shielded child record the signal, then let it go on
                Path(f"{flag}.go").write_text("")
        _, err = proc.communicate(timeout=120)
        results[case] = (proc.returncode, err, folder, extra)
    return results


@pytest.mark.slow
@pytest.mark.parametrize("case", ["SIGINT-while-writing", "SIGTERM-while-writing", "SIGHUP-while-writing"])
def test_signal_while_writing_keeps_the_old_result_and_leaves_nothing(signalled, case):
    rc, err, folder, _ = signalled[case]
    sig = CASES[case][0]
    assert rc == 128 + sig, err
    assert err.strip().splitlines()[-1] == (f"electroloc: interrupted by {sig.name}; "
                                            "out left as it was (the earlier results)")
    assert "Traceback" not in err and "Aborted" not in err
    assert _listing(folder) == ["out"]  # no staging folder, no lock file
    assert _holds(folder / "out") == "old"


@pytest.mark.slow
def test_sigkill_while_writing_leaves_a_staging_folder_the_next_run_removes(signalled, monkeypatch):
    rc, err, folder, _ = signalled["SIGKILL-while-writing"]
    assert rc == -signal.SIGKILL
    assert _holds(folder / "out") == "old"
    left = [n for n in _listing(folder) if n != "out"]
    assert sorted(n.split("-")[0] for n in left) == [".out.lock", ".out.tmp"], left
    stage = next(n for n in left if n.startswith(".out.tmp-"))
    assert _holds(folder / stage) == "new"  # complete, but never published
    res = _run(["simulate", folder.parent / "in" / "new.yaml", "--out", "out", "--force"], folder, monkeypatch)
    assert res.exit_code == 0, res.output
    assert f"note: removed {folder / stage} (" in res.stderr and "left by an interrupted run" in res.stderr
    assert _listing(folder) == ["out"] and _holds(folder / "out") == "new"


@pytest.mark.slow
def test_sigint_during_the_swap_is_a_success_and_says_so(signalled):
    rc, err, folder, _ = signalled["SIGINT-during-swap"]
    assert rc == 0, err
    assert err.strip().splitlines()[-1] == ("electroloc: wrote out; SIGINT arrived during the final swap, "
                                            "after the results were complete")
    assert _listing(folder) == ["out"] and _holds(folder / "out") == "new"


@pytest.mark.slow
def test_sigkill_after_the_swap_leaves_the_old_result_aside_for_the_next_run(signalled, monkeypatch):
    rc, err, folder, _ = signalled["SIGKILL-during-swap"]
    assert rc == -signal.SIGKILL
    assert _holds(folder / "out") == "new"  # the exchange had happened
    aside = [n for n in _listing(folder) if n.startswith(".out.tmp-")]
    assert len(aside) == 1 and _holds(folder / aside[0]) == "old"
    res = _run(["simulate", folder.parent / "in" / "new.yaml", "--out", "out2"], folder, monkeypatch)
    assert res.exit_code == 0, res.output  # another name in the same parent clears it too
    assert f"note: removed {folder / aside[0]}" in res.stderr
    assert _listing(folder) == ["out", "out2"] and _holds(folder / "out") == "new"


@pytest.mark.slow
def test_fallback_sigterm_between_the_two_renames_is_held_back(signalled):
    rc, err, folder, _ = signalled["SIGTERM-between-renames"]
    assert rc == 0, err
    assert "electroloc: wrote out; SIGTERM arrived during the final swap" in err
    assert _listing(folder) == ["out"] and _holds(folder / "out") == "new"


@pytest.mark.slow
def test_fallback_sigkill_between_the_renames_is_undone_by_the_next_run(signalled, monkeypatch):
    rc, err, folder, _ = signalled["SIGKILL-between-renames"]
    assert rc == -signal.SIGKILL
    assert _holds(folder / "out") == "absent"  # the one instant the fallback cannot cover
    old = [n for n in _listing(folder) if n.startswith(".out.old-")]
    assert len(old) == 1 and _holds(folder / old[0]) == "old"
    # The next run puts the old result back before anything else, then refuses to replace it without --force.
    res = _run(["simulate", folder.parent / "in" / "new.yaml", "--out", "out"], folder, monkeypatch)
    assert res.exit_code == 2
    lines = res.stderr.strip().splitlines()
    assert lines[0] == f"note: restored {folder / 'out'} from {old[0]}: a run was killed while replacing it"
    assert lines[-1] == "electroloc: error: out: folder exists and is not empty; pass --force to replace it"
    assert any(line.startswith(f"note: removed {folder}/.out.tmp-") for line in lines)
    assert _listing(folder) == ["out"] and _holds(folder / "out") == "old"


@pytest.mark.slow
def test_a_second_writer_is_refused_and_the_first_wins(signalled):
    rc, err, folder, second = signalled["second-writer"]
    assert second.exit_code == 2
    line = second.stderr.strip().splitlines()[-1]
    assert line.startswith(f"electroloc: error: {folder / 'out'}: another electroloc run (pid ")
    assert line.endswith("is writing it; wait for it to finish or choose another --out")
    assert "simulated" not in second.stderr  # refused before any work
    assert rc == 0, err
    assert err.strip().splitlines()[-1] == "wrote out"
    assert _listing(folder) == ["out"] and _holds(folder / "out") == "new"


# --------------------------------------------------------- in-process
def test_a_failed_body_removes_the_stage_and_the_lock(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(RuntimeError):
        with staged_output(out) as stage:
            (stage / "half.csv").write_text("1,2")
            raise RuntimeError("boom")
    assert _listing(tmp_path) == []


def test_staged_output_writes_the_marker_and_a_record(tmp_path):
    scenario = _scenario(tmp_path / "in", "rec")
    with staged_output(tmp_path / "out", inputs=[scenario], provenance={"command": "test", "note": 1}) as stage:
        (stage / "a.csv").write_text("x\n1\n")
    assert _listing(tmp_path / "out") == [MARKER, "a.csv", "run.json"]
    import json

    record = json.loads((tmp_path / "out" / "run.json").read_text())
    assert record["command"] == "test" and record["note"] == 1
    assert [i["path"] for i in record["inputs"]] == [str(scenario.resolve())]
    assert _listing(tmp_path) == ["in", "out"]


def test_a_failed_exchange_keeps_the_earlier_result(tmp_path, monkeypatch):
    out = tmp_path / "out"
    with staged_output(out) as stage:
        (stage / "old.csv").write_text("earlier result")
    real = publish._renameat2

    def failing(src, dst, flags):
        if flags == publish._RENAME_EXCHANGE:
            raise OSError(5, "Input/output error")
        return real(src, dst, flags)

    monkeypatch.setattr(publish, "_renameat2", failing)
    with pytest.raises(OutputError) as err:
        with staged_output(out, force=True) as stage:
            (stage / "new.csv").write_text("new")
    assert str(err.value) == (f"{out}: cannot publish the results: Input/output error; "
                              f"{out} left as it was (the earlier results)")
    assert (out / "old.csv").read_text() == "earlier result" and not (out / "new.csv").exists()
    assert _listing(tmp_path) == ["out"]


def test_fallback_failed_second_rename_puts_the_earlier_result_back(tmp_path, monkeypatch):
    monkeypatch.setenv("ELECTROLOC_TEST_NO_EXCHANGE", "1")
    out = tmp_path / "out"
    with staged_output(out) as stage:
        (stage / "old.csv").write_text("earlier result")
    real = os.rename

    def flaky(src, dst):
        if Path(src).name.startswith(".out.tmp-") and Path(dst) == out:
            raise OSError(28, "No space left on device")
        return real(src, dst)

    monkeypatch.setattr(os, "rename", flaky)
    with pytest.raises(OutputError, match="cannot publish the results: No space left on device"):
        with staged_output(out, force=True) as stage:
            (stage / "new.csv").write_text("new")
    assert (out / "old.csv").read_text() == "earlier result"
    assert _listing(tmp_path) == ["out"]
    monkeypatch.setattr(os, "rename", real)
    with staged_output(out, force=True) as stage:  # and the fallback publishes
        (stage / "new.csv").write_text("new")
    assert (out / "new.csv").is_file() and not (out / "old.csv").exists() and _listing(tmp_path) == ["out"]


def test_a_lock_held_elsewhere_refuses_with_its_pid(tmp_path, monkeypatch):
    monkeypatch.setattr(publish, "LOCK_WAIT", 0.1)
    lock = tmp_path / ".out.lock"
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)
    os.write(fd, b"4242\n")
    fcntl.flock(fd, fcntl.LOCK_EX)  # as another process would (a second open file description)
    try:
        with pytest.raises(OutputError, match=r"out: another electroloc run \(pid 4242\) is writing it"):
            with claim_output(tmp_path / "out"):
                pass
    finally:
        os.close(fd)
    with claim_output(tmp_path / "out") as claim:  # free again: a stale file does not block
        assert not claim.published
    assert _listing(tmp_path) == []


def test_nested_claims_share_the_lock(tmp_path):
    with claim_output(tmp_path / "out") as outer:
        with staged_output(tmp_path / "out") as stage:
            (stage / "x.csv").write_text("1\n")
        assert outer.published and (tmp_path / ".out.lock").exists()
    assert _listing(tmp_path) == ["out"]


@pytest.mark.slow
def test_leftovers_are_removed_or_named(tmp_path, monkeypatch):
    (tmp_path / "out").mkdir()
    (tmp_path / "out" / MARKER).write_text("")
    ours = tmp_path / ".out.tmp-abcd1234"
    (ours / "slalom").mkdir(parents=True)
    (ours / MARKER).write_text("")
    (ours / "slalom" / "runs.csv").write_bytes(b"0" * 300_000)
    empty = tmp_path / ".results.tmp-zz99zz99"  # killed right after mkdtemp, another name
    empty.mkdir()
    foreign = tmp_path / ".notes.tmp-qqqq1111"
    foreign.mkdir()
    (foreign / "mine.txt").write_text("not electroloc's")
    other_file = tmp_path / ".x.old-abcdefgh"
    other_file.write_text("a file, not a folder")
    res = _run(["simulate", _scenario(tmp_path / "in", "a"), "--out", "out", "--force"], tmp_path, monkeypatch)
    assert res.exit_code == 0, res.output
    notes = [l for l in res.stderr.splitlines() if l.startswith("note: ")]
    assert f"note: removed {ours} (0.3 MB), left by an interrupted run" in notes
    assert f"note: removed {empty} (0 kB), left by an interrupted run" in notes
    assert (f"note: left {foreign} alone: it is named like an electroloc staging folder but has no {MARKER}"
            in notes)
    assert len(notes) == 4, notes
    assert _listing(tmp_path) == [".notes.tmp-qqqq1111", ".x.old-abcdefgh", "in", "out"]


def test_leftovers_of_a_live_run_are_not_touched(tmp_path):
    live = tmp_path / ".busy.tmp-abcd1234"
    live.mkdir()
    (live / MARKER).write_text("")
    fd = os.open(tmp_path / ".busy.lock", os.O_RDWR | os.O_CREAT)
    fcntl.flock(fd, fcntl.LOCK_EX)
    try:
        notes = []
        publish.remove_leftovers(tmp_path, notes.append)
        assert notes == [] and live.is_dir()
    finally:
        os.close(fd)


@pytest.mark.slow
@pytest.mark.parametrize("where", ["scenario", "inputs CSV"])
def test_force_never_deletes_an_input_of_its_run(tmp_path, monkeypatch, where):
    # OUT inside the scenarios' folder, so that an inputs CSV in OUT is one the scenario may name.
    out = tmp_path / "in" / "out"
    assert _run(["simulate", _scenario(tmp_path / "in", "first"), "--out", out]).exit_code == 0
    if where == "scenario":
        scenario = _scenario(out, "inside")
        victim = scenario
    else:
        victim = out / "inputs.csv"
        victim.write_text("t,V,psi_dot\n0,1,0\n10,1,0\n")
        scenario = _scenario(tmp_path / "in", "csv", inputs={"file": "out/inputs.csv"})
    before = victim.read_bytes()
    res = _run(["simulate", scenario, "--out", out, "--force"])
    assert res.exit_code == 2
    role = "scenario" if where == "scenario" else "inputs"
    assert res.stderr.strip().splitlines() == [
        f"electroloc: error: {out}: holds {victim if where == 'scenario' else victim.resolve()}, an input of this run "
        f"({role}); replacing {out} would delete it: move it out of {out} or choose another --out"
    ]
    assert "simulated" not in res.stderr and victim.read_bytes() == before
    assert _holds(out) == "first" and _listing(tmp_path) == ["in"]


def test_a_missing_parent_is_not_left_behind_by_a_refused_run(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [unclosed\n")
    res = _run(["simulate", bad, "--out", tmp_path / "new" / "deeper" / "out"])
    assert res.exit_code == 2
    assert _listing(tmp_path) == ["bad.yaml"]


def _without_root_overrides():
    """In the child, before exec: drop CAP_DAC_OVERRIDE and CAP_DAC_READ_SEARCH, so that root obeys permissions."""
    import ctypes

    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):  # PR_CAPBSET_DROP = 24 removes them from the bounding set; exec then loses them
        if libc.prctl(24, cap, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def test_an_unsearchable_parent_is_one_line(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    out = locked / "results"
    args = [sys.executable, "-m", "electroloc.cli", "simulate", str(SCENARIOS / "perpendicular.yaml"),
            "--out", str(out)]
    env = {**os.environ, "MPLBACKEND": "Agg",
           "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    os.chmod(locked, 0o600)  # readable, not searchable
    try:
        proc = subprocess.run(args, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
                              preexec_fn=_without_root_overrides if os.geteuid() == 0 else None)
    finally:
        os.chmod(locked, 0o700)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip() == f"electroloc: error: {out}: cannot look inside {locked}: permission denied"
    assert _listing(locked) == []
