"""Figures of the physics: a model's error map against a reference, and errors along a run.

Same conventions as the rest of :mod:`electroloc.plotting`: a Figure on its
own canvas, the house style in a local context, ``ax=`` accepted.
"""

from __future__ import annotations

import numpy as np

from .style import COLUMN_WIDTH, PAGE_WIDTH, _axes_for, _label, _styled, _wrap, new_figure, plain_number

__all__ = ["along_figure", "error_map_figure"]


def _symmetric_norm(values: np.ndarray, cap: float, log: bool = False):
    from matplotlib.colors import SymLogNorm, TwoSlopeNorm

    finite = values[np.isfinite(values)]
    span = float(np.max(np.abs(finite))) if finite.size else 1.0
    span = min(max(span, 1e-12), cap)
    if log and span > 10.0:
        # Errors in noise sigmas span decades: linear within +-1 sigma, logarithmic beyond; the linear
        # part as long as a decade, so that the labels -1, 0 and 1 stand apart.
        return SymLogNorm(linthresh=1.0, linscale=1.0, vmin=-span, vmax=span, base=10)
    return TwoSlopeNorm(vcenter=0.0, vmin=-span, vmax=span)


@_styled
def error_map_figure(emap, ax=None):
    """A model's error against the reference over gap/R (log scale) and alpha, per channel.

    Two rows: the relative error of the wall part ``g - g_free`` (in %, the
    signal the observers use), and the error of the whole channel in noise
    standard deviations; one column per channel. Blank cells lie outside a
    model's domain. Contours at +-1, 5 and 10 % and at +-1 and 10 sigma.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import FuncFormatter

    chans = emap.channels
    n = len(chans)

    def make():
        fig = new_figure(COLUMN_WIDTH if n == 1 else PAGE_WIDTH, 4.4)
        return fig, list(fig.subplots(2, n, squeeze=False).T.ravel())

    fig, axes = _axes_for(ax, 2 * n, make)
    gaps = emap.gaps
    alpha_deg = np.degrees(emap.alphas)
    for k, c in enumerate(chans):
        v = emap.values[c]
        wall = 100.0 * v["wall_rel_error"]
        sig = v["sigmas"]
        top, bottom = axes[2 * k], axes[2 * k + 1]
        for axis, data, cap, unit, levels in ((top, wall, 50.0, "%", (-10, -5, -1, 1, 5, 10)),
                                              (bottom, sig, 1e6, r"$\sigma$", (-10, -1, 1, 10))):
            mesh = axis.pcolormesh(gaps, alpha_deg, np.ma.masked_invalid(data).T, cmap="RdBu_r",
                                   norm=_symmetric_norm(data, cap, log=unit != "%"), shading="nearest",
                                   rasterized=True)
            finite = np.isfinite(data)
            if finite.sum() > 4 and np.nanmax(data) > min(levels) and np.nanmin(data) < max(levels):
                cs = axis.contour(gaps, alpha_deg, np.where(finite, data, np.nan).T, levels=levels,
                                  colors="k", linewidths=0.5)
                axis.clabel(cs, fmt=lambda x, u=unit: f"{x:g}{'%' if u == '%' else 'σ'}", fontsize=5)
            bar = fig.colorbar(mesh, ax=axis, pad=0.02)
            if unit != "%":
                bar.ax.yaxis.set_major_formatter(FuncFormatter(plain_number))
            bar.set_label(("wall part, relative error (%)" if unit == "%" else "error (noise σ)"), fontsize=6)
            axis.set_xscale("log")
            axis.set_ylim(alpha_deg.min(), alpha_deg.max())
            axis.set_ylabel(r"$\alpha$ (deg)")
        top.set_title(_label(c), fontsize=7)
        bottom.set_xlabel("gap to the wall / R")
        fm, fr = emap.free[c]
        if fr:
            top.annotate(f"free value: {100 * (fm - fr) / fr:+.3g} %", (0.02, 0.02), xycoords="axes fraction",
                         fontsize=5.5, va="bottom")
        sigma = emap.noise.get(c)
        if sigma:
            bottom.annotate(f"free value: {(fm - fr) / sigma:+.3g} σ (σ = {sigma:.2g} A)", (0.02, 0.02),
                            xycoords="axes fraction", fontsize=5.5, va="bottom")
    stated = ", ".join(f"{c} {v:.2g} A" for c, v in emap.reference_error.items())
    title = (f"{emap.model} against {emap.reference}: wall part (top) and whole channel (bottom); blank: "
             f"outside a model's domain" + (f"\nreference's stated error: {stated}" if stated else ""))
    fig.suptitle(_wrap(title, fig.get_figwidth(), 7), fontsize=7)
    return fig


@_styled
def along_figure(errors, ax=None):
    """A model's error along a scenario's true trajectory, per channel, in noise standard deviations.

    Solid: the whole channel; dashed: its wall part (the difference of the
    free values removed), what a perfectly calibrated ``I_0`` leaves.
    """
    from matplotlib.ticker import FuncFormatter

    chans = errors.channels

    def make():
        fig = new_figure(COLUMN_WIDTH, 1.0 + 1.1 * len(chans))
        return fig, list(np.atleast_1d(fig.subplots(len(chans), 1, sharex=True)))

    fig, axes = _axes_for(ax, len(chans), make)
    for axis, (j, c) in zip(axes, enumerate(chans)):
        axis.plot(errors.t, errors.sigmas[:, j], color="C0", linewidth=1.0, label="channel")
        axis.plot(errors.t, errors.wall_sigmas[:, j], color="C1", linewidth=1.0, linestyle="--", label="wall part")
        axis.axhspan(-1, 1, color="0.85", zorder=0, label=r"$\pm 1\sigma$ (noise)")
        axis.set_ylabel(f"{c} error ($\\sigma$)")  # the column name alone: a panel is short
        axis.set_yscale("symlog", linthresh=1.0)
        axis.yaxis.set_major_formatter(FuncFormatter(plain_number))
    title = f"{errors.scenario}: {errors.model} against {errors.reference}"
    axes[0].set_title(_wrap(title, fig.get_figwidth() - 0.6, 7), fontsize=7)
    axes[0].legend(fontsize=5.5, loc="best")
    axes[-1].set_xlabel("time $t$ (s)")
    return fig
