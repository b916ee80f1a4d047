"""A sweep's results as data: arrays over the axes, a tidy table, and an xarray Dataset (netCDF).

:class:`SweepResult` holds every unit's statistics, in the sweep's order.
It converts to

* :meth:`~SweepResult.array` -- one statistic as an ndarray of shape
  ``(*axes, observer, start)`` for a grid, ``(cell, observer, start)`` for a
  zipped sweep (NaN where an observer has fewer initial estimates);
* :meth:`~SweepResult.to_frame` -- the tidy table of ``sweep.csv``, one row
  per cell, observer and initial estimate (pandas, a core dependency);
* :meth:`~SweepResult.to_xarray` -- a labelled ``xarray.Dataset`` with one
  dimension per axis plus ``observer`` and ``start`` (needs xarray:
  ``pip install "electroloc[dask]"``), which :func:`write_netcdf` writes as
  netCDF3 through scipy, so no netCDF library is needed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import OutputError
from .metrics import METRICS
from .spec import SweepSpec

__all__ = ["SweepResult", "XARRAY_HINT", "have_xarray", "write_netcdf"]

XARRAY_HINT = 'pip install "electroloc[dask]"'
#: Integer-valued statistics (kept as integers in the table).
_COUNTS = ("runs", "converged", "live_final")


@dataclass(frozen=True)
class SweepResult:
    """Every (cell, observer)'s statistics.

    Attributes
    ----------
    spec : SweepSpec
    observers : tuple of str
    filters : dict
        Observer -> filter plugin name.
    positions : tuple of tuple of int
        Each cell's index along each axis, in the sweep's order.
    records : dict
        ``(cell, observer)`` -> ``{"metrics": [per start], "inits": [[d, alpha], ...]}``.
    """

    spec: SweepSpec
    observers: tuple[str, ...]
    filters: Mapping[str, str]
    positions: tuple[tuple[int, ...], ...]
    records: Mapping[tuple[int, str], Mapping[str, Any]]

    @property
    def n_starts(self) -> int:
        return max(len(r["metrics"]) for r in self.records.values())

    @property
    def dims(self) -> tuple[str, ...]:
        """The dimensions of :meth:`array`, in order."""
        axes = ("cell",) if self.spec.combine == "zip" else tuple(a.name for a in self.spec.axes)
        return axes + ("observer", "start")

    @property
    def shape(self) -> tuple[int, ...]:
        return self.spec.shape + (len(self.observers), self.n_starts)

    def array(self, name: str) -> np.ndarray:
        """A statistic of :data:`METRICS`, or ``init_d`` / ``init_alpha``, over :attr:`dims` (float64)."""
        if name not in METRICS and name not in ("init_d", "init_alpha"):
            raise KeyError(f"unknown statistic {name!r}; expected one of {', '.join(METRICS)}, init_d, init_alpha")
        out = np.full((len(self.positions), len(self.observers), self.n_starts), np.nan)
        for c in range(len(self.positions)):
            for o, obs in enumerate(self.observers):
                rec = self.records[(c, obs)]
                for s, metrics in enumerate(rec["metrics"]):
                    if name == "init_d":
                        out[c, o, s] = rec["inits"][s][0]
                    elif name == "init_alpha":
                        out[c, o, s] = rec["inits"][s][1]
                    else:
                        out[c, o, s] = metrics[name]
        return out.reshape(self.shape)

    def coordinate(self, axis) -> list[Any]:
        """An axis's values as a coordinate: the numbers themselves, or their labels."""
        return [float(v) for v in axis.values] if axis.numeric else axis.labels()

    def to_frame(self):
        """The tidy table (``sweep.csv``): one row per cell, observer and initial estimate.

        Columns: ``cell``; one per axis (its value, or its label for a
        non-numeric axis); ``observer``, ``filter``, ``start`` (0-based
        index of the initial estimate), ``init_d`` (m), ``init_alpha``
        (rad); then every statistic of :data:`METRICS`.
        """
        import pandas as pd

        rows = []
        coords = [self.coordinate(a) for a in self.spec.axes]
        for c, position in enumerate(self.positions):
            where = {a.name: coords[k][position[k]] for k, a in enumerate(self.spec.axes)}
            for obs in self.observers:
                rec = self.records[(c, obs)]
                for s, metrics in enumerate(rec["metrics"]):
                    rows.append({"cell": c, **where, "observer": obs, "filter": self.filters[obs], "start": s,
                                 "init_d": rec["inits"][s][0], "init_alpha": rec["inits"][s][1],
                                 **{k: metrics[k] for k in METRICS}})
        columns = ["cell", *(a.name for a in self.spec.axes), "observer", "filter", "start", "init_d", "init_alpha",
                   *METRICS]
        frame = pd.DataFrame(rows, columns=columns)
        for k in _COUNTS:
            frame[k] = frame[k].astype(np.int64)
        return frame

    def to_xarray(self):
        """The results as an ``xarray.Dataset`` over :attr:`dims`, with units and meanings as attributes.

        Raises
        ------
        OutputError
            xarray is not installed.
        """
        xr = _xarray()
        from .. import __version__

        # Dimensions are identifiers (detection_threshold, not detection.threshold): ds.<name> works.
        dims = tuple(a.dimension for a in self.spec.axes) + ("observer", "start") if self.spec.combine != "zip" \
            else self.dims
        coords: dict[str, Any] = {"observer": list(self.observers), "start": np.arange(self.n_starts, dtype=np.int32)}
        if self.spec.combine == "zip":
            coords["cell"] = np.arange(len(self.positions), dtype=np.int32)
            for a in self.spec.axes:
                coords[a.dimension] = ("cell", self.coordinate(a))
        else:
            for a in self.spec.axes:
                coords[a.dimension] = self.coordinate(a)
        data = {}
        for name, (unit, meaning) in (("init_d", ("m", "initial estimate of d")),
                                      ("init_alpha", ("rad", "initial estimate of alpha")), *METRICS.items()):
            data[name] = (dims, self.array(name), {"units": unit, "long_name": meaning})
        ds = xr.Dataset(data, coords=coords)
        for a in self.spec.axes:
            ds[a.dimension].attrs.update(axis=a.name, keys=" ".join(a.keys), spacing=a.spacing, units=a.unit,
                                         values=", ".join(a.labels()) if not a.numeric else "")
        ds["observer"].attrs["filters"] = " ".join(f"{o}={self.filters[o]}" for o in self.observers)
        ds.attrs.update(sweep=self.spec.name, description=self.spec.description, scenario=str(self.spec.scenario),
                        runs=int(self.spec.runs), combine=self.spec.combine, electroloc=__version__,
                        conventions="one variable per statistic; see docs/sweeps.md")
        if self.spec.runs_in_file is not None:  # electroloc sweep --runs: a quick look, not the file's study
            ds.attrs["runs_in_file"] = int(self.spec.runs_in_file)
        return ds


def have_xarray() -> bool:
    """True if xarray can be imported (the netCDF output and :meth:`SweepResult.to_xarray` need it)."""
    try:
        _xarray()
    except OutputError:
        return False
    return True


def _xarray():
    from ..tables import optional_module

    return optional_module("xarray", "the netCDF dataset", XARRAY_HINT)


def write_netcdf(result: SweepResult, path: str | Path) -> Path:
    """Write :meth:`SweepResult.to_xarray` as netCDF3 (64-bit offsets) through scipy; return the path.

    netCDF3 needs no netCDF or HDF5 library (scipy, a core dependency,
    writes it); the dataset is small (statistics, not runs), so its limits
    (no int64, no compression) cost nothing here. The same results give
    the same bytes.
    """
    path = Path(path)
    ds = result.to_xarray()
    ds.to_netcdf(path, engine="scipy", format="NETCDF3_64BIT")
    return path


def reduce_array(values: np.ndarray, axes: Sequence[int], how: str) -> np.ndarray:
    """``values`` reduced over ``axes`` by ``mean``, ``min``, ``max`` or ``median``, ignoring NaN."""
    if not axes:
        return values
    funcs: dict[str, Any] = {"mean": np.nanmean, "min": np.nanmin, "max": np.nanmax, "median": np.nanmedian}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices stay NaN
        return funcs[how](values, axis=tuple(axes))
