"""Shared fixtures: golden-file comparison and paths.

Golden files live in ``tests/golden/`` as CSV written by the code. Compare a
DataFrame with :func:`golden` and explicit per-column tolerances. To
regenerate after an intended change, run::

    python -m pytest --update-goldens

which rewrites every golden it touches and fails those tests once, so that a
person reviews ``git diff tests/golden`` before committing. A golden file is
never edited by hand.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parent.parent
GOLDEN_DIR = Path(__file__).resolve().parent / "golden"
SCENARIOS = ROOT / "scenarios"
PAPER_SCENARIOS = ("slalom", "perpendicular", "diagonal")


def pytest_addoption(parser):
    parser.addoption(
        "--update-goldens",
        action="store_true",
        default=False,
        help="Rewrite the golden CSVs in tests/golden from the current code; the affected tests fail once for review.",
    )


class Golden:
    """Compare DataFrames with stored golden CSVs, with per-column tolerances."""

    def __init__(self, update: bool):
        self.update = update

    def check(
        self,
        frame: pd.DataFrame,
        name: str,
        tolerances: Mapping[str, tuple[float, float]] | None = None,
        default: tuple[float, float] = (1e-9, 0.0),
    ) -> None:
        """Assert ``frame`` matches ``tests/golden/<name>.csv``.

        Parameters
        ----------
        frame : DataFrame
            What the code produced now.
        name : str
            Golden file name without ``.csv`` (may contain ``/``).
        tolerances : mapping column -> (rtol, atol)
            Numeric tolerances per column; other numeric columns use
            ``default``. ``atol`` may be an array, one value per row (an
            uncertainty that varies along the table). Text columns must match exactly; empty cells must be
            empty in both.
        """
        path = GOLDEN_DIR / f"{name}.csv"
        if self.update:
            path.parent.mkdir(parents=True, exist_ok=True)
            frame.to_csv(path, index=False, float_format="%.12g", lineterminator="\n")
            pytest.fail(f"golden {path.relative_to(ROOT)} rewritten; review `git diff` and run the tests again")
        if not path.exists():
            pytest.fail(f"golden {path.relative_to(ROOT)} is missing; "
                        "create it with `python -m pytest --update-goldens`")
        expected = pd.read_csv(path)
        actual = pd.read_csv(pd.io.common.StringIO(frame.to_csv(index=False, float_format="%.12g")))
        assert list(actual.columns) == list(expected.columns), f"{name}: columns differ"
        assert len(actual) == len(expected), f"{name}: {len(actual)} rows, golden has {len(expected)}"
        tolerances = dict(tolerances or {})
        unknown = set(tolerances) - set(expected.columns)
        assert not unknown, f"tolerances name unknown columns {unknown}"
        for col in expected.columns:
            e, a = expected[col], actual[col]
            assert (e.isna() == a.isna()).all(), (f"{name}.{col}: empty cells differ at rows "
                                                  f"{list(np.flatnonzero(e.isna() != a.isna()))[:5]}")
            present = ~e.isna().to_numpy()
            e, a = e[~e.isna()], a[~a.isna()]
            if pd.api.types.is_numeric_dtype(e) and pd.api.types.is_numeric_dtype(a):
                rtol, atol = tolerances.get(col, default)
                if not np.isscalar(atol):
                    atol = np.asarray(atol, dtype=float)[present]
                ok = np.isclose(a.to_numpy(float), e.to_numpy(float), rtol=rtol, atol=atol)
                if not ok.all():
                    i = int(np.flatnonzero(~ok)[0])
                    raise AssertionError(
                        f"{name}.{col}: {int((~ok).sum())} values outside rtol={rtol}, "
                        f"atol={atol if np.isscalar(atol) else atol[i]}; "
                        f"first at row {e.index[i]}: got {a.iloc[i]!r}, golden {e.iloc[i]!r}"
                    )
            else:
                assert (a.astype(str).to_numpy() == e.astype(str).to_numpy()).all(), f"{name}.{col}: text differs"


@pytest.fixture
def golden(request) -> Golden:
    """The golden-file checker; ``--update-goldens`` makes it rewrite instead."""
    return Golden(request.config.getoption("--update-goldens"))


@pytest.fixture
def paper_scenario():
    """Path of a shipped paper scenario by name."""
    return lambda name: SCENARIOS / f"{name}.yaml"
