"""Observability of ``X = (d, alpha)`` along a trajectory (paper Sec. III-C, IV-A, and beyond).

Three complementary answers, for each observer of a scenario:

**Rank of the observability matrix.** From the sensor plugin's sympy
expressions ``g`` and eq. (10), ``f = [-V cos(alpha), psi_dot]``, the
extended Lie derivatives are

    L^0 = g,   L^(k+1) = (dL^k/dX) f + sum_j sum_i (dL^k/du_j^(i)) u_j^(i+1),

where ``u_j^(i)`` is the ``i``-th time derivative of input ``j`` (a symbol
``V_d1``, ``psi_dot_d1``, ...). ``O = [dL^0/dX; ...; dL^N/dX]`` with
``N = order`` (default ``n - 1 = 1``). The matrix is compiled once with
``lambdify(cse=True)`` and evaluated at every sample of the true trajectory.
Input derivatives are taken numerically from the sampled inputs
(``numpy.gradient``, repeated), which is exact for the constant inputs of
the paper's tests.

The rank is scale-aware: row ``(k, c)`` is multiplied by
``time_scale**k / noise[c]`` and the columns by ``d_ref`` and ``alpha_ref``,
so every entry is dimensionless and measured against the noise. Then a
singular value counts when it exceeds ``tol = rank_tol * sigma_max``. Each
rank is recorded with ``tol``, both singular values, ``cond`` and the
weakest direction (the right singular vector of ``sigma_min``, converted to
unscaled ``(d, alpha)`` and normalised; sign fixed so that its ``alpha``
component is >= 0). Where the trajectory sits on a structural point
(``alpha = k pi`` with ``psi_dot`` and its derivatives zero) the rank is
also computed exactly: the symbolic ``O`` with those values substituted and
every other symbol (``d``, ``V``, the parameters) left generic
(``rank_exact``).

**Degree of observability.** Over a window of ``window`` seconds starting at
each sample ``t0``, the Fisher information of the state at ``t0``,
``FIM = sum_k J_k^T R^-1 J_k``, where ``J_k = H(X_k) Phi(k, t0)`` is the
sensitivity of the clean output at ``t_k`` to ``X(t0)``: ``H`` is the sensor
Jacobian and ``Phi`` the product of the RK4 steps' transition matrices
(:func:`electroloc.motion.rk4_increment`), and ``R = diag(noise^2)`` is the
scenario's true measurement noise. Reported: the eigenvalues of the
FIM in the reference-scaled coordinates ``(d/d_ref, alpha/alpha_ref)``
(dimensionless), and the Cramer-Rao bounds ``sqrt((FIM^-1)_dd)`` (m) and
``sqrt((FIM^-1)_aa)`` (rad). No regularisation: when the scaled FIM's
eigenvalue ratio is at most ``rank_tol**2`` (the same threshold as the rank,
squared because the FIM is a Gram matrix), both bounds are ``inf``. Windows
that would run past the end of the trajectory give empty cells.

**Indistinguishable pairs** (Definition 1, Fig. 12):

* ``symmetry``: each proven symmetry of the sensor (:mod:`electroloc.symmetry`),
  over each maximal interval where its input condition holds, applied to
  the true state at the interval's start. ``output_gap`` is measured, not
  assumed: both states are simulated over the interval.
* ``search``: on consecutive windows of ``window`` seconds, multi-start
  ``scipy.optimize.least_squares`` looks for ``X2`` with
  ``|(X2 - X1) / (d_ref, alpha_ref)| >= search_separation`` whose simulated
  output over the window matches ``X1``'s. The residual is the output
  difference over the noise; ``output_gap`` (:func:`gap_of`) is the RMS over
  the samples of its whitened norm. The starts are the lowest local minima
  of the gap on a grid over the box ``d in [d_low, 2 d1 + d_ref]``,
  ``alpha in [alpha1 - pi, alpha1 + pi]`` (``d_low``: every angle inside the
  domain), outside the ball: deterministic, and never placed at a known
  symmetric state. The best pair of each window is reported when
  ``output_gap <= GAP_LIMIT`` (within the noise).

See ``docs/observability.md`` for the method and the results on the paper's
scenarios.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any, Mapping

import numpy as np

from .errors import PluginError, ScenarioError
from .motion import StepInputs, Trajectory, rk4_increment, wrap_angle
from .symmetry import INPUTS, Symmetry, find_symmetries, input_symbols, locomotion_field, zero_runs

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd
    import sympy

    from .scenario import ObservabilitySettings, Scenario
    from .sensor import SensorModel

#: A pair is indistinguishable when its RMS noise-normalised output gap is at most this.
GAP_LIMIT = 1.0

#: Grid over (d, alpha) whose local minima of the output gap seed the least-squares starts.
GRID_D = 24
GRID_ALPHA = 48

#: Penalty weight (noise units per scaled unit) keeping the search outside the ball around X1.
BALL_PENALTY = 1.0e4

#: Columns of ``observability.csv``, ``indistinguishable.csv`` and the summary, in order.
OBSERVABILITY_COLUMNS = (
    "t", "observer", "rank", "tol", "sigma_min", "sigma_max", "cond", "weak_d", "weak_alpha", "rank_exact",
    "fim_eig_min", "fim_eig_max", "crb_d", "crb_alpha",
)
PAIR_COLUMNS = ("observer", "t_start", "t_end", "d1", "alpha1", "d2", "alpha2", "output_gap", "kind", "map")
SUMMARY_COLUMNS = ("test", "observer", "rank_min", "rank_max", "share_full_rank")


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
    _exact: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_rows(self) -> int:
        """Number of rows, ``(order + 1) * len(channels)``."""
        return int(self.matrix.shape[0])

    def evaluate(self, d: Any, alpha: Any, inputs: Mapping[tuple[str, int], Any], params: Mapping[str, float]) -> np.ndarray:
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
        from .sensor import check_params

        p = check_params(params)
        d = np.asarray(d, dtype=np.float64)
        alpha = np.asarray(alpha, dtype=np.float64)
        shape = np.broadcast_shapes(d.shape, alpha.shape)
        u = [np.asarray(inputs[key], dtype=np.float64) for key in self.inputs]
        flat = self._function(d, alpha, *u, *p)
        # lambdify returns a bare scalar for a constant entry: broadcast each.
        out = np.stack([np.broadcast_to(np.asarray(v, dtype=np.float64), shape) for v in flat], axis=-1)
        return out.reshape(shape + (self.n_rows, 2))


def derivative_symbol(name: str, k: int) -> "sympy.Symbol":
    """The symbol of the ``k``-th time derivative of input ``name`` (``k = 0``: the input)."""
    import sympy as sp

    from .sensor import symbols

    if k == 0:
        return input_symbols(symbols())[name]
    return sp.Symbol(f"{name}_d{k}", real=True)


_LIE_CACHE: "weakref.WeakKeyDictionary[Any, dict[int, LieMatrix]]" = weakref.WeakKeyDictionary()


def check_alpha_dependence(model: "SensorModel") -> None:
    """Raise :class:`PluginError` unless some channel of ``model`` depends on ``alpha``."""
    from .sensor import symbols

    alpha = symbols().alpha
    if not any(alpha in model.symbolic[c].free_symbols for c in model.channels):
        raise PluginError(
            f"sensor '{model.name}': no channel depends on alpha, so the wall's angle is invisible "
            "to it and its observability cannot be analysed"
        )


def lie_matrix(model: "SensorModel", order: int) -> LieMatrix:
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

    from .sensor import symbols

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
    g = sp.Matrix([model.symbolic[c] for c in model.channels])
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
    args = (*s.state, *(usym[key] for key in keys), *s.parameters)
    entries = [matrix[i, j] for i in range(matrix.shape[0]) for j in range(2)]
    function = sp.lambdify(args, entries, modules="numpy", cse=True)
    m = len(model.channels)
    row_order = np.repeat(np.arange(order + 1), m)
    result = LieMatrix(model.name, order, tuple(model.channels), matrix, tuple(keys), row_order, function)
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

    from .sensor import symbols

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
    components of the unit weakest direction in unscaled state units.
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
    flip = (weak[:, 1] < 0) | ((weak[:, 1] == 0) & (weak[:, 0] < 0))
    weak[flip] *= -1.0
    return RankResult(rank.astype(np.int64), tol, sigma_min, sigma_max, cond, weak[:, 0] + 0.0, weak[:, 1] + 0.0)


def input_derivatives(t: np.ndarray, V: np.ndarray, psi_dot: np.ndarray, max_order: int) -> dict[tuple[str, int], np.ndarray]:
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


# ----------------------------------------------------------------- Fisher information
@dataclass(frozen=True)
class FisherResult:
    """Windowed Fisher information of the state at each window start (arrays ``(N,)``).

    Entries are NaN where the window would run past the trajectory's end.
    ``eig_min``, ``eig_max``: eigenvalues of the FIM in reference-scaled
    coordinates (dimensionless). ``crb_d`` (m), ``crb_alpha`` (rad):
    Cramer-Rao bounds; ``inf`` where the FIM is singular to ``rank_tol**2``.
    """

    eig_min: np.ndarray
    eig_max: np.ndarray
    crb_d: np.ndarray
    crb_alpha: np.ndarray


def fisher_information(
    H: np.ndarray, transition: np.ndarray, sigma: np.ndarray, window_steps: int, refs: np.ndarray, rank_tol: float
) -> FisherResult:
    """Fisher information over sliding windows.

    Parameters
    ----------
    H : ndarray
        Sensor Jacobian along the trajectory, shape ``(N, m, 2)`` (A/m, A/rad).
    transition : ndarray, m/rad
        Shape ``(N - 1,)``: ``ddelta_d/dalpha`` of each RK4 step, the only
        non-trivial entry of its transition matrix ``[[1, a], [0, 1]]``.
    sigma : ndarray, A
        Noise standard deviation of each channel, shape ``(m,)``.
    window_steps : int
        Steps per window (the window holds ``window_steps + 1`` samples).
    refs : ndarray
        ``(d_ref, alpha_ref)`` (m, rad).
    rank_tol : float
        Singularity threshold (squared) on the eigenvalue ratio.

    Returns
    -------
    FisherResult
    """
    from numpy.lib.stride_tricks import sliding_window_view

    n_samples = H.shape[0]
    n_windows = n_samples - window_steps
    nan = np.full(n_samples, np.nan)
    if n_windows <= 0:
        return FisherResult(nan, nan.copy(), nan.copy(), nan.copy())
    # The steps' transition matrices are unipotent upper triangular, so their
    # product from t0 to t_k is [[1, A_k - A_0], [0, 1]] with A the cumulative sum.
    A = np.concatenate([[0.0], np.cumsum(transition)])
    hd = H[:, :, 0] / sigma[None, :]
    ha = H[:, :, 1] / sigma[None, :]
    hd_w = sliding_window_view(hd, window_steps + 1, axis=0)  # (W, m, n+1)
    ha_w = sliding_window_view(ha, window_steps + 1, axis=0)
    a_w = sliding_window_view(A, window_steps + 1)  # (W, n+1)
    shift = (a_w - a_w[:, :1])[:, None, :]
    ja = hd_w * shift + ha_w  # sensitivity to alpha(t0)
    f_dd = np.sum(hd_w * hd_w, axis=(1, 2)) * refs[0] ** 2
    f_da = np.sum(hd_w * ja, axis=(1, 2)) * refs[0] * refs[1]
    f_aa = np.sum(ja * ja, axis=(1, 2)) * refs[1] ** 2
    fim = np.stack([np.stack([f_dd, f_da], -1), np.stack([f_da, f_aa], -1)], -2)
    eig, vec = np.linalg.eigh(fim)
    eig_min, eig_max = eig[:, 0], eig[:, 1]
    singular = ~(eig_min > rank_tol**2 * eig_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_diag = np.einsum("wik,wk->wi", vec**2, 1.0 / np.where(singular[:, None], 1.0, eig))
    crb = np.sqrt(inv_diag) * refs[None, :]
    crb[singular] = np.inf
    out = [nan.copy() for _ in range(4)]
    for arr, values in zip(out, (eig_min, eig_max, crb[:, 0], crb[:, 1])):
        arr[:n_windows] = values
    return FisherResult(*out)


# --------------------------------------------------------------- window simulation
@dataclass(frozen=True)
class WindowPaths:
    """RK4 paths of eq. (8) over one window, for any initial state at once.

    The stage angles of step ``k`` are ``alpha_0 + dalpha_k + c`` with ``c``
    fixed by the inputs, so each step's ``delta_d`` is
    ``cos(alpha_0) delta_d(dalpha_k) + sin(alpha_0) delta_d(dalpha_k + pi/2)``
    exactly (the cosine addition formula). Two calls of
    :func:`electroloc.motion.rk4_increment` therefore give the path from any
    ``(d_0, alpha_0)`` in a few operations: what makes the search cheap.

    Attributes
    ----------
    dalpha : ndarray, rad
        ``alpha_k - alpha_0``, shape ``(n + 1,)``; it depends on the inputs only.
    cum0, cum90 : ndarray, m
        Cumulative ``delta_d`` of the steps started from ``dalpha`` and from
        ``dalpha + pi/2``, shape ``(n + 1,)``, starting at 0.
    """

    dalpha: np.ndarray
    cum0: np.ndarray
    cum90: np.ndarray

    @classmethod
    def build(cls, dalpha: np.ndarray, u: StepInputs, dt: float) -> "WindowPaths":
        """From the window's angle increments and its ``n`` steps' inputs (``dt`` in s)."""
        dalpha = np.asarray(dalpha, dtype=np.float64)
        step0, _, _ = rk4_increment(dalpha[:-1], u, dt, jacobian=False)
        step90, _, _ = rk4_increment(dalpha[:-1] + np.pi / 2, u, dt, jacobian=False)
        zero = np.zeros(1)
        return cls(dalpha, np.concatenate([zero, np.cumsum(step0)]), np.concatenate([zero, np.cumsum(step90)]))

    def path(self, d0: float, alpha0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The path from ``(d0, alpha0)`` (m, rad).

        Returns
        -------
        d, alpha : ndarray
            Shape ``(n + 1,)`` (m, rad).
        A : ndarray, m/rad
            ``d d_k / d alpha0`` along the path (``d d_k / d d0 = 1``).
        """
        c, s = math.cos(alpha0), math.sin(alpha0)
        d = d0 + c * self.cum0 + s * self.cum90
        A = -s * self.cum0 + c * self.cum90
        return d, alpha0 + self.dalpha, A


def gap_of(y1: np.ndarray, y2: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """RMS over the samples of the whitened output difference ``|R^-1/2 (y2 - y1)|``.

    ``y1``, ``y2`` have shape ``(..., n_samples, m)`` (A); the result is
    dimensionless, shape ``(...)``. 1 means the outputs differ by one noise
    standard deviation per sample on average. Summing the channels before
    averaging (rather than averaging over channels too) keeps a sensor with
    more channels from diluting a difference seen in one of them.
    """
    return np.sqrt(np.mean(np.sum(((y2 - y1) / sigma) ** 2, axis=-1), axis=-1))


def output_gap(model: "SensorModel", params: Mapping[str, float], sigma: np.ndarray, path1, path2) -> float:
    """:func:`gap_of` between the outputs along two paths ``(d, alpha)`` (m, rad)."""
    y1 = model.measure(path1[0], path1[1], params)
    y2 = model.measure(path2[0], path2[1], params)
    return float(gap_of(y1, y2, sigma))


def _lowest_valid_distance(model: "SensorModel", params: Mapping[str, float]) -> float:
    """Smallest ``d`` (m) inside the domain for every angle, plus a radius of clearance.

    Assumes the domain clearance has the form ``d - h(alpha)`` (true of the
    default :meth:`SensorModel.domain_expression`), sampled on 721 angles.
    """
    probe = 10.0
    angles = np.linspace(-np.pi, np.pi, 721)
    h = probe - model.margin(np.full_like(angles, probe), angles, params)
    return float(np.max(h)) + float(params["radius"])


@dataclass(frozen=True)
class Pair:
    """One pair of states found indistinguishable over ``[t_start, t_end]`` (s; m, rad)."""

    observer: str
    t_start: float
    t_end: float
    d1: float
    alpha1: float
    d2: float
    alpha2: float
    output_gap: float
    kind: str
    map: str = ""


def _grid_starts(
    model: "SensorModel", params: Mapping[str, float], sigma: np.ndarray, y1: np.ndarray, paths: WindowPaths,
    z1: np.ndarray, lo: np.ndarray, hi: np.ndarray, refs: np.ndarray, separation: float, starts: int,
) -> list[np.ndarray]:
    """The ``starts`` best local minima of the output gap on a grid over the box, outside the ball."""
    d_grid = np.linspace(lo[0], hi[0], GRID_D)
    a_grid = lo[1] + (hi[1] - lo[1]) * np.arange(GRID_ALPHA) / GRID_ALPHA  # periodic: hi is lo + 2 pi
    D, Al = np.meshgrid(d_grid, a_grid, indexing="ij")
    c, s = np.cos(Al)[..., None], np.sin(Al)[..., None]
    d_path = D[..., None] + c * paths.cum0 + s * paths.cum90
    a_path = Al[..., None] + paths.dalpha
    with np.errstate(all="ignore"):
        valid = np.all(model.margin(d_path, a_path, params) > 0, axis=-1)
        gap = gap_of(y1, model.measure(d_path, a_path, params), sigma)
    outside = np.hypot((D - z1[0]) / refs[0], (Al - z1[1]) / refs[1]) > separation
    gap = np.where(valid & outside & np.isfinite(gap), gap, np.inf)
    # A local minimum is no worse than its 8 neighbours (the angle wraps round).
    padded = np.pad(gap, ((1, 1), (0, 0)), constant_values=np.inf)
    is_min = np.isfinite(gap)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                neighbour = np.roll(padded, -dj, axis=1)[1 + di : 1 + di + GRID_D]
                is_min &= gap <= neighbour
    idx = np.flatnonzero(is_min.ravel())
    idx = idx[np.argsort(gap.ravel()[idx], kind="stable")][:starts]
    return [np.array([D.ravel()[i], Al.ravel()[i]]) for i in idx]


def search_window(
    model: "SensorModel",
    params: Mapping[str, float],
    sigma: np.ndarray,
    x1: tuple[float, float],
    paths: WindowPaths,
    refs: np.ndarray,
    separation: float,
    starts: int,
    d_low: float,
) -> tuple[float, float, float] | None:
    """Search one window for a state far from ``x1`` with the same output.

    Parameters
    ----------
    model, params, sigma
        The sensor, its parameters and the channels' noise (A).
    x1 : (float, float)
        The true state at the window start (m, rad).
    paths : WindowPaths
        The window's motion (inputs and step).
    refs : ndarray
        ``(d_ref, alpha_ref)``: the scaled distance is ``|(X2 - X1) / refs|``.
    separation : float
        Radius of the excluded ball, in scaled units.
    starts : int
        Number of least-squares starts.
    d_low : float, m
        Lower bound of ``d2``.

    Returns
    -------
    (d2, alpha2, gap) or None
        The best state found outside the ball whose path stays inside the
        model's domain (``alpha2`` wrapped into ``(-pi, pi]``), with its
        output gap (:func:`gap_of`); ``None`` if no start produced one.

    Notes
    -----
    The box is ``d2 in [d_low, 2 d1 + d_ref]``, ``alpha2 in [alpha1 - pi,
    alpha1 + pi]``. The starts are the ``starts`` lowest local minima of the
    gap on a ``GRID_D x GRID_ALPHA`` grid over the box, outside the ball:
    every basin the grid resolves gets a start, and nothing is placed at a
    known symmetric state. From each, ``least_squares`` (TRF, analytic
    Jacobian) minimises the noise-normalised output difference plus a
    penalty ``BALL_PENALTY * max(0, separation - |(X2 - X1)/refs|)``. A
    minimiser the penalty holds just inside the ball (within 10 % of its
    radius) is moved radially onto the sphere, and its gap is evaluated
    there; one deeper inside is dropped.
    """
    from scipy.optimize import least_squares

    z1 = np.array(x1, dtype=np.float64)
    d1_path, a1_path, _ = paths.path(z1[0], z1[1])
    y1 = model.measure(d1_path, a1_path, params)
    lo = np.array([min(d_low, z1[0]), z1[1] - np.pi])
    hi = np.array([2.0 * z1[0] + refs[0], z1[1] + np.pi])
    cache: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(z):
        key = (float(z[0]), float(z[1]))
        if key not in cache:
            cache.clear()  # least_squares asks for fun and jac at the same point, then moves on
            d, alpha, A = paths.path(*key)
            r = ((model.measure(d, alpha, params) - y1) / sigma).ravel()
            H = model.jacobian(d, alpha, params) / sigma[None, :, None]  # (n+1, m, 2)
            jac = np.stack([H[:, :, 0].ravel(), (H[:, :, 0] * A[:, None] + H[:, :, 1]).ravel()], axis=1)
            delta = (np.array(key) - z1) / refs
            dist = float(np.linalg.norm(delta))
            pen_row = np.zeros(2)
            if 0 < dist < separation:
                pen_row = -BALL_PENALTY * delta / (refs * dist)
            r = np.concatenate([r, [BALL_PENALTY * max(0.0, separation - dist)]])
            cache[key] = (r, np.vstack([jac, pen_row[None, :]]))
        return cache[key]

    best = None
    with np.errstate(all="ignore"):
        for z0 in _grid_starts(model, params, sigma, y1, paths, z1, lo, hi, refs, separation, starts):
            try:
                sol = least_squares(lambda z: evaluate(z)[0], z0, jac=lambda z: evaluate(z)[1], bounds=(lo, hi),
                                    x_scale=refs, method="trf", max_nfev=100)
            except (ValueError, np.linalg.LinAlgError):  # a start that met the singularity (non-finite residual)
                continue
            z = sol.x
            dist = float(np.linalg.norm((z - z1) / refs))
            if dist < separation:
                # The penalty leaves a minimiser pressed against the ball a hair
                # inside it: move it radially onto the sphere, where it is admissible.
                if dist < 0.9 * separation:
                    continue
                z = z1 + (z - z1) * (separation / dist)
            d, alpha, _ = paths.path(float(z[0]), float(z[1]))
            if not np.all(model.margin(d, alpha, params) > 0):
                continue
            gap = float(gap_of(y1, model.measure(d, alpha, params), sigma))
            if np.isfinite(gap) and (best is None or gap < best[2]):
                best = (float(z[0]), float(wrap_angle(z[1])), gap)
    return best


# ------------------------------------------------------------------- the analysis
@dataclass(frozen=True)
class ObserverObservability:
    """Everything the analysis found for one observer (arrays over the samples)."""

    observer: str
    sensor: str
    lie: LieMatrix
    ranks: RankResult
    rank_exact: np.ndarray  # float, NaN where no exact check was done
    fisher: FisherResult
    symmetries: tuple[Symmetry, ...]
    pairs: tuple[Pair, ...]


@dataclass(frozen=True)
class ObservabilityResult:
    """The observability analysis of one scenario.

    Attributes
    ----------
    scenario : Scenario
    settings : ObservabilitySettings
        The settings used (the scenario's, with any override applied).
    trajectory : Trajectory
        The true trajectory analysed.
    observers : tuple of ObserverObservability
        One per observer of the scenario, in order.
    """

    scenario: Any
    settings: Any
    trajectory: Trajectory
    observers: tuple[ObserverObservability, ...]

    def table(self) -> "pd.DataFrame":
        """``observability.csv``: one row per observer and sample."""
        import pandas as pd

        frames = []
        t = self.trajectory.t
        for ob in self.observers:
            r, f = ob.ranks, ob.fisher
            frames.append(pd.DataFrame({
                "t": t, "observer": ob.observer, "rank": r.rank, "tol": r.tol,
                "sigma_min": r.sigma_min, "sigma_max": r.sigma_max, "cond": r.cond,
                "weak_d": r.weak_d, "weak_alpha": r.weak_alpha,
                "rank_exact": pd.array([pd.NA if np.isnan(v) else int(v) for v in ob.rank_exact], dtype="Int64"),
                "fim_eig_min": f.eig_min, "fim_eig_max": f.eig_max, "crb_d": f.crb_d, "crb_alpha": f.crb_alpha,
            }))
        return pd.concat(frames, ignore_index=True)[list(OBSERVABILITY_COLUMNS)]

    def pairs_table(self) -> "pd.DataFrame":
        """``indistinguishable.csv``: one row per pair."""
        import pandas as pd

        rows = [p.__dict__ for ob in self.observers for p in ob.pairs]
        return pd.DataFrame(rows, columns=list(PAIR_COLUMNS))

    def summary(self) -> "pd.DataFrame":
        """Rows of ``observability_summary.csv`` for this scenario."""
        import pandas as pd

        rows = []
        for ob in self.observers:
            rank = ob.ranks.rank
            rows.append({
                "test": self.scenario.name, "observer": ob.observer,
                "rank_min": int(rank.min()), "rank_max": int(rank.max()),
                "share_full_rank": float(np.mean(rank == 2)),
            })
        return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def settings_for(scenario: "Scenario", order: int | None = None) -> "ObservabilitySettings":
    """The scenario's observability settings with an optional ``order`` override.

    Raises
    ------
    ScenarioError
        ``order`` is given and is not an integer >= 1.
    """
    settings = scenario.observability
    if order is None:
        return settings
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or order < 1:
        raise ScenarioError(scenario.path, "observability.order", f"the order override must be an integer >= 1, got {order!r}")
    return replace(settings, order=int(order))


def _noise(scenario: "Scenario", model: "SensorModel") -> np.ndarray:
    sigma = np.array([scenario.noise[c] for c in model.channels], dtype=np.float64)
    for c, value in zip(model.channels, sigma):
        if not value > 0:
            raise ScenarioError(scenario.path, f"noise.{c}", "must be > 0 for the observability analysis, which measures everything against the noise")
    return sigma


def search_pairs(
    scenario: "Scenario",
    settings: "ObservabilitySettings",
    trajectory: Trajectory,
    observer: str,
    model: "SensorModel",
    steps: StepInputs | None = None,
) -> list[Pair]:
    """The numerical search for indistinguishable pairs on consecutive windows.

    Windows of ``settings.window`` seconds tile the trajectory from ``t = 0``
    (a last, shorter remainder is not searched). Each window's best match
    (:func:`search_window`) becomes a ``search`` pair when its output gap is
    at most :data:`GAP_LIMIT`.

    Parameters
    ----------
    scenario, settings, trajectory
        The scenario, the settings in force and its true trajectory.
    observer : str
        Observer name written in each pair.
    model : SensorModel
        The observer's sensor.
    steps : StepInputs, optional
        The trajectory's RK4 step inputs (sampled from the scenario if omitted).

    Returns
    -------
    list of Pair
    """
    t = trajectory.t
    dt = scenario.dt
    if steps is None:
        steps = StepInputs.sample(scenario.inputs, t[:-1], dt)
    sigma = _noise(scenario, model)
    refs = np.array([settings.d_ref, settings.alpha_ref], dtype=np.float64)
    window_steps = max(1, int(round(settings.window / dt)))
    d_low = _lowest_valid_distance(model, scenario.params)
    pairs = []
    for first in range(0, len(t) - window_steps, window_steps):
        last = first + window_steps
        paths = WindowPaths.build(trajectory.alpha[first:last + 1] - trajectory.alpha[first], steps.at(slice(first, last)), dt)
        x1 = (float(trajectory.d[first]), float(trajectory.alpha[first]))
        found = search_window(model, scenario.params, sigma, x1, paths, refs,
                              settings.search_separation, settings.search_starts, d_low)
        if found is not None and found[2] <= GAP_LIMIT:
            pairs.append(Pair(observer, float(t[first]), float(t[last]), x1[0], float(wrap_angle(x1[1])),
                              found[0], found[1], found[2], "search"))
    return pairs


def analyse_observer(scenario: "Scenario", settings: "ObservabilitySettings", trajectory: Trajectory, observer) -> ObserverObservability:
    """Run the three analyses for one observer (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    settings : ObservabilitySettings
    trajectory : Trajectory
        The true trajectory (from :func:`electroloc.simulate.simulate`).
    observer : ObserverSpec

    Returns
    -------
    ObserverObservability
    """
    from .plugins import load_sensor

    model = load_sensor(observer.sensor)
    check_alpha_dependence(model)
    sigma = _noise(scenario, model)
    params = scenario.params
    t = trajectory.t
    dt = scenario.dt
    refs = np.array([settings.d_ref, settings.alpha_ref], dtype=np.float64)

    # Rank along the trajectory.
    lie = lie_matrix(model, settings.order)
    u_all = input_derivatives(t, trajectory.V, trajectory.psi_dot, settings.order - 1)
    O = lie.evaluate(trajectory.d, trajectory.alpha, u_all, params)
    row_scale = settings.time_scale ** lie.row_order / np.tile(sigma, settings.order + 1)
    ranks = scaled_rank(O, row_scale, refs, settings.rank_tol)

    # Exact rank at the structural points alpha = k pi, psi_dot (and derivatives) = 0.
    k_pi = np.round(trajectory.alpha / np.pi)
    on_axis = np.abs(trajectory.alpha - k_pi * np.pi) <= 1e-12
    still = np.ones(len(t), dtype=bool)
    for (name, k), values in u_all.items():
        if name == "psi_dot":
            still &= values == 0.0
    rank_exact = np.full(len(t), np.nan)
    structural = on_axis & still
    for k in np.unique(k_pi[structural]).astype(int):
        rank_exact[structural & (k_pi == k)] = exact_rank(lie, int(k))

    # Degree of observability.
    steps = StepInputs.sample(scenario.inputs, t[:-1], dt)
    _, _, transition = rk4_increment(trajectory.alpha[:-1], steps, dt, jacobian=True)
    H = model.jacobian(trajectory.d, trajectory.alpha, params)
    window_steps = max(1, int(round(settings.window / dt)))
    fisher = fisher_information(H, transition, sigma, window_steps, refs, settings.rank_tol)

    # Indistinguishable pairs: proven symmetries on the windows where they apply...
    pairs: list[Pair] = []
    symmetries = find_symmetries(model)
    inputs_now = {"V": trajectory.V, "psi_dot": trajectory.psi_dot}
    for sym in symmetries:
        for first, last in zero_runs(t, inputs_now, sym.required_zero):
            d1, a1 = float(trajectory.d[first]), float(trajectory.alpha[first])
            d2, a2 = sym.map.apply(d1, a1)
            sl = slice(first, last + 1)
            paths = WindowPaths.build(trajectory.alpha[sl] - trajectory.alpha[first], steps.at(slice(first, last)), dt)
            path1 = (trajectory.d[sl], trajectory.alpha[sl])
            if abs(float(d2) - d1) < 1e-12 and abs(float(wrap_angle(float(a2) - a1))) < 1e-12:
                # The truth lies on the map's fixed line (alpha = 0 for the
                # mirror), so T(X1) = X1. What is indistinguishable there are
                # the neighbours either side of it (the paper's X1, X2 of
                # Fig. 12): report the pair at alpha1 +- xi/2 instead.
                half = 0.5 * settings.search_separation * settings.alpha_ref
                a1 = a1 + half
                d2, a2 = sym.map.apply(d1, a1)
                path1 = paths.path(d1, a1)[:2]
            # The image starts at T(X1) and is driven by the same inputs.
            p2 = paths.path(float(d2), float(a2))
            if not (np.all(model.margin(p2[0], p2[1], params) > 0) and np.all(model.margin(path1[0], path1[1], params) > 0)):
                continue
            gap = output_gap(model, params, sigma, path1, p2[:2])
            pairs.append(Pair(observer.name, float(t[first]), float(t[last]), d1,
                              float(wrap_angle(a1)), float(d2), float(a2), gap, "symmetry", sym.label))

    # ... and a numerical search on consecutive windows.
    pairs += search_pairs(scenario, settings, trajectory, observer.name, model, steps)
    return ObserverObservability(observer.name, model.name, lie, ranks, rank_exact, fisher, symmetries, tuple(pairs))


def analyse(scenario: "Scenario", order: int | None = None, trajectory: Trajectory | None = None) -> ObservabilityResult:
    """The observability analysis of every observer of a scenario.

    Parameters
    ----------
    scenario : Scenario
    order : int, optional
        Overrides ``observability.order`` (>= 1).
    trajectory : Trajectory, optional
        The true trajectory; simulated from the scenario when omitted.

    Returns
    -------
    ObservabilityResult

    Raises
    ------
    ScenarioError
        A bad ``order``, a zero noise, or no observer to analyse.
    PluginError
        An observer's sensor does not depend on ``alpha``.
    DomainError
        The trajectory leaves a sensor's validity domain.
    """
    settings = settings_for(scenario, order)
    if not scenario.observers:
        raise ScenarioError(scenario.path, "observers", "the observability analysis needs at least one observer")
    if trajectory is None:
        from .simulate import simulate

        trajectory = simulate(scenario).trajectory
    # The analysis depends on the sensor, not on the filter: two observers on
    # one sensor (e.g. an EKF and a UKF) share it, relabelled.
    by_sensor: dict[str, ObserverObservability] = {}
    observers = []
    for ob in scenario.observers:
        if ob.sensor not in by_sensor:
            by_sensor[ob.sensor] = analyse_observer(scenario, settings, trajectory, ob)
        done = by_sensor[ob.sensor]
        observers.append(replace(done, observer=ob.name, pairs=tuple(replace(p, observer=ob.name) for p in done.pairs)))
    observers = tuple(observers)
    return ObservabilityResult(scenario, settings, trajectory, observers)
