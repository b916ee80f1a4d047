"""Figures (electroloc.plotting): their axes, lines, bands and labels, on Agg, and no global matplotlib state.

Expected values are computed here from the results the figures draw
(trajectories, covariances, bounds, pairs), not read back from plotting's
own helpers: a band must be the filter's 2 sigma, a wall estimate must lie
d_hat from the robot along psi - alpha_hat, a robot's axis must make the
pair's angle with the wall normal.
"""

from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import replace

import matplotlib
import numpy as np
import pytest
import yaml
from click.testing import CliRunner
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure
from matplotlib.patches import FancyArrowPatch

from conftest import ROOT, SCENARIOS
from electroloc import montecarlo as mc
from electroloc import plotting
from electroloc.cli import main
from electroloc.errors import OutputError
from electroloc.metrics import detection_time
from electroloc.motion import wrap_angle
from electroloc.observability import analyse
from electroloc.observe import observe, run_metrics
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def sims():
    return {n: simulate(load_scenario(SCENARIOS / f"{n}.yaml")) for n in ("slalom", "perpendicular", "diagonal")}


@pytest.fixture(scope="module")
def observations(sims):
    return {n: observe(sims[n]) for n in ("perpendicular", "diagonal")}


@pytest.fixture(scope="module")
def analyses():
    return {n: analyse(load_scenario(SCENARIOS / f"{n}.yaml")) for n in ("slalom", "perpendicular")}


@pytest.fixture(scope="module")
def study(sims):
    return mc.monte_carlo(sims["perpendicular"], 5)


@pytest.fixture(scope="module")
def diagonal_study(sims):
    """Detection spreads over a few samples here, so the first statistics are over few runs."""
    return mc.monte_carlo(sims["diagonal"], 8)


@pytest.fixture(scope="module")
def far_wall(tmp_path_factory):
    """The diagonal test 150 m from the wall: rank 2 throughout, and a useless bound."""
    data = yaml.safe_load((SCENARIOS / "diagonal.yaml").read_text())
    data.update(name="far", duration=2.0, state={"d": 150.0, "alpha": 0.3},
                pose={"x": 0.0, "y": 150.0, "psi": 0.3 - math.pi / 2})
    path = tmp_path_factory.mktemp("far") / "far.yaml"
    path.write_text(yaml.safe_dump(data))
    return analyse(load_scenario(path))


def _lines_with_width(ax, width):
    return [ln for ln in ax.get_lines() if ln.get_linewidth() == width and ln.get_alpha() in (None, 1.0)]


def _text_of(ax):
    return [t.get_text() for t in ax.texts]


# --------------------------------------------------------------- global state
STATE_SCRIPT = r"""
import sys, matplotlib
backend = dict.__getitem__(matplotlib.rcParams, "backend")  # read without resolving it
before = dict(matplotlib.rcParams.copy())
from electroloc import plotting
from electroloc.scenario import load_scenario
from electroloc.simulate import simulate
plotting.save(plotting.paths_figure([simulate(load_scenario(sys.argv[1]))]), f"{sys.argv[2]}/paths.svg")
after = dict(matplotlib.rcParams.copy())
print("changed:", sorted(k for k in before if before[k] != after[k]))
print("backend unchanged:", dict.__getitem__(matplotlib.rcParams, "backend") is backend)
print("pyplot imported:", "matplotlib.pyplot" in sys.modules)
"""


@pytest.mark.slow
def test_importing_and_drawing_in_a_fresh_interpreter_changes_nothing(tmp_path):
    """A fresh interpreter: importing plotting, drawing and saving leave rcParams, the backend and pyplot alone."""
    res = subprocess.run([sys.executable, "-c", STATE_SCRIPT, str(SCENARIOS / "perpendicular.yaml"), str(tmp_path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == ["changed: []", "backend unchanged: True", "pyplot imported: False"]
    assert [p.name for p in tmp_path.iterdir()] == ["paths.svg"]


@pytest.mark.slow
def test_no_figure_uses_pyplot_or_changes_rcparams(monkeypatch, tmp_path, sims, observations, analyses, study):
    """Every figure function, drawn and saved with pyplot made unimportable: rcParams and backend unchanged."""
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)  # any `import matplotlib.pyplot` now fails
    monkeypatch.delattr(matplotlib, "pyplot", raising=False)
    backend = dict.__getitem__(matplotlib.rcParams, "backend")
    before = dict(matplotlib.rcParams.copy())
    figures = [plotting.path_figure(sims["slalom"]), plotting.paths_figure(list(sims.values())),
               plotting.final_walls_figure(list(observations.values())),
               plotting.estimates_figure(observations["diagonal"]), plotting.observability_figure(analyses["slalom"]),
               plotting.indistinguishable_figure(analyses["slalom"]), plotting.rmse_figure(study),
               plotting.anees_figure(study)]
    for k, fig in enumerate(figures):  # each drawn once; every format used
        plotting.save(fig, tmp_path / f"{k}.{('png', 'svg', 'pdf')[k % 3]}")
    after = dict(matplotlib.rcParams.copy())
    assert [k for k in before if before[k] != after[k]] == []
    assert dict.__getitem__(matplotlib.rcParams, "backend") is backend
    assert len(list(tmp_path.iterdir())) == len(figures)


def test_the_house_style_is_local(observations):
    """A caller's own rcParams survive a call, and do not leak into the figure's style."""
    with matplotlib.rc_context({"font.size": 20.0, "axes.grid": False, "lines.linewidth": 5.0}):
        fig = plotting.estimates_figure(observations["diagonal"])
        assert matplotlib.rcParams["font.size"] == 20.0 and matplotlib.rcParams["lines.linewidth"] == 5.0
    ax_d = fig.axes[0]
    assert ax_d.yaxis.label.get_fontsize() == plotting.STYLE["axes.labelsize"] == 7
    assert any(line.get_visible() for line in ax_d.get_xgridlines())  # the house grid, not the caller's
    assert isinstance(fig, Figure) and fig.canvas.__class__.__name__ == "FigureCanvasAgg"


# --------------------------------------------------------------- save
@pytest.mark.slow
@pytest.mark.parametrize("fmt, magic", [("png", PNG_MAGIC), ("svg", b"<?xml"), ("pdf", b"%PDF")])
def test_save_writes_each_format_byte_stably(tmp_path, sims, fmt, magic):
    first = plotting.save(plotting.path_figure(sims["diagonal"]), tmp_path / "a" / f"p.{fmt}")
    second = plotting.save(plotting.path_figure(sims["diagonal"]), tmp_path / "b" / f"p.{fmt}")
    data = first.read_bytes()
    assert data.startswith(magic) and len(data) > 5_000
    assert data == second.read_bytes()  # no date, fixed SVG ids


def test_save_refuses_an_unknown_format(tmp_path, sims):
    with pytest.raises(OutputError, match="figure format 'jpg' is not one of png, svg, pdf"):
        plotting.save(plotting.path_figure(sims["diagonal"]), tmp_path / "p.jpg")
    assert not (tmp_path / "p.jpg").exists()


# --------------------------------------------------------------- ax=
def test_figures_draw_into_the_callers_axes(observations):
    fig = plotting.new_figure(4.0, 5.0)
    assert plotting.estimates_panels(observations["diagonal"]) == 4  # d, alpha and their 2 sigma
    mine = fig.subplots(4, 1)
    out = plotting.estimates_figure(observations["diagonal"], ax=mine)
    assert out is fig and len(fig.axes) == 4
    assert mine[0].get_ylabel() == "wall distance $d$ (m)" and len(mine[1].get_lines()) > 4
    assert mine[2].get_yscale() == "log"
    with pytest.raises(ValueError, match="ax must be 4 matplotlib Axes, got 2"):
        plotting.estimates_figure(observations["diagonal"], ax=mine[:2])


# --------------------------------------------------------------- paths (simulate)
def test_paths_mark_the_head_and_the_times(sims):
    sim = sims["slalom"]
    tr = sim.trajectory
    fig = plotting.path_figure(sim)
    (ax,) = fig.axes
    arrows = [p for p in ax.patches if isinstance(p, FancyArrowPatch)]
    assert len(arrows) == 2  # first and last pose
    for arrow, k in zip(arrows, (0, -1)):
        (x0, y0), (x1, y1) = arrow._posA_posB
        # From the centre towards the head, along the heading, ending beyond the head sphere's centre.
        assert (x0, y0) == pytest.approx((tr.x[k], tr.y[k]))
        assert math.atan2(y1 - y0, x1 - x0) == pytest.approx(float(wrap_angle(tr.psi[k])))
        assert math.hypot(x1 - x0, y1 - y0) > 0.5
    assert _text_of(ax) == ["t = 0 s", f"t = {tr.t[-1]:g} s"]


# --------------------------------------------------------------- paths (observe)
def test_observe_paths_show_where_each_run_put_the_wall(observations):
    obs = observations["diagonal"]
    tr = obs.simulation.trajectory
    fig = plotting.final_walls_figure([observations["perpendicular"], obs])
    assert len(fig.axes) == 2
    ax = fig.axes[1]
    labels = [t.get_text() for t in ax.get_legend().get_texts()]
    ends = {name: run_metrics(obs, name)["converged_to"] for name in obs.runs}
    expected = []
    for name, run in obs.runs.items():
        for i, (d0, a0) in enumerate(run.spec.initial_estimates):
            where = {"true": "truth", "mirror": "mirror", "none": "neither"}[str(ends[name][i])]
            expected.append(f"{name} [{d0:g}, {a0:g}]: {where}")
    assert labels == expected
    assert "Ofk1 [2.5, 0.1]: mirror" in labels  # the paper's test 3 finding, as Table II has it
    centre = np.array([tr.x[-1], tr.y[-1]])
    for (_name, run), segs in zip(obs.runs.items(), ([0, 1], [2, 3])):
        for i, k in zip(range(2), segs):
            line = [ln for ln in ax.get_lines() if ln.get_label() == expected[k]][0]
            (ax_, ay), (bx, by) = np.column_stack([line.get_xdata(), line.get_ydata()])
            d_hat, a_hat = run.result.x[-1, i]
            normal = np.array([math.cos(tr.psi[-1] - a_hat), math.sin(tr.psi[-1] - a_hat)])
            along = np.array([bx - ax_, by - ay])
            assert abs(along @ normal) < 1e-9 * np.linalg.norm(along)  # the wall is perpendicular to the normal
            assert (np.array([ax_, ay]) - centre) @ normal == pytest.approx(d_hat)  # at d_hat from the robot
    # The true wall and the robot's final pose are drawn too; the simulate figure has none of this.
    assert ax.get_title() == f"(b) diagonal, t = {tr.t[-1]:g} s"
    assert len([p for p in ax.patches if isinstance(p, FancyArrowPatch)]) == 2


# --------------------------------------------------------------- estimates
def test_estimates_have_two_sigma_bands_from_detection(observations):
    obs = observations["perpendicular"]
    tr = obs.simulation.trajectory
    fig = plotting.estimates_figure(obs)
    ax_d, ax_a, ax_sd, ax_sa = fig.axes
    assert ax_d.get_ylabel() == "wall distance $d$ (m)" and ax_a.get_ylabel() == r"angle $\alpha$ (rad)"
    assert ax_sa.get_xlabel() == "time $t$ (s)"
    series = [(run, i) for run in obs.runs.values() for i in range(len(run.spec.initial_estimates))]
    for ax, col in ((ax_d, 0), (ax_a, 1)):
        bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
        assert len(bands) == len(series)
        for band, (run, i) in zip(bands, series):
            start = int(run.start[i])
            x = run.result.x[start:, i, col]
            if col == 1:
                x = np.asarray(wrap_angle(x))
            sd = np.sqrt(run.result.P[start:, i, col, col])
            vertices = np.concatenate([p.vertices for p in band.get_paths()])
            assert vertices[:, 0].min() == pytest.approx(tr.t[start])  # nothing before detection
            assert vertices[:, 1].max() == pytest.approx(np.max(x + 2 * sd), rel=1e-9)
            assert vertices[:, 1].min() == pytest.approx(np.min(x - 2 * sd), rel=1e-9)
    # O_fk,1 from alpha_hat = 0 never learns alpha (rank 1): its band stays about +-2 rad. It is clipped to
    # the lines' range (it would flatten them) and its width drawn, with every other, in the log panels below.
    assert ax_a.get_ylim()[1] < 1.0
    for ax, col in ((ax_sd, 0), (ax_sa, 1)):
        assert ax.get_yscale() == "log"
        for line, (run, i) in zip([ln for ln in ax.get_lines() if len(ln.get_xdata()) > 2], series):
            live = run.result.active[:, i]
            np.testing.assert_allclose(line.get_ydata()[live], 2 * np.sqrt(run.result.P[live, i, col, col]))
            assert np.isnan(line.get_ydata()[~live]).all()
    assert max(ln.get_ydata()[-1] for ln in ax_sa.get_lines() if len(ln.get_xdata()) > 2) == pytest.approx(2.0, 1e-3)
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[0] == "truth"
    assert labels[-1] == r"$\pm 2\sigma$ of each estimate, from detection (widths below, log scale)"
    P = obs.runs["Ofk1"].result.P[-1, 0]
    assert 2 * math.sqrt(P[1, 1]) == pytest.approx(2.0, rel=1e-3)  # P_aa never leaves the prior's 1 rad^2
    two_sigma_d = 2 * math.sqrt(P[0, 0])
    assert two_sigma_d < 1e-3  # well under a millimetre: written in micrometres
    assert f"Ofk1, init [2.5 m, 0 rad]; final 2σ {float(f'{two_sigma_d * 1e6:.2g}'):g} µm, 2 rad" in labels


def test_estimates_that_coincide_stay_visible(observations):
    """Series nest (each narrower than the last) and carry markers at different samples."""
    obs = observations["diagonal"]
    fig = plotting.estimates_figure(obs)
    ax_d = fig.axes[0]
    estimates = [ln for ln in ax_d.get_lines() if ln.get_label().startswith("Ofk")]
    assert len(estimates) == 4
    widths = [ln.get_linewidth() for ln in estimates]
    assert widths == sorted(widths, reverse=True) and len(set(widths)) == 4
    assert len({ln.get_markevery()[0] for ln in estimates}) == 4
    assert [ln.get_marker() for ln in estimates] == ["o", "o", "s", "s"]
    assert [ln.get_markerfacecolor() == "white" for ln in estimates] == [False, True, False, True]
    run = obs.runs["Ofk1"]
    np.testing.assert_allclose(estimates[0].get_ydata(), run.result.x[:, 0, 0])
    vertical = sorted(ln.get_xdata()[0] for ln in ax_d.get_lines() if len(ln.get_xdata()) == 2
                      and ln.get_xdata()[0] == ln.get_xdata()[1])
    assert vertical == pytest.approx([float(detection_time(obs.simulation.trajectory.t, r.start[0]))
                                      for r in obs.runs.values()])


# --------------------------------------------------------------- observability
@pytest.mark.slow
def test_observability_draws_proved_symmetries_apart_from_search_pairs(analyses):
    result = analyses["slalom"]
    fig = plotting.observability_figure(result)
    ax_p, ax_r, ax_cd, ax_ca, ax_s = fig.axes
    assert [t.get_text() for t in ax_p.get_yticklabels()] == ["Ofk1 proved", "Ofk1 search", "Ofk2 proved",
                                                              "Ofk2 search"]
    rows = {}
    for c in ax_p.collections:
        y = float(np.mean(c.get_paths()[0].vertices[:, 1]))
        rows.setdefault(round(y), []).append(c)
    pairs = {ob.observer: ob.pairs for ob in result.observers}
    proved = [p for p in pairs["Ofk1"] if p.kind == "symmetry"]
    # Row 0: O_fk,1's proved mirror over [0, 4] s, filled.
    (bar,) = rows[0]
    xs = bar.get_paths()[0].vertices[:, 0]
    assert (xs.min(), xs.max()) == pytest.approx((proved[0].t_start, proved[0].t_end))
    assert bar.get_facecolor()[0][3] > 0.5 and bar.get_hatch() is None
    # Row 1: the search finds the mirror in each of its windows: hatched, unfilled.
    assert len(rows[1]) == len([p for p in pairs["Ofk1"] if p.kind == "search"]) == 4
    assert all(c.get_hatch() == "////" and not np.any(c.get_facecolor()[:, 3]) for c in rows[1])
    # Row 2 empty; row 3: O_fk,2's best-found pair, open (white), with its output gap written in it.
    assert 2 not in rows
    (found,) = rows[3]
    assert found.get_hatch() is None and tuple(found.get_facecolor()[0]) == (1.0, 1.0, 1.0, 1.0)
    gap = [p for p in pairs["Ofk2"] if p.kind == "search"][0].output_gap
    assert f"{gap:.2g}" in _text_of(ax_p) and "none" in _text_of(ax_p)
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert "proved symmetry" in legend and "search only, not proved (output gap, σ)" in legend
    # Rank, then the bounds beside it, then sigma_min.
    for line, ob in zip(ax_r.get_lines(), result.observers):
        np.testing.assert_array_equal(line.get_ydata(), ob.ranks.rank)
    assert ax_cd.get_ylabel() == "CRB on $d$ (m)" and ax_ca.get_ylabel() == r"CRB on $\alpha$ (rad)"
    for ax in (ax_cd, ax_ca, ax_s):
        assert ax.get_yscale() == "log"
    np.testing.assert_array_equal(ax_cd.get_lines()[0].get_ydata(), result.observers[0].fisher.crb_d)
    tolerance = [ln for ln in ax_cd.get_lines() if ln.get_linestyle() == "--"]
    assert [ln.get_ydata()[0] for ln in tolerance] == [result.scenario.convergence.tol_d]


#: What ``axvspan`` draws: a Rectangle from matplotlib 3.9, a Polygon before.
SPAN = (matplotlib.patches.Rectangle, matplotlib.patches.Polygon)


def test_observability_shows_zero_and_infinite_values_on_log_axes(analyses):
    result = analyses["perpendicular"]  # O_fk,1: rank 1, sigma_min = 0, singular FIM
    ofk1 = result.observers[0]
    assert np.all(ofk1.ranks.sigma_min == 0) and np.all(np.isinf(ofk1.fisher.crb_d[np.isfinite(ofk1.fisher.crb_d)
                                                                                      | np.isinf(ofk1.fisher.crb_d)]))
    fig = plotting.observability_figure(result)
    _, ax_r, ax_cd, _, ax_s = fig.axes
    np.testing.assert_array_equal(ax_r.get_lines()[0].get_ydata(), 1)
    floor = ax_s.get_lines()[0].get_ydata()
    assert np.all(floor == floor[0]) and 0 < floor[0] < np.min(ax_s.get_lines()[1].get_ydata())
    assert ax_s.get_ylim()[0] < floor[0]
    assert "Ofk1: $\\sigma_{min}$ = 0, drawn at the floor" in _text_of(ax_s)
    top = ax_cd.get_lines()[0].get_ydata()
    drawn = top[~np.isnan(top)]
    assert np.all(drawn == drawn[0]) and drawn[0] > np.nanmax(ax_cd.get_lines()[1].get_ydata())
    assert "Ofk1: CRB = ∞ (singular), drawn at the top" in _text_of(ax_cd)
    assert ax_cd.get_title(loc="right").startswith("median over the run: Ofk1 ∞, Ofk2 ")
    # The last window runs past the end: no bound there, and the panel says so.
    assert np.isnan(ofk1.fisher.crb_d[-1]) and any(isinstance(p, SPAN) for p in ax_cd.patches)


def test_fig12_far_from_the_wall_keeps_its_ticks_few(far_wall):
    """1 m ticks are for the paper's scale: 150 m (or the valid 10^5 m) away they would be thousands."""
    fig = plotting.indistinguishable_figure(far_wall)
    drawn = [ax for ax in fig.axes if ax.axison]
    assert drawn
    for ax in drawn:
        assert ax.get_xlim()[1] > 100
        assert len(ax.get_xticks()) <= 12 and len(ax.get_yticks()) <= 12


def test_full_rank_far_from_the_wall_shows_its_useless_bound(far_wall):
    """150 m from the wall the rank is 2 throughout, and the figure shows the km-sized bound beside it."""
    assert all(np.all(ob.ranks.rank == 2) for ob in far_wall.observers)
    fig = plotting.observability_figure(far_wall)
    _, ax_r, ax_cd, _, _ = fig.axes
    np.testing.assert_array_equal(ax_r.get_lines()[0].get_ydata(), 2)
    title = ax_cd.get_title(loc="right")
    assert title.startswith("median over the run: Ofk1 ") and title.count(" km") == 2
    crb = np.concatenate([ob.fisher.crb_d[np.isfinite(ob.fisher.crb_d)] for ob in far_wall.observers])
    assert crb.min() > 1e3
    assert ax_cd.get_ylim()[0] < far_wall.scenario.convergence.tol_d < 1e3 < ax_cd.get_ylim()[1]


# --------------------------------------------------------------- Fig. 12
def _start_robots(ax):
    """The two full-strength robots' axes (tail, head) in a Fig. 12 panel, X1 then X2."""
    return [np.column_stack([ln.get_xdata(), ln.get_ydata()]) for ln in _lines_with_width(ax, 3.0)]


def test_fig12_draws_each_pair_as_two_robots_beside_the_wall(analyses):
    result = analyses["slalom"]
    fig = plotting.indistinguishable_figure(result)
    assert len(fig.axes) == 2
    titles = [ax.get_title() for ax in fig.axes]
    assert titles == ["(a) Ofk1: proved symmetry α → −α\nalso found by the search in 4 window(s)",
                      "(b) Ofk2: best-found pair\nof the search only, not proved"]
    pairs = [next(p for p in result.observers[0].pairs if p.kind == "symmetry"),
             next(p for p in result.observers[1].pairs if p.kind == "search")]
    L = result.scenario.params["spacing"]
    for ax, pair in zip(fig.axes, pairs):
        assert ax.get_xlabel() == "distance from the wall (m)" and ax.get_ylabel() == "along the wall (m)"
        robots = _start_robots(ax)
        assert len(robots) == 2
        for (tail, head), (d, alpha) in zip(robots, ((pair.d1, pair.alpha1), (pair.d2, pair.alpha2))):
            centre = 0.5 * (tail + head)
            assert centre[0] == pytest.approx(d)  # the wall is x = 0
            axis = head - tail
            assert np.linalg.norm(axis) == pytest.approx(L)
            # alpha is the angle from the wall normal (-x) to the axis, tail to head.
            assert float(wrap_angle(math.atan2(axis[1], axis[0]) - math.pi)) == pytest.approx(alpha)
        text = [t.get_text() for t in ax.texts]
        assert any(f"output gap {plotting._significant(pair.output_gap)} σ" in s for s in text)
    # The mirror states stay at the same distance from the wall while they move (same inputs).
    x1, x2 = (ln.get_xdata() for ln in _lines_with_width(fig.axes[0], 0.9))
    np.testing.assert_allclose(x1, x2, atol=1e-12)
    assert x1[0] - x1[-1] > 0.4  # and they approach it


def _supxlabel(fig) -> str:
    """The figure's common x label (``Figure.get_supxlabel`` is matplotlib >= 3.8; the floor is 3.7)."""
    if hasattr(fig, "get_supxlabel"):
        return fig.get_supxlabel()
    label = getattr(fig, "_supxlabel", None)
    return "" if label is None else label.get_text()


def test_fig12_names_observers_without_pairs_and_handles_none(analyses):
    result = analyses["perpendicular"]
    fig = plotting.indistinguishable_figure(result)
    assert "no pair for Ofk2" in " ".join(_supxlabel(fig).split())
    assert fig.axes[0].get_title().startswith("(a) Ofk1: proved symmetry α → −α")
    empty = replace(result, observers=tuple(replace(ob, pairs=()) for ob in result.observers))
    fig = plotting.indistinguishable_figure(empty)
    (ax,) = fig.axes
    assert not ax.axison and _text_of(ax) == ["no indistinguishable pair found"]
    assert "no pair for Ofk1, Ofk2" in " ".join(_supxlabel(fig).split())


# --------------------------------------------------------------- Monte Carlo
def _thin(study):
    limit = min(plotting.THIN_RUNS, study.n_runs)
    return np.any([(r.consistency.runs > 0) & (r.consistency.runs < limit) for r in study.runs], axis=0)


def test_rmse_figure_draws_exact_zeros_on_the_floor_and_the_live_runs(study):
    fig = plotting.rmse_figure(study)
    ax_d, ax_a, ax_n = fig.axes
    assert ax_d.get_yscale() == ax_a.get_yscale() == "log" and ax_n.get_ylabel() == "live runs"
    assert ax_d.get_ylabel() == "RMSE of $d$ (m)" and ax_a.get_ylabel() == r"RMSE of $\alpha$ (rad)"
    labels = [f"{r.spec.name} ({r.spec.filter}), init [{r.spec.initial_estimates[r.init][0]:g} m, "
              f"{r.spec.initial_estimates[r.init][1]:g} rad]" for r in study.runs]
    lines = {ln.get_label(): ln for ln in ax_a.get_lines()}
    assert set(labels) <= set(lines) and {"Ofk1: sqrt(PCRB)", "Ofk2: sqrt(PCRB)"} <= set(lines)
    # O_fk,1 from alpha_hat = 0 never moves alpha_hat: its RMSE is exactly 0, drawn on the floor.
    zero = study.runs[0]
    live = zero.consistency.runs > 0
    assert np.all(zero.consistency.rmse_alpha[live] == 0)
    drawn = lines[labels[0]].get_ydata()[live]
    others = np.concatenate([r.consistency.rmse_alpha[r.consistency.runs > 0] for r in study.runs[1:]])
    assert np.all(drawn == drawn[0]) and 0 < drawn[0] < others[others > 0].min() / 5
    assert f"{labels[0]}: RMSE = 0, drawn at the floor" in _text_of(ax_a)
    for run, line in zip(study.runs, ax_n.get_lines()):
        np.testing.assert_array_equal(line.get_ydata(), run.consistency.runs)
    hatched = [p for p in ax_d.patches if p.get_hatch() == "xxxx"]
    assert bool(hatched) == bool(_thin(study).any())
    legend = [t.get_text() for t in fig.legends[0].get_texts()]
    assert legend[:4] == labels and "5-95 % of |error| (shaded)" in legend


@pytest.mark.slow
def test_anees_figure_says_where_its_band_is_over_few_runs(diagonal_study):
    study = diagonal_study
    fig = plotting.anees_figure(study)
    ax_e, ax_n = fig.axes
    assert ax_e.get_ylabel() == "ANEES" and ax_e.get_yscale() == "log"
    distinct = []
    for r in study.runs:
        if not any(np.array_equal(r.consistency.runs, d) for d in distinct):
            distinct.append(r.consistency.runs)
    assert len(ax_e.collections) == len(distinct)
    for run, line in zip(study.runs, [ln for ln in ax_e.get_lines() if ln.get_label().startswith("Ofk")]):
        np.testing.assert_array_equal(line.get_ydata(), run.consistency.anees)
    thin = _thin(study)
    assert thin.any()
    k = int(np.argmax(thin))
    fewest = min(int(r.consistency.runs[k]) for r in study.runs if r.consistency.runs[k] > 0)
    run_text = f"{fewest} live run" + ("" if fewest == 1 else "s")
    assert f"band wide: {run_text}" in _text_of(ax_e)
    assert f"only {run_text} at t = {study.simulation.trajectory.t[k]:.2f} s" in _text_of(ax_n)
    assert "fewer than 8 live runs" in [t.get_text() for t in fig.legends[0].get_texts()]


# --------------------------------------------------------------- --figure-format
@pytest.mark.slow
@pytest.mark.parametrize("command, fmt, figures", [
    (["simulate"], "svg", ["paths", "perpendicular/path"]),
    (["observe"], "pdf", ["paths", "perpendicular/estimates"]),
    (["observe", "--runs", "3"], "svg", ["perpendicular/anees", "perpendicular/rmse"]),
    (["observability"], "svg", ["perpendicular/indistinguishable", "perpendicular/observability"]),
])
def test_cli_figure_format_for_every_command(tmp_path, command, fmt, figures):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, [command[0], str(SCENARIOS / "perpendicular.yaml"), *command[1:], "--out", str(out),
                                    "--figure-format", fmt])
    assert res.exit_code == 0, res.output
    written = sorted(str(p.relative_to(out).with_suffix("")) for p in out.rglob(f"*.{fmt}"))
    assert written == figures
    assert not list(out.rglob("*.png"))
    magic = {"svg": b"<?xml", "pdf": b"%PDF"}[fmt]
    assert all(p.read_bytes().startswith(magic) for p in out.rglob(f"*.{fmt}"))


def test_cli_refuses_an_unknown_figure_format(tmp_path):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, ["simulate", str(SCENARIOS / "perpendicular.yaml"), "--out", str(out),
                                    "--figure-format", "jpg"])
    assert res.exit_code == 2
    assert "Invalid value for '--figure-format': 'jpg' is not one of 'png', 'svg', 'pdf'." in res.output
    assert not out.exists()


@pytest.mark.slow
def test_figures_of_a_wall_never_detected(tmp_path):
    """No detection: no band, no estimated wall, no log axis without a positive value; every figure still saves."""
    data = yaml.safe_load((SCENARIOS / "perpendicular.yaml").read_text())
    data.update(name="never", duration=1.0, state={"d": 10.0, "alpha": 0.0},
                pose={"x": 0.0, "y": 10.0, "psi": -math.pi / 2})
    path = tmp_path / "never.yaml"
    path.write_text(yaml.safe_dump(data))
    sim = simulate(load_scenario(path))
    obs = observe(sim)
    assert not any(run.result.active.any() for run in obs.runs.values())
    fig = plotting.estimates_figure(obs)
    assert all(not c.get_paths() for ax in fig.axes for c in ax.collections)
    assert all(t.get_text().endswith("; never detected") for t in fig.legends[0].get_texts()[1:-1])
    walls = plotting.final_walls_figure([obs])
    assert [t.get_text() for t in walls.axes[0].get_legend().get_texts()] == [
        "Ofk1 [2.5, 0]: never detected", "Ofk1 [2.5, 0.1]: never detected",
        "Ofk2 [2.5, 0]: never detected", "Ofk2 [2.5, 0.1]: never detected"]
    rmse = plotting.rmse_figure(mc.monte_carlo(sim, 2))
    assert (rmse.axes[0].get_yscale() == "linear"
            and "no live run: the wall was never detected" in _text_of(rmse.axes[0]))
    for k, figure in enumerate((fig, walls, rmse)):
        assert plotting.save(figure, tmp_path / f"{k}.png").read_bytes()[:8] == PNG_MAGIC
