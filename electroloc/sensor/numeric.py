"""Numeric sensor models: a forward model tabulated once, served from a smooth interpolant.

A numeric plugin subclasses :class:`NumericSensor` and implements
:meth:`NumericSensor.forward`, a function of ``d``, ``alpha`` and the
parameters that may be slow (a field solver). electroloc then

* tabulates it on a grid over the state space, once per parameter set, in
  worker processes, and caches the table on disk (:mod:`electroloc.sensor.cache`);
* measures the interpolation error at cell midpoints it did not tabulate,
  and refuses a table whose error exceeds ``table_tolerance``;
* serves ``measure`` and ``jacobian`` from a tensor-product cubic spline
  (:mod:`electroloc.sensor.spline`) with its analytic derivatives.

The table's coordinates
-----------------------
For the dipole sensors the natural domain is ``gap >= g_min`` with
``gap = d - (L/2)|cos alpha| - R``, whose boundary has a corner at
``alpha = +-pi/2`` (where the nearer pole changes). A spline on such a
domain would lose its accuracy along the corner, so the table's lower
boundary is the smooth curve

    d_b(alpha) = R + g_min + (L/2) sqrt(cos^2 alpha + delta^2),

just inside the true domain (by at most ``(L/2) delta`` when swimming
parallel to the wall), and the distance beyond it, ``w = d - d_b(alpha)``,
is mapped to ``s = l / (l + w)`` in ``(0, 1]``: uniform steps in ``s`` are
fine near the wall and coarse far from it, and ``s = 0`` is ``d = inf``,
so the table covers every distance, the far field included. ``alpha`` is
periodic. The validity margin of a tabulated model is ``w``: the
simulator, the filters' projection and the Python API treat leaving the
table exactly as leaving a symbolic model's domain.
"""

from __future__ import annotations

import contextvars
import hashlib
import inspect
import json
import math
import os
import platform
import time
import warnings
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..errors import ElectrolocError, ParameterError, PluginError
from .base import BoundSensor, SensorModel
from .cache import CacheWarning, check_writable, load_table, store_table, table_path
from .parameters import ParameterSpec
from .spline import BicubicSpline, UniformGrid

__all__ = [
    "TABLE_PARAMETERS", "DipoleTableGeometry", "NumericSensor", "Table", "TableBound", "TABULATION_PROGRESS",
    "portable_key", "write_shipped_table",
]

#: Bump when the table layout or the coordinates change: old cache files are then rebuilt.
TABLE_FORMAT = 1

#: A shipped table is checked against the forward model before use at SPOT_NODES of its nodes, SPOT_NODES of its
#: check points, SPOT_POINTS states between nodes and one in the far field (33 solutions: seconds).
SPOT_NODES = 8
SPOT_POINTS = 16
#: Round-off allowed between two solutions of one state, relative to the largest far-field value.
ROUND_OFF = 1e-12
#: Seed of those states: the same every time, so a check that passed once passes again.
SPOT_SEED = 20261218
#: The arrays of a table file (:meth:`NumericSensor._build`'s).
SHIPPED_ARRAYS = ("values", "errors", "check_s", "check_alpha", "check_values", "check_errors")
#: Parts of a table's cache key that a shipped table need not match: its check is the spot verification.
PORTABLE_EXCLUDED = ("electroloc", "version", "fingerprint")

#: The grid parameters every numeric model accepts (set per sensor under ``sensor_parameters``).
TABLE_PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("table_min_gap", "1", "smallest sphere-to-wall gap the table covers, in sphere radii", 0.25,
                  minimum=0.02, maximum=100.0),
    ParameterSpec("table_gap_points", "1", "table cells along the distance coordinate", 96, minimum=8,
                  maximum=2048, integer=True),
    ParameterSpec("table_angle_points", "1", "table cells along alpha over one turn (even)", 192, minimum=16,
                  maximum=4096, integer=True),
    ParameterSpec("table_tolerance", "1",
                  "largest accepted interpolation error, measured at cell midpoints, relative to the largest "
                  "free value", 1e-5, minimum=0.0, exclusive_minimum=True, maximum=1.0),
)

#: Smoothing of the table's lower boundary near alpha = +-pi/2 (see the module docstring).
BOUNDARY_SMOOTHING = 0.15
#: The distance scale ``l`` of the mapping ``s = l / (l + w)``, in sphere radii.
DISTANCE_SCALE = 2.0

#: A callable ``(done, total, label)`` receiving tabulation progress; the CLI sets it.
TABULATION_PROGRESS: contextvars.ContextVar[Callable[[int, int, str], None] | None] = contextvars.ContextVar(
    "electroloc_tabulation_progress", default=None
)

#: Environment variable: worker processes used to tabulate (default: the number of CPUs, at most 4).
WORKERS_ENV = "ELECTROLOC_WORKERS"


@dataclass(frozen=True)
class DipoleTableGeometry:
    """The coordinates ``(s, alpha)`` of a dipole model's table (see the module docstring).

    Attributes
    ----------
    radius, spacing : float, m
    min_gap : float, m
        ``g_min``.
    scale : float, m
        ``l`` of ``s = l / (l + w)``.
    smoothing : float
        ``delta`` of the boundary ``d_b(alpha)``.
    gap_points, angle_points : int
        Cells along ``s`` and along ``alpha``.
    """

    radius: float
    spacing: float
    min_gap: float
    scale: float
    smoothing: float
    gap_points: int
    angle_points: int

    @property
    def s_grid(self) -> UniformGrid:
        return UniformGrid(0.0, 1.0, self.gap_points)

    @property
    def alpha_grid(self) -> UniformGrid:
        return UniformGrid(-math.pi, math.pi, self.angle_points)

    def boundary(self, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``d_b(alpha)`` (m) and its derivative (m/rad)."""
        c, s = np.cos(alpha), np.sin(alpha)
        root = np.sqrt(c * c + self.smoothing**2)
        half = 0.5 * self.spacing
        return self.radius + self.min_gap + half * root, -half * c * s / root

    def margin(self, d: Any, alpha: Any) -> np.ndarray:
        """``w = d - d_b(alpha)`` (m): positive inside the table."""
        return np.asarray(d, dtype=np.float64) - self.boundary(np.asarray(alpha, dtype=np.float64))[0]

    def distance(self, s: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """``d`` (m) of the table coordinates; ``inf`` where ``s = 0``."""
        s = np.asarray(s, dtype=np.float64)
        with np.errstate(divide="ignore"):
            w = np.where(s > 0, self.scale * (1.0 / np.where(s > 0, s, 1.0) - 1.0), np.inf)
        return self.boundary(np.asarray(alpha, dtype=np.float64))[0] + w

    def coordinates(self, d: np.ndarray, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``s`` and its derivatives ``ds/dd`` (1/m) and ``ds/dalpha`` (1/rad) at ``(d, alpha)``."""
        d_b, slope = self.boundary(alpha)
        s = self.scale / (self.scale + (d - d_b))
        ds_dd = -s * s / self.scale
        return s, ds_dd, -ds_dd * slope

    def describe(self) -> dict[str, Any]:
        return {
            "kind": "dipole", "radius": self.radius, "spacing": self.spacing, "min_gap": self.min_gap,
            "scale": self.scale, "smoothing": self.smoothing, "gap_points": self.gap_points,
            "angle_points": self.angle_points,
        }


@dataclass
class Table:
    """A tabulated model: the interpolant and what is known of its accuracy.

    Attributes
    ----------
    channels : tuple of str
        The tabulated channels (``table_channels``).
    spline : BicubicSpline
    geometry : DipoleTableGeometry
    free : ndarray (m,), A
        The far-field values (the ``s = 0`` row).
    solver_error : ndarray (m,), A
        The largest discretisation error the forward model stated at any node.
    interpolation_error : ndarray (m,), A
        The largest difference between the interpolant and the forward
        model at the check points (cell midpoints).
    check_points : int
        How many midpoints were checked.
    path : str
        The cache file.
    seconds : float
        Time to build it (0 when loaded from the cache).
    """

    channels: tuple[str, ...]
    spline: BicubicSpline
    geometry: DipoleTableGeometry
    free: np.ndarray
    solver_error: np.ndarray
    interpolation_error: np.ndarray
    check_points: int
    path: str
    seconds: float = 0.0
    accuracy_by_gap: list = field(default_factory=list)

    def accuracy(self) -> dict[str, Any]:
        """The stated errors, per channel, in A."""
        return {
            "channels": list(self.channels),
            "solver_error": [float(v) for v in self.solver_error],
            "interpolation_error": [float(v) for v in self.interpolation_error],
            "check_points": int(self.check_points),
            "cache_file": self.path,
        }


def _workers() -> int:
    raw = os.environ.get(WORKERS_ENV, "")
    if raw.strip():
        try:
            n = int(raw)
        except ValueError:
            raise ElectrolocError(f"${WORKERS_ENV}: must be a whole number of worker processes, got {raw!r}") from None
        if not 1 <= n <= 256:
            raise ElectrolocError(f"${WORKERS_ENV}: must be between 1 and 256, got {n}")
        return n
    return max(1, min(os.cpu_count() or 1, 4))


def _forward_chunk(cls: type, d: np.ndarray, alpha: np.ndarray, values: dict) -> tuple[np.ndarray, np.ndarray]:
    """Worker-process entry: a fresh model instance evaluates one chunk of states."""
    return cls()._forward_checked(d, alpha, values)


class NumericSensor(SensorModel):
    """Base class of sensor plugins given as a numeric forward model.

    A subclass sets ``name``, ``description``, ``channels`` (and optionally
    ``parameters``, ``table_id``, ``table_channels``) and implements
    :meth:`forward`. Instances must be cheap to create: worker processes
    build their own.

    Attributes
    ----------
    table_id : str or None
        Name of the table (default: the model's ``name``). Models that share
        one forward model (e.g. a sensor and its sub-sensor with fewer
        channels) may share a table by giving the same ``table_id``, the
        same ``table_channels`` and the same ``parameters``.
    table_channels : tuple of str or None
        The channels :meth:`forward` returns (default: ``channels``); the
        model's ``channels`` must be among them.
    """

    capabilities: ClassVar[frozenset[str]] = frozenset({"tabulated"})
    table_id: ClassVar[str | None] = None
    table_channels: ClassVar[tuple[str, ...] | None] = None

    # ----------------------------------------------------------------- plugin API
    @abstractmethod
    def forward(self, d: np.ndarray, alpha: np.ndarray, params: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        """The model at many states: values and their discretisation errors.

        Parameters
        ----------
        d : ndarray (n,), m
            Distances; ``inf`` asks for the far field (no wall in sight).
        alpha : ndarray (n,), rad
        params : mapping
            Every parameter's validated value (physical, own and table ones).

        Returns
        -------
        values : ndarray (n, len(table_channels)), A
        errors : ndarray (n, len(table_channels)) or (n,), A
            Estimated discretisation error of each value (>= 0).
        """

    def fingerprint_sources(self) -> Sequence[Any]:
        """Objects whose source code determines the forward model (default: the plugin's module).

        Their source is hashed into the cache key, so editing the model (in
        a development install, where the version does not change) never
        reuses a stale table.
        """
        return [type(self)]

    # ------------------------------------------------------------ declaration
    @property
    def tabulated_channels(self) -> tuple[str, ...]:
        return tuple(self.table_channels or self.channels)

    def own_parameters(self) -> tuple[ParameterSpec, ...]:
        return tuple(self.parameters) + TABLE_PARAMETERS

    def check_params(self, params: Mapping[str, Any], *, defaults: bool = False) -> dict[str, float | int]:
        """Validate ``params`` (see :meth:`SensorModel.check_params`); ``table_angle_points`` must also be even.

        The evenness is checked here, with the ranges, so that the scenario
        loader reports it with the file and the key like any other bad value.
        """
        values = super().check_params(params, defaults=defaults)
        if int(values["table_angle_points"]) % 2:
            raise ParameterError("'table_angle_points' must be even (the grid is mirrored about alpha = 0), got "
                                 f"{values['table_angle_points']}", "table_angle_points", values["table_angle_points"])
        return values

    def table_geometry(self, values: Mapping[str, Any]) -> DipoleTableGeometry:
        """The table's coordinates for validated parameter ``values`` (dipole geometry by default)."""
        radius, spacing = float(values["radius"]), float(values["spacing"])
        n_alpha = int(values["table_angle_points"])
        if n_alpha % 2:
            raise ParameterError("'table_angle_points' must be even (the grid is mirrored about alpha = 0)",
                                 "table_angle_points", n_alpha)
        return DipoleTableGeometry(radius, spacing, float(values["table_min_gap"]) * radius,
                                   DISTANCE_SCALE * radius, BOUNDARY_SMOOTHING, int(values["table_gap_points"]),
                                   n_alpha)

    def fingerprint(self) -> str:
        h = hashlib.sha256()
        for obj in self.fingerprint_sources():
            try:
                source = inspect.getsource(inspect.getmodule(obj) or obj)
            except (OSError, TypeError):
                source = repr(obj)
            h.update(source.encode("utf-8"))
        return h.hexdigest()[:16]

    def table_key(self, values: Mapping[str, Any]) -> dict[str, Any]:
        """The cache key of the table for ``values`` (see :mod:`electroloc.sensor.cache`)."""
        from .. import __version__

        return {
            "format": TABLE_FORMAT,
            "electroloc": __version__,
            "table_id": self.table_id or self.name,
            "distribution": self.distribution,
            "version": self.version,
            "fingerprint": self.fingerprint(),
            "channels": list(self.tabulated_channels),
            # table_tolerance only checks the table; it does not change it.
            "params": {k: (float(v) if isinstance(v, float) else v) for k, v in sorted(values.items())
                       if k != "table_tolerance"},
            "geometry": self.table_geometry(values).describe(),
        }

    # ----------------------------------------------------------- evaluation
    def _forward_checked(self, d: np.ndarray, alpha: np.ndarray,
                         values: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
        from .symbolic import guarded

        out = guarded(self, "forward()", self.forward, d, alpha, dict(values))
        m = len(self.tabulated_channels)
        try:
            vals, errs = out
            vals = np.asarray(vals, dtype=np.float64).reshape(len(d), m)
            errs = np.broadcast_to(np.asarray(errs, dtype=np.float64).reshape(len(d), -1), (len(d), m)).copy()
        except (TypeError, ValueError):
            raise PluginError(f"sensor '{self.name}': forward() must return (values (n, {m}), errors), "
                              f"got {type(out).__name__}") from None
        if not (np.isfinite(vals).all() and np.isfinite(errs).all() and (errs >= 0).all()):
            raise PluginError(f"sensor '{self.name}': forward() returned non-finite values or negative errors")
        return vals, errs

    def evaluate(self, d: np.ndarray, alpha: np.ndarray, values: Mapping[str, Any], label: str = "",
                 unit: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`forward` at many states, in worker processes, reporting progress.

        States are handed out in chunks of whole multiples of ``unit`` (a
        table row), so that a forward model may exploit what a row shares
        (e.g. a mirror symmetry in alpha).
        """
        d = np.asarray(d, dtype=np.float64).ravel()
        alpha = np.asarray(alpha, dtype=np.float64).ravel()
        n = len(d)
        report = TABULATION_PROGRESS.get()
        workers = _workers()
        size = max(8, math.ceil(n / (workers * 16)))
        size = max(unit, unit * round(size / unit)) if unit > 1 else size
        chunks = [slice(i, min(i + size, n)) for i in range(0, n, size)]
        vals = np.empty((n, len(self.tabulated_channels)))
        errs = np.empty_like(vals)
        done = 0
        if workers == 1 or n <= 4 * size:
            for sl in chunks:
                vals[sl], errs[sl] = self._forward_checked(d[sl], alpha[sl], values)
                done += sl.stop - sl.start
                if report:
                    report(done, n, label)
            return vals, errs
        from ..workers import run_tasks

        tasks = [(_forward_chunk, (type(self), d[sl], alpha[sl], dict(values))) for sl in chunks]
        for index, (v, e) in run_tasks(tasks, workers):
            sl = chunks[index]
            vals[sl], errs[sl] = v, e
            done += sl.stop - sl.start
            if report:
                report(done, n, label)
        return vals, errs

    def _bind(self, values: dict[str, float | int]) -> TableBound:
        # The table is built (or loaded) when first evaluated, not here: the
        # domain (a matter of geometry) is known at once, so validating a
        # scenario never waits for a tabulation.
        return TableBound(self, values, self.table_geometry(values), lambda: self.table(values))

    def table(self, values: Mapping[str, Any]) -> Table:
        """The table for validated ``values``: from the cache, or built (and cached) now."""
        key = self.table_key(values)
        geometry = self.table_geometry(values)
        table_id = str(key["table_id"])
        arrays = load_table(table_id, key)
        seconds = 0.0
        if arrays is None:
            arrays = self._shipped(key, geometry, values)
            if arrays is not None:
                store_table(table_id, key, arrays)  # signed under this user's key: later runs load it at once
        if arrays is None:
            check_writable(table_path(table_id, key).parent)  # before minutes of work, not after
            start = time.monotonic()
            arrays = self._build(geometry, values)
            seconds = time.monotonic() - start
            store_table(table_id, key, arrays)
        table = self._assemble(geometry, arrays, str(table_path(table_id, key)), seconds)
        self._check_tolerance(table, values)
        return table

    def shipped_tables(self) -> Sequence[Any]:
        """Table files the plugin ships (paths or ``importlib.resources`` files); default none.

        A shipped file is what :func:`write_shipped_table` wrote from this
        model's own :meth:`forward`. :meth:`table` uses one whose parameters
        and grid are the ones asked for, when the cache has none, only
        after :meth:`_verify_shipped` checks it against :meth:`forward` at
        :data:`SPOT_POINTS` points; it then stores it in the cache, signed,
        as if it had built it.
        """
        return ()

    def _shipped(self, key: Mapping[str, Any], geometry: DipoleTableGeometry,
                 values: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
        """The arrays of a shipped table for ``key``, verified against the forward model; else None."""
        wanted = portable_key(key)
        for source in self.shipped_tables():
            try:
                with source.open("rb") as fh, np.load(fh, allow_pickle=False) as data:
                    meta = json.loads(str(data["__meta__"]))
                    if portable_key(meta.get("key", {})) != wanted:
                        continue
                    arrays = {name: np.array(data[name]) for name in SHIPPED_ARRAYS}
            except Exception as exc:  # noqa: BLE001 - an unreadable shipped file is not used, and said so
                reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
                warnings.warn(f"the table shipped as {source} cannot be read ({reason}); building it instead",
                              CacheWarning, stacklevel=3)
                continue
            failure = self._verify_shipped(geometry, arrays, values)
            if failure is None:
                return arrays
            warnings.warn(f"the table shipped as {source} does not agree with the solver ({failure}); "
                          "building it instead", CacheWarning, stacklevel=3)
        return None

    def _verify_shipped(self, geometry: DipoleTableGeometry, arrays: Mapping[str, np.ndarray],
                        values: Mapping[str, Any]) -> str | None:
        """Why a shipped table is not to be used, or None: its shape, then the solver at spot points.

        At states drawn from a fixed seed, :meth:`forward` is solved again
        and compared, per channel: at :data:`SPOT_NODES` nodes and as many
        check points, the file's values must be the solver's to within the
        two solutions' stated errors (the solver's own, at most
        ``solver_tolerance`` of the free value) plus :data:`ROUND_OFF`: an
        edited or stale value fails; at :data:`SPOT_POINTS`
        states between nodes and one in the far field, the interpolant must
        be within twice the table's stated interpolation error plus those
        errors. A table built by another version of numpy or scipy passes
        (their last bits differ, far below these bounds).
        """
        n_s, n_alpha, m = geometry.gap_points + 1, geometry.angle_points, len(self.tabulated_channels)
        shapes = {"values": (n_s, n_alpha, m), "errors": (n_s, n_alpha, m)}
        for name, shape in shapes.items():
            if arrays[name].shape != shape or arrays[name].dtype != np.float64:
                return f"'{name}' is {arrays[name].dtype} {arrays[name].shape}, not float64 {shape}"
        n_check = len(arrays["check_s"])
        checks: dict[str, tuple[int, ...]] = {"check_alpha": (n_check,), "check_values": (n_check, m),
                                              "check_errors": (n_check, m)}
        for name, wanted in checks.items():
            if arrays[name].shape != wanted:
                return f"'{name}' has shape {arrays[name].shape}, not {wanted}"
        if not all(np.isfinite(a).all() for a in arrays.values()):
            return "it holds values that are not finite"
        rng = np.random.default_rng(SPOT_SEED)
        # 1. The solver's own values: at nodes and at check points the file must hold what the solver gives
        #    here, to within the two solutions' stated errors (another numpy moves only the last bits).
        s_nodes, a_nodes = geometry.s_grid.nodes, geometry.alpha_grid.nodes[:n_alpha]
        i = rng.integers(0, n_s, SPOT_NODES)
        k = rng.integers(0, n_alpha, SPOT_NODES)
        c = rng.choice(n_check, SPOT_NODES, replace=False)
        s = np.concatenate([s_nodes[i], arrays["check_s"][c]])
        alpha = np.concatenate([a_nodes[k], arrays["check_alpha"][c]])
        stored = np.concatenate([arrays["values"][i, k], arrays["check_values"][c]])
        stored_err = np.concatenate([arrays["errors"][i, k], arrays["check_errors"][c]])
        # 2. The interpolant between nodes, where the file says nothing: within twice its stated error.
        s = np.concatenate([s, rng.uniform(0.02, 0.98, SPOT_POINTS), [0.0]])
        alpha = np.concatenate([alpha, rng.uniform(-math.pi, math.pi, SPOT_POINTS), [0.0]])
        d = geometry.distance(s, alpha)
        label = f"checking the shipped {self.table_id or self.name} table against the solver"
        ref, ref_err = self.evaluate(d, alpha, values, label)
        table = self._assemble(geometry, arrays, "", 0.0)
        got = table.spline(s, alpha, derivatives=False).T
        solved = 2 * SPOT_NODES
        got[:solved] = stored
        bound = np.empty_like(ref)
        # Plus round-off: another BLAS may move the last bits of a solution whose stated error is ~0.
        bound[:solved] = stored_err + ref_err[:solved] + ROUND_OFF * float(np.max(np.abs(ref[-1])))
        bound[solved:] = 2.0 * table.interpolation_error + table.solver_error + ref_err[solved:]
        excess = np.abs(got - ref) - bound
        if np.any(excess > 0):
            worst, j = np.unravel_index(int(np.argmax(excess / np.maximum(bound, 1e-300))), excess.shape)
            what = ("node" if worst < SPOT_NODES else "check point" if worst < solved else "state")
            return (f"at the {what} d = {d[worst]:.6g} m, alpha = {alpha[worst]:.6g} rad its "
                    f"{self.tabulated_channels[j]} is {got[worst, j]:.10g} A, the solver's {ref[worst, j]:.10g} A, "
                    f"beyond the stated {bound[worst, j]:.3g} A")
        return None

    def _build(self, geometry: DipoleTableGeometry, values: Mapping[str, Any]) -> dict[str, np.ndarray]:
        s_nodes = geometry.s_grid.nodes
        n_alpha = geometry.angle_points
        alpha_nodes = geometry.alpha_grid.nodes[:n_alpha]  # one period; the last node repeats the first
        S, A = np.meshgrid(s_nodes, alpha_nodes, indexing="ij")
        D = geometry.distance(S, A)
        vals, errs = self.evaluate(D.ravel(), A.ravel(), values, f"tabulating {self.table_id or self.name}",
                                   unit=n_alpha)
        m = vals.shape[1]
        vals = vals.reshape(len(s_nodes), n_alpha, m)
        errs = errs.reshape(len(s_nodes), n_alpha, m)
        # The interpolation error at cell midpoints in both coordinates, on
        # every cell along s and every fourth along alpha.
        s_mid = geometry.s_grid.midpoints
        a_mid = geometry.alpha_grid.midpoints[::4]
        Sm, Am = np.meshgrid(s_mid, a_mid, indexing="ij")
        Dm = geometry.distance(Sm, Am)
        check_vals, check_errs = self.evaluate(Dm.ravel(), Am.ravel(), values,
                                               f"checking the {self.table_id or self.name} table")
        return {
            "values": vals, "errors": errs,
            "check_s": Sm.ravel(), "check_alpha": Am.ravel(), "check_values": check_vals, "check_errors": check_errs,
        }

    def _assemble(self, geometry: DipoleTableGeometry, arrays: Mapping[str, np.ndarray], path: str,
                  seconds: float) -> Table:
        vals = np.asarray(arrays["values"], dtype=np.float64)
        closed = np.concatenate([vals, vals[:, :1]], axis=1)  # repeat alpha = -pi as +pi
        spline = BicubicSpline(geometry.s_grid, geometry.alpha_grid, closed, periodic_y=True)
        free = vals[0].mean(axis=0)
        # A far-field value that is round-off (an odd channel's 1e-21 A) is zero.
        free = np.where(np.abs(free) <= 1e-12 * np.max(np.abs(free)), 0.0, free)
        got = spline(arrays["check_s"], arrays["check_alpha"], derivatives=False).T
        diff = np.abs(got - arrays["check_values"])
        interpolation = diff.max(axis=0)
        solver = np.maximum(np.asarray(arrays["errors"]).reshape(-1, vals.shape[2]).max(axis=0),
                            np.asarray(arrays["check_errors"]).max(axis=0))
        by_gap = []
        d_check = geometry.distance(arrays["check_s"], arrays["check_alpha"])
        gap = d_check - 0.5 * geometry.spacing * np.abs(np.cos(arrays["check_alpha"])) - geometry.radius
        for lo, hi in ((0.0, 1.0), (1.0, 2.0), (2.0, 8.0), (8.0, 32.0), (32.0, math.inf)):
            sel = (gap >= lo * geometry.radius) & (gap < hi * geometry.radius)
            if sel.any():
                by_gap.append((lo, hi, diff[sel].max(axis=0).tolist()))
        return Table(self.tabulated_channels, spline, geometry, free, solver, interpolation, len(diff), path,
                     seconds, by_gap)

    def _check_tolerance(self, table: Table, values: Mapping[str, Any]) -> None:
        scale = float(np.max(np.abs(table.free))) or 1.0
        limit = float(values["table_tolerance"]) * scale
        worst = float(np.max(table.interpolation_error))
        if worst > limit:
            raise ParameterError(
                f"sensor '{self.name}': the table is too coarse for table_tolerance {values['table_tolerance']:g}: "
                f"its interpolation error reaches {worst:.3g} A ({worst / scale:.2g} of the free value); raise "
                f"table_gap_points ({values['table_gap_points']}) or table_angle_points "
                f"({values['table_angle_points']}), or table_min_gap ({values['table_min_gap']:g})",
                "table_gap_points", values["table_gap_points"],
            )

    def accuracy(self, params: Mapping[str, Any]) -> dict[str, Any]:
        """The table's stated errors for ``params`` (builds the table if needed)."""
        return self.bind(params).table.accuracy()  # type: ignore[attr-defined]  # a TableBound


def portable_key(key: Mapping[str, Any]) -> dict[str, Any]:
    """A table key without the versions and the source fingerprint (:data:`PORTABLE_EXCLUDED`), canonical."""
    return json.loads(json.dumps({k: v for k, v in key.items() if k not in PORTABLE_EXCLUDED}, sort_keys=True))


def write_shipped_table(model: NumericSensor, params: Mapping[str, Any], path: str | os.PathLike) -> dict[str, Any]:
    """Build ``model``'s table for ``params`` with its forward model and write it as a file to ship.

    The arrays are those :meth:`NumericSensor.table` builds and caches
    (the same code), beside the table's key and the versions that built
    it. Returns that metadata.
    """
    import numpy
    import scipy

    values = model.check_params(params)
    geometry = model.table_geometry(values)
    start = time.monotonic()
    arrays = model._build(geometry, values)
    meta = {"key": model.table_key(values), "seconds": round(time.monotonic() - start, 1),
            "built_with": {"python": platform.python_version(), "numpy": numpy.__version__,
                           "scipy": scipy.__version__}}
    members: dict[str, Any] = {"__meta__": np.array(json.dumps(meta, sort_keys=True)), **arrays}
    np.savez_compressed(path, **members)
    return meta


class TableBound(BoundSensor):
    """A :class:`NumericSensor` with its parameters fixed, served from its table.

    The table is loaded (or built) on the first evaluation; the domain and
    its margin need only the geometry.
    """

    def __init__(self, model: NumericSensor, params: Mapping[str, float | int], geometry: DipoleTableGeometry,
                 load: Callable[[], Table]):
        super().__init__(model, params)
        self.geometry = geometry
        self._load = load
        self._table: Table | None = None
        self._columns = [model.tabulated_channels.index(c) for c in model.channels]

    @property
    def table(self) -> Table:
        """The table (built or loaded on first use)."""
        if self._table is None:
            self._table = self._load()
        return self._table

    def fused(self, d: Any, alpha: Any) -> list:
        spline = self.table.spline
        d = np.asarray(d, dtype=np.float64)
        alpha = np.asarray(alpha, dtype=np.float64)
        shape = np.broadcast_shapes(d.shape, alpha.shape)
        d, alpha = np.broadcast_to(d, shape).ravel(), np.broadcast_to(alpha, shape).ravel()
        s, ds_dd, ds_da = self.geometry.coordinates(d, alpha)
        value, f_s, f_a = spline(s, alpha)
        out = [value[j].reshape(shape) for j in self._columns]
        for j in self._columns:
            out.append((f_s[j] * ds_dd).reshape(shape))
            out.append((f_a[j] + f_s[j] * ds_da).reshape(shape))
        return out

    def margin(self, d: Any, alpha: Any) -> Any:
        return self.geometry.margin(d, alpha)

    def margin_scalar(self, d: float, alpha: float) -> float:
        half = 0.5 * self.geometry.spacing
        c = math.cos(alpha)
        return d - (self.geometry.radius + self.geometry.min_gap + half * math.sqrt(c * c + self.geometry.smoothing**2))

    def domain_reason(self) -> str:
        g = self.geometry
        return (f"outside the table: it covers sphere-to-wall gaps from {g.min_gap:g} m (table_min_gap), "
                f"and from {g.min_gap + 0.5 * g.spacing * g.smoothing:.3g} m when parallel to the wall")

    def free_values(self) -> np.ndarray:
        return self.table.free[self._columns]
