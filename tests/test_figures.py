"""Every figure kind through the layout checks of tests/_figures.py, on small data.

The checks catch what a reader of the saved figures saw (issue #21):
overlapping tick labels (the calibration's log axis), titles running off
the image (the error map's), a run off the scale that sets the range and
flattens the others (the aquarium's uncalibrated observer at 45 m),
2 sigma bands too thin to see, and channels labelled otherwise than the
CSV files call them.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import electroloc
from _figures import (
    channel_names_missing,
    label_overlaps,
    label_texts,
    names,
    range_hogs,
    texts_outside,
    tick_label_overlaps,
)
from _tiny import PHYS, TINY, TINY_YAML, use_exact_cache
from conftest import ROOT, SCENARIOS
from electroloc import montecarlo as mc
from electroloc import plotting
from electroloc.calibration import calibrate
from electroloc.estimate import estimate
from electroloc.logs import read_log
from electroloc.observability import analyse
from electroloc.observe import observe
from electroloc.plugins import load_sensor
from electroloc.scenario import load_config, load_scenario, override
from electroloc.sweep.figures import heatmap_figure, line_figure
from electroloc.sweep.spec import FigureSpec
from electroloc.validate import error_along, error_map

AQUARIUM = ROOT / "examples" / "aquarium"
FOUR = ("I", "dI_front", "dI_rear")


def assert_laid_out(fig):
    """No overlapping tick labels or labels, nothing off the figure."""
    assert tick_label_overlaps(fig) == []
    assert label_overlaps(fig) == []
    assert texts_outside(fig) == []


# ------------------------------------------------------------------ data
@pytest.fixture(scope="module")
def diagonal():
    return electroloc.simulate(override(load_scenario(SCENARIOS / "diagonal.yaml"), {"dt": 0.02}))


@pytest.fixture(scope="module")
def observation(diagonal):
    return observe(diagonal)


@pytest.fixture(scope="module")
def aquarium():
    """The aquarium bench: a calibrated observer near the wall, the uncalibrated one 45 m away."""
    cfg = load_config(AQUARIUM / "config.yaml")
    model = load_sensor("two-spheres")
    free = float(cfg.observers[0].bound_sensor().free_values()[0])
    log = read_log(AQUARIUM / "bench-log.csv", "two-spheres", model.channels, free, model.detection)
    return estimate(log, cfg)


def _four_hemispheres_log(tmp_path):
    path = tmp_path / "four.yaml"
    path.write_text("name: four\nduration: 6.0\ndt: 0.02\nseed: 4\nstate: {d: 3.0, alpha: 0.4}\n"
                    "inputs: {V: 0.4, psi_dot: 0.2}\nnoise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}\n"
                    "truth: {four-hemispheres: {model: four-hemispheres, gain: {I: 1.02, dI_front: 0.98, "
                    "dI_rear: 1.01}, offset: {I: 2.0e-7}}}\nsensors: [four-hemispheres]\n"
                    "observers:\n  - {name: F, sensor: four-hemispheres, initial_estimates: [[2.5, 0.1]]}\n")
    sc = load_scenario(path)
    return electroloc.simulate(sc).log("four-hemispheres"), sc


# ------------------------------------------------------------------ paths
@pytest.mark.slow
def test_paths_are_laid_out(diagonal):
    for fig in (plotting.path_figure(diagonal), plotting.paths_figure([diagonal, diagonal])):
        assert_laid_out(fig)


def test_final_walls_are_laid_out(observation):
    assert_laid_out(plotting.final_walls_figure([observation]))


# ------------------------------------------------------------------ estimates
def _estimate_lines(ax, name):
    return [ln for ln in ax.get_lines() if ln.get_label().startswith(name)]


@pytest.mark.slow
def test_estimates_are_laid_out_and_no_run_sets_the_range(observation):
    fig = plotting.estimates_figure(observation)
    assert_laid_out(fig)
    for ax in fig.axes[:-2]:  # the 2 sigma panels are log: every width shows there, a flat one too
        assert range_hogs(ax) == []


@pytest.mark.slow
def test_an_observer_off_the_scale_gets_its_own_panel(aquarium):
    """The uncalibrated observer (about 45 m) is drawn apart: the calibrated one and the truth fill their panel."""
    fig = plotting.estimates_figure(aquarium)
    assert_laid_out(fig)
    assert len(fig.axes) == 5  # d near the wall, d off the scale, alpha, and the two 2 sigma panels
    for ax in fig.axes[:-2]:
        assert range_hogs(ax) == []
    near, far = fig.axes[0], fig.axes[1]
    assert _estimate_lines(near, "Ofk1,") and not _estimate_lines(near, "Ofk1-raw")
    assert _estimate_lines(far, "Ofk1-raw") and not _estimate_lines(far, "Ofk1,")
    assert near.get_ylim()[1] < 5.0 < 40.0 < far.get_ylim()[0]
    assert "off the scale" in far.get_title()


def test_distance_scales_put_a_run_off_the_scale_apart():
    near, far = np.linspace(1.0, 2.5, 20), np.linspace(43.0, 48.0, 20)
    truth = np.linspace(0.9, 3.5, 20)
    assert plotting.distance_scales(truth, {"A": [near], "B": [far, far + 1]}) == [["A"], ["B"]]
    assert plotting.distance_scales(truth, {"A": [near], "B": [near + 0.5]}) == [["A", "B"]]
    # Without a truth, the lowest scale comes first; one never detected (nothing to place) joins the first.
    assert plotting.distance_scales(None, {"B": [far], "A": [near], "C": [np.zeros(0)]}) == [["A", "C"], ["B"]]
    assert plotting.distance_scales(None, {"A": [np.zeros(0)]}) == [["A"]]
    # A truth far out, the observers near: the truth's panel is first, the estimates below it.
    assert plotting.distance_scales(far, {"A": [near]}) == [[], ["A"]]


def test_two_sigma_is_drawn_where_it_can_be_seen(aquarium, observation):
    """The bands are millimetres wide beside metres: 2 sigma gets log panels of its own, per estimate."""
    for result in (aquarium, observation):
        fig = plotting.estimates_figure(result)
        sigma_d, sigma_a = fig.axes[-2:]
        assert sigma_d.get_yscale() == sigma_a.get_yscale() == "log"
        assert names(sigma_d.get_ylabel(), "P_dd") and names(sigma_a.get_ylabel(), "P_aa")
        series = [(run, i) for run in result.runs.values() for i in range(len(run.spec.initial_estimates))]
        lines = [ln for ln in sigma_d.get_lines() if len(ln.get_xdata()) > 2]
        assert len(lines) == len(series)
        for line, (run, i) in zip(lines, series):
            live = run.result.active[:, i]
            expected = np.where(live, 2 * np.sqrt(run.result.P[:, i, 0, 0]), np.nan)
            np.testing.assert_allclose(line.get_ydata(), expected, rtol=1e-12)
        # The smallest final 2 sigma is inside the panel, not on its floor.
        low = min(float(2 * np.sqrt(run.result.P[-1, i, 0, 0])) for run, i in series if run.result.active[-1, i])
        assert sigma_d.get_ylim()[0] < low


# ------------------------------------------------------------------ observability
@pytest.fixture(scope="module")
def analysis():
    return analyse(override(load_scenario(SCENARIOS / "perpendicular.yaml"), {"dt": 0.02}))


@pytest.mark.slow
def test_observability_figures_are_laid_out(analysis):
    # No range check: O_fk,1's infinite bound and zero sigma_min are drawn flat on the ceiling and floor.
    assert_laid_out(plotting.observability_figure(analysis))
    assert_laid_out(plotting.indistinguishable_figure(analysis))


# ------------------------------------------------------------------ Monte Carlo
@pytest.mark.slow
def test_monte_carlo_figures_are_laid_out(diagonal):
    study = mc.monte_carlo(diagonal, 4)
    for fig in (plotting.rmse_figure(study), plotting.anees_figure(study)):
        assert_laid_out(fig)
        for ax in fig.axes:
            assert range_hogs(ax) == []


# ------------------------------------------------------------------ calibration
@pytest.mark.slow
def test_the_aquarium_calibration_is_laid_out():
    """The log axis of distance spans less than a decade: its minor labels must not overlap."""
    cfg = load_config(AQUARIUM / "config.yaml", sensor="two-spheres")
    log = read_log(AQUARIUM / "calibration-log.csv", "two-spheres", ("I",))
    fig = plotting.calibration_figure(calibrate(log, cfg, "two-spheres", ("gain", "offset")))
    assert_laid_out(fig)
    assert channel_names_missing(fig, ("I",)) == []


@pytest.mark.slow
def test_calibration_labels_name_the_csv_channels(tmp_path):
    log, sc = _four_hemispheres_log(tmp_path)
    cal = calibrate(log, sc, "four-hemispheres", ("gain", "offset"))
    fig = plotting.calibration_figure(cal)
    assert_laid_out(fig)
    assert channel_names_missing(fig, FOUR) == []
    for j, c in enumerate(FOUR):  # each row's labels name its own channel
        assert all(names(fig.axes[3 * j + k].get_ylabel(), c) for k in (0, 1))
        assert names(fig.axes[3 * j + 2].get_xlabel(), c)


# ------------------------------------------------------------------ validation
@pytest.fixture
def exact(monkeypatch, tmp_path):
    use_exact_cache(monkeypatch, tmp_path)


@pytest.mark.slow
def test_the_error_map_is_laid_out_and_names_the_channels(exact):
    emap = error_map("four-hemispheres", "four-hemispheres-exact", {**PHYS, **TINY}, {c: 1e-8 for c in FOUR},
                     tuple(np.geomspace(1.0, 80.0, 12)), tuple(np.linspace(0.0, 180.0, 13)))
    fig = plotting.error_map_figure(emap)
    assert_laid_out(fig)
    assert channel_names_missing(fig, FOUR) == []
    # The symmetric log colour bars read as numbers: no "-10^0" for -1.
    bars = [a for a in fig.axes if a.get_label() == "<colorbar>"]
    labels = [t.get_text() for a in bars for t in a.get_yticklabels()]
    assert labels and not [t for t in labels if "^{0}" in t or "10^" in t and t.startswith(("−", "-"))]


@pytest.mark.slow
def test_a_one_channel_error_map_keeps_its_title_on_the_figure():
    """One channel is a column wide: the long title wraps rather than run off it."""
    emap = error_map("two-spheres", "point-charge", PHYS, {"I": 1e-10}, tuple(np.geomspace(0.5, 80.0, 10)),
                     tuple(np.linspace(0.0, 180.0, 7)))
    fig = plotting.error_map_figure(emap)
    assert fig.get_figwidth() == plotting.COLUMN_WIDTH
    assert_laid_out(fig)
    assert channel_names_missing(fig, ("I",)) == []


@pytest.mark.slow
def test_the_errors_along_a_run_are_laid_out_and_name_the_channels(exact, tmp_path):
    path = tmp_path / "along.yaml"
    path.write_text("name: diagonal-exact\nduration: 3.0\ndt: 0.1\nstate: {d: 2.0, alpha: 0.5}\ninputs: {V: 0.3}\n"
                    "noise: {I: 1.0e-8, dI_front: 1.0e-8, dI_rear: 1.0e-8}\nsensors: [four-hemispheres]\n"
                    f"sensor_parameters:\n  four-hemispheres-exact: {TINY_YAML}\n"
                    "truth: {four-hemispheres: four-hemispheres-exact}\n"
                    "observers:\n  - {name: O, sensor: four-hemispheres, initial_estimates: [[1.5, 0.1]]}\n")
    along = error_along(load_scenario(path), "four-hemispheres", "four-hemispheres", "four-hemispheres-exact")
    fig = plotting.along_figure(along)
    assert_laid_out(fig)
    assert channel_names_missing(fig, FOUR) == []
    labels = [t.get_text() for ax in fig.axes for t in ax.get_yticklabels()]
    assert not [t for t in labels if "10^{0}" in t]


# ------------------------------------------------------------------ sweeps
@pytest.mark.slow
def test_sweep_figures_are_laid_out():
    from test_sweep import _synthetic

    result = _synthetic([[1.0, 2.0], [0.01, 0.02, 0.03], [1.0, 2.0]])
    assert_laid_out(heatmap_figure(result, FigureSpec("radius", "spacing", ("share_true",), {"tension": 2.0}),
                                   "share_true"))
    line = line_figure(result, FigureSpec("spacing", None, ("share_true",)), "share_true")
    assert_laid_out(line)


# ------------------------------------------------------------------ the checks themselves
def test_the_checks_see_what_they_look_for():
    """Each check finds the defect it names on a figure made to have it, and nothing on a clean one."""
    fig = plotting.new_figure(2.0, 1.5)
    ax = fig.add_subplot()
    ax.plot([0, 1, 2], [1.0, 1.5, 2.0], color="C0")
    ax.plot([0, 1, 2], [40.0, 45.0, 44.0], color="C1")
    assert tick_label_overlaps(fig) == [] and texts_outside(fig) == []
    assert range_hogs(ax)  # either squeezes the other
    ax.lines[1].set_ydata([1.2, 1.9, 1.7])
    ax.relim()
    ax.autoscale_view()
    assert range_hogs(ax) == []
    ax.set_xticks([0.0, 0.01], ["a long label", "another long label"])
    ax.set_title("a title far longer than the figure is wide, by a good margin")
    ax.set_ylabel("$I_{f,r} - I_{f,l}$ (A)")
    assert tick_label_overlaps(fig) and texts_outside(fig)
    assert label_overlaps(fig) == []
    ax.set_xlabel("a label running into the title")
    ax.xaxis.set_label_coords(0.5, 1.05)
    assert label_overlaps(fig)
    assert channel_names_missing(fig, ("dI_front",)) == ["no label names 'dI_front'",
                                                         "'$I_{f,r} - I_{f,l}$ (A)' names no channel by its column"]
    assert "$I_{f,r} - I_{f,l}$ (A)" in label_texts(fig)
    assert not math.isnan(ax.get_ylim()[0])
