"""Figure layout, without borrowing matplotlib's global state.

Every figure is a :class:`matplotlib.figure.Figure` built directly, with its
own Agg canvas: pyplot is never imported, so no backend is chosen or
changed, and no figure is registered anywhere. The house style
(:data:`STYLE`) is applied in a local :func:`style_context` around each
drawing call and each save, so importing this module or calling any of its
functions leaves ``matplotlib.rcParams`` exactly as it was.

Every figure function takes ``ax=``: ``None`` (the default) lays out a new
figure at print size, or the caller's own axes (one, or a sequence for the
multi-panel figures, in the order documented) are drawn into. Either way
the figure is returned.

Conventions shared by the figures:

* one colour per observer, one line style per initial estimate; series are
  drawn widest first and each later one narrower on top, so series that
  coincide (runs from a shared start, observers that agree) stay visible
  as nested stripes;
* log axes are zero-safe: an exact zero is drawn on the panel's floor and
  labelled as such, never dropped;
* Monte Carlo statistics carry the number of live runs they are over, and
  spans with fewer than :data:`THIN_RUNS` live runs are hatched.
"""

from __future__ import annotations

import contextlib
import functools
import math
import textwrap
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputError
from ..outputs import FIGURE_FORMATS

#: A figure width that fits one column of a two-column paper, in inches.
COLUMN_WIDTH = 3.5
#: The full text width of a two-column paper, in inches.
PAGE_WIDTH = 7.0

#: The house style: print-size fonts (7 pt at the figure's own width),
#: light grids, TrueType fonts in PDF (journals refuse Type 3) and a fixed
#: SVG hash salt so that SVG files are byte-stable.
STYLE: dict[str, Any] = {
    "figure.dpi": 150,
    "savefig.dpi": 300,
    "savefig.bbox": "tight",
    "savefig.pad_inches": 0.03,
    "font.size": 7,
    "axes.titlesize": 7.5,
    "axes.labelsize": 7,
    "legend.fontsize": 6.5,
    "legend.frameon": False,
    "legend.handlelength": 2.6,
    "xtick.labelsize": 6.5,
    "ytick.labelsize": 6.5,
    "axes.linewidth": 0.6,
    "xtick.major.width": 0.6,
    "ytick.major.width": 0.6,
    "xtick.minor.width": 0.4,
    "ytick.minor.width": 0.4,
    "axes.grid": True,
    "grid.alpha": 0.3,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.0,
    "hatch.linewidth": 0.5,
    "pdf.fonttype": 42,
    "svg.hashsalt": "electroloc",
}

#: Metadata written into each format: no creation date, so that the same
#: input gives byte-identical files.
_METADATA = {
    "png": {"Software": "electroloc"},
    "svg": {"Creator": "electroloc", "Date": None},
    "pdf": {"Creator": "electroloc", "Producer": "electroloc", "CreationDate": None},
}

#: Line styles that tell initial estimates apart (colours tell observers apart).
INIT_STYLES = ("--", ":", "-.", (0, (5, 1, 1, 1)))

#: Monte Carlo statistics over fewer live runs than this are marked as thin.
THIN_RUNS = 10

#: Colours of the two states of an indistinguishable pair (Fig. 12).
PAIR_COLOURS = ("0.1", "C3")

#: At most this many indistinguishable pairs are drawn as robots per scenario.
MAX_PAIR_PANELS = 6


# ------------------------------------------------------------------ style, save
@contextlib.contextmanager
def style_context() -> Iterator[None]:
    """The house style (:data:`STYLE`) for the duration of a ``with`` block only."""
    import matplotlib

    # matplotlib >= 3.8 types the keys as literals; 3.7 has no types (hence unused-ignore).
    with matplotlib.rc_context(STYLE):  # type: ignore[arg-type, unused-ignore]
        yield


def _styled(func):
    """Run a drawing function inside :func:`style_context`."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        with style_context():
            return func(*args, **kwargs)

    return wrapper


def new_figure(width: float, height: float):
    """A constrained-layout Figure of ``width`` x ``height`` inches on its own Agg canvas (no pyplot)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    with style_context():
        fig = Figure(figsize=(width, height), layout="constrained")
        FigureCanvasAgg(fig)
    return fig


def check_figure_format(figure_format: str) -> str:
    """Return ``figure_format`` if it is one of :data:`FIGURE_FORMATS`.

    Raises
    ------
    OutputError
    """
    if figure_format not in FIGURE_FORMATS:
        raise OutputError(f"figure format '{figure_format}' is not one of {', '.join(FIGURE_FORMATS)}")
    return figure_format


def save(fig, path: str | Path) -> Path:
    """Save ``fig`` in the format its suffix names (``.png``, ``.svg`` or ``.pdf``).

    The house style is applied while saving (tick labels are made at draw
    time), and the files carry no date, so they are byte-stable.

    Raises
    ------
    OutputError
        The suffix is not a supported format.
    """
    path = Path(path)
    figure_format = check_figure_format(path.suffix.lstrip(".").lower())
    path.parent.mkdir(parents=True, exist_ok=True)
    with style_context():
        fig.savefig(path, format=figure_format, metadata=_METADATA[figure_format])
    return path


def _axes_for(ax, count: int, make) -> tuple[Any, list]:
    """``(figure, axes)``: the caller's ``ax`` checked to hold ``count`` axes, or new ones from ``make()``."""
    if ax is None:
        fig, axes = make()
        return fig, list(np.atleast_1d(axes).ravel())
    axes = [ax] if hasattr(ax, "plot") else list(ax)
    if len(axes) != count or not all(hasattr(a, "plot") for a in axes):
        raise ValueError(f"ax must be {count} matplotlib Axes, got {len(axes)}")
    return axes[0].figure, axes


def _nested_widths(count: int, widest: float = 1.9, narrowest: float = 0.8) -> list[float]:
    """Line widths for ``count`` series drawn in order, widest first, so that coinciding ones nest."""
    if count <= 1:
        return [1.2] * count
    return [widest - (widest - narrowest) * k / (count - 1) for k in range(count)]


#: Marker shapes that tell observers apart where their lines coincide.
OBSERVER_MARKERS = ("o", "s", "^", "D", "v", "P")


def _series_styles(keys: Sequence[tuple[int, int]], first: int, last: int, markers: int = 8) -> list[dict]:
    """Line keyword arguments for series ``(observer index, initial-estimate index)``, in drawing order.

    Colour by observer, dash by initial estimate, widths nested (widest
    first), and a few markers (shape by observer, filled for even initial
    estimates, open for odd) staggered along the visible samples
    ``first..last``, so that every series shows even where several
    coincide exactly.
    """
    widths = _nested_widths(len(keys))
    step = max((last - first) // max(markers, 1), 1)
    out = []
    for k, ((n, i), width) in enumerate(zip(keys, widths)):
        color = f"C{n}"
        out.append({
            "color": color, "linestyle": INIT_STYLES[i % len(INIT_STYLES)], "linewidth": width,
            "marker": OBSERVER_MARKERS[n % len(OBSERVER_MARKERS)], "markersize": 3.2,
            "markerfacecolor": color if i % 2 == 0 else "white", "markeredgecolor": color, "markeredgewidth": 0.7,
            "markevery": (first + int(step * (k + 0.5) / len(keys)), step), "dash_capstyle": "butt",
        })
    return out


def _log_floor(arrays, default: float = 1.0) -> float:
    """A floor for a log axis: a decade below the smallest positive finite value of ``arrays``."""
    lowest = [float(np.min(a[(a > 0) & np.isfinite(a)])) for a in map(np.asarray, arrays)
              if np.any((a > 0) & np.isfinite(a))]
    return min(lowest, default=default) / 10.0


def _on_floor(values: np.ndarray, floor: float) -> np.ndarray:
    """``values`` for a log axis: exact zeros raised to ``floor`` (NaN kept, a gap)."""
    values = np.asarray(values, dtype=np.float64)
    return np.where(values == 0.0, floor, values)


def _format_length(value: float) -> str:
    """A length (m) in km, m, mm or µm, two significant digits."""
    if not np.isfinite(value):
        return "∞"
    for unit, scale in (("km", 1e3), ("m", 1.0), ("mm", 1e-3)):
        if value >= scale:
            return f"{_significant(value / scale)} {unit}"
    return f"{_significant(value / 1e-6)} µm"


def _spans(mask: np.ndarray, t: np.ndarray) -> list[tuple[float, float]]:
    """Maximal runs of ``mask`` as ``(t_first, t_last)``, each widened by half a sample either side."""
    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        return []
    half = 0.5 * float(t[1] - t[0]) if len(t) > 1 else 0.5
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return [(float(t[a]) - half, float(t[b - 1]) + half) for a, b in zip(edges[::2], edges[1::2])]


# ------------------------------------------------------------------ robots, walls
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
    from ..observe import run_metrics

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


# ------------------------------------------------------------------ estimates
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


# ------------------------------------------------------------------ observability
def _pair_is_image(pair, ob, result) -> bool:
    """Whether a search pair is a proved symmetry's image of its ``X1``, inside that symmetry's interval."""
    from ..motion import wrap_angle

    s = result.settings
    for proved in (p for p in ob.pairs if p.kind == "symmetry"):
        if not (proved.t_start - 1e-9 <= pair.t_start and pair.t_end <= proved.t_end + 1e-9):
            continue
        for sym in ob.symmetries:
            if sym.label != proved.map:
                continue
            d2, a2 = sym.map.apply(pair.d1, pair.alpha1)
            if (abs(float(d2) - pair.d2) <= 0.01 * s.d_ref
                    and abs(float(wrap_angle(float(a2) - pair.alpha2))) <= 0.01 * s.alpha_ref):
                return True
    return False


def _pair_kinds(result, ob) -> tuple[list, list, list]:
    """An observer's pairs split into proved symmetries, search pairs that find a symmetry's image, and the rest."""
    proved = [p for p in ob.pairs if p.kind == "symmetry"]
    search = [p for p in ob.pairs if p.kind != "symmetry"]
    images = [p for p in search if _pair_is_image(p, ob, result)]
    found = [p for p in search if not _pair_is_image(p, ob, result)]
    return proved, images, found


def _map_label(label: str) -> str:
    """``alpha -> -alpha`` as ``α → −α``."""
    return label.replace("alpha", "α").replace("->", "→").replace("-α", "−α")


def _draw_pair_strip(ax, result) -> None:
    """One row per observer and kind: proved symmetries solid, the search's pairs hatched or open."""
    rows: list[tuple[str, str, bool]] = []  # (label, colour, has bars)
    for n, ob in enumerate(result.observers):
        color = f"C{n}"
        proved, images, found = _pair_kinds(result, ob)
        y = len(rows)
        for p in proved:
            ax.broken_barh([(p.t_start, p.t_end - p.t_start)], (y - 0.38, 0.76), facecolors=color, alpha=0.6,
                           linewidth=0)
            ax.text(0.5 * (p.t_start + p.t_end), y, _map_label(p.map), ha="center", va="center", fontsize=5.5,
                    color="white", clip_on=True)
        rows.append((f"{ob.observer} proved", color, bool(proved)))
        y = len(rows)
        for p in images:
            ax.broken_barh([(p.t_start, p.t_end - p.t_start)], (y - 0.38, 0.76), facecolors="none",
                           edgecolors=color, hatch="////", linewidth=0.6)
        for p in found:
            ax.broken_barh([(p.t_start, p.t_end - p.t_start)], (y - 0.38, 0.76), facecolors="white",
                           edgecolors=color, linewidth=0.9)
            ax.text(0.5 * (p.t_start + p.t_end), y, f"{p.output_gap:.2g}", ha="center", va="center",
                    fontsize=5, color=color, clip_on=True)
        rows.append((f"{ob.observer} search", color, bool(images or found)))
    for y, (_, _, has_bars) in enumerate(rows):
        if not has_bars:
            ax.text(0.5, y, "none", transform=ax.get_yaxis_transform(), ha="center", va="center", fontsize=5.5,
                    color="0.45")
    ax.set_yticks(range(len(rows)), [r[0] for r in rows])
    for tick, (_, color, _) in zip(ax.get_yticklabels(), rows):
        tick.set_color(color)
    ax.set_ylim(len(rows) - 0.5, -0.5)
    ax.grid(False, axis="y")
    ax.tick_params(axis="y", length=0, labelsize=5.5)
    ax.set_title(f"{result.scenario.name}: observability (order {result.settings.order})")


def _draw_log_series(ax, t, series: Sequence[tuple[np.ndarray, dict]], what: str,
                     include: Sequence[np.ndarray] = ()) -> float:
    """Draw ``(values, line kwargs)`` on a log axis: zeros on a floor, ``inf`` on a ceiling, both labelled.

    The limits span the positive finite values of the series and of
    ``include`` (reference lines drawn by the caller), plus the floor and
    ceiling where used. Returns the floor.
    """
    values = [np.asarray(v, dtype=np.float64) for v, _ in series]
    finite = ([v[np.isfinite(v) & (v > 0)] for v in values]
              + [np.ravel(np.asarray(r, dtype=np.float64)) for r in include])
    floor = _log_floor(finite)
    lowest, highest = 10.0 * floor, max((float(np.max(f)) for f in finite if f.size), default=1.0)
    ceiling = 10.0 * highest
    notes = []
    for v, kw in series:
        ax.plot(t, np.where(np.isposinf(v), ceiling, _on_floor(v, floor)), **kw)
        name = kw.get("label", "")
        if np.any(v == 0):
            notes.append((f"{name}: {what} = 0, drawn at the floor", floor, kw.get("color")))
        if np.any(np.isposinf(v)):
            notes.append((f"{name}: {what} = ∞ (singular), drawn at the top", ceiling, kw.get("color")))
    for k, (text, y, color) in enumerate(notes):
        low = y == floor
        ax.annotate(text, xy=(1.0, y), xycoords=("axes fraction", "data"),
                    xytext=(-3, 2 + 7 * k if low else -2 - 7 * k),
                    textcoords="offset points", fontsize=5.5, color=color, ha="right", va="bottom" if low else "top")
    ax.set_yscale("log")
    zeros = any((v == 0).any() for v in values)
    infinite = any(np.isposinf(v).any() for v in values)
    ax.set_ylim(floor / 2 if zeros else lowest / 2, ceiling * 2 if infinite else highest * 2)
    return floor


def _significant(value: float, digits: int = 2) -> str:
    """``value`` to ``digits`` significant digits, without an exponent below 1e5."""
    if not np.isfinite(value):
        return "∞" if value > 0 else "-"
    rounded = float(f"{value:.{digits}g}")
    return f"{rounded:g}" if 1e-4 <= abs(rounded) < 1e5 or rounded == 0 else f"{rounded:.{digits - 1}e}"


@_styled
def observability_figure(result, ax=None):
    """Observability against time, both observers (Sec. IV-A): pairs, rank and what the rank means in practice.

    Five panels sharing the time axis:

    1. the indistinguishable pairs, one row per observer and kind: a
       proved symmetry over its interval (solid, labelled with its map);
       the numerical search's pairs, hatched where the pair found is that
       symmetry's image and open, with its output gap in noise standard
       deviations, where it is only the search's best-found pair, which
       nothing proves;
    2. the rank of the scaled observability matrix;
    3. and 4. the Cramer-Rao bounds on ``d`` (m) and ``alpha`` (rad) of
       the state at each window's start from the window's data, beside the
       scenario's convergence tolerance: a full rank whose bound is far
       above the tolerance means the wall is observable in principle but
       not in practice. Windows running past the end leave a gap;
    5. ``sigma_min`` (noise units) with the rank threshold ``tol``.

    Log panels are zero-safe: ``sigma_min = 0`` (a structural rank drop)
    is drawn on the floor, an infinite bound (a singular FIM) at the top,
    each labelled.

    Parameters
    ----------
    result : electroloc.observability.ObservabilityResult
    ax : sequence of five matplotlib.axes.Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    observers = result.observers
    strip_rows = 2 * len(observers)

    def make():
        fig = new_figure(COLUMN_WIDTH, 5.6 + 0.11 * strip_rows)
        axes = fig.subplots(5, 1, sharex=True,
                            gridspec_kw={"height_ratios": [0.16 * strip_rows + 0.2, 0.55, 1.0, 1.0, 1.0]})
        return fig, axes

    fig, (ax_p, ax_r, ax_cd, ax_ca, ax_s) = _axes_for(ax, 5, make)
    t = result.trajectory.t
    tol = result.scenario.convergence
    window = result.settings.window
    _draw_pair_strip(ax_p, result)

    widths = _nested_widths(len(observers), widest=2.4, narrowest=1.0)
    for i, (ob, width) in enumerate(zip(observers, widths)):
        ax_r.step(t, ob.ranks.rank, where="post", color=f"C{i}", linewidth=width, label=ob.observer)
    ax_r.set_ylim(-0.3, 2.4)
    ax_r.set_yticks([0, 1, 2])
    ax_r.set_ylabel("rank")

    for axis, key, tolerance, unit, symbol in ((ax_cd, "crb_d", tol.tol_d, "m", "d"),
                                               (ax_ca, "crb_alpha", tol.tol_alpha, "rad", r"\alpha")):
        series = []
        for i, (ob, width) in enumerate(zip(observers, widths)):
            series.append((getattr(ob.fisher, key), {"color": f"C{i}", "linewidth": width, "label": ob.observer}))
        _draw_log_series(axis, t, series, "CRB", include=[np.array([tolerance])])
        axis.axhline(tolerance, color="0.25", linestyle=(0, (4, 2)), linewidth=0.8, zorder=1)
        lo, hi = (math.log10(v) for v in axis.get_ylim())
        below = (math.log10(tolerance) - lo) / (hi - lo) > 0.5  # the label on the side with room
        axis.annotate(f"convergence tolerance {tolerance:g} {unit}", (0.0, tolerance),
                      xycoords=("axes fraction", "data"),
                      xytext=(2, -2 if below else 2), textcoords="offset points", ha="left",
                      va="top" if below else "bottom", fontsize=5.5, color="0.25")
        axis.set_ylabel(f"CRB on ${symbol}$ ({unit})")
        # The practical meaning of the rank, in words: the median bound
        # over the run (an infinite bound counts as infinite).
        medians = []
        for ob in observers:
            v = getattr(ob.fisher, key)
            v = v[~np.isnan(v)]
            if v.size:
                m = float(np.median(v))
                medians.append(f"{ob.observer} {_format_length(m) if unit == 'm' else _significant(m) + ' rad'}")
        if medians:
            axis.set_title(f"median over the run: {', '.join(medians)}", loc="right", fontsize=5.5, pad=2)
        missing = np.all([~np.isfinite(getattr(ob.fisher, key)) & ~np.isinf(getattr(ob.fisher, key))
                          for ob in observers], axis=0)
        for a, b in _spans(missing, t):
            axis.axvspan(a, b, color="0.9", linewidth=0, zorder=0)

    series = []
    for i, (ob, width) in enumerate(zip(observers, widths)):
        series.append((ob.ranks.sigma_min, {"color": f"C{i}", "linewidth": width, "label": ob.observer}))
    _draw_log_series(ax_s, t, series, r"$\sigma_{min}$", include=[ob.ranks.tol[ob.ranks.tol > 0] for ob in observers])
    for i, ob in enumerate(observers):
        # Offset dash patterns: the observers' thresholds often coincide.
        ax_s.plot(t, ob.ranks.tol, color=f"C{i}", linestyle=(2 * i, (2, 2 + 2 * len(observers))), linewidth=0.9)
    ax_s.set_ylabel(r"$\sigma_{min}$ (noise units)")
    ax_s.set_xlabel("time $t$ (s)")
    ax_s.set_xlim(t[0], t[-1])
    if ax is None:
        handles: list[Any] = [Line2D([], [], color=f"C{i}", linewidth=w) for i, w in enumerate(widths)]  # and patches
        labels = [f"{ob.observer} ({ob.sensor})" for ob in observers]
        handles += [Line2D([], [], color="0.3", linestyle=(0, (2, 2)), linewidth=0.9),
                    Patch(facecolor="0.5", alpha=0.55, linewidth=0),
                    Patch(facecolor="none", edgecolor="0.3", hatch="////", linewidth=0.6),
                    Patch(facecolor="white", edgecolor="0.3", linewidth=0.9),
                    Patch(facecolor="0.9", linewidth=0)]
        labels += ["rank threshold tol (dashed)", "proved symmetry", "search finds the symmetry's image",
                   "search only, not proved (output gap, σ)", f"no full {window:g} s window left"]
        fig.legend(handles, labels, loc="outside lower center", ncol=2, handlelength=1.8, columnspacing=0.8, fontsize=6)
    return fig


# ------------------------------------------------------------------ Fig. 12
def indistinguishable_cases(result) -> list[dict]:
    """The pairs :func:`indistinguishable_figure` draws, in order.

    Per observer: every proved symmetry pair (``kind`` ``proved``, with in
    ``confirmed`` the number of search windows that found its image), then
    every search pair that is not a symmetry's image (``kind`` ``found``);
    at most :data:`MAX_PAIR_PANELS` in all. Each case is a dict with
    ``observer``, ``pair`` (an :class:`electroloc.observability.Pair`),
    ``kind`` and ``confirmed``.
    """
    cases = []
    for ob in result.observers:
        proved, images, found = _pair_kinds(result, ob)
        for p in proved:
            again = sum(1 for q in images if p.t_start - 1e-9 <= q.t_start and q.t_end <= p.t_end + 1e-9)
            cases.append({"observer": ob.observer, "pair": p, "kind": "proved", "confirmed": again})
        for p in found:
            cases.append({"observer": ob.observer, "pair": p, "kind": "found", "confirmed": 0})
    return cases[:MAX_PAIR_PANELS]


def _state_track(result, t_start: float, t_end: float, d0: float, alpha0: float, offset: float):
    """Track ``(x, y, psi)`` of a state started at ``(d0, alpha0)`` at ``t_start`` under the scenario's inputs.

    Drawn with the wall as the line ``x = 0`` and the robot to its right
    (normal ``pi``), so ``x`` is the distance to the wall; the centre starts
    at ``y = offset`` (the position along the wall is arbitrary). Eq. (8) in
    world form: ``psi`` follows the true yaw, the centre moves at ``V`` along
    ``psi`` (trapezoidal sums of the sampled inputs, accurate to ``dt**2``,
    enough for a drawing).
    """
    tr = result.trajectory
    k0 = int(np.searchsorted(tr.t, t_start - 1e-9))
    k1 = int(np.searchsorted(tr.t, t_end - 1e-9))
    k1 = max(min(k1, len(tr.t) - 1), k0)
    sl = slice(k0, k1 + 1)
    psi = math.pi + alpha0 + (tr.alpha[sl] - tr.alpha[k0])
    t = tr.t[sl]
    vx, vy = tr.V[sl] * np.cos(psi), tr.V[sl] * np.sin(psi)
    steps = np.diff(t)
    x = d0 + np.concatenate([[0.0], np.cumsum(0.5 * (vx[1:] + vx[:-1]) * steps)])
    y = offset + np.concatenate([[0.0], np.cumsum(0.5 * (vy[1:] + vy[:-1]) * steps)])
    return x, y, psi


@_styled
def indistinguishable_figure(result, ax=None):
    """Fig. 12: indistinguishable states drawn as robots beside the wall.

    One panel per pair (:func:`indistinguishable_cases`), the wall on the
    left (hatched behind it), so that across is the distance to the wall:
    the two states ``X1`` (black) and ``X2`` (red) at the start of the
    pair's interval, drawn as the dipole at their distance ``d`` and angle
    ``alpha`` to the wall normal, head arrowed, side by side (where along
    the wall is arbitrary); and the tracks both follow under the same
    inputs over the first search window of the interval, each ending at a
    faint robot. The title says whether the pair is a proved symmetry (and
    in how many windows the search found it too) or only the search's
    best-found pair, which nothing proves; below each panel are the states, the
    interval and the output gap in noise standard deviations. Observers
    with no pair are named below the panels.

    Parameters
    ----------
    result : electroloc.observability.ObservabilityResult
    ax : sequence of matplotlib.axes.Axes, optional
        One per case of :func:`indistinguishable_cases` (one if there is none).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.ticker import MaxNLocator, MultipleLocator

    from ..motion import wrap_angle

    cases = indistinguishable_cases(result)
    p = result.scenario.params
    L = p["spacing"]
    window = result.settings.window
    total = sum(len(ob.pairs) for ob in result.observers)
    without = [ob.observer for ob in result.observers if not ob.pairs]
    drawn = []
    for case in cases:
        pr = case["pair"]
        end = min(pr.t_end, pr.t_start + window)
        # Side by side, the one drifting further up the wall on top, so that
        # the tracks part rather than cross.
        up1, up2 = -math.sin(pr.alpha1), -math.sin(pr.alpha2)
        sign = 1.0 if up1 >= up2 else -1.0
        offsets = (sign * 0.8 * L, -sign * 0.8 * L)
        tracks = [_state_track(result, pr.t_start, end, d, a, o)
                  for (d, a), o in zip(((pr.d1, pr.alpha1), (pr.d2, pr.alpha2)), offsets)]
        drawn.append((case, end, tracks))
    columns = max(min(len(cases), 3), 1)
    rows = max(math.ceil(len(cases) / columns), 1)

    def make():
        fig = new_figure(max(2.35 * columns, COLUMN_WIDTH), 2.45 * rows + 0.35)
        return fig, list(fig.subplots(rows, columns, squeeze=False).ravel())

    fig, axes = _axes_for(ax, max(len(cases), 1) if ax is not None else rows * columns, make)
    for extra in axes[max(len(cases), 1):]:
        extra.remove()
    axes = axes[:max(len(cases), 1)]
    # One scale for every panel, so that distances compare across pairs.
    reach = 0.5 * L + 2 * p["radius"]
    pts = (np.concatenate([np.column_stack(tr[:2]) for _, _, tracks in drawn for tr in tracks]) if drawn
           else np.zeros((1, 2)))
    y_lo, y_hi = float(np.min(pts[:, 1])) - reach - 0.2, float(np.max(pts[:, 1])) + reach + 0.45
    x_hi = float(np.max(pts[:, 0])) + reach + 0.3
    for k, (a, (case, end, tracks)) in enumerate(zip(axes, drawn)):
        pr = case["pair"]
        _wall(a, (0.0, 0.0), math.pi, np.array([y_lo - 1.0, y_hi + 1.0]), 0.12)
        for j, ((x, y, psi), color, name) in enumerate(zip(tracks, PAIR_COLOURS, ("X1", "X2"))):
            a.plot(x, y, color=color, linewidth=0.9, linestyle="-" if j == 0 else (0, (3, 1.5)), zorder=3)
            if len(x) > 1:
                _robot(a, x[-1], y[-1], psi[-1], L, p["radius"], color, alpha=0.3, zorder=3.5)
            _robot(a, x[0], y[0], psi[0], L, p["radius"], color, zorder=4 + j)
            # The name beside the tail, on the far side from the other robot.
            tail = (x[0] - 0.5 * L * math.cos(psi[0]), y[0] - 0.5 * L * math.sin(psi[0]))
            above = y[0] >= 0
            a.annotate(name, tail, xytext=(4, 5 if above else -5), textcoords="offset points", ha="left",
                       va="bottom" if above else "top", fontsize=7, fontweight="bold", color=color, zorder=7)
        if case["kind"] == "proved":
            again = (f"\nalso found by the search in {case['confirmed']} window(s)" if case["confirmed"]
                     else "\nnot found by the search")
            a.set_title(f"({chr(97 + k)}) {case['observer']}: proved symmetry {_map_label(pr.map)}{again}",
                        fontsize=6.5)
        else:
            a.set_title(f"({chr(97 + k)}) {case['observer']}: best-found pair\nof the search only, not proved",
                        fontsize=6.5)
        a.annotate(
               f"X1 = [{pr.d1:.2f} m, {float(wrap_angle(pr.alpha1)):+.2f} rad], "
               f"X2 = [{pr.d2:.2f} m, {float(wrap_angle(pr.alpha2)):+.2f} rad]\n"
               f"indistinguishable over t = {pr.t_start:g}-{pr.t_end:g} s, output gap "
               f"{_significant(pr.output_gap)} σ;\ntracks over {pr.t_start:g}-{end:g} s",
               (0.5, 0.0), xycoords="axes fraction", xytext=(0, -22), textcoords="offset points",
               ha="center", va="top", fontsize=5.5, linespacing=1.3)
        a.set_xlim(-0.2, x_hi)
        a.set_ylim(y_lo, y_hi)
        a.set_aspect("equal", adjustable="box")
        # 1 m ticks at the paper's scale; a wall far away (10^5 m is valid) must not ask for 10^5 ticks.
        for axis, span in ((a.xaxis, x_hi + 0.2), (a.yaxis, y_hi - y_lo)):
            axis.set_major_locator(MultipleLocator(1.0) if span <= 20 else MaxNLocator(6))
        a.set_xlabel("distance from the wall (m)", labelpad=1)
        a.set_ylabel("along the wall (m)", labelpad=1)
    if not cases:
        a = axes[0]
        a.set_axis_off()
        a.text(0.5, 0.5, "no indistinguishable pair found", ha="center", va="center", transform=a.transAxes)
    if ax is None:
        fig.suptitle(f"{result.scenario.name}: indistinguishable states (Fig. 12)", fontsize=7)
        notes = ["X1 black, X2 red, driven by the same inputs"]
        if without:
            notes.append(f"no pair for {', '.join(without)}")
        shown = len(cases) + sum(c["confirmed"] for c in cases)
        if total > shown:
            notes.append(f"{total - shown} more pair(s) in indistinguishable.csv")
        fig.supxlabel(textwrap.fill("; ".join(notes), int(17 * fig.get_figwidth())), fontsize=6)
    return fig


# ------------------------------------------------------------------ Monte Carlo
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


__all__ = [
    "COLUMN_WIDTH", "FIGURE_FORMATS", "PAGE_WIDTH", "STYLE", "along_figure", "anees_figure", "calibration_figure",
    "check_figure_format", "draw_path", "error_map_figure", "estimates_figure", "indistinguishable_cases",
    "indistinguishable_figure", "new_figure", "observability_figure", "path_figure", "paths_figure", "rmse_figure",
    "save", "style_context",
]


# The physics figures live in their own module; import them here so that
# ``plotting.error_map_figure`` and friends are found where the others are.
from .physics import along_figure, calibration_figure, error_map_figure  # noqa: E402
