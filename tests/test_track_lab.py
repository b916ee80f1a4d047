"""electroloc track on a lab's own log: the configuration's log: block and the plausibility checks, as estimate.

The lab log is made as tests/test_lab_logs.py makes it (the aquarium bench's log in ms, mm/s, deg/s, mA, cm and deg,
with the lab's column names, a units row, ';' separators, NA cells and comment lines, one in the middle). Piped into
``track`` with a configuration carrying the log: block, it gives estimate's estimates.csv rows; without the block, or
with one column's unit left out, it is refused with estimate's message (issue 20: one reading path).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

import electroloc
from electroloc.cli import main
from electroloc.logs import read_log
from electroloc.logstream import WINDOW_SAMPLES, LogRowReader
from electroloc.plausibility import PlausibilityError
from test_lab_logs import LOG_BLOCK, MISTAKES, mistake_log, si_frame, write_config, write_lab

HEADER = "t,observer,init,d,alpha,d_hat,alpha_hat,P_dd,P_da,P_aa,active,diverged"


def run(*args: str, stdin: bytes = b""):
    return CliRunner().invoke(main, list(args), input=stdin)


def track(cfg: Path, observer: str, data: bytes) -> subprocess.CompletedProcess:
    """``electroloc track`` in a pipe, as an acquisition program would feed it."""
    return subprocess.run([sys.executable, "-m", "electroloc.cli", "track", "--config", str(cfg), "--observer",
                           observer], input=data, capture_output=True, timeout=180)


def by_init_then_time(lines: list[str]) -> list[str]:
    return sorted(lines, key=lambda line: (int(line.split(",")[2]), float(line.split(",")[0])))


def estimate_error(log: Path, cfg: Path, out: Path) -> str:
    """estimate's one-line refusal of ``log``, without the file name it starts with."""
    result = run("estimate", str(log), "--config", str(cfg), "--out", str(out))
    assert result.exit_code == 2, result.output
    line = result.output.strip().splitlines()[-1]
    prefix = f"electroloc: error: {log}: "
    assert line.startswith(prefix), line
    return line[len(prefix):]


def track_error(cfg: Path, data: bytes) -> tuple[str, str]:
    """track's refusal of ``data`` on stdin (exit 2), without ``<stdin>: ``, and what it wrote to stdout."""
    result = run("track", "--config", str(cfg), "--observer", "Ofk1", stdin=data)
    assert result.exit_code == 2, result.output
    assert "Traceback" not in result.output
    line = result.stderr.strip().splitlines()[-1]
    prefix = "electroloc: error: <stdin>: "
    assert line.startswith(prefix), line
    return line[len(prefix):], result.stdout


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """The lab log, its configuration with the log: block, and estimate's estimates.csv lines of it."""
    folder = tmp_path_factory.mktemp("track-lab")
    frame = si_frame("bench-log.csv")
    path = write_lab(frame, folder / "lab.csv")
    cfg = write_config(folder)
    out = folder / "est"
    result = run("estimate", str(path), "--config", str(cfg), "--out", str(out))
    assert result.exit_code == 0, result.output
    return folder, frame, path, cfg, (out / "estimates.csv").read_text().splitlines()


@pytest.mark.slow
@pytest.mark.parametrize("observer", ["Ofk1", "Ofk1-raw"])
def test_a_lab_log_piped_into_track_gives_estimate_s_rows_exactly(lab, observer):
    _, _, path, cfg, expected = lab
    text = path.read_text()
    assert ";" in text and "NA" in text and "Time (ms)" in text and "# carriage paused" in text
    proc = track(cfg, observer, path.read_bytes())
    assert proc.returncode == 0, proc.stderr.decode()
    lines = proc.stdout.decode().splitlines()
    assert lines[0] == expected[0] == HEADER
    mine = [row for row in expected[1:] if row.split(",")[1] == observer]
    assert len(mine) == 2 * 501
    assert by_init_then_time(lines[1:]) == mine  # character for character
    err = proc.stderr.decode()
    assert "501 sample(s), 0 bad row(s) skipped, detection at sample" in err, err


def test_the_reader_gives_read_log_s_values_bit_for_bit(lab):
    """LogRowReader, line by line, converts the cells exactly as read_log(path, config=cfg) does."""
    _, _, path, cfg_path, _ = lab
    cfg = electroloc.load_config(cfg_path)
    log = read_log(path, config=cfg)
    reader = LogRowReader(str(path), "two-spheres", ("I",), cfg.log_format)
    rows = [row for n, raw in enumerate(path.read_bytes().splitlines(keepends=True), 1)
            if (row := reader.take(n, raw)) is not None]
    assert reader.has_truth and len(rows) == log.n_samples == 501
    for name, values in (("t", log.t), ("V", log.V), ("psi_dot", log.psi_dot), ("d", log.d), ("alpha", log.alpha)):
        np.testing.assert_array_equal([getattr(r, name) for r in rows], values, err_msg=name)
    np.testing.assert_array_equal([r.y for r in rows], log.y)
    assert np.isnan(log.y[100, 0]) and rows[0].line == 5  # 2 comments, the header and the units row first


@pytest.mark.slow
def test_iso_timestamps_stream_as_read_log_reads_them(lab, tmp_path):
    _, frame, _, _, _ = lab
    start = pd.Timestamp("2026-05-01T09:59:59.5")
    stamps = [(start + pd.Timedelta(microseconds=round(t * 1e6))).isoformat(timespec="microseconds") + "+02:00"
              for t in frame["t"]]
    path = write_lab(frame.iloc[:60], tmp_path / "iso.csv", times=stamps[:60])
    cfg = write_config(tmp_path, LOG_BLOCK.replace("t: ms", "t: iso8601"))
    out = tmp_path / "out"
    assert run("estimate", str(path), "--config", str(cfg), "--out", str(out)).exit_code == 0
    expected = [r for r in (out / "estimates.csv").read_text().splitlines()[1:] if r.split(",")[1] == "Ofk1"]
    proc = track(cfg, "Ofk1", path.read_bytes())
    assert proc.returncode == 0, proc.stderr.decode()
    assert by_init_then_time(proc.stdout.decode().splitlines()[1:]) == expected
    # One timestamp without its offset: the message of read_log, with the line.
    mixed = list(stamps[:60])
    mixed[7] = mixed[7][:-6]
    bad = write_lab(frame.iloc[:60], tmp_path / "mixed.csv", times=mixed)
    result = run("track", "--config", str(cfg), "--observer", "Ofk1", "--on-bad-row", "stop",
                 stdin=bad.read_bytes())
    assert result.exit_code == 2
    assert result.stderr.strip().endswith("<stdin>: line 12, column t ('Time (ms)'): mixes timestamps with and "
                                          "without a UTC offset; give every one, or none")
    with pytest.raises(electroloc.ScenarioError, match=r"line 12, column t \('Time \(ms\)'\): mixes timestamps"):
        read_log(bad, config=electroloc.load_config(cfg))
    # A time cell holding a missing: text: no sample without a time, in either.
    lost = list(stamps[:60])
    lost[7] = "NA"
    bad = write_lab(frame.iloc[:60], tmp_path / "lost.csv", times=lost)
    expected = estimate_error(bad, cfg, tmp_path / "out-lost")
    assert expected == "line 12, column t ('Time (ms)'): is empty or missing; every sample needs a time"
    result = run("track", "--config", str(cfg), "--observer", "Ofk1", stdin=bad.read_bytes())
    assert result.exit_code == 0 and f"warning: <stdin>: {expected}; row skipped" in result.stderr


@pytest.mark.slow
@pytest.mark.parametrize("delimiter", [",", "\t"])
def test_other_delimiters_stream_as_estimate_reads_them(lab, tmp_path, delimiter):
    _, frame, _, _, _ = lab
    path = write_lab(frame.iloc[:80], tmp_path / "lab.csv", delimiter=delimiter)
    shown = "','" if delimiter == "," else '"\t"'
    cfg = write_config(tmp_path, LOG_BLOCK.replace('delimiter: ";"', f"delimiter: {shown}"))
    out = tmp_path / "out"
    result = run("estimate", str(path), "--config", str(cfg), "--out", str(out))
    assert result.exit_code == 0, result.output
    expected = [r for r in (out / "estimates.csv").read_text().splitlines()[1:] if r.split(",")[1] == "Ofk1"]
    proc = track(cfg, "Ofk1", path.read_bytes())
    assert proc.returncode == 0, proc.stderr.decode()
    assert by_init_then_time(proc.stdout.decode().splitlines()[1:]) == expected


def test_the_lab_log_without_its_block_is_refused_by_track_with_estimate_s_message(lab, tmp_path):
    _, _, path, _, _ = lab
    plain = write_config(tmp_path, "")
    expected = estimate_error(path, plain, tmp_path / "out")
    assert expected.startswith("line 2: the header line starts with '#'")
    line, out = track_error(plain, path.read_bytes())
    assert line == expected and out == ""
    # Without the comment lines, the next fix: the delimiter; then the columns, each as estimate says.
    for stripped, name in ((path.read_text().split("\n", 2)[2], "nocomment.csv"),):
        bare = tmp_path / name
        bare.write_text(stripped)
        expected = estimate_error(bare, plain, tmp_path / "out")
        assert "delimiter: ';'" in expected
        assert track_error(plain, bare.read_bytes()) == (expected, "")
    with_delimiter = write_config(tmp_path, "\nlog: {delimiter: ';', comment: '#'}\n", "semi.yaml")
    expected = estimate_error(path, with_delimiter, tmp_path / "out")
    assert expected.startswith("column t: missing; did you mean 'Time (ms)'? map it with")
    assert track_error(with_delimiter, path.read_bytes()) == ("line 3, " + expected, "")  # and the header's line


def test_a_units_row_that_disagrees_with_the_block_stops_track_as_estimate(lab, tmp_path):
    _, _, path, _, _ = lab
    cfg = write_config(tmp_path, LOG_BLOCK.replace("I: mA, ", ""))
    expected = estimate_error(path, cfg, tmp_path / "out")
    assert expected.startswith("line 4, column I ('Current (mA)'): the units row says 'mA'")
    assert track_error(cfg, path.read_bytes()) == (expected, "")


@pytest.mark.slow
def test_a_bad_row_in_lab_units_is_reported_with_its_line(lab, tmp_path):
    _, _, path, cfg, expected = lab
    lines = path.read_text().splitlines()
    # File lines: 1-2 comments, 3 the header, 4 the units row, 5 on samples (a comment after sample 200).
    at = 10  # sample 5's line, made bad in turn by each row below
    cells = lines[at - 1].split(";")
    cases = []
    for j, text, message in ((3, "3.3x", "column I ('Current (mA)'): is not a number"),
                             (1, "NA", "column V ('Speed (mm/s)'): is 'NA', a missing value; t, V, psi_dot and the "
                                       "truth columns d, alpha must be finite numbers (only a channel may be missing)"),
                             (0, "20", "column t ('Time (ms)'): goes back in time (t = 0.02 s after 0.08 s at line 9)"),
                             (2, "inf", "column psi_dot ('Yaw rate (deg/s)'): must be finite")):
        bad = list(cells)
        bad[j] = text
        cases.append((";".join(bad), f"line {at}, {message}"))
    cases.append(("1;2", f"line {at}: has 2 fields; the header has 6"))
    kept = [r for r in expected[1:] if r.split(",")[1] == "Ofk1"]
    t_bad = float(cells[0]) / 1e3
    for row, message in cases:
        data = ("\n".join(lines[:at - 1] + [row] + lines[at:]) + "\n").encode()
        result = run("track", "--config", str(cfg), "--observer", "Ofk1", stdin=data)
        assert result.exit_code == 0, result.output
        assert f"warning: <stdin>: {message}" in result.stderr, (message, result.stderr)
        assert "; row skipped" in result.stderr and "500 sample(s), 1 bad row(s) skipped" in result.stderr
        out = result.stdout.splitlines()[1:]
        assert len(out) == 2 * 500 and not any(float(r.split(",")[0]) == t_bad for r in out)
        # Up to the bad row, estimate's rows; the row is skipped, not read as something else.
        early = [r for r in kept if float(r.split(",")[0]) < t_bad]
        assert by_init_then_time([r for r in out if float(r.split(",")[0]) < t_bad]) == early
        # estimate refuses the same file naming the same line and column.
        bad_path = tmp_path / "bad.csv"
        bad_path.write_bytes(data)
        if "has 2 fields" not in message:  # (pandas reads a short row as one with empty cells)
            # track also names the line of the time before (the lines between may have been skipped)
            assert estimate_error(bad_path, cfg, tmp_path / "out").startswith(message.replace(" at line 9", ""))
        stop = run("track", "--config", str(cfg), "--observer", "Ofk1", "--on-bad-row", "stop", stdin=data)
        assert stop.exit_code == 2 and f"electroloc: error: <stdin>: {message}" in stop.stderr
        assert len(stop.stdout.splitlines()) == 1 + 2 * 5  # the 5 samples before it


#: Where track names each mistake: the sample's line for a check of one sample, the lines judged for a window's.
WHERE = {"ms-read-as-s": "lines 2 to 3, ", "mA-read-as-A": "line 2, ", "deg/s-read-as-rad/s": "",
         "mm/s-read-as-m/s": "", "deg-read-as-rad": ""}


@pytest.mark.parametrize("name", list(MISTAKES))
def test_each_classic_mistake_stops_track_with_estimate_s_message(lab, tmp_path, name):
    _, frame, _, _, _ = lab
    log = mistake_log(frame, tmp_path, name)
    cfg = write_config(tmp_path, "")
    expected = estimate_error(log, cfg, tmp_path / "out")
    line, out = track_error(cfg, log.read_bytes())
    assert line == WHERE[name] + expected
    assert line.endswith(f"to the log: block of {cfg}") or name in ("mm/s-read-as-m/s", "deg-read-as-rad")
    if name == "ms-read-as-s":  # judged on the second row (1 s of data): the first row's estimates only
        assert len(out.splitlines()) == 1 + 2
    elif name != "deg/s-read-as-rad/s":  # the first row is refused: nothing written
        assert out == ""
    # --on-bad-row skip does not skip a unit error: every row would be wrong.
    result = run("track", "--config", str(cfg), "--observer", "Ofk1", "--on-bad-row", "skip", stdin=log.read_bytes())
    assert result.exit_code == 2 and "row skipped" not in result.stderr


def test_the_window_is_judged_at_its_size_or_at_the_end_of_the_input(tmp_path):
    """A robot moving farther than the sensor's length per median step, at steps under 1 s: judged at the 20th row,
    or at the end of a shorter input; the rows before it were written, and the stream stops with exit 2."""
    from electroloc.plausibility import expected_free_value

    cfg = write_config(tmp_path, "")
    text = cfg.read_text().replace("spacing: 1.0 ", "spacing: 0.2 ")
    cfg.write_text(text.replace("    calibration: calibration.yaml\n", ""))  # a calibration is for spacing 1 m
    free = expected_free_value(electroloc.load_config(cfg), "two-spheres")
    rows = ["t,V,psi_dot,I"] + [f"{0.04 * k:.2f},8,0,{free!r}" for k in range(30)]  # 0.32 m per 0.04 s step
    line, out = track_error(cfg, ("\n".join(rows) + "\n").encode())
    assert line.startswith(f"lines 2 to {1 + WINDOW_SAMPLES}, column t: the robot moves 0.32 m in a median step "
                           "(8 m/s for 0.04 s), more than the sensor's length (0.2 m)"), line
    assert len(out.splitlines()) == 1 + 2 * (WINDOW_SAMPLES - 1)  # the 20th row is refused before it is stepped
    line, out = track_error(cfg, ("\n".join(rows[:6]) + "\n").encode())
    assert line.startswith("lines 2 to 6, column t: the robot moves 0.32 m") and len(out.splitlines()) == 1 + 2 * 5
    path = tmp_path / "fast.csv"
    path.write_text("\n".join(rows) + "\n")
    with pytest.raises(PlausibilityError, match="column t: the robot moves 0.32 m in a median step"):
        read_log(path, config=electroloc.load_config(cfg))
