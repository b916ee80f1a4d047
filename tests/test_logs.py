"""Logs of recorded runs: the format, what is handled, what is refused (one line with file, line and column)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

import electroloc
from electroloc import ScenarioError
from electroloc.cli import main
from electroloc.logs import Log, check_scale, log_header, read_log, write_log

FREE = 2 * math.pi * 0.01 * 0.05 * 1.0 * (1 + 0.05)  # eq. (6) far from the wall, A
CONFIG = """
name: cfg
noise: {I: 1.0e-8}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[2.5, 0.1]]
"""


def write(path: Path, text: str) -> Path:
    path.write_text(text.lstrip("\n"))
    return path


def good_rows(n: int = 4, t0: float = 0.0) -> str:
    return "".join(f"{t0 + 0.01 * k:g},1,0,{FREE:.6g}\n" for k in range(n))


# ------------------------------------------------------------------ the format
def test_a_simulated_log_reads_back_as_written(tmp_path):
    scenario = electroloc.load_scenario(Path(__file__).parent.parent / "scenarios" / "slalom.yaml")
    sim = electroloc.simulate(scenario)
    log = sim.log("four-hemispheres")
    path = write_log(log, tmp_path / "log")
    assert path.name == "log.csv"
    first = path.read_text().splitlines()[0]
    assert first == log_header(log)
    assert "sensor=four-hemispheres" in first and "truth_model=four-hemispheres" in first
    back = read_log(path, "four-hemispheres", ("I", "dI_front", "dI_rear"))
    assert back.channels == log.channels and back.has_truth and back.path == str(path)
    assert back.meta["truth_model"] == "four-hemispheres"
    assert back.meta["distribution"] == "electroloc-four-hemispheres"
    # 12 significant digits: far below the noise (1e-8 A on 3e-3 A).
    np.testing.assert_allclose(back.y, log.y, rtol=1e-11, atol=1e-20)
    np.testing.assert_allclose(back.t, log.t, rtol=0, atol=1e-12)
    np.testing.assert_allclose(back.free_values, log.free_values, rtol=1e-15)
    assert list(back.to_frame().columns) == ["t", "V", "psi_dot", "I", "dI_front", "dI_rear", "d", "alpha"]


def test_a_parquet_log_reads_back_as_written(tmp_path):
    pytest.importorskip("pyarrow")
    sim = electroloc.simulate(
        electroloc.load_scenario(Path(__file__).parent.parent / "scenarios" / "perpendicular.yaml"))
    log = sim.log("two-spheres")
    path = write_log(log, tmp_path / "log", "parquet")
    back = read_log(path, "two-spheres", ("I",))
    np.testing.assert_array_equal(back.y, log.y)
    assert back.meta["truth_model"] == "two-spheres" and back.free_values is not None


def test_irregular_sampling_gaps_and_missing_measurements_are_handled(tmp_path):
    rows = "t,V,psi_dot,I\n0,1,0,0.0033\n0.01,1,0,nan\n0.025,1,0,\n0.03,1,0,0.0033\n0.5,1,0,0.0033\n0.51,1,0,0.0033\n"
    log = read_log(write(tmp_path / "irregular.csv", rows), "two-spheres", ("I",))
    np.testing.assert_allclose(log.dts, [0.01, 0.015, 0.005, 0.47, 0.01])
    assert np.isnan(log.y[1:3, 0]).all() and np.isfinite(log.y[[0, 3, 4, 5], 0]).all()
    assert log.gaps() == [(3, pytest.approx(0.47))]
    assert not log.has_truth


def test_a_log_without_any_measurement_is_refused(tmp_path):
    path = write(tmp_path / "empty.csv", "t,V,psi_dot,I\n0,1,0,\n0.01,1,0,nan\n")
    with pytest.raises(ScenarioError, match="empty.csv: has no measurement"):
        read_log(path, "two-spheres", ("I",))


BAD = {
    # name: (content, expected message, after the file name)
    "repeated-time": ("t,V,psi_dot,I\n" + good_rows(2) + "0.01,1,0,0.0033\n",
                      r"line 4, column t: repeats the time before it \(t = 0.01 s after 0.01 s\)"),
    "decreasing-time": ("t,V,psi_dot,I\n0,1,0,0.0033\n0.02,1,0,0.0033\n0.01,1,0,0.0033\n",
                        r"line 4, column t: goes back in time \(t = 0.01 s after 0.02 s\)"),
    "missing-channel": ("t,V,psi_dot\n0,1,0\n0.01,1,0\n", "column I: missing"),
    "misspelt-channel": ("t,V,psi_dot,i\n0,1,0,0.0033\n0.01,1,0,0.0033\n",
                         "column I: missing; did you mean 'i'\\? map it with log: {columns: {I: \"i\"}}"),
    "other-column": ("t,V,psi_dot,I,temperature\n0,1,0,0.0033,20\n0.01,1,0,0.0033,20\n",
                     "column temperature: is not a column of a 'two-spheres' log"),
    "d-without-alpha": ("t,V,psi_dot,I,d\n0,1,0,0.0033,2\n0.01,1,0,0.0033,2\n",
                        "column alpha: missing: the truth columns d and alpha go together"),
    "empty-speed": ("t,V,psi_dot,I\n0,1,0,0.0033\n0.01,,0,0.0033\n", "line 3, column V: is empty or NaN"),
    "text-in-a-channel": ("t,V,psi_dot,I\n0,1,0,0.0033\n0.01,1,0,abc\n", "line 3, column I: is not a number"),
    "infinite-channel": ("t,V,psi_dot,I\n0,1,0,0.0033\n0.01,1,0,inf\n", "line 3, column I: must be finite"),
    "milliamperes": ("t,V,psi_dot,I\n0,1,0,3.3\n0.01,1,0,3.3\n0.02,1,0,3.3\n",
                     r"column I: its typical value \(3.3\) is 1e\+03 times the model's free value.*mA instead of A"),
    "speed-in-cm/s": ("t,V,psi_dot,I\n0,100.5,0,0.0033\n0.01,100.5,0,0.0033\n",
                      r"line 2, column V: 100.5 m/s is implausible \(a log's \|V\| is at most 10 m/s\): is it in "
                      "cm/s or mm/s"),
    "one-row": ("t,V,psi_dot,I\n0,1,0,0.0033\n", "needs at least two rows"),
    "other-format": ("# electroloc log v9 sensor=two-spheres\nt,V,psi_dot,I\n" + good_rows(2),
                     r"header: log format v9 is not the one this electroloc reads \(v1\)"),
    "header-line-counts": ("# electroloc log v1 sensor=two-spheres\nt,V,psi_dot,I\n0,1,0,0.0033\n0.01,1,x,0.0033\n",
                           "line 4, column psi_dot: is not a number"),
    # A blank line is skipped, but the lines after it keep their numbers in the file.
    "after-a-blank-line": ("t,V,psi_dot,I\n0,1,0,0.0033\n\n0.01,1,0,0.0033\n0.01,1,0,0.0033\n",
                           "line 5, column t: repeats the time before it"),
    "a-row-too-long": ("t,V,psi_dot,I\n0,1,0,0.0033\n0.01,1,0,0.0033,7\n0.02,1,0,0.0033\n",
                       "line 3: has 5 fields; the header has 4"),
    # pandas took the leading fields of a longer first row as an index, silently: every column shifted.
    "a-comma-at-each-line-end": ("t,V,psi_dot,I\n" + good_rows(3).replace("\n", ",\n"),
                                 "line 2: has 5 fields; the header has 4; remove the comma at the end of each line"),
    "a-first-row-too-long": ("t,V,psi_dot,I\n0,1,0,0.0033,7\n0.01,1,0,0.0033,7\n",
                             "line 2: has 5 fields; the header has 4; every row must"),
    "a-quoted-first-row-too-long": ('t,V,psi_dot,I\n0,1,0,"0.0033",\n0.01,1,0,"0.0033",\n',
                                    "line 2: has 5 fields; the header has 4; remove the comma"),
    "after-comments-and-units": ("# electroloc log v1 sensor=two-spheres\nt,V,psi_dot,I\n\n0,1,0,0.0033,\n",
                                 "line 4: has 5 fields; the header has 4; remove the comma"),
}


@pytest.mark.parametrize("name", list(BAD))
def test_every_problem_in_a_log_is_one_line_with_the_file_line_and_column(tmp_path, name):
    content, message = BAD[name]
    path = write(tmp_path / "bad.csv", content)
    with pytest.raises(ScenarioError, match=f"^{str(path)}: {message}") as info:
        read_log(path, "two-spheres", ("I",), FREE, "I")
    assert "\n" not in str(info.value)


def test_a_first_row_of_a_million_fields_is_refused_at_once(tmp_path):
    import time

    path = write(tmp_path / "wide.csv", "t,V,psi_dot,I\n" + ",".join(["0"] * 1_000_000) + "\n" + good_rows(2))
    began = time.monotonic()
    with pytest.raises(ScenarioError, match="line 2: has 1000000 fields; the header has 4"):
        read_log(path, "two-spheres", ("I",), FREE, "I")
    assert time.monotonic() - began < 5  # pandas made it an index of a million levels: an hour


@pytest.mark.parametrize("name", ["repeated-time", "milliamperes", "a-row-too-long", "missing-channel",
                                  "a-comma-at-each-line-end"])
def test_estimate_refuses_a_bad_log_with_exit_2_and_writes_nothing(tmp_path, name):
    content, message = BAD[name]
    log = write(tmp_path / "bad.csv", content)
    config = write(tmp_path / "cfg.yaml", CONFIG)
    out = tmp_path / "out"
    result = CliRunner().invoke(main, ["estimate", str(log), "--config", str(config), "--out", str(out)])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"electroloc: error: {log}: ")
    assert "Traceback" not in result.output
    assert not out.exists()


def test_the_unit_check_names_the_factor_for_microamperes_and_stays_quiet_near_the_model(tmp_path):
    t = np.arange(5) * 0.01
    near = Log("two-spheres", ("I",), t, np.ones(5), np.zeros(5), np.full((5, 1), 1.05 * FREE), path="x.csv")
    check_scale(near, "I", FREE)  # 5 % off is a calibration matter, not a unit error
    micro = Log("two-spheres", ("I",), t, np.ones(5), np.zeros(5), np.full((5, 1), 1e6 * FREE), path="x.csv")
    with pytest.raises(ScenarioError, match="uA instead of A"):
        check_scale(micro, "I", FREE)
    odd = Log("two-spheres", ("I",), t, np.ones(5), np.zeros(5), np.full((5, 1), 50 * FREE), path="x.csv")
    with pytest.raises(ScenarioError, match="50 times.*check the unit"):
        check_scale(odd, "I", FREE)


def test_a_parquet_log_takes_nulls_as_missing_and_names_rows(tmp_path):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    path = tmp_path / "nulls.parquet"
    pq.write_table(pa.table({"t": [0.0, 0.01, 0.02], "V": [1.0, 1.0, 1.0], "psi_dot": [0.0, 0.0, 0.0],
                             "I": [FREE, None, FREE]}), path)
    log = read_log(path, "two-spheres", ("I",))
    assert np.isnan(log.y[1, 0]) and np.isfinite(log.y[[0, 2], 0]).all()
    pq.write_table(pa.table({"t": [0.0, 0.01, 0.02], "V": [1.0, None, 1.0], "psi_dot": [0.0, 0.0, 0.0],
                             "I": [FREE, FREE, FREE]}), path)
    with pytest.raises(ScenarioError, match=r"nulls.parquet: row 2, column V: is empty or NaN"):
        read_log(path, "two-spheres", ("I",))


def test_numbers_are_read_correctly_rounded():
    """Every digit counts: pandas.to_numeric before 2.1 dropped digits past the 16th (1e-14 relative)."""
    from electroloc.logs import parse_floats

    cells = np.array(["0.003298344029123795", "1e-3", " nan", "inf", "x", "1_000", "-0.0", "\u0661\u0662"],
                     dtype=object)
    got = parse_floats(cells)
    assert got[0] == 0.003298344029123795 and got[1] == 1e-3
    assert np.isnan(got[2]) and np.isinf(got[3]) and np.isnan(got[4]) and np.isnan(got[5]) and got[6] == 0.0
    assert np.isnan(got[7])  # Arabic-Indic digits: float() reads them, a log must not hold them
    many = np.array([repr(float(v)) for v in np.random.default_rng(1).lognormal(-6, 3, 10_000)], dtype=object)
    np.testing.assert_array_equal(parse_floats(many), [float(c) for c in many])


@pytest.mark.parametrize("stamps", [
    ["0001-01-01T00:00:00+01:00", "0001-01-01T00:00:00.010+01:00", "0001-01-01T00:00:00.020+01:00"],
    ["9999-12-31T23:59:59.970-01:00", "9999-12-31T23:59:59.980-01:00", "9999-12-31T23:59:59.990-01:00"],
    # one clock change in the middle: the offsets, not the wall-clock times, say how far apart they are
    ["2024-03-31T01:59:59.990+01:00", "2024-03-31T03:00:00.000+02:00", "2024-03-31T03:00:00.010+02:00"],
])
def test_iso_timestamps_at_the_ends_of_the_calendar_read_as_seconds(tmp_path, stamps):
    config = electroloc.load_config(write(tmp_path / "cfg.yaml", CONFIG + "log: {units: {t: iso8601}}\n"))
    path = write(tmp_path / "iso.csv", "t,V,psi_dot,I\n" + "".join(f"{s},1,0,{FREE:.6g}\n" for s in stamps))
    log = read_log(path, config=config)  # converting to UTC overflowed at year 1 and 9999: a traceback
    np.testing.assert_allclose(log.t, [0.0, 0.01, 0.02], rtol=0, atol=1e-12)
