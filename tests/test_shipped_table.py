"""A table shipped with a plugin: written by the build code, checked against the solver before use, then cached.

The tiny grid of ``_tiny`` stands in for the shipped table in the tests of
the mechanism (it builds in seconds); the last tests check the file the
exact-spheres plugin ships: the reproduction's parameter sets, and its
check against the solver here.
"""

from __future__ import annotations

import json
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest

import electroloc
from _tiny import PHYS, TINY
from conftest import ROOT
from electroloc import plugins
from electroloc.sensor.cache import CacheWarning, load_table
from electroloc.sensor.numeric import NumericSensor, portable_key, write_shipped_table


@pytest.fixture
def cache(monkeypatch, tmp_path):
    monkeypatch.setenv("ELECTROLOC_CACHE_DIR", str(tmp_path / "cache"))
    key = tmp_path / "key"
    key.mkdir(mode=0o700)
    monkeypatch.setenv("ELECTROLOC_CACHE_KEY_FILE", str(key / "cache-key"))
    plugins.refresh()
    yield tmp_path / "cache"
    plugins.refresh()


def _model():
    return plugins.load_sensor("four-hemispheres-exact")


def _ship(monkeypatch, files):
    monkeypatch.setattr(type(_model()), "shipped_tables", lambda self: list(files))


def _no_build(monkeypatch):
    def refuse(self, geometry, values):
        raise AssertionError("the table was built, not taken from the shipped file")

    monkeypatch.setattr(NumericSensor, "_build", refuse)


def _rewrite(path: Path, change) -> None:
    with np.load(path) as data:
        arrays = {k: np.array(data[k]) for k in data.files}
    change(arrays)
    np.savez_compressed(path, **arrays)


@pytest.mark.slow
def test_a_shipped_table_is_the_built_table_used_without_building_and_then_cached(cache, tmp_path, monkeypatch):
    shipped = tmp_path / "shipped.npz"
    meta = write_shipped_table(_model(), {**PHYS, **TINY}, shipped)
    assert set(meta["built_with"]) == {"python", "numpy", "scipy"}
    with np.load(shipped) as data:
        built = {k: np.array(data[k]) for k in data.files if k != "__meta__"}
    fresh = _model()._build(_model().table_geometry(_model().check_params({**PHYS, **TINY})),
                            _model().check_params({**PHYS, **TINY}))
    assert built.keys() == fresh.keys()
    assert all(built[k].tobytes() == fresh[k].tobytes() for k in built)  # the same table, bit for bit
    _ship(monkeypatch, [shipped])
    _no_build(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        table = _model().bind({**PHYS, **TINY}).table
    np.testing.assert_array_equal(table.free, _model()._assemble(
        _model().table_geometry(_model().check_params({**PHYS, **TINY})), fresh, "", 0.0).free)
    # Stored in the cache, signed under this user's key: the next run loads it without the check.
    key = _model().table_key(_model().check_params({**PHYS, **TINY}))
    assert load_table("exact-spheres", key) is not None
    monkeypatch.setattr(NumericSensor, "_verify_shipped", lambda *a: pytest.fail("checked again"))
    plugins.refresh()
    assert _model().bind({**PHYS, **TINY}).table.path == table.path


@pytest.mark.slow
def test_a_shipped_table_of_other_parameters_is_not_used(cache, tmp_path, monkeypatch):
    shipped = tmp_path / "shipped.npz"
    write_shipped_table(_model(), {**PHYS, **TINY}, shipped)
    _ship(monkeypatch, [shipped])
    class Built(Exception):
        pass

    def build(self, geometry, values):
        raise Built

    monkeypatch.setattr(NumericSensor, "_build", build)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)  # not a damaged table: silently not the one asked for
        with pytest.raises(Built):
            _model().bind({**PHYS, **TINY, "spacing": 0.9}).table  # noqa: B018 - builds it


@pytest.mark.slow
def test_versions_and_the_source_fingerprint_do_not_make_a_shipped_table_stale(cache, tmp_path, monkeypatch):
    """The check against the solver, not a version match, decides (CI installs other numpy and scipy)."""
    shipped = tmp_path / "shipped.npz"
    write_shipped_table(_model(), {**PHYS, **TINY}, shipped)

    def other_versions(arrays):
        meta = json.loads(str(arrays["__meta__"]))
        meta["key"].update(electroloc="0.0.1", version="0.0.1", fingerprint="0" * 16)
        meta["built_with"] = {"python": "3.13.0", "numpy": "1.26.4", "scipy": "1.11.4"}
        arrays["__meta__"] = np.array(json.dumps(meta))

    _rewrite(shipped, other_versions)
    _ship(monkeypatch, [shipped])
    _no_build(monkeypatch)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CacheWarning)
        assert _model().bind({**PHYS, **TINY}).table.free[0] > 0


@pytest.mark.slow
@pytest.mark.parametrize("damage, message", [
    (lambda a: a.update(values=a["values"] * (1 + 1e-7)), "does not agree with the solver (at the node"),
    (lambda a: a.update(check_values=a["check_values"] + 1e-9), "does not agree with the solver (at the check point"),
    (lambda a: a.update(values=a["values"][:, :8]), "'values' is float64 (9, 8, 3), not float64 (9, 16, 3)"),
    (lambda a: a["errors"].__setitem__((0, 0, 0), np.nan), "holds values that are not finite"),
])
def test_a_shipped_table_that_fails_its_check_is_rebuilt_with_a_warning(cache, tmp_path, monkeypatch, damage, message):
    shipped = tmp_path / "shipped.npz"
    write_shipped_table(_model(), {**PHYS, **TINY}, shipped)
    _rewrite(shipped, damage)
    _ship(monkeypatch, [shipped])
    with pytest.warns(CacheWarning, match="building it instead") as record:
        table = _model().bind({**PHYS, **TINY}).table
    assert any(message in str(w.message) for w in record), [str(w.message) for w in record]
    assert table.seconds > 0  # built


@pytest.mark.slow
def test_an_unreadable_shipped_table_is_rebuilt_with_a_warning(cache, tmp_path, monkeypatch):
    shipped = tmp_path / "shipped.npz"
    write_shipped_table(_model(), {**PHYS, **TINY}, shipped)
    raw = bytearray(shipped.read_bytes())
    raw[len(raw) // 2] ^= 0xFF  # a flipped byte: the zip's CRC says so
    shipped.write_bytes(bytes(raw))
    _ship(monkeypatch, [shipped])
    with pytest.warns(CacheWarning, match="cannot be read"):
        assert _model().bind({**PHYS, **TINY}).table.seconds > 0


# ----------------------------------------------------------- the file the plugin ships
def test_the_plugin_ships_the_reproductions_table_and_it_passes_its_check(cache):
    import electroloc_exact_spheres as plugin

    model = _model()
    files = model.shipped_tables()
    assert len(files) == 1 and files[0].name == "exact-spheres.npz"
    assert zipfile.is_zipfile(files[0].open("rb"))
    with files[0].open("rb") as fh, np.load(fh) as data:
        meta = json.loads(str(data["__meta__"]))
        arrays = {k: np.array(data[k]) for k in data.files if k != "__meta__"}
    values = model.check_params(plugin.SHIPPED_PARAMETERS)
    assert portable_key(meta["key"]) == portable_key(model.table_key(values))
    # Every exact-physics parameter set of the reproduction is the shipped one.
    for name in ("slalom-exact", "perpendicular-exact", "diagonal-exact", "diagonal-exact-uncalibrated"):
        sc = electroloc.load_scenario(ROOT / "scenarios" / "extra" / f"{name}.yaml")
        for sensor in ("two-spheres-exact", "four-hemispheres-exact"):
            assert plugins.load_sensor(sensor).check_params(sc.sensor_params(sensor)) == values, (name, sensor)
    assert model._verify_shipped(model.table_geometry(values), arrays, values) is None
