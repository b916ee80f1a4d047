"""Issue 16, item 2: no code from files, and no numbers from files electroloc did not write.

A cache entry (compiled sensor code, a numeric table) is trusted only if its
HMAC verifies under the user's cache key, which lives outside the cache; a
compiled entry's source is compiled only if it is plain arithmetic; a cache
folder others can write, and a key others can read, are refused in one line.
The attacks go through the command line in a fresh process (loaded models
keep their compiled code and tables in memory, so only a new process reads
the cache again), each with its own cache folder and key.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from _tiny import TINY
from conftest import SCENARIOS
from electroloc import CacheTrustError, SymbolicSensor, load_sensor, plugins
from electroloc.cli import main
from electroloc.sensor import cache as tc
from electroloc.sensor import compiled as cc
from electroloc.sensor.cache import CacheWarning

IS_ROOT = hasattr(os, "geteuid") and os.geteuid() == 0


def scenario(folder: Path) -> Path:
    """The perpendicular test cut to 2.5 s, its four-hemispheres data from the tiny exact table.

    One run uses (and makes) every kind of entry: the compiled code of both
    observers' symbolic sensors, and the table of the exact truth.
    """
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text(encoding="utf-8"))
    data["duration"] = 2.5
    data.pop("paper_reference")
    data["sensor_parameters"] = {"four-hemispheres-exact": dict(TINY)}
    data["truth"] = {"four-hemispheres": "four-hemispheres-exact"}
    path = folder / "s.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def environment(folder: Path) -> dict:
    return dict(os.environ, ELECTROLOC_CACHE_DIR=str(folder / "cache"),
                ELECTROLOC_CACHE_KEY_FILE=str(folder / "config" / "cache-key"), ELECTROLOC_WORKERS="1")


def simulate(path: Path, out: Path, env: dict) -> subprocess.CompletedProcess:
    """``electroloc simulate`` in a fresh process."""
    code = "from electroloc.cli import main; main(prog_name='electroloc')"
    return subprocess.run([sys.executable, "-c", code, "simulate", str(path), "--out", str(out)],
                          capture_output=True, text=True, env=env, timeout=120)


def results(out: Path) -> dict:
    """The result tables of a simulate output folder, by name."""
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*.csv"))}


def old_digest(payload) -> str:
    """The SHA-256 the old checker compared (anyone could recompute it)."""
    return hashlib.sha256(json.dumps(payload, sort_keys=True, separators=(",", ":")).encode("utf-8")).hexdigest()


@pytest.fixture(scope="module")
def warm(tmp_path_factory):
    """A cache made by one run (compiled code of both shipped sensors, the tiny exact table), its key, the results."""
    folder = tmp_path_factory.mktemp("warm")
    out = folder / "out"
    proc = simulate(scenario(folder), out, environment(folder))
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name.split("-")[0] for p in (folder / "cache" / "compiled").iterdir()) == ["four", "two"]
    assert len(list((folder / "cache" / "tables").iterdir())) == 1
    return folder, results(out)


@pytest.fixture
def copy(warm, tmp_path):
    """A private copy of the warm cache and key (modes kept), the scenarios, and the environment to use them."""
    folder, outs = warm
    shutil.copytree(folder / "cache", tmp_path / "cache")
    shutil.copytree(folder / "config", tmp_path / "config")
    return tmp_path, environment(tmp_path), outs


def payload_line(marker: Path) -> str:
    return f"__import__('pathlib').Path({str(marker)!r}).write_text('pwned')\n"


def edit_compiled(cache: Path, marker: Path, sign: bool) -> None:
    """Put a payload into every compiled entry, then re-hash it as the old checker did, or sign it with the key."""
    for path in (cache / "compiled").glob("*.json"):
        stored = json.loads(path.read_text(encoding="utf-8"))
        for record in stored["payload"]["functions"].values():
            if sign:  # inside the function body, where the key's holder could hide it
                head, body = record["source"].split("\n", 1)
                record["source"] = f"{head}\n    {payload_line(marker)}{body}"
            else:
                record["source"] = payload_line(marker) + record["source"]
        if sign:
            stored["mac"] = cc._mac(tc.cache_secret(), stored["key"], stored["payload"])
        else:
            stored["sha256"] = old_digest(stored["payload"])
        path.write_text(json.dumps(stored), encoding="utf-8")


# ------------------------------------------------------------ compiled code
@pytest.mark.slow
@pytest.mark.parametrize("sign", [False, True], ids=["re-hashed", "signed with the user's key"])
def test_a_compiled_entry_carrying_a_payload_never_runs(copy, monkeypatch, sign):
    folder, env, outs = copy
    marker = folder / "MARKER"
    monkeypatch.setenv("ELECTROLOC_CACHE_KEY_FILE", env["ELECTROLOC_CACHE_KEY_FILE"])
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", env["ELECTROLOC_CACHE_DIR"])
    edit_compiled(folder / "cache", marker, sign)
    proc = simulate(scenario(folder), folder / "out", env)
    assert proc.returncode == 0, proc.stderr
    assert not marker.exists()
    assert results(folder / "out") == outs  # the normal results
    # Re-hashed: the MAC fails. Signed (a leaked key): the source is not the plain arithmetic lambdify writes.
    reason = "the function's body is not assignments then a return" if sign else "not authenticated by your cache key"
    assert proc.stderr.count("CacheWarning") == 2 and proc.stderr.count(reason) == 2, proc.stderr
    # Rebuilt whole: each entry now holds the code lambdify wrote, under a MAC that verifies.
    for path in (folder / "cache" / "compiled").glob("*.json"):
        stored = json.loads(path.read_text(encoding="utf-8"))
        assert "pwned" not in path.read_text(encoding="utf-8")
        assert stored["mac"] == cc._mac(tc.cache_secret(), stored["key"], stored["payload"])


# --------------------------------------------------------------- the tables
@pytest.mark.slow
def test_a_table_edited_and_re_hashed_is_rebuilt_not_used(copy):
    folder, env, outs = copy
    (path,) = (folder / "cache" / "tables").glob("*.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    meta = json.loads(str(arrays.pop("__meta__")))
    arrays["values"] = arrays["values"] * 1.5
    h = hashlib.sha256()  # the old checker's digest of the arrays, recomputed over the edited ones
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode("utf-8"))
        h.update(str(a.dtype).encode("ascii"))
        h.update(repr(a.shape).encode("ascii"))
        h.update(a.tobytes())
    meta["sha256"] = h.hexdigest()
    with open(path, "wb") as fh:
        np.savez(fh, __meta__=np.array(json.dumps(meta, sort_keys=True)), **arrays)
    proc = simulate(scenario(folder), folder / "out", env)
    assert proc.returncode == 0, proc.stderr
    assert "cached table" in proc.stderr and "not authenticated by your cache key" in proc.stderr, proc.stderr
    assert results(folder / "out") == outs  # the results the true table gives
    with np.load(path) as data:  # and the file was rebuilt
        assert not np.array_equal(data["values"], arrays["values"])


def test_entries_written_under_another_users_key_are_rebuilt_not_trusted(tmp_path, monkeypatch):
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(cc, "_WARNED_UNWRITABLE", False)
    monkeypatch.setenv("ELECTROLOC_CACHE_KEY_FILE", str(tmp_path / "alice" / "cache-key"))
    shared = load_sensor("two-spheres")

    def fresh() -> SymbolicSensor:
        model = type(shared)()
        model.distribution, model.version = shared.distribution, shared.version
        return model

    params = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}
    expected = fresh().bind(params).measure(2.0, 0.3)
    assert fresh()._compiled.from_cache  # alice's entry serves alice
    monkeypatch.setenv("ELECTROLOC_CACHE_KEY_FILE", str(tmp_path / "bob" / "cache-key"))
    bob = fresh()
    with pytest.warns(CacheWarning, match="not authenticated by your cache key"):
        assert not bob._compiled.from_cache
    np.testing.assert_array_equal(bob.bind(params).measure(2.0, 0.3), expected)
    assert (tmp_path / "alice" / "cache-key").read_bytes() != (tmp_path / "bob" / "cache-key").read_bytes()


def test_an_oversized_entry_is_not_read(tmp_path, monkeypatch):
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("ELECTROLOC_CACHE_KEY_FILE", str(tmp_path / "config" / "cache-key"))
    key = {"sensor": "two-spheres", "any": "key"}
    assert cc.store_entry("two-spheres", key, {"functions": {}, "free": {}, "srepr": ""}) is not None
    assert cc.load_entry("two-spheres", key) is not None
    monkeypatch.setattr(cc, "MAX_ENTRY_BYTES", 64)
    with pytest.warns(CacheWarning, match="larger than"):
        assert cc.load_entry("two-spheres", key) is None


# ------------------------------------------------------------------ the key
def test_the_key_is_made_once_private_and_outside_the_cache(tmp_path, monkeypatch):
    monkeypatch.delenv("ELECTROLOC_CACHE_KEY_FILE", raising=False)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "cfg"))
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "cfg" / "electroloc" / "cache-key"
    assert tc.key_file() == path and not path.exists()
    secret = tc.cache_secret()
    assert len(secret) == tc.KEY_BYTES
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    assert stat.S_IMODE(path.parent.stat().st_mode) == 0o700
    assert tc.cache_secret() == secret  # read again, not remade
    tc._create_key(path)  # a process that lost the race keeps the winner's key
    assert tc.cache_secret() == secret
    assert not [p for p in path.parent.iterdir() if p.name != "cache-key"]  # no temporary left
    assert not (tmp_path / "cache").exists()  # nothing written into the cache


def refused(result, *fragments: str) -> str:
    assert result.exit_code == 2, (result.exit_code, result.output[-2000:])
    assert "Traceback" not in result.output
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def run_cli(path: Path, out: Path, env: dict):
    plugins.refresh()  # fresh models: they read the cache again
    try:
        return CliRunner(env=env).invoke(main, ["simulate", str(path), "--out", str(out)])
    finally:
        plugins.refresh()


def _not_regular(path: Path) -> None:
    path.unlink()
    os.mkfifo(path)


KEY_DAMAGE = {
    "readable by others": (lambda p: p.chmod(0o644), "is accessible by group or others (mode 0644); run `chmod 600"),
    "writable by the group": (lambda p: p.chmod(0o620), "(mode 0620); run `chmod 600"),
    "a FIFO": (_not_regular, "is not a regular file"),
    "not a key": (lambda p: p.write_text("hunter2\n"), "is not a key electroloc wrote (8 bytes)"),
    "key folder writable by others": (lambda p: p.parent.chmod(0o777),
                                      "cache key folder {folder} is writable by group or others (mode 0777); "
                                      "run `chmod go-w {folder}`"),
}


@pytest.mark.slow
@pytest.mark.parametrize("damage", sorted(KEY_DAMAGE))
def test_a_key_others_could_read_or_replace_is_refused_in_one_line(copy, damage):
    folder, env, _ = copy
    key = folder / "config" / "cache-key"
    edit, fragment = KEY_DAMAGE[damage]
    edit(key)
    try:
        line = refused(run_cli(scenario(folder), folder / "out", env), fragment.format(folder=key.parent))
    finally:
        key.parent.chmod(0o700)
    if damage != "key folder writable by others":
        assert f"cache key {key} " in line
    assert not (folder / "out").exists()


@pytest.mark.slow
def test_a_key_inside_the_cache_folder_is_refused(copy):
    folder, env, _ = copy
    env["ELECTROLOC_CACHE_KEY_FILE"] = str(folder / "cache" / "compiled" / "key")
    refused(run_cli(scenario(folder), folder / "out", env), "is inside the cache folder",
            "set ELECTROLOC_CACHE_KEY_FILE to a file outside it")
    assert not (folder / "cache" / "compiled" / "key").exists()


@pytest.mark.slow
@pytest.mark.skipif(not IS_ROOT, reason="needs root to give a file to another user")
def test_a_key_owned_by_another_user_is_refused(copy):
    folder, env, _ = copy
    key = folder / "config" / "cache-key"
    os.chown(key, 4242, 4242)
    refused(run_cli(scenario(folder), folder / "out", env), f"cache key {key} belongs to uid 4242, not to you")


# -------------------------------------------------------------- the folders
@pytest.mark.slow
@pytest.mark.parametrize("sub, mode", [("", 0o777), ("compiled", 0o775), ("tables", 0o757)])
def test_a_cache_folder_others_can_write_is_refused_in_one_line(copy, sub, mode):
    folder, env, _ = copy
    target = folder / "cache" / sub if sub else folder / "cache"
    target.chmod(mode)
    refused(run_cli(scenario(folder), folder / "out", env),
            f"cache folder {target} is writable by group or others (mode {mode:04o})", f"run `chmod go-w {target}`")
    assert not (folder / "out").exists()


@pytest.mark.slow
@pytest.mark.skipif(not IS_ROOT, reason="needs root to give a folder to another user")
def test_a_cache_folder_owned_by_another_user_is_refused(copy):
    folder, env, _ = copy
    os.chown(folder / "cache" / "compiled", 4242, 4242)
    refused(run_cli(scenario(folder), folder / "out", env),
            f"cache folder {folder / 'cache' / 'compiled'} belongs to uid 4242, not to you",
            "set ELECTROLOC_CACHE_DIR to a folder of your own")


@pytest.mark.slow
def test_a_new_cache_folder_and_key_folder_are_private(warm):
    folder, _ = warm  # made by electroloc from nothing
    for sub in ("cache", "cache/compiled", "cache/tables", "config"):
        assert stat.S_IMODE((folder / sub).stat().st_mode) == 0o700, sub
    assert stat.S_IMODE((folder / "config" / "cache-key").stat().st_mode) == 0o600


def test_a_trust_error_is_one_line_and_survives_pickling():
    import pickle

    err = CacheTrustError("/c", "cache folder /c is writable by group or others (mode 0777)", "run `chmod go-w /c`")
    back = pickle.loads(pickle.dumps(err))
    assert str(back) == str(err) == ("cache folder /c is writable by group or others (mode 0777); "
                                     "run `chmod go-w /c`")
    assert (back.path, back.fix) == ("/c", "run `chmod go-w /c`")


# ------------------------------------------------- what a compiled entry may say
def test_what_lambdify_writes_is_cached_and_loads_to_the_same_numbers():
    import sympy as sp

    d, a = sp.symbols("d alpha")
    exprs = [sp.Piecewise((d, d > 1), (a, True)), sp.Max(d, a), sp.sign(d) * sp.atan2(a, d), sp.exp(-d) * sp.Abs(a),
             sp.Heaviside(d - 2), sp.sqrt(d) ** 3 / (1 + sp.cos(a) ** 2)]
    for expr in exprs:
        for modules in ("numpy", "math"):
            fn = sp.lambdify((d, a), expr, modules=modules, cse=True)
            record = cc.function_record(fn)
            if record is None:  # numpy's Max is reduce(maximum, ...): functools is outside the namespace
                assert (expr, modules) == (exprs[1], "numpy")
                continue
            again = cc.load_function(json.loads(json.dumps(record)), "test")
            for x, y in ((0.5, -0.3), (2.5, 0.7), (1.0, 0.0)):
                assert np.array_equal(np.asarray(again(x, y)), np.asarray(fn(x, y))), (expr, modules)


GOOD = {"source": "def f(d, alpha):\n    x0 = sin(alpha)\n    return [d*x0, abs(x0)**2]\n", "name": "f",
        "args": ["d", "alpha"], "globals": {"sin": ["numpy", "sin"], "abs": ["builtins", "abs"]}}


@pytest.mark.parametrize("source, globals_, fragment", [
    ("def f(d, alpha):\n    return d.__class__\n", {}, "Attribute is not allowed"),
    ("def f(d, alpha):\n    return [d][0]\n", {}, "Subscript is not allowed"),
    ("def f(d, alpha):\n    return (lambda: d)()\n", {}, "a call of something other than a global name"),
    ("def f(d, alpha):\n    x = sin\n    return x(d)\n", {"sin": ["math", "sin"]}, "other than a global name"),
    ("def f(d, alpha):\n    import os\n    return d\n", {}, "not assignments then a return"),
    ("def f(d, alpha):\n    return 'rm -rf'\n", {}, "a str constant is not allowed"),
    ("def f(d, alpha):\n    return __builtins__\n", {}, "the name '__builtins__' is not allowed"),
    ("def f(d, alpha):\n    return open(d)\n", {}, "the name 'open' is not bound"),
    ("def f(d, alpha):\n    return sin(d)\n", {"sin": ["builtins", "open"]}, "builtins.open is not a numeric"),
    ("def f(d, alpha):\n    return sin(d)\n", {"sin": ["numpy", "save"]}, "numpy.save is not a numeric"),
    ("def f(d, alpha):\n    return sin(d)\n", {"sin": ["os", "system"]}, "from module 'os'"),
    ("def f(d, alpha):\n    return sin(d)\n", {"sin": ["numpy", "_globals"]}, "is not allowed"),
    ("import os\ndef f(d, alpha):\n    return d\n", {}, "not one function definition"),
    ("@sin\ndef f(d, alpha):\n    return d\n", {"sin": ["math", "sin"]}, "plain function f(d, alpha)"),
    ("def f(d, alpha=open):\n    return d\n", {}, "plain function f(d, alpha)"),
    ("def f(d, alpha):\n    return max(d, **alpha)\n", {"max": ["builtins", "max"]}, "** arguments"),
    ("def f(d, alpha):\n    return [x for x in d]\n", {}, "ListComp is not allowed"),
])
def test_anything_but_plain_arithmetic_is_refused_even_when_signed(source, globals_, fragment):
    cc.load_function(GOOD, "good")  # the shape itself is accepted
    with pytest.raises(ValueError) as info:
        cc.load_function({**GOOD, "source": source, "globals": globals_}, "bad")
    assert fragment in str(info.value)
