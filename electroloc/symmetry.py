"""Symbolic symmetries of a sensor model along the locomotion model (Definition 1).

A state map ``T`` makes ``X`` and ``T(X)`` indistinguishable over a time
window when two things hold:

1. the measurement is invariant, ``g(T(X)) = g(X)`` for every state: proved
   with sympy, ``simplify(g(T(x)) - g(x)) == 0`` channel by channel;
2. the locomotion model carries the image trajectory along, with the *same*
   inputs: ``DT f(X, U) = f(T(X), U)``. Then ``T(X(t))`` is the trajectory
   started from ``T(X(0))``, and both produce the same output at all times.

The candidates are the angle maps ``alpha -> s alpha + k pi/6`` with
``s = +-1`` and ``k = 0..11`` (identity excluded): the dihedral family that
holds the paper's mirror ``alpha -> -alpha``, ``alpha -> pi - alpha``,
``alpha -> alpha + pi``, all their compositions, and the three- and
four-fold rotations a multi-electrode sensor could have. ``d`` is left
unchanged: ``d_dot = -V cos(alpha)`` forbids any map of ``d`` that is
consistent with ``V != 0`` except the identity.

Because eq. (10) is linear in the inputs with no drift,
``DT f - f o T = sum_j u_j c_j(x)``. A map is consistent exactly while every
input ``u_j`` whose coefficient ``c_j`` is not identically zero vanishes
identically on the window; those inputs are the symmetry's
``required_zero``. For the mirror, ``c_V = cos(-alpha) - cos(alpha) = 0``
and ``c_psi_dot = -2``: it is a symmetry while ``psi_dot == 0``.
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from fractions import Fraction
from typing import TYPE_CHECKING, Any

import numpy as np

from .motion import wrap_angle
from .sensor import symbols

if TYPE_CHECKING:  # pragma: no cover
    import sympy

    from .sensor import SensorModel

#: The inputs of eq. (10), in the order of :func:`locomotion_field`'s symbols.
INPUTS: tuple[str, ...] = ("V", "psi_dot")

#: Number of angle shifts tried: multiples of 2 pi / DIVISIONS.
DIVISIONS = 12


def locomotion_field(s) -> sympy.Matrix:
    """Eq. (10): ``f(X, U) = [-V cos(alpha), psi_dot]`` as a sympy column (m/s, rad/s).

    Parameters
    ----------
    s : electroloc.sensor.Symbols
        The shared symbols.
    """
    import sympy as sp

    return sp.Matrix([-s.V * sp.cos(s.alpha), s.psi_dot])


def input_symbols(s) -> dict[str, sympy.Symbol]:
    """The input symbols of eq. (10) by name (``V`` in m/s, ``psi_dot`` in rad/s)."""
    return {"V": s.V, "psi_dot": s.psi_dot}


@dataclass(frozen=True)
class StateMap:
    """The state map ``(d, alpha) -> (d, sign * alpha + shift * pi)``.

    Attributes
    ----------
    sign : int
        +1 (a rotation of the angle) or -1 (a reflection).
    shift : Fraction
        The added angle in units of pi, in ``[0, 2)``.
    """

    sign: int
    shift: Fraction

    @property
    def label(self) -> str:
        """Human-readable form, e.g. ``alpha -> pi - alpha``."""
        import sympy as sp

        shift = str(sp.pi * sp.Rational(self.shift.numerator, self.shift.denominator)) if self.shift else ""
        if self.sign < 0:
            return f"alpha -> {shift} - alpha" if shift else "alpha -> -alpha"
        return f"alpha -> alpha + {shift}"

    def symbolic(self, alpha: sympy.Symbol) -> sympy.Expr:
        """The image of ``alpha`` as a sympy expression."""
        import sympy as sp

        return self.sign * alpha + sp.pi * sp.Rational(self.shift.numerator, self.shift.denominator)

    def apply(self, d: Any, alpha: Any) -> tuple[np.ndarray, np.ndarray]:
        """The image ``(d, alpha')`` of states, with ``alpha'`` wrapped into ``(-pi, pi]`` (m, rad)."""
        a = self.sign * np.asarray(alpha, dtype=np.float64) + float(self.shift) * np.pi
        return np.asarray(d, dtype=np.float64).copy(), wrap_angle(a)


def candidate_maps(divisions: int = DIVISIONS) -> tuple[StateMap, ...]:
    """Every non-identity map ``alpha -> +-alpha + 2 pi k / divisions``."""
    maps = []
    for sign in (-1, 1):
        for k in range(divisions):
            if sign == 1 and k == 0:
                continue
            maps.append(StateMap(sign, Fraction(2 * k, divisions)))
    return tuple(maps)


@dataclass(frozen=True)
class Symmetry:
    """A proven symmetry of one sensor model along eq. (10).

    Attributes
    ----------
    map : StateMap
        The state map ``T``.
    required_zero : tuple of str
        Inputs (names from :data:`INPUTS`) that must be identically zero on a
        window for ``T`` to map trajectories to trajectories there.
    """

    map: StateMap
    required_zero: tuple[str, ...]

    @property
    def label(self) -> str:
        """The map's label, e.g. ``alpha -> -alpha``."""
        return self.map.label

    @property
    def condition(self) -> str:
        """The input condition in words, e.g. ``psi_dot == 0``."""
        if not self.required_zero:
            return "any inputs"
        return " and ".join(f"{u} == 0" for u in self.required_zero)


def _screen_points(model: SensorModel, n: int = 4) -> list[tuple[float, ...]]:
    """Generic numeric points ``(d, alpha, *params)`` inside the model's domain.

    Used only to reject non-invariant maps fast; invariance is proved
    symbolically. Parameters are drawn away from special values (no zero,
    no unit), from a fixed seed so the screen is reproducible.
    """
    rng = np.random.default_rng(20240604)
    points: list[tuple[float, ...]] = []
    while len(points) < n:
        p = {
            "conductivity": rng.uniform(0.003, 0.3),
            "tension": rng.uniform(0.3, 3.0),
            "radius": rng.uniform(0.02, 0.1),
            "spacing": rng.uniform(0.5, 1.5),
            "wall_reflection": rng.uniform(0.3, 0.9) * rng.choice([-1.0, 1.0]),
        }
        d = p["spacing"] / 2 + p["radius"] + rng.uniform(0.2, 2.0)
        alpha = rng.uniform(-np.pi, np.pi)
        if float(model.margin(d, alpha, p)) > 0:
            points.append((d, alpha, *model.parameter_values(p)))  # type: ignore[attr-defined]  # callers check the symbolic capability
    return points


_CACHE: weakref.WeakKeyDictionary[Any, tuple[Symmetry, ...]] = weakref.WeakKeyDictionary()


def find_symmetries(model: SensorModel, divisions: int = DIVISIONS) -> tuple[Symmetry, ...]:
    """The candidate maps under which ``model`` is invariant, with their input conditions.

    Parameters
    ----------
    model : SensorModel
        The sensor plugin instance.
    divisions : int
        Angle shifts tried are multiples of ``2 pi / divisions``.

    Returns
    -------
    tuple of Symmetry
        In the order of :func:`candidate_maps`. A map that no input can make
        consistent with eq. (10) (a non-zero remainder) is left out.

    Notes
    -----
    A map is first screened numerically at a few generic points (a relative
    difference above 1e-9 is a counterexample, so the map is rejected); each
    survivor must pass ``sympy.simplify(g(T(x)) - g(x)) == 0`` on every
    channel. Results are cached per model instance.
    """
    import sympy as sp


    cached = _CACHE.get(model)
    if cached is not None and divisions == DIVISIONS:
        return cached
    s = symbols()
    channels = [model.symbolic[c] for c in model.channels]  # type: ignore[attr-defined]  # callers check the symbolic capability
    args = (*s.state, *model.parameter_symbols())  # type: ignore[attr-defined]  # callers check the symbolic capability
    g_fn = sp.lambdify(args, channels, modules="numpy")
    points = _screen_points(model)
    f = locomotion_field(s)
    u = input_symbols(s)
    found = []
    for tmap in candidate_maps(divisions):
        image = tmap.symbolic(s.alpha)
        # Numeric screen: a clear difference at a generic point disproves invariance.
        clear = True
        for point in points:
            d, alpha, *params = point
            a2 = tmap.sign * alpha + float(tmap.shift) * np.pi
            y1 = np.asarray(g_fn(d, alpha, *params), dtype=np.float64)
            y2 = np.asarray(g_fn(d, a2, *params), dtype=np.float64)
            scale = max(float(np.max(np.abs(y1))), 1e-300)
            if np.max(np.abs(y2 - y1)) > 1e-9 * scale:
                clear = False
                break
        if not clear:
            continue
        if any(sp.simplify(expr.subs(s.alpha, image) - expr) != 0 for expr in channels):
            continue
        # DT f(x, u) - f(T x, u): DT = diag(1, sign) for this family of maps.
        residual = sp.Matrix([f[0], tmap.sign * f[1]]) - f.subs(s.alpha, image)
        coefficients = {name: residual.diff(sym).applyfunc(sp.simplify) for name, sym in u.items()}
        remainder = (residual - sum((c * u[n] for n, c in coefficients.items()), sp.zeros(2, 1))).applyfunc(sp.simplify)
        if any(r != 0 for r in remainder):
            continue
        required = tuple(n for n in INPUTS if any(c != 0 for c in coefficients[n]))
        found.append(Symmetry(tmap, required))
    result = tuple(found)
    if divisions == DIVISIONS:
        _CACHE[model] = result
    return result


def zero_mask(n: int, values: dict[str, np.ndarray], required: tuple[str, ...], rel_tol: float = 1e-12) -> np.ndarray:
    """Where every required input is zero: boolean, shape ``(n,)``.

    A sample counts as zero when ``|u| <= rel_tol * max(1, max |u|)`` (see
    :func:`zero_runs`); with nothing required, every sample qualifies.
    """
    mask = np.ones(n, dtype=bool)
    for name in required:
        u = np.asarray(values[name], dtype=np.float64)
        mask &= np.abs(u) <= rel_tol * max(1.0, float(np.max(np.abs(u))) if u.size else 1.0)
    return mask


def zero_runs(t: np.ndarray, values: dict[str, np.ndarray], required: tuple[str, ...],
              rel_tol: float = 1e-12) -> list[tuple[int, int]]:
    """Maximal runs of samples where every required input is zero.

    Parameters
    ----------
    t : ndarray, s
        Sample times.
    values : mapping of str to ndarray
        Each input sampled at ``t`` (m/s, rad/s).
    required : tuple of str
        Inputs that must vanish.
    rel_tol : float
        A sample counts as zero when ``|u| <= rel_tol * max(1, max |u|)``,
        so that a zero crossing of a sine (``sin(pi) ~ 1e-16``) is a single
        zero sample.

    Returns
    -------
    list of (int, int)
        Index pairs ``(first, last)`` (inclusive) of runs with
        ``last > first``: windows of positive length only.
    """
    mask = zero_mask(len(t), values, required, rel_tol)
    runs = []
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    for first, stop in zip(edges[::2], edges[1::2]):
        if stop - 1 > first:
            runs.append((int(first), int(stop - 1)))
    return runs
