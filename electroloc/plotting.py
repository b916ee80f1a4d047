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
    span = np.array([along.min() - 1.0, along.max() + 1.0])
    ax.plot(px + span * tangent[0], py + span * tangent[1], color="0.2", linewidth=2.5, zorder=2)
    off = 0.15
    ax.fill(
        [*(px + span * tangent[0]), *(px + span[::-1] * tangent[0] + off * np.cos(n))],
        [*(py + span * tangent[1]), *(py + span[::-1] * tangent[1] + off * np.sin(n))],
        color="0.75", hatch="///", edgecolor="0.4", linewidth=0, zorder=1,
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
