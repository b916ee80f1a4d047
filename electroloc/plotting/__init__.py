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

One module per figure family: :mod:`.trajectory` (paths), :mod:`.estimates`
(Figs. 9-11), :mod:`.observability` (observability, Fig. 12),
:mod:`.montecarlo` (RMSE, ANEES), :mod:`.calibration` (residuals) and
:mod:`.physics` (error maps, errors along a run); :mod:`.style` holds the
house style, saving and the helpers they share. Every public name is
importable from here.
"""

from __future__ import annotations

from .calibration import calibration_figure
from .estimates import distance_scales, estimates_figure, estimates_panels
from .montecarlo import anees_figure, rmse_figure
from .observability import (
    MAX_PAIR_PANELS,
    PAIR_COLOURS,
    indistinguishable_cases,
    indistinguishable_figure,
    observability_figure,
)
from .physics import along_figure, error_map_figure
from .style import (
    COLUMN_WIDTH,
    FIGURE_FORMATS,
    INIT_STYLES,
    OBSERVER_MARKERS,
    PAGE_WIDTH,
    STYLE,
    THIN_RUNS,
    _axes_for,
    _significant,
    _styled,
    check_figure_format,
    new_figure,
    save,
    style_context,
)
from .trajectory import WALL_HALF_LENGTH, draw_path, final_walls, final_walls_figure, path_figure, paths_figure

__all__ = [
    "COLUMN_WIDTH", "FIGURE_FORMATS", "PAGE_WIDTH", "STYLE", "along_figure", "anees_figure", "calibration_figure",
    "check_figure_format", "distance_scales", "draw_path", "error_map_figure", "estimates_figure", "estimates_panels",
    "final_walls", "final_walls_figure", "indistinguishable_cases", "indistinguishable_figure", "new_figure",
    "observability_figure", "path_figure", "paths_figure", "rmse_figure", "save", "style_context",
]
# Also importable from here, as before the split: the constants the figures
# share and the helpers the sweep figures build on.
_SHARED = (INIT_STYLES, OBSERVER_MARKERS, THIN_RUNS, MAX_PAIR_PANELS, PAIR_COLOURS, WALL_HALF_LENGTH, _axes_for,
           _significant, _styled)
