"""Logs as labs record them: a configuration's log: block, plausibility checks, and the same path from the API.

The lab files here are the aquarium bench's logs (examples/aquarium) written
as an acquisition program would: time in ms, speed in mm/s, yaw rate in
deg/s, current in mA, the truth in cm and deg, its own column names, a
units row, ``;`` between cells, ``NA`` for a dropped sample and comment
lines. Read with only a ``log:`` block, they give the estimates and the
calibration of the SI logs they were made from; without it each classic
mistake is refused in one line that names the file, the line and the
column and says which line of the ``log:`` block fixes it.
"""

from __future__ import annotations

import json
import math
import re
import shutil
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from electroloc import ScenarioError
from electroloc.cli import main
from electroloc.logs import log_size, read_log
from electroloc.plausibility import PLAUSIBILITY, check_log

AQUARIUM = Path(__file__).resolve().parent.parent / "examples" / "aquarium"
#: Lab name, unit, factor from SI to the lab's unit, for each of electroloc's columns.
LAB = {"t": ("Time (ms)", "ms", 1e3), "V": ("Speed (mm/s)", "mm/s", 1e3),
       "psi_dot": ("Yaw rate (deg/s)", "deg/s", 180 / math.pi), "I": ("Current (mA)", "mA", 1e3),
       "d": ("Distance (cm)", "cm", 1e2), "alpha": ("Angle (deg)", "deg", 180 / math.pi)}
DROPPED = (100, 101, 300)  # samples whose current the acquisition lost
LOG_BLOCK = """
log:
  columns: {t: "Time (ms)", V: "Speed (mm/s)", psi_dot: "Yaw rate (deg/s)", I: "Current (mA)",
            d: "Distance (cm)", alpha: "Angle (deg)"}
  units: {t: ms, V: mm/s, psi_dot: deg/s, I: mA, d: cm, alpha: deg}
  units_row: true
  comment: "#"
  delimiter: ";"
  missing: [NA]
"""


def si_frame(name: str) -> pd.DataFrame:
    frame = pd.read_csv(AQUARIUM / name, comment="#", dtype=np.float64)
    frame.loc[list(DROPPED), "I"] = np.nan
    return frame


def write_si(frame: pd.DataFrame, path: Path) -> Path:
    """The log in electroloc's own format (the reference), with the same dropped samples."""
    frame.to_csv(path, index=False, float_format="%.17g", na_rep="")
    return path


def write_lab(frame: pd.DataFrame, path: Path, *, delimiter: str = ";", names: bool = True, units: bool = True,
              units_row: bool = True, comments: bool = True, times: list[str] | None = None,
              only: tuple[str, ...] = (), missing: str = "NA") -> Path:
    """``frame`` as a lab writes it: every column (or those in ``only``) in the lab's unit and name."""
    lines = ["# bench 3, acquisition v2.1", "# operator: J. Doe"] if comments else []
    cols = list(frame.columns)

    def lab(c: str, what: int) -> str:
        return LAB[c][what] if (not only or c in only) else c

    lines.append(delimiter.join(lab(c, 0) if names else c for c in cols))
    if units_row:
        lines.append(delimiter.join(lab(c, 1) if units and not (c == "t" and times) else "" for c in cols))
    for i, row in enumerate(frame.itertuples(index=False)):
        cells = []
        for c, v in zip(cols, row):
            if c == "t" and times is not None:
                cells.append(times[i])
            elif math.isnan(v):
                cells.append(missing)
            else:
                factor = LAB[c][2] if units and (not only or c in only) else 1.0
                cells.append(repr(float(v) * factor))
        lines.append(delimiter.join(cells))
        if comments and i == 200:
            lines.append("# carriage paused the recorder for a note")
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path


def write_config(folder: Path, block: str = LOG_BLOCK, name: str = "cfg.yaml") -> Path:
    """examples/aquarium/config.yaml (with its calibration beside it) and ``block`` added."""
    shutil.copy(AQUARIUM / "calibration.yaml", folder / "calibration.yaml")
    path = folder / name
    path.write_text((AQUARIUM / "config.yaml").read_text(encoding="utf-8") + block, encoding="utf-8")
    return path


def run(*args: str):
    return CliRunner().invoke(main, list(args))


def refused(result, out: Path) -> str:
    """The one line of a refusal: exit 2, no traceback, nothing written."""
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("electroloc: error: "), result.output
    assert "Traceback" not in result.output
    assert not out.exists()
    return lines[0][len("electroloc: error: "):]


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench")
    frame = si_frame("bench-log.csv")
    return folder, frame, write_si(frame, folder / "si.csv"), write_lab(frame, folder / "lab.csv")


@pytest.fixture(scope="module")
def si_results(bench, tmp_path_factory):
    """``estimate`` on the SI log with the aquarium's configuration as it is: the reference."""
    folder = tmp_path_factory.mktemp("si")
    out = folder / "out"
    result = run("estimate", str(bench[2]), "--config", str(write_config(folder, "", "plain.yaml")), "--out", str(out))
    assert result.exit_code == 0, result.output
    return out


def same_estimates(out: Path, reference: Path) -> None:
    si_est, lab_est = pd.read_csv(reference / "estimates.csv"), pd.read_csv(out / "estimates.csv")
    assert list(si_est.columns) == list(lab_est.columns) and len(si_est) == len(lab_est) == 4 * 501
    pd.testing.assert_frame_equal(lab_est[["observer", "init", "active", "diverged"]],
                                  si_est[["observer", "init", "active", "diverged"]])
    # A unit conversion costs an ulp or two per cell (20 ms * 1e-3 is not 0.02 exactly): far below the noise.
    for c in ("t", "d", "alpha", "d_hat", "alpha_hat", "P_dd", "P_da", "P_aa"):
        np.testing.assert_allclose(lab_est[c], si_est[c], rtol=1e-8, atol=1e-12, err_msg=c)
    pd.testing.assert_frame_equal(pd.read_csv(out / "table2.csv"), pd.read_csv(reference / "table2.csv"), rtol=1e-8)


# ----------------------------------------------------------- the lab's file, with only a log: block
@pytest.mark.slow
def test_a_lab_log_gives_the_estimates_of_the_si_log_through_the_cli(bench, si_results, tmp_path):
    _, _, _, lab = bench
    out = tmp_path / "lab"
    result = run("estimate", str(lab), "--config", str(write_config(tmp_path)), "--out", str(out))
    assert result.exit_code == 0, result.output
    assert "501 samples over 10 s (median step 0.02 s), 0 gap(s), 3 sample(s) without a measurement" in result.output
    same_estimates(out, si_results)


@pytest.mark.slow
def test_a_lab_log_gives_the_calibration_of_the_si_log_and_calibrate_infers_the_sensor(tmp_path):
    frame = si_frame("calibration-log.csv")
    si, lab = write_si(frame, tmp_path / "si.csv"), write_lab(frame, tmp_path / "lab.csv")
    plain, with_block = write_config(tmp_path, "", "plain.yaml"), write_config(tmp_path)
    a, b = tmp_path / "cal-si", tmp_path / "cal-lab"
    assert run("calibrate", str(si), "--config", str(plain), "--sensor", "two-spheres", "--out", str(a)).exit_code == 0
    result = run("calibrate", str(lab), "--config", str(with_block), "--out", str(b))  # no --sensor: its observers'
    assert result.exit_code == 0, result.output
    assert f"calibrating two-spheres, the sensor of {with_block}'s observers" in result.output
    si_cal, lab_cal = pd.read_csv(a / "calibration.csv"), pd.read_csv(b / "calibration.csv")
    assert list(lab_cal["quantity"]) == list(si_cal["quantity"]) and "gain" in set(si_cal["quantity"])
    np.testing.assert_allclose(lab_cal["value"], si_cal["value"], rtol=1e-6)
    # The far-field segment is where the wall's signal is under a threshold: a truth d rounded by an ulp in its
    # conversion from cm may move one sample in or out of it, and the segment's standard error by 1 / (2 n).
    np.testing.assert_allclose(lab_cal["standard_error"], si_cal["standard_error"], rtol=1e-3)


def test_the_api_reads_a_lab_log_through_the_same_path(bench, tmp_path):
    _, frame, si, lab = bench
    cfg = electroloc.load_config(write_config(tmp_path))
    log = electroloc.read_log(lab, config=cfg)  # the sensor is the configuration's one
    ref = read_log(si, "two-spheres", ("I",))
    assert log.sensor == "two-spheres" and log.channels == ("I",) and log.has_truth
    np.testing.assert_allclose(log.t, ref.t, rtol=1e-15, atol=1e-15)
    for name in ("V", "psi_dot", "y", "d", "alpha"):
        np.testing.assert_allclose(getattr(log, name), getattr(ref, name), rtol=1e-14, atol=0, err_msg=name)
    assert np.isnan(log.y[list(DROPPED), 0]).all() and np.isfinite(np.delete(log.y[:, 0], DROPPED)).all()
    # Sized through the same delimiter: lines times columns, not one column per line.
    assert log_size(lab, cfg.log_format).cells == len(lab.read_text().splitlines()) * 6


@pytest.mark.slow
def test_iso_timestamps_are_read_as_seconds_from_the_first_sample(bench, si_results, tmp_path):
    _, frame, si, _ = bench
    start = pd.Timestamp("2026-05-01T09:59:59.5")
    stamps = [(start + pd.Timedelta(microseconds=round(t * 1e6))).isoformat(timespec="microseconds") + "+02:00"
              for t in frame["t"]]
    path = write_lab(frame, tmp_path / "iso.csv", times=stamps)
    cfg = electroloc.load_config(write_config(tmp_path, LOG_BLOCK.replace("t: ms", "t: iso8601")))
    log = electroloc.read_log(path, config=cfg)
    np.testing.assert_allclose(log.t, frame["t"], rtol=0, atol=1e-9)
    assert log.t[0] == 0.0
    out = tmp_path / "iso-out"
    result = run("estimate", str(path), "--config", str(cfg.path), "--out", str(out))
    assert result.exit_code == 0, result.output
    same_estimates(out, si_results)
    # Declared as ms instead: the timestamp is named, with the fix.
    cfg_ms = electroloc.load_config(write_config(tmp_path, LOG_BLOCK, "ms.yaml"))
    with pytest.raises(ScenarioError, match=r"iso.csv: line 5, column t \('Time \(ms\)'\): is an ISO 8601 "):
        electroloc.read_log(path, config=cfg_ms)
    path_no_row = write_lab(frame, tmp_path / "iso2.csv", times=stamps, units_row=False)
    cfg_ms2 = electroloc.load_config(write_config(tmp_path, LOG_BLOCK.replace("units_row: true", "units_row: false"),
                                                  "ms2.yaml"))
    with pytest.raises(ScenarioError, match=r"iso2.csv: line 4, column t \('Time \(ms\)'\): is an ISO 8601 timestamp, "
                                            r"not a number of ms; add \"units: \{t: iso8601\}\" to the log: block "
                                            r"of .*ms2.yaml"):
        electroloc.read_log(path_no_row, config=cfg_ms2)
    mixed = list(stamps)
    mixed[7] = mixed[7][:-6]
    path = write_lab(frame, tmp_path / "mixed.csv", times=mixed)
    with pytest.raises(ScenarioError, match=r"mixed.csv: line 12, column t \('Time \(ms\)'\): mixes timestamps with "
                                            "and without a UTC offset"):
        electroloc.read_log(path, config=cfg)


# ----------------------------------------------------------- without the block: refused, with the fix
def test_the_lab_log_without_its_block_is_refused_with_the_fix(bench, tmp_path):
    _, _, _, lab = bench
    cfg = write_config(tmp_path, "")
    out = tmp_path / "out"
    line = refused(run("estimate", str(lab), "--config", str(cfg), "--out", str(out)), out)
    assert line == (f"{lab}: line 2: the header line starts with '#': the file has more than one comment line; "
                    f"add \"comment: '#'\" to the log: block of {cfg}")
    line = refused(run("calibrate", str(lab), "--config", str(cfg), "--out", str(out)), out)
    assert line.startswith(f"{lab}: line 2: the header line starts with '#'")


def test_following_each_refusal_s_fix_in_turn_reads_the_lab_log(bench, tmp_path):
    """Start from a configuration with no log: block and apply what each refusal says to add, until the lab's
    file is read: every fix is in a message, each message one line with a fix, and the result is the SI log."""

    import yaml

    _, _, si, lab = bench
    block: dict = {}
    cfg = write_config(tmp_path, "")
    fixed = []
    for _ in range(20):
        cfg.write_text((AQUARIUM / "config.yaml").read_text(encoding="utf-8")
                       + (yaml.safe_dump({"log": block}, default_flow_style=False) if block else ""), encoding="utf-8")
        try:
            log = electroloc.read_log(lab, config=electroloc.load_config(cfg))
            break
        except ScenarioError as exc:
            text = str(exc)
            assert "\n" not in text and text.startswith(f"{lab}: ")
            m = (re.search(r'(?:add|set) "([^"]+(?:"[^"]*"[^"]*)*?)" (?:to|in) the log: block of ', text)
                 or re.search(r"map it with log: (\{columns: .*\}) in ", text))
            assert m, f"no fix in: {text}"
            change = yaml.safe_load(m.group(1) if m.group(1).startswith("{") else "{" + m.group(1) + "}")
            change = change.get("log", change) if "columns" not in change or len(change) > 1 else change
            for key, value in change.items():
                if isinstance(value, dict):
                    block.setdefault(key, {}).update(value)
                else:
                    block[key] = value
                fixed.append(key)
    else:
        pytest.fail(f"still refused after 20 fixes: {fixed}")
    assert set(block) == {"comment", "delimiter", "columns", "units_row", "units", "missing"}, fixed
    assert block["units"] == {"t": "ms", "V": "mm/s", "psi_dot": "deg/s", "I": "mA", "d": "cm", "alpha": "deg"}
    assert set(block["columns"]) == {"t", "V", "psi_dot", "I", "d", "alpha"}
    ref = read_log(si, "two-spheres", ("I",))
    for name in ("t", "V", "psi_dot", "y", "d", "alpha"):
        np.testing.assert_allclose(getattr(log, name), getattr(ref, name), rtol=1e-14, atol=1e-15, err_msg=name)


#: Each classic mistake, alone: (columns written in the lab's way, message after "<file>: ").
MISTAKES = {
    "ms-read-as-s": (("t",), r"column t: the median time step is 20 s; a log's is under 1 s \(tens of Hz\): is t in "
                             r"ms\? add \"units: \{t: ms\}\" to the log: block of "),
    "deg/s-read-as-rad/s": (("psi_dot",), r"line \d+, column psi_dot: [\d.]+ rad/s is implausible \(a log's "
                                          r"\|psi_dot\| is at most 2 pi rad/s \(one turn a second\)\): is it in "
                                          r"deg/s\? add \"units: \{psi_dot: deg/s\}\" to the log: block of "),
    "mA-read-as-A": (("I",), r"column I: its typical value \(3.\d+\) is 1(\.\d+)?e\+03 times the model's free value "
                             r"\(0.003\d* A\): is the column in mA instead of A\? add \"units: \{I: mA\}\" to the log: "
                             "block of "),
    "mm/s-read-as-m/s": (("V",), r"line 2, column V: 510.4 m/s is implausible \(a log's \|V\| is at most 10 m/s\): is "
                                 r"it in mm/s or cm/s\? add \"units: \{V: mm/s\}\""),
    "deg-read-as-rad": (("alpha",), r"line 2, column alpha: 35 rad is implausible .*is it in deg\? add "
                                    r"\"units: \{alpha: deg\}\""),
}


def mistake_log(frame: pd.DataFrame, folder: Path, name: str) -> Path:
    """A log in electroloc's format but for one column in a lab's unit."""
    return write_lab(frame, folder / "mistake.csv", delimiter=",", names=False, units_row=False, comments=False,
                     only=MISTAKES[name][0], missing="")


@pytest.mark.parametrize("name", list(MISTAKES))
def test_each_classic_mistake_is_refused_by_the_cli_naming_the_fix(bench, tmp_path, name):
    _, frame, _, _ = bench
    log = mistake_log(frame, tmp_path, name)
    cfg = write_config(tmp_path, "")
    out = tmp_path / "out"
    line = refused(run("estimate", str(log), "--config", str(cfg), "--out", str(out)), out)
    assert re.match(f"{log}: {MISTAKES[name][1]}", line), line
    if name in ("ms-read-as-s", "mA-read-as-A", "deg/s-read-as-rad/s"):
        assert line.endswith(f"to the log: block of {cfg}")
    line = refused(run("calibrate", str(log), "--config", str(cfg), "--out", str(out)), out)
    assert re.match(f"{log}: {MISTAKES[name][1]}", line), line


@pytest.mark.parametrize("name", list(MISTAKES))
def test_each_classic_mistake_is_refused_by_the_api_whichever_way_the_log_is_read(bench, tmp_path, name):
    _, frame, _, _ = bench
    log_path = mistake_log(frame, tmp_path, name)
    cfg = electroloc.load_config(write_config(tmp_path, ""))
    with pytest.raises(ScenarioError, match=f"^{log_path}: {MISTAKES[name][1]}"):
        electroloc.read_log(log_path, config=cfg)
    # Read without the configuration, the log is refused by estimate and calibrate all the same (the issue:
    # mA went through read_log then estimate to a d_hat of 1.8e6 m).
    try:
        log = read_log(log_path, "two-spheres", ("I",))
    except ScenarioError as exc:  # the checks that need no configuration are made here already
        assert name not in ("mA-read-as-A",), exc
        return
    assert name == "mA-read-as-A"
    with pytest.raises(ScenarioError, match=r"column I: .*is the column in mA instead of A\? add \"units: \{I: mA\}\" "
                                            r"to the log: block of"):
        electroloc.estimate(log, cfg)
    with pytest.raises(ScenarioError, match=r"column I: .*mA instead of A\? convert it, or read the log with a "
                                            r"configuration \(read_log\(path, config=...\)\)"):
        read_log(log_path, "two-spheres", ("I",), 3.3e-3, "I")  # the old form, given the free value
    cal_cfg = electroloc.load_config(write_config(tmp_path, ""), sensor="two-spheres")
    with pytest.raises(ScenarioError, match=r"column I: .*mA instead of A"):
        electroloc.calibrate(log, cal_cfg, "two-spheres")


def test_a_renamed_column_gets_did_you_mean_and_the_mapping(bench, tmp_path):
    _, frame, _, _ = bench
    path = tmp_path / "renamed.csv"
    frame.rename(columns={"t": "Time", "psi_dot": "Yaw rate (rad/s)"}).to_csv(path, index=False, na_rep="")
    cfg_path = write_config(tmp_path, "")
    out = tmp_path / "out"
    line = refused(run("estimate", str(path), "--config", str(cfg_path), "--out", str(out)), out)
    assert line == (f"{path}: column t: missing; did you mean 'Time'? map it with log: {{columns: {{t: \"Time\"}}}} "
                    f"in {cfg_path}")
    cfg = electroloc.load_config(cfg_path)
    with pytest.raises(ScenarioError, match="column t: missing; did you mean 'Time'"):
        electroloc.read_log(path, config=cfg)
    mapped = electroloc.load_config(write_config(tmp_path, "log: {columns: {t: Time}}\n", "mapped.yaml"))
    with pytest.raises(ScenarioError, match=r"column psi_dot: missing; did you mean 'Yaw rate \(rad/s\)'\? map it"):
        electroloc.read_log(path, config=mapped)
    both = electroloc.load_config(write_config(
        tmp_path, 'log: {columns: {t: Time, psi_dot: "Yaw rate (rad/s)"}}\n', "both.yaml"))
    assert electroloc.read_log(path, config=both).n_samples == 501
    # A mapped name the header lacks: the block's key, and the header's nearest name.
    typo = electroloc.load_config(write_config(tmp_path, "log: {columns: {t: Tme}}\n", "typo.yaml"))
    with pytest.raises(ScenarioError, match=r"renamed.csv: column t: the log: block of .*typo.yaml maps it to 'Tme', "
                                            r"which is not in the file's header; did you mean 'Time'\?"):
        electroloc.read_log(path, config=typo)


def test_a_units_row_that_disagrees_with_the_block_is_refused(bench, tmp_path):
    _, frame, _, _ = bench
    path = write_lab(frame, tmp_path / "lab.csv")
    cfg = electroloc.load_config(write_config(tmp_path, LOG_BLOCK.replace("psi_dot: deg/s, ", "")))
    message = (r"lab.csv: line 4, column psi_dot \('Yaw rate \(deg/s\)'\): the units row says 'deg/s', but the log: "
               r"block gives rad/s \(the default is\); set \"units: \{psi_dot: deg/s\}\" in the log: block of "
               r".*cfg.yaml$")
    with pytest.raises(ScenarioError, match=message):
        electroloc.read_log(path, config=cfg)
    out = tmp_path / "out"
    line = refused(run("calibrate", str(path), "--config", str(cfg.path), "--out", str(out)), out)
    assert re.search(message, line)


def test_the_distance_covered_per_step_is_checked_against_the_sensor_length(tmp_path):
    t = np.arange(40) * 0.5
    frame = pd.DataFrame({"t": t, "V": np.full(40, 3.0), "psi_dot": np.zeros(40), "I": np.full(40, 3.3e-3)})
    frame.to_csv(tmp_path / "fast.csv", index=False)
    cfg = electroloc.load_config(write_config(tmp_path, ""))
    message = r"fast.csv: column t: the robot moves 1.5 m in a median step \(3 m/s for 0.5 s\), more than the " \
              r"sensor's length \(1 m\): the times or the speed are in the wrong unit; is t in ms\? add "
    with pytest.raises(ScenarioError, match=message):
        electroloc.read_log(tmp_path / "fast.csv", config=cfg)
    out = tmp_path / "out"
    line = refused(run("estimate", str(tmp_path / "fast.csv"), "--config", str(cfg.path), "--out", str(out)), out)
    assert line.startswith(f"{tmp_path / 'fast.csv'}: ") and re.search(message, line), line
    frame["V"] = 1.5  # 0.75 m per step: within the sensor's length
    frame.to_csv(tmp_path / "fast.csv", index=False)
    assert electroloc.read_log(tmp_path / "fast.csv", config=cfg).n_samples == 40


def test_every_threshold_has_its_reason_and_the_checks_use_them():
    assert set(PLAUSIBILITY) == {"max_step", "max_travel", "max_speed", "max_yaw_rate", "max_angle",
                                 "max_current_ratio"}
    for p in PLAUSIBILITY.values():
        assert p.value > 0 and len(p.reason) > 40 and p.rule
    t = np.arange(5) * 0.02
    log = electroloc.Log("two-spheres", ("I",), t, np.ones(5), np.full(5, 6.0), np.full((5, 1), 3.3e-3),
                         path="x.csv")
    check_log(log)  # 6 rad/s: just under one turn a second
    fast = electroloc.Log("two-spheres", ("I",), t, np.ones(5), np.full(5, 6.5), np.full((5, 1), 3.3e-3),
                          path="x.csv")
    with pytest.raises(ScenarioError, match=r"x.csv: row 1, column psi_dot: 6.5 rad/s is implausible"):
        check_log(fast)


# ----------------------------------------------------------- bad log: keys, one line naming file and key
BAD_KEYS = {
    "log: {delimeter: ';'}": r"log.delimeter: unknown key 'delimeter'; did you mean 'delimiter'\?",
    "log: {units: {psi_dt: deg/s}}": r"log.units.psi_dt: unknown key 'psi_dt'; did you mean 'psi_dot'\?",
    "log: {units: {psi_dot: mA}}": r"log.units.psi_dot: 'mA' is a unit of current \(A\); the column psi_dot holds a "
                                   r"yaw rate \(rad/s\), in rad/s, deg/s$",
    "log: {units: {t: m}}": r"log.units.t: 'm' is a unit of length \(m\); the column t holds a time \(s\), in s, ms, "
                            r"min, iso8601$",
    "log: {units: {I: mAmp}}": r"log.units.I: 'mAmp' is not a unit electroloc knows; did you mean 'mA'\?",
    "log: {delimiter: '|'}": r"log.delimiter: must be one of ,, ;, tab, got '\|'",
    "log: {columns: {t: Time, V: Time}}": r"log.columns.V: maps to the file's column 'Time', as log.columns.t does",
    "log: {columns: {t: V}}": r"log.columns.t: maps to 'V', which is electroloc's name of another column",
    "log: {comment: '//'}": r"log.comment: must be one character",
    "log: {units_row: yes please}": r"log.units_row: must be true or false",
    "log: {missing: [0]}": r"log.missing\[0\]: must be a text",
    "log: {missing: ['-1']}": r"log.missing\[0\]: '-1' is a number: a number cannot mean missing",
}


@pytest.mark.parametrize("block", list(BAD_KEYS))
def test_a_bad_log_key_is_one_line_naming_the_file_and_key(tmp_path, block):
    cfg = write_config(tmp_path, block + "\n")
    with pytest.raises(ScenarioError, match=f"^{cfg}: {BAD_KEYS[block]}") as info:
        electroloc.load_config(cfg)
    assert "\n" not in str(info.value)
    log = write_si(si_frame("bench-log.csv"), tmp_path / "si.csv")
    out = tmp_path / "out"
    line = refused(run("estimate", str(log), "--config", str(cfg), "--out", str(out)), out)
    assert line == str(info.value)


def test_a_tab_delimiter_is_written_either_way(bench, tmp_path):
    _, frame, _, _ = bench
    path = write_lab(frame, tmp_path / "tabs.tsv", delimiter="\t")
    for i, spelt in enumerate(("tab", '"\\t"')):
        cfg = electroloc.load_config(write_config(tmp_path, LOG_BLOCK.replace('delimiter: ";"', f"delimiter: {spelt}"),
                                                  f"cfg{i}.yaml"))
        assert cfg.log_format.delimiter == "\t"
        assert electroloc.read_log(path, config=cfg).n_samples == 501


def test_the_configuration_schema_declares_the_log_block():
    schema = json.loads(run("schema", "--config").output)
    log = schema["properties"]["log"]
    assert set(log["properties"]) == {"columns", "units", "units_row", "comment", "delimiter", "missing"}
    assert log["additionalProperties"] is False and log["properties"]["units_row"]["type"] == "boolean"
    assert "duration" not in schema["properties"] and "log" not in electroloc.scenario.json_schema()["properties"]


# ----------------------------------------------------------- a scenario where a configuration is expected
def test_a_scenario_given_as_configuration_is_named_so(bench, tmp_path):
    _, _, si, _ = bench
    out = tmp_path / "out"
    scenario = AQUARIUM / "bench.yaml"
    for command in ("estimate", "calibrate"):
        line = refused(run(command, str(si), "--config", str(scenario), "--out", str(out)), out)
        assert line.startswith(f"{scenario}: is a scenario (it has duration, dt, seed, state), not an observer "
                               "configuration: pass a configuration")
        assert "electroloc observe" in line
    with pytest.raises(ScenarioError, match="is a scenario"):
        electroloc.load_config(scenario)


def test_calibrate_needs_sensor_when_the_configuration_names_several(tmp_path):
    cfg = tmp_path / "two.yaml"
    cfg.write_text("name: two\nobservers:\n"
                   "  - {name: A, sensor: two-spheres, initial_estimates: [[2.0, 0.1]]}\n"
                   "  - {name: B, sensor: four-hemispheres, initial_estimates: [[2.0, 0.1]]}\n")
    log = write_si(si_frame("calibration-log.csv"), tmp_path / "si.csv")
    out = tmp_path / "out"
    line = refused(run("calibrate", str(log), "--config", str(cfg), "--out", str(out)), out)
    assert line == f"--sensor: {cfg}'s observers use two-spheres, four-hemispheres; say which one to calibrate"
    none = tmp_path / "none.yaml"
    none.write_text("name: none\nnoise: {I: 3.3e-7}\n")
    line = refused(run("calibrate", str(log), "--config", str(none), "--out", str(out)), out)
    assert line.startswith(f"--sensor: {none} has no observer to name the sensor; say which one to calibrate")


def test_a_parquet_lab_log_takes_the_block_s_columns_and_units(bench, tmp_path):
    pytest.importorskip("pyarrow")
    _, frame, si, _ = bench
    lab = pd.DataFrame({LAB[c][0]: frame[c] * LAB[c][2] for c in frame.columns})
    lab.to_parquet(tmp_path / "lab.parquet", index=False)
    cfg = electroloc.load_config(write_config(tmp_path))
    log = electroloc.read_log(tmp_path / "lab.parquet", config=cfg)
    ref = read_log(si, "two-spheres", ("I",))
    for name in ("t", "V", "psi_dot", "y", "d", "alpha"):
        np.testing.assert_allclose(getattr(log, name), getattr(ref, name), rtol=1e-14, atol=1e-15, err_msg=name)
    lab.rename(columns={"Time (ms)": "t"}).to_parquet(tmp_path / "plain.parquet", index=False)
    with pytest.raises(ScenarioError, match=r"plain.parquet: column t: the log: block of .*cfg.yaml maps it to "
                                            r"'Time \(ms\)', which is not in the file's header$"):
        electroloc.read_log(tmp_path / "plain.parquet", config=cfg)
    plain_cfg = electroloc.load_config(write_config(tmp_path, "", "plain.yaml"))
    with pytest.raises(ScenarioError, match=r"plain.parquet: column V: missing; did you mean 'Speed \(mm/s\)'\?"):
        electroloc.read_log(tmp_path / "plain.parquet", config=plain_cfg)
