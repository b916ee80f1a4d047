"""Symbolic sensor models: sympy expressions in, fast numpy functions out.

A symbolic plugin subclasses :class:`SymbolicSensor` and writes each
measurement channel once, as a sympy expression in the state ``d`` (m) and
``alpha`` (rad) and in the named parameters. Everything numeric is derived
from that single definition and cached per model instance:

* the vectorised measurement and its Jacobian (one CSE'd function, with a
  ``math`` twin for single runs, where numpy's per-call overhead dominates);
* each channel's limit far from the wall (a sympy limit, taken when first
  needed);
* the validity margin.

The observability analysis reuses :attr:`SymbolicSensor.symbolic` for Lie
derivatives and symmetry proofs: the ``"symbolic"`` capability.

sympy is imported lazily, the first time a model is compiled, so that
listing plugins and ``electroloc --help`` stay fast. The generated code of
the compiled functions (and of the far-field limits) is kept on disk
(:mod:`electroloc.sensor.compiled`): a later process loads it without
importing sympy at all.
"""

from __future__ import annotations

import math
import sys
from abc import abstractmethod
from collections.abc import Callable, Mapping, Sequence
from functools import cached_property
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..errors import ElectrolocError, PluginError, exception_text, shown
from . import compiled as _cache
from .base import BoundSensor, SensorModel
from .parameters import PHYSICAL_KEYS

if TYPE_CHECKING:  # pragma: no cover
    import sympy

__all__ = ["Symbols", "SymbolicSensor", "guarded", "symbols"]


def guarded(model: SensorModel, what: str, fn: Callable, *args: Any) -> Any:
    """Call a plugin's hook; any failure of the plugin becomes a one-line :class:`PluginError`.

    ``SystemExit`` and other ``BaseException`` subclasses short of
    ``KeyboardInterrupt`` are caught too: a plugin must never take the host
    down, nor print a traceback.
    """
    try:
        return fn(*args)
    except KeyboardInterrupt:
        raise
    except ElectrolocError:  # the plugin speaks electroloc's language already (e.g. a ParameterError)
        raise
    except BaseException as exc:  # noqa: BLE001 - isolation of third-party code is the point
        reason = exception_text(exc)
        raise PluginError(f"sensor plugin '{model.name}' ({model.distribution}) failed in {what}: {reason}") from None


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
        The physical parameters under the paper's names; also reachable by
        key (``s.conductivity`` is ``s.gamma``).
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
        self._own: dict[str, Any] = {}

    @property
    def state(self) -> tuple[sympy.Symbol, sympy.Symbol]:
        """``(d, alpha)``."""
        return (self.d, self.alpha)

    @property
    def parameters(self) -> tuple[sympy.Symbol, ...]:
        """The physical parameter symbols in :data:`PHYSICAL_KEYS` order."""
        return tuple(getattr(self, key) for key in PHYSICAL_KEYS)

    def parameter(self, key: str) -> sympy.Symbol:
        """The symbol of a model's own parameter ``key`` (real)."""
        import sympy as sp

        if key in PHYSICAL_KEYS:
            return getattr(self, key)
        if key not in self._own:
            self._own[key] = sp.Symbol(key, real=True)
        return self._own[key]


_SYMBOLS: Symbols | None = None


def symbols() -> Symbols:
    """Return the shared :class:`Symbols` (created on first use; imports sympy)."""
    global _SYMBOLS
    if _SYMBOLS is None:
        _SYMBOLS = Symbols()
    return _SYMBOLS


class SymbolicSensor(SensorModel):
    """Base class of sensor plugins written as sympy expressions.

    A subclass sets ``name``, ``description`` and ``channels`` and
    implements :meth:`expressions`. It must not import sympy at module
    level (import it inside the method), so that discovering plugins stays
    fast. Its own parameters (``parameters``) are available as
    ``s.parameter(key)``.
    """

    capabilities: ClassVar[frozenset[str]] = frozenset({"symbolic"})
    #: Keep the compiled code in the on-disk cache (:mod:`electroloc.sensor.compiled`).
    compiled_cache: ClassVar[bool] = True

    # ----------------------------------------------------------------- plugin API
    @abstractmethod
    def expressions(self, s: Symbols) -> Mapping[str, sympy.Expr]:
        """Return ``{channel: sympy expression}`` in ``s.d``, ``s.alpha`` and parameters."""

    def domain_expression(self, s: Symbols) -> sympy.Expr:
        """Clearance (m) that must stay positive for the model to be valid.

        The default, for a dipole of two poles of radius ``R`` a distance
        ``L`` apart, is the gap between the nearer pole's surface and the
        wall: ``d - (L/2) |cos(alpha)| - R``. It is zero when a sphere touches
        the wall, and the singularity ``2 d = L cos(alpha)`` lies beyond it.
        """
        import sympy as sp

        return s.d - s.L / 2 * sp.Abs(sp.cos(s.alpha)) - s.R

    # ------------------------------------------------------------ derived, cached
    def parameter_symbols(self) -> tuple[sympy.Symbol, ...]:
        """The physical parameter symbols, then the model's own, in argument order."""
        s = symbols()
        return s.parameters + tuple(s.parameter(p.key) for p in self.own_parameters())

    def parameter_values(self, params: Mapping[str, Any]) -> tuple[float, ...]:
        """Validated values in :meth:`parameter_symbols` order."""
        values = self.check_params(params)
        return tuple(float(values[k]) for k in (*PHYSICAL_KEYS, *(p.key for p in self.own_parameters())))

    @cached_property
    def symbolic(self) -> dict[str, sympy.Expr]:
        """The validated channel expressions, keyed by channel name."""
        import sympy as sp

        s = symbols()
        raw = guarded(self, "expressions()", self.expressions, s)
        if not isinstance(raw, Mapping):
            raise PluginError(f"sensor '{self.name}': expressions() must return a mapping of channel to expression")
        exprs = dict(raw)
        if set(exprs) != set(self.channels):
            raise PluginError(
                f"sensor '{self.name}': expressions() gave channels {sorted(map(str, exprs))}, "
                f"declared {list(self.channels)}"
            )
        allowed = set(s.state) | set(self.parameter_symbols())
        out: dict[str, sp.Expr] = {}
        for channel in self.channels:
            expr = guarded(self, f"channel '{channel}'", sp.sympify, exprs[channel])
            stray = expr.free_symbols - allowed
            if stray:
                names = ", ".join(PHYSICAL_KEYS) + "".join(f", {p.key}" for p in self.own_parameters())
                raise PluginError(
                    f"sensor '{self.name}', channel '{channel}': unknown symbol(s) "
                    f"{', '.join(sorted(map(str, stray)))}; use d, alpha and {names}"
                )
            out[channel] = expr
        loaded = self.__dict__.get("_compiled")
        if loaded is not None and loaded.from_cache:
            self._check_cached(out)
        return out

    @cached_property
    def symbolic_jacobian(self) -> sympy.Matrix:
        """``d g / d (d, alpha)``, an ``(n_channels, 2)`` sympy matrix."""
        import sympy as sp

        s = symbols()
        g = sp.Matrix([self.symbolic[c] for c in self.channels])
        return g.jacobian(sp.Matrix(s.state))

    @cached_property
    def _domain(self) -> sympy.Expr:
        import sympy as sp

        expr = guarded(self, "domain_expression()", self.domain_expression, symbols())
        return sp.sympify(expr)

    def _compile(self, exprs: Any, modules: str = "numpy") -> Any:
        import sympy as sp

        s = symbols()
        return guarded(self, "compilation", lambda: sp.lambdify((*s.state, *self.parameter_symbols()), exprs,
                                                                modules=modules, cse=True))

    @cached_property
    def _fused_exprs(self) -> list:
        # Measurement and Jacobian in one list, so that one CSE pass shares
        # their common subexpressions (the Jacobian reuses most of g).
        jac = self.symbolic_jacobian
        g = [self.symbolic[c] for c in self.channels]
        return g + [jac[i, j] for i in range(len(self.channels)) for j in range(2)]

    # ------------------------------------------------------- compiled, cached on disk
    def fingerprint_sources(self) -> Sequence[Any]:
        """Objects whose modules' source determines the expressions, beyond what the class reaches itself.

        The class's own module, and every module its class and module reach
        through their global names, are hashed into the compiled-code cache
        key already (:func:`electroloc.sensor.compiled.source_fingerprint`);
        a plugin whose expressions depend on code it reaches otherwise (a
        module imported inside a function) lists it here.
        """
        return ()

    def compiled_key(self) -> dict[str, Any] | None:
        """The cache key of the compiled code, found without sympy; ``None`` if this model is not cached.

        See :mod:`electroloc.sensor.compiled` for what it holds and when a
        model is not cached.
        """
        if not self.compiled_cache:
            return None
        from .. import __version__

        cls = type(self)
        extra = guarded(self, "fingerprint_sources()", self.fingerprint_sources)
        try:
            fingerprint = _cache.source_fingerprint(cls, extra)
        except _cache.Uncacheable:
            return None
        except Exception:  # noqa: BLE001 - an object the walk cannot read: compile in memory
            return None
        return {
            "format": _cache.COMPILED_FORMAT,
            "electroloc": __version__,
            "python": "{}.{}".format(*sys.version_info[:2]),
            "libraries": _cache.library_versions(),
            "sensor": self.name,
            "class": f"{cls.__module__}.{cls.__qualname__}",
            "distribution": self.distribution,
            "version": self.version,
            "channels": list(self.channels),
            "parameters": [p.key for p in self.own_parameters()],
            "fingerprint": fingerprint,
        }

    def _srepr_digest(self, exprs: Mapping[str, Any] | None = None) -> str:
        import hashlib

        import sympy as sp

        exprs = self.symbolic if exprs is None else exprs
        text = "\n".join([sp.srepr(exprs[c]) for c in self.channels] + [sp.srepr(self._domain)])
        return hashlib.sha256(text.encode("utf-8")).hexdigest()

    @cached_property
    def _compiled(self) -> _Compiled:
        """The compiled functions: loaded from the cache (no sympy), else built with sympy and stored."""
        key = self.compiled_key()
        if key is not None:
            payload = _cache.load_entry(self.name, key)
            if payload is not None:
                try:
                    loaded = _Compiled.from_payload(self.name, key, payload)
                except Exception as exc:  # noqa: BLE001 - an entry that does not load is rebuilt
                    _cache.warn_rebuild(_cache.compiled_path(self.name, key), exc)
                else:
                    # Expressions built already (e.g. by the observability
                    # analysis) are compared now; otherwise when they are.
                    if "symbolic" not in self.__dict__ or self._matches(self.__dict__["symbolic"], loaded):
                        return loaded
        return self._build_compiled(key)

    def _build_compiled(self, key: dict[str, Any] | None) -> _Compiled:
        functions = {
            "fused": self._compile(self._fused_exprs),
            # The math module on Python floats costs ~0.1 us an operation against
            # ~0.7 us for numpy on a 1-element array: what makes N = 1 filters fast.
            "fused_scalar": self._compile(self._fused_exprs, "math"),
            "margin": self._compile(self._domain),
            "margin_scalar": self._compile(self._domain, "math"),
        }
        payload = None
        if key is not None:
            records = {name: _cache.function_record(fn) for name, fn in functions.items()}
            if all(r is not None for r in records.values()):
                payload = {"srepr": self._srepr_digest(), "functions": records, "free": {}}
                _cache.store_entry(self.name, key, payload)
        return _Compiled(functions, {}, key, payload, from_cache=False)

    def _matches(self, exprs: Mapping[str, Any], compiled: _Compiled) -> bool:
        """Whether a loaded entry was compiled from ``exprs`` (warns if not)."""
        if self._srepr_digest(exprs) == compiled.payload["srepr"]:  # type: ignore[index]  # a loaded entry: payload set
            return True
        import warnings

        from .cache import CacheWarning

        warnings.warn(f"compiled sensor code {_cache.compiled_path(self.name, compiled.key)} does not match the "  # type: ignore[arg-type]
                      f"expressions of sensor '{self.name}' (its key missed a change); rebuilding it",
                      CacheWarning, stacklevel=4)
        return False

    def _check_cached(self, exprs: Mapping[str, Any]) -> None:
        """Compare freshly built expressions with the loaded entry's; rebuild it if they differ."""
        compiled = self.__dict__["_compiled"]
        if self._matches(exprs, compiled):
            return
        self.__dict__["symbolic"] = dict(exprs)
        self.__dict__["_compiled"] = fresh = self._build_compiled(compiled.key)
        for bound in getattr(self, "_bound", {}).values():
            bound._attach(fresh)

    @property
    def _fused_fn(self) -> Any:
        return self._compiled.functions["fused"]

    @property
    def _fused_scalar_fn(self) -> Any:
        return self._compiled.functions["fused_scalar"]

    @property
    def _margin_fn(self) -> Any:
        return self._compiled.functions["margin"]

    @property
    def _margin_scalar_fn(self) -> Any:
        return self._compiled.functions["margin_scalar"]

    def free_function(self, channel: str) -> Callable[..., float]:
        """The channel's ``d -> inf`` limit as a function of the parameter values (one sympy limit, cached).

        The compiled limit is kept in the on-disk cache beside the model's
        other functions.

        Raises
        ------
        PluginError
            sympy cannot take the limit, or it is not a finite real number.
        """
        compiled = self._compiled
        if channel not in compiled.free:
            import sympy as sp

            s = symbols()
            limit = guarded(self, f"the far-field limit of '{channel}'", sp.limit, self.symbolic[channel], s.d, sp.oo)
            # AccumBounds: a limit that oscillates (sin(d)) has a range, not a value.
            if not isinstance(limit, sp.Expr) or limit.has(sp.oo, -sp.oo, sp.zoo, sp.nan, sp.Limit, sp.AccumBounds) \
                    or s.d in limit.free_symbols:
                raise PluginError(f"sensor '{self.name}': the far-field limit (d -> inf) of channel '{channel}' "
                                  f"is not finite; detection needs a finite free value")
            if s.alpha in limit.free_symbols:
                raise PluginError(f"sensor '{self.name}': the far-field limit (d -> inf) of channel '{channel}' "
                                  "depends on alpha; a free value must not depend on the heading")
            fn = guarded(self, f"compiling the far-field value of '{channel}'", sp.lambdify,
                         self.parameter_symbols(), limit, "math")
            compiled.free[channel] = fn
            if compiled.payload is not None:
                record = _cache.function_record(fn)
                if record is not None:
                    compiled.payload["free"][channel] = record
                    _cache.store_entry(self.name, compiled.key, compiled.payload)  # type: ignore[arg-type]  # a payload has a key
        return compiled.free[channel]

    def _bind(self, values: dict[str, float | int]) -> SymbolicBound:
        return SymbolicBound(self, values)


class SymbolicBound(BoundSensor):
    """A :class:`SymbolicSensor` with its parameters fixed.

    Two compiled forms of the same CSE'd expressions are kept: numpy for
    arrays (batches of runs) and ``math`` for Python floats (a single run).
    Both evaluate identical expressions; they may differ in the last bit
    where numpy's and the C library's transcendental functions differ.
    """

    model: SymbolicSensor

    def __init__(self, model: SymbolicSensor, params: Mapping[str, float | int]):
        super().__init__(model, params)
        self.arguments = tuple(float(self.params[k])
                               for k in (*PHYSICAL_KEYS, *(p.key for p in model.own_parameters())))
        self._attach(model._compiled)

    def _attach(self, compiled: _Compiled) -> None:
        self._fn = compiled.functions["fused"]
        self._scalar_fn = compiled.functions["fused_scalar"]
        self._margin = compiled.functions["margin"]
        self._margin_scalar = compiled.functions["margin_scalar"]
        self._free: np.ndarray | None = None

    def fused(self, d: Any, alpha: Any) -> list:
        return self._fn(d, alpha, *self.arguments)

    def fused_scalar(self, d: float, alpha: float) -> list:
        return self._scalar_fn(d, alpha, *self.arguments)

    def margin(self, d: Any, alpha: Any) -> Any:
        return self._margin(d, alpha, *self.arguments)

    def margin_scalar(self, d: float, alpha: float) -> float:
        return self._margin_scalar(d, alpha, *self.arguments)

    def domain_reason(self) -> str:
        return (f"a sphere at or inside the wall (its centre within radius ({self.params['radius']:g} m) of it): "
                "need d - (spacing/2)|cos(alpha)| > radius")

    def free_values(self) -> np.ndarray:
        if self._free is None:
            model = self.model
            out = []
            for c in model.channels:
                value = guarded(model, f"the far-field value of '{c}'", model.free_function(c), *self.arguments)
                try:
                    value = float(value)
                except (TypeError, ValueError):
                    raise PluginError(f"sensor '{model.name}': the far-field value of '{c}' is not a real number "
                                      f"({shown(value)})") from None
                if not math.isfinite(value):
                    raise PluginError(f"sensor '{model.name}': the far-field value of '{c}' is not finite")
                out.append(value)
            self._free = np.array(out, dtype=np.float64)
        return self._free


class _Compiled:
    """A symbolic model's compiled functions, and the cache entry they came from or went to.

    Attributes
    ----------
    functions : dict
        ``fused``, ``fused_scalar``, ``margin``, ``margin_scalar``.
    free : dict
        Channel -> far-field function of the parameter values, as computed.
    key : dict or None
        The cache key (None: not cached).
    payload : dict or None
        The stored entry (None: not stored).
    from_cache : bool
        Loaded from disk (then the expressions were not built in this process).
    """

    FUNCTIONS = ("fused", "fused_scalar", "margin", "margin_scalar")

    def __init__(self, functions: dict, free: dict, key: dict | None, payload: dict | None, from_cache: bool):
        self.functions, self.free, self.key, self.payload, self.from_cache = functions, free, key, payload, from_cache

    @classmethod
    def from_payload(cls, sensor: str, key: dict, payload: dict) -> _Compiled:
        """Re-create every function of a stored entry (raises on anything malformed)."""
        if set(payload["functions"]) != set(cls.FUNCTIONS) or not isinstance(payload["srepr"], str):
            raise ValueError("its functions are not the expected ones")
        if not set(payload["free"]) <= set(key["channels"]):
            raise ValueError("it has far-field values of unknown channels")
        functions = {name: _cache.load_function(payload["functions"][name], f"{sensor}:{name}")
                     for name in cls.FUNCTIONS}
        free = {str(ch): _cache.load_function(rec, f"{sensor}:free:{ch}") for ch, rec in payload["free"].items()}
        return cls(functions, free, key, payload, from_cache=True)
