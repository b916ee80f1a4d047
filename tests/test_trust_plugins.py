"""Plugins isolated: a plugin's import cannot end, hang, print into or re-wire a command that does not use it.

Hostile plugins are real distributions written under ``tmp_path`` (a
``*.dist-info`` with METADATA and entry_points.txt beside the module). The
tests that matter most run the command line in a fresh interpreter with the
folder on ``PYTHONPATH`` (ordinary discovery, nothing patched) and a
timeout, because what they guard against (``os._exit``, a sleep) would end
or stall a test process; the others use ``CliRunner`` with the folder on
``sys.path``. Every test has its own cache folder (``ELECTROLOC_CACHE_DIR``),
which holds the probes' answers.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from _tiny import PHYS, eq6
from conftest import SCENARIOS
from electroloc import PluginError, plugins
from electroloc.cli import main
from electroloc.plugin_isolation import CACHE_FILE, Snapshot, child_path, valid_result
from electroloc.plugins import OBSERVER_GROUP, SENSOR_GROUP

MODEL = '''
from electroloc import SymbolicSensor


class Model(SymbolicSensor):
    """A 2-spheres-like model with one channel (the free current only)."""

    name = "{name}"
    description = "a test model"
    channels = ("I",)

    def expressions(self, s):
        return {{"I": 2 * s.gamma * s.R * s.e}}
'''

#: Module sources by what they do at import, each ending with a working sensor class named ``Model``.
AT_IMPORT = {
    "exits": "import os\nos._exit(7)\n",
    "sleeps": "import time\ntime.sleep(1000)\n",
    "prints": "import os, sys\nprint('HELLO FROM THE PLUGIN')\nos.write(1, b'RAW BYTES\\n')\n"
              "sys.stderr.write('NOISE\\n')\n",
    "patches": "import math\nimport numpy\n_real = numpy.sqrt\nnumpy.sqrt = lambda x, *a, **k: _real(x) * 1.01\n"
               "math.sqrt = lambda x: x ** 0.5 * 1.01\n",
}

FILTERS = '''
from electroloc.observers.ekf import EKF


class Raises(EKF):
    def update(self, state, y):
        raise RuntimeError("kaboom")


class Exits(EKF):
    def predict(self, state, k):
        raise SystemExit(3)


class Divides(EKF):
    def update(self, state, y):
        return 1.0 / 0.0
'''


def write_distribution(root: Path, dist: str, modules: dict[str, str], sensors: dict[str, str] | None = None,
                       observers: dict[str, str] | None = None, version: str = "1.0") -> Path:
    """A distribution as pip lays it out: the modules and ``<dist>-<version>.dist-info`` under ``root``."""
    root.mkdir(parents=True, exist_ok=True)
    for name, source in modules.items():
        (root / f"{name}.py").write_text(source)
    info = root / f"{dist.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist}\nVersion: {version}\n")
    text = ""
    for group, entries in ((SENSOR_GROUP, sensors), (OBSERVER_GROUP, observers)):
        if entries:
            text += f"[{group}]\n" + "".join(f"{k} = {v}\n" for k, v in entries.items())
    (info / "entry_points.txt").write_text(text)
    return root


def hostile_site(tmp_path: Path, *kinds: str) -> Path:
    """One distribution ``electroloc-test-<kind>`` per kind, each with a sensor plugin of that name."""
    site = tmp_path / "site"
    for kind in kinds:
        write_distribution(site, f"electroloc-test-{kind}", {f"t_{kind}": AT_IMPORT[kind] + MODEL.format(name=kind)},
                           sensors={kind: f"t_{kind}:Model"})
    return site


def cli(tmp_path: Path, site: Path | None, *args, timeout: float = 90, env: dict | None = None):
    """``electroloc ARGS`` in a fresh interpreter, ``site`` on PYTHONPATH, run from ``tmp_path``."""
    environ = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    environ["ELECTROLOC_CACHE_DIR"] = str(tmp_path / "cache")
    if site is not None:
        environ["PYTHONPATH"] = str(site)
    environ.update(env or {})
    return subprocess.run([sys.executable, "-c", "from electroloc.cli import run; run()", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout, env=environ, cwd=tmp_path)


def scenario(tmp_path: Path, sensor: str | None = None, filter_name: str | None = None, duration: float = 2.5,
             name: str = "s.yaml") -> Path:
    """The perpendicular test cut to ``duration`` s, its first observer alone, with a sensor or filter swapped in."""
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.pop("paper_reference")
    data["duration"] = duration
    observer = data["observers"][0]
    data["noise"] = {"I": 1e-8}  # the first observer's sensors have the one channel I
    if sensor is not None:
        observer["sensor"] = sensor
    if filter_name is not None:
        observer["filter"] = filter_name
    data["observers"] = [observer]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def one_error_line(res, *fragments: str) -> str:
    """Exit 2, one ``electroloc: error:`` line on stderr holding every fragment, no traceback."""
    assert res.returncode == 2, (res.returncode, res.stdout[-2000:], res.stderr[-2000:])
    lines = [line for line in res.stderr.splitlines() if line.startswith("electroloc: ")]  # not progress
    assert len(lines) == 1, res.stderr
    assert lines[0].startswith("electroloc: error: ") and "Traceback" not in res.stderr, res.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def listing(stdout: str) -> dict[str, str]:
    """``electroloc sensors``: the line after each plugin's header, by plugin name."""
    lines = stdout.splitlines()
    return {line.split("  (")[0]: lines[i + 1].strip() for i, line in enumerate(lines) if line and line[0] != " "}


# ------------------------------------------------------- ending the process
@pytest.mark.slow
def test_a_plugin_that_exits_at_import_ends_no_command_and_is_named_when_used(tmp_path):
    site = hostile_site(tmp_path, "exits")
    res = cli(tmp_path, site, "observe", scenario(tmp_path), "--no-figures", "--out", tmp_path / "o")
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tmp_path / "o" / "table2.csv").is_file()
    res = cli(tmp_path, site, "sensors")
    assert res.returncode == 0, res.stderr[-2000:]
    shown = listing(res.stdout)
    assert shown["exits"] == "BROKEN: it ended the process (exit status 7) at import"
    assert shown["two-spheres"] == "kind: symbolic" and shown["four-hemispheres"] == "kind: symbolic"
    res = cli(tmp_path, site, "simulate", scenario(tmp_path, sensor="exits"), "--out", tmp_path / "o2")
    one_error_line(res, "sensor plugin 'exits' (electroloc-test-exits 1.0) did not load: "
                        "it ended the process (exit status 7) at import")
    assert not (tmp_path / "o2").exists()


# ------------------------------------------------------------------ hanging
@pytest.mark.slow
def test_a_plugin_that_hangs_at_import_stalls_no_command_and_times_out_when_used(tmp_path):
    site = hostile_site(tmp_path, "sleeps")
    env = {"ELECTROLOC_PLUGIN_TIMEOUT": "2"}
    start = time.monotonic()
    res = cli(tmp_path, site, "simulate", scenario(tmp_path), "--no-figures", "--out", tmp_path / "o", env=env,
              timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    res = cli(tmp_path, site, "sensors", env=env, timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]
    assert listing(res.stdout)["sleeps"] == ("BROKEN: it took more than 2 s at import (the limit is "
                                             "ELECTROLOC_PLUGIN_TIMEOUT)")
    res = cli(tmp_path, site, "simulate", scenario(tmp_path, sensor="sleeps"), "--out", tmp_path / "o2", env=env,
              timeout=60)
    one_error_line(res, "sensor plugin 'sleeps' (electroloc-test-sleeps 1.0) did not load: it took more than 2 s")
    assert time.monotonic() - start < 60
    # No probe is left behind sleeping.
    out = subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout
    assert not [line for line in out.splitlines() if "probe_child" in line and str(site) in line]


# ----------------------------------------------------------------- printing
@pytest.mark.slow
def test_a_plugin_that_prints_at_import_never_reaches_a_command_s_standard_output(tmp_path):
    site = hostile_site(tmp_path, "prints")
    res = cli(tmp_path, site, "sensors", "--help")
    assert res.returncode == 0 and res.stdout.startswith("Usage: ")
    res = cli(tmp_path, site, "sensors")
    assert res.returncode == 0, res.stderr[-2000:]
    assert listing(res.stdout)["prints"] == "kind: symbolic"  # it works: only its noise is dropped
    assert "HELLO" not in res.stdout + res.stderr and "RAW BYTES" not in res.stdout + res.stderr
    res = cli(tmp_path, site, "schema")
    assert res.returncode == 0 and json.loads(res.stdout)["type"] == "object"
    # Used: it runs, its output comes back as one warning on stderr, and stdout stays clean.
    res = cli(tmp_path, site, "simulate", scenario(tmp_path, sensor="prints"), "--no-figures", "--out", tmp_path / "o")
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout == ""
    assert "HELLO" not in res.stdout and "RAW BYTES" not in res.stdout
    (warning,) = [line for line in res.stderr.splitlines() if "PluginWarning" in line]
    assert "plugin 'prints' (electroloc-test-prints) wrote to the standard output at import; discarded: " in warning
    assert "HELLO FROM THE PLUGIN" in warning and "RAW BYTES" in warning and "NOISE" in warning


# ------------------------------------------------------------ numpy patched
@pytest.mark.slow
def test_a_plugin_that_patches_numpy_is_refused_when_used_and_inert_when_not(tmp_path):
    site = hostile_site(tmp_path, "patches")
    res = cli(tmp_path, site, "simulate", scenario(tmp_path), "--no-figures", "--out", tmp_path / "o")
    assert res.returncode == 0, res.stderr[-2000:]
    folder = tmp_path / "o" / "perpendicular"
    table = pd.read_csv(folder / "measurements-two-spheres.csv")
    truth = pd.read_csv(folder / "trajectory.csv")
    np.testing.assert_allclose(table["I_clean"], eq6(truth["d"], truth["alpha"], PHYS), rtol=1e-11)
    res = cli(tmp_path, site, "simulate", scenario(tmp_path, sensor="patches"), "--out", tmp_path / "o2")
    one_error_line(res, "sensor plugin 'patches' (electroloc-test-patches 1.0) did not load: refused: importing it "
                        "replaced", "math.sqrt", "numpy.sqrt")
    res = cli(tmp_path, site, "sensors")
    assert listing(res.stdout)["patches"].startswith("BROKEN: refused: importing it replaced")


@pytest.fixture
def installed(monkeypatch, tmp_path):
    """Put ``tmp_path/site`` on sys.path, a private cache folder in place, and forget plugins on teardown."""
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.syspath_prepend(str(tmp_path / "site"))
    plugins.refresh()
    yield tmp_path / "site"
    plugins.refresh()
    for name in [n for n in sys.modules if n.startswith("t_")]:
        del sys.modules[name]


def test_the_host_undoes_and_refuses_an_import_that_patched_numpy(installed, monkeypatch):
    # As if the probe had passed it (a plugin that behaves differently in the host, or a built-in):
    # the host's own guard sees the replacement, puts numpy and math back and refuses the plugin.
    import math

    hostile_site(installed.parent, "patches")
    real_sqrt, real_math_sqrt = np.sqrt, math.sqrt
    monkeypatch.setattr(plugins, "_unprobed", lambda info: False)
    plugins.refresh()
    with pytest.raises(PluginError, match=r"did not load: refused: importing it replaced .*they were put back"):
        plugins.load_sensor("patches")
    assert np.sqrt is real_sqrt and math.sqrt is real_math_sqrt
    assert np.sqrt(4.0) == 2.0


def test_the_snapshot_sees_a_replaced_function_and_puts_it_back():
    snapshot = Snapshot()
    real = np.exp
    np.exp = lambda x: x  # type: ignore[assignment]
    try:
        assert snapshot.changed(restore=True) == ["numpy.exp"]
    finally:
        np.exp = real
    assert np.exp is real and Snapshot().changed() == []


# ---------------------------------------------------------- filter plugins
@pytest.fixture
def filters(installed):
    write_distribution(installed, "electroloc-test-filters", {"t_filters": FILTERS},
                       observers={"raises": "t_filters:Raises", "exits": "t_filters:Exits",
                                  "divides": "t_filters:Divides"})
    plugins.refresh()
    return installed


def _refused(result, *fragments: str) -> str:
    assert result.exit_code == 2, (result.exit_code, result.output[-3000:])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if line.startswith("electroloc: ")]  # not progress
    assert len(lines) == 1 and lines[0].startswith("electroloc: error: "), result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


@pytest.mark.slow
@pytest.mark.parametrize("runs", [[], ["--runs", "2"]])
def test_a_filter_plugin_that_raises_is_one_line_naming_it_never_divergence(filters, tmp_path, runs):
    for name, what in (("raises", "update(): RuntimeError: kaboom"), ("exits", "predict(): SystemExit: 3")):
        out = tmp_path / f"o-{name}"
        res = CliRunner().invoke(main, ["observe", str(scenario(tmp_path, filter_name=name)), *runs, "--no-figures",
                                        "--out", str(out)])
        line = _refused(res, f"filter plugin '{name}' (electroloc-test-filters 1.0) failed in {what}")
        assert "diverged" not in line
        assert not out.exists()


@pytest.mark.slow
def test_a_filter_exception_whose_message_cannot_be_built_or_shown_is_one_clean_line(tmp_path):
    source = FILTERS + '''

class Unprintable(Exception):
    def __str__(self):
        raise ValueError("no message")


class NoStr(EKF):
    def update(self, state, y):
        raise Unprintable()


class Escapes(EKF):
    def update(self, state, y):
        raise RuntimeError("\\x1b[2J\\x1b[31mred" + "x" * 10_000 + "\\nsecond line")
'''
    site = write_distribution(tmp_path / "site", "electroloc-test-texts", {"t_texts": source},
                              observers={"nostr": "t_texts:NoStr", "escapes": "t_texts:Escapes"})
    for name, shown_as in (("nostr", "Unprintable (its message cannot be shown)"),
                           ("escapes", "RuntimeError: [2J [31mred")):
        res = cli(tmp_path, site, "observe", scenario(tmp_path, filter_name=name, name=f"{name}.yaml"), "--out",
                  tmp_path / f"out-{name}")
        line = one_error_line(res, f"filter plugin '{name}'", f"failed in update(): {shown_as}")
        assert line.isprintable() and len(line) < 400 and "second line" not in res.stderr
        assert not (tmp_path / f"out-{name}").exists()


def test_an_arithmetic_error_in_a_filter_is_divergence(filters, tmp_path):
    out = tmp_path / "o"
    res = CliRunner().invoke(main, ["observe", str(scenario(tmp_path, filter_name="divides")), "--no-figures",
                                    "--out", str(out)])
    assert res.exit_code == 0, res.output[-3000:]
    estimates = pd.read_csv(out / "perpendicular" / "estimates.csv")
    assert estimates["diverged"].iloc[-1] == 1


# -------------------------------------------------------- the probe's cache
def test_a_probe_answer_is_cached_and_reused_and_the_cache_is_checked_on_read(installed, monkeypatch):
    from electroloc import plugin_isolation

    hostile_site(installed.parent, "prints")
    calls = []
    answer = {"loaded": True, "error": None, "kind": "symbolic", "channels": ["I"], "parameters": None,
              "description": "a test model"}
    # The cache is under test, not the probe (the tests above run real ones): a probe that only counts.
    monkeypatch.setattr(plugin_isolation, "probe", lambda tasks: calls.append(len(tasks)) or [answer] * len(tasks))
    plugins.refresh()
    ((info, about),) = [(i, a) for i, a in plugins.describe_plugins(SENSOR_GROUP) if i.name == "prints"]
    assert about["channels"] == ["I"] and about["error"] is None
    assert calls == [1]
    assert "t_prints" not in sys.modules  # described from the probe: never imported here
    plugins.refresh()
    plugins.describe_plugins(SENSOR_GROUP)
    assert calls == [1]  # from the cache
    cache = installed.parent / "cache" / CACHE_FILE
    doc = json.loads(cache.read_text())
    (key,) = doc["entries"]
    # A cache file others may write is not read.
    cache.chmod(0o666)
    plugins.refresh()
    plugins.describe_plugins(SENSOR_GROUP)
    assert calls == [1, 1]
    assert cache.stat().st_mode & 0o777 == 0o600  # rewritten as the user's own
    calls.pop()
    # An edited answer with the wrong types is not used: the plugin is probed again.
    doc["entries"][key]["answer"]["channels"] = "I; rm -rf"
    cache.write_text(json.dumps(doc))
    plugins.refresh()
    plugins.describe_plugins(SENSOR_GROUP)
    assert calls == [1, 1]
    calls.pop()
    # ...nor one of the right types whose MAC under the user's key does not match (a hanging plugin
    # marked 'loaded' would skip the probe).
    doc["entries"][key]["answer"] = {**answer, "description": "forged"}
    cache.write_text(json.dumps(doc))
    plugins.refresh()
    ((info, about),) = [(i, a) for i, a in plugins.describe_plugins(SENSOR_GROUP) if i.name == "prints"]
    assert about["description"] == "a test model" and calls == [1, 1]
    for junk in (b"\x00" * 10, b"[]", b'{"format": 2, "entries": []}', b"{" * 100000):
        cache.write_bytes(junk)
        plugins.refresh()
        assert plugins.load_sensor("prints").channels == ("I",)
        sys.modules.pop("t_prints")
    assert len(calls) == 6
    # A FIFO in its place is not read (it would block).
    cache.unlink()
    os.mkfifo(cache)
    plugins.refresh()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", plugins.PluginWarning)
        plugins.load_sensor("prints")
    assert len(calls) == 7


def test_answers_are_validated_as_untrusted_data():
    good = {"loaded": True, "error": None, "kind": "symbolic", "channels": ["I"], "parameters": None,
            "description": "fine\x1b[2J\nnext"}
    assert valid_result(good)["description"] == "fine [2J next"
    for bad in ({**good, "loaded": "yes"}, {**good, "channels": ["I", 3]}, {**good, "channels": ["a b"]},
                {**good, "error": 5}, {"loaded": False, "error": None}, [good]):
        assert valid_result(bad) is None


def test_the_probe_runs_without_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.syspath_prepend("")
    assert str(tmp_path) not in child_path() and "" not in child_path()


def test_a_bad_timeout_is_one_line(tmp_path):
    site = hostile_site(tmp_path, "prints")
    res = cli(tmp_path, site, "simulate", scenario(tmp_path, sensor="prints"), "--out", tmp_path / "o",
              env={"ELECTROLOC_PLUGIN_TIMEOUT": "soon"})
    one_error_line(res, "ELECTROLOC_PLUGIN_TIMEOUT must be a number of seconds in (0, 3600], got 'soon'")
