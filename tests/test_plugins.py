"""Plugin discovery: real entry points, broken plugins, clashes, and a third party.

Every test that changes what is installed builds real
:class:`importlib.metadata.EntryPoint` objects from ``*.dist-info`` folders
written under ``tmp_path``, and either patches
``electroloc.plugins._entry_points`` to exactly those, or puts the folder on
``sys.path`` so that the ordinary discovery finds it. The ``plugin_state``
fixture refreshes the discovery cache on teardown, so later tests see the
real installed plugins again.
"""

from __future__ import annotations

import math
import re
import sys
import tomllib
import warnings
from importlib import metadata
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from electroloc import PluginError, SymbolicSensor, plugins
from electroloc.cli import main
from electroloc.plugins import SENSOR_GROUP, PluginWarning

ROOT = Path(__file__).resolve().parent.parent
GUIDE = ROOT / "docs" / "plugins.md"
PARAMS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}

WORKING = '''
from electroloc import SymbolicSensor


class HeadOnly(SymbolicSensor):
    """A test model: the free current of the dipole only (no wall term)."""

    name = "{name}"
    description = "free current only, for the tests"
    channels = ("I",)

    def expressions(self, s):
        import sympy as sp

        return {{"I": 2 * sp.pi * s.gamma * s.R * s.e * {scale}}}
'''


@pytest.fixture
def plugin_state(monkeypatch, tmp_path):
    """Start and end with a fresh discovery cache; drop modules imported from tmp_path."""
    plugins.refresh()
    yield monkeypatch
    plugins.refresh()
    for name, module in list(sys.modules.items()):
        if str(getattr(module, "__file__", "") or "").startswith(str(tmp_path)):
            del sys.modules[name]


def write_distribution(
    root: Path, dist_name: str, version: str, entry_points: dict[str, str], modules: dict[str, str]
) -> list[metadata.EntryPoint]:
    """Write modules and a ``*.dist-info`` declaring ``entry_points`` under ``root``.

    Returns the distribution's ``electroloc.sensors`` entry points, read back
    through :mod:`importlib.metadata` (so each knows its distribution).
    """
    root.mkdir(parents=True, exist_ok=True)
    for filename, source in modules.items():
        (root / filename).write_text(source)
    info = root / f"{dist_name.replace('-', '_')}-{version}.dist-info"
    info.mkdir()
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {dist_name}\nVersion: {version}\n")
    lines = [f"{name} = {value}" for name, value in entry_points.items()]
    (info / "entry_points.txt").write_text(f"[{SENSOR_GROUP}]\n" + "\n".join(lines) + "\n")
    (dist,) = [d for d in metadata.distributions(path=[str(root)]) if d.name == dist_name]
    return list(dist.entry_points.select(group=SENSOR_GROUP))


def use_entry_points(monkeypatch, entry_points: list[metadata.EntryPoint]) -> None:
    """Make discovery see exactly ``entry_points`` (and no observers)."""
    monkeypatch.setattr(plugins, "_entry_points", lambda group: entry_points if group == SENSOR_GROUP else [])
    plugins.refresh()


@pytest.fixture
def mixed(plugin_state, tmp_path):
    """One working plugin and three broken ones, from one distribution on sys.path."""
    plugin_state.syspath_prepend(str(tmp_path))
    eps = write_distribution(
        tmp_path,
        "electroloc-test-mixed",
        "0.3.1",
        {
            "head-only": "t_mixed_ok:HeadOnly",
            "broken-import": "t_mixed_raises:Model",
            "not-a-model": "t_mixed_plain:helper",
            "wrong-name": "t_mixed_named:HeadOnly",
        },
        {
            "t_mixed_ok.py": WORKING.format(name="head-only", scale=1),
            "t_mixed_raises.py": "raise RuntimeError('calibration table not found')\n",
            "t_mixed_plain.py": "def helper():\n    return 1.0\n",
            "t_mixed_named.py": WORKING.format(name="something-else", scale=1),
        },
    )
    use_entry_points(plugin_state, eps)
    return eps


# ------------------------------------------------------------------ built-ins
def test_builtins_are_found_through_their_entry_points(plugin_state):
    infos = {i.name: i for i in plugins.list_plugins(SENSOR_GROUP)}
    assert infos["two-spheres"].distribution == "electroloc-two-spheres"
    assert infos["four-hemispheres"].distribution == "electroloc-four-hemispheres"
    assert infos["two-spheres"].value == "electroloc_two_spheres:TwoSpheres"
    assert infos["four-hemispheres"].value == "electroloc_four_hemispheres:FourHemispheres"
    for name, info in (("two-spheres", infos["two-spheres"]), ("four-hemispheres", infos["four-hemispheres"])):
        assert info.error is None
        assert info.version == metadata.version(info.distribution)
        assert info.obj is None  # discovery imports nothing
        assert plugins.load(SENSOR_GROUP, name).obj.name == name
    assert plugins.load(SENSOR_GROUP, "four-hemispheres").obj.channels == ("I", "dI_front", "dI_rear")
    assert {"two-spheres", "four-hemispheres"} <= set(electroloc.sensor_names())


def test_core_code_never_imports_a_builtin_plugin_by_name():
    offenders = []
    for path in sorted((ROOT / "electroloc").rglob("*.py")):
        text = path.read_text()
        for needle in ("electroloc_two_spheres", "electroloc_four_hemispheres"):
            if needle in text:
                offenders.append(f"{path.relative_to(ROOT)} mentions {needle}")
    assert len(list((ROOT / "electroloc").rglob("*.py"))) >= 9  # the scan really ran
    assert offenders == []


def test_unknown_sensor_lists_the_installed_ones(plugin_state):
    with pytest.raises(PluginError) as info:
        electroloc.load_sensor("three-spheres")
    message = str(info.value)
    assert message.startswith("unknown sensor 'three-spheres'; installed: ")
    installed = message.split("installed: ")[1].split(", ")
    assert "two-spheres" in installed and "four-hemispheres" in installed
    assert installed == sorted(installed)


def test_cli_sensors_lists_the_builtins(plugin_state):
    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0, result.output
    out = result.output
    two_version = metadata.version("electroloc-two-spheres")
    four_version = metadata.version("electroloc-four-hemispheres")
    assert f"two-spheres  (electroloc-two-spheres {two_version})\n    kind: symbolic\n    channels: I\n" in out
    assert (f"four-hemispheres  (electroloc-four-hemispheres {four_version})\n    kind: symbolic\n"
            "    channels: I, dI_front, dI_rear\n") in out
    assert "2-spheres dipole: total current I (paper eq. 6)" in out
    assert "4-hemispheres dipole" in out
    assert "BROKEN" not in out


# --------------------------------------------------------- patched discovery
@pytest.mark.slow
def test_a_working_plugin_is_discovered_and_computes(plugin_state, tmp_path):
    plugin_state.syspath_prepend(str(tmp_path))
    eps = write_distribution(
        tmp_path, "electroloc-test-ok", "2.0", {"head-only": "t_ok:HeadOnly"},
        {"t_ok.py": WORKING.format(name="head-only", scale=3)}
    )
    # A real entry point, read back from the dist-info (not an isinstance check: once a library that
    # installs the importlib_metadata backport's finder is imported, its EntryPoint class is another).
    assert (eps[0].name, eps[0].value, eps[0].group, eps[0].dist.name) == ("head-only", "t_ok:HeadOnly",
                                                                          SENSOR_GROUP, "electroloc-test-ok")
    use_entry_points(plugin_state, eps)
    assert electroloc.sensor_names() == ["head-only"]
    (info,) = plugins.list_plugins(SENSOR_GROUP)
    assert (info.name, info.distribution, info.version, info.error) == ("head-only", "electroloc-test-ok", "2.0", None)
    model = electroloc.load_sensor("head-only")
    expected = 3 * 2 * math.pi * 0.01 * 0.05 * 1.0  # A
    np.testing.assert_allclose(model.measure([1.0, 2.0], 0.1, PARAMS), [[expected], [expected]], rtol=1e-14)
    np.testing.assert_allclose(model.free_values(PARAMS), [expected], rtol=1e-14)
    assert np.all(model.jacobian([1.0, 2.0], 0.1, PARAMS) == 0.0)
    # The built-ins are not installed in this patched world.
    with pytest.raises(PluginError, match=r"unknown sensor 'two-spheres'; installed: head-only$"):
        electroloc.load_sensor("two-spheres")


@pytest.mark.slow
def test_broken_plugins_are_named_when_used_and_do_not_crash_the_host(mixed):
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        found = plugins.discover(SENSOR_GROUP)  # the metadata only: nothing fails yet
    assert all(info.error is None and info.obj is None for info in found.values())
    assert not {"t_mixed_ok", "t_mixed_raises", "t_mixed_plain", "t_mixed_named"} & set(sys.modules)
    errors = {}
    for name in ("broken-import", "not-a-model", "wrong-name"):
        with pytest.raises(PluginError) as info:
            plugins.load(SENSOR_GROUP, name)
        errors[name] = str(info.value)
    assert errors["broken-import"] == ("sensor plugin 'broken-import' (electroloc-test-mixed 0.3.1) did not load: "
                                       "RuntimeError: calibration table not found")
    assert "TypeError: <function helper" in errors["not-a-model"]
    assert "'something-else'" in errors["wrong-name"]
    assert plugins.load(SENSOR_GROUP, "head-only").error is None
    # Known to fail once used: left out of the names, and of the unknown-name message.
    assert electroloc.sensor_names() == ["head-only"]
    # The working plugin still computes.
    assert (electroloc.load_sensor("head-only").measure(1.0, 0.0, PARAMS)[0]
            == pytest.approx(2 * math.pi * 5e-4, rel=1e-14))


@pytest.mark.parametrize(
    "name, reason",
    [
        ("broken-import", "RuntimeError: calibration table not found"),
        ("not-a-model", "is not a SensorModel subclass"),
        ("wrong-name", "class declares name 'something-else' but its entry point is 'wrong-name'"),
    ],
)
def test_loading_a_broken_plugin_raises_plugin_error(mixed, name, reason):
    with pytest.raises(PluginError) as info:
        electroloc.load_sensor(name)
    assert f"sensor plugin '{name}' (electroloc-test-mixed 0.3.1) did not load: " in str(info.value)
    assert reason in str(info.value)


def test_cli_lists_broken_plugins_and_exits_zero(mixed):
    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0, result.output
    lines = result.output.splitlines()
    assert "broken-import  (electroloc-test-mixed 0.3.1)" in lines
    assert "    BROKEN: RuntimeError: calibration table not found" in lines
    assert lines[lines.index("not-a-model  (electroloc-test-mixed 0.3.1)") + 1].startswith("    BROKEN: TypeError: ")
    assert lines[lines.index("head-only  (electroloc-test-mixed 0.3.1)") + 1] == "    kind: symbolic"
    assert lines[lines.index("head-only  (electroloc-test-mixed 0.3.1)") + 2] == "    channels: I"
    assert sum(line.startswith("    BROKEN: ") for line in lines) == 3


@pytest.mark.slow
def test_a_name_two_distributions_provide_is_ambiguous_until_the_user_chooses(plugin_state, tmp_path):
    plugin_state.syspath_prepend(str(tmp_path / "a"))
    plugin_state.syspath_prepend(str(tmp_path / "b"))
    first = write_distribution(
        tmp_path / "a", "electroloc-dup-first", "1.0", {"dup": "t_dup_first:HeadOnly"},
        {"t_dup_first.py": WORKING.format(name="dup", scale=1)},
    )
    second = write_distribution(
        tmp_path / "b", "electroloc-dup-second", "2.0", {"dup": "t_dup_second:HeadOnly"},
        {"t_dup_second.py": WORKING.format(name="dup", scale=2)},
    )
    use_entry_points(plugin_state, first + second)
    with pytest.warns(PluginWarning, match=r"plugin 'dup' is provided by several distributions "
                                           r"\(electroloc-dup-first, electroloc-dup-second\)"):
        found = plugins.discover(SENSOR_GROUP)
    assert found["dup"].error.startswith("ambiguous: provided by electroloc-dup-first, electroloc-dup-second")
    # The bare name is refused: a third party must never silently replace a model.
    with pytest.raises(PluginError, match=r"sensor 'dup' is ambiguous: .*name one as 'dup@<distribution>'"):
        electroloc.load_sensor("dup")
    # Each provider is reachable by name@distribution, and knows where it came from.
    one, two = electroloc.load_sensor("dup@electroloc-dup-first"), electroloc.load_sensor("dup@electroloc-dup-second")
    assert one.measure(1.0, 0.0, PARAMS)[0] == pytest.approx(2 * math.pi * 5e-4, rel=1e-14)
    assert two.measure(1.0, 0.0, PARAMS)[0] == pytest.approx(4 * math.pi * 5e-4, rel=1e-14)
    assert (one.distribution, one.version, two.distribution, two.version) == (
        "electroloc-dup-first", "1.0", "electroloc-dup-second", "2.0")
    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0
    assert ("dup@electroloc-dup-first  (electroloc-dup-first 1.0)\n    kind: symbolic\n"
            "    channels: I\n") in result.output
    assert ("dup@electroloc-dup-second  (electroloc-dup-second 2.0)\n    kind: symbolic\n"
            "    channels: I\n") in result.output
    assert "    BROKEN: ambiguous: provided by electroloc-dup-first, electroloc-dup-second" in result.output


def test_the_same_distribution_seen_twice_is_not_a_clash(plugin_state, tmp_path):
    plugin_state.syspath_prepend(str(tmp_path))
    eps = write_distribution(
        tmp_path, "electroloc-twice", "1.0", {"twice": "t_twice:HeadOnly"},
        {"t_twice.py": WORKING.format(name="twice", scale=1)}
    )
    use_entry_points(plugin_state, eps + eps)
    with warnings.catch_warnings():
        warnings.simplefilter("error", PluginWarning)
        found = plugins.discover(SENSOR_GROUP)
    assert list(found) == ["twice"]


def test_refresh_forgets_the_cache(plugin_state, tmp_path):
    before = set(electroloc.sensor_names())  # fills the cache
    assert "two-spheres" in before
    # Installed while the process runs: invisible until refresh().
    plugin_state.syspath_prepend(str(tmp_path))
    write_distribution(
        tmp_path, "electroloc-late", "1.0", {"late": "t_late:HeadOnly"},
        {"t_late.py": WORKING.format(name="late", scale=1)}
    )
    assert set(electroloc.sensor_names()) == before
    plugins.refresh()
    assert set(electroloc.sensor_names()) == before | {"late"}


# ---------------------------------------------- the guide's third-party plugin
def guide_files() -> dict[str, str]:
    """The files docs/plugins.md marks with ``<!-- file: NAME -->``, by name."""
    text = GUIDE.read_text()
    blocks = re.findall(r"<!-- file: (\S+) -->\n```[a-z]*\n(.*?)\n```", text, flags=re.S)
    return {name: body + "\n" for name, body in blocks}


def install_from_guide(root: Path) -> dict:
    """Lay the guide's distribution out as pip would: the module and a dist-info."""
    files = guide_files()
    project = tomllib.loads(files["pyproject.toml"])["project"]
    entry_points = project["entry-points"][SENSOR_GROUP]
    (module,) = tomllib.loads(files["pyproject.toml"])["tool"]["setuptools"]["py-modules"]
    write_distribution(root, project["name"], project["version"], entry_points, {f"{module}.py": files[f"{module}.py"]})
    return project


def unequal_current(d, alpha, radius=0.05, tail=0.05, spacing=1.0, gamma=0.01, tension=1.0, k=1.0):
    """Eqs. (1)-(4) with a tail pole of radius ``tail``, solved for Q with no expansion, in numpy (A)."""
    d_t = d - spacing / 2 * np.cos(alpha)
    d_q = d + spacing / 2 * np.cos(alpha)
    bracket = 1 / radius + 1 / tail - 2 / spacing + k * (1 / (2 * d_t) + 1 / (2 * d_q)
                                                        - 2 / np.sqrt(4 * d_t * d_q + spacing**2))
    return 4 * np.pi * gamma * tension / bracket


def test_guide_has_the_files_the_test_uses():
    files = guide_files()
    assert set(files) == {"pyproject.toml", "electroloc_unequal_dipole.py", "unequal-dipole.yaml"}
    assert "import sympy" not in files["electroloc_unequal_dipole.py"].split("class ")[0]  # lazy import rule


@pytest.mark.slow
def test_third_party_plugin_from_the_guide_is_discovered_from_outside(plugin_state, tmp_path):
    # Ordinary discovery (no patching): the dist-info on sys.path is all it takes.
    plugin_state.syspath_prepend(str(tmp_path))
    project = install_from_guide(tmp_path)
    plugins.refresh()
    infos = {i.name: i for i in plugins.list_plugins(SENSOR_GROUP)}
    assert infos["unequal-dipole"].distribution == project["name"] == "electroloc-unequal-dipole"
    assert infos["unequal-dipole"].version == project["version"]
    assert {"two-spheres", "four-hemispheres", "point-charge"} <= set(infos)  # the built-ins stay

    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0, result.output
    listing = "\n".join(result.output.split("unequal-dipole  ")[1].split("\n")[:5])
    assert listing.startswith("(electroloc-unequal-dipole 1.0.0)\n    kind: symbolic\n    channels: I\n"
                              "    parameters: tail_radius (m, default 0.05)")
    # The guide shows that very listing.
    assert "unequal-dipole  " + listing in GUIDE.read_text()

    model = electroloc.load_sensor("unequal-dipole")
    d, alpha = np.meshgrid(np.linspace(0.7, 3.0, 6), np.linspace(-3.0, 3.0, 7), indexing="ij")
    for k in (1.0, -1.0):
        for tail in (0.05, 0.03):
            p = {**PARAMS, "wall_reflection": k, "tail_radius": tail}
            np.testing.assert_allclose(model.measure(d, alpha, p)[..., 0], unequal_current(d, alpha, tail=tail, k=k),
                                       rtol=1e-13)
            h = 1e-5
            numeric = np.stack([
                (model.measure(d + h, alpha, p) - model.measure(d - h, alpha, p)) / (2 * h),
                (model.measure(d, alpha + h, p) - model.measure(d, alpha - h, p)) / (2 * h),
            ], axis=-1)
            jac = model.jacobian(d, alpha, p)
            assert jac.shape == d.shape + (1, 2)
            np.testing.assert_allclose(jac, numeric, rtol=1e-6, atol=1e-8 * np.abs(jac).max())
    # Twin poles: the built-in point-charge model exactly (a plugin and a built-in, written apart).
    twin = model.measure(d, alpha, {**PARAMS, "tail_radius": 0.05})
    np.testing.assert_allclose(twin, electroloc.load_sensor("point-charge").measure(d, alpha, PARAMS), rtol=1e-13)
    # Far field: 4 pi gamma e / (1/R + 1/R_q - 2/L).
    p = {**PARAMS, "tail_radius": 0.03}
    np.testing.assert_allclose(model.free_values(p), [4 * math.pi * 0.01 / (1 / 0.05 + 1 / 0.03 - 2.0)], rtol=1e-14)
    # Its own parameter is validated like the physical ones.
    with pytest.raises(electroloc.ParameterError, match="'tail_radius' must be") as info:
        model.measure(1.0, 0.3, {**PARAMS, "tail_radius": -0.01})
    assert info.value.key == "tail_radius"
    # The domain is its own: the small tail may come nearer the wall than a twin's.
    assert model.margin(0.52, np.pi, {**PARAMS, "tail_radius": 0.01}) > 0 > model.margin(0.52, np.pi, PARAMS)


@pytest.mark.slow
def test_guide_scenario_simulates_with_the_third_party_plugin(plugin_state, tmp_path):
    plugin_state.syspath_prepend(str(tmp_path / "site"))
    install_from_guide(tmp_path / "site")
    plugins.refresh()
    scenario = tmp_path / "unequal-dipole.yaml"
    scenario.write_text(guide_files()["unequal-dipole.yaml"])
    result = CliRunner().invoke(main, ["simulate", str(scenario), "--out", str(tmp_path / "results-unequal")])
    assert result.exit_code == 0, result.output
    folder = tmp_path / "results-unequal" / "unequal-dipole-approach"
    table = pd.read_csv(folder / "measurements-unequal-dipole.csv")
    assert list(table.columns) == ["t", "I", "I_clean"]
    trajectory = pd.read_csv(folder / "trajectory.csv")
    assert len(table) == len(trajectory) == 301
    np.testing.assert_allclose(
        table["I_clean"], unequal_current(trajectory["d"].to_numpy(), trajectory["alpha"].to_numpy(), tail=0.04),
        rtol=1e-9)
    # A misspelt own parameter is refused like any other key.
    bad = tmp_path / "bad.yaml"
    bad.write_text(guide_files()["unequal-dipole.yaml"].replace("tail_radius:", "tail_radius_m:"))
    res = CliRunner().invoke(main, ["simulate", str(bad), "--out", str(tmp_path / "no")])
    assert res.exit_code == 2
    assert "sensor_parameters.unequal-dipole.tail_radius_m: unknown key 'tail_radius_m'; did you mean 'tail_radius'?" \
        in res.stderr

def test_incomplete_plugins_are_reported_broken_not_crashing(monkeypatch):
    """A sensor without expressions() or a filter without predict()/update() is listed broken at discovery."""
    import types
    from importlib import metadata

    from electroloc import plugins as pl
    from electroloc.observers.base import BatchFilter

    class NoExpressions(SymbolicSensor):
        name = "no-expressions"
        description = "forgot expressions()"
        channels = ("I",)

    class NoUpdate(BatchFilter):
        def predict(self, state, k):
            return state

    module = types.ModuleType("incomplete_plugins")
    module.NoExpressions, module.NoUpdate = NoExpressions, NoUpdate
    monkeypatch.setitem(sys.modules, "incomplete_plugins", module)
    eps = {
        pl.SENSOR_GROUP: [metadata.EntryPoint("no-expressions", "incomplete_plugins:NoExpressions", pl.SENSOR_GROUP)],
        pl.OBSERVER_GROUP: [metadata.EntryPoint("no-update", "incomplete_plugins:NoUpdate", pl.OBSERVER_GROUP)],
    }
    monkeypatch.setattr(pl, "_entry_points", lambda group: eps.get(group, []))
    pl.refresh()
    try:
        ((sensor, about),) = pl.describe_plugins(pl.SENSOR_GROUP)
        ((filt, filter_about),) = pl.describe_plugins(pl.OBSERVER_GROUP)
        assert (sensor.name, filt.name) == ("no-expressions", "no-update")
        assert about["error"] == "TypeError: does not define expressions()"
        assert filter_about["error"] == "TypeError: does not define update()"
        with pytest.raises(PluginError, match="did not load: TypeError: does not define update"):
            pl.load_observer("no-update")
    finally:
        pl.refresh()


def test_a_bare_install_says_what_to_install(plugin_state):
    """`pip install .` alone has no sensor model: the listing and an unknown name say how to get the built-ins."""
    use_entry_points(plugin_state, [])
    result = CliRunner().invoke(main, ["sensors"])
    assert result.exit_code == 0
    assert result.output.strip() == ("no sensor plugins installed (entry-point group electroloc.sensors); the built-in "
                                     "sensor models are separate distributions: from a clone of electroloc, python -m "
                                     "pip install ./plugins/*")
    with pytest.raises(electroloc.PluginError, match=r"installed: none; the built-in sensor models are separate "
                                                     r"distributions: from a clone of electroloc, python -m pip "
                                                     r"install \./plugins/\*$"):
        electroloc.load_sensor("two-spheres")
