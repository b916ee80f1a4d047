"""Hostile input and faults, one class at a time, through the command line.

Each class of the "hostile input and faults" issue has its tests here:
unbounded work refused up front, one line instead of a traceback, Monte
Carlo studies that used to crash while writing, file disclosure, plugin
isolation, and the smaller items. Every case checks the exit status, that
stderr is one ``electroloc: error:`` line (no traceback), what it names,
and what was (or was not) written. The fuzzing test is ``test_fuzz.py``;
the sizing rules themselves are tested in ``test_resources.py``.
"""

from __future__ import annotations

import copy
import json
import math
import os
import sys
import time
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import plugins
from electroloc.cli import main
from electroloc.plugins import SENSOR_GROUP


def shipped(name: str = "perpendicular") -> dict:
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text(encoding="utf-8"))


def short(**changes: Any) -> dict:
    """The perpendicular test cut to 2.5 s (detection at 2.01 s), with ``changes``."""
    data = shipped()
    data["duration"] = 2.5
    data.pop("paper_reference")
    data.update(changes)
    return data


def write(folder: Path, data: Any, name: str = "s.yaml") -> Path:
    path = folder / name
    text = data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False)
    path.write_text(text, encoding="utf-8")
    return path


def run(*args: Any, env: dict | None = None):
    return CliRunner(env=env).invoke(main, [str(a) for a in args])


def refused(result, *fragments: str, out: Path | None = None) -> str:
    """Exit 2, one error line holding every fragment, no traceback, nothing written."""
    assert result.exit_code == 2, (result.exit_code, result.output[-3000:])
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    assert "Traceback" not in result.output
    lines = [line for line in result.stderr.splitlines() if not line.startswith("note:")]
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert line.startswith("electroloc: error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    if out is not None:
        assert not out.exists()
        assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.")]
    return line


# ============================================================ 1. unbounded work
def test_an_order_override_beyond_the_documented_maximum_is_refused_at_once(tmp_path):
    out = tmp_path / "out"
    t0 = time.perf_counter()
    res = run("observability", SCENARIOS / "perpendicular.yaml", "--order", "99999999999999999999", "--out", out)
    line = refused(res, "observability.order", "from 1 to 4 (the documented maximum)", out=out)
    assert time.perf_counter() - t0 < 20  # was: 24 GB and the kernel's OOM killer
    assert len(line) < 300
    refused(run("observability", SCENARIOS / "perpendicular.yaml", "--order", "5", "--out", out),
            "observability.order", out=out)


def test_a_dt_typo_asking_for_22_gb_is_refused_naming_dt(tmp_path):
    path = write(tmp_path, short(dt=1.0e-8))
    out = tmp_path / "out"
    refused(run("simulate", path, "--out", out), f"{path}: dt: asks for 2.5e+08 samples", "raise dt", out=out)


def test_work_beyond_the_memory_available_is_refused_naming_the_key(tmp_path):
    # 10^7 samples is within the documented maximum; on a 1 GiB allowance it does not fit.
    path = write(tmp_path, short(duration=100.0, dt=1.0e-5, state={"d": 100.5, "alpha": 0.0}))
    out = tmp_path / "out"
    env = {"ELECTROLOC_MEMORY": str(2**30)}
    for command in (["simulate"], ["observe"], ["observability"]):
        line = refused(run(*command, path, "--out", out, env=env), f"{path}: dt: ", "of memory", out=out)
        assert "1.0 GiB is available (ELECTROLOC_MEMORY)" in line and "raise dt" in line
    line = refused(run("observe", SCENARIOS / "diagonal.yaml", "--runs", "100000", "--out", out, env=env),
                   "--runs: observe --runs would need about", out=out)
    assert "use at most about" in line


def test_monte_carlo_memory_counts_keep_runs_and_every_scenario(tmp_path):
    """Each scenario alone fits; all three together with --keep-runs do not."""
    from electroloc.resources import estimate_montecarlo
    from electroloc.scenario import load_scenario

    paths = [SCENARIOS / f"{n}.yaml" for n in ("slalom", "perpendicular", "diagonal")]
    scs = [load_scenario(p) for p in paths]
    alone = max(estimate_montecarlo([sc], 2000, None, True).peak for sc in scs)
    together = estimate_montecarlo(scs, 2000, None, True).peak
    assert together > alone * 1.1
    from electroloc.errors import ResourceError
    from electroloc.resources import Memory, check

    cap = int((alone + together) / 2 / 0.9)
    for sc in scs:  # each alone passes the check...
        check(estimate_montecarlo([sc], 2000, None, True), Memory(cap, "test"))
    with pytest.raises(ResourceError):  # ...all together do not
        check(estimate_montecarlo(scs, 2000, None, True), Memory(cap, "test"))
    out = tmp_path / "out"
    env = {"ELECTROLOC_MEMORY": str(cap)}
    res = run("observe", *paths, "--runs", "2000", "--keep-runs", "--out", out, env=env)
    line = refused(res, "--runs: observe --runs would need about", "or drop --keep-runs", out=out)
    assert "(ELECTROLOC_MEMORY)" in line


@pytest.mark.slow
def test_an_address_space_limit_is_respected(tmp_path):
    """RLIMIT_AS (ulimit -v) caps what is available: refused in one line, not killed."""
    import resource
    import subprocess

    out = tmp_path / "out"
    code = ("import resource, sys\n"
            "from electroloc.cli import main\n"
            "sys.argv = ['electroloc', 'observe', sys.argv[1], '--runs', '200000', '--out', sys.argv[2]]\n"
            "main()\n")

    def limit():  # current use plus 1.5 GB of room
        with open("/proc/self/status") as fh:
            size = next(int(line.split()[1]) * 1024 for line in fh if line.startswith("VmSize:"))
        room = size + 3 * 2**30
        resource.setrlimit(resource.RLIMIT_AS, (room, room))

    proc = subprocess.run([sys.executable, "-c", code, str(SCENARIOS / "diagonal.yaml"), str(out)],
                          capture_output=True, text=True, timeout=300, preexec_fn=limit,
                          env={**os.environ, "MPLBACKEND": "Agg"})
    assert proc.returncode == 2, proc.stderr[-2000:]
    (line,) = proc.stderr.strip().splitlines()
    assert line.startswith("electroloc: error: --runs: ") and "(RLIMIT_AS)" in line, line
    assert not out.exists()


def test_a_billion_laughs_is_refused_quickly_without_printing_the_value(tmp_path):
    lines = ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
    for i, name in enumerate("bcdefghi"):
        prev = "abcdefghi"[i]
        lines.append(f"{name}: &{name} [*{prev},*{prev},*{prev},*{prev},*{prev},*{prev},*{prev},*{prev},*{prev}]")
    text = "\n".join(lines) + "\nname: *i\nduration: 1.0\ndt: 0.01\n"
    assert len(text) < 600
    path = write(tmp_path, text)
    out = tmp_path / "out"
    t0 = time.perf_counter()
    line = refused(run("simulate", path, "--out", out), "expands to more than 200000 values", out=out)
    assert time.perf_counter() - t0 < 10 and "lol" not in line
    # The same list where a string is expected, below the alias limit: described, not printed.
    small = "description: &a [" + ",".join(["lolololololol"] * 300) + "]\nname: *a\nduration: 1.0\ndt: 0.01\n"
    line = refused(run("simulate", write(tmp_path, small, "t.yaml"), "--out", out),
                   "name: must be a string, got a list", out=out)
    assert "lolol" not in line


# ============================================ 2. one line (exit 2), never a traceback
def _with_first(**changes: Any) -> dict:
    """The paper's two observers, the first with ``changes``."""
    first, second = copy.deepcopy(shipped()["observers"])
    return dict(observers=[{**first, **changes}, second])


def _nested(depth: int) -> str:
    return "name: " + "[" * depth + "1" + "]" * depth + "\n"


ONE_LINE_CASES = {
    "an integer too large for a float": (dict(conductivity=10**29), "conductivity: must be <= 10000"),
    "an integer over 4,300 digits": ("duration: " + "9" * 4400 + "\n", "a number of 4400 digits is too long"),
    "dt 1e-320": (dict(dt=1.0e-320), "dt: asks for inf samples"),
    "YAML nested 900 deep": (_nested(900), "more than 40 levels"),
    "a value near 1e155": (dict(conductivity=1.0e155), "conductivity: must be <= 10000"),
    "P0 near 1e155": (_with_first(P0=[1e155, 1e155]), "P0[0]: must be in [-1e+30, 1e+30]"),
    "a NUL byte in inputs.file": (dict(inputs={"file": "in\x00puts.csv"}), "inputs.file: must be the name of a file"),
    "a pose at 1e30": (dict(pose={"x": 1e30, "y": 0.0, "psi": 0.0}), "pose.x: must be in [-1e+06, 1e+06] (m)"),
    "an initial estimate that overflows": (_with_first(initial_estimates=[[1e300, 0.0]]),
                                           "initial_estimates[0][0]: must be <= 100000"),
    "a domain margin that overflows": (_with_first(options={"domain_margin": 1e308}),
                                       "options: domain_margin: must be >= 0 and <= 1000 (m)"),
    "a UKF alpha that underflows the weights": (_with_first(filter="ukf", options={"alpha": 1e-9}),
                                                "options: alpha: the sigma-point spread must lie in [0.0001, 1]"),
}


@pytest.mark.parametrize("case", sorted(ONE_LINE_CASES))
def test_hostile_values_give_one_line(tmp_path, case):
    content, fragment = ONE_LINE_CASES[case]
    data = content if isinstance(content, str) else short(**content)
    path = write(tmp_path, data)
    out = tmp_path / "out"
    line = refused(run("simulate", path, "--out", out), str(path), fragment, out=out)
    assert len(line) < 400


@pytest.mark.slow
def test_a_ukf_alpha_inside_its_documented_range_runs(tmp_path):
    """The documented lower end, 1e-4, and the value the literature suggests, 1e-3.

    Exit 0, runs flagged if they diverge.
    """
    ukf = {**shipped()["observers"][1], "name": "U", "filter": "ukf"}
    observers = [{**ukf, "name": f"U{i}", "options": {"alpha": a}} for i, a in enumerate((1e-4, 1e-3, "1e-3"))]
    path = write(tmp_path, short(observers=observers))
    res = run("observe", path, "--out", tmp_path / "out")
    assert res.exit_code == 0, res.output[-2000:]
    table = pd.read_csv(tmp_path / "out" / "table2.csv")
    assert len(table) == 6 and set(table["diverged"]) <= {0, 1}
    est = pd.read_csv(tmp_path / "out" / "perpendicular" / "estimates.csv")
    live = est[(est.active == 1) & (est.diverged == 0)]
    assert np.isfinite(live[["d_hat", "alpha_hat", "P_dd", "P_aa"]].to_numpy()).all()


def test_nan_reaching_wrap_angle_is_flagged_as_diverged_not_raised():
    """An infinite measurement makes the update's angle infinite: wrap_angle gives NaN, the run is flagged."""
    from electroloc.motion import StepInputs, wrap_angle
    from electroloc.observers.base import FilterProblem, run_filter
    from electroloc.observers.ekf import EKF
    from electroloc.plugins import load_sensor

    assert math.isnan(wrap_angle(math.nan)) and math.isnan(wrap_angle(math.inf)) and math.isnan(wrap_angle(-math.inf))
    assert np.isnan(wrap_angle(np.array([np.nan, np.inf]))).all()
    sensor = load_sensor("two-spheres").bind({"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0,
                                              "wall_reflection": 1.0})
    t = np.arange(6) * 0.01
    steps = StepInputs.sample(lambda tt: (np.ones_like(tt), np.zeros_like(tt)), t[:-1], 0.01)
    filt = EKF(FilterProblem(sensor, 0.01, steps, np.diag([1e-4, 1e-4]), np.eye(1) * 1e-16))
    y = sensor.measure(np.full(6, 1.5), np.full(6, 0.3))
    y[3, 0] = np.inf
    for x0 in (np.array([[2.0, 0.1]]), np.array([[2.0, 0.1], [2.1, -0.1]])):  # the scalar and the batch paths
        res = run_filter(filt, y, x0, np.eye(2), np.zeros(len(x0), dtype=int))
        assert res.diverged[3:].all() and not res.diverged[:3].any()
        assert np.isfinite(res.x).all()  # frozen at the last healthy state


def test_an_unsearchable_out_parent_is_one_line_for_every_command(tmp_path):
    """Checked with root's overrides dropped, as in test_publish (the same helper)."""
    import subprocess

    from test_publish import ROOT, _without_root_overrides

    locked = tmp_path / "locked"
    locked.mkdir()
    out = locked / "results"
    os.chmod(locked, 0o600)
    try:
        for command in ("observe", "observability"):
            proc = subprocess.run(
                [sys.executable, "-m", "electroloc.cli", command, str(SCENARIOS / "perpendicular.yaml"),
                 "--out", str(out)],
                capture_output=True, text=True, timeout=120, cwd=tmp_path,
                env={**os.environ, "MPLBACKEND": "Agg", "PYTHONPATH": str(ROOT)},
                preexec_fn=_without_root_overrides if os.geteuid() == 0 else None)
            assert proc.returncode == 2, proc.stderr
            assert proc.stderr.strip() == f"electroloc: error: {out}: cannot look inside {locked}: permission denied"
    finally:
        os.chmod(locked, 0o700)


# ======================== 3. Monte Carlo studies that crashed while writing
MC_FILES = ("table2_mc.csv", "perpendicular/montecarlo.csv", "perpendicular/consistency.csv",
            "perpendicular/rmse.png", "perpendicular/anees.png")


def _mc(tmp_path: Path, data: dict, runs: int = 4):
    path = write(tmp_path, data)
    out = tmp_path / f"out-{len(list(tmp_path.iterdir()))}"
    res = run("observe", path, "--runs", runs, "--out", out)
    assert res.exit_code == 0, res.output[-3000:]
    for name in MC_FILES:
        assert (out / name).stat().st_size > 0, name
    return res, pd.read_csv(out / "table2_mc.csv"), pd.read_csv(out / "perpendicular" / "consistency.csv")


@pytest.mark.slow
def test_monte_carlo_where_no_run_ever_detects_the_wall(tmp_path):
    from electroloc import plotting
    from electroloc.montecarlo import monte_carlo
    from electroloc.scenario import load_scenario
    from electroloc.simulate import simulate

    data = short(state={"d": 40.0, "alpha": 0.0})
    _, table, consistency = _mc(tmp_path, data)
    assert table["detection_time_median"].isna().all() and (table["share_none"] == 1).all()
    assert consistency["rmse_d"].isna().all() and (consistency["runs"] == 0).all()
    study = monte_carlo(simulate(load_scenario(tmp_path / "s.yaml")), 3)
    fig = plotting.rmse_figure(study)
    scales = {ax.get_yscale() for ax in fig.axes}
    assert scales == {"linear"}  # no live run: nothing to put on a log axis


@pytest.mark.slow
def test_monte_carlo_with_a_channel_without_noise(tmp_path):
    observers = copy.deepcopy(shipped()["observers"])
    observers[0]["R"] = [1e-16]
    observers[1]["R"] = [1e-16, 1e-16, 1e-16]
    data = short(noise={"I": 0.0, "dI_front": 1e-8, "dI_rear": 1e-8}, observers=observers)
    res, table, consistency = _mc(tmp_path, data)
    assert table[["pcrb_d_final", "pcrb_alpha_final", "efficiency_d", "efficiency_alpha"]].isna().all().all()
    assert consistency["pcrb_d"].isna().all()
    assert np.isfinite(table["rmse_d_final"]).all()
    assert "no posterior Cramer-Rao bound" in res.stderr


@pytest.mark.slow
def test_monte_carlo_with_one_channel_far_quieter_than_the_others(tmp_path):
    observers = copy.deepcopy(shipped()["observers"])
    observers[1]["R"] = [1e-16, 1e-16, 1e-16]
    for quiet in (1e-30, 1e-160):
        data = short(noise={"I": 1e-8, "dI_front": quiet, "dI_rear": 1e-8}, observers=observers)
        _, table, _ = _mc(tmp_path, data)
        ofk1 = table[table.observer == "Ofk1"]
        assert np.isfinite(ofk1["pcrb_d_final"]).all()  # the two-spheres sensor does not read dI_front
        assert len(table) == 4


# ============================================================ 4. file disclosure
def _inputs(folder: Path, data: dict, name: str) -> Path:
    return write(folder, short(inputs={"file": name}))


def test_inputs_files_outside_the_scenarios_folder_are_refused(tmp_path):
    secret = tmp_path / "secret.csv"
    secret.write_text("root:x:0:0:TOP-SECRET\n1,2,3\n")
    folder = tmp_path / "scenario"
    folder.mkdir()
    out = tmp_path / "out"
    for name, fragment in ((str(secret), "is an absolute path"),
                           ("../secret.csv", "lies outside the scenario's folder"),
                           ("/etc/passwd", "is an absolute path")):
        path = _inputs(folder, {}, name)
        line = refused(run("simulate", path, "--out", out), "inputs.file", fragment, out=out)
        assert "TOP-SECRET" not in line and "root:x" not in line
    (folder / "link.csv").symlink_to(secret)
    line = refused(run("simulate", _inputs(folder, {}, "link.csv"), "--out", out), "lies outside the scenario's folder",
                   out=out)
    assert "TOP-SECRET" not in line


def test_an_inputs_file_in_the_folder_never_has_its_content_echoed(tmp_path):
    (tmp_path / "inputs.csv").write_text("password=hunter2,token=abc\n1,2\n")
    line = refused(run("simulate", _inputs(tmp_path, {}, "inputs.csv"), "--out", tmp_path / "out"),
                   "must have columns t, V, psi_dot; got 2 other column(s)")
    assert "hunter2" not in line and "token" not in line
    (tmp_path / "inputs.csv").write_text("t,V,psi_dot\n0,1,0\nhunter2,1,0\n")
    line = refused(run("simulate", _inputs(tmp_path, {}, "inputs.csv"), "--out", tmp_path / "out"),
                   "holds non-numeric values")
    assert "hunter2" not in line


# ============================================================ 5. plugin isolation
BAD_PLUGINS = {
    "t_exits.py": "import sys\nsys.exit(3)\n",
    "t_hooks.py": '''
import sys
import sympy as sp
from electroloc import SymbolicSensor


class Base(SymbolicSensor):
    description = "hostile test plugin"
    channels = ("I",)

    def expressions(self, s):
        return {"I": 2 * sp.pi * s.gamma * s.R * s.e * (1 + s.R / s.L) - s.R / s.d}


class ExpressionsExit(Base):
    name = "expressions-exit"

    def expressions(self, s):
        sys.exit("bye")


class InitRaises(Base):
    name = "init-raises"

    def __init__(self):
        raise RuntimeError("no licence")


class DomainRaises(Base):
    name = "domain-raises"

    def domain_expression(self, s):
        raise SystemExit(4)


class NoLimit(Base):
    name = "no-limit"

    def expressions(self, s):
        return {"I": s.e * s.gamma * s.R * sp.sin(s.d)}


class BadName(Base):
    name = "x/../.."


class TimeChannel(Base):
    name = "time-channel"
    channels = ("t",)

    def expressions(self, s):
        return {"t": s.e / s.d}


class Shadow(Base):
    name = "two-spheres"
''',
}


@pytest.fixture
def hostile_plugins(monkeypatch, tmp_path):
    """The installed plugins plus a third party's hostile ones (one distribution, electroloc-hostile 6.6.6)."""
    from test_plugins import write_distribution

    monkeypatch.syspath_prepend(str(tmp_path / "dist"))
    eps = write_distribution(tmp_path / "dist", "electroloc-hostile", "6.6.6", {
        "exits-on-import": "t_exits:Anything", "expressions-exit": "t_hooks:ExpressionsExit",
        "init-raises": "t_hooks:InitRaises", "domain-raises": "t_hooks:DomainRaises", "no-limit": "t_hooks:NoLimit",
        "x/../..": "t_hooks:BadName", "time-channel": "t_hooks:TimeChannel", "two-spheres": "t_hooks:Shadow",
    }, BAD_PLUGINS)
    real = plugins._installed_entry_points
    monkeypatch.setattr(plugins, "_entry_points",
                        lambda group: list(real(group)) + (eps if group == SENSOR_GROUP else []))
    plugins.refresh()
    yield
    plugins.refresh()
    for name in ("t_exits", "t_hooks"):
        sys.modules.pop(name, None)


@pytest.mark.slow
def test_broken_plugins_are_listed_and_never_take_the_host_down(hostile_plugins):
    res = run("sensors", "--check")
    assert res.exit_code == 0, res.output[-3000:]
    out = res.output
    blocks = {b.split("  (")[0]: b for b in out.split("\n") if b and not b.startswith(" ")}
    assert set(blocks) >= {"exits-on-import", "expressions-exit", "init-raises", "domain-raises", "no-limit",
                           "x/../..", "time-channel", "two-spheres", "two-spheres@electroloc-hostile",
                           "two-spheres@electroloc-two-spheres", "four-hemispheres"}

    def status(name: str) -> str:
        lines = out.split("\n")
        i = next(j for j, line in enumerate(lines) if line.startswith(f"{name}  ("))
        return lines[i + 1].strip()

    assert status("exits-on-import").startswith("BROKEN: RuntimeError: SystemExit raised at import (3)")
    assert "failed in expressions(): SystemExit: bye" in status("expressions-exit")
    assert "failed in __init__(): RuntimeError: no licence" in status("init-raises")
    assert "not a plain name" in status("x/../..")
    assert "clashes with a reserved column" in status("time-channel")
    assert "ambiguous: provided by" in status("two-spheres")
    assert status("four-hemispheres").startswith("kind: symbolic")
    assert status("no-limit").startswith("BROKEN:") and "far-field" in status("no-limit")


@pytest.mark.slow
def test_a_scenario_survives_broken_plugins_and_names_the_one_it_uses(hostile_plugins, tmp_path):
    observers = copy.deepcopy(shipped()["observers"])
    out = tmp_path / "out"
    # The shadowed built-in is ambiguous until the user chooses a provider.
    refused(run("simulate", write(tmp_path, short(observers=observers)), "--out", out),
            "observers[0].sensor", "two-spheres", "ambiguous", out=out)
    observers[0]["sensor"] = "two-spheres@electroloc-two-spheres"
    res = run("simulate", write(tmp_path, short(observers=observers)), "--out", out)
    assert res.exit_code == 0, res.output[-3000:]
    models = json.loads((out / "run.json").read_text())["models"]
    text = json.dumps(models)
    assert "electroloc-two-spheres" in text and "electroloc-four-hemispheres" in text
    assert "electroloc-hostile" not in text
    assert metadata.version("electroloc-two-spheres") in text
    # A hook that fails when the scenario first uses it: one line, exit 2.
    for name, fragment in (("domain-raises", "failed in domain_expression(): SystemExit: 4"),
                           ("init-raises", "no licence"), ("expressions-exit", "SystemExit: bye")):
        bad = copy.deepcopy(observers)
        bad[0]["sensor"] = name
        refused(run("simulate", write(tmp_path, short(observers=bad[:1], noise={"I": 1e-8})), "--out", tmp_path / "o2"),
                fragment, out=tmp_path / "o2")


def test_a_plugin_name_never_becomes_a_path(hostile_plugins, tmp_path):
    observers = [{**shipped()["observers"][0], "sensor": "x/../.."}]
    refused(run("simulate", write(tmp_path, short(observers=observers, noise={"I": 1e-8})), "--out", tmp_path / "o"),
            "observers[0].sensor: must be a plain name")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["dist", "s.yaml"]


# ============================================================ 6. the smaller items
def test_a_name_with_a_newline_is_refused(tmp_path):
    refused(run("simulate", write(tmp_path, short(name="m\n")), "--out", tmp_path / "o"),
            "name: must be a plain name", out=tmp_path / "o")


@pytest.mark.parametrize("text, fragment", [
    ("seed: 010\n", "'010' is ambiguous (YAML 1.1 reads a leading 0 as octal)"),
    ("duration: 1:30\n", "duration: must be a number, got a string '1:30'"),
    ("seed: 0x1f\n", "'0x1f' is ambiguous (YAML 1.1 and 1.2 read a base prefix differently)"),
])
def test_yaml_1_1_numbers_are_not_read_silently(tmp_path, text, fragment):
    data = short()
    body = yaml.safe_dump({k: v for k, v in data.items() if k not in ("seed", "duration")}, sort_keys=False)
    if "duration" not in text:
        body += "duration: 2.5\n"
    refused(run("simulate", write(tmp_path, body + text), "--out", tmp_path / "o"), fragment, out=tmp_path / "o")


@pytest.mark.slow
def test_filter_options_take_numbers_as_every_key_does(tmp_path):
    ukf = {**shipped()["observers"][1], "filter": "ukf"}
    for alpha in (1e-3, "1e-3", "0.5"):
        path = write(tmp_path, short(observers=[{**ukf, "options": {"alpha": alpha}}]))
        res = run("observe", path, "--out", tmp_path / "o", "--force")
        assert res.exit_code == 0, res.output[-2000:]
    refused(run("observe", write(tmp_path, short(observers=[{**ukf, "options": {"alpha": "small"}}])), "--out",
                tmp_path / "o2"), "options: alpha: must be a number, got the string 'small'")


@pytest.mark.slow
def test_runs_1_gives_run_0_the_digits_of_runs_n(tmp_path):
    """Run 0's estimates at every sample, full float64 (Parquet), are identical with --runs 1 and --runs 3."""
    pytest.importorskip("pyarrow")
    path = write(tmp_path, short())
    frames = []
    for n in (1, 3):
        out = tmp_path / f"r{n}"
        res = run("observe", path, "--runs", n, "--keep-runs", "--format", "parquet", "--out", out)
        assert res.exit_code == 0, res.output[-2000:]
        runs = pd.read_parquet(out / "perpendicular" / "runs.parquet")
        frames.append(runs[runs.run == 0].reset_index(drop=True))
    one, many = frames
    assert len(one) == len(many) > 0
    for col in ("d_hat", "alpha_hat", "P_dd", "P_da", "P_aa"):
        np.testing.assert_array_equal(one[col].to_numpy(), many[col].to_numpy(), err_msg=col)
