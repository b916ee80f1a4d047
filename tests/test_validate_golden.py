"""Golden files of ``electroloc validate`` at the paper's geometry, on the default exact table.

The reference is four-hemispheres-exact with its default table (96 x 192
cells, shipped with the plugin, checked and cached). The goldens hold
the summary (free values, the wall part's relative error by band of gaps)
and the error map of every channel; along the diagonal test's trajectory,
the error in noise standard deviations every 0.5 s. Checked against the
physics when written: eq. (6)'s wall term about 9.6 % too weak far from the
wall and up to 8 % too strong within a radius of it, eq. (7)'s differences
about 4.8 % too weak far out and up to 21 % too strong near contact, eq. (6)'s
I_0 0.25 % low (docs/model.md, "How accurate are eqs. (6) and (7)?").
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner

from electroloc.cli import main

ROOT = Path(__file__).resolve().parent.parent
#: (rtol, atol) of the columns in noise standard deviations (see test_validate_error_map_golden).
SIGMAS = {"sigmas": (1e-6, 1e-6), "wall_sigmas": (1e-6, 1e-6)}


def relative_error_tolerances(emap: pd.DataFrame) -> dict:
    """Per-row absolute tolerances of the relative errors: what the reference's own stated error allows.

    ``rel = model / reference - 1`` moves by ``(1 + |rel|) * reference_error / |reference|`` when the
    reference moves by its error; two tables built with other numpy or scipy releases differ by far less
    (2.5e-18 A against an error of 3e-11 A), but where the reference is itself that small (a difference
    channel near alpha = 0, a wall term far away) the digits of ``rel`` are noise.
    """
    out = {}
    for rel, ref in (("rel_error", "reference"), ("wall_rel_error", "wall_reference")):
        with np.errstate(divide="ignore", invalid="ignore"):
            allowed = 2 * (1 + emap[rel].abs()) * emap["reference_error"] / emap[ref].abs()
        out[rel] = (1e-6, np.nan_to_num(allowed.to_numpy(float), nan=0.0, posinf=np.inf) + 1e-12)
    return out


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    out = tmp_path_factory.mktemp("validate") / "val"
    res = CliRunner().invoke(main, ["validate", str(ROOT / "scenarios" / "extra" / "diagonal-exact.yaml"),
                                    "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


@pytest.mark.slow
def test_validate_summary_golden(validated, golden):
    summary = pd.read_csv(validated / "summary.csv")
    golden.check(summary, "validate/summary", default=(1e-6, 1e-15))
    # The physics the goldens were checked against, asserted here too.
    four = summary[summary.model == "four-hemispheres"].set_index("channel")
    assert abs(four.loc["I", "free_rel_error"] + 0.0025) < 1e-4
    assert -0.10 < four.loc["I", "wall_rel_error_far_median"] < -0.09
    assert -0.05 < four.loc["dI_front", "wall_rel_error_far_median"] < -0.045
    assert 0.0 < four.loc["dI_front", "wall_rel_error_near_max"] < 0.25
    assert len(summary) == 4


@pytest.mark.slow
def test_validate_error_map_golden(validated, golden):
    emap = pd.read_csv(validated / "error_map-four-hemispheres-vs-four-hemispheres-exact.csv")
    # Every fourth angle: 17 gaps x 10 angles x 3 channels.
    emap = emap[emap.alpha_deg.isin(np.arange(0, 181, 20))].reset_index(drop=True)
    # Errors in noise sigmas get an absolute tolerance of 1e-6 sigma: where symmetry makes an error zero
    # (dI_front at alpha = 0), what is computed is rounding, 1e-11 sigma, whose digits vary between numpy releases.
    golden.check(emap, "validate/error-map-four-hemispheres", default=(1e-6, 1e-15),
                 tolerances={**SIGMAS, **relative_error_tolerances(emap)})


def test_validate_along_golden(validated, golden):
    along = pd.read_csv(validated / "diagonal-exact" / "along-four-hemispheres.csv")
    golden.check(along.iloc[::50].reset_index(drop=True), "validate/along-diagonal-four-hemispheres",
                 default=(1e-6, 1e-12))
