"""The aquarium example's committed files are what the code makes of its scenarios.

``examples/aquarium`` ships two logs standing in for recordings and the
calibration made from one of them; docs/results.md and examples/aquarium/README.md
quote numbers from them. These tests remake the files with the commands the
example's README gives and compare them (to the precision the files carry,
and the fit to a thousandth of its standard errors), so the example can
never drift from the code. They need the exact model's default table (shipped
with the plugin and checked against the solver in seconds, then cached).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pandas as pd
import pytest
import yaml
from click.testing import CliRunner

from electroloc.cli import main

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "aquarium"


def _run(*args) -> None:
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert result.exit_code == 0, result.output


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    out = tmp_path_factory.mktemp("aquarium") / "sim"
    _run("simulate", EXAMPLE / "bench.yaml", EXAMPLE / "calibration-run.yaml", "--out", out, "--no-figures")
    return out


def _same_table(made: Path, committed: Path) -> None:
    """The same header line, columns and rows; values to 1e-10 (the CSV's 12 digits, across numpy versions)."""
    assert made.read_text().splitlines()[0] == committed.read_text().splitlines()[0]
    a, b = pd.read_csv(made, comment="#"), pd.read_csv(committed, comment="#")
    assert list(a.columns) == list(b.columns) and len(a) == len(b)
    pd.testing.assert_frame_equal(a, b, check_exact=False, rtol=1e-10, atol=1e-15)


def test_the_logs_are_what_simulate_writes(simulated):
    _same_table(simulated / "bench-run" / "log-two-spheres.csv", EXAMPLE / "bench-log.csv")
    _same_table(simulated / "calibration-run" / "log-two-spheres.csv", EXAMPLE / "calibration-log.csv")


@pytest.mark.slow
def test_the_calibration_is_what_calibrate_writes(tmp_path):
    _run("calibrate", EXAMPLE / "calibration-log.csv", "--config", EXAMPLE / "config.yaml", "--sensor", "two-spheres",
         "--out", tmp_path / "cal")
    made = yaml.safe_load((tmp_path / "cal" / "calibration.yaml").read_text())
    committed = yaml.safe_load((EXAMPLE / "calibration.yaml").read_text())
    for key in ("sensor", "fitted", "parameters", "far_field", "log"):
        assert made[key] == committed[key], key
    # The fit itself to a thousandth of its standard errors (optimisers differ in the last digits).
    for name in ("gain", "offset"):
        got, want = made["channels"]["I"][name], committed["channels"]["I"][name]
        assert abs(got - want) <= 1e-3 * committed["channels"]["I"][f"{name}_se"], name
    table = pd.read_csv(tmp_path / "cal" / "calibration.csv").set_index("quantity")
    # The far field measured on the still segment is the bench's true one within its standard error.
    truth = 1.02 * 3.3069614516916e-3 + 2e-7
    far = table.loc["far_field_value"]
    # 0.5 standard errors here; the uncorrected mean of 0.2.0 was 1.0 below (the wall's -3e-8 A at 9 m).
    assert abs(far["value"] - truth) <= 1 * far["standard_error"]
    joint = table.loc["calibrated_free_value"]
    assert abs(joint["value"] - truth) <= 2 * joint["standard_error"] and joint["standard_error"] < 1.5e-8


@pytest.mark.slow
def test_estimate_calibrated_detects_near_two_metres_uncalibrated_at_once(tmp_path):
    folder = tmp_path / "example"
    shutil.copytree(EXAMPLE, folder)
    _run("estimate", folder / "bench-log.csv", "--config", folder / "config.yaml", "--out", tmp_path / "est",
         "--figure-format", "png")
    table = pd.read_csv(tmp_path / "est" / "table2.csv")
    calibrated = table[table.observer == "Ofk1"]
    raw = table[table.observer == "Ofk1-raw"]
    assert (calibrated.detection_time == 6.82).all() and (raw.detection_time == 0.04).all()
    errors = pd.read_csv(tmp_path / "est" / "errors.csv")
    final = errors[errors.t == errors.t.max()].set_index(["observer", "init"])
    assert final.loc[("Ofk1", 0), "err_d"] == pytest.approx(0.021, abs=0.001)
    assert final.loc[("Ofk1", 1), "err_d"] == pytest.approx(0.049, abs=0.001)
    assert (final.loc["Ofk1-raw", "err_d"] > 40).all()
