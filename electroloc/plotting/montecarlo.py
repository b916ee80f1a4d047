"""Monte Carlo figures: RMSE beside the PCRB, and ANEES in its chi-square band."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .style import (
    COLUMN_WIDTH,
    THIN_RUNS,
    _axes_for,
    _log_floor,
    _on_floor,
    _series_styles,
    _spans,
    _styled,
    new_figure,
)


def _mc_series(study) -> list[tuple[Any, str, dict]]:
    """``(run, label, line kwargs)`` for each (observer, init) of a Monte Carlo study, in drawing order."""
    observers: dict[str, int] = {}
    for run in study.runs:
        observers.setdefault(run.spec.name, len(observers))
    first, _ = _mc_window(study)
    t = study.simulation.trajectory.t
    styles = _series_styles([(observers[r.spec.name], r.init) for r in study.runs], max(first - 10, 0), len(t) - 1)
    out = []
    for run, kw in zip(study.runs, styles):
        d0, a0 = run.spec.initial_estimates[run.init]
        out.append((run, f"{run.spec.name} ({run.spec.filter}), init [{d0:g} m, {a0:g} rad]", kw))
    return out


def _runs_text(count: int) -> str:
    return f"{count} live run" + ("" if count == 1 else "s")


def _thin_limit(study) -> int:
    """Live-run counts below this are thin statistics: :data:`THIN_RUNS`, or all the runs if fewer."""
    return min(THIN_RUNS, study.n_runs)


def _mc_window(study) -> tuple[int, np.ndarray]:
    """The first sample any series is live at, and the samples where some series has thin statistics."""
    t = study.simulation.trajectory.t
    first = len(t)
    thin = np.zeros(len(t), dtype=bool)
    limit = _thin_limit(study)
    for run in study.runs:
        live = run.consistency.runs > 0
        if live.any():
            first = min(first, int(np.argmax(live)))
        thin |= live & (run.consistency.runs < limit)
    return first, thin


def _draw_live_runs(ax, study, series) -> None:
    """The number of live runs behind each series' statistics, against time; the thinnest moment labelled."""
    t = study.simulation.trajectory.t
    for run, label, kw in series:
        ax.step(t, run.consistency.runs, where="post", label=label, **{**kw, "marker": None})
    ax.set_ylim(0, study.n_runs * 1.12)
    ax.set_ylabel("live runs")
    _, thin = _mc_window(study)
    if thin.any():
        k = int(np.argmax(thin))
        lowest = min(int(r.consistency.runs[k]) for r in study.runs if r.consistency.runs[k] > 0)
        ax.annotate(f"only {_runs_text(lowest)} at t = {t[k]:.2f} s", (t[k], lowest), xytext=(8, 12),
                    textcoords="offset points", fontsize=5.5,
                    arrowprops={"arrowstyle": "-", "linewidth": 0.5, "color": "0.3"})


def _shade_thin(axes, study) -> None:
    """Hatch, in every panel, the spans where some series has fewer than :func:`_thin_limit` live runs."""
    t = study.simulation.trajectory.t
    _, thin = _mc_window(study)
    for a, b in _spans(thin, t):
        for axis in axes:
            axis.axvspan(a, b, facecolor="none", edgecolor="0.55", hatch="xxxx", linewidth=0, zorder=0)


def _thin_handle(study):
    from matplotlib.patches import Patch

    return Patch(facecolor="none", edgecolor="0.55", hatch="xxxx", linewidth=0), \
        f"fewer than {_thin_limit(study)} live runs"


def _set_mc_xlim(ax, study) -> None:
    t = study.simulation.trajectory.t
    first, _ = _mc_window(study)
    if first < len(t):
        ax.set_xlim(t[max(first - 10, 0)], t[-1])


def _floor_notes(axis, notes: list[tuple[str, str]], floor: float) -> None:
    """Label, above the floor of a log panel, the series drawn on it because they are exactly 0."""
    for k, (text, colour) in enumerate(notes):
        axis.annotate(text, (0.99, floor), xycoords=("axes fraction", "data"), xytext=(0, 2 + 7 * k),
                      textcoords="offset points", ha="right", va="bottom", fontsize=5.5, color=colour)


@_styled
def rmse_figure(study, ax=None):
    """Monte Carlo errors against time: RMSE of ``d`` and ``alpha`` with bands, beside the PCRB.

    One colour per observer, one line style and marker fill per initial
    estimate, widths nested so that coinciding series stay visible: the
    RMSE over the live runs, the band between the 5 % and 95 % quantiles of
    ``|error|`` (shaded) and the square root of the PCRB (the bound
    of the experiment simulated; thin solid). Log scale, zero-safe: an RMSE or a
    quantile of exactly 0 (an estimate that never moves from a correct
    start) is drawn on a floor a decade below the smallest positive value,
    and labelled. The bottom panel is the number of live runs behind each
    statistic; spans where some series has fewer than :data:`THIN_RUNS` are
    hatched in every panel.

    Parameters
    ----------
    study : electroloc.montecarlo.MonteCarloStudy
    ax : sequence of three matplotlib.axes.Axes, optional
        For ``d``, ``alpha`` and the live runs.

    Returns
    -------
    matplotlib.figure.Figure
        Three axes sharing the time axis: RMSE of ``d`` (m), of ``alpha``
        (rad), live runs; the legend is the figure's.
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    t = study.simulation.trajectory.t
    series = _mc_series(study)
    bounds = [(run, kw) for run, _, kw in series if run.init == 0]  # the bound does not depend on the start

    def make():
        fig = new_figure(COLUMN_WIDTH, 4.4 + 0.125 * math.ceil((len(series) + len(bounds) + 2) / 2))
        return fig, fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [1.0, 1.0, 0.45]})

    fig, (ax_d, ax_a, ax_n) = _axes_for(ax, 3, make)
    for axis, key, bound_key, q_key, symbol, unit in (
            (ax_d, "rmse_d", "sqrt_d", "err_d_quantiles", "d", "m"),
            (ax_a, "rmse_alpha", "sqrt_alpha", "err_alpha_quantiles", r"\alpha", "rad")):
        values = []
        for run, _, _ in series:
            live = run.consistency.runs > 0
            values += [getattr(run.consistency, key)[live], getattr(run.consistency, q_key)[live].ravel(),
                       getattr(run.bound, bound_key)]
        floor = _log_floor(values)
        notes = []
        for run, label, kw in series:
            c = run.consistency
            band = getattr(c, q_key)
            axis.fill_between(t, _on_floor(band[:, 0], floor), _on_floor(band[:, -1], floor), color=kw["color"],
                              alpha=0.12, linewidth=0)
            rmse = getattr(c, key)
            axis.plot(t, _on_floor(rmse, floor), label=label, **kw)
            if np.any(rmse[c.runs > 0] == 0):
                notes.append((f"{label}: RMSE = 0, drawn at the floor", kw["color"]))
        for run, kw in bounds:
            axis.plot(t, _on_floor(getattr(run.bound, bound_key), floor), color=kw["color"], linestyle="-",
                      linewidth=0.7, label=f"{run.spec.name}: sqrt(PCRB)")
        _floor_notes(axis, notes, floor)
        if any(np.any(np.isfinite(v) & (v > 0)) for v in map(np.asarray, values)):
            axis.set_yscale("log")
        else:  # a log axis needs a positive value; with no live run there is none
            axis.text(0.5, 0.5, "no live run: the wall was never detected", transform=axis.transAxes,
                      ha="center", va="center", fontsize=6, color="0.35")
        axis.set_ylabel(f"RMSE of ${symbol}$ ({unit})")
    _draw_live_runs(ax_n, study, series)
    _shade_thin([ax_d, ax_a, ax_n], study)
    ax_n.set_xlabel("time $t$ (s)")
    _set_mc_xlim(ax_d, study)
    ax_d.set_title(f"{study.scenario.name}: {study.n_runs} Monte Carlo runs")
    if ax is None:
        handles: list[Any] = [Line2D([], [], **kw) for _, _, kw in series]  # and patches
        labels = [label for _, label, _ in series]
        handles += [Line2D([], [], color=kw["color"], linestyle="-", linewidth=0.7) for _, kw in bounds]
        labels += [f"{run.spec.name}: sqrt(PCRB)" for run, _ in bounds]
        handles.append(Patch(facecolor="0.5", alpha=0.25, linewidth=0))
        labels.append("5-95 % of |error| (shaded)")
        if _mc_window(study)[1].any():
            thin = _thin_handle(study)
            handles.append(thin[0])
            labels.append(thin[1])
        fig.legend(handles, labels, loc="outside lower center", ncol=2, handlelength=2.2, columnspacing=0.8)
    return fig


@_styled
def anees_figure(study, ax=None):
    """Monte Carlo consistency against time: ANEES of each observer with its 95 % chi-square band.

    A consistent filter's ANEES stays inside the band (shaded grey; it
    depends only on the number of live runs, so it widens where few runs
    are live, as just after detection); above it the filter is
    over-confident, below it over-cautious. The dotted line is the state
    dimension, 2, the ANEES's expected value. Log scale, zero-safe. The
    bottom panel is the number of live runs; spans where some series has
    fewer than :data:`THIN_RUNS` are hatched in both panels.

    Parameters
    ----------
    study : electroloc.montecarlo.MonteCarloStudy
    ax : sequence of two matplotlib.axes.Axes, optional
        For the ANEES and the live runs.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the time axis: ANEES (dimensionless), live runs.
    """
    t = study.simulation.trajectory.t
    series = _mc_series(study)

    def make():
        fig = new_figure(COLUMN_WIDTH, 3.3 + 0.125 * math.ceil((len(series) + 3) / 2))
        return fig, fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [1.0, 0.4]})

    fig, (ax_e, ax_n) = _axes_for(ax, 2, make)
    values = []
    for run, _, _ in series:
        c = run.consistency
        live = c.runs > 0
        values += [c.anees[live], c.anees_lower[live], c.anees_upper[live]]
    floor = _log_floor(values)
    # The band depends only on how many runs are live: draw each distinct one
    # once, grey and edged, so that it stays visible where it is thin.
    bands: list[np.ndarray] = []
    for run, _, _ in series:
        c = run.consistency
        if any(np.array_equal(c.runs, b) for b in bands):
            continue
        ax_e.fill_between(t, c.anees_lower, c.anees_upper, color="0.55", alpha=0.35, linewidth=0.6,
                          edgecolor="0.35", label=None if bands else "95 % chi-square band",
                          zorder=1)
        bands.append(c.runs)
    notes = []
    for run, label, kw in series:
        c = run.consistency
        ax_e.plot(t, _on_floor(c.anees, floor), label=label, zorder=2, **kw)
        if np.any(c.anees[c.runs > 0] == 0):
            notes.append((f"{label}: ANEES = 0, drawn at the floor", kw["color"]))
    _floor_notes(ax_e, notes, floor)
    _, thin = _mc_window(study)
    if thin.any():
        # Say where the band is wide because it is over few runs.
        k = int(np.argmax(thin))
        widest = min(series, key=lambda s: s[0].consistency.runs[k] if s[0].consistency.runs[k] > 0 else np.inf)[0]
        ax_e.annotate(f"band wide: {_runs_text(int(widest.consistency.runs[k]))}",
                      (t[k], widest.consistency.anees_lower[k]),
                      xytext=(14, -2), textcoords="offset points", fontsize=5.5, va="center",
                      arrowprops={"arrowstyle": "-", "linewidth": 0.5, "color": "0.3"})
    ax_e.axhline(2.0, color="0.3", linestyle=":", linewidth=0.8, label="state dimension (2)")
    ax_e.set_yscale("log")
    ax_e.set_ylabel("ANEES")
    _draw_live_runs(ax_n, study, series)
    _shade_thin([ax_e, ax_n], study)
    ax_n.set_xlabel("time $t$ (s)")
    _set_mc_xlim(ax_e, study)
    ax_e.set_title(f"{study.scenario.name}: ANEES over {study.n_runs} runs")
    if ax is None:
        handles, labels = ax_e.get_legend_handles_labels()
        if _mc_window(study)[1].any():
            thin = _thin_handle(study)
            handles.append(thin[0])
            labels.append(thin[1])
        fig.legend(handles, labels, loc="outside lower center", ncol=2, handlelength=2.2, columnspacing=0.8)
    return fig
