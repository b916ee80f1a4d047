"""Figs. 9-11: the estimates of ``d`` and ``alpha`` against time, with their 2 sigma bands."""

from __future__ import annotations

import math

import numpy as np

from .style import COLUMN_WIDTH, _axes_for, _format_length, _series_styles, _styled, new_figure


def _angle_line(alpha: np.ndarray) -> np.ndarray:
    """``alpha`` wrapped into ``(-pi, pi]``, with a gap (NaN) where it wraps, for plotting."""
    from ..motion import wrap_angle

    wrapped = np.array(wrap_angle(alpha), dtype=np.float64)
    jumps = np.flatnonzero(np.abs(np.diff(wrapped)) > np.pi)
    wrapped[jumps + 1] = np.nan
    return wrapped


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

    Parameters
    ----------
    observation : electroloc.observe.Observation
    ax : sequence of two matplotlib.axes.Axes, optional
        For ``d`` and ``alpha``.

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the time axis: ``d`` (m) above, ``alpha`` (rad)
        below; the legend is the figure's.
    """
    from matplotlib.patches import Patch

    from ..metrics import detection_time

    if hasattr(observation, "simulation"):  # an Observation: the simulated truth
        tr = observation.simulation.trajectory
        t, d_true, a_true = tr.t, tr.d, tr.alpha
    else:  # an Estimation on a log: the truth only if the log has it
        log = observation.log
        t = log.t
        d_true, a_true = (log.d, log.alpha) if log.has_truth else (None, None)
    sc = observation.scenario
    series = [(n, name, run, i) for n, (name, run) in enumerate(observation.runs.items())
              for i in range(len(run.spec.initial_estimates))]

    def make():
        fig = new_figure(COLUMN_WIDTH, 3.3 + 0.125 * (len(series) + 3))
        return fig, fig.subplots(2, 1, sharex=True)

    fig, (ax_d, ax_a) = _axes_for(ax, 2, make)
    # Truth, mirror and estimates all wrapped into (-pi, pi], as in estimates.csv.
    if d_true is not None:
        ax_d.plot(t, d_true, color="k", linewidth=0.9, label="truth", zorder=10)
        ax_a.plot(t, _angle_line(a_true), color="k", linewidth=0.9, label="truth", zorder=10)
        if np.max(np.abs(a_true)) > sc.convergence.tol_alpha:
            ax_a.plot(t, _angle_line(-a_true), color="0.55", linewidth=0.8, linestyle=(0, (1, 1)),
                      label=r"mirror $-\alpha$", zorder=9)
    styles = _series_styles([(n, i) for n, _, _, i in series], 0, len(t) - 1)
    d_values = [d_true] if d_true is not None else []
    a_values = [_angle_line(a_true)] if a_true is not None else []
    d_bands: list[float] = []
    a_bands: list[float] = []
    for (_n, name, run, i), kw in zip(series, styles):
        d0, a0 = run.spec.initial_estimates[i]
        x, P = run.result.x[:, i], run.result.P[:, i]
        live = run.result.active[:, i]
        sd = np.sqrt(np.maximum(P[-1, [0, 1], [0, 1]], 0.0))
        # The final 2 sigma in the label: once converged, the band is far
        # narrower than the line and would otherwise pass unseen.
        label = (f"{name}, init [{d0:g} m, {a0:g} rad]; final 2σ {_format_length(2 * sd[0])}, {2 * sd[1]:.2g} rad"
                 if live[-1] else f"{name}, init [{d0:g} m, {a0:g} rad]; never detected")
        d_hat, a_hat = x[:, 0], _angle_line(x[:, 1])
        for axis, centre, var, extent in ((ax_d, d_hat, P[:, 0, 0], d_bands), (ax_a, a_hat, P[:, 1, 1], a_bands)):
            two_sigma = 2.0 * np.sqrt(np.maximum(var, 0.0))
            shown = live & np.isfinite(centre)
            axis.fill_between(t, centre - two_sigma, centre + two_sigma, where=shown,
                              color=kw["color"], alpha=0.16, linewidth=0, zorder=1)
            axis.plot(t, centre, label=label, zorder=2 + len(d_values), **kw)
            if shown.any():
                extent += [float(np.min((centre - two_sigma)[shown])), float(np.max((centre + two_sigma)[shown]))]
        d_values.append(d_hat)
        a_values.append(a_hat)
    for n, (name, run) in enumerate(observation.runs.items()):
        when = detection_time(t, run.start[0])
        if np.isfinite(when):
            for axis in (ax_d, ax_a):
                axis.axvline(float(when), color=f"C{n}", linewidth=0.7, alpha=0.8, zorder=1.5)
            right = float(when) < t[0] + 0.7 * (t[-1] - t[0])
            ax_d.annotate(f"detection {name}: {float(when):.2f} s", (float(when), 1.0),
                          xycoords=("data", "axes fraction"), xytext=(3 if right else -3, -3 - 8 * n),
                          textcoords="offset points", ha="left" if right else "right", va="top", fontsize=5.5,
                          color=f"C{n}")
    # Limits from the lines and the bands, within bounds: a band that would
    # flatten every estimate (d) or cross the wrap (alpha) is clipped.
    d_all = np.concatenate([v[np.isfinite(v)] for v in d_values])
    lo, hi = float(d_all.min()), float(d_all.max())
    if d_bands:
        lo, hi = min(lo, max(min(d_bands), 0.0)), max(hi, min(max(d_bands), 1.25 * hi))
    pad = 0.06 * max(hi - lo, 0.1)
    ax_d.set_ylim(max(lo - pad, 0.0), hi + pad)
    a_all = np.concatenate([v[np.isfinite(v)] for v in a_values] + [np.asarray(a_bands)])
    pad = 0.06 * max(float(np.ptp(a_all)), 0.1)
    ax_a.set_ylim(max(float(a_all.min()) - pad, -math.pi - 0.15), min(float(a_all.max()) + pad, math.pi + 0.15))
    ax_d.set_ylabel(r"wall distance $d$ (m)")
    ax_a.set_ylabel(r"angle $\alpha$ (rad)")
    ax_a.set_xlabel("time $t$ (s)")
    ax_d.set_xlim(t[0], t[-1])
    ax_d.set_title(f"{sc.name}: estimates of the wall's position")
    if ax is None:
        handles, labels = ax_a.get_legend_handles_labels()
        handles.append(Patch(facecolor="0.5", alpha=0.3, linewidth=0))
        labels.append(r"$\pm 2\sigma$ of each estimate, from detection")
        fig.legend(handles, labels, loc="outside lower center", ncol=1)
    return fig
