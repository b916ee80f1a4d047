"""The face every sensor model presents, symbolic or numeric.

A sensor model maps the state ``(d, alpha)`` (m, rad) to measurement
channels (A). :class:`SensorModel` is what the rest of electroloc sees:

* ``measure``, ``jacobian``, ``margin``, ``free_value`` (Python API, with
  validation, raising :class:`~electroloc.errors.DomainError` outside the
  model's validity domain);
* ``bind(params)``, a :class:`BoundSensor` with the parameters fixed, the
  fast, unchecked path the filters and analyses use;
* ``supports(capability)``: what only some models can give, asked for by
  name instead of by type. ``"symbolic"`` models (sympy expressions) allow
  the exact symbolic rank, Lie derivatives and symmetry proofs;
  ``"tabulated"`` models (a numeric forward model served from a cached
  table) state their discretisation and interpolation errors.

Two concrete bases implement it: :class:`~electroloc.sensor.symbolic.SymbolicSensor`
and :class:`~electroloc.sensor.numeric.NumericSensor`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Mapping
from typing import Any, ClassVar

import numpy as np

from ..errors import DomainError, PluginError
from .parameters import PHYSICAL, PHYSICAL_KEYS, ParameterSpec, check_params

__all__ = ["BoundSensor", "SensorModel"]

#: Channel names a sensor may not use: they are columns of every table.
RESERVED_COLUMNS = frozenset({
    "t", "V", "psi_dot", "d", "alpha", "x", "y", "psi", "run", "init", "observer", "test", "sensor",
    "active", "diverged", "V_true", "psi_dot_true",
})


class SensorModel(ABC):
    """Base class of every sensor plugin (use a concrete subclass).

    Attributes
    ----------
    name : str
        The name scenarios use, e.g. ``"two-spheres"``.
    description : str
        One line shown by ``electroloc sensors``.
    channels : tuple of str
        Channel names in output order. Each is a current, in A.
    detection_channel : str or None
        The channel compared with its far-field value to detect the wall;
        the first channel by default.
    angular_channels : tuple of str
        Channels that are angles (rad); filters wrap their innovations.
    parameters : tuple of ParameterSpec
        The model's own parameters beyond the physical ones.
    capabilities : frozenset of str
        What the model can give beyond the common face (see the module doc).
    distribution, version : str
        Set by the plugin loader: the distribution that supplied the model.
    """

    name: ClassVar[str] = ""
    description: ClassVar[str] = ""
    channels: ClassVar[tuple[str, ...]] = ()
    detection_channel: ClassVar[str | None] = None
    angular_channels: ClassVar[tuple[str, ...]] = ()
    parameters: ClassVar[tuple[ParameterSpec, ...]] = ()
    capabilities: ClassVar[frozenset[str]] = frozenset()

    distribution: str = "?"
    version: str = "?"

    def __init__(self) -> None:
        self._bound: dict[tuple, BoundSensor] = {}

    # ------------------------------------------------------------ declaration
    @property
    def detection(self) -> str:
        """Name of the channel used for wall detection."""
        return self.detection_channel or self.channels[0]

    def parameter_specs(self) -> tuple[ParameterSpec, ...]:
        """Every parameter the model reads: the physical ones, then its own."""
        return tuple(PHYSICAL) + tuple(self.own_parameters())

    def own_parameters(self) -> tuple[ParameterSpec, ...]:
        """The model's own parameters (the class's ``parameters``)."""
        return tuple(self.parameters)

    def supports(self, capability: str) -> bool:
        """Whether the model provides ``capability`` (``"symbolic"``, ``"tabulated"``...)."""
        return capability in self.capabilities

    def check_params(self, params: Mapping[str, Any], *, defaults: bool = False) -> dict[str, float | int]:
        """Validate ``params`` for this model (physical and own parameters)."""
        return check_params(params, self.own_parameters(), defaults=defaults)

    # --------------------------------------------------------------- binding
    @abstractmethod
    def _bind(self, values: dict[str, float | int]) -> BoundSensor:
        """Build the bound form for validated parameter ``values``."""

    def bind(self, params: Mapping[str, Any]) -> BoundSensor:
        """Fix the parameters once, for fast repeated evaluation (cached per parameter set).

        Parameters
        ----------
        params : mapping
            Validated here (see :func:`electroloc.sensor.check_params`).

        Returns
        -------
        BoundSensor
        """
        values = self.check_params(params)
        key = tuple(sorted(values.items()))
        if not hasattr(self, "_bound"):
            self._bound = {}
        if key not in self._bound:
            self._bound[key] = self._bind(values)
        return self._bound[key]

    # ----------------------------------------------------------- Python API
    def measure(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Evaluate every channel.

        Parameters
        ----------
        d : array_like, m
            Distance from the dipole's centre to the wall.
        alpha : array_like, rad
            Angle between the robot's axis and the wall normal.
        params : mapping
            Parameters, see :meth:`check_params`.

        Returns
        -------
        ndarray, A
            Shape ``broadcast(d, alpha).shape + (n_channels,)``.

        Raises
        ------
        DomainError
            A state lies outside the model's validity domain.
        """
        bound = self.bind(params)
        d, alpha = bound.require_domain(d, alpha)
        return bound.measure(d, alpha)

    def jacobian(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Derivative of every channel with respect to ``(d, alpha)``.

        Returns
        -------
        ndarray
            Shape ``broadcast(d, alpha).shape + (n_channels, 2)``; column 0 in
            A/m, column 1 in A/rad.

        Raises
        ------
        DomainError
            A state lies outside the model's validity domain.
        """
        bound = self.bind(params)
        d, alpha = bound.require_domain(d, alpha)
        return bound.jacobian(d, alpha)

    def margin(self, d: Any, alpha: Any, params: Mapping[str, Any]) -> np.ndarray:
        """Clearance (m) of the state inside the validity domain; ``> 0`` is valid."""
        bound = self.bind(params)
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        return np.broadcast_to(np.asarray(bound.margin(d, alpha), dtype=np.float64), d.shape).copy()

    def free_value(self, channel: str, params: Mapping[str, Any]) -> float:
        """One channel's value with no wall in sight (``d -> inf``), in A.

        Raises
        ------
        PluginError
            ``channel`` is not one of the model's channels.
        """
        if channel not in self.channels:
            raise PluginError(f"sensor '{self.name}' has no channel '{channel}'; channels: {', '.join(self.channels)}")
        return float(self.bind(params).free_values()[self.channels.index(channel)])

    def free_values(self, params: Mapping[str, Any]) -> np.ndarray:
        """Every channel's value far from the wall (A), in channel order."""
        return np.array(self.bind(params).free_values(), dtype=np.float64)

    def describe(self) -> dict[str, Any]:
        """Name, provider, channels, parameters and capabilities, for listings and provenance."""
        return {
            "name": self.name,
            "distribution": self.distribution,
            "version": self.version,
            "kind": "symbolic" if self.supports("symbolic") else "numeric",
            "channels": list(self.channels),
            "parameters": [s.key for s in self.own_parameters()],
            "capabilities": sorted(self.capabilities),
        }

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} channels={self.channels}>"


class BoundSensor(ABC):
    """A sensor model with its parameters fixed: the filters' and analyses' fast path.

    No argument is validated: callers pass float64 arrays of one shape, or
    Python floats (the ``*_scalar`` forms).

    Attributes
    ----------
    model : SensorModel
    params : dict
        Every parameter's value, physical first.
    values : tuple of float
        The physical parameters in :data:`PHYSICAL_KEYS` order.
    channels : tuple of str
    angular : tuple of bool
        Per channel, whether it is an angle (its innovation is wrapped).
    """

    def __init__(self, model: SensorModel, params: Mapping[str, float | int]):
        self.model = model
        self.params = dict(params)
        self.values = tuple(float(self.params[k]) for k in PHYSICAL_KEYS)
        self.channels = tuple(model.channels)
        self.angular = tuple(c in model.angular_channels for c in model.channels)

    # ----------------------------------------------------------- to implement
    @abstractmethod
    def fused(self, d: Any, alpha: Any) -> list:
        """``[g_0..g_{m-1}, dg_0/dd, dg_0/dalpha, dg_1/dd, ...]`` (A, A/m, A/rad).

        Entries are arrays shaped like ``d`` or scalars (a constant entry).
        """

    @abstractmethod
    def margin(self, d: Any, alpha: Any) -> Any:
        """Clearance (m) inside the validity domain; arrays in, array out."""

    @abstractmethod
    def free_values(self) -> np.ndarray:
        """Each channel's value far from the wall (A)."""

    def domain_reason(self) -> str:
        """What leaving the domain means, for error messages."""
        return "a sphere comes within the model's minimum distance of the wall"

    # ------------------------------------------------------------- provided
    def fused_scalar(self, d: float, alpha: float) -> list:
        """:meth:`fused` for one state given as Python floats; returns floats."""
        return [float(np.asarray(v).reshape(-1)[0]) for v in self.fused(np.array([d]), np.array([alpha]))]

    def margin_scalar(self, d: float, alpha: float) -> float:
        """:meth:`margin` for Python floats."""
        return float(np.asarray(self.margin(np.array([d]), np.array([alpha]))).reshape(-1)[0])

    def measure_and_jacobian(self, d: Any, alpha: Any) -> tuple[np.ndarray, np.ndarray]:
        """Every channel and its Jacobian, from one evaluation.

        Returns
        -------
        g : ndarray, A
            Shape ``broadcast(d, alpha).shape + (n_channels,)``.
        jac : ndarray
            Shape ``... + (n_channels, 2)``; column 0 in A/m, column 1 in A/rad.
        """
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        m = len(self.channels)
        out = np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), d.shape)
                        for v in self.fused(d, alpha)], axis=-1)
        return out[..., :m], out[..., m:].reshape(d.shape + (m, 2))

    def measure(self, d: Any, alpha: Any) -> np.ndarray:
        """Every channel (A), shape ``broadcast(d, alpha).shape + (n_channels,)``."""
        return self.measure_and_jacobian(d, alpha)[0]

    def jacobian(self, d: Any, alpha: Any) -> np.ndarray:
        """The Jacobian, shape ``... + (n_channels, 2)`` (A/m, A/rad)."""
        return self.measure_and_jacobian(d, alpha)[1]

    def require_domain(self, d: Any, alpha: Any) -> tuple[np.ndarray, np.ndarray]:
        """Broadcast ``(d, alpha)`` and raise :class:`DomainError` if any state is outside the domain."""
        d, alpha = np.broadcast_arrays(np.asarray(d, dtype=np.float64), np.asarray(alpha, dtype=np.float64))
        finite = np.isfinite(d) & np.isfinite(alpha)
        margin = np.full(d.shape, -math.inf)
        if finite.any():
            margin[finite] = np.broadcast_to(np.asarray(self.margin(d[finite], alpha[finite]), dtype=np.float64),
                                             d[finite].shape)
        bad = ~(margin > 0)
        if bad.any():
            i = np.unravel_index(int(np.flatnonzero(bad.ravel())[0]), d.shape)
            raise DomainError(
                f"sensor '{self.model.name}': the state d = {float(d[i]):.6g} m, alpha = {float(alpha[i]):.6g} rad "
                f"is outside its validity domain ({self.domain_reason()}; margin {float(margin[i]):.3g} m)"
            )
        return d, alpha


def validate_declaration(cls: type[SensorModel]) -> None:
    """Check a sensor class's declared names and channels (the plugin loader calls it).

    Raises
    ------
    TypeError
        An empty or unsafe name, no channels, a channel name that is not a
        plain identifier or clashes with a reserved table column, or a
        repeated channel or parameter.
    """
    import re

    safe = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
    if not isinstance(cls.name, str) or not safe.match(cls.name or ""):
        raise TypeError(f"sensor name {cls.name!r} is not a plain name (a letter, then letters, digits, '-', '_', '.')")
    if not cls.channels:
        raise TypeError("declares no channels")
    ident = re.compile(r"^[A-Za-z][A-Za-z0-9_]{0,63}$")
    for c in cls.channels:
        if not isinstance(c, str) or not ident.match(c):
            raise TypeError(f"channel name {c!r} is not a plain identifier")
        if c in RESERVED_COLUMNS or c.endswith("_clean"):
            raise TypeError(f"channel name {c!r} clashes with a reserved column of electroloc's tables")
    if len(set(cls.channels)) != len(cls.channels):
        raise TypeError("declares a channel twice")
    if cls.detection_channel is not None and cls.detection_channel not in cls.channels:
        raise TypeError(f"detection_channel {cls.detection_channel!r} is not one of its channels")
    keys = [s.key for s in cls.parameters]
    if len(set(keys)) != len(keys) or set(keys) & set(PHYSICAL_KEYS):
        raise TypeError("declares a parameter twice, or redeclares a physical parameter")
    for s in cls.parameters:
        if not isinstance(s, ParameterSpec) or not ident.match(s.key):
            raise TypeError(f"parameter {s!r} is not a ParameterSpec with a plain identifier as key")
