"""The observability matrix from extended Lie derivatives, and its rank along a trajectory.

See :mod:`electroloc.observability` for the method.
"""

from __future__ import annotations

import weakref
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import PluginError, ScenarioError
from ..sensor import symbols
from ..symmetry import INPUTS, input_symbols, locomotion_field

if TYPE_CHECKING:  # pragma: no cover
    import sympy

    from ..sensor import SensorModel


# ------------------------------------------------------------- the symbolic matrix
@dataclass(frozen=True)
class LieMatrix:
    """The observability matrix of one sensor at one order, symbolic and compiled.

    Attributes
    ----------
    sensor : str
        Plugin name.
    order : int
        Highest Lie-derivative order ``N``; the matrix has ``(N + 1) m`` rows.
    channels : tuple of str
        The sensor's channels; rows are ordered ``(order k, channel c)``.
    matrix : sympy.Matrix
        ``O``, shape ``((N + 1) m, 2)``, columns ``d`` and ``alpha``.
    inputs : tuple of (str, int)
        ``(input, derivative order)`` of every input symbol ``O`` is written
        in, ``("V", 0)`` being ``V`` itself, in argument order.
    row_order : ndarray of int
        Lie order ``k`` of each row.
    """

    sensor: str
    order: int
    channels: tuple[str, ...]
    matrix: Any
    inputs: tuple[tuple[str, int], ...]
    row_order: np.ndarray
    _function: Any
    _values_of: Any = field(default=None, repr=False, compare=False)
    _exact: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_rows(self) -> int:
        """Number of rows, ``(order + 1) * len(channels)``."""
        return int(self.matrix.shape[0])

    def evaluate(self, d: Any, alpha: Any, inputs: Mapping[tuple[str, int], Any],
                 params: Mapping[str, float]) -> np.ndarray:
        """Evaluate ``O`` at many states at once.

        Parameters
        ----------
        d : array_like, m
            Distances, shape ``(N,)``.
        alpha : array_like, rad
            Angles, shape ``(N,)``.
        inputs : mapping (str, int) -> array_like
            Value of each of :attr:`inputs` (m/s, rad/s and their time
            derivatives), each broadcastable to ``(N,)``.
        params : mapping
            Physical parameters (see :func:`electroloc.sensor.check_params`).

        Returns
        -------
        ndarray
            Shape ``(N, n_rows, 2)``; column 0 per metre, column 1 per radian,
            in the unit of each row (A per second**k).
        """
        p = self._values_of(params)
        d = np.asarray(d, dtype=np.float64)
        alpha = np.asarray(alpha, dtype=np.float64)
        shape = np.broadcast_shapes(d.shape, alpha.shape)
        u = [np.asarray(inputs[key], dtype=np.float64) for key in self.inputs]
        flat = self._function(d, alpha, *u, *p)
        # lambdify returns a bare scalar for a constant entry: broadcast each.
        out = np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), shape) for v in flat], axis=-1)
        return out.reshape(shape + (self.n_rows, 2))


def derivative_symbol(name: str, k: int) -> sympy.Symbol:
    """The symbol of the ``k``-th time derivative of input ``name`` (``k = 0``: the input)."""
    import sympy as sp


    if k == 0:
        return input_symbols(symbols())[name]
    return sp.Symbol(f"{name}_d{k}", real=True)


#: Singular values closer than this (relative to ``sigma_max``) leave the weakest direction undefined.
ISOTROPIC_RTOL = 1.0e-9

#: Samples per block when the matrix is evaluated along a trajectory: the
#: compiled expressions' temporaries then take a fixed few MB, whatever its length.
CHUNK = 8192

_LIE_CACHE: weakref.WeakKeyDictionary[Any, dict[int, LieMatrix]] = weakref.WeakKeyDictionary()


def require_symbolic(model: SensorModel, what: str) -> None:
    """Raise :class:`PluginError` unless ``model`` has the ``symbolic`` capability (needed by ``what``)."""
    if not model.supports("symbolic"):
        raise PluginError(f"sensor '{model.name}' is a numeric model: {what} needs a symbolic one "
                          "(sympy expressions); the Fisher information and the pair search work with either")


def check_alpha_dependence(model: SensorModel) -> None:
    """Raise :class:`PluginError` unless some channel of ``model`` depends on ``alpha``."""

    require_symbolic(model, "the Lie-derivative rank")

    alpha = symbols().alpha
    if not any(alpha in model.symbolic[c].free_symbols for c in model.channels):  # type: ignore[attr-defined]  # symbolic: checked by require_symbolic
        raise PluginError(
            f"sensor '{model.name}': no channel depends on alpha, so the wall's angle is invisible "
            "to it and its observability cannot be analysed"
        )


def lie_matrix(model: SensorModel, order: int) -> LieMatrix:
    """Build (once per model and order) the observability matrix from extended Lie derivatives.

    Parameters
    ----------
    model : SensorModel
        A sensor plugin instance.
    order : int
        Highest Lie-derivative order, >= 1.

    Returns
    -------
    LieMatrix

    Raises
    ------
    PluginError
        No channel of the sensor depends on ``alpha``.
    ScenarioError
        ``order`` is not an integer >= 1 (no file: the order came from code).
    """
    import sympy as sp


    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ScenarioError(None, "observability.order", f"must be an integer >= 1, got {order!r}")
    order = int(order)
    per_model = _LIE_CACHE.setdefault(model, {})
    if order in per_model:
        return per_model[order]
    check_alpha_dependence(model)
    s = symbols()
    x = sp.Matrix(s.state)
    f = locomotion_field(s)
    g = sp.Matrix([model.symbolic[c] for c in model.channels])  # type: ignore[attr-defined]  # symbolic: checked by require_symbolic
    # L^k involves input derivatives up to order k - 1, so O needs up to order - 1.
    keys = [(name, k) for k in range(order) for name in INPUTS]
    usym = {key: derivative_symbol(*key) for key in keys}
    levels = [g]
    for k in range(order):
        prev = levels[-1]
        nxt = prev.jacobian(x) * f
        for name in INPUTS:
            for i in range(k):  # L^k depends on u^(0..k-1)
                nxt += prev.diff(usym[(name, i)]) * usym[(name, i + 1)]
        levels.append(nxt)
    blocks = [level.jacobian(x) for level in levels]
    matrix = sp.Matrix.vstack(*blocks)
    args = (*s.state, *(usym[key] for key in keys), *model.parameter_symbols())  # type: ignore[attr-defined]  # symbolic: checked by require_symbolic
    entries = [matrix[i, j] for i in range(matrix.shape[0]) for j in range(2)]
    function = sp.lambdify(args, entries, modules="numpy", cse=True)
    m = len(model.channels)
    row_order = np.repeat(np.arange(order + 1), m)
    result = LieMatrix(model.name, order, tuple(model.channels), matrix, tuple(keys), row_order, function,
                       model.parameter_values)  # type: ignore[attr-defined]  # symbolic: checked by require_symbolic
    per_model[order] = result
    return result


#: Exact rational witness points (values of every symbol but alpha and psi_dot)
#: inside the dipole models' domain, chosen away from special values.
_WITNESSES = (
    {"d": (29, 10), "V": (13, 11), "conductivity": (3, 97), "tension": (7, 5), "radius": (1, 19),
     "spacing": (9, 10), "wall_reflection": (5, 7)},
    {"d": (41, 17), "V": (-7, 9), "conductivity": (11, 31), "tension": (2, 3), "radius": (2, 23),
     "spacing": (13, 12), "wall_reflection": (-3, 8)},
)


def _nonzero_at_witness(expr, points) -> bool:
    """True if ``expr`` is provably not identically zero: it is non-zero at an exact point.

    The point is rational, so ``expr`` there is an exact number; evaluated
    with 30 significant digits, a magnitude above 1e-20 cannot be rounding.
    """
    import sympy as sp

    for point in points:
        value = sp.N(expr.subs(point), 30)
        if value.is_number and value.is_finite is not False and abs(complex(value)) > 1e-20:
            return True
    return False


def _identically_zero(expr) -> bool:
    import sympy as sp

    return expr == 0 or sp.simplify(expr) == 0


def exact_rank(lie: LieMatrix, alpha_multiple_of_pi: int) -> int:
    """Exact rank of ``O`` at ``alpha = k pi`` with ``psi_dot`` and its derivatives zero.

    Every other symbol (``d``, ``V`` and its derivatives, the parameters)
    stays symbolic, so the result is the rank for generic values of them.

    Parameters
    ----------
    lie : LieMatrix
    alpha_multiple_of_pi : int
        ``k`` in ``alpha = k pi``.

    Notes
    -----
    For the two columns of ``(d, alpha)``: the rank is 2 if some 2x2 minor
    of the substituted matrix is not identically zero, else 1 if some entry
    is not, else 0. "Not identically zero" is proved by a witness, an exact
    rational point where the expression is non-zero; "identically zero" by
    ``sympy.simplify(expr) == 0`` (at the mirror's fixed points the entries
    of the ``alpha`` column are literally 0 once ``sin(k pi) = 0``). A minor
    that neither test settles falls back to ``Matrix.rank(simplify=True)``.
    """
    import sympy as sp


    key = int(alpha_multiple_of_pi)
    if key in lie._exact:
        return lie._exact[key]
    s = symbols()
    subs = {s.alpha: sp.pi * key}
    subs.update({derivative_symbol(name, k): sp.Integer(0) for name, k in lie.inputs if name == "psi_dot"})
    M = lie.matrix.subs(subs)
    by_name = {str(sym): sym for sym in M.free_symbols}
    points = []
    for j, witness in enumerate(_WITNESSES):
        point = {by_name[n]: sp.Rational(*v) for n, v in witness.items() if n in by_name}
        # Input derivatives (V_d1, ...) and any other symbol: distinct small rationals.
        for i, sym in enumerate(sorted(M.free_symbols - set(point), key=str)):
            point[sym] = sp.Rational(3 + 2 * i + j, 7 + i)
        points.append(point)
    rows = M.shape[0]
    minors = [M[i, 0] * M[k, 1] - M[k, 0] * M[i, 1] for i in range(rows) for k in range(i + 1, rows)]
    rank = None
    if any(_nonzero_at_witness(m, points) for m in minors if m != 0):
        rank = 2
    elif all(_identically_zero(m) for m in minors):
        entries = list(M)
        if any(_nonzero_at_witness(e, points) for e in entries if e != 0):
            rank = 1
        elif all(_identically_zero(e) for e in entries):
            rank = 0
    if rank is None:
        rank = int(M.rank(simplify=True))
    lie._exact[key] = rank
    return rank


# ------------------------------------------------------------------------ ranks
@dataclass(frozen=True)
class RankResult:
    """Scaled singular-value analysis at every sample (arrays of shape ``(N,)``).

    ``tol``, ``sigma_min``, ``sigma_max`` are dimensionless (noise and
    reference units); ``weak_d`` (m) and ``weak_alpha`` (rad) are the
    components of the unit weakest direction in unscaled state units, its
    sign fixed so that ``weak_alpha >= 0`` (``weak_d >= 0`` where
    ``|weak_alpha| <= 1e-12``).
    """

    rank: np.ndarray
    tol: np.ndarray
    sigma_min: np.ndarray
    sigma_max: np.ndarray
    cond: np.ndarray
    weak_d: np.ndarray
    weak_alpha: np.ndarray


def scaled_rank(O: np.ndarray, row_scale: np.ndarray, col_scale: np.ndarray, rank_tol: float) -> RankResult:
    """Rank of stacked matrices after row and column scaling.

    Parameters
    ----------
    O : ndarray
        Shape ``(N, rows, 2)``.
    row_scale : ndarray
        Shape ``(rows,)``: ``time_scale**k / noise`` of each row.
    col_scale : ndarray
        Shape ``(2,)``: ``(d_ref, alpha_ref)``.
    rank_tol : float
        Relative threshold: singular values ``> rank_tol * sigma_max`` count.

    Returns
    -------
    RankResult
        ``weak_d`` and ``weak_alpha`` are NaN where ``sigma_max - sigma_min
        <= ISOTROPIC_RTOL * sigma_max`` (every direction equally weak,
        including ``O = 0``).
    """
    scaled = O * row_scale[None, :, None] * col_scale[None, None, :]
    _, sv, vh = np.linalg.svd(scaled, full_matrices=False)
    sigma_max = sv[:, 0]
    sigma_min = sv[:, -1]
    tol = rank_tol * sigma_max
    rank = np.sum(sv > tol[:, None], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        cond = np.where(sigma_min > 0, sigma_max / np.where(sigma_min > 0, sigma_min, 1.0), np.inf)
    # A scaled-coordinate direction z maps to the state change x = z * refs.
    weak = vh[:, -1, :] * col_scale[None, :]
    weak /= np.linalg.norm(weak, axis=1, keepdims=True)
    # The sign: alpha's component >= 0; where it is only rounding (a direction
    # along d), d's instead, so that noise in the last bit cannot flip it.
    along_d = np.abs(weak[:, 1]) <= 1e-12
    flip = np.where(along_d, weak[:, 0] < 0, weak[:, 1] < 0)
    weak[flip] *= -1.0
    # With (nearly) equal singular values every direction is equally weak and
    # the SVD's choice is LAPACK's whim: report none rather than an arbitrary one.
    isotropic = ~(sigma_max - sigma_min > ISOTROPIC_RTOL * sigma_max)
    weak[isotropic] = np.nan
    return RankResult(rank.astype(np.int64), tol, sigma_min, sigma_max, cond, weak[:, 0] + 0.0, weak[:, 1] + 0.0)


def rank_along(
    lie: LieMatrix,
    d: np.ndarray,
    alpha: np.ndarray,
    inputs: Mapping[tuple[str, int], np.ndarray],
    params: Mapping[str, float],
    row_scale: np.ndarray,
    col_scale: np.ndarray,
    rank_tol: float,
    chunk: int = CHUNK,
) -> RankResult:
    """:func:`scaled_rank` of ``O`` at every sample of a trajectory, evaluated in blocks.

    The same numbers as ``scaled_rank(lie.evaluate(d, alpha, inputs, params), ...)``,
    but ``O`` and the compiled expressions' temporaries exist for ``chunk``
    samples at a time, so the memory beyond the result does not grow with
    the trajectory's length.

    Parameters
    ----------
    lie : LieMatrix
    d, alpha : ndarray
        The states, shape ``(N,)`` (m, rad).
    inputs : mapping (str, int) -> ndarray
        Each of ``lie.inputs`` at the samples, shape ``(N,)``.
    params : mapping
        Physical parameters.
    row_scale, col_scale, rank_tol
        As in :func:`scaled_rank`.
    chunk : int
        Samples per block (>= 1).

    Returns
    -------
    RankResult
    """
    d = np.asarray(d, dtype=np.float64)
    alpha = np.asarray(alpha, dtype=np.float64)
    n = d.shape[0]
    out = {name: np.empty(n, dtype=np.int64 if name == "rank" else np.float64)
           for name in RankResult.__dataclass_fields__}
    for start in range(0, n, max(1, int(chunk))):
        block = slice(start, min(n, start + max(1, int(chunk))))
        u = {key: np.broadcast_to(np.asarray(inputs[key], dtype=np.float64), (n,))[block] for key in lie.inputs}
        part = scaled_rank(lie.evaluate(d[block], alpha[block], u, params), row_scale, col_scale, rank_tol)
        for name, values in out.items():
            values[block] = getattr(part, name)
    return RankResult(**out)


def input_derivatives(t: np.ndarray, V: np.ndarray, psi_dot: np.ndarray,
                      max_order: int) -> dict[tuple[str, int], np.ndarray]:
    """The inputs and their time derivatives up to ``max_order`` at the samples ``t``.

    Derivatives are second-order finite differences (``numpy.gradient``),
    applied repeatedly; exact for constant and linear inputs.
    """
    out: dict[tuple[str, int], np.ndarray] = {}
    for name, values in (("V", V), ("psi_dot", psi_dot)):
        current = np.asarray(values, dtype=np.float64)
        for k in range(max_order + 1):
            out[(name, k)] = current
            if k < max_order:
                current = np.gradient(current, t, edge_order=2) if len(t) > 2 else np.zeros_like(current)
    return out


