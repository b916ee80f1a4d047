"""Figs. 9-11: the estimates of ``d`` and ``alpha`` against time, with their 2 sigma bands."""

from __future__ import annotations

import math

import numpy as np

from ..metrics import detection_time
from ..motion import wrap_angle
from .style import COLUMN_WIDTH, _axes_for, _format_length, _series_styles, _styled, new_figure


def _angle_line(alpha: np.ndarray) -> np.ndarray:
    """``alpha`` wrapped into ``(-pi, pi]``, with a gap (NaN) where it wraps, for plotting."""

    wrapped = np.array(wrap_angle(alpha), dtype=np.float64)
    jumps = np.flatnonzero(np.abs(np.diff(wrapped)) > np.pi)
    wrapped[jumps + 1] = np.nan
    return wrapped


#: A run is drawn in a panel of its own when, beside the others, it would
#: leave them less than one part in this of the panel's height.
OFF_SCALE = 4.0


def _lives(x: np.ndarray, live: np.ndarray) -> np.ndarray:
    """Where an estimate lives: its values from detection on, or its initial value if never detected."""
    values = x[live] if live.any() else x[:1]
    return values[np.isfinite(values)]


def distance_scales(d_true, d_hats: dict[str, list[np.ndarray]]) -> list[list[str]]:
    """Observers grouped by the scale of their ``d``, the truth's group first: one ``d`` panel per group.

    Each observer's range is where its estimates live (from detection on),
    the truth's its whole run. Ranges are taken in order of their lower
    end and merged while the merged span stays within :data:`OFF_SCALE`
    times the larger of the two (or a floor of 5 % of the distance), so
    that an uncalibrated observer placing the wall at 45 m beside a truth
    of 2 m gets its own panel and flattens nothing.

    Parameters
    ----------
    d_true : numpy.ndarray or None, m
    d_hats : dict
        Observer name to the values (m) where its estimates live.

    Returns
    -------
    list of list of str
        Observer names per panel; the truth belongs to the first.
    """
    values: list[tuple[str | None, np.ndarray]] = []
    if d_true is not None:
        values.append((None, np.asarray(d_true, dtype=np.float64)))
    values += [(name, np.concatenate(v)) for name, v in d_hats.items() if sum(len(a) for a in v)]
    ranges = sorted(((k, float(np.nanmin(v)), float(np.nanmax(v))) for k, v in values if np.isfinite(v).any()),
                    key=lambda r: (r[1], r[2]))
    groups: list[tuple[list, float, float]] = []
    for key, lo, hi in ranges:
        if groups:
            keys, glo, ghi = groups[-1]
            floor = 0.05 * max(abs(ghi), abs(hi), 1e-3)
            if max(ghi, hi) - min(glo, lo) <= OFF_SCALE * max(ghi - glo, hi - lo, floor):
                groups[-1] = (keys + [key], min(glo, lo), max(ghi, hi))
                continue
        groups.append(([key], lo, hi))
    if not groups:  # nothing finite to place: one panel, for whatever is drawn
        return [list(d_hats)]
    panels = [[k for k in keys if k is not None] for keys, _, _ in groups]
    first = next((n for n, (keys, _, _) in enumerate(groups) if None in keys), 0)
    panels.insert(0, panels.pop(first))
    seen = {k for p in panels for k in p}
    panels[0] += [name for name in d_hats if name not in seen]  # never drawn anywhere else: never detected
    return panels


def _series_of(observation):
    return [(n, name, run, i) for n, (name, run) in enumerate(observation.runs.items())
            for i in range(len(run.spec.initial_estimates))]


def estimates_panels(observation) -> int:
    """How many axes :func:`estimates_figure` draws into: the ``d`` panels, ``alpha``, and the two 2 sigma panels."""
    return len(_scales(observation)) + 3


def _truth(observation):
    if hasattr(observation, "simulation"):  # an Observation: the simulated truth
        tr = observation.simulation.trajectory
        return tr.t, tr.d, tr.alpha
    log = observation.log  # an Estimation on a log: the truth only if the log has it
    return (log.t, log.d, log.alpha) if log.has_truth else (log.t, None, None)


def _scales(observation) -> list[list[str]]:
    _, d_true, _ = _truth(observation)
    d_hats: dict[str, list[np.ndarray]] = {}
    for _, name, run, i in _series_of(observation):
        d_hats.setdefault(name, []).append(_lives(run.result.x[:, i, 0], run.result.active[:, i]))
    return distance_scales(d_true, d_hats)


@_styled
def estimates_figure(observation, ax=None):
    """Figs. 9-11: ``d`` and ``alpha`` against time, the truth and every estimate with its +-2 sigma band.

    One colour per observer, one line style per initial estimate, the truth
    thin black on top; series are drawn widest first, so estimates that
    coincide (a shared start before detection, two observers that agree)
    show as nested stripes. The shaded band of each estimate is its
    filter's ``+-2 sqrt(P)`` from detection on (before it the estimate is
    the initial one and ``P`` the prior ``P0``). A vertical line marks
    each observer's detection time, and for a non-zero ``alpha`` the
    mirror ``-alpha`` is drawn thin grey, the state O_fk,1 cannot tell
    from the truth without yaw.

    An observer whose ``d`` lives on another scale than the truth's (an
    uncalibrated sensor placing the wall at 45 m beside a truth of 2 m;
    :func:`distance_scales`) is drawn in a ``d`` panel of its own below,
    so that it flattens nobody. The ranges are set by the lines; a band
    too wide for them is clipped, and its width read below: two log panels
    give each estimate's ``2 sqrt(P_dd)`` and ``2 sqrt(P_aa)`` from
    detection on, the band's width at any scale (a band of millimetres is
    thinner than the line beside metres).

    Parameters
    ----------
    observation : electroloc.observe.Observation or electroloc.estimate.Estimation
    ax : sequence of matplotlib.axes.Axes, optional
        :func:`estimates_panels` of them: the ``d`` panels (the truth's
        first), ``alpha``, the 2 sigma of ``d`` and of ``alpha``.

    Returns
    -------
    matplotlib.figure.Figure
        Axes sharing the time axis: ``d`` (m), one per scale, ``alpha``
        (rad), ``2 sqrt(P_dd)`` (m) and ``2 sqrt(P_aa)`` (rad), both log;
        the legend is the figure's.
    """
    from matplotlib.patches import Patch


    t, d_true, a_true = _truth(observation)
    sc = observation.scenario
    series = _series_of(observation)
    scales = _scales(observation)
    panel_of = {name: k for k, names in enumerate(scales) for name in names}

    def make():
        fig = new_figure(COLUMN_WIDTH, 4.6 + 0.9 * (len(scales) - 1) + 0.125 * (len(series) + 3))
        ratios = [1.0] + [0.7] * (len(scales) - 1) + [1.0, 0.6, 0.6]
        return fig, fig.subplots(len(ratios), 1, sharex=True, gridspec_kw={"height_ratios": ratios})

    fig, axes = _axes_for(ax, len(scales) + 3, make)
    d_axes, ax_a, ax_sd, ax_sa = axes[:len(scales)], axes[-3], axes[-2], axes[-1]
    ax_d = d_axes[0]
    # Truth, mirror and estimates all wrapped into (-pi, pi], as in estimates.csv.
    if d_true is not None:
        ax_d.plot(t, d_true, color="k", linewidth=0.9, label="truth", zorder=10)
        ax_a.plot(t, _angle_line(a_true), color="k", linewidth=0.9, label="truth", zorder=10)
        if np.max(np.abs(a_true)) > sc.convergence.tol_alpha:
            ax_a.plot(t, _angle_line(-a_true), color="0.55", linewidth=0.8, linestyle=(0, (1, 1)),
                      label=r"mirror $-\alpha$", zorder=9)
    styles = _series_styles([(n, i) for n, _, _, i in series], 0, len(t) - 1)
    d_values: list[list[np.ndarray]] = [[d_true] if (d_true is not None and k == 0) else [] for k in range(len(scales))]
    d_bands: list[list[float]] = [[] for _ in scales]
    a_values = [_angle_line(a_true)] if a_true is not None else []
    sigmas: list[list[np.ndarray]] = [[], []]
    for (_n, name, run, i), kw in zip(series, styles):
        d0, a0 = run.spec.initial_estimates[i]
        x, P = run.result.x[:, i], run.result.P[:, i]
        live = run.result.active[:, i]
        sd = np.sqrt(np.maximum(P[-1, [0, 1], [0, 1]], 0.0))
        # The final 2 sigma in the label too: the panels below show it over time.
        label = (f"{name}, init [{d0:g} m, {a0:g} rad]; final 2σ {_format_length(2 * sd[0])}, {2 * sd[1]:.2g} rad"
                 if live[-1] else f"{name}, init [{d0:g} m, {a0:g} rad]; never detected")
        d_hat, a_hat = x[:, 0], _angle_line(x[:, 1])
        k = panel_of[name]
        for axis, centre, var, extent in ((d_axes[k], d_hat, P[:, 0, 0], d_bands[k]), (ax_a, a_hat, P[:, 1, 1], None)):
            two_sigma = 2.0 * np.sqrt(np.maximum(var, 0.0))
            shown = live & np.isfinite(centre)
            axis.fill_between(t, centre - two_sigma, centre + two_sigma, where=shown,
                              color=kw["color"], alpha=0.16, linewidth=0, zorder=1)
            axis.plot(t, centre, label=label, zorder=2 + len(a_values), **kw)
            if extent is not None and shown.any():
                extent += [float(np.min((centre - two_sigma)[shown])), float(np.max((centre + two_sigma)[shown]))]
        for j, (axis, var) in enumerate(((ax_sd, P[:, 0, 0]), (ax_sa, P[:, 1, 1]))):
            two_sigma = np.where(live, 2.0 * np.sqrt(np.maximum(var, 0.0)), np.nan)
            axis.plot(t, two_sigma, **{**kw, "marker": None})
            sigmas[j].append(two_sigma)
        d_values[k].append(_lives(d_hat, live))  # the limits: an estimate off the scale starts on the truth's
        a_values.append(a_hat)
    for n, (name, run) in enumerate(observation.runs.items()):
        when = detection_time(t, run.start[0])
        if np.isfinite(when):
            for axis in axes:
                axis.axvline(float(when), color=f"C{n}", linewidth=0.7, alpha=0.8, zorder=1.5)
            right = float(when) < t[0] + 0.7 * (t[-1] - t[0])
            ax_d.annotate(f"detection {name}: {float(when):.2f} s", (float(when), 1.0),
                          xycoords=("data", "axes fraction"), xytext=(3 if right else -3, -3 - 8 * n),
                          textcoords="offset points", ha="left" if right else "right", va="top", fontsize=5.5,
                          color=f"C{n}")
    # Limits from the lines where they live (from detection on); a band may
    # widen them by a quarter at most (the panels below give its width), so
    # no band flattens the estimates.
    for k, axis in enumerate(d_axes):
        drawn = [v[np.isfinite(v)] for v in d_values[k]]
        drawn = [v for v in drawn if v.size]
        if not drawn:
            continue
        lo, hi = float(min(v.min() for v in drawn)), float(max(v.max() for v in drawn))
        span = max(hi - lo, 0.02 * max(abs(hi), 1.0))
        if d_bands[k]:
            lo = max(min(lo, min(d_bands[k])), lo - 0.25 * span, 0.0)
            hi = min(max(hi, max(d_bands[k])), hi + 0.25 * span)
        pad = 0.06 * max(hi - lo, 0.02 * max(abs(hi), 1.0))
        axis.set_ylim(max(lo - pad, 0.0), hi + pad)
        axis.set_ylabel(r"wall distance $d$ (m)")
        if k:
            axis.set_title(f"off the scale of the panel above: {', '.join(scales[k])}", fontsize=6, pad=2)
    a_all = np.concatenate([v[np.isfinite(v)] for v in a_values])
    pad = 0.06 * max(float(np.ptp(a_all)), 0.1)
    ax_a.set_ylim(max(float(a_all.min()) - pad, -math.pi - 0.15), min(float(a_all.max()) + pad, math.pi + 0.15))
    ax_a.set_ylabel(r"angle $\alpha$ (rad)")
    for axis, values, label in ((ax_sd, sigmas[0], "2 sqrt(P_dd) (m)"), (ax_sa, sigmas[1], "2 sqrt(P_aa) (rad)")):
        positive = np.concatenate([v[np.isfinite(v) & (v > 0)] for v in values]) if values else np.zeros(0)
        if positive.size:
            axis.set_yscale("log")
            axis.set_ylim(positive.min() / 2.5, positive.max() * 2.5)
        else:
            axis.text(0.5, 0.5, "never detected", transform=axis.transAxes, ha="center", va="center", fontsize=6,
                      color="0.35")
        axis.set_ylabel(label, fontsize=6)
    ax_sa.set_xlabel("time $t$ (s)")
    ax_d.set_xlim(t[0], t[-1])
    ax_d.set_title(f"{sc.name}: estimates of the wall's position")
    if ax is None:
        handles, labels = ax_a.get_legend_handles_labels()
        handles.append(Patch(facecolor="0.5", alpha=0.3, linewidth=0))
        labels.append(r"$\pm 2\sigma$ of each estimate, from detection (widths below, log scale)")
        fig.legend(handles, labels, loc="outside lower center", ncol=1)
    return fig
