"""Checks of a drawn figure that catch layout defects a reader sees: shared by the figure tests.

Each check draws the figure on its Agg canvas (in the house style, as
:func:`electroloc.plotting.save` does) and returns what is wrong, as a list
of short descriptions, empty when nothing is; a test asserts the list is
empty, so that a failure names the texts or the series at fault.

* :func:`tick_label_overlaps`: two tick labels drawn on top of each other
  (any axis of any axes, colour bars included; major and minor ticks);
* :func:`label_overlaps`: two axis labels or titles drawn into each other;
* :func:`texts_outside`: a title, label, tick label or note that runs off
  the figure (a saved figure's tight bounding box would then grow past its
  print size, or crop it);
* :func:`range_hogs`: a series whose own range sets the axes' range so that
  the others are squeezed into a sliver (an outlier run should get its own
  panel);
* :func:`channel_names_missing`: a channel named otherwise than by the
  column name of the CSV files (a math rendering may come beside it).
"""

from __future__ import annotations

import itertools
import re

import numpy as np
from matplotlib.colors import to_rgba
from matplotlib.text import Text

from electroloc import plotting

#: Boxes closer than this (pixels) do not count as overlapping: anti-aliasing.
TOLERANCE = 0.5


def draw(fig):
    """Lay out and draw ``fig`` in the house style; return its renderer."""
    with plotting.style_context():
        fig.canvas.draw()
    return fig.canvas.get_renderer()


def _name(ax) -> str:
    title = ax.get_title() or ax.get_title(loc="left") or ax.get_ylabel() or ax.get_label()
    return title.splitlines()[0] if title else "axes"


def drawn_tick_labels(ax, renderer) -> list[tuple[str, object]]:
    """``(text, window extent)`` of every tick label drawn on ``ax`` (inside its view, visible, non-empty)."""
    out = []
    for axis in (ax.xaxis, ax.yaxis):
        if not axis.get_visible() or not ax.axison:
            continue
        lo, hi = sorted(axis.get_view_interval())
        eps = 1e-9 * max(abs(lo), abs(hi), 1.0)
        for tick in axis.get_major_ticks() + axis.get_minor_ticks():
            loc = tick.get_loc()
            if loc is None or not (lo - eps <= loc <= hi + eps):
                continue
            for label in (tick.label1, tick.label2):
                if label.get_visible() and label.get_text().strip():
                    out.append((label.get_text(), label.get_window_extent(renderer)))
    return out


def _overlap(a, b) -> bool:
    return (a.x0 < b.x1 - TOLERANCE and b.x0 < a.x1 - TOLERANCE
            and a.y0 < b.y1 - TOLERANCE and b.y0 < a.y1 - TOLERANCE)


def tick_label_overlaps(fig) -> list[str]:
    """Pairs of tick labels of the same axes that overlap, as ``"<axes>: 'a' over 'b'"``."""
    renderer = draw(fig)
    problems = []
    for ax in fig.axes:
        labels = drawn_tick_labels(ax, renderer)
        for (ta, ba), (tb, bb) in itertools.combinations(labels, 2):
            if _overlap(ba, bb):
                problems.append(f"{_name(ax)}: tick label {ta!r} over {tb!r}")
    return problems


def _all_tick_labels(fig) -> set[int]:
    ids = set()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            for tick in axis.get_major_ticks() + axis.get_minor_ticks():
                ids.update((id(tick.label1), id(tick.label2)))
    return ids


def drawn_texts(fig, renderer) -> list[tuple[str, object]]:
    """``(text, window extent)`` of every text drawn: titles, labels, legends, notes and the drawn tick labels."""
    ticks = _all_tick_labels(fig)
    out = []
    for text in fig.findobj(Text):
        if id(text) in ticks or not text.get_visible() or not text.get_text().strip():
            continue
        axes = text.axes
        if axes is not None and not axes.get_visible():
            continue
        if text.get_clip_on() and axes is not None and text.get_clip_box() is not None:
            continue  # drawn only inside its axes
        if hasattr(text, "xy") and not text._check_xy(renderer):  # an annotation whose point is out of view
            continue
        out.append((text.get_text(), text.get_window_extent(renderer)))
    for ax in fig.axes:
        out += drawn_tick_labels(ax, renderer)
    return out


def texts_outside(fig) -> list[str]:
    """Texts that reach beyond the figure's own bounding box, as ``"'text' <side> by N px"``."""
    renderer = draw(fig)
    box = fig.bbox
    problems = []
    for text, extent in drawn_texts(fig, renderer):
        for side, by in (("left", box.x0 - extent.x0), ("right", extent.x1 - box.x1),
                         ("bottom", box.y0 - extent.y0), ("top", extent.y1 - box.y1)):
            if by > 1.0:
                problems.append(f"{text.splitlines()[0]!r} off the {side} by {by:.0f} px")
    return problems


def _labels_drawn(fig, renderer) -> list[tuple[str, object]]:
    texts = []
    for ax in fig.axes:
        if not ax.get_visible() or not ax.axison:
            continue
        for text in (ax.xaxis.label, ax.yaxis.label, ax.title, ax._left_title, ax._right_title):
            if text.get_visible() and text.get_text().strip():
                texts.append((text.get_text(), text.get_window_extent(renderer)))
    for attr in ("_suptitle", "_supxlabel", "_supylabel"):
        text = getattr(fig, attr, None)
        if text is not None and text.get_visible() and text.get_text().strip():
            texts.append((text.get_text(), text.get_window_extent(renderer)))
    return texts


def label_overlaps(fig) -> list[str]:
    """Axis labels and titles that run into each other (a long y label beside its neighbour's, say)."""
    renderer = draw(fig)
    labels = _labels_drawn(fig, renderer)
    return [f"{ta.splitlines()[0]!r} over {tb.splitlines()[0]!r}"
            for (ta, ba), (tb, bb) in itertools.combinations(labels, 2) if _overlap(ba, bb)]


def _series(ax, renderer) -> dict[tuple, list[np.ndarray]]:
    """The data lines of ``ax`` (three points or more) by colour, as display y inside the x view."""
    groups: dict[tuple, list[np.ndarray]] = {}
    x0, x1 = sorted(ax.get_xlim())
    for line in ax.get_lines():
        if not line.get_visible():
            continue
        x = np.asarray(line.get_xdata(), dtype=np.float64)
        y = np.asarray(line.get_ydata(), dtype=np.float64)
        if x.size < 3:
            continue  # reference lines (axhline, axvline) and markers
        keep = np.isfinite(x) & np.isfinite(y) & (x >= x0) & (x <= x1)
        if ax.get_yscale() == "log":
            keep &= y > 0
        if not keep.any():
            continue
        pixels = ax.transData.transform(np.column_stack([x[keep], y[keep]]))[:, 1]
        groups.setdefault(to_rgba(line.get_color()), []).append(pixels)
    return groups


def range_hogs(ax, share: float = 0.25) -> list[str]:
    """Colours (observers, the truth) without which the other series would fill less than ``share`` of the height.

    A series that alone stretches the range (an uncalibrated observer at
    45 m beside a wall at 2 m, or one band of +-2 rad beside estimates
    within 0.1 rad) squeezes every other series into a sliver of the
    panel. Each series is measured in display coordinates, clipped to the
    axes, so log and symlog axes are measured as drawn.
    """
    renderer = draw(ax.figure)
    groups = _series(ax, renderer)
    if len(groups) < 2:
        return []
    bottom, top = ax.bbox.y0, ax.bbox.y1
    height = top - bottom
    problems = []
    for colour in groups:
        rest = np.concatenate([np.clip(p, bottom, top) for c, ps in groups.items() if c != colour for p in ps])
        filled = float(rest.max() - rest.min()) / height
        if filled < share:
            problems.append(f"{_name(ax)}: without the series in {colour}, the others fill {filled:.0%} of the height")
    return problems


_MATH = re.compile(r"\$[^$]*\$")


def plain(text: str) -> str:
    """``text`` without its mathtext (``$...$``) parts: what a reader can search for a column name."""
    return _MATH.sub(" ", text)


def names(text: str, column: str) -> bool:
    """Whether ``text`` names ``column`` outside mathtext, as a whole word."""
    return re.search(rf"(?<![\w]){re.escape(column)}(?![\w])", plain(text)) is not None


def label_texts(fig) -> list[str]:
    """Axis labels, titles (all three places), colour bar labels and the figure's own titles."""
    out = []
    for ax in fig.axes:
        out += [ax.get_xlabel(), ax.get_ylabel(), *(ax.get_title(loc=k) for k in ("left", "center", "right"))]
    for attr in ("_suptitle", "_supxlabel", "_supylabel"):
        text = getattr(fig, attr, None)
        if text is not None:
            out.append(text.get_text())
    return [t for t in out if t]


def channel_names_missing(fig, channels, rendered=("I_{",)) -> list[str]:
    """Channels no label names by their CSV column, and labels that render a channel in math without its name.

    ``rendered`` are fragments of the math renderings of channels
    (``I_{f,r} - I_{f,l}`` for ``dI_front``): a label holding one must name
    a channel by its column outside the mathtext.
    """
    texts = label_texts(fig)
    problems = [f"no label names {c!r}" for c in channels if not any(names(t, c) for t in texts)]
    for t in texts:
        if any(r in t for r in rendered) and not any(names(t, c) for c in channels):
            problems.append(f"{t!r} names no channel by its column")
    return problems
