"""Scenario validation, tested through the command line.

Every bad file is a shipped paper scenario with one key changed, written under
``tmp_path`` and given to ``electroloc simulate``. Each case checks the exit
status (2), that stderr is exactly one ``electroloc: error:`` line naming the
file and the key path, that no traceback is shown, and that no output folder
(nor a staging folder) was created. The positive tests check that each input
kind reaches the trajectory with the values its definition gives.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc import sensor_names
from electroloc.cli import main


def shipped(name: str = "perpendicular") -> dict:
    """A shipped scenario as a plain dict, to mutate."""
    return yaml.safe_load((SCENARIOS / f"{name}.yaml").read_text(encoding="utf-8"))


def write(tmp_path: Path, data: Any, name: str = "bad.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    return path


def run_simulate(tmp_path: Path, *files: Path):
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["simulate", *map(str, files), "--out", str(out)])
    return result, out


def assert_refused(tmp_path: Path, file: Path, key: str | None, *fragments: str) -> str:
    """Run simulate on ``file``; check the one-line error and that nothing was written."""
    result, out = run_simulate(tmp_path, file)
    assert result.exit_code == 2, (result.exit_code, result.output)
    assert "Traceback" not in result.output
    assert result.exception is None or isinstance(result.exception, SystemExit)
    lines = result.stderr.splitlines()
    assert len(lines) == 1, result.stderr
    line = lines[0]
    assert line.startswith("electroloc: error: "), line
    assert str(file) in line, line
    if key is not None:
        assert f": {key}: " in line, f"key path {key!r} not in {line!r}"
    for fragment in fragments:
        assert fragment in line, f"{fragment!r} not in {line!r}"
    assert result.stdout == ""
    assert not out.exists()
    # No staging folder left beside the output either.
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")]
    return line


def mutated(change: Callable[[dict], None], base: str = "perpendicular") -> dict:
    data = copy.deepcopy(shipped(base))
    change(data)
    return data


def setter(path: str, value: Any) -> Callable[[dict], None]:
    """Set a dotted key path (``observers.0.P0``) to ``value``."""

    def change(data: dict) -> None:
        *parents, last = path.split(".")
        node = data
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        if isinstance(node, list):
            node[int(last)] = value
        else:
            node[last] = value

    return change


def renamer(path: str, new: str) -> Callable[[dict], None]:
    """Rename the key at a dotted path, keeping its value (a typo)."""

    def change(data: dict) -> None:
        *parents, last = path.split(".")
        node = data
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        node[new] = node.pop(last)

    return change


def deleter(path: str) -> Callable[[dict], None]:
    def change(data: dict) -> None:
        *parents, last = path.split(".")
        node = data
        for p in parents:
            node = node[int(p)] if isinstance(node, list) else node[p]
        del node[last]

    return change


# (id, change, key path in the message, fragments the message must contain)
CASES = [
    # misspelt keys: refused with a suggestion
    ("typo-top", renamer("duration", "durationn"), "durationn",
     ["unknown key 'durationn'", "did you mean 'duration'?"]),
    ("typo-state", renamer("state.alpha", "alpah"), "state.alpah", ["did you mean 'alpha'?"]),
    ("typo-pose", renamer("pose.psi", "pis"), "pose.pis", ["did you mean 'psi'?"]),
    ("typo-inputs", renamer("inputs.psi_dot", "psi_dto"), "inputs.psi_dto", ["did you mean 'psi_dot'?"]),
    ("typo-noise", renamer("noise.dI_front", "dI_frnt"), "noise.dI_frnt", ["did you mean 'dI_front'?"]),
    ("typo-detection", renamer("detection.threshold", "treshold"), "detection.treshold", ["did you mean 'threshold'?"]),
    ("typo-convergence", renamer("convergence.tol_d", "told"), "convergence.told", ["did you mean 'tol_d'?"]),
    ("typo-observer", renamer("observers.0.initial_estimates", "intial_estimates"),
     "observers[0].intial_estimates", ["did you mean 'initial_estimates'?"]),
    ("typo-observer-sensor", renamer("observers.1.sensor", "sensr"), "observers[1].sensr", ["did you mean 'sensor'?"]),
    ("typo-reference", renamer("paper_reference.Ofk1.convergence_time", "convergence_tim"),
     "paper_reference.Ofk1.convergence_tim", ["did you mean 'convergence_time'?"]),
    ("unknown-top-no-match", setter("colour", "red"), "colour", ["unknown key 'colour'", "expected one of name,"]),
    ("reference-unknown-observer", setter("paper_reference.Ofk3", {"convergence_time": 1.0}),
     "paper_reference.Ofk3", ["unknown key 'Ofk3'; did you mean 'Ofk"]),
    ("missing-duration", deleter("duration"), "duration", ["missing required key"]),
    ("missing-state", deleter("state"), "state", ["missing required key"]),
    # wrong types
    ("duration-string", setter("duration", "long"), "duration", ["must be a number, got a string 'long'"]),
    ("dt-list", setter("dt", [0.01]), "dt", ["must be a number, got a list"]),
    ("duration-bool", setter("duration", True), "duration", ["must be a number, got a boolean"]),
    ("seed-bool", setter("seed", True), "seed", ["must be an integer, got a boolean"]),
    ("seed-float", setter("seed", 1.5), "seed", ["must be an integer, got a number"]),
    ("seed-negative", setter("seed", -1), "seed", ["must be >= 0"]),
    ("name-number", setter("name", 12), "name", ["must be a string"]),
    ("name-slash", setter("name", "../up"), "name", ["must be a plain name"]),
    ("state-not-mapping", setter("state", [4.0, 0.0]), "state", ["expected a mapping, got a list"]),
    ("conductivity-string", setter("conductivity", "salty"), "conductivity", ["must be a number"]),
    ("pose-x-string", setter("pose.x", "left"), "pose.x", ["must be a number"]),
    ("observers-mapping", setter("observers", {"name": "Ofk1"}), "observers", ["must be a list of observers"]),
    # NaN and infinities
    ("duration-nan", setter("duration", float("nan")), "duration", ["must be finite, got nan"]),
    ("conductivity-inf", setter("conductivity", float("inf")), "conductivity", ["must be finite, got inf"]),
    ("alpha-ninf", setter("state.alpha", float("-inf")), "state.alpha", ["must be finite, got -inf"]),
    ("noise-nan", setter("noise.I", float("nan")), "noise.I", ["must be finite"]),
    ("P0-nan", setter("observers.0.P0", [float("nan"), 1.0]), "observers[0].P0[0]", ["must be finite"]),
    # ranges
    ("conductivity-negative", setter("conductivity", -0.01), "conductivity", ["must be > 0"]),
    ("conductivity-zero", setter("conductivity", 0), "conductivity", ["must be > 0"]),
    ("tension-zero", setter("tension", 0.0), "tension", ["must be > 0"]),
    ("radius-negative", setter("radius", -0.05), "radius", ["must be > 0"]),
    ("dt-zero", setter("dt", 0.0), "dt", ["must be > 0 (s)"]),
    ("duration-negative", setter("duration", -3.4), "duration", ["must be > 0 (s)"]),
    ("spacing-equal-2R", setter("spacing", 0.1), "spacing", ["must exceed 2*radius"]),
    ("spacing-below-2R", setter("spacing", 0.06), "spacing", ["must exceed 2*radius"]),
    ("wall-reflection", setter("wall_reflection", 1.5), "wall_reflection", ["must be in [-1, 1]"]),
    ("dt-equal-duration", setter("dt", 3.4), "dt", ["must be smaller than duration (3.4 s)"]),
    ("dt-above-duration", setter("dt", 5.0), "dt", ["must be smaller than duration"]),
    ("duration-not-multiple", setter("duration", 3.405), "duration", ["must be a whole number of dt steps"]),
    ("noise-negative", setter("noise.dI_rear", -1e-8), "noise.dI_rear", ["must be >= 0 (A)"]),
    ("threshold-zero", setter("detection.threshold", 0.0), "detection.threshold", ["must be > 0"]),
    ("detection-mode", setter("detection.mode", "absolute"), "detection.mode", ["must be one of relative, sigma"]),
    ("tol-negative", setter("convergence.tol_alpha", -0.1), "convergence.tol_alpha", ["must be > 0 (rad)"]),
    ("d-negative", setter("state.d", -1.0), "state.d", ["must be > 0 (m)"]),
    # the starting state must leave both spheres clear of the wall (L/2 + R = 0.55 m at alpha = 0)
    ("state-inside-wall", setter("state.d", 0.5), "state.d", ["at or inside the wall", "d=0.5 m"]),
    ("state-touching-wall", setter("state.d", 0.55), "state.d", ["at or inside the wall"]),
    # plugins
    ("unknown-sensor", setter("observers.0.sensor", "three-spheres"), "observers[0].sensor",
     ["unknown sensor 'three-spheres'", "installed: " + ", ".join(sorted(sensor_names()))]),
    ("unknown-extra-sensor", setter("sensors", ["six-spheres"]), "sensors[0]", ["unknown sensor 'six-spheres'"]),
    ("sensor-number", setter("observers.0.sensor", 2), "observers[0].sensor", ["must be a sensor name"]),
    ("unknown-filter", setter("observers.0.filter", "particle"), "observers[0].filter",
     ["unknown filter 'particle'", "installed: ekf"]),
    ("duplicate-observer", setter("observers.1.name", "Ofk1"), "observers[1].name", ["duplicate observer name 'Ofk1'"]),
    # covariances
    ("P0-wrong-size", setter("observers.0.P0", [1.0, 1.0, 1.0]), "observers[0].P0",
     ["diagonal must have 2 entries, got 3"]),
    ("P0-wrong-rows", setter("observers.0.P0", [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]), "observers[0].P0", ["must be 2x2"]),
    ("P0-non-symmetric", setter("observers.0.P0", [[1.0, 0.5], [0.0, 1.0]]), "observers[0].P0", ["must be symmetric"]),
    ("P0-not-pd", setter("observers.0.P0", [[1.0, 2.0], [2.0, 1.0]]), "observers[0].P0", ["must be positive definite"]),
    ("P0-zero", setter("observers.0.P0", [0.0, 1.0]), "observers[0].P0", ["must be positive definite"]),
    ("Q-negative", setter("observers.1.Q", [-1e-4, 1e-4]), "observers[1].Q", ["must be positive definite"]),
    ("sigma-detection-zero-noise",
     lambda d: (d["detection"].update(mode="sigma", threshold=5.0), d["noise"].update(I=0.0),
                d["observers"][0].update(R=[1e-16]), d["observers"][1].update(R=[1e-16] * 3)),
     "detection.mode", ["needs a non-zero noise", "'I'"]),
    ("Q-singular", setter("observers.0.Q", [0.0, 1e-4]), "observers[0].Q",
     ["must be positive definite", "smallest eigenvalue 0"]),
    ("Q-scalar", setter("observers.0.Q", 1e-4), "observers[0].Q", ["must be a 2x2 matrix"]),
    ("R-wrong-size", setter("observers.1.R", [1e-16]), "observers[1].R", ["diagonal must have 3 entries, got 1"]),
    ("R-not-pd", setter("observers.0.R", [[0.0]]), "observers[0].R", ["must be positive definite"]),
    ("R-string", setter("observers.0.R", [["big"]]), "observers[0].R[0][0]", ["must be a number"]),
    # initial estimates
    ("estimate-inside-wall", setter("observers.0.initial_estimates", [[0.3, 0.0]]),
     "observers[0].initial_estimates[0]", ["outside the domain of 'two-spheres'"]),
    ("estimate-negative-d", setter("observers.1.initial_estimates", [[2.5, 0.0], [-1.0, 0.0]]),
     "observers[1].initial_estimates[1][0]", ["must be > 0 (m)"]),
    ("estimate-wrong-length", setter("observers.0.initial_estimates", [[2.5]]),
     "observers[0].initial_estimates[0]", ["must be a pair [d, alpha]"]),
    ("estimate-not-pair", setter("observers.0.initial_estimates", [2.5, 0.0]),
     "observers[0].initial_estimates[0]", ["must be a pair"]),
    ("estimates-empty", setter("observers.0.initial_estimates", []),
     "observers[0].initial_estimates", ["must be a non-empty list"]),
    ("estimate-nan", setter("observers.0.initial_estimates", [[2.5, float("nan")]]),
     "observers[0].initial_estimates[0][1]", ["must be finite"]),
    # inputs
    ("table-not-increasing",
     setter("inputs.psi_dot", {"kind": "table", "t": [0.0, 1.0, 1.0], "value": [0.0, 0.1, 0.2]}),
     "inputs.psi_dot.t", ["must be strictly increasing"]),
    ("table-lengths", setter("inputs.V", {"kind": "table", "t": [0.0, 1.0], "value": [1.0]}),
     "inputs.V.value", ["must have as many entries as 't' (2), got 1"]),
    ("table-empty", setter("inputs.V", {"kind": "table", "t": [], "value": []}), "inputs.V.t",
     ["must be a non-empty list"]),
    ("sine-negative-frequency", setter("inputs.psi_dot", {"kind": "sine", "amplitude": 0.1, "frequency": -0.2}),
     "inputs.psi_dot.frequency", ["must be >= 0 (Hz), got -0.2"]),
    ("sine-missing-amplitude", setter("inputs.psi_dot", {"kind": "sine", "frequency": 0.2}),
     "inputs.psi_dot.amplitude", ["missing required key"]),
    ("sine-missing-frequency", setter("inputs.psi_dot", {"kind": "sine", "amplitude": 0.1}),
     "inputs.psi_dot.frequency", ["missing required key"]),
    ("sine-negative-start",
     setter("inputs.psi_dot", {"kind": "sine", "amplitude": 0.1, "frequency": 0.2, "start": -1.0}),
     "inputs.psi_dot.start", ["must be >= 0 (s)"]),
    ("sine-typo", setter("inputs.psi_dot", {"kind": "sine", "amplitude": 0.1, "frequncy": 0.2}),
     "inputs.psi_dot.frequncy", ["did you mean 'frequency'?"]),
    ("signal-kind", setter("inputs.V", {"kind": "square", "value": 1.0}), "inputs.V.kind",
     ["must be one of constant, sine, table"]),
    ("V-string", setter("inputs.V", "fast"), "inputs.V", ["must be a number"]),
    ("file-with-V", setter("inputs", {"file": "u.csv", "V": 1.0}), "inputs.V", ["unknown key 'V'"]),
]


@pytest.mark.parametrize("change,key,fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_value_is_refused(tmp_path, change, key, fragments):
    assert_refused(tmp_path, write(tmp_path, mutated(change)), key, *fragments)


def test_observers_from_slalom_and_diagonal_are_checked_too(tmp_path):
    # The diagonal's second estimate sits at -0.1 rad; a mirrored estimate
    # inside the wall must be found at index [1] of observers[1].
    data = mutated(setter("observers.1.initial_estimates", [[2.5, 0.1], [0.4, -0.1]]), "diagonal")
    assert_refused(tmp_path, write(tmp_path, data), "observers[1].initial_estimates[1]", "four-hemispheres")
    data = mutated(renamer("inputs.psi_dot.amplitude", "amplitud"), "slalom")
    assert_refused(tmp_path, write(tmp_path, data), "inputs.psi_dot.amplitud", "did you mean 'amplitude'?")


def test_empty_file(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("# only a comment\n", encoding="utf-8")
    assert_refused(tmp_path, path, None, "the file is empty")


def test_list_at_top_level(tmp_path):
    path = write(tmp_path, [shipped()])
    assert_refused(tmp_path, path, None, "must be a YAML mapping of keys to values, got a list")


def test_scalar_at_top_level(tmp_path):
    path = tmp_path / "scalar.yaml"
    path.write_text("3.4\n", encoding="utf-8")
    assert_refused(tmp_path, path, None, "got a number")


def test_yaml_syntax_error(tmp_path):
    path = tmp_path / "syntax.yaml"
    path.write_text("name: broken\nduration: 3.4\nstate: {d: 4.0, alpha: [0.0}\n", encoding="utf-8")
    line = assert_refused(tmp_path, path, None, "YAML syntax error at line 3")
    assert line.count("\n") == 0


def test_duplicate_key_is_refused(tmp_path):
    text = (SCENARIOS / "perpendicular.yaml").read_text(encoding="utf-8")
    assert "\ndt: 0.01" in text
    path = tmp_path / "twice.yaml"
    path.write_text(text.replace("\ndt: 0.01", "\ndt: 0.01\ndt: 0.02", 1), encoding="utf-8")
    first = text[: text.index("\ndt: 0.01")].count("\n") + 2
    assert_refused(tmp_path, path, "dt", f"duplicate key at line {first + 1} (first given at line {first})")
    nested = tmp_path / "nested.yaml"
    nested.write_text(text.replace("state: {d: 4.0, alpha: 0.0}", "state: {d: 4.0, alpha: 0.0, d: 3.0}"),
                      encoding="utf-8")
    assert_refused(tmp_path, nested, "d", "duplicate key")


@pytest.mark.parametrize("key, line", [("conductivity", "conductivity: 0.01"), ("duration", "duration: 3.4")])
def test_key_without_value_is_refused(tmp_path, key, line):
    text = (SCENARIOS / "perpendicular.yaml").read_text(encoding="utf-8")
    start = text.index("\n" + line) + 1
    end = text.index("\n", start)
    path = tmp_path / "novalue.yaml"
    path.write_text(text[:start] + f"{key}:" + text[end:], encoding="utf-8")
    hint = "remove the key to use the default" if key == "conductivity" else "give a value"
    assert_refused(tmp_path, path, key, "has no value", hint)


def test_missing_file(tmp_path):
    assert_refused(tmp_path, tmp_path / "nowhere.yaml", None, "file not found")


def test_one_bad_file_among_good_ones_writes_nothing(tmp_path):
    good = write(tmp_path, shipped(), "good.yaml")
    bad = write(tmp_path, mutated(setter("dt", -0.01), "diagonal"), "bad.yaml")
    result, out = run_simulate(tmp_path, good, bad)
    assert result.exit_code == 2
    assert result.stderr.strip() == f"electroloc: error: {bad}: dt: must be > 0 (s), got -0.01"
    assert not out.exists()


def test_two_scenarios_with_one_name_are_refused(tmp_path):
    a = write(tmp_path, shipped(), "a.yaml")
    b = write(tmp_path, shipped(), "b.yaml")
    result, out = run_simulate(tmp_path, a, b)
    assert result.exit_code == 2
    assert f"{b}: name: 'perpendicular' is also the name of {a}" in result.stderr
    assert not out.exists()


# ------------------------------------------------------------ input CSV files
def csv_scenario(tmp_path: Path, csv_text: str | None, name: str = "u.csv") -> Path:
    if csv_text is not None:
        (tmp_path / name).write_text(csv_text, encoding="utf-8")
    return write(tmp_path, mutated(setter("inputs", {"file": name})))


def test_input_csv_missing(tmp_path):
    path = csv_scenario(tmp_path, None)
    assert_refused(tmp_path, path, "inputs.file", "input file 'u.csv' not found")


def test_input_csv_wrong_columns(tmp_path):
    path = csv_scenario(tmp_path, "t,speed,psi_dot\n0,1,0\n4,1,0\n")
    assert_refused(tmp_path, path, "inputs.file", "must have columns t, V, psi_dot; got t, speed, psi_dot")


def test_input_csv_missing_column(tmp_path):
    path = csv_scenario(tmp_path, "t,V\n0,1\n4,1\n")
    assert_refused(tmp_path, path, "inputs.file", "must have columns t, V, psi_dot; got t, V")


def test_input_csv_not_covering_duration(tmp_path):
    path = csv_scenario(tmp_path, "t,V,psi_dot\n0,1,0\n1,1,0\n")
    assert_refused(tmp_path, path, "inputs.file", "covers t = 0..1 s but the scenario needs 0..3.4 s")


def test_input_csv_starting_late(tmp_path):
    path = csv_scenario(tmp_path, "t,V,psi_dot\n0.5,1,0\n4,1,0\n")
    assert_refused(tmp_path, path, "inputs.file", "covers t = 0.5..4 s")


def test_input_csv_non_numeric(tmp_path):
    path = csv_scenario(tmp_path, "t,V,psi_dot\n0,1,0\n4,fast,0\n")
    assert_refused(tmp_path, path, "inputs.file", "holds non-numeric values")


def test_input_csv_not_increasing(tmp_path):
    path = csv_scenario(tmp_path, "t,V,psi_dot\n0,1,0\n2,1,0\n2,1,0\n4,1,0\n")
    assert_refused(tmp_path, path, "inputs.file", "column t must be strictly increasing")


def test_input_csv_nan(tmp_path):
    path = csv_scenario(tmp_path, "t,V,psi_dot\n0,1,0\n2,,0\n4,1,0\n")
    assert_refused(tmp_path, path, "inputs.file", "finite numbers")


# ------------------------------------------------------- positive: input kinds
def simulated_inputs(tmp_path: Path, inputs: dict, folder: str = "ok") -> pd.DataFrame:
    """Simulate the perpendicular scenario with ``inputs``; return its trajectory.csv."""
    base = tmp_path / folder
    base.mkdir(exist_ok=True)
    path = write(base, mutated(setter("inputs", inputs)), "scenario.yaml")
    out = tmp_path / f"{folder}-out"
    result = CliRunner().invoke(main, ["simulate", str(path), "--out", str(out)])
    assert result.exit_code == 0, result.output
    return pd.read_csv(out / "perpendicular" / "trajectory.csv")


@pytest.mark.slow
def test_constant_inputs(tmp_path):
    tr = simulated_inputs(tmp_path, {"V": 0.9, "psi_dot": {"kind": "constant", "value": -0.05}})
    assert len(tr) == 341
    np.testing.assert_array_equal(tr["V"], 0.9)
    np.testing.assert_array_equal(tr["psi_dot"], -0.05)


@pytest.mark.slow
def test_default_inputs_are_1_m_per_s_straight(tmp_path):
    tr = simulated_inputs(tmp_path, {})
    np.testing.assert_array_equal(tr["V"], 1.0)
    np.testing.assert_array_equal(tr["psi_dot"], 0.0)


@pytest.mark.slow
def test_sine_input_with_start(tmp_path):
    sine = {"kind": "sine", "offset": 0.02, "amplitude": 0.3, "frequency": 0.5, "phase": 0.2, "start": 1.0}
    tr = simulated_inputs(tmp_path, {"V": 1.0, "psi_dot": sine})
    t = tr["t"].to_numpy()
    # Before start: the offset alone. From start on: offset + A sin(2 pi f (t - start) + phase).
    expected = [0.02 if tk < 1.0 else 0.02 + 0.3 * math.sin(2 * math.pi * 0.5 * (tk - 1.0) + 0.2) for tk in t]
    np.testing.assert_allclose(tr["psi_dot"], expected, rtol=1e-10, atol=1e-12)
    assert tr["psi_dot"].iloc[100] == pytest.approx(0.02 + 0.3 * math.sin(0.2))  # t = 1.0 s exactly
    assert tr["psi_dot"].iloc[99] == pytest.approx(0.02)


@pytest.mark.slow
def test_table_input_is_piecewise_linear_and_held(tmp_path):
    table = {"kind": "table", "t": [0.5, 1.5, 2.0], "value": [1.0, 0.5, 0.8]}
    tr = simulated_inputs(tmp_path, {"V": table, "psi_dot": 0.0})
    t = tr["t"].to_numpy()
    expected = np.where(t <= 0.5, 1.0,
                        np.where(t <= 1.5, 1.0 - 0.5 * (t - 0.5), np.where(t <= 2.0, 0.5 + 0.6 * (t - 1.5), 0.8)))
    np.testing.assert_allclose(tr["V"], expected, rtol=1e-12, atol=1e-12)
    assert tr.loc[tr["t"] == 1.0, "V"].item() == pytest.approx(0.75)


@pytest.mark.slow
def test_csv_input_relative_to_scenario(tmp_path):
    # Linear in t, so interpolation between the rows is exact: V = 1 - 0.1 t, psi_dot = 0.05 t.
    base = tmp_path / "ok"
    base.mkdir()
    rows = "\n".join(f"{t:g},{1 - 0.1 * t:g},{0.05 * t:g}" for t in np.arange(0.0, 4.01, 0.5))
    (base / "inputs.csv").write_text("t,V,psi_dot\n" + rows + "\n", encoding="utf-8")
    tr = simulated_inputs(tmp_path, {"file": "inputs.csv"})
    t = tr["t"].to_numpy()
    np.testing.assert_allclose(tr["V"], 1 - 0.1 * t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr["psi_dot"], 0.05 * t, rtol=0, atol=1e-12)
    # alpha integrates psi_dot: alpha = 0.025 t^2 (RK4 is exact for a linear input).
    np.testing.assert_allclose(tr["alpha"], 0.025 * t**2, rtol=0, atol=1e-9)


def test_load_scenario_defaults(tmp_path):
    """Keys left out take the documented defaults (docs/scenarios.md)."""
    from electroloc.scenario import load_scenario

    data = shipped()
    for key in ("seed", "conductivity", "tension", "radius", "spacing", "wall_reflection", "pose", "inputs",
                "noise", "detection", "convergence", "paper_reference", "description"):
        del data[key]
    for obs in data["observers"]:
        del obs["P0"], obs["Q"]
    sc = load_scenario(write(tmp_path, data, "minimal.yaml"))
    assert sc.seed == 0
    assert dict(sc.params) == {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0,
                               "wall_reflection": 1.0}
    assert sc.pose0 == (0.0, 0.0, 0.0)
    assert sc.noise == {"I": 1e-8, "dI_front": 1e-8, "dI_rear": 1e-8}
    assert (sc.detection.mode, sc.detection.threshold) == ("relative", 8e-4)
    assert (sc.convergence.tol_d, sc.convergence.tol_alpha) == (0.05, 0.05)
    assert sc.observers[0].filter == "ekf"
    np.testing.assert_array_equal(sc.observers[0].matrix("P0"), np.eye(2))
    np.testing.assert_array_equal(sc.observers[0].matrix("Q"), 1e-4 * np.eye(2))
    np.testing.assert_allclose(sc.observers[1].matrix("R"), 1e-16 * np.eye(3), rtol=1e-12)
    assert sc.n_steps == 340 and sc.sensors == ("two-spheres", "four-hemispheres")
    # sigma mode has its own default threshold
    data["detection"] = {"mode": "sigma"}
    sc = load_scenario(write(tmp_path, data, "sigma.yaml"))
    assert (sc.detection.mode, sc.detection.threshold) == ("sigma", 5.0)


def test_documented_example_is_valid(tmp_path):
    """The complete example in docs/scenarios.md loads and means what its comments say."""
    from electroloc.scenario import load_scenario

    text = (SCENARIOS.parent / "docs" / "scenarios.md").read_text(encoding="utf-8")
    blocks = text.split("```yaml\n")
    assert len(blocks) == 2, "docs/scenarios.md should hold one complete yaml example"
    path = tmp_path / "example.yaml"
    path.write_text(blocks[1].split("```")[0], encoding="utf-8")
    sc = load_scenario(path)
    assert (sc.name, sc.n_steps, sc.seed) == ("diagonal-example", 1400, 3)
    assert sc.alpha0 == pytest.approx(math.radians(80))
    assert sc.sensors == ("two-spheres", "four-hemispheres")
    assert [o.initial_estimates for o in sc.observers] == [((2.5, 0.1), (2.5, -0.1))] * 2
    np.testing.assert_allclose(sc.observers[1].matrix("R"), 1e-16 * np.eye(3), rtol=1e-12)
    V, w = sc.inputs(np.array([3.0, 5.25]))
    np.testing.assert_allclose(V, 1.0)
    np.testing.assert_allclose(w, [0.0, 0.05 * math.sin(2 * math.pi * 0.2 * 1.25)], atol=1e-15)
