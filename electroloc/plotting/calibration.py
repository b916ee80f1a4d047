"""Calibration residuals (``calibrate``'s ``residuals.png``)."""

from __future__ import annotations

import math

import numpy as np

from .style import PAGE_WIDTH, _axes_for, _label, _styled, new_figure, plain_number

__all__ = ["calibration_figure"]


@_styled
def calibration_figure(cal, ax=None):
    """Calibration residuals in noise standard deviations: against time, against the distance, and their histogram."""
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    chans = cal.channels

    def make():
        fig = new_figure(PAGE_WIDTH, 1.0 + 1.2 * len(chans))
        return fig, list(fig.subplots(len(chans), 3, squeeze=False).ravel())

    fig, axes = _axes_for(ax, 3 * len(chans), make)
    r = cal.residuals
    for j, c in enumerate(chans):
        a_t, a_d, a_h = axes[3 * j:3 * j + 3]
        a_t.plot(cal.t, r[:, j], ".", markersize=1.0, color="C0", rasterized=True)
        a_d.plot(cal.d, r[:, j], ".", markersize=1.0, color="C0", rasterized=True)
        a_d.set_xscale("log")
        # Distances often span less than a decade: label 1, 2 and 5 times the decades, plainly, and
        # leave the other minor ticks unlabelled, or their "3 x 10^0" labels run into each other.
        a_d.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
        a_d.xaxis.set_major_formatter(FuncFormatter(plain_number))
        a_d.xaxis.set_minor_formatter(NullFormatter())
        finite = r[:, j][np.isfinite(r[:, j])]
        a_h.hist(finite, bins=40, density=True, color="C0", alpha=0.6)
        x = np.linspace(-4, 4, 200)
        a_h.plot(x, np.exp(-0.5 * x * x) / math.sqrt(2 * math.pi), color="k", linewidth=0.8, label="N(0, 1)")
        for axis in (a_t, a_d):
            axis.axhline(0, color="k", linewidth=0.6)
            axis.set_ylabel(f"{c} residual ($\\sigma$)")  # the column name alone: a row is short
        a_h.set_xlabel(f"{_label(c)} residual ($\\sigma$)")
        gain = f"gain {cal.gain[j]:.6g} ± {cal.gain_se[j]:.2g}" if "gain" in cal.fitted else ""
        off = f"offset {cal.offset[j]:.4g} ± {cal.offset_se[j]:.2g} A"
        a_t.set_title(f"{c}: {gain}{', ' if gain else ''}{off}", fontsize=6, loc="left")
        a_h.legend(fontsize=5.5)
    axes[-3].set_xlabel("time $t$ (s)")
    axes[-2].set_xlabel("distance $d$ (m)")
    fig.suptitle(f"calibration of {cal.sensor} ({', '.join(cal.fitted)}): reduced χ² {cal.reduced_chi2:.3g}",
                 fontsize=7)
    return fig
