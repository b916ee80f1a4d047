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
    off = 0.06 * depth  # hatched band behind the wall, scaled to the approach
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
    """One scenario's path (Fig. 8 style): equal axes, cropped to the path."""
    fig = paths_figure([simulation])
    fig.axes[0].set_title(f"{simulation.scenario.name}: path of the dipole")
    return fig


def _panel_extent(simulation, margin: float = 0.25) -> tuple[float, float, float, float]:
    """Data extent (m) of a path panel: what :func:`draw_path` draws, plus a margin."""
    plt = pyplot()
    scratch = plt.figure()
    try:
        ax = scratch.add_subplot()
        draw_path(ax, simulation)
        (x0, y0), (x1, y1) = ax.dataLim.get_points()
    finally:
        plt.close(scratch)
    return x0 - margin, x1 + margin, y0 - margin, y1 + margin


def paths_figure(simulations: Sequence):
    """All scenarios' paths, one panel each, to one scale (Fig. 8).

    Every panel has equal axes (angles are true) and is cropped to its path.
    Wide panels (long runs along the wall) are stacked on the left, the
    others (head-on approaches) stand to their right at the full height, so
    that no panel is mostly empty. Panels are lettered in the order given.
    """
    plt = pyplot()
    extents = [_panel_extent(sim) for sim in simulations]
    aspects = [(x1 - x0) / (y1 - y0) for x0, x1, y0, y1 in extents]
    wide = [i for i, a in enumerate(aspects) if a > 1.5]
    tall = [i for i, a in enumerate(aspects) if a <= 1.5]
    # Column widths so that every panel fills its cell at equal axes: the
    # stack's height is sum(w / a_i) for width w; a tall panel j spanning that
    # height is height * a_j wide.
    stack = sum(1.0 / aspects[i] for i in wide) if wide else 0.0
    columns = ([1.0] if wide else []) + [aspects[j] * (stack if wide else 1.0) for j in tall]
    scale = (PAGE_WIDTH - 0.4 * len(columns)) / sum(columns)
    height = max(scale * (stack if wide else 1.0), 1.2) + 0.6
    fig = plt.figure(figsize=(PAGE_WIDTH, height + 0.5), layout="constrained")
    grid = fig.add_gridspec(max(len(wide), 1), len(columns), width_ratios=columns,
                            height_ratios=[1.0 / aspects[i] for i in wide] if wide else [1.0])
    cells = {i: grid[row, 0] for row, i in enumerate(wide)}
    cells.update({j: grid[:, col + (1 if wide else 0)] for col, j in enumerate(tall)})
    for i, sim in enumerate(simulations):
        ax = fig.add_subplot(cells[i])
        draw_path(ax, sim, color=f"C{i}")
        x0, x1, y0, y1 = extents[i]
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal", adjustable="box")
        ax.set_title(f"({chr(97 + i)}) {sim.scenario.name}")
        if i in wide[:-1]:
            ax.set_xlabel("")  # the stack's bottom panel carries it
    fig.suptitle("Robot paths; first and last poses drawn thick, wall hatched", fontsize=8)
    return fig


#: Line styles that tell initial estimates apart (colours tell observers apart).
INIT_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)))


def _angle_line(alpha: np.ndarray) -> np.ndarray:
    """``alpha`` wrapped into ``(-pi, pi]``, with a gap (NaN) where it wraps, for plotting."""
    from .motion import wrap_angle

    wrapped = np.array(wrap_angle(alpha), dtype=np.float64)
    jumps = np.flatnonzero(np.abs(np.diff(wrapped)) > np.pi)
    wrapped[jumps + 1] = np.nan
    return wrapped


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
    # Truth, mirror and estimates all wrapped into (-pi, pi], as in estimates.csv.
    ax_a.plot(tr.t, _angle_line(tr.alpha), color="k", linewidth=1.6, label="truth")
    if np.max(np.abs(tr.alpha)) > sc.convergence.tol_alpha:
        ax_a.plot(tr.t, _angle_line(-tr.alpha), color="0.6", linewidth=0.8, label=r"mirror $-\alpha$")
    for n, (name, run) in enumerate(observation.runs.items()):
        color = f"C{n}"
        for i, (d0, a0) in enumerate(run.spec.initial_estimates):
            style = INIT_STYLES[i % len(INIT_STYLES)]
            label = f"{name}, init [{d0:g} m, {a0:g} rad]"
            ax_d.plot(tr.t, run.result.x[:, i, 0], color=color, linestyle=style, label=label)
            ax_a.plot(tr.t, _angle_line(run.result.x[:, i, 1]), color=color, linestyle=style, label=label)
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


def observability_figure(result):
    """Rank and smallest scaled singular value against time, both observers (Sec. IV-A).

    The top panel is the rank of the scaled observability matrix; the bottom
    one ``sigma_min`` (noise units, log scale) with the rank threshold
    ``tol`` dashed. A ``sigma_min`` of exactly 0 (a structural rank drop)
    cannot sit on a log axis and is drawn on the panel's floor. Shaded
    spans are the windows over which indistinguishable pairs were found
    (symmetries and search), one colour per observer.
    """
    plt = pyplot()
    fig, (ax_r, ax_s) = plt.subplots(2, 1, figsize=(COLUMN_WIDTH * 1.6, 3.6), sharex=True,
                                     gridspec_kw={"height_ratios": [1, 1.6]})
    t = result.trajectory.t
    positive = [ob.ranks.sigma_min[ob.ranks.sigma_min > 0] for ob in result.observers]
    positive += [ob.ranks.tol[ob.ranks.tol > 0] for ob in result.observers]
    lowest = min((float(p.min()) for p in positive if p.size), default=1.0)
    floor = lowest / 10.0
    styles = ("-", "--", ":", "-.")
    for i, ob in enumerate(result.observers):
        color = f"C{i}"
        ls = styles[i % len(styles)]
        ax_r.step(t, ob.ranks.rank, where="post", color=color, linestyle=ls, linewidth=2.2 - 0.8 * i, label=ob.observer)
        sigma = np.where(ob.ranks.sigma_min > 0, ob.ranks.sigma_min, floor)
        ax_s.plot(t, sigma, color=color, linestyle=ls, label=f"{ob.observer} $\\sigma_{{min}}$")
        # Offset dash patterns: the observers' thresholds often coincide.
        ax_s.plot(t, ob.ranks.tol, color=color, linestyle=(2 * i, (2, 2 + 2 * len(result.observers))),
                  linewidth=0.9, label=f"{ob.observer} tol")
        # Merge overlapping windows, so that overlaps do not shade darker.
        spans: list[list[float]] = []
        for a, b in sorted((p.t_start, p.t_end) for p in ob.pairs):
            if spans and a <= spans[-1][1]:
                spans[-1][1] = max(spans[-1][1], b)
            else:
                spans.append([a, b])
        for k, (a, b) in enumerate(spans):
            for ax in (ax_r, ax_s):
                ax.axvspan(a, b, color=color, alpha=0.12, linewidth=0,
                           label=f"{ob.observer}: indistinguishable pair" if (k == 0 and ax is ax_s) else None)
        if np.any(ob.ranks.sigma_min <= 0):
            ax_s.annotate(f"{ob.observer}: $\\sigma_{{min}}$ = 0 (drawn at floor)", xy=(t[0], floor),
                          xytext=(3, 3 + 9 * i), textcoords="offset points", fontsize=6, color=color)
    n_state = 2
    ax_r.set_ylim(-0.2, n_state + 0.3)
    ax_r.set_yticks(range(n_state + 1))
    ax_r.set_ylabel("rank")
    ax_r.legend(loc="lower right", ncol=len(result.observers), frameon=False)
    ax_r.set_title(f"{result.scenario.name}: observability (order {result.settings.order})")
    ax_s.set_yscale("log")
    ax_s.set_ylim(bottom=floor / 2)
    ax_s.set_ylabel("$\\sigma_{min}$ (noise units)")
    ax_s.set_xlabel("t (s)")
    ax_s.set_xlim(t[0], t[-1])
    ax_s.legend(loc="upper center", bbox_to_anchor=(0.5, -0.28), ncol=2, frameon=False)
    fig.tight_layout()
    return fig


def _mc_series(study):
    """(run, colour, line style, label) for each (observer, init) of a Monte Carlo study."""
    colours = {}
    for run in study.runs:
        colours.setdefault(run.spec.name, f"C{len(colours)}")
    for run in study.runs:
        d0, a0 = run.spec.initial_estimates[run.init]
        style = ("-",) + INIT_STYLES
        yield (run, colours[run.spec.name], style[run.init % len(style)],
               f"{run.spec.name} ({run.spec.filter}), init [{d0:g} m, {a0:g} rad]")


def rmse_figure(study):
    """Monte Carlo errors against time: RMSE of ``d`` and ``alpha`` with bands, beside the PCRB.

    One colour per observer, one line style per initial estimate: the RMSE
    over the live runs (thick), the band between the 5 % and 95 % quantiles
    of ``|error|`` (shaded) and the square root of the PCRB (dotted, the
    bound of the experiment simulated). Log scale: the errors span decades.

    Parameters
    ----------
    study : electroloc.montecarlo.MonteCarloStudy

    Returns
    -------
    matplotlib.figure.Figure
        Two axes sharing the time axis: ``d`` (m) above, ``alpha`` (rad) below.
    """
    plt = pyplot()
    t = study.simulation.trajectory.t
    fig, (ax_d, ax_a) = plt.subplots(2, 1, sharex=True, figsize=(PAGE_WIDTH * 0.7, 4.4))
    first = len(t)
    for run, colour, style, label in _mc_series(study):
        c = run.consistency
        live = c.runs > 0
        if live.any():
            first = min(first, int(np.argmax(live)))
        for ax, rmse, band, bound in ((ax_d, c.rmse_d, c.err_d_quantiles, run.bound.sqrt_d),
                                      (ax_a, c.rmse_alpha, c.err_alpha_quantiles, run.bound.sqrt_alpha)):
            ax.fill_between(t, band[:, 0], band[:, -1], color=colour, alpha=0.12, linewidth=0)
            ax.plot(t, rmse, color=colour, linestyle=style, linewidth=1.4, label=label)
            if run.init == 0:  # the bound does not depend on the initial estimate
                ax.plot(t, bound, color=colour, linestyle=":", linewidth=1.0,
                        label=f"{run.spec.name}: sqrt(PCRB)")
    for ax in (ax_d, ax_a):
        ax.set_yscale("log")
    ax_d.set_ylabel(r"RMSE of $d$ (m)")
    ax_a.set_ylabel(r"RMSE of $\alpha$ (rad)")
    ax_a.set_xlabel("time $t$ (s)")
    if first < len(t):
        ax_d.set_xlim(t[max(first - 10, 0)], t[-1])
    ax_d.set_title(f"{study.scenario.name}: {study.n_runs} Monte Carlo runs; bands 5-95 % of |error|")
    ax_a.legend(loc="upper center", bbox_to_anchor=(0.5, -0.25), ncol=2, frameon=False)
    fig.tight_layout()
    return fig


def anees_figure(study):
    """Monte Carlo consistency against time: ANEES of each observer with its 95 % chi-square band.

    A consistent filter's ANEES stays inside the band (shaded grey; it
    depends only on the number of live runs); above it the filter is
    over-confident, below it over-cautious. The dotted line is the state
    dimension, 2, the ANEES's expected value. Log scale.

    Parameters
    ----------
    study : electroloc.montecarlo.MonteCarloStudy

    Returns
    -------
    matplotlib.figure.Figure
        One axis, ANEES (dimensionless) against time (s).
    """
    plt = pyplot()
    t = study.simulation.trajectory.t
    fig, ax = plt.subplots(figsize=(PAGE_WIDTH * 0.7, 3.0))
    first = len(t)
    banded = False
    for run, colour, style, label in _mc_series(study):
        c = run.consistency
        live = c.runs > 0
        if live.any():
            first = min(first, int(np.argmax(live)))
        # The band depends only on how many runs are live, so it is nearly
        # the same for every series: draw it in grey, edged, so that it
        # stays visible at large N where it is thin on a log axis.
        band_label = None if banded else "95 % chi-square band"
        ax.fill_between(t, c.anees_lower, c.anees_upper, color="0.55", alpha=0.35, linewidth=0.6,
                        edgecolor="0.35", label=band_label, zorder=1)
        banded = True
        ax.plot(t, c.anees, color=colour, linestyle=style, label=label, zorder=2)
    ax.axhline(2.0, color="0.3", linestyle=":", linewidth=0.8, label="state dimension (2)")
    ax.set_yscale("log")
    ax.set_ylabel("ANEES")
    ax.set_xlabel("time $t$ (s)")
    if first < len(t):
        ax.set_xlim(t[max(first - 10, 0)], t[-1])
    ax.set_title(f"{study.scenario.name}: ANEES over {study.n_runs} runs, 95 % chi-square bands")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2, frameon=False)
    fig.tight_layout()
    return fig
