"""Figure layout. matplotlib is imported lazily and always on the Agg backend."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

#: A figure width that fits one column of a two-column paper, in inches.
COLUMN_WIDTH = 3.5
PAGE_WIDTH = 7.0


def pyplot():
    """Return ``matplotlib.pyplot`` on the Agg backend, with the house style."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update(
        {
            "figure.dpi": 150,
            "savefig.dpi": 200,
            "font.size": 8,
            "axes.titlesize": 9,
            "axes.labelsize": 8,
            "legend.fontsize": 7,
            "xtick.labelsize": 7,
            "ytick.labelsize": 7,
            "axes.grid": True,
            "grid.alpha": 0.3,
            "lines.linewidth": 1.0,
            "savefig.bbox": "tight",
        }
    )
    return plt


def save(fig, path: str | Path) -> Path:
    """Save and close a figure."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, metadata={"Software": "electroloc"})
    pyplot().close(fig)
    return path


def _robot(ax, x: float, y: float, psi: float, spacing: float, radius: float, color: str) -> None:
    """Draw the dipole thick: its axis and its two spheres, the head filled."""
    hx, hy = x + spacing / 2 * np.cos(psi), y + spacing / 2 * np.sin(psi)
    tx, ty = x - spacing / 2 * np.cos(psi), y - spacing / 2 * np.sin(psi)
    ax.plot([tx, hx], [ty, hy], color=color, linewidth=3.0, solid_capstyle="round", zorder=3)
    plt = pyplot()
    ax.add_patch(plt.Circle((hx, hy), radius, color=color, zorder=4))
    ax.add_patch(plt.Circle((tx, ty), radius, facecolor="white", edgecolor=color, linewidth=1.0, zorder=4))


def draw_path(ax, simulation, color: str = "C0", label: str | None = None) -> None:
    """Fig. 8 style: the wall, the path of the dipole's centre, first and last poses thick."""
    tr = simulation.trajectory
    p = simulation.scenario.params
    n = tr.wall_normal
    # The wall: the line through wall_point perpendicular to the normal,
    # drawn over the span of the path plus a margin.
    tangent = np.array([-np.sin(n), np.cos(n)])
    px, py = tr.wall_point
    along = (tr.x - px) * tangent[0] + (tr.y - py) * tangent[1]
    depth = float(np.max(tr.d))
    # At least as long as the path is deep, so a head-on approach shows a wall.
    half = max(0.5 * (along.max() - along.min()) + 1.0, 0.6 * depth)
    centre = 0.5 * (along.max() + along.min())
    span = np.array([centre - half, centre + half])
    ax.plot(px + span * tangent[0], py + span * tangent[1], color="0.2", linewidth=2.5, zorder=2)
    off = 0.06 * max(2 * half, depth)  # hatched band behind the wall, scaled to the panel
    ax.fill(
        [*(px + span * tangent[0]), *(px + span[::-1] * tangent[0] + off * np.cos(n))],
        [*(py + span * tangent[1]), *(py + span[::-1] * tangent[1] + off * np.sin(n))],
        facecolor="0.85", hatch="///", edgecolor="0.45", linewidth=0, zorder=1,
    )
    ax.plot(tr.x, tr.y, color=color, label=label, zorder=3)
    for k in (0, -1):
        _robot(ax, tr.x[k], tr.y[k], tr.psi[k], p["spacing"], p["radius"], color)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def path_figure(simulation):
    """One scenario's path (Fig. 8 style)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(COLUMN_WIDTH, COLUMN_WIDTH))
    draw_path(ax, simulation)
    ax.set_title(f"{simulation.scenario.name}: path of the dipole")
    return fig


def paths_figure(simulations: Sequence):
    """All scenarios' paths side by side, one panel each (Fig. 8)."""
    plt = pyplot()
    n = len(simulations)
    fig, axes = plt.subplots(1, n, figsize=(min(PAGE_WIDTH, 2.6 * n), 2.8), squeeze=False)
    for i, (ax, sim) in enumerate(zip(axes[0], simulations)):
        draw_path(ax, sim, color=f"C{i}")
        ax.set_title(f"({chr(97 + i)}) {sim.scenario.name}")
    fig.suptitle("Robot paths; first and last poses drawn thick, wall hatched", fontsize=8)
    fig.tight_layout()
    return fig


#: Line styles that tell initial estimates apart (colours tell observers apart).
INIT_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)))


def estimates_figure(observation):
    """Figs. 9-11: ``d`` and ``alpha`` against time, the truth and every estimate.

    One colour per observer, one line style per initial estimate, the truth
    in black; a vertical line marks each observer's detection time, and for
    a non-zero ``alpha`` the mirror ``-alpha`` is drawn thin grey, the state
    O_fk,1 cannot tell from the truth without yaw.

    Parameters
    ----------
    observation : electroloc.observe.Observation

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the time axis: ``d`` (m) above, ``alpha`` (rad) below.
    """
    from .metrics import detection_time

    plt = pyplot()
    tr = observation.simulation.trajectory
    sc = observation.scenario
    fig, (ax_d, ax_a) = plt.subplots(2, 1, sharex=True, figsize=(PAGE_WIDTH * 0.7, 4.2))
    ax_d.plot(tr.t, tr.d, color="k", linewidth=1.6, label="truth")
    ax_a.plot(tr.t, tr.alpha, color="k", linewidth=1.6, label="truth")
    if np.max(np.abs(tr.alpha)) > sc.convergence.tol_alpha:
        ax_a.plot(tr.t, -tr.alpha, color="0.6", linewidth=0.8, label=r"mirror $-\alpha$")
    for n, (name, run) in enumerate(observation.runs.items()):
        color = f"C{n}"
        for i, (d0, a0) in enumerate(run.spec.initial_estimates):
            style = INIT_STYLES[i % len(INIT_STYLES)]
            label = f"{name}, init [{d0:g} m, {a0:g} rad]"
            ax_d.plot(tr.t, run.result.x[:, i, 0], color=color, linestyle=style, label=label)
            ax_a.plot(tr.t, run.result.x[:, i, 1], color=color, linestyle=style, label=label)
        when = detection_time(tr.t, run.start[0])
        if np.isfinite(when):
            for ax in (ax_d, ax_a):
                ax.axvline(float(when), color=color, linewidth=0.8, alpha=0.7)
            ax_d.annotate(f"detection {name}\nt = {float(when):.2f} s", (float(when), 1.0),
                          xycoords=("data", "axes fraction"), xytext=(3, -3 - 18 * n), textcoords="offset points",
                          va="top", fontsize=6, color=color)
    ax_d.set_ylabel(r"wall distance $d$ (m)")
    ax_a.set_ylabel(r"angle $\alpha$ (rad)")
    ax_a.set_xlabel("time $t$ (s)")
    ax_d.set_xlim(tr.t[0], tr.t[-1])
    ax_d.set_title(f"{sc.name}: estimates of the wall's position")
    # Below the axes: inside, it would hide estimates that visit every part of the panel.
    ax_a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.3), ncol=2, frameon=False)
    fig.tight_layout()
    return fig
