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
  ``output_gap <= GAP_LIMIT`` (within the noise). Ties are broken by rule,
  not by the optimiser: images under the proven symmetries that hold on
  the window and fix ``X1`` are candidates too, and among answers whose
  gaps agree to ``TIE_RTOL`` the one with the smallest angle offset
  ``(alpha2 - alpha1) mod 2 pi`` is reported (:func:`search_window`).

The code: :mod:`.lie` (the matrix, its exact and scaled ranks),
:mod:`.fisher` (the windowed Fisher information, from block-wise
cumulative sums, in memory independent of the trajectory's length),
:mod:`.pairs` (window paths, the symmetry pairs' gap and the search) and
:mod:`.analysis` (the whole analysis, its tables and the summary with the
rank's practical meaning). Every public name is importable from here.

See ``docs/observability.md`` for the method and the results on the paper's
scenarios.
"""

from .analysis import (
    OBSERVABILITY_COLUMNS,
    PAIR_COLUMNS,
    PRACTICAL_ALPHA,
    PRACTICAL_D_FRACTION,
    SUMMARY_COLUMNS,
    ObservabilityResult,
    ObserverObservability,
    analyse,
    analyse_observer,
    practical_observability,
    settings_for,
)
from .fisher import BLOCK_WINDOWS, FisherResult, block_fim, fisher_along, fisher_information, windowed_fim
from .lie import (
    CHUNK,
    ISOTROPIC_RTOL,
    LieMatrix,
    RankResult,
    check_alpha_dependence,
    derivative_symbol,
    exact_rank,
    input_derivatives,
    lie_matrix,
    rank_along,
    scaled_rank,
)
from .pairs import (
    BALL_PENALTY,
    FIXED_TOL,
    GAP_LIMIT,
    GRID_ALPHA,
    GRID_D,
    TIE_ATOL,
    TIE_RTOL,
    Pair,
    WindowPaths,
    _grid_starts,  # noqa: F401 (private, for the tests)
    _lowest_valid_distance,  # noqa: F401 (private, for the tests)
    angle_offset,
    gap_of,
    output_gap,
    search_pairs,
    search_window,
    stabiliser,
)

__all__ = [
    "BALL_PENALTY", "BLOCK_WINDOWS", "CHUNK", "FIXED_TOL", "ISOTROPIC_RTOL", "GAP_LIMIT", "TIE_ATOL", "TIE_RTOL",
    "GRID_ALPHA", "GRID_D", "OBSERVABILITY_COLUMNS", "PAIR_COLUMNS", "PRACTICAL_ALPHA", "PRACTICAL_D_FRACTION",
    "SUMMARY_COLUMNS",
    "FisherResult", "LieMatrix", "ObservabilityResult", "ObserverObservability", "Pair", "RankResult", "WindowPaths",
    "analyse", "analyse_observer", "angle_offset", "block_fim", "check_alpha_dependence", "derivative_symbol",
    "exact_rank", "fisher_along", "fisher_information", "gap_of", "input_derivatives", "lie_matrix", "output_gap",
    "practical_observability", "rank_along", "scaled_rank", "search_pairs", "search_window",
    "settings_for", "stabiliser", "windowed_fim",
]
