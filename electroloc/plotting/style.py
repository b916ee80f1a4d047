"""The house style, saving, and the helpers every figure family shares.

See :mod:`electroloc.plotting` for the conventions.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputError
from ..tables import FIGURE_FORMATS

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


def _significant(value: float, digits: int = 2) -> str:
    """``value`` to ``digits`` significant digits, without an exponent below 1e5."""
    if not np.isfinite(value):
        return "∞" if value > 0 else "-"
    rounded = float(f"{value:.{digits}g}")
    return f"{rounded:g}" if 1e-4 <= abs(rounded) < 1e5 or rounded == 0 else f"{rounded:.{digits - 1}e}"


#: The math rendering of each channel, beside its CSV column name in labels.
CHANNEL_MATH = {"dI_front": r"$I_{f,r} - I_{f,l}$", "dI_rear": r"$I_{r,r} - I_{r,l}$"}


def _label(channel: str) -> str:
    """A channel as figures name it: its CSV column name, its math rendering in parentheses where it has one."""
    math_text = CHANNEL_MATH.get(channel)
    return f"{channel} ({math_text})" if math_text else channel


def _wrap(text: str, width_inches: float, fontsize: float) -> str:
    """``text`` wrapped to lines that fit ``width_inches`` at ``fontsize`` points (about 0.55 em a character)."""
    import textwrap

    chars = max(int(width_inches * 72.0 / (0.55 * fontsize)), 20)
    return "\n".join(textwrap.fill(line, chars) for line in text.split("\n"))


def plain_number(value: float, _position=None) -> str:
    """A tick label as a plain number (``-1``, ``1000``): symmetric log axes would write ``-10^0``."""
    return f"{value:g}".replace("-", "\u2212")
