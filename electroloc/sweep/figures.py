"""Maps of a sweep: heat maps over two axes, or lines over one, with the other axes fixed or reduced.

:func:`heatmap_figure` draws one statistic over two axes of a grid sweep,
one panel per observer (rows) and initial estimate (columns); every other
axis is either held at one of its values (``fixed``) or reduced over
(``reduce``: mean, min, max or median, ignoring missing values). Cells are
drawn on an even grid labelled with the axes' values (a logspace axis gets
evenly spaced decades), each annotated with its value when the map is
small enough to read. :func:`line_figure` draws one statistic against one
axis, a line per observer and initial estimate (colours: observers; line
styles: initial estimates), for a one-axis or zipped sweep.

Like :mod:`electroloc.plotting`, nothing here touches matplotlib's global
state; every function takes ``ax=``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..plotting import INIT_STYLES, PAGE_WIDTH, _axes_for, _styled, new_figure
from .metrics import METRICS
from .results import SweepResult, reduce_array
from .spec import FigureSpec, value_label

__all__ = ["DEFAULT_METRICS", "default_figures", "draw_figure", "heatmap_figure", "line_figure", "map_values"]

#: What the default figures draw.
DEFAULT_METRICS = ("share_true", "share_mirror", "share_false_detection", "convergence_time_median", "efficiency_d",
                   "anees_final")
#: Annotate each cell with its value up to this many cells along either axis.
ANNOTATE_UP_TO = 12
_SHARES = {m for m in METRICS if m.startswith("share_")}


def default_figures(result: SweepResult) -> list[FigureSpec]:
    """The figures of a sweep file without ``figures``: maps over its first two axes, or lines over its first."""
    axes = result.spec.axes
    if result.spec.combine == "grid" and len(axes) >= 2:
        return [FigureSpec(axes[0].name, axes[1].name, DEFAULT_METRICS)]
    return [FigureSpec(axes[0].name, None, DEFAULT_METRICS)]


def map_values(result: SweepResult, metric: str, x: str, y: str | None, fixed: Mapping[str, Any] | None = None,
               reduce: str = "mean") -> np.ndarray:
    """``metric`` over ``(x[, y], observer, start)``: the other axes fixed at a value or reduced.

    For a zipped sweep (one dimension, its cells), ``x`` orders nothing: the
    values follow the cells.
    """
    fixed = dict(fixed or {})
    values = result.array(metric)
    if result.spec.combine == "zip":
        return values
    names = [a.name for a in result.spec.axes]
    keep = [x] + ([y] if y is not None else [])
    index: list[Any] = []
    for name in names:
        if name in fixed:
            axis = result.spec.axis(name)
            index.append(_value_index(axis, fixed[name]))
        else:
            index.append(slice(None))
    values = values[tuple(index) + (slice(None), slice(None))]
    remaining = [n for n in names if n not in fixed]
    drop = [i for i, n in enumerate(remaining) if n not in keep]
    values = reduce_array(values, drop, reduce)
    remaining = [n for n in remaining if n in keep]
    order = [remaining.index(n) for n in keep] + [len(remaining), len(remaining) + 1]
    return np.transpose(values, order)


def _value_index(axis, value: Any) -> int:
    for i, v in enumerate(axis.values):
        if v == value or (isinstance(v, (int, float)) and isinstance(value, (int, float))
                          and np.isclose(float(v), float(value), rtol=1e-9, atol=0.0)):
            return i
    raise KeyError(f"{value!r} is not a value of the axis {axis.name}")


def tick_label(value: Any) -> str:
    """A value as a short tick label: 3 significant digits, exponents without padding (``3.16e-9``)."""
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        text = f"{value:.3g}"
        mantissa, e, exponent = text.partition("e")
        return f"{mantissa}e{int(exponent)}" if e else text
    return value_label(value)


def _ticks(axis) -> tuple[list[float], list[str]]:
    n = len(axis)
    step = max(1, int(np.ceil(n / 8)))  # at most about 8 labels
    idx = list(range(0, n, step))
    return [float(i) for i in idx], [tick_label(axis.values[i]) for i in idx]


def _subtitle(spec: FigureSpec, result: SweepResult) -> str:
    others = [a.name for a in result.spec.axes if a.name not in (spec.x, spec.y)]
    parts = [f"{n} = {value_label(spec.fixed[n])}" for n in others if n in spec.fixed]
    reduced = [n for n in others if n not in spec.fixed]
    if reduced:
        parts.append(f"{spec.reduce} over {', '.join(reduced)}")
    return "; ".join(parts)


def _metric_label(metric: str) -> str:
    unit = METRICS[metric][0]
    return metric if unit == "1" else f"{metric} ({unit})"


@_styled
def heatmap_figure(result: SweepResult, spec: FigureSpec, metric: str, ax=None):
    """A heat map of ``metric`` over ``spec.x`` (horizontal) and ``spec.y`` (vertical).

    Parameters
    ----------
    result : SweepResult
        A grid sweep with at least two axes.
    spec : FigureSpec
        The axes, the fixed values and the reduction of the other axes.
    metric : str
        A statistic of :data:`~electroloc.sweep.metrics.METRICS`.
    ax : sequence of Axes, optional
        One per observer and initial estimate, row by row.

    Returns
    -------
    matplotlib.figure.Figure
    """
    values = map_values(result, metric, spec.x, spec.y, spec.fixed, spec.reduce)  # (x, y, observer, start)
    n_obs, n_starts = values.shape[2], values.shape[3]
    xa, ya = result.spec.axis(spec.x), result.spec.axis(spec.y)  # type: ignore[arg-type]  # a heat map has a y

    def make():
        fig = new_figure(PAGE_WIDTH, 0.5 + 2.1 * n_obs)
        return fig, fig.subplots(n_obs, n_starts, squeeze=False, sharex=True, sharey=True)

    fig, axes = _axes_for(ax, n_obs * n_starts, make)
    finite = values[np.isfinite(values)]
    if metric in _SHARES:
        vmin, vmax = 0.0, 1.0
    elif finite.size:
        vmin, vmax = float(finite.min()), float(finite.max())
        if vmin == vmax:
            vmin, vmax = vmin - 0.5 * abs(vmin or 1.0), vmax + 0.5 * abs(vmax or 1.0)
    else:
        vmin, vmax = 0.0, 1.0
    norm = None
    if metric.startswith(("efficiency", "anees")) and finite.size and vmin > 0 and vmax / vmin > 100:
        from matplotlib.colors import LogNorm

        norm = LogNorm(vmin, vmax)
    import matplotlib

    cmap = matplotlib.colormaps["viridis"].with_extremes(bad="0.85")
    mesh = None
    annotate = len(xa) <= ANNOTATE_UP_TO and len(ya) <= ANNOTATE_UP_TO
    for o in range(n_obs):
        for s in range(n_starts):
            a = axes[o * n_starts + s]
            grid = np.ma.masked_invalid(values[:, :, o, s].T)  # rows: y, columns: x
            kwargs: dict[str, Any] = {"norm": norm} if norm is not None else {"vmin": vmin, "vmax": vmax}
            mesh = a.pcolormesh(np.arange(len(xa) + 1) - 0.5, np.arange(len(ya) + 1) - 0.5, grid, cmap=cmap,
                                shading="flat", **kwargs)
            a.grid(False)
            if annotate:
                for i in range(len(xa)):
                    for j in range(len(ya)):
                        v = values[i, j, o, s]
                        text = "-" if not np.isfinite(v) else f"{v:.2g}"
                        shade = mesh.cmap(mesh.norm(v)) if np.isfinite(v) else (0.85, 0.85, 0.85, 1)
                        light = 0.299 * shade[0] + 0.587 * shade[1] + 0.114 * shade[2] > 0.5
                        a.text(i, j, text, ha="center", va="center", fontsize=5, color="0.1" if light else "white")
            a.set_xticks(*_ticks(xa))
            a.set_yticks(*_ticks(ya))
            title = f"{result.observers[o]}, start {s}"
            init_d = map_values(result, "init_d", spec.x, spec.y, spec.fixed, spec.reduce)[..., o, s]
            init_a = map_values(result, "init_alpha", spec.x, spec.y, spec.fixed, spec.reduce)[..., o, s]
            if np.isfinite(init_d).all() and np.ptp(init_d) == 0 and np.ptp(init_a) == 0:
                title += f" [{init_d.flat[0]:g} m, {init_a.flat[0]:+g} rad]"
            a.set_title(title)
            if o == n_obs - 1:
                a.set_xlabel(xa.label)
            if s == 0:
                a.set_ylabel(ya.label)
    if mesh is not None:
        bar = fig.colorbar(mesh, ax=axes, shrink=0.9)
        bar.set_label(_metric_label(metric))
    sub = _subtitle(spec, result)
    fig.suptitle(f"{result.spec.name}: {metric}" + (f" ({sub})" if sub else ""))
    return fig


@_styled
def line_figure(result: SweepResult, spec: FigureSpec, metric: str, ax=None):
    """``metric`` against ``spec.x`` (or the cells of a zipped sweep), one line per observer and initial estimate."""
    values = map_values(result, metric, spec.x, None, spec.fixed, spec.reduce)  # (x, observer, start)
    xa = result.spec.axis(spec.x)

    def make():
        fig = new_figure(PAGE_WIDTH / 2, 2.4)
        return fig, fig.subplots()

    fig, (a,) = _axes_for(ax, 1, make)
    numeric = xa.numeric
    x = np.array([float(v) for v in xa.values]) if numeric else np.arange(len(xa), dtype=float)
    for o, obs in enumerate(result.observers):
        for s in range(values.shape[2]):
            y = values[:, o, s]
            if not np.isfinite(y).any():
                continue
            a.plot(x, y, color=f"C{o}", linestyle=INIT_STYLES[s % len(INIT_STYLES)], marker="o", markersize=2.5,
                   label=f"{obs}, start {s}")
    if xa.spacing == "logspace" and numeric and (x > 0).all():
        a.set_xscale("log")
    if not numeric:
        a.set_xticks(*_ticks(xa))
    if metric in _SHARES:
        a.set_ylim(-0.03, 1.03)
    a.set_xlabel(xa.label if result.spec.combine == "grid" else f"{xa.label} (zipped with the other axes)")
    a.set_ylabel(_metric_label(metric))
    sub = _subtitle(spec, result) if result.spec.combine == "grid" else ""
    a.set_title(f"{result.spec.name}: {metric}" + (f"\n({sub})" if sub else ""))
    a.legend(loc="best")
    return fig


def draw_figure(result: SweepResult, spec: FigureSpec, metric: str):
    """:func:`heatmap_figure` when ``spec`` has a ``y``, else :func:`line_figure`."""
    return heatmap_figure(result, spec, metric) if spec.y is not None else line_figure(result, spec, metric)


def figure_names(specs: Sequence[FigureSpec]) -> list[list[str]]:
    """File stems of each spec's figures: ``<metric>-<x>-<y>`` (``-2``, ``-3`` ... for repeats of a pair)."""
    seen: dict[str, int] = {}
    out = []
    for spec in specs:
        stem = f"{spec.x}-{spec.y}" if spec.y is not None else spec.x
        seen[stem] = seen.get(stem, 0) + 1
        suffix = "" if seen[stem] == 1 else f"-{seen[stem]}"
        out.append([f"{m}-{stem}{suffix}" for m in spec.metrics])
    return out
