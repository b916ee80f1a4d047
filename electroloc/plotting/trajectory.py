"""Paths: the robot beside the wall (Fig. 8), and where each observer placed the wall at the end."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from ..observe import run_metrics
from .style import INIT_STYLES, PAGE_WIDTH, _axes_for, _nested_widths, _styled, new_figure


def _robot(ax, x: float, y: float, psi: float, spacing: float, radius: float, color: str,
           alpha: float = 1.0, zorder: float = 4.0) -> None:
    """The dipole drawn thick: its axis, its two spheres (head filled) and an arrowhead at the head.

    The arrowhead is sized in points, so the head stays visible when the
    spheres are too small to see at the figure's scale.
    """
    from matplotlib.patches import Circle, FancyArrowPatch

    c, s = math.cos(psi), math.sin(psi)
    hx, hy = x + spacing / 2 * c, y + spacing / 2 * s
    tx, ty = x - spacing / 2 * c, y - spacing / 2 * s
    ax.plot([tx, hx], [ty, hy], color=color, linewidth=3.0, solid_capstyle="butt", alpha=alpha, zorder=zorder)
    ax.add_patch(Circle((hx, hy), radius, color=color, alpha=alpha, zorder=zorder + 0.1))
    ax.add_patch(Circle((tx, ty), radius, facecolor="white", edgecolor=color, linewidth=1.0, alpha=alpha,
                        zorder=zorder + 0.1))
    tip = (hx + 1.2 * radius * c, hy + 1.2 * radius * s)
    ax.add_patch(FancyArrowPatch((x, y), tip, arrowstyle="-|>,head_length=0.55,head_width=0.3", mutation_scale=9,
                                 color=color, linewidth=0, shrinkA=0, shrinkB=0, alpha=alpha, zorder=zorder + 0.2))


def _wall(ax, point: tuple[float, float], normal: float, span: np.ndarray, depth: float) -> None:
    """A wall through ``point`` perpendicular to ``normal`` (rad) over ``span`` (m), hatched behind."""
    tangent = np.array([-np.sin(normal), np.cos(normal)])
    px, py = point
    ax.plot(px + span * tangent[0], py + span * tangent[1], color="0.2", linewidth=2.5, zorder=2,
            solid_capstyle="butt")
    ax.fill(
        [*(px + span * tangent[0]), *(px + span[::-1] * tangent[0] + depth * np.cos(normal))],
        [*(py + span * tangent[1]), *(py + span[::-1] * tangent[1] + depth * np.sin(normal))],
        facecolor="0.88", hatch="///", edgecolor="0.5", linewidth=0, zorder=1,
    )


def draw_path(ax, simulation, color: str = "C0", label: str | None = None, times: bool = True,
              wall_margin: float = 1.0) -> None:
    """Fig. 8 style: the wall, the path of the dipole's centre, first and last poses thick.

    Parameters
    ----------
    ax : matplotlib.axes.Axes
    simulation : electroloc.simulate.Simulation
    color : str
        Colour of the path and the poses.
    label : str, optional
        Legend label of the path.
    times : bool
        Write the time beside the first and last poses.
    wall_margin : float, m
        How far the wall is drawn beyond the path at either end.
    """
    tr = simulation.trajectory
    p = simulation.scenario.params
    n = tr.wall_normal
    tangent = np.array([-np.sin(n), np.cos(n)])
    px, py = tr.wall_point
    along = (tr.x - px) * tangent[0] + (tr.y - py) * tangent[1]
    depth = float(np.max(tr.d))
    # At least as long as the path is deep, so a head-on approach shows a wall.
    half = max(0.5 * (along.max() - along.min()) + wall_margin, 0.6 * depth)
    centre = 0.5 * (along.max() + along.min())
    _wall(ax, tr.wall_point, n, np.array([centre - half, centre + half]), 0.06 * depth)
    ax.plot(tr.x, tr.y, color=color, label=label, zorder=3)
    for k in (0, -1):
        _robot(ax, tr.x[k], tr.y[k], tr.psi[k], p["spacing"], p["radius"], color)
        if times:
            # Beside the pose, off the robot's axis, on the side away from the wall.
            side = np.array([-np.sin(tr.psi[k]), np.cos(tr.psi[k])])
            if (side @ np.array([np.cos(n), np.sin(n)]) > 1e-9
                    or (abs(side @ [np.cos(n), np.sin(n)]) <= 1e-9 and side[0] < 0)):
                side = -side
            ax.annotate(f"t = {tr.t[k]:g} s", (tr.x[k], tr.y[k]), xytext=tuple(6 * side), textcoords="offset points",
                        ha="left" if side[0] > 0.3 else "right" if side[0] < -0.3 else "center",
                        va="bottom" if side[1] > 0.3 else "top" if side[1] < -0.3 else "center",
                        fontsize=6, color=color, zorder=6)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")


def _panel_extent(simulation, margin: float = 0.5) -> tuple[float, float, float, float]:
    """Data extent (m) of a path panel: what :func:`draw_path` draws, plus a margin."""
    scratch = new_figure(2.0, 2.0)
    ax = scratch.add_subplot()
    draw_path(ax, simulation, times=False)
    (x0, y0), (x1, y1) = ax.dataLim.get_points()
    # Room for the time labels, which stand off the poses on the side away from the wall.
    away = -0.4 * np.array([math.cos(simulation.trajectory.wall_normal), math.sin(simulation.trajectory.wall_normal)])
    return (x0 - margin + min(away[0], 0.0), x1 + margin + max(away[0], 0.0),
            y0 - margin + min(away[1], 0.0), y1 + margin + max(away[1], 0.0))


@_styled
def path_figure(simulation, ax=None):
    """One scenario's path (Fig. 8 style): equal axes, cropped to the path.

    Parameters
    ----------
    simulation : electroloc.simulate.Simulation
    ax : matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = paths_figure([simulation], ax=ax)
    (fig.axes[0] if ax is None else ax).set_title(f"{simulation.scenario.name}: path of the dipole")
    return fig


@_styled
def paths_figure(simulations: Sequence, ax=None):
    """All scenarios' paths, one panel each, to one scale (Fig. 8).

    Every panel has equal axes (angles are true) and is cropped to its path.
    Wide panels (long runs along the wall) are stacked on the left, the
    others (head-on approaches) stand to their right at the full height, so
    that no panel is mostly empty. Panels are lettered in the order given.
    The first and last poses are drawn thick with the time beside them, the
    head filled and arrowed.

    Parameters
    ----------
    simulations : sequence of electroloc.simulate.Simulation
    ax : sequence of matplotlib.axes.Axes, optional
        One per simulation.

    Returns
    -------
    matplotlib.figure.Figure
    """
    simulations = list(simulations)
    extents = [_panel_extent(sim) for sim in simulations]
    aspects = [(x1 - x0) / (y1 - y0) for x0, x1, y0, y1 in extents]
    wide = [i for i, a in enumerate(aspects) if a > 1.5]
    tall = [i for i, a in enumerate(aspects) if a <= 1.5]

    def make():
        # Column widths so that every panel fills its cell at equal axes: the
        # stack's height is sum(w / a_i) for width w; a tall panel j spanning
        # that height is height * a_j wide.
        stack = sum(1.0 / aspects[i] for i in wide) if wide else 0.0
        columns = ([1.0] if wide else []) + [aspects[j] * (stack if wide else 1.0) for j in tall]
        scale = (PAGE_WIDTH - 0.45 * len(columns)) / sum(columns)
        height = min(max(scale * (stack if wide else 1.0), 1.4) + 0.35 * max(len(wide), 1), 8.0)
        fig = new_figure(PAGE_WIDTH, height + 0.4)
        grid = fig.add_gridspec(max(len(wide), 1), len(columns), width_ratios=columns,
                                height_ratios=[1.0 / aspects[i] for i in wide] if wide else [1.0])
        cells = {i: grid[row, 0] for row, i in enumerate(wide)}
        cells.update({j: grid[:, col + (1 if wide else 0)] for col, j in enumerate(tall)})
        return fig, [fig.add_subplot(cells[i]) for i in range(len(simulations))]

    fig, axes = _axes_for(ax, len(simulations), make)
    for i, (a, sim) in enumerate(zip(axes, simulations)):
        draw_path(a, sim, color=f"C{i}")
        x0, x1, y0, y1 = extents[i]
        a.set_xlim(x0, x1)
        a.set_ylim(y0, y1)
        a.set_aspect("equal", adjustable="box")
        a.set_title(f"({chr(97 + i)}) {sim.scenario.name}")
    if ax is None:
        for i in wide[:-1]:
            axes[i].set_xlabel("")  # the stack's bottom panel carries it
        fig.suptitle("Robot paths: first and last poses drawn thick, the head filled and arrowed; wall hatched",
                     fontsize=7)
    return fig


def final_walls(observation) -> list[dict]:
    """Where each run of each observer placed the wall at the last sample.

    Returns
    -------
    list of dict
        One per (observer, initial estimate), in drawing order: ``observer``,
        ``init``, ``label``, ``color``, ``style``, ``width`` (points),
        ``detected`` (bool), ``d_hat`` (m), ``normal`` (rad, the estimated
        wall normal in the world frame, ``psi - alpha_hat``), ``foot`` (m,
        the foot of the estimated perpendicular from the final centre) and
        ``ends`` (``true``, ``mirror`` or ``none``, as in Table II).
    """

    tr = observation.simulation.trajectory
    series = [(n, name, run, i) for n, (name, run) in enumerate(observation.runs.items())
              for i in range(len(run.spec.initial_estimates))]
    widths = _nested_widths(len(series), widest=2.6, narrowest=0.9)
    ends = {name: run_metrics(observation, name)["converged_to"] for name in observation.runs}
    out = []
    for (n, name, run, i), width in zip(series, widths):
        d0, a0 = run.spec.initial_estimates[i]
        d_hat, a_hat = (float(v) for v in run.result.x[-1, i])
        normal = float(tr.psi[-1]) - a_hat
        out.append({
            "observer": name, "init": i, "label": f"{name} [{d0:g}, {a0:g}]", "color": f"C{n}",
            "style": INIT_STYLES[i % len(INIT_STYLES)], "width": width, "detected": bool(run.result.active[-1, i]),
            "d_hat": d_hat, "normal": normal, "ends": str(ends[name][i]),
            "foot": (float(tr.x[-1]) + d_hat * math.cos(normal), float(tr.y[-1]) + d_hat * math.sin(normal)),
        })
    return out


#: Half-length (m) of an estimated wall's segment in :func:`final_walls_figure`.
WALL_HALF_LENGTH = 1.0


@_styled
def final_walls_figure(observations: Sequence, ax=None):
    """Where each observer placed the wall at the end of each run (``observe``'s paths figure).

    One panel per scenario, zoomed on the robot's last pose (drawn thick,
    head arrowed) and the end of its true path (grey): the true wall
    hatched, and for every observer and initial estimate the wall as that
    run estimated it at the last sample, a segment through the foot of the
    estimated perpendicular (``d_hat`` along the normal ``psi - alpha_hat``)
    in the observer's colour and the initial estimate's line style. Widths
    nest, so runs that agree stay visible. The legend says where each run
    ends (Table II's ``converged_to``): at the truth, at the mirror
    ``-alpha`` or neither.

    Parameters
    ----------
    observations : sequence of electroloc.observe.Observation
    ax : sequence of matplotlib.axes.Axes, optional
        One per observation.

    Returns
    -------
    matplotlib.figure.Figure
    """
    observations = list(observations)

    def make():
        fig = new_figure(PAGE_WIDTH, 3.2)
        return fig, fig.subplots(1, len(observations), squeeze=False).ravel()

    fig, axes = _axes_for(ax, len(observations), make)
    where = {"true": "truth", "mirror": "mirror", "none": "neither"}
    for k, (a, obs) in enumerate(zip(axes, observations)):
        sim = obs.simulation
        tr = sim.trajectory
        draw_path(a, sim, color="0.45", times=False, wall_margin=10.0)
        walls = final_walls(obs)
        centre = np.array([tr.x[-1], tr.y[-1]])
        points = [centre + sim.scenario.params["spacing"] * np.array([c, s]) for c in (-1, 1) for s in (-1, 1)]
        points.append(centre + tr.d[-1] * np.array([math.cos(tr.wall_normal), math.sin(tr.wall_normal)]))
        for w in walls:
            if not w["detected"]:
                continue
            tangent = np.array([-math.sin(w["normal"]), math.cos(w["normal"])])
            ends = np.array(w["foot"])[None, :] + np.array([-1.0, 1.0])[:, None] * WALL_HALF_LENGTH * tangent
            a.plot(ends[:, 0], ends[:, 1], color=w["color"], linestyle=w["style"], linewidth=w["width"],
                   label=f"{w['label']}: {where.get(w['ends'], w['ends'])}", zorder=5, dash_capstyle="butt",
                   solid_capstyle="butt")
            a.plot(*w["foot"], marker="o", markersize=2.5, color=w["color"], zorder=5.5)
            points += list(ends)
        for w in walls:
            if not w["detected"]:
                a.plot([], [], color=w["color"], linestyle=w["style"], label=f"{w['label']}: never detected")
        pts = np.array(points)
        lo, hi = pts.min(axis=0) - 0.35, pts.max(axis=0) + 0.35
        side = max(float(np.max(hi - lo)), 2.5)
        mid = 0.5 * (lo + hi)
        a.set_xlim(mid[0] - side / 2, mid[0] + side / 2)
        a.set_ylim(mid[1] - side / 2, mid[1] + side / 2)
        a.set_aspect("equal", adjustable="box")
        a.set_title(f"({chr(97 + k)}) {obs.scenario.name}, t = {tr.t[-1]:g} s")
        a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1, title="observer [d0 (m), α0 (rad)]: ends at",
                 title_fontsize=6, handlelength=3.2)
    if ax is None:
        fig.suptitle("End of each run: the true wall (hatched) and where each observer placed it; "
                     "the robot's last pose thick, its head arrowed", fontsize=7)
    return fig
