"""The sensor-model base class: sympy expressions in, fast numpy functions out.

A sensor plugin subclasses :class:`SensorModel` and writes each measurement
channel once, as a sympy expression in the state ``d`` (m) and ``alpha``
(rad) and in the named physical parameters below. Everything numeric is
derived from that single definition and cached per model instance:

* :meth:`SensorModel.measure`, the vectorised measurement ``g(d, alpha)``;
* :meth:`SensorModel.jacobian`, its derivative with respect to ``(d, alpha)``;
* :meth:`SensorModel.free_value`, a channel's limit far from the wall;
* :meth:`SensorModel.margin`, the distance by which the state is inside the
  model's validity domain.

The observability analysis reuses :attr:`SensorModel.symbolic` directly.

sympy is imported lazily, the first time a model is compiled, so that
listing plugins and ``electroloc --help`` stay fast.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar, Mapping

import numpy as np

from .errors import ParameterError, PluginError

if TYPE_CHECKING:  # pragma: no cover
    import sympy


@dataclass(frozen=True)
class ParameterSpec:
    """One named physical parameter of the sensor models.

    Parameters
    ----------
    key : str
        Name used in scenario files and in the ``params`` mapping.
    symbol : str
        The paper's symbol for it.
    unit : str
        SI unit.
    description : str
        One line for documentation and error messages.
    default : float or None
        Value used when the key is absent; ``None`` means required.
    """

    key: str
    symbol: str
    unit: str
    description: str
    default: float | None = None


#: The physical parameters every sensor expression may use, in argument order.
PARAMETERS: tuple[ParameterSpec, ...] = (
    ParameterSpec("conductivity", "gamma", "S/m", "conductivity of the water"),
    ParameterSpec("tension", "e", "V", "emitter-sensor tension between the two poles"),
    ParameterSpec("radius", "R", "m", "radius of each sphere (pole)"),
    ParameterSpec("spacing", "L", "m", "distance between the two sphere centres"),
    ParameterSpec(
        "wall_reflection",
        "k",
        "1",
        "reflection coefficient of the wall (+1 insulator, -1 perfect conductor); scales every wall term",
        1.0,
    ),
)
PARAMETER_KEYS: tuple[str, ...] = tuple(p.key for p in PARAMETERS)


def check_params(params: Mapping[str, Any]) -> tuple[float, ...]:
    """Validate a parameter mapping and return the values in argument order.

    Parameters
    ----------
    params : mapping
        ``conductivity`` (S/m), ``tension`` (V), ``radius`` (m), ``spacing``
        (m) and optionally ``wall_reflection`` (dimensionless, default +1).

    Returns
    -------
    tuple of float
        Values ordered as :data:`PARAMETER_KEYS`.

    Raises
    ------
    ParameterError
        A key is missing or unknown, a value is not a finite real number, or
        it is non-physical (non-positive conductivity, tension or radius,
        ``spacing <= 2 * radius``, ``|wall_reflection| > 1``).
    """
    unknown = sorted(set(params) - set(PARAMETER_KEYS))
    if unknown:
        raise ParameterError(
            f"unknown sensor parameter(s) {', '.join(unknown)}; expected {', '.join(PARAMETER_KEYS)}"
        )
    values: dict[str, float] = {}
    for spec in PARAMETERS:
        if spec.key not in params:
            if spec.default is None:
                raise ParameterError(f"missing sensor parameter '{spec.key}' ({spec.description}, {spec.unit})")
            values[spec.key] = spec.default
            continue
        raw = params[spec.key]
        if isinstance(raw, bool) or not isinstance(raw, (int, float, np.floating, np.integer)):
            raise ParameterError(f"sensor parameter '{spec.key}' must be a real number, got {raw!r}")
        value = float(raw)
        if not math.isfinite(value):
            raise ParameterError(f"sensor parameter '{spec.key}' must be finite, got {value}")
        values[spec.key] = value
    for key in ("conductivity", "tension", "radius"):
        if values[key] <= 0:
            raise ParameterError(f"sensor parameter '{key}' must be > 0, got {values[key]}")
    if values["spacing"] <= 2 * values["radius"]:
        raise ParameterError(
            f"sensor parameter 'spacing' must exceed 2*radius = {2 * values['radius']}, got {values['spacing']}"
        )
    if abs(values["wall_reflection"]) > 1:
        raise ParameterError(
            f"sensor parameter 'wall_reflection' must lie in [-1, 1], got {values['wall_reflection']}"
        )
    return tuple(values[k] for k in PARAMETER_KEYS)


class Symbols:
    """The sympy symbols a sensor expression is written in.

    Attributes
    ----------
    d, alpha : sympy.Symbol
        The state: distance from the dipole's centre to the wall (m) and the
        angle between the robot's axis and the wall normal (rad).
    V, psi_dot : sympy.Symbol
        The inputs: speed (m/s) and yaw rate (rad/s), for Lie derivatives.
    gamma, e, R, L, k : sympy.Symbol
        The parameters of :data:`PARAMETERS`, under the paper's names; they
        are also reachable by key (``s.conductivity`` is ``s.gamma``).
    """

    def __init__(self) -> None:
        import sympy as sp

        self.d = sp.Symbol("d", positive=True)
        self.alpha = sp.Symbol("alpha", real=True)
        self.V = sp.Symbol("V", real=True)
        self.psi_dot = sp.Symbol("psi_dot", real=True)
        self.gamma = self.conductivity = sp.Symbol("conductivity", positive=True)
        self.e = self.tension = sp.Symbol("tension", positive=True)
        self.R = self.radius = sp.Symbol("radius", positive=True)
        self.L = self.spacing = sp.Symbol("spacing", positive=True)
        self.k = self.wall_reflection = sp.Symbol("wall_reflection", real=True)

    @property
    def state(self) -> tuple["sympy.Symbol", "sympy.Symbol"]:
        """``(d, alpha)``."""
        return (self.d, self.alpha)

    @property
    def parameters(self) -> tuple["sympy.Symbol", ...]:
        """The parameter symbols in :data:`PARAMETER_KEYS` order."""
        return tuple(getattr(self, key) for key in PARAMETER_KEYS)


_SYMBOLS: Symbols | None = None


def symbols() -> Symbols:
    """Return the shared :class:`Symbols` (created on first use; imports sympy)."""
    global _SYMBOLS
    if _SYMBOLS is None:
        _SYMBOLS = Symbols()
    return _SYMBOLS


class SensorModel(ABC):
    """Base class of every sensor plugin.

    A subclass sets the class attributes and implements :meth:`expressions`.
    It must not import sympy at module level (import it inside the method),
    so that discovering plugins stays fast.

    Attributes
    ----------
    name : str
        The name scenarios use, e.g. ``"two-spheres"``.
    description : str
        One line shown by ``electroloc sensors``.
    channels : tuple of str
        Channel names in output order. Each is a current, in A.
    detection_channel : str
        The channel compared with its far-field value to detect the wall;
        defaults to the first channel.
    angular_channels : tuple of str
        Channels that are angles (rad); filters wrap their innovations into
        ``(-pi, pi]``. None of the built-in (current) channels is.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    channels: ClassVar[tuple[str, ...]] = ()
    detection_channel: ClassVar[str | None] = None
    angular_channels: ClassVar[tuple[str, ...]] = ()

    # ----------------------------------------------------------------- plugin API
    @abstractmethod
    def expressions(self, s: Symbols) -> Mapping[str, "sympy.Expr"]:
        """Return ``{channel: sympy expression}`` in ``s.d``, ``s.alpha`` and parameters."""

    def domain_expression(self, s: Symbols) -> "sympy.Expr":
        """Clearance (m) that must stay positive for the model to be valid.

        The default, for a dipole of two poles of radius ``R`` a distance
        ``L`` apart, is the gap between the nearer pole's surface and the
        wall: ``d - (L/2) |cos(alpha)| - R``. It is zero when a sphere touches
        the wall, and the singularity ``2 d = L cos(alpha)`` lies beyond it.
        """
        import sympy as sp

        return s.d - s.L / 2 * sp.Abs(sp.cos(s.alpha)) - s.R

    # ------------------------------------------------------------ derived, cached
    @property
    def detection(self) -> str:
        """Name of the channel used for wall detection."""
        return self.detection_channel or self.channels[0]

    @cached_property
    def symbolic(self) -> dict[str, "sympy.Expr"]:
        """The validated channel expressions, keyed by channel name."""
        import sympy as sp

        s = symbols()
        exprs = dict(self.expressions(s))
        if set(exprs) != set(self.channels):
            raise PluginError(
                f"sensor '{self.name}': expressions() gave channels {sorted(exprs)}, declared {list(self.channels)}"
            )
        allowed = set(s.state) | set(s.parameters)
        out: dict[str, sp.Expr] = {}
        for channel in self.channels:
            expr = sp.sympify(exprs[channel])
            stray = expr.free_symbols - allowed
            if stray:
                raise PluginError(
                    f"sensor '{self.name}', channel '{channel}': unknown symbol(s) "
                    f"{', '.join(sorted(map(str, stray)))}; use d, alpha and {', '.join(PARAMETER_KEYS)}"
                )
            out[channel] = expr
        return out

    @cached_property
    def symbolic_jacobian(self) -> "sympy.Matrix":
        """``d g / d (d, alpha)``, an ``(n_channels, 2)`` sympy matrix."""
        import sympy as sp

        s = symbols()
        g = sp.Matrix([self.symbolic[c] for c in self.channels])
        return g.jacobian(sp.Matrix(s.state))

    def _compile(self, exprs: list) -> Any:
        import sympy as sp

        s = symbols()
        return sp.lambdify((*s.state, *s.parameters), exprs, modules="numpy", cse=True)

    @cached_property
    def _measure_fn(self) -> Any:
        return self._compile([self.symbolic[c] for c in self.channels])

    @cached_property
    def _jacobian_fn(self) -> Any:
        jac = self.symbolic_jacobian
        return self._compile([jac[i, j] for i in range(len(self.channels)) for j in range(2)])

    @cached_property
    def _margin_fn(self) -> Any:
        return self._compile(self.domain_expression(symbols()))

    @staticmethod
    def _stack(values: list, shape: tuple[int, ...]) -> np.ndarray:
        # lambdify returns a plain scalar for a constant entry: broadcast each.
        return np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), shape) for v in values], axis=-1)

    def measure(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Evaluate every channel.

        Parameters
        ----------
        d : array_like, m
            Distance from the dipole's centre to the wall.
        alpha : array_like, rad
            Angle between the robot's axis and the wall normal.
        params : mapping
            Physical parameters, see :func:`check_params`.

        Returns
        -------
        ndarray, A
            Shape ``broadcast(d, alpha).shape + (n_channels,)``.
        """
        p = check_params(params)
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        return self._stack(list(self._measure_fn(d, alpha, *p)), d.shape)

    def jacobian(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Derivative of every channel with respect to ``(d, alpha)``.

        Returns
        -------
        ndarray
            Shape ``broadcast(d, alpha).shape + (n_channels, 2)``; column 0 in
            A/m, column 1 in A/rad.
        """
        p = check_params(params)
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        flat = self._stack(list(self._jacobian_fn(d, alpha, *p)), d.shape)
        return flat.reshape(d.shape + (len(self.channels), 2))

    def margin(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Clearance (m) of the state inside the validity domain; ``> 0`` is valid."""
        p = check_params(params)
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        return np.broadcast_to(np.asarray(self._margin_fn(d, alpha, *p), dtype=np.float64), d.shape).copy()

    @cached_property
    def _free_fns(self) -> dict:
        return {}

    def _free_fn(self, channel: str) -> Any:
        # One sympy limit per channel, taken when first asked for: the limits
        # are slow (~0.4 s each for eq. 7), and detection needs only one.
        if channel not in self._free_fns:
            import sympy as sp

            s = symbols()
            self._free_fns[channel] = sp.lambdify(s.parameters, sp.limit(self.symbolic[channel], s.d, sp.oo), modules="math")
        return self._free_fns[channel]

    def free_value(self, channel: str, params: Mapping[str, Any]) -> float:
        """One channel's value with no wall in sight (``d -> inf``), in A.

        For the dipole models this is the free current
        ``I_0 = 2 pi gamma R (1 + R/L) e`` on ``I`` and zero on the
        left/right differences. Computed as a sympy limit of the channel
        expression, so a new plugin gets it for free.

        Raises
        ------
        PluginError
            ``channel`` is not one of the model's channels.
        """
        if channel not in self.channels:
            raise PluginError(f"sensor '{self.name}' has no channel '{channel}'; channels: {', '.join(self.channels)}")
        return float(self._free_fn(channel)(*check_params(params)))

    def free_values(self, params: Mapping[str, Any]) -> np.ndarray:
        """Every channel's value far from the wall (A), in channel order; see :meth:`free_value`."""
        return np.array([self.free_value(c, params) for c in self.channels], dtype=np.float64)

    @cached_property
    def _fused_exprs(self) -> list:
        # Measurement and Jacobian in one list, so that one CSE pass shares
        # their common subexpressions (the Jacobian reuses most of g).
        jac = self.symbolic_jacobian
        g = [self.symbolic[c] for c in self.channels]
        return g + [jac[i, j] for i in range(len(self.channels)) for j in range(2)]

    @cached_property
    def _fused_fn(self) -> Any:
        return self._compile(self._fused_exprs)

    @cached_property
    def _fused_scalar_fn(self) -> Any:
        import sympy as sp

        s = symbols()
        # The math module on Python floats costs ~0.1 us an operation against
        # ~0.7 us for numpy on a 1-element array: what makes N = 1 filters fast.
        return sp.lambdify((*s.state, *s.parameters), self._fused_exprs, modules="math", cse=True)

    @cached_property
    def _margin_scalar_fn(self) -> Any:
        import sympy as sp

        s = symbols()
        return sp.lambdify((*s.state, *s.parameters), self.domain_expression(s), modules="math")

    def bind(self, params: Mapping[str, Any]) -> "BoundSensor":
        """Fix the physical parameters once, for fast repeated evaluation.

        Parameters
        ----------
        params : mapping
            Physical parameters, validated here once (see :func:`check_params`).

        Returns
        -------
        BoundSensor
            Evaluates the same expressions as :meth:`measure` and
            :meth:`jacobian` without per-call validation.
        """
        return BoundSensor(self, check_params(params))

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} channels={self.channels}>"


class BoundSensor:
    """A :class:`SensorModel` with its parameters fixed: the filters' fast path.

    No argument is validated: callers (the filters) pass float64 arrays of
    one shape, or Python floats. Two compiled forms of the same CSE'd
    expressions are kept: numpy for arrays (batches of runs) and ``math`` for
    Python floats (a single run, where numpy's per-call overhead dominates).
    Both evaluate identical expressions; they may differ in the last bit
    where numpy's and the C library's transcendental functions differ.

    Attributes
    ----------
    model : SensorModel
        The plugin instance.
    values : tuple of float
        The parameter values in :data:`PARAMETER_KEYS` order.
    channels : tuple of str
        The model's channels.
    angular : tuple of bool
        Per channel, whether it is an angle (its innovation is wrapped).
    """

    def __init__(self, model: SensorModel, values: tuple[float, ...]):
        self.model = model
        self.values = tuple(float(v) for v in values)
        self.channels = tuple(model.channels)
        self.angular = tuple(c in model.angular_channels for c in model.channels)
        self.params = dict(zip(PARAMETER_KEYS, self.values))
        self._fn = model._fused_fn
        self._scalar_fn = model._fused_scalar_fn
        self._margin = model._margin_fn
        self._margin_scalar = model._margin_scalar_fn

    def fused(self, d: Any, alpha: Any) -> list:
        """``[g_0..g_{m-1}, dg_0/dd, dg_0/dalpha, dg_1/dd, ...]`` (A, A/m, A/rad), unbroadcast.

        Entries are arrays shaped like ``d`` or scalars (a constant entry);
        this is the raw form the filters use, without any stacking cost.
        """
        return self._fn(d, alpha, *self.values)

    def fused_scalar(self, d: float, alpha: float) -> list:
        """:meth:`fused` for one state given as Python floats (``math`` functions)."""
        return self._scalar_fn(d, alpha, *self.values)

    def measure_and_jacobian(self, d: Any, alpha: Any) -> tuple[np.ndarray, np.ndarray]:
        """Every channel and its Jacobian, from one evaluation.

        Parameters
        ----------
        d : array_like, m
        alpha : array_like, rad

        Returns
        -------
        g : ndarray, A
            Shape ``broadcast(d, alpha).shape + (n_channels,)``.
        jac : ndarray
            Shape ``... + (n_channels, 2)``; column 0 in A/m, column 1 in A/rad.
        """
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        m = len(self.channels)
        out = SensorModel._stack(list(self._fn(d, alpha, *self.values)), d.shape)
        return out[..., :m], out[..., m:].reshape(d.shape + (m, 2))

    def measure(self, d: Any, alpha: Any) -> np.ndarray:
        """Every channel (A), shape ``broadcast(d, alpha).shape + (n_channels,)``."""
        return self.measure_and_jacobian(d, alpha)[0]

    def jacobian(self, d: Any, alpha: Any) -> np.ndarray:
        """The Jacobian, shape ``... + (n_channels, 2)`` (A/m, A/rad)."""
        return self.measure_and_jacobian(d, alpha)[1]

    def margin(self, d: Any, alpha: Any) -> Any:
        """Clearance (m) inside the validity domain; arrays in, array out."""
        return self._margin(d, alpha, *self.values)

    def margin_scalar(self, d: float, alpha: float) -> float:
        """:meth:`margin` for Python floats."""
        return self._margin_scalar(d, alpha, *self.values)

    def free_values(self) -> np.ndarray:
        """Each channel's value far from the wall (A); see :meth:`SensorModel.free_values`."""
        return self.model.free_values(self.params)
