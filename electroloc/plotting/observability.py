"""Observability against time (Sec. IV-A) and the indistinguishable states drawn as robots (Fig. 12)."""

from __future__ import annotations

import math
import textwrap
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..motion import wrap_angle
from .style import (
    COLUMN_WIDTH,
    _axes_for,
    _format_length,
    _log_floor,
    _nested_widths,
    _on_floor,
    _significant,
    _spans,
    _styled,
    new_figure,
)
from .trajectory import _robot, _wall

#: Colours of the two states of an indistinguishable pair (Fig. 12).
PAIR_COLOURS = ("0.1", "C3")

#: At most this many indistinguishable pairs are drawn as robots per scenario.
MAX_PAIR_PANELS = 6


def _pair_is_image(pair, ob, result) -> bool:
    """Whether a search pair is a proved symmetry's image of its ``X1``, inside that symmetry's interval."""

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
