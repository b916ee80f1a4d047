"""Output folders: refused before any work, never a traceback, never partial output."""

from __future__ import annotations

import os

import pytest
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc.cli import main

PERPENDICULAR = str(SCENARIOS / "perpendicular.yaml")


def _run(args):
    return CliRunner().invoke(main, args)


@pytest.mark.parametrize("command", ["simulate", "observe", "observability"])
def test_current_folder_is_refused_even_with_force(tmp_path, monkeypatch, command):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "keep.txt").write_text("mine")
    for out in (".", str(tmp_path), str(tmp_path.parent)):
        res = _run([command, PERPENDICULAR, "--out", out, "--force"])
        assert res.exit_code == 2, res.output
        assert "is the current folder or contains it" in res.stderr and "Traceback" not in res.output
    assert sorted(os.listdir(tmp_path)) == ["keep.txt"]  # no staging folder left behind


def test_parent_that_is_a_file_is_refused_before_simulating(tmp_path):
    (tmp_path / "afile").write_text("")
    res = _run(["simulate", PERPENDICULAR, "--out", str(tmp_path / "afile" / "sub")])
    assert res.exit_code == 2
    assert res.stderr.strip() == (f"electroloc: error: {tmp_path / 'afile' / 'sub'}: cannot be created: "
                                  f"{tmp_path / 'afile'} is not a folder")
    assert "simulated" not in res.stderr  # refused before any work


def test_csv_has_no_negative_zero(tmp_path):
    import pandas as pd

    from electroloc.outputs import write_csv

    write_csv(pd.DataFrame({"t": [0.0, 1.0], "x": [-0.0, -1e-300], "name": ["a", "b"]}), tmp_path / "z.csv")
    assert (tmp_path / "z.csv").read_text() == "t,x,name\n0,0,a\n1,-1e-300,b\n"


def test_fast_csv_path_is_byte_identical_to_pandas(tmp_path):
    import numpy as np
    import pandas as pd

    from electroloc.outputs import FLOAT_FORMAT, write_csv

    rng = np.random.default_rng(7)
    frame = pd.DataFrame({
        "t": np.arange(1000) * 0.01,
        "I": 3.3e-3 + 1e-8 * rng.standard_normal(1000),
        "tiny": 1e-300 * rng.standard_normal(1000),
        "big": 1e12 * rng.standard_normal(1000),
        "n": np.arange(1000, dtype=np.int64) - 500,
        "flag": (np.arange(1000) % 2).astype(int),
    })
    odd = pd.DataFrame({"a": [1.5, 2.0], "b": [True, False], "c": [2**53 + 1, 3]})  # bools, huge ints
    for name, table in (("plain", frame), ("odd", odd), ("big", odd[["a", "c"]]), ("bool", odd[["a", "b"]])):
        write_csv(table, tmp_path / f"{name}-fast.csv")
        table.to_csv(tmp_path / f"{name}-pandas.csv", index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
        assert (tmp_path / f"{name}-fast.csv").read_bytes() == (tmp_path / f"{name}-pandas.csv").read_bytes(), name
