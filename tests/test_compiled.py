"""The on-disk cache of compiled symbolic sensor code (electroloc.sensor.compiled)."""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from conftest import SCENARIOS
from electroloc import SymbolicSensor, load_sensor
from electroloc.sensor import compiled as cc
from electroloc.sensor.cache import CacheWarning, cache_secret

PARAMS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "cache"
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(folder))
    monkeypatch.setattr(cc, "_WARNED_UNWRITABLE", False)
    return folder


def fresh(name: str) -> SymbolicSensor:
    """A new instance of an installed plugin (its compiled code not yet built in this process)."""
    shared = load_sensor(name)
    model = type(shared)()
    model.distribution, model.version = shared.distribution, shared.version
    return model


def outputs(model: SymbolicSensor) -> list:
    """Every compiled function's values: arrays, scalars, margins and far-field values."""
    bound = model.bind(PARAMS)
    rng = np.random.default_rng(7)
    d = rng.uniform(0.6, 6.0, 200)
    alpha = rng.uniform(-np.pi, np.pi, 200)
    fused = [np.broadcast_to(np.asarray(v, dtype=np.float64), d.shape) for v in bound.fused(d, alpha)]
    scalar = [bound.fused_scalar(float(a), float(b)) for a, b in zip(d[:20], alpha[:20])]
    return [np.stack(fused), np.array(scalar), np.asarray(bound.margin(d, alpha)),
            np.array([bound.margin_scalar(float(a), float(b)) for a, b in zip(d[:20], alpha[:20])]),
            bound.free_values().copy()]


def assert_bit_identical(a: list, b: list) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()


@pytest.mark.slow
@pytest.mark.parametrize("name", ["two-spheres", "four-hemispheres"])
def test_a_warm_cache_gives_bit_identical_results(cache, name):
    cold = fresh(name)
    expected = outputs(cold)
    assert not cold._compiled.from_cache
    path = cc.compiled_path(name, cold.compiled_key())
    assert path.is_file()
    stored = json.loads(path.read_text())
    assert set(stored["payload"]["free"]) == set(cold.channels)  # the far-field limits were stored too
    warm = fresh(name)
    got = outputs(warm)
    assert warm._compiled.from_cache
    assert_bit_identical(got, expected)
    # And the same numbers as sympy's lambdify in memory, with no cache at all.
    uncached = fresh(name)
    uncached.compiled_cache = False
    assert uncached.compiled_key() is None
    assert_bit_identical(outputs(uncached), expected)


def _run(code: str, env: dict) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout


@pytest.mark.slow
def test_a_warm_observe_does_not_import_sympy(tmp_path):
    env = dict(os.environ, ELECTROLOC_CACHE_DIR=str(tmp_path / "cache"))
    outs = []
    for i in range(2):
        out = tmp_path / f"o{i}"
        code = textwrap.dedent(f"""
            import sys
            from electroloc.cli import main
            try:
                main(["observe", {str(SCENARIOS / "diagonal.yaml")!r}, "--runs", "2", "--out", {str(out)!r},
                      "--no-figures"], standalone_mode=False)
            except SystemExit:
                pass
            print("SYMPY", "sympy" in sys.modules)
        """)
        outs.append((_run(code, env).strip().splitlines()[-1], out))
    assert outs[0][0] == "SYMPY True"  # the cold run built the code
    assert outs[1][0] == "SYMPY False"
    for name in ("table2_mc.csv", "diagonal/consistency.csv", "diagonal/montecarlo.csv"):
        assert (outs[0][1] / name).read_bytes() == (outs[1][1] / name).read_bytes()
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "cache" / "compiled").iterdir()) == ["four", "two"]


# --------------------------------------------------------------- never trusted
def _rewrite(path, edit):
    stored = json.loads(path.read_text())
    edit(stored)
    path.write_text(json.dumps(stored))


def _resign(edit):
    """Edit the payload and sign it again with this user's cache key: what passes the MAC must still be checked."""
    def apply(stored):
        edit(stored["payload"])
        stored["mac"] = cc._mac(cache_secret(), stored["key"], stored["payload"])
    return apply


def _rehash(edit):
    """Edit the payload and recompute the SHA-256 the old checker compared (the key is not known to an editor)."""
    def apply(stored):
        edit(stored["payload"])
        text = json.dumps(stored["payload"], sort_keys=True, separators=(",", ":"))
        stored["sha256"] = hashlib.sha256(text.encode("utf-8")).hexdigest()
    return apply


CORRUPTIONS = {
    "truncated": lambda p: p.write_text(p.read_text()[:200]),
    "not json": lambda p: p.write_bytes(b"\x00\x01garbage"),
    "source edited": lambda p: _rewrite(p, lambda s: s["payload"]["functions"]["fused"].update(
        source=s["payload"]["functions"]["fused"]["source"].replace("2*", "3*", 1))),
    "other key": lambda p: _rewrite(p, lambda s: s["key"].update(fingerprint="0" * 64)),
    "source edited, re-hashed": lambda p: _rewrite(p, _rehash(lambda pl: pl["functions"]["fused"].update(
        source=pl["functions"]["fused"]["source"].replace("2*", "3*", 1)))),
    "no mac": lambda p: _rewrite(p, lambda s: s.pop("mac")),
    "an attribute, signed": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"].update(
        source=pl["functions"]["margin"]["source"].replace("abs(", "abs.__call__(", 1)))),
    "a builtin, signed": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"]["globals"].update(
        abs=["builtins", "open"]))),
    "numpy I/O, signed": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"]["globals"].update(
        abs=["numpy", "save"]))),
    "foreign module": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"]["globals"].update(
        cos=["os", "system"]))),
    "syntax error": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"].update(source="def ("))),
    "other arguments": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"]["margin"].update(
        args=["d", "alpha"]))),
    "missing function": lambda p: _rewrite(p, _resign(lambda pl: pl["functions"].pop("fused_scalar"))),
    "unknown channel": lambda p: _rewrite(p, _resign(lambda pl: pl["free"].update(
        nope=pl["free"]["I"]))),
}


@pytest.mark.slow
@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_a_stale_or_corrupt_entry_is_rebuilt_never_trusted(cache, kind):
    cold = fresh("four-hemispheres")
    expected = outputs(cold)
    path = cc.compiled_path("four-hemispheres", cold.compiled_key())
    CORRUPTIONS[kind](path)
    again = fresh("four-hemispheres")
    with pytest.warns(CacheWarning, match=r"is stale or corrupt \(.*\); rebuilding it"):
        assert not again._compiled.from_cache
    assert_bit_identical(outputs(again), expected)
    # The entry was rewritten whole: the next process loads it, silently.
    third = fresh("four-hemispheres")
    assert third._compiled.from_cache
    assert_bit_identical(outputs(third), expected)


def test_an_unwritable_cache_warns_once_and_compiles_in_memory(tmp_path, monkeypatch):
    blocker = tmp_path / "a-file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(blocker))
    monkeypatch.setattr(cc, "_WARNED_UNWRITABLE", False)
    with pytest.warns(CacheWarning, match="cannot be written.*compiled in memory"):
        first = outputs(fresh("two-spheres"))
    with warnings_as_errors():
        second = outputs(fresh("two-spheres"))  # no second warning
    assert_bit_identical(first, second)


class warnings_as_errors:
    def __enter__(self):
        import warnings

        self._ctx = warnings.catch_warnings()
        self._ctx.__enter__()
        warnings.simplefilter("error", CacheWarning)

    def __exit__(self, *exc):
        return self._ctx.__exit__(*exc)


# ------------------------------------------------------------------- the key
HELPER = '''
def term(s):
    return {body}
'''
PLUGIN = '''
from electroloc import SymbolicSensor
from {helper} import term


class Toy(SymbolicSensor):
    name = "toy-{tag}"
    description = "a toy for the compiled-code cache"
    channels = ("I",)

    def expressions(self, s):
        return {{"I": s.gamma * s.e * s.R * (1 + term(s))}}
'''


@pytest.fixture
def toy(tmp_path, monkeypatch, request):
    """A plugin module and the helper module it imports, on sys.path under tmp_path."""
    tag = request.node.name.replace("[", "_").replace("]", "").replace("-", "_")[-40:]
    helper, plugin = f"cc_helper_{tag}", f"cc_plugin_{tag}"
    (tmp_path / f"{helper}.py").write_text(HELPER.format(body="1 / s.d"))
    (tmp_path / f"{plugin}.py").write_text(PLUGIN.format(helper=helper, tag=tag))
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    module = importlib.import_module(plugin)
    yield module, tmp_path / f"{helper}.py"
    for name in (helper, plugin):
        sys.modules.pop(name, None)


def test_the_key_changes_with_the_source_of_every_module_the_plugin_reaches(cache, toy):
    module, helper_file = toy
    model = module.Toy()
    key = model.compiled_key()
    assert key is not None and key["class"].endswith(".Toy")
    assert model.compiled_key() == key  # stable
    helper_file.write_text(HELPER.format(body="2 / s.d"))  # the helper, not the plugin's module
    assert model.compiled_key()["fingerprint"] != key["fingerprint"]


def test_a_key_that_misses_a_change_is_caught_when_the_expressions_are_built(cache, toy, monkeypatch):
    module, _ = toy
    monkeypatch.setattr(cc, "source_fingerprint", lambda cls, extra=(): "fixed")  # a key blind to the change
    before = module.Toy().measure(2.0, 0.3, PARAMS)
    monkeypatch.setattr(module, "term", _other_term)
    model = module.Toy()
    bound = model.bind(PARAMS)
    assert model._compiled.from_cache
    np.testing.assert_array_equal(bound.measure(2.0, 0.3), before)  # stale, as the key cannot tell
    with pytest.warns(CacheWarning, match="does not match the expressions"):
        model.symbolic  # noqa: B018 - builds them, as e.g. the observability analysis does
    # The bound sensor now uses the rebuilt code: I = gamma e R (1 + 2/d).
    expected = 0.01 * 1.0 * 0.05 * (1 + 2 / 2.0)
    assert bound.measure(2.0, 0.3)[0] == pytest.approx(expected, rel=1e-15)
    # And the entry on disk was replaced.
    again = module.Toy()
    assert again._compiled.from_cache
    assert again.measure(2.0, 0.3, PARAMS)[0] == pytest.approx(expected, rel=1e-15)


def test_expressions_built_before_the_entry_is_loaded_are_compared_too(cache, toy, monkeypatch):
    module, _ = toy
    monkeypatch.setattr(cc, "source_fingerprint", lambda cls, extra=(): "fixed")
    module.Toy().measure(2.0, 0.3, PARAMS)  # stores the entry of 1 + 1/d
    monkeypatch.setattr(module, "term", _other_term)
    model = module.Toy()
    model.symbolic  # noqa: B018 - built first, as the observability analysis does
    with pytest.warns(CacheWarning, match="does not match the expressions"):
        assert not model._compiled.from_cache
    assert model.measure(2.0, 0.3, PARAMS)[0] == pytest.approx(0.01 * 0.05 * (1 + 2 / 2.0), rel=1e-15)


def _other_term(s):
    return 2 / s.d


def test_models_whose_key_cannot_be_trusted_are_not_cached(cache):
    scale = 3.0

    class Local(SymbolicSensor):  # defined in a function: not importable by name
        name = "local-toy"
        description = "not cached"
        channels = ("I",)

        def expressions(self, s):
            return {"I": s.gamma * s.e * s.R * scale}

    model = Local()
    assert model.compiled_key() is None
    assert model.measure(1.0, 0.0, PARAMS)[0] == pytest.approx(0.01 * 0.05 * 3.0)
    assert not (cache / "compiled").exists()


def test_a_closure_makes_a_model_uncacheable():
    def make(k):
        def expressions(self, s):
            return {"I": s.gamma * k}
        return expressions

    with pytest.raises(cc.Uncacheable, match="closure"):
        cc.source_fingerprint(_ClosureHolder, [make(2.0)])


class _ClosureHolder(SymbolicSensor):
    name = "closure-holder"
    description = "for the closure test"
    channels = ("I",)

    def expressions(self, s):
        return {"I": s.gamma}
