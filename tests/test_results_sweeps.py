"""The sweep findings of docs/results.md are the committed sweep tables' numbers.

Each claim is recomputed from ``docs/sweeps/<name>/sweep.csv`` and
docs/results.md must state it as written here; a regenerated sweep that
moves a number fails this test until docs/results.md is brought up to date.
"""

from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = (ROOT / "docs" / "results.md").read_text(encoding="utf-8")
_START = RESULTS.index("## Design studies: sweeps")
_END = RESULTS.find("\n## ", _START + 1)  # the next section, or the end of the page
SECTION = RESULTS[_START:_END if _END != -1 else len(RESULTS)]
TEXT = " ".join(SECTION.split())


def table(name):
    return pd.read_csv(ROOT / "docs" / "sweeps" / name / "sweep.csv")


def pick(frame, **where):
    rows = frame
    for key, value in where.items():
        key = key.replace("__", ".")
        rows = (rows[(rows[key] - value).abs() <= 1e-9 * abs(value)] if isinstance(value, float)
                else rows[rows[key] == value])
    assert len(rows) == 1, where
    return rows.iloc[0]


def pct(x):
    return f"{100 * x:.1f}".rstrip("0").rstrip(".") + " %"


NT = table("diagonal-noise-threshold")
SN = table("diagonal-spacing-noise")


def nt(noise, thr, obs, alpha):
    return pick(NT, noise=noise, detection__threshold=thr, observer=obs, init_alpha=alpha)


def sn(spacing, noise, obs, alpha):
    return pick(SN, spacing=spacing, noise=noise, observer=obs, init_alpha=alpha)


def test_paper_setting():
    assert nt(1e-8, 8e-4, "Ofk2", 0.1).share_true == 1 and nt(1e-8, 8e-4, "Ofk2", -0.1).share_true == 1
    assert nt(1e-8, 8e-4, "Ofk1", -0.1).share_true == 1
    assert nt(1e-8, 8e-4, "Ofk1", 0.1).share_true == 0 and nt(1e-8, 8e-4, "Ofk1", 0.1).share_mirror == 1
    assert "O_fk,2 reaches the truth in 100 % of runs from both initial estimates" in TEXT


def test_where_ofk2_breaks():
    low = [nt(n, t, "Ofk2", a).share_true for n in NT.noise.unique() if n <= 1.0000001e-7
           for t in (4e-4, 8e-4) for a in (0.1, -0.1)]
    assert min(low) >= 0.997 and "99.7 % or more" in TEXT
    claims = [(3.1622776601683795e-07, 0.1), (3.1622776601683795e-07, -0.1), (1e-6, 0.1), (1e-6, -0.1)]
    values = [pct(nt(n, 8e-4, "Ofk2", a).share_true) for n, a in claims]
    assert f"falls to {values[0]} (+0.1 rad) and {values[1]} (-0.1 rad)" in TEXT
    assert f"at 1e-6 A to {values[2]} and {values[3]}" in TEXT


def test_false_detections():
    ofk2 = NT[NT.observer == "Ofk2"]
    assert ofk2[ofk2.noise <= 1.0000001e-7].share_false_detection.max() == 0
    assert (f"at 3.16e-7 A, {pct(nt(3.1622776601683795e-07, 4e-4, 'Ofk2', 0.1).share_false_detection)} "
            "at threshold 4e-4") in TEXT
    row = {t: nt(1e-6, t, "Ofk2", 0.1) for t in (4e-4, 8e-4, 1.6e-3, 3.2e-3)}
    assert row[4e-4].share_false_detection == 1 and row[8e-4].share_false_detection == 1
    assert (f"median detection {row[4e-4].detection_time_median:.2f} s "
            f"and {row[8e-4].detection_time_median:.2f} s") in TEXT
    assert f"{pct(row[1.6e-3].share_false_detection)} at 1.6e-3 and none at 3.2e-3" in TEXT
    assert row[3.2e-3].share_false_detection == 0
    first = nt(1e-6, 2e-4, "Ofk2", 0.1)
    assert first.detection_time_median == 0 and first.share_false_detection == 0


def test_late_detection():
    a, b = nt(1e-8, 1.6e-3, "Ofk2", -0.1), nt(1e-8, 8e-4, "Ofk2", -0.1)
    assert f"({a.detection_time_median:.2f} s against {b.detection_time_median:.2f} s at 1e-8 A)" in TEXT
    assert f"{a.detection_time_median - b.detection_time_median:.1f} s later" in TEXT
    for n in (1e-9, 3.1622776601683795e-09, 1e-8):
        assert nt(n, 1.6e-3, "Ofk2", -0.1).share_true == 0
        assert nt(n, 1.6e-3, "Ofk2", 0.1).share_true >= 0.999


def test_spacing():
    times = [f"{sn(L, 1e-8, 'Ofk2', 0.1).detection_time_median:.2f}" for L in (0.5, 0.75, 1.0, 1.25, 1.5)]
    assert f"{times[0]}, {times[1]}, {times[2]}, {times[3]} and {times[4]} s" in TEXT
    for L in (1.0, 1.25, 1.5):
        for n in (1e-9, 3.1622776601683795e-09, 1e-8):
            assert sn(L, n, "Ofk2", 0.1).share_true == 1 and sn(L, n, "Ofk2", -0.1).share_true == 1
    plus = [pct(sn(0.75, n, "Ofk2", 0.1).share_true) for n in (1e-9, 3.1622776601683795e-09, 1e-8)]
    assert f"only {plus[0]}, {plus[1]} and {plus[2]} of the time" in TEXT
    assert min(sn(0.75, n, "Ofk2", -0.1).share_true for n in (1e-9, 3.1622776601683795e-09, 1e-8)) >= 0.997
    assert all(sn(0.5, n, "Ofk2", a).share_true == 0 for n in (1e-9, 3.1622776601683795e-09, 1e-8) for a in (0.1, -0.1))
    worst = SN[(SN.noise == 1e-6) & (SN.observer == "Ofk2")]
    assert (f"({pct(worst.share_true.min())[:-2]}-{pct(worst.share_true.max())}) "
            f"with {pct(worst.share_false_detection.min())} false") in TEXT


@pytest.mark.parametrize("name", ["diagonal-noise-threshold", "diagonal-spacing-noise"])
def test_linked_maps_exist(name):
    # docs/results.md links the map relative to docs/ (tests/test_docs.py checks that the file exists).
    assert f"](sweeps/{name}/maps/share_true-" in SECTION


def test_wall_signal_at_the_first_sample():
    import numpy as np

    import electroloc

    sim = electroloc.simulate(electroloc.load_scenario(ROOT / "scenarios" / "diagonal.yaml"))
    m = sim.measurements["two-spheres"]
    free = float(np.asarray(m.free_values)[0])
    rel = abs(m.clean[0, 0] - free) / abs(free)
    assert 0.5 * 2e-4 < rel < 2e-4
    assert (f"wall's own signal there, {rel:.2e}".replace("e-04", "e-4")
            + " of the free current, is over half the threshold") in TEXT
