"""The locomotion model, eq. (8), and the robot's pose in the world frame.

    d_dot     = -V cos(alpha)
    alpha_dot = psi_dot

The system is a cascade: ``alpha`` depends on the input alone, and ``d`` on
``alpha`` and the input. So the classical fourth-order Runge-Kutta step has
stages that depend on the state only through ``alpha`` at the start of the
step. :func:`rk4_increment` computes that step, with its derivative for the
EKF's covariance propagation, for any array of states. Because no stage
needs ``d``, a whole trajectory is integrated without a Python loop over
time (:func:`integrate`): the ``alpha`` increments are summed first, then the
``d`` increments evaluated at every step at once. This is exactly RK4
(global error O(dt^4)), not an approximation of it.

The world frame: the robot's centre is at ``(x, y)`` (m) and its axis, tail
to head, points at heading ``psi`` (rad, from the world x axis). With
``alpha`` measured the same way round as ``psi`` (``alpha_dot = psi_dot``),
the wall's normal, pointing from the robot to the wall, has the constant
world direction ``psi - alpha``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal, overload

import numpy as np

TWO_PI = 2.0 * math.pi


def wrap_angle(angle: Any) -> Any:
    """Wrap angles (rad) into ``(-pi, pi]``; arrays or Python floats.

    ``angle - 2 pi round(angle / 2 pi)`` (round half to even), with ``-pi``
    moved to ``pi`` so that the interval is half-open the same way for every
    caller, and ``-0.0`` returned as ``0.0``. Angles already inside come back
    bit for bit. The one angle wrapper of electroloc: filters, metrics,
    statistics and the observability analysis all use it.

    A non-finite angle (NaN, or infinite) has no wrapped value: it comes
    back as NaN, for floats as for arrays, so that a filter's health check
    flags the run as diverged instead of the wrapper raising.
    """
    if isinstance(angle, float):
        if not math.isfinite(angle):
            return math.nan
        out = angle - TWO_PI * round(angle / TWO_PI)
        return (out + TWO_PI if out <= -math.pi else out) + 0.0
    a = np.asarray(angle, dtype=np.float64)
    wrapped = a - TWO_PI * np.rint(a / TWO_PI)
    return np.where(wrapped <= -math.pi, wrapped + TWO_PI, wrapped) + 0.0


@dataclass(frozen=True)
class StepInputs:
    """The inputs RK4 samples over one step of length ``dt``.

    Each field is an array (one value per step, or broadcastable), or a
    float for one step (an online filter's, :meth:`StepTables.one
    <electroloc.observers.base.StepTables.one>`): the speed
    ``V`` (m/s) and yaw rate ``psi_dot`` (rad/s) at the start, the middle and
    the end of the step.
    """

    V0: Any
    Vh: Any
    V1: Any
    w0: Any
    wh: Any
    w1: Any

    @classmethod
    def sample(cls, inputs, t0: np.ndarray, dt: float) -> StepInputs:
        """Sample ``inputs(t) -> (V, psi_dot)`` at ``t0``, ``t0 + dt/2`` and ``t0 + dt``."""
        V0, w0 = inputs(t0)
        Vh, wh = inputs(t0 + dt / 2)
        V1, w1 = inputs(t0 + dt)
        return cls(V0, Vh, V1, w0, wh, w1)

    def at(self, index) -> StepInputs:
        """The inputs of step(s) ``index``."""
        return StepInputs(*(np.asarray(getattr(self, f))[index] for f in ("V0", "Vh", "V1", "w0", "wh", "w1")))


@overload
def rk4_increment(
    alpha: np.ndarray | float, u: StepInputs, dt: float | np.ndarray, jacobian: Literal[True] = True
) -> tuple[Any, Any, Any]: ...


@overload
def rk4_increment(
    alpha: np.ndarray | float, u: StepInputs, dt: float | np.ndarray, jacobian: Literal[False]
) -> tuple[Any, Any, None]: ...


def rk4_increment(
    alpha: np.ndarray | float, u: StepInputs, dt: float | np.ndarray, jacobian: bool = True
) -> tuple[Any, Any, Any]:
    """One classical RK4 step of eq. (8).

    Parameters
    ----------
    alpha : array_like or float, rad
        Angle at the start of the step. A Python float (with float inputs
        and ``dt``) computes one step in floats, equal bit for bit to the
        same step of an array call.
    u : StepInputs
        Inputs at the start, middle and end of the step.
    dt : float or ndarray, s
        Step length (one per step, broadcast against ``alpha``).
    jacobian : bool
        Also return the derivative (skipped by the simulator, for speed).

    Returns
    -------
    delta_d : ndarray, m
        Increment of ``d`` over the step.
    delta_alpha : ndarray, rad
        Increment of ``alpha`` (Simpson's rule on ``psi_dot``).
    ddelta_d_dalpha : ndarray, m/rad
        Derivative of ``delta_d`` with respect to the starting ``alpha``:
        the only non-trivial entry of the step's state-transition Jacobian
        ``F = [[1, ddelta_d_dalpha], [0, 1]]``; ``None`` when not asked for.
    """
    if isinstance(alpha, float):
        # One step in Python floats (an online filter's step): the same
        # expressions, and numpy's cos and sin, so that every number equals,
        # bit for bit, that step's entry of the vectorised call (+, -, *, /
        # are IEEE operations either way; ``math.cos`` may differ from
        # ``np.cos`` in the last bit on some platforms).
        cos: Any = _cos1
        sin: Any = _sin1
        zero: Any = 0.0
    else:
        alpha = np.asarray(alpha, dtype=np.float64)
        cos, sin, zero = np.cos, np.sin, np.zeros_like(alpha)
    # Stage angles: alpha + c_i, with c_i independent of the state.
    c2 = dt / 2 * u.w0
    c3 = dt / 2 * u.wh
    c4 = dt * u.wh
    a1, a2, a3, a4 = alpha, alpha + c2, alpha + c3, alpha + c4
    delta_d = -dt / 6 * (u.V0 * cos(a1) + 2 * u.Vh * cos(a2) + 2 * u.Vh * cos(a3) + u.V1 * cos(a4))
    ddelta = None
    if jacobian:
        ddelta = dt / 6 * (u.V0 * sin(a1) + 2 * u.Vh * sin(a2) + 2 * u.Vh * sin(a3) + u.V1 * sin(a4))
    delta_alpha = dt / 6 * (u.w0 + 4 * u.wh + u.w1) + zero
    return delta_d, delta_alpha, ddelta


def _cos1(x: float) -> float:
    return float(np.cos(x))


def _sin1(x: float) -> float:
    return float(np.sin(x))


@dataclass(frozen=True)
class Trajectory:
    """A true trajectory sampled every ``dt``.

    All arrays have one entry per sample time ``t`` (s): the state ``d``
    (m) and ``alpha`` (rad, not wrapped, so that it is continuous), the pose
    ``x``, ``y`` (m) and ``psi`` (rad, not wrapped), and the inputs ``V``
    (m/s) and ``psi_dot`` (rad/s) at those times. ``wall_normal`` (rad) is
    the world direction from the robot towards the wall and ``wall_point``
    the foot of the perpendicular from the initial position to the wall.
    """

    t: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    x: np.ndarray
    y: np.ndarray
    psi: np.ndarray
    V: np.ndarray
    psi_dot: np.ndarray
    wall_normal: float
    wall_point: tuple[float, float]


def integrate(
    inputs,
    t: np.ndarray,
    d0: float,
    alpha0: float,
    pose0: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> Trajectory:
    """Integrate eq. (8) and the world pose over the sample times ``t``.

    Parameters
    ----------
    inputs : callable
        ``inputs(t) -> (V, psi_dot)`` for an array of times, in m/s and rad/s.
    t : ndarray, s
        Equally spaced sample times starting at 0.
    d0 : float, m
        Initial distance from the dipole's centre to the wall.
    alpha0 : float, rad
        Initial angle between the robot's axis and the wall normal.
    pose0 : (x, y, psi), (m, m, rad)
        Initial pose in the world frame.

    Returns
    -------
    Trajectory
    """
    t = np.asarray(t, dtype=np.float64)
    dt = float(t[1] - t[0])
    x0, y0, psi0 = (float(v) for v in pose0)
    u = StepInputs.sample(inputs, t[:-1], dt)

    _, delta_alpha, _ = rk4_increment(np.full(len(t) - 1, alpha0), u, dt, jacobian=False)
    alpha = alpha0 + np.concatenate([[0.0], np.cumsum(delta_alpha)])
    delta_d, _, _ = rk4_increment(alpha[:-1], u, dt, jacobian=False)
    d = d0 + np.concatenate([[0.0], np.cumsum(delta_d)])

    # The pose obeys the same cascade: psi_dot = psi_dot, and x, y follow from
    # V cos / V sin of psi, which are d's equation with a shifted angle:
    # x_dot = V cos(psi) = -V cos(psi + pi), y_dot = V sin(psi) = -V cos(psi + pi/2).
    psi = psi0 + (alpha - alpha0)
    dx, _, _ = rk4_increment(psi[:-1] + np.pi, u, dt, jacobian=False)
    dy, _, _ = rk4_increment(psi[:-1] + np.pi / 2, u, dt, jacobian=False)
    x = x0 + np.concatenate([[0.0], np.cumsum(dx)])
    y = y0 + np.concatenate([[0.0], np.cumsum(dy)])

    V, w = inputs(t)
    normal = psi0 - alpha0
    wall_point = (x0 + d0 * np.cos(normal), y0 + d0 * np.sin(normal))
    return Trajectory(t, d, alpha, x, y, psi, np.asarray(V, float), np.asarray(w, float), float(normal), wall_point)


def closed_form_constant(
    t: np.ndarray, d0: float, alpha0: float, V: float, psi_dot: float
) -> tuple[np.ndarray, np.ndarray]:
    """Exact solution of eq. (8) for constant inputs, for tests and checks.

    Returns ``(d, alpha)`` at times ``t`` (s).
    """
    t = np.asarray(t, dtype=np.float64)
    alpha = alpha0 + psi_dot * t
    if psi_dot == 0.0:
        d = d0 - V * np.cos(alpha0) * t
    else:
        d = d0 - V / psi_dot * (np.sin(alpha) - np.sin(alpha0))
    return d, alpha
