"""Fuzzing: no input gives a traceback, an exit status other than 0 and 2, or partial output.

Hypothesis generates scenarios (small ones, a few dozen samples, built from
the declared keys with values drawn across and beyond their documented
ranges, then often one value at some key path replaced by a hostile one:
a huge or long integer, NaN, a string, a list, an aliased list, NUL, a
nested structure), raw YAML text, recorded logs with broken cells, and
command-line options, and drives the loader and every command through
``click.testing.CliRunner`` on them. Each example must end in one of two
ways:

* exit status 0, with every file the command documents written, complete
  (every CSV parses, with its header) and no staging folder left;
* exit status 2, with exactly one ``electroloc: error:`` line on stderr and
  nothing written (no OUT, no staging folder).

Anything else fails the test: an exception that is not electroloc's typed
error, exit status 1, a traceback, a half-written folder.

Bounded: the examples are derandomised (the same ones every run, so the
suite is reproducible), 16 to 80 per test (about 60 s in all on the
benchmark machine), each under a deadline. ``ELECTROLOC_FUZZ_EXAMPLES=N``
runs ``N`` examples with fresh randomness, for a longer search by hand.
"""

from __future__ import annotations

import math
import os
import re
from datetime import timedelta
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from electroloc.cli import main  # noqa: E402
from electroloc.errors import ElectrolocError  # noqa: E402
from electroloc.scenario import load_scenario  # noqa: E402

EXPLORE = int(os.environ.get("ELECTROLOC_FUZZ_EXAMPLES", "0") or 0)


def fuzz_settings(examples: int, seconds: float = 30.0):
    """Derandomised and bounded, unless ``ELECTROLOC_FUZZ_EXAMPLES`` asks for a longer random search."""
    return settings(
        max_examples=EXPLORE or examples,
        deadline=timedelta(seconds=seconds),
        derandomize=not EXPLORE,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much,
                               HealthCheck.function_scoped_fixture],
        print_blob=True,
    )


# ------------------------------------------------------------------ values
def hostile_values() -> st.SearchStrategy:
    """Values no key accepts, or accepts only at the edge of its range."""
    return st.one_of(
        st.sampled_from([
            None, True, "", "x", "1e-3", "1.5 cm", "80 deg", "nan", ".inf", "\x00", "m\n", "a" * 5000,
            10**20, -(10**20), 10**4400, 2**63, 2**64, -1, 0, 1e-320, 5e-324, 1e155, -1e155, 1e308,
            float("nan"), float("inf"), -float("inf"), [], {}, [[]], [1], [1, 2, 3], {"a": 1}, [None],
            [[1.0, 2.0], [3.0]], "../../etc/passwd", "/etc/passwd", "x/../..",
        ]),
        st.floats(allow_nan=True, allow_infinity=True),
        st.integers(min_value=-(10**40), max_value=10**40),
        st.text(max_size=20),
        st.lists(st.floats(allow_nan=False, width=32), max_size=4),
    )


def positive(lo: float, hi: float) -> st.SearchStrategy:
    """Floats spread over decades between ``lo`` and ``hi`` (both > 0)."""
    return st.floats(min_value=math.log10(lo), max_value=math.log10(hi)).map(lambda e: float(f"{10.0 ** e:.6g}"))


def signal(lo: float, hi: float) -> st.SearchStrategy:
    value = st.floats(min_value=lo, max_value=hi, allow_nan=False)
    return st.one_of(
        value,
        st.fixed_dictionaries({"kind": st.just("constant"), "value": value}),
        st.fixed_dictionaries({"kind": st.just("sine"), "offset": value, "amplitude": value,
                               "frequency": st.floats(0, 5), "phase": st.floats(-4, 4)}),
        st.integers(1, 4).flatmap(lambda n: st.fixed_dictionaries({
            "kind": st.just("table"),
            "t": st.just([round(0.2 * i, 3) for i in range(n)]),
            "value": st.lists(value, min_size=n, max_size=n)})),
    )


@st.composite
def matrix(draw, size: int, lo: float, hi: float) -> list:
    """A covariance: its diagonal, or a full symmetric matrix with correlations below 1."""
    diagonal = draw(st.lists(positive(lo, hi), min_size=size, max_size=size))
    if draw(st.booleans()):
        return diagonal
    rho = draw(st.floats(-0.9, 0.9))
    return [[diagonal[i] if i == j else rho * math.sqrt(diagonal[i] * diagonal[j]) / (size - 1)
             for j in range(size)] for i in range(size)]


CHANNELS = {"two-spheres": ("I",), "four-hemispheres": ("I", "dI_front", "dI_rear")}


@st.composite
def observers(draw, index: int) -> dict:
    sensor = draw(st.sampled_from(sorted(CHANNELS)))
    m = len(CHANNELS[sensor])
    filt = draw(st.sampled_from(["ekf", "ukf"]))
    entry: dict[str, Any] = {
        "name": f"O{index}",
        "sensor": sensor,
        "filter": filt,
        "initial_estimates": draw(st.lists(st.tuples(st.floats(0.6, 8.0), st.floats(-3.2, 3.2)).map(list),
                                           min_size=1, max_size=3)),
    }
    if draw(st.booleans()):
        entry["P0"] = draw(matrix(2, 1e-6, 1e6))
    if draw(st.booleans()):
        entry["Q"] = draw(matrix(2, 1e-12, 1e2))
    if draw(st.booleans()):
        entry["R"] = draw(matrix(m, 1e-30, 1e-4))
    options: dict[str, Any] = {}
    if draw(st.booleans()):
        options["domain_margin"] = draw(st.one_of(st.floats(0, 2), st.just("1e-3")))
    if filt == "ukf" and draw(st.booleans()):
        options["alpha"] = draw(st.one_of(positive(1e-4, 1.0), st.just("1e-3")))
        options["beta"] = draw(st.floats(0, 4))
        options["kappa"] = draw(st.floats(-1.9, 5))
    if options:
        entry["options"] = options
    if draw(st.integers(0, 5)) == 0:
        entry["free_value"] = "truth"
    if draw(st.integers(0, 5)) == 0:
        entry["input_noise"] = {"V": draw(st.floats(0, 0.5)), "psi_dot": draw(st.floats(0, 0.5))}
    return entry


@st.composite
def scenarios(draw) -> dict:
    """A small scenario (at most about 100 samples), valid or nearly so."""
    dt = draw(st.sampled_from([0.01, 0.02, 0.05, 0.1]))
    steps = draw(st.integers(2, 60))
    obs = [draw(observers(i)) for i in range(draw(st.integers(1, 2)))]
    channels = sorted({c for o in obs for c in CHANNELS[o["sensor"]]})
    noise_value = st.one_of(positive(1e-12, 1e-5), st.sampled_from([0.0, 1e-300, 1e-160, 1e-20, 1e-3]))
    data: dict[str, Any] = {
        "name": "fuzz",
        "duration": round(steps * dt, 6),
        "dt": dt,
        "seed": draw(st.integers(0, 2**32)),
        "state": {"d": draw(st.floats(0.6, 4.0)), "alpha": draw(st.floats(-6.3, 6.3))},
        "inputs": {"V": draw(signal(-3, 3)), "psi_dot": draw(signal(-2, 2))},
        "noise": {c: draw(noise_value) for c in channels if draw(st.booleans())},
        "observers": obs,
    }
    if draw(st.booleans()):
        data["pose"] = {"x": draw(st.floats(-1e6, 1e6)), "y": draw(st.floats(-1e6, 1e6)),
                        "psi": draw(st.floats(-6.2, 6.2))}
    if draw(st.booleans()):
        mode = draw(st.sampled_from(["relative", "sigma"]))
        data["detection"] = {"mode": mode, "threshold": draw(positive(1e-6, 10.0) if mode == "relative"
                                                             else positive(0.1, 100.0)),
                             "persistence": draw(st.integers(1, 5))}
    if draw(st.booleans()):
        data["convergence"] = {"tol_d": draw(positive(1e-4, 1.0)), "tol_alpha": draw(positive(1e-4, 1.0))}
    if draw(st.booleans()):
        data["odometry"] = {"V": {"sigma": draw(st.floats(0, 0.3)), "bias": draw(st.floats(-0.1, 0.1))}}
    if draw(st.booleans()):
        data["observability"] = {"window": draw(st.sampled_from([dt, 2 * dt, 0.1, 0.25])),
                                 "search_starts": draw(st.integers(1, 3))}
    for key in ("conductivity", "radius", "spacing", "wall_reflection"):
        if draw(st.integers(0, 4)) == 0:
            data[key] = draw({"conductivity": positive(1e-3, 10.0), "radius": positive(0.01, 0.2),
                              "spacing": positive(0.3, 2.0), "wall_reflection": st.floats(-1, 1)}[key])
    return data


def paths_of(data: Any, prefix: tuple = ()) -> list[tuple]:
    """Every key path of a nested mapping/list."""
    out = [prefix] if prefix else []
    if isinstance(data, dict):
        for k, v in data.items():
            out += paths_of(v, prefix + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            out += paths_of(v, prefix + (i,))
    return out


@st.composite
def mutated(draw, base: st.SearchStrategy) -> dict:
    """``base``'s scenario with, usually, one value (or key) replaced by a hostile one."""
    data = draw(base)
    what = draw(st.integers(0, 9))
    if what < 3:
        return data
    paths = paths_of(data)
    path = draw(st.sampled_from(paths))
    parent: Any = data
    for part in path[:-1]:
        parent = parent[part]
    if what == 9 and isinstance(parent, dict):  # an unknown or misspelt key
        parent[str(path[-1]) + draw(st.sampled_from(["n", "_", "x"]))] = parent.pop(path[-1])
    else:
        parent[path[-1]] = draw(hostile_values())
    return data


# -------------------------------------------------------------- checking runs
def invoke(args: list[str]):
    return CliRunner().invoke(main, args, catch_exceptions=True)


EXPECTED = {
    "simulate": ("run.json", "paths.png", "{name}/trajectory.csv", "{name}/path.png"),
    "observe": ("run.json", "table2.csv", "table2.md", "paths.png", "{name}/estimates.csv", "{name}/estimates.png"),
    "montecarlo": ("run.json", "table2_mc.csv", "{name}/montecarlo.csv", "{name}/consistency.csv",
                   "{name}/rmse.png", "{name}/anees.png"),
    "observability": ("run.json", "observability_summary.csv", "{name}/observability.csv",
                      "{name}/indistinguishable.csv", "{name}/observability.png"),
    "estimate": ("run.json", "estimates.csv", "estimates.png"),
}


def check_outcome(result, out: Path, kind: str, name: str | None, folder: Path) -> None:
    """The two acceptable endings (see the module docstring)."""
    exc = result.exception
    if exc is not None and not isinstance(exc, SystemExit):
        raise AssertionError(f"{kind}: {type(exc).__name__}: {exc}") from exc
    assert result.exit_code in (0, 2), f"{kind}: exit {result.exit_code}: {result.output[-2000:]}"
    assert "Traceback" not in result.output, result.output[-2000:]
    leftovers = [p.name for p in folder.iterdir() if p.name.startswith(f".{out.name}.")]
    assert not leftovers, f"{kind}: staging folders left: {leftovers}"
    if result.exit_code == 2:
        lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith("note:")]
        errors = [line for line in lines if line.startswith("electroloc: error: ")]
        assert len(errors) == 1, f"{kind}: expected one error line, got: {result.stderr[-2000:]}"
        assert len(errors[0]) < 2000, f"{kind}: the error line is {len(errors[0])} characters long"
        assert not out.exists(), f"{kind}: refused, but {out} was written"
        return
    assert out.is_dir(), f"{kind}: exit 0 without {out}"
    for pattern in EXPECTED[kind]:
        path = out / pattern.format(name=name)
        assert path.is_file() and path.stat().st_size > 0, f"{kind}: {path.relative_to(out)} missing or empty"
    for csv in out.rglob("*.csv"):
        frame = pd.read_csv(csv, comment="#")
        assert len(frame.columns) > 0, f"{kind}: {csv.relative_to(out)} has no header"


def scenario_file(folder: Path, data: Any, name: str = "fuzz.yaml") -> Path:
    path = folder / name
    try:
        text = yaml.safe_dump(data, sort_keys=False, allow_unicode=True, width=10**6)
    except (yaml.YAMLError, OverflowError, ValueError, RecursionError):
        text = repr(data)[:5000]
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    return path


def loaded_or_refused(path: Path):
    """The scenario, or None if the loader refused it with electroloc's typed error."""
    try:
        return load_scenario(path)
    except ElectrolocError:
        return None


COMMANDS = ("simulate", "observe", "montecarlo", "observability")


def run_command(kind: str, path: Path, folder: Path, extra: list[str] | None = None):
    out = folder / f"out-{kind}"
    args = {"simulate": ["simulate"], "observe": ["observe"], "montecarlo": ["observe", "--runs", "3"],
            "observability": ["observability", "--order", "1"]}[kind] + [str(path), "--out", str(out)] + (extra or [])
    return invoke(args), out


# -------------------------------------------------------------------- tests
@pytest.mark.slow
@fuzz_settings(40)
@given(data=mutated(scenarios()), kind=st.sampled_from(COMMANDS))
def test_commands_on_generated_scenarios(tmp_path_factory, data, kind):
    """Every command, on generated (and often broken) scenarios.

    Exit 0 with complete outputs, or one line and exit 2.
    """
    folder = tmp_path_factory.mktemp("fuzz")
    path = scenario_file(folder, data)
    result, out = run_command(kind, path, folder)
    check_outcome(result, out, kind, data.get("name") if isinstance(data, dict) else None, folder)


@pytest.mark.slow
@fuzz_settings(24)
@given(data=scenarios(), kind=st.sampled_from(("observe", "montecarlo")))
def test_observers_on_valid_generated_scenarios(tmp_path_factory, data, kind):
    """Valid scenarios only (no mutation): the filters, the Monte Carlo statistics and their figures never crash.

    These are the legitimate scenarios on which writing used to fail: no run
    ever detecting the wall, a channel without noise, one channel far
    quieter than the others.
    """
    folder = tmp_path_factory.mktemp("valid")
    path = scenario_file(folder, data)
    result, out = run_command(kind, path, folder)
    check_outcome(result, out, kind, "fuzz", folder)


YAML_PIECES = st.sampled_from([
    "name: fuzz\n", "duration: 0.2\n", "dt: 0.01\n", "state: {d: 2.0, alpha: 0.1}\n", "a: &a [x, x, x]\n",
    "b: &b [*a, *a, *a]\n", "c: [*b, *b, *b]\n", "observers:\n  - name: O\n    sensor: two-spheres\n"
    "    initial_estimates: [[2.5, 0.1]]\n", "dt: 010\n", "duration: 1:30\n", "seed: 0x1f\n",
    "x: !!python/object:os.system\n",
    "[" * 50 + "]" * 50 + "\n", "{" * 30 + "\n", "dt: 1.0e-320\n", "duration: " + "9" * 40 + "\n", "\t\n",
    "name: &n [*n]\n", "? [a, b]\n: c\n", "name: 'm\\n'\n", "- 1\n", "dt: .inf\n", "dt: .nan\n", "'\x00'\n",
    "noise: {I: 0.0}\n", "inputs: {file: ../outside.csv}\n", "inputs: {file: /etc/passwd}\n", "dt: 0.01\n",
])


@fuzz_settings(80, seconds=10.0)
@given(pieces=st.lists(YAML_PIECES, max_size=8), noise=st.text(max_size=30))
def test_loader_on_generated_yaml_text(tmp_path_factory, pieces, noise):
    """The loader on YAML text: a Scenario or a ScenarioError, never another exception."""
    folder = tmp_path_factory.mktemp("yaml")
    path = folder / "s.yaml"
    text = "".join(pieces) + noise
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        load_scenario(path)
    except ElectrolocError as exc:
        line = str(exc)
        assert "\n" not in line and len(line) < 2000, line[:300]
        assert "/etc/passwd" not in line or "outside" in line or "absolute" in line


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A simulated log and an observer configuration for it."""
    folder = tmp_path_factory.mktemp("log")
    data = {"name": "rec", "duration": 0.5, "dt": 0.01, "state": {"d": 1.5, "alpha": 0.2},
            "inputs": {"V": 1.0, "psi_dot": 0.1},
            "observers": [{"name": "O", "sensor": "two-spheres", "initial_estimates": [[2.0, 0.0]]}]}
    path = scenario_file(folder, data, "rec.yaml")
    result = invoke(["simulate", str(path), "--out", str(folder / "sim")])
    assert result.exit_code == 0, result.output
    config = {k: v for k, v in data.items() if k in ("name", "observers")}
    (folder / "config.yaml").write_text(yaml.safe_dump(config), encoding="utf-8")
    return (folder / "sim" / "rec" / "log-two-spheres.csv").read_text(encoding="utf-8"), folder / "config.yaml"


CELLS = st.sampled_from(["", "nan", "inf", "-inf", "1e400", "x", "1e-320", "0", "-1", "9" * 400, "\x00", '"', "1,2"])


@pytest.mark.slow
@fuzz_settings(40, seconds=15.0)
@given(edits=st.lists(st.tuples(st.integers(0, 60), st.integers(0, 5), CELLS), max_size=4),
       drop=st.integers(0, 40), header=st.booleans())
def test_estimate_on_generated_logs(tmp_path_factory, recorded, edits, drop, header):
    """electroloc estimate on a recorded log with broken cells, rows or header."""
    text, config = recorded
    lines = text.splitlines()
    if not header:
        lines = lines[1:]
    rows = lines[:len(lines) - drop] if drop < len(lines) - 2 else lines
    for row, col, cell in edits:
        i = row % len(rows)
        parts = rows[i].split(",")
        parts[col % len(parts)] = cell
        rows[i] = ",".join(parts)
    folder = tmp_path_factory.mktemp("est")
    log = folder / "log.csv"
    log.write_text("\n".join(rows) + "\n", encoding="utf-8", errors="surrogatepass")
    out = folder / "out"
    result = invoke(["estimate", str(log), "--config", str(config), "--out", str(out)])
    check_outcome(result, out, "estimate", None, folder)


OPTIONS = {
    "simulate": {"--format": ["csv", "parquet", "xlsx", ""], "--figure-format": ["png", "svg", "pdf", "bmp"]},
    "observe": {"--runs": ["1", "2", "0", "-1", "99999999999999999999", "1e3", "x"], "--observer": ["O", "P", ""],
                "--figure-format": ["svg", "gif"], "--format": ["parquet", "csv"]},
    "observability": {"--order": ["1", "2", "5", "0", "99999999999999999999", "x"], "--figure-format": ["pdf", ""]},
}
OPTION_CASES = [(command, option, value) for command, options in OPTIONS.items()
                for option, values in options.items() for value in values]


@pytest.mark.slow
@fuzz_settings(16, seconds=30.0)
@given(case=st.sampled_from(OPTION_CASES), keep=st.booleans(), extra=st.sampled_from([[], ["--runs", "2"]]))
def test_options(tmp_path_factory, case, keep, extra):
    """Command-line options with odd values: exit 0 with the outputs, or exit 2 and nothing; never a traceback."""
    command, option, value = case
    folder = tmp_path_factory.mktemp("opt")
    path = scenario_file(folder, {"name": "opt", "duration": 0.3, "dt": 0.05, "state": {"d": 1.5, "alpha": 0.2},
                                  "observers": [{"name": "O", "sensor": "two-spheres",
                                                 "initial_estimates": [[2.0, 0.0]]}]})
    out = folder / "out"
    args = [command, str(path), "--out", str(out), option, value]
    if command == "observe" and option != "--runs":
        args += extra + (["--keep-runs"] if keep and extra else [])
    result = invoke(args)
    exc = result.exception
    if exc is not None and not isinstance(exc, SystemExit):
        raise AssertionError(f"{args}: {type(exc).__name__}: {exc}") from exc
    assert result.exit_code in (0, 2), (args, result.output[-1000:])
    assert "Traceback" not in result.output
    if result.exit_code == 2:
        assert not out.exists()
        assert result.stderr.strip(), args
    else:
        assert (out / "run.json").is_file()
    assert not [p for p in folder.iterdir() if re.match(r"\.out\.", p.name)]
