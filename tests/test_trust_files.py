"""Files electroloc did not write: their kind checked before they are opened, every read bounded (issue 16, item 4).

Every case runs the command line. Those a regression could hang or blow up
run it in a child process (:func:`cli`) with a timeout (a regression that
opens a FIFO blocks: the test fails instead of hanging the suite) and an
address-space limit (a regression that decompresses a bomb fails the test,
not the machine); the others in this process (:func:`here`). Every refusal
is exit 2 and one ``electroloc: error:`` line naming the file, and nothing
is written.
"""

from __future__ import annotations

import gzip
import io
import math
import os
import resource
import subprocess
import sys
import tarfile
import time
import zipfile
from pathlib import Path

import pytest
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc.cli import main

FREE = 2 * math.pi * 0.01 * 0.05 * 1.0 * (1 + 0.05)  # eq. (6) far from the wall, A
CONFIG = """name: cfg
noise: {I: 1.0e-8}
observers:
  - name: O1
    sensor: two-spheres
    initial_estimates: [[2.5, 0.1]]
"""
#: The child's address space: the interpreter, numpy, pandas and pyarrow fit; a decompressed bomb does not.
ADDRESS_SPACE = 4_000_000_000
#: Seconds a child may take: a refusal takes about a second; the margin is for a machine busy with other work.
TIMEOUT = 60


def _limit() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (ADDRESS_SPACE, ADDRESS_SPACE))


def cli(cwd: Path, *args: object, env: dict | None = None) -> subprocess.CompletedProcess:
    """``electroloc ARGS`` in a child process, under :data:`TIMEOUT` seconds and :data:`ADDRESS_SPACE` bytes."""
    return subprocess.run([sys.executable, "-c", "from electroloc.cli import run; run()", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=TIMEOUT, preexec_fn=_limit,
                          env={**os.environ, "MPLBACKEND": "Agg", **(env or {})})


def here(cwd: Path, *args: object, env: dict | None = None) -> subprocess.CompletedProcess:
    """``electroloc ARGS`` in this process (for cases that can neither hang nor blow up), as :func:`cli` gives it."""
    old = Path.cwd()
    os.chdir(cwd)
    try:
        result = CliRunner(env=env).invoke(main, [str(a) for a in args])
    finally:
        os.chdir(old)
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    return subprocess.CompletedProcess(args, result.exit_code, result.stdout, result.stderr)


def refused(proc: subprocess.CompletedProcess, *fragments: str, out: Path | None = None) -> str:
    """Exit 2, one error line holding every fragment, no traceback, nothing written."""
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-3000:])
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if not line.startswith("note:")]
    assert len(lines) == 1, proc.stderr
    (line,) = lines
    assert line.startswith("electroloc: error: "), line
    for fragment in fragments:
        assert fragment in line, (fragment, line)
    if out is not None:
        assert not out.exists()
    return line


def log_text(n: int = 50) -> str:
    return "t,V,psi_dot,I\n" + "".join(f"{0.01 * k:g},1,0,{FREE:.6g}\n" for k in range(n))


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    (tmp_path / "cfg.yaml").write_text(CONFIG, encoding="utf-8")
    (tmp_path / "log.csv").write_text(log_text(), encoding="utf-8")
    return tmp_path


# ------------------------------------------------------------------ special files
def _record_folder(folder: Path) -> list[str]:
    (folder / "old").mkdir()
    os.mkfifo(folder / "old" / "run.json")
    return ["rerun", "old"]


def _sweep_scenario(folder: Path) -> list[str]:
    os.mkfifo(folder / "base.yaml")
    (folder / "sweep.yaml").write_text("scenario: base.yaml\nruns: 10\naxes:\n  - key: dt\n    values: [0.01]\n",
                                       encoding="utf-8")
    return ["sweep", "sweep.yaml"]


def _calibration(folder: Path) -> list[str]:
    os.mkfifo(folder / "cal.yaml")
    (folder / "cfg.yaml").write_text(CONFIG + "    calibration: cal.yaml\n", encoding="utf-8")
    return ["estimate", "log.csv", "--config", "cfg.yaml"]


FIFO_CASES = {
    "log": (lambda f: (os.mkfifo(f / "pipe.csv"), ["estimate", "pipe.csv", "--config", "cfg.yaml"])[1], "pipe.csv"),
    "parquet log": (lambda f: (os.mkfifo(f / "pipe.parquet"), ["estimate", "pipe.parquet", "--config", "cfg.yaml"])[1],
                    "pipe.parquet"),
    "calibrate log": (lambda f: (os.mkfifo(f / "pipe.csv"),
                                 ["calibrate", "pipe.csv", "--config", "cfg.yaml", "--sensor", "two-spheres"])[1],
                      "pipe.csv"),
    "configuration": (lambda f: (os.mkfifo(f / "pipe.yaml"), ["estimate", "log.csv", "--config", "pipe.yaml"])[1],
                      "pipe.yaml"),
    "scenario": (lambda f: (os.mkfifo(f / "pipe.yaml"), ["simulate", "pipe.yaml"])[1], "pipe.yaml"),
    "sweep file": (lambda f: (os.mkfifo(f / "pipe.yaml"), ["sweep", "pipe.yaml"])[1], "pipe.yaml"),
    "sweep's scenario": (_sweep_scenario, "base.yaml"),
    "calibration file": (_calibration, "cal.yaml"),
    "run.json": (_record_folder, "run.json"),
}


@pytest.mark.parametrize("case", list(FIFO_CASES))
def test_a_fifo_as_any_input_is_refused_at_once(folder, case):
    make, name = FIFO_CASES[case]
    args = make(folder)
    proc = cli(folder, *args, "--out", "out")  # a regression that opens the FIFO blocks: TimeoutExpired
    refused(proc, name, "is a named pipe (FIFO), not a regular file", out=folder / "out")


@pytest.mark.slow
def test_dev_zero_as_a_log_is_refused_before_it_is_sized(folder):
    (folder / "zero.csv").symlink_to("/dev/zero")  # a name that looks like a log changes nothing
    for log in ("/dev/zero", "zero.csv"):
        proc = cli(folder, "estimate", log, "--config", "cfg.yaml", "--out", "out")
        refused(proc, log, "is a character device, not a regular file; the log must be a regular file",
                out=folder / "out")


def test_a_folder_as_a_calibration_file_is_one_line(folder):
    (folder / "cal.d").mkdir()
    (folder / "cfg.yaml").write_text(CONFIG + "    calibration: cal.d\n", encoding="utf-8")
    proc = here(folder, "estimate", "log.csv", "--config", "cfg.yaml", "--out", "out")
    refused(proc, "calibration file 'cal.d' is a folder, not a regular file", out=folder / "out")


def test_a_fifo_swapped_in_after_the_check_cannot_block_the_open(tmp_path):
    """The path passes os.stat as a regular file, then is a FIFO when opened: O_NONBLOCK, then fstat refuses."""
    os.mkfifo(tmp_path / "swapped.yaml")
    code = (
        "import os, stat, sys\n"
        "import electroloc.files as files\n"
        "real = os.stat\n"
        "regular = real(sys.argv[2])\n"
        "files.os = type(sys)('fake_os')\n"
        "files.os.__dict__.update({k: getattr(os, k) for k in dir(os) if not k.startswith('__')})\n"
        "files.os.stat = lambda p, *a, **k: regular if str(p) == sys.argv[1] else real(p, *a, **k)\n"
        "from electroloc.scenario import load_yaml\n"
        "try:\n"
        "    load_yaml(sys.argv[1], 'scenario file')\n"
        "except Exception as exc:\n"
        "    print(exc)\n"
    )
    (tmp_path / "plain.yaml").write_text("a: 1\n", encoding="utf-8")
    proc = subprocess.run([sys.executable, "-c", code, str(tmp_path / "swapped.yaml"), str(tmp_path / "plain.yaml")],
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert "swapped.yaml: is a named pipe (FIFO), not a regular file" in proc.stdout, proc.stdout + proc.stderr


@pytest.mark.slow
def test_a_recorded_input_path_naming_dev_zero_is_never_read(folder):
    """rerun compares each recorded original with its copy: a record naming /dev/zero must not be read forever."""
    import json

    done = here(folder, "estimate", "log.csv", "--config", "cfg.yaml", "--out", "first")
    assert done.returncode == 0, done.stderr
    record = json.loads((folder / "first" / "run.json").read_text(encoding="utf-8"))
    (log,) = [e for e in record["inputs"] if e["role"] == "log"]
    log["path"] = "/dev/zero"
    (folder / "first" / "run.json").write_text(json.dumps(record), encoding="utf-8")
    proc = cli(folder, "rerun", "first", "--out", "again")  # a hang fails here (timeout)
    assert "Traceback" not in proc.stderr
    assert "out of memory" not in proc.stderr  # reading /dev/zero to its end ends only at the address-space limit
    assert proc.returncode in (0, 2), proc.stderr


# ------------------------------------------------------------------ compressed logs
def _zip(folder: Path) -> str:
    with zipfile.ZipFile(folder / "log.zip", "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("log.csv", log_text())
    return "log.zip"


def _gzip_magic(folder: Path) -> str:
    (folder / "plain.csv").write_bytes(gzip.compress(log_text().encode()))
    return "plain.csv"


def _tar_magic(folder: Path) -> str:
    buffer = io.BytesIO()
    with tarfile.open(fileobj=buffer, mode="w") as tar:
        data = log_text().encode()
        info = tarfile.TarInfo("log.csv")
        info.size = len(data)
        tar.addfile(info, io.BytesIO(data))
    (folder / "archive.csv").write_bytes(buffer.getvalue())
    return "archive.csv"


def _gz_name(folder: Path) -> str:
    (folder / "log.csv.gz").write_text(log_text(), encoding="utf-8")  # by its name, even if the bytes are plain
    return "log.csv.gz"


@pytest.mark.parametrize("make, what", [(_zip, "is a zip file (by its name)"),
                                        (_gzip_magic, "is gzip-compressed (by its first bytes)"),
                                        (_tar_magic, "is a tar archive (by its first bytes)"),
                                        (_gz_name, "is a gz file (by its name)")])
def test_a_compressed_log_is_refused_by_name_or_by_its_first_bytes(folder, make, what):
    name = make(folder)
    proc = here(folder, "estimate", name, "--config", "cfg.yaml", "--out", "out",
               env={"ELECTROLOC_MEMORY": "1G"})
    refused(proc, name, what, "decompress it first", out=folder / "out")


def test_a_compressed_inputs_csv_is_refused(tmp_path):
    import yaml

    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text(encoding="utf-8"))
    data.pop("paper_reference", None)
    data["inputs"] = {"file": "u.csv"}
    (tmp_path / "s.yaml").write_text(yaml.safe_dump(data), encoding="utf-8")
    (tmp_path / "u.csv").write_bytes(gzip.compress(b"t,V,psi_dot\n0,1,0\n100,1,0\n"))
    proc = here(tmp_path, "simulate", "s.yaml", "--out", "out")
    refused(proc, "s.yaml: inputs.file: 'u.csv'", "gzip-compressed", out=tmp_path / "out")


# ------------------------------------------------------------------ CSV headers
def test_a_header_repeating_one_name_100000_times_is_refused_within_a_second(folder):
    from electroloc import ScenarioError
    from electroloc.logs import read_log

    path = folder / "dup.csv"
    path.write_text(",".join(["t"] * 100_000) + "\n" + ",".join(["1"] * 100_000) + "\n", encoding="utf-8")
    started = time.monotonic()
    with pytest.raises(ScenarioError, match="longer than 65536 characters"):
        read_log(path, "two-spheres", ("I",))
    assert time.monotonic() - started < 1.0
    refused(here(folder, "estimate", "dup.csv", "--config", "cfg.yaml", "--out", "out"), "dup.csv: line 1: ",
            out=folder / "out")


def test_many_columns_and_names_given_twice_are_refused_before_pandas_reads(folder):
    (folder / "wide.csv").write_text(",".join(f"c{i}" for i in range(300)) + "\n", encoding="utf-8")
    refused(here(folder, "estimate", "wide.csv", "--config", "cfg.yaml", "--out", "out"),
            "wide.csv: the header line has 300 columns; a log has at most 256", out=folder / "out")
    (folder / "twice.csv").write_text("# electroloc log v1\nt,V,psi_dot,I,I\n0,1,0,1,1\n0.1,1,0,1,1\n",
                                      encoding="utf-8")
    refused(here(folder, "estimate", "twice.csv", "--config", "cfg.yaml", "--out", "out"),
            "twice.csv: column I: is named twice in the header", out=folder / "out")
    # A quoted name may run over lines: pandas would read another header than the one checked.
    (folder / "quoted.csv").write_text('"t\n",V,psi_dot,I\n0,1,0,1\n', encoding="utf-8")
    refused(here(folder, "estimate", "quoted.csv", "--config", "cfg.yaml", "--out", "out"),
            "quoted.csv: line 1: the header line holds a quote", out=folder / "out")


def test_line_numbers_still_count_the_comment_and_blank_lines(folder):
    (folder / "bad.csv").write_text("# electroloc log v1\n\nt,V,psi_dot,I\n0,1,0,1\n\n0,1,0,1\n", encoding="utf-8")
    proc = CliRunner().invoke(main, ["estimate", str(folder / "bad.csv"), "--config", str(folder / "cfg.yaml"),
                                     "--out", str(folder / "out")])
    assert proc.exit_code == 2
    assert "bad.csv: line 6, column t: repeats the time before it" in proc.stderr
    (folder / "long.csv").write_text("# c\nt,V,psi_dot,I\n0,1,0,1\n0.1,1,0,1,5\n", encoding="utf-8")
    proc = CliRunner().invoke(main, ["estimate", str(folder / "long.csv"), "--config", str(folder / "cfg.yaml"),
                                     "--out", str(folder / "out")])
    assert proc.exit_code == 2
    assert "long.csv: line 4: has 5 fields; the header has 4" in proc.stderr, proc.stderr


def test_a_log_that_changes_between_the_memory_check_and_the_reading_is_refused(folder, monkeypatch):
    """The sizing step may not be bypassed by writing to (or replacing) the log after it was sized."""
    import electroloc.logs

    sized = electroloc.logs.log_size

    def then_grown(path, *args, **kwargs):
        found = sized(path, *args, **kwargs)
        with open(path, "a", encoding="utf-8") as fh:
            fh.write("".join(f"{1 + 0.01 * k:g},1,0,{FREE:.6g}\n" for k in range(1000)))
        return found

    monkeypatch.setattr(electroloc.logs, "log_size", then_grown)
    refused(here(folder, "estimate", "log.csv", "--config", "cfg.yaml", "--out", "out"),
            "log.csv: changed after it was sized for the memory check", out=folder / "out")


def test_running_out_of_memory_while_reading_says_so(folder, monkeypatch):
    """Not "cannot read it as a CSV table": a MemoryError inside the reader is the out-of-memory line."""
    import pandas as pd

    def exhausted(*args, **kwargs):
        raise MemoryError

    monkeypatch.setattr(pd, "read_csv", exhausted)
    result = CliRunner().invoke(main, ["estimate", str(folder / "log.csv"), "--config", str(folder / "cfg.yaml"),
                                       "--out", str(folder / "out")])
    assert result.exit_code == 2
    (line,) = result.stderr.strip().splitlines()
    assert line.startswith("electroloc: error: out of memory"), line
    assert "cannot read it as a CSV table" not in line


# ------------------------------------------------------------------ Parquet
def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | 0x80 if n else byte)
        if not n:
            return bytes(out)


def _lying_footer(path: Path, rows: int, claimed: int) -> None:
    """A Parquet log of ``rows`` rows whose footer claims ``claimed`` (every count of the footer patched in place)."""
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    pq.write_table(pa.table({c: [1.0] * rows for c in ("t", "V", "psi_dot", "I")}), path, row_group_size=rows)
    raw = bytearray(path.read_bytes())
    length = int.from_bytes(raw[-8:-4], "little")
    footer = bytes(raw[-8 - length:-8])
    true, forged = _varint(rows << 1), _varint(claimed << 1)  # zigzag of a positive number
    assert len(true) == len(forged) and footer.count(true) >= 5  # the file's, the row group's, each column's
    raw[-8 - length:-8] = footer.replace(true, forged)
    path.write_bytes(bytes(raw))
    assert pq.ParquetFile(path).metadata.num_rows == claimed


@pytest.mark.slow
def test_a_parquet_footer_lying_about_its_rows_is_refused_from_the_pages(folder):
    _lying_footer(folder / "liar.parquet", 2_000_000, 1_100_000)
    proc = cli(folder, "estimate", "liar.parquet", "--config", "cfg.yaml", "--out", "out",
               env={"ELECTROLOC_MEMORY": "2G"})
    refused(proc, "liar.parquet: row group 1: its pages hold 2000000 values in a column, its footer says 1100000 rows",
            out=folder / "out")


def test_a_huge_parquet_cell_is_refused_before_it_is_read(folder):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"t": [0.0, 0.01], "V": [1.0, 1.0], "psi_dot": [0.0, 0.0], "I": ["7" * 20_000_000, "1"]}),
                   folder / "cell.parquet", compression="zstd")
    assert (folder / "cell.parquet").stat().st_size < 10_000
    proc = here(folder, "estimate", "cell.parquet", "--config", "cfg.yaml", "--out", "out")
    refused(proc, "cell.parquet: column I: holds BYTE_ARRAY cells; a log's cells are numbers", out=folder / "out")


@pytest.mark.slow
def test_a_parquet_page_decompressing_past_the_cap_is_refused(folder):
    pa = pytest.importorskip("pyarrow")
    import numpy as np
    import pyarrow.parquet as pq

    from electroloc.logs import MAX_PARQUET_PAGE_BYTES

    rows = MAX_PARQUET_PAGE_BYTES // 8 + 1000
    pq.write_table(pa.table({"t": np.zeros(rows)}), folder / "page.parquet", compression="zstd", use_dictionary=False,
                   row_group_size=rows, max_rows_per_page=rows, data_page_size=2**30)
    proc = cli(folder, "estimate", "page.parquet", "--config", "cfg.yaml", "--out", "out")
    refused(proc, "page.parquet: row group 1: holds a page of 64 MiB decompressed", out=folder / "out")


def test_a_parquet_log_with_nested_or_text_columns_is_refused(folder):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"t": [[0.0], [0.01]], "V": [1.0, 1.0], "psi_dot": [0.0, 0.0], "I": [1.0, 1.0]}),
                   folder / "nested.parquet")
    refused(here(folder, "estimate", "nested.parquet", "--config", "cfg.yaml", "--out", "out"),
            "nested.parquet", out=folder / "out")


@pytest.mark.slow
def test_an_honest_parquet_log_still_reads(folder):
    pa = pytest.importorskip("pyarrow")
    import pyarrow.parquet as pq

    n = 50_000  # several pages and, with row_group_size, several row groups
    pq.write_table(pa.table({"t": [0.01 * k for k in range(n)], "V": [1.0] * n, "psi_dot": [0.0] * n,
                             "I": [FREE] * n}), folder / "ok.parquet", row_group_size=20_000)
    result = CliRunner().invoke(main, ["estimate", str(folder / "ok.parquet"), "--config", str(folder / "cfg.yaml"),
                                       "--out", str(folder / "out")])
    assert result.exit_code == 0, result.output
    assert "read " in result.stderr and "50000 samples" in result.stderr


# ------------------------------------------------------------------ bounded reads
def test_read_bounded_refuses_past_its_cap_and_names_the_knob(tmp_path):
    from electroloc import ScenarioError
    from electroloc.files import read_bounded

    path = tmp_path / "big.txt"
    path.write_bytes(b"x" * 5000)
    assert read_bounded(path, 5000, "file") == b"x" * 5000
    with pytest.raises(ScenarioError, match=r"big.txt: the file is 5 KiB, larger than the 4 KiB electroloc reads; "
                                            r"use a smaller one"):
        read_bounded(path, 4096, "file", "use a smaller one")
