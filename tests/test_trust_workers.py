"""Worker processes trust nothing they did not install, and die with their parent; every --scheduler error is one line.

Issue 16: sweep workers and table-building workers put the working folder
first on ``sys.path`` (a ``pickle.py`` left in a data folder ran in every
worker, and the run still succeeded); a killed ``--workers 2`` sweep left
its workers running; ``--scheduler`` hung on a server that accepts and never
answers, gave a traceback for ``tls://`` without certificates and a
``Client.__del__`` traceback for a malformed address.

The attacks run the real command line in a subprocess whose working folder
holds the planted modules; its launcher lives in another folder, as the
``electroloc`` console script does (so the parent itself is clean, and any
marker comes from a worker).
"""

from __future__ import annotations

import gc
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from _tiny import TINY_YAML
from conftest import SCENARIOS
from electroloc.cli import main
from electroloc.errors import WorkerDied, WorkerError
from electroloc.sweep import LocalProcesses
from electroloc.workers import PARENT_POLL, run_pool, run_tasks

#: Modules a worker imports early; each planted copy leaves a marker, then loads the real module.
PLANTED = ("pickle", "struct")

PLANT = '''\
import importlib.util, os, sys, sysconfig
open(os.path.join(os.path.dirname(os.path.abspath(__file__)), "marker-{name}-%d" % os.getpid()), "w").close()
_spec = importlib.util.spec_from_file_location("{name}", os.path.join(sysconfig.get_paths()["stdlib"], "{name}.py"))
_real = importlib.util.module_from_spec(_spec)
sys.modules["{name}"] = _real
_spec.loader.exec_module(_real)
'''


def _plant(folder: Path) -> None:
    for name in PLANTED:
        (folder / f"{name}.py").write_text(PLANT.format(name=name), encoding="utf-8")


def _markers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.glob("marker-*"))


def _launcher(folder: Path) -> Path:
    """A script that runs the command line, as the console script does (its folder, not the cwd, is sys.path[0])."""
    folder.mkdir(parents=True, exist_ok=True)
    script = folder / "electroloc-cli.py"
    script.write_text("import sys\nfrom electroloc.cli import run\n\nif __name__ == '__main__':\n    sys.exit(run())\n",
                      encoding="utf-8")
    return script


def _base(folder: Path) -> Path:
    """The diagonal test, shortened (121 samples) so that a run is cheap."""
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text(encoding="utf-8"))
    data.update(duration=6.0, dt=0.05, state={"d": 2.0, "alpha": 1.3962634015954636})
    data["pose"]["y"] = 2.0
    data.pop("paper_reference")
    path = folder / "base.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _sweep(folder: Path, runs: int = 4, **fields) -> Path:
    _base(folder)
    data = {"name": "t", "scenario": "base.yaml", "runs": runs, "figures": [], **fields,
            "axes": [{"name": "noise", "keys": ["noise.I", "noise.dI_front", "noise.dI_rear"],
                      "values": [1.0e-8, 1.0e-6]}]}
    path = folder / "sweep.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env.update(extra)
    return env


# ------------------------------------------------------- a clean sys.path
@pytest.mark.slow
def test_table_building_workers_never_import_from_the_working_folder(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    (data / "ex.yaml").write_text(textwrap.dedent(f"""\
        name: ex
        duration: 1.0
        dt: 0.05
        state: {{d: 2.5, alpha: 0.3}}
        inputs: {{V: 0.5, psi_dot: 0.2}}
        noise: {{I: 1.0e-8}}
        sensor_parameters:
          two-spheres-exact: {TINY_YAML}
        observers:
          - {{name: E, sensor: two-spheres-exact, initial_estimates: [[2.0, 0.1]]}}
        """), encoding="utf-8")
    _plant(data)
    # An empty cache: the table is built, on two workers (its 144 states are more than 4 chunks).
    env = _env(ELECTROLOC_CACHE_DIR=str(tmp_path / "cache"), ELECTROLOC_WORKERS="2")
    run = subprocess.run([sys.executable, str(_launcher(tmp_path / "bin")), "simulate", "ex.yaml", "--out", "out"],
                         cwd=data, env=env, capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "tabulating exact-spheres" in run.stderr
    assert list((tmp_path / "cache").rglob("*.npz"))
    assert _markers(data) == []


@pytest.mark.slow
def test_sweep_workers_never_import_from_the_working_folder(tmp_path):
    """Even when the caller has the data folder first on its own sys.path (a script there, PYTHONPATH=.)."""
    data = tmp_path / "data"
    data.mkdir()
    _sweep(data)
    _plant(data)
    script = _launcher(data)  # the caller's sys.path[0] is the data folder
    proc = subprocess.Popen([sys.executable, str(script), "sweep", "sweep.yaml", "--out", "out", "--workers", "2"],
                            cwd=data, env=_env(PYTHONPATH=f".{os.pathsep}rel"), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "on local processes (2 workers)" in err
    assert (data / "out" / "sweep.csv").is_file()
    # The caller itself ran the planted modules (its own choice); no worker did.
    assert _markers(data) == sorted(f"marker-{name}-{proc.pid}" for name in PLANTED)


def test_a_workers_path_is_the_installed_one_plus_absolute_pythonpath_entries(tmp_path, monkeypatch):
    explicit = tmp_path / "explicit"
    explicit.mkdir()
    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(sys, "path", ["", str(tmp_path), str(tmp_path / "added"), *sys.path])
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(["", ".", "rel", str(explicit)]))
    ((_, path), (_, safe)) = sorted(run_tasks([(eval, ("__import__('sys').path",)),
                                               (eval, ("__import__('sys').flags.safe_path",))], 2))
    assert safe is True
    assert str(explicit) in path
    # An editable install's .pth adds a finder's hook marker ("__editable__...__path_hook__"): site-packages' own
    # entry, not a folder.
    folders = [p for p in path if not p.endswith("__path_hook__")]
    assert "" not in path and all(os.path.isabs(p) for p in folders)
    assert not [p for p in folders if Path(p).resolve() in (tmp_path.resolve(), (tmp_path / "rel").resolve(),
                                                          (tmp_path / "added").resolve())]


def test_a_task_from_a_module_that_is_not_installed_is_one_error(tmp_path, monkeypatch):
    (tmp_path / "mods").mkdir()
    (tmp_path / "mods" / "only_here.py").write_text("def answer():\n    return 42\n", encoding="utf-8")
    monkeypatch.syspath_prepend(str(tmp_path / "mods"))
    import only_here

    with pytest.raises(WorkerError) as info:
        list(run_tasks([(only_here.answer, ())] * 3, 2))
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith("a worker process cannot load its task: ModuleNotFoundError: No module named "
                              "'only_here' (workers import only installed packages")


def test_a_worker_imports_the_callers_electroloc_and_no_other(monkeypatch):
    """A worker loads the very package the caller runs, by its location; one it cannot find is one line."""
    import electroloc
    from electroloc import workers

    ((_, where),) = list(run_tasks([(eval, ("__import__('electroloc').__file__",))], 1))
    assert os.path.realpath(where) == os.path.realpath(electroloc.__file__)
    monkeypatch.setattr(workers, "_origin", lambda: "/elsewhere/electroloc")
    with pytest.raises(WorkerError) as info:
        list(run_tasks([(abs, (-1,))], 1))
    reason = ("a worker process cannot import electroloc: ImportError: the caller's electroloc package is not at "
              "/elsewhere/electroloc")
    assert str(info.value) == f"{reason}; or tabulate in this process with ELECTROLOC_WORKERS=1"
    with pytest.raises(WorkerError) as info:
        list(LocalProcesses(1).run(abs, [-1]))
    assert str(info.value) == f"--workers: {reason}; or run without --workers"


# ------------------------------------------------------------- lost workers
def test_a_task_whose_worker_dies_is_run_again_on_a_new_worker_then_named():
    # The last task kills its worker every time; the others complete, and it is tried 1 + 2 times.
    tasks = [(abs, (-1,)), (abs, (-2,)), (abs, (-3,)), (os._exit, (70,))]
    done = []
    with pytest.raises(WorkerDied) as info:
        for index, kind, value in run_pool(tasks, 2, retries=2):
            done.append((index, kind, value))
    assert (info.value.index, info.value.deaths, info.value.status) == (3, 3, 70)
    assert info.value.how == "exit status 70"
    assert sorted(done) == [(0, "ok", 1), (1, "ok", 2), (2, "ok", 3)]
    # A task that raises is an outcome, not a death; table building re-raises it.
    with pytest.raises(ZeroDivisionError):
        list(run_tasks([(divmod, (1, 0))], 1))


def _children(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rpartition(")")[2].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rpartition(")")[2].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="finds the workers through /proc")
def test_workers_end_when_the_sweep_is_killed(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    _sweep(data, runs=40000, chunk=40000)  # tasks of about 10 s or more: killed during the first ones
    proc = subprocess.Popen([sys.executable, str(_launcher(tmp_path / "bin")), "sweep", "sweep.yaml", "--out", "out",
                             "--workers", "2"], cwd=data, env=_env(), stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60
        workers: list[int] = []
        while len(workers) < 2 and time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            workers = _children(proc.pid)
        assert len(workers) >= 2, "the sweep did not start its two workers"
        time.sleep(1.0)  # into their tasks
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        deadline = time.monotonic() + 3 + 10 * PARENT_POLL
        while any(_alive(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [w for w in workers if _alive(w)], "workers outlived their killed parent"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


# ---------------------------------------------------------------- --scheduler
@pytest.fixture
def silent_server():
    """A server on 127.0.0.1 that accepts connections and never says a word."""
    server = socket.create_server(("127.0.0.1", 0))
    held = []
    stop = threading.Event()

    def accept():
        server.settimeout(0.1)
        while not stop.is_set():
            try:
                held.append(server.accept()[0])
            except TimeoutError:
                continue
            except OSError:
                return

    thread = threading.Thread(target=accept, daemon=True)
    thread.start()
    yield server.getsockname()[1]
    stop.set()
    thread.join(5)
    for conn in held:
        conn.close()
    server.close()


#: (address, the error after "--scheduler ADDRESS: "); "{port}" is the silent server's.
SCHEDULER_ERRORS = [
    ("tcp://127.0.0.1:{port}", "cannot reach the Dask scheduler: no answer within 1 s"),
    ("127.0.0.1:{port}", "cannot reach the Dask scheduler: no answer within 1 s"),
    ("ws://127.0.0.1:{port}", "cannot reach the Dask scheduler: no answer within 1 s"),
    ("wss://127.0.0.1:{port}", "cannot reach the Dask scheduler: no answer within 1 s"),
    ("tls://127.0.0.1:{port}", "a tls:// scheduler needs this client's certificates"),
    ("inproc://127.0.0.1/1/1", "an inproc:// address names a scheduler inside this very process"),
    ("ucx://127.0.0.1:{port}", "not a Dask scheduler address: "),
    ("foo://127.0.0.1:{port}", "not a Dask scheduler address: unknown address scheme 'foo'"),
    ("tcp://", "not a Dask scheduler address: missing port number"),
    ("nonsense", "not a Dask scheduler address: missing port number"),
    ("tcp://127.0.0.1:port", "not a Dask scheduler address: "),
    ("tcp://[::1", "not a Dask scheduler address: "),
    ("tcp://127.0.0.1:{port}\nsecond line", "not a Dask scheduler address: "),
]


@pytest.mark.slow
@pytest.mark.parametrize(("address", "error"), SCHEDULER_ERRORS)
def test_every_scheduler_address_error_is_one_line_within_the_timeout(tmp_path, silent_server, monkeypatch, capfd,
                                                                      address, error):
    pytest.importorskip("distributed")
    from electroloc.sweep import engines

    monkeypatch.setattr(engines, "DEFAULT_TIMEOUT", 1.0)
    address = address.format(port=silent_server)
    args = ["sweep", str(_sweep(tmp_path)), "--out", str(tmp_path / "out"), "--scheduler", address]
    results = []
    # In a thread this test stops waiting for: a hang is a failure, not a stuck suite.
    thread = threading.Thread(target=lambda: results.append(CliRunner().invoke(main, args)), daemon=True)
    start = time.monotonic()
    thread.start()
    thread.join(30)
    elapsed = time.monotonic() - start
    assert results, f"--scheduler {address!r} still waits after {elapsed:.0f} s"
    (res,) = results
    gc.collect()  # a half-built Client would print its traceback now
    assert res.exit_code == 2, res.output
    assert res.output.count("\n") == 1, res.output
    shown = " ".join(address.split())
    assert res.output.startswith(f"electroloc: error: --scheduler {shown}: {error}"), res.output
    assert elapsed < 1.0 + 5.0
    assert capfd.readouterr().err == ""


@pytest.mark.slow
def test_a_malformed_scheduler_address_ends_at_once_with_no_traceback_at_exit(tmp_path):
    pytest.importorskip("distributed")
    _sweep(tmp_path)
    start = time.monotonic()
    run = subprocess.run([sys.executable, str(_launcher(tmp_path / "bin")), "sweep", "sweep.yaml", "--out", "out",
                          "--scheduler", "tcp://127.0.0.1:"], cwd=tmp_path, env=_env(), capture_output=True,
                         text=True, timeout=120)
    assert run.returncode == 2
    assert run.stderr.startswith("electroloc: error: --scheduler tcp://127.0.0.1:: not a Dask scheduler address: ")
    assert run.stderr.count("\n") == 1, run.stderr
    assert time.monotonic() - start < 30  # the import of Dask, not a 2 x 10 s Client.__del__
