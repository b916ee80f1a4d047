"""Tensor-product cubic B-splines on uniform grids, with first derivatives.

The numeric sensor models are served from tables: a channel's values on a
uniform grid ``(x_i, y_j)``, interpolated by a tensor-product cubic spline.
This module fits and evaluates such splines without SciPy's FITPACK, for
two reasons: evaluation shares the 16 basis weights of a point between every
channel and both derivatives (one gather instead of nine FITPACK calls, the
difference between 50 ms and 150 ms at 10^5 states), and the fit is a fixed
linear map, cheap to apply and exactly reproducible.

The interpolant matches the data at every node, and its end conditions are
"not-a-knot" (the third derivative is continuous across the first and the
last interior node), so a cubic is reproduced exactly and the error is
``O(h^4)`` up to the edges of the table. For a uniform cubic B-spline with
coefficients ``c_k`` the jump of the third derivative at a knot is
proportional to the fourth difference of the coefficients around it, which
makes the end condition one row of the fit matrix.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

__all__ = ["UniformGrid", "BicubicSpline", "fit_matrix", "periodic_fit_matrix"]


@dataclass(frozen=True)
class UniformGrid:
    """``n + 1`` equally spaced nodes ``start + i * step``, i = 0..n."""

    start: float
    stop: float
    n: int

    @property
    def step(self) -> float:
        return (self.stop - self.start) / self.n

    @property
    def nodes(self) -> np.ndarray:
        return self.start + self.step * np.arange(self.n + 1, dtype=np.float64)

    @property
    def midpoints(self) -> np.ndarray:
        return self.start + self.step * (np.arange(self.n, dtype=np.float64) + 0.5)


@lru_cache(maxsize=32)
def fit_matrix(n: int) -> np.ndarray:
    """The ``(n + 3, n + 1)`` matrix mapping node values to B-spline coefficients.

    Unknowns ``c_{-1} .. c_{n+1}``; equations: interpolation at the ``n + 1``
    nodes, ``(c_{i-1} + 4 c_i + c_{i+1}) / 6 = f_i``, and not-a-knot at
    nodes 1 and ``n - 1``, ``c_{-1} - 4 c_0 + 6 c_1 - 4 c_2 + c_3 = 0`` and its
    mirror. Needs ``n >= 4`` (five nodes).
    """
    if n < 4:
        raise ValueError(f"a not-a-knot cubic spline needs at least 5 nodes, got {n + 1}")
    A = np.zeros((n + 3, n + 3))
    for i in range(n + 1):
        A[i, i:i + 3] = (1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0)
    A[n + 1, 0:5] = (1.0, -4.0, 6.0, -4.0, 1.0)
    A[n + 2, n - 2:n + 3] = (1.0, -4.0, 6.0, -4.0, 1.0)
    rhs = np.zeros((n + 3, n + 1))
    rhs[: n + 1] = np.eye(n + 1)
    out = np.linalg.solve(A, rhs)
    out.setflags(write=False)
    return out


@lru_cache(maxsize=32)
def periodic_fit_matrix(n: int) -> np.ndarray:
    """The ``(n + 3, n + 1)`` matrix mapping node values to periodic B-spline coefficients.

    The ``n + 1`` nodes span one period (the last node repeats the first,
    whose value is used). The ``n`` coefficients solve the cyclic system
    ``(c_{i-1} + 4 c_i + c_{i+1}) / 6 = f_i``; they are returned extended by
    one coefficient before and two after (``c_{n-1}, c_0 .. c_{n-1}, c_0,
    c_1``), so that evaluation indexes them exactly as in the open case.
    """
    if n < 3:
        raise ValueError(f"a periodic cubic spline needs at least 3 cells, got {n}")
    A = np.zeros((n, n))
    for i in range(n):
        A[i, (i - 1) % n] += 1.0 / 6.0
        A[i, i] += 4.0 / 6.0
        A[i, (i + 1) % n] += 1.0 / 6.0
    core = np.linalg.solve(A, np.eye(n))  # (n, n): coefficients from f_0..f_{n-1}
    order = [n - 1, *range(n), 0, 1]
    out = np.zeros((n + 3, n + 1))
    out[:, :n] = core[order]
    out.setflags(write=False)
    return out


def _weights(u: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cell index, the 4 basis weights and their derivatives (per unit of ``u``) at grid coordinates ``u``."""
    cell = np.clip(np.floor(u), 0, n - 1).astype(np.intp)
    t = u - cell
    s = 1.0 - t
    t2 = t * t
    w = np.stack([s * s * s, 3.0 * t2 * t - 6.0 * t2 + 4.0, -3.0 * t2 * t + 3.0 * t2 + 3.0 * t + 1.0, t2 * t]) / 6.0
    dw = np.stack([-s * s, 3.0 * t2 - 4.0 * t, -3.0 * t2 + 2.0 * t + 1.0, t2]) / 2.0
    return cell, w, dw


class BicubicSpline:
    """Interpolating tensor-product cubic spline of several channels on a uniform grid.

    Parameters
    ----------
    x, y : UniformGrid
        The two axes.
    values : ndarray, shape (x.n + 1, y.n + 1, m)
        Node values of ``m`` channels.
    periodic_y : bool
        ``y`` spans one period (its last node repeats the first): the spline
        is periodic in ``y`` and queries may lie anywhere in that period.
    """

    def __init__(self, x: UniformGrid, y: UniformGrid, values: np.ndarray, periodic_y: bool = False):
        values = np.asarray(values, dtype=np.float64)
        if values.ndim == 2:
            values = values[..., None]
        if values.shape[:2] != (x.n + 1, y.n + 1):
            raise ValueError(f"values have shape {values.shape[:2]}, the grid {(x.n + 1, y.n + 1)}")
        self.x, self.y = x, y
        self.m = values.shape[2]
        self.periodic_y = periodic_y
        Mx = fit_matrix(x.n)
        My = periodic_fit_matrix(y.n) if periodic_y else fit_matrix(y.n)
        # Two matrix products (not one three-operand einsum, which numpy
        # would evaluate naively at O(n^4) per channel).
        coef = np.einsum("ai,ijc->ajc", Mx, values)
        coef = np.einsum("ajc,bj->abc", coef, My)
        self._ny = y.n + 3
        # Channels first: one np.take per tap serves every channel at once.
        self._flat = np.ascontiguousarray(np.moveaxis(coef, -1, 0).reshape(self.m, -1))

    def __call__(self, xq, yq, derivatives: bool = True):
        """Values, and with ``derivatives`` the partial derivatives in x and y.

        Points outside the grid are extrapolated by the edge cells'
        polynomials (callers keep queries inside).

        Returns
        -------
        value : ndarray (m, N)
        d_dx, d_dy : ndarray (m, N), only with ``derivatives``
        """
        xq = np.asarray(xq, dtype=np.float64).ravel()
        yq = np.asarray(yq, dtype=np.float64).ravel()
        ix, wx, dwx = _weights((xq - self.x.start) / self.x.step, self.x.n)
        v = (yq - self.y.start) / self.y.step
        if self.periodic_y:
            v = np.mod(v, self.y.n)
        iy, wy, dwy = _weights(v, self.y.n)
        base = ix * self._ny + iy
        shape = (self.m, xq.size)
        value = np.zeros(shape)
        d_dx = np.zeros(shape) if derivatives else None
        d_dy = np.zeros(shape) if derivatives else None
        # Contract the y taps of each x row first (4 + 4 gathers' worth of
        # arithmetic instead of 16 products per output).
        for a in range(4):
            row = np.zeros(shape)
            row_dy = np.zeros(shape) if derivatives else None
            for b in range(4):
                taps = np.take(self._flat, base + (a * self._ny + b), axis=1)
                row += wy[b] * taps
                if derivatives:
                    row_dy += dwy[b] * taps
            value += wx[a] * row
            if derivatives:
                d_dx += dwx[a] * row
                d_dy += wx[a] * row_dy
        if not derivatives:
            return value
        return value, d_dx / self.x.step, d_dy / self.y.step  # type: ignore[operator]  # arrays with derivatives
