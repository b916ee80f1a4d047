"""Windowed Fisher information and Cramer-Rao bounds along a trajectory.

See :mod:`electroloc.observability` for the method. The windowed sums are
computed from cumulative sums, block by block, so that time and memory do
not depend on the window's length and memory does not depend on the
trajectory's length (:func:`fisher_along`).

**Why blocks.** The sensitivity of the output at ``t_k`` to ``alpha(t0)``
is ``ja_k = hd_k (A_k - A_0) + ha_k`` (:func:`fisher_information`), and a
cumulative sum has no per-window origin, so the windowed sum of
``ja^2`` is expanded about a fixed origin ``A_o``: with ``g = hd (A - A_o)
+ ha`` (the sensitivity to ``alpha`` at the origin's time) and ``s_i =
A_i - A_o``,

    sum ja^2 = sum g^2 - 2 s_i sum hd g + s_i^2 sum hd^2.

Rounding in that difference grows like ``s_i^2`` against the spread of
``A`` inside one window, and ``A`` (the integral of ``V sin(alpha)``) drifts
without bound along a long run: one origin for a whole trajectory of 10^6
samples would lose most of the digits. Each block of :data:`BLOCK_WINDOWS`
windows (at least four windows' length) therefore takes its own origin at
its middle and its own cumulative sums, so ``|s_i|`` never exceeds half a
block and a prefix sum never spans more than one block and one window:
the error stays at a few hundred ulps of the window's sums, at any length
(``tests/test_observability.py`` checks 10^6 samples against the direct
sum).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..motion import StepInputs, Trajectory, rk4_increment

if TYPE_CHECKING:  # pragma: no cover
    from ..sensor import SensorModel

#: Windows per block, or four windows' length if that is more: see the module docstring.
BLOCK_WINDOWS = 1024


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


def block_fim(hd: np.ndarray, ha: np.ndarray, transition: np.ndarray, window_steps: int) -> np.ndarray:
    """The FIM of every window that fits in a block of samples, from cumulative sums.

    Parameters
    ----------
    hd, ha : ndarray
        Whitened sensor Jacobian columns ``H[..., 0] / sigma`` (1/m) and
        ``H[..., 1] / sigma`` (1/rad), shape ``(L, m)``.
    transition : ndarray, m/rad
        ``ddelta_d/dalpha`` of the ``L - 1`` steps between the samples.
    window_steps : int
        Steps per window ``n``; the block holds ``L - n`` windows.

    Returns
    -------
    ndarray
        Shape ``(L - n, 3)``: ``F_dd`` (1/m^2), ``F_da`` (1/(m rad)),
        ``F_aa`` (1/rad^2) of the window starting at each sample, unscaled.
    """
    n = int(window_steps)
    L = hd.shape[0]
    A = np.concatenate([[0.0], np.cumsum(transition)])
    A -= A[(L - n) // 2]  # the origin mid-block keeps |s_i| at most half a block
    g = hd * A[:, None] + ha
    per_sample = np.stack([np.sum(hd * hd, axis=1), np.sum(hd * g, axis=1), np.sum(g * g, axis=1)], axis=1)
    prefix = np.concatenate([np.zeros((1, 3)), np.cumsum(per_sample, axis=0)])
    S = prefix[n + 1:] - prefix[: L - n]  # window sums, (L - n, 3)
    s = A[: L - n]
    f_dd = S[:, 0]
    f_da = S[:, 1] - s * S[:, 0]
    f_aa = S[:, 2] - 2.0 * s * S[:, 1] + s * s * S[:, 0]
    return np.stack([f_dd, f_da, f_aa], axis=1)


def _bounds(fim: np.ndarray, refs: np.ndarray, rank_tol: float) -> tuple[np.ndarray, ...]:
    """Eigenvalues (scaled) and CRBs (m, rad) of FIMs given as ``(W, 3)`` unscaled entries."""
    f_dd = fim[:, 0] * refs[0] ** 2
    f_da = fim[:, 1] * refs[0] * refs[1]
    f_aa = np.maximum(fim[:, 2], 0.0) * refs[1] ** 2  # a sum of squares: rounding must not make it negative
    mat = np.stack([np.stack([f_dd, f_da], -1), np.stack([f_da, f_aa], -1)], -2)
    eig, vec = np.linalg.eigh(mat)
    eig_min, eig_max = eig[:, 0], eig[:, 1]
    singular = ~(eig_min > rank_tol**2 * eig_max)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv_diag = np.einsum("wik,wk->wi", vec**2, 1.0 / np.where(singular[:, None], 1.0, eig))
    crb = np.sqrt(inv_diag) * refs[None, :]
    crb[singular] = np.inf
    return eig_min, eig_max, crb[:, 0], crb[:, 1]


def _block_windows(n_samples: int, window_steps: int, block_windows: int | None):
    """``(first, stop)`` of each block of windows: windows ``first..stop-1`` need samples ``first..stop-1+n``."""
    n = int(window_steps)
    per_block = max(4 * n, int(block_windows or BLOCK_WINDOWS))
    n_windows = n_samples - n
    return [(first, min(n_windows, first + per_block)) for first in range(0, max(n_windows, 0), per_block)]


def _blocks(
    n_samples: int, window_steps: int, fetch: Callable[[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]],
    refs: np.ndarray, rank_tol: float, block_windows: int | None = None,
) -> FisherResult:
    """Run :func:`block_fim` over consecutive blocks.

    ``fetch(lo, hi)`` gives ``(hd, ha, transition)`` of samples ``lo..hi-1``.
    """
    n = int(window_steps)
    out = [np.full(n_samples, np.nan) for _ in range(4)]
    for first, stop in _block_windows(n_samples, n, block_windows):
        hd, ha, transition = fetch(first, stop + n)
        values = _bounds(block_fim(hd, ha, transition, n), refs, rank_tol)
        for arr, part in zip(out, values):
            arr[first:stop] = part
    return FisherResult(*out)


def _array_fetch(
    H: np.ndarray, transition: np.ndarray, sigma: np.ndarray
) -> Callable[[int, int], tuple[np.ndarray, np.ndarray, np.ndarray]]:
    H = np.asarray(H, dtype=np.float64)
    transition = np.asarray(transition, dtype=np.float64)
    sigma = np.asarray(sigma, dtype=np.float64)

    def fetch(lo: int, hi: int):
        block = H[lo:hi]
        return block[:, :, 0] / sigma, block[:, :, 1] / sigma, transition[lo:hi - 1]

    return fetch


def windowed_fim(
    H: np.ndarray, transition: np.ndarray, sigma: np.ndarray, window_steps: int, block_windows: int | None = None
) -> np.ndarray:
    """The unscaled FIM entries ``(F_dd, F_da, F_aa)`` of every window, shape ``(N - n, 3)``.

    Arguments as in :func:`fisher_information` (1/m^2, 1/(m rad), 1/rad^2).
    """
    H = np.asarray(H, dtype=np.float64)
    n = int(window_steps)
    fetch = _array_fetch(H, transition, sigma)
    parts = [block_fim(*fetch(first, stop + n), n) for first, stop in _block_windows(H.shape[0], n, block_windows)]
    return np.concatenate(parts) if parts else np.zeros((0, 3))


def fisher_information(
    H: np.ndarray, transition: np.ndarray, sigma: np.ndarray, window_steps: int, refs: np.ndarray, rank_tol: float,
    block_windows: int | None = None,
) -> FisherResult:
    """Fisher information over sliding windows.

    For the window of ``n + 1`` samples starting at ``t0``,
    ``FIM = sum_k J_k^T R^-1 J_k`` with ``J_k = H_k [[1, A_k - A_0], [0, 1]]``,
    ``A`` the cumulative sum of the steps' ``ddelta_d/dalpha``: the steps'
    transition matrices are unipotent upper triangular, so their product
    from ``t0`` to ``t_k`` is that matrix.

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
    block_windows : int, optional
        Windows per block (default :data:`BLOCK_WINDOWS`; at least four
        windows' length is used).

    Returns
    -------
    FisherResult
    """
    H = np.asarray(H, dtype=np.float64)
    fetch = _array_fetch(H, transition, sigma)
    return _blocks(H.shape[0], window_steps, fetch, np.asarray(refs, dtype=np.float64), rank_tol, block_windows)


def fisher_along(
    model: SensorModel, params: Mapping[str, float], trajectory: Trajectory, steps: StepInputs, dt: float,
    sigma: np.ndarray, window_steps: int, refs: np.ndarray, rank_tol: float, block_windows: int | None = None,
) -> FisherResult:
    """:func:`fisher_information` along a trajectory, with the Jacobians and transitions made block by block.

    The same numbers as ``fisher_information(model.jacobian(d, alpha), rk4
    transitions, ...)``; but the sensor Jacobian, the RK4 transitions and
    their temporaries exist for one block at a time, so the memory beyond
    the four result arrays does not grow with the trajectory's length.

    Parameters
    ----------
    model, params
        The sensor and its parameters.
    trajectory : Trajectory
        The true trajectory (m, rad).
    steps : StepInputs
        Its RK4 steps' inputs.
    dt : float, s
        Step length.
    sigma, window_steps, refs, rank_tol, block_windows
        As in :func:`fisher_information`.

    Returns
    -------
    FisherResult
    """
    sigma = np.asarray(sigma, dtype=np.float64)
    sensor = model.bind(params)  # unchecked: the trajectory is already inside the domain

    def fetch(lo: int, hi: int):
        H = sensor.jacobian(trajectory.d[lo:hi], trajectory.alpha[lo:hi])
        _, _, transition = rk4_increment(trajectory.alpha[lo:hi - 1], steps.at(slice(lo, hi - 1)), dt, jacobian=True)
        return H[:, :, 0] / sigma, H[:, :, 1] / sigma, transition

    return _blocks(len(trajectory.t), window_steps, fetch, np.asarray(refs, dtype=np.float64), rank_tol, block_windows)
