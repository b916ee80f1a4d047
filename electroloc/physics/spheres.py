"""Conducting spheres at fixed potentials in water beside a plane wall: a spectral solver.

The problem
-----------
Spheres ``j`` of radius ``R_j`` (m), centred at ``c_j``, are perfect
conductors held at potentials ``V_j`` (V) in water of conductivity
``gamma`` (S/m); the potential vanishes at infinity. A plane wall bounds
the water; a wall of conductivity ``gamma_w`` acts, exactly, through the
mirror images of every source scaled by the reflection coefficient
``k = (gamma - gamma_w) / (gamma + gamma_w)`` (``+1`` insulator, ``-1``
perfect conductor, ``0`` no wall): in the water,

    phi(x) = sum_j [ phi_j(x) + k phi_j(P x) ],

with ``P`` the reflection in the wall's plane and ``phi_j`` the potential
radiated by sphere ``j``'s surface charge. The currents are ``gamma`` times
the flux of ``E = -grad phi`` through the spheres' surfaces.

The method (multipole Galerkin)
-------------------------------
Each ``phi_j`` is expanded in irregular solid harmonics about ``c_j``,

    phi_j(x) = sum_{l <= n} sum_{m} a_jlm (R_j / r)^(l+1) Y_lm(theta, phi),

up to degree ``n`` (the resolution). ``Y_lm`` are real, orthonormal
spherical harmonics in a frame ``(e1, e2, e3)`` shared by all spheres, with
polar axis ``e3``. Every centre lies in the plane ``e2 = 0`` and the wall's
normal is perpendicular to ``e2``, so the solution is even under
``e2 -> -e2`` and only the ``cos(m phi)`` harmonics occur:
``(n + 1)(n + 2) / 2`` unknowns per sphere.

The boundary condition ``phi = V_j`` on sphere ``j`` is imposed in the
Galerkin sense: projected on every ``Y_lm`` of degree ``<= n`` by a product
quadrature (Gauss-Legendre in ``cos theta``, the midpoint rule in ``phi``),
exact for the band-limited part. On its own surface sphere ``j``'s
expansion is the identity block; every other source (the other spheres and
all images) is regular inside sphere ``j`` and is evaluated at the
quadrature nodes. The system is square and dense, ``S (n+1)(n+2)/2`` rows.

Currents from the coefficients alone. Near sphere ``j`` write
``phi = phi_j + phi_ext`` with ``phi_ext`` regular inside the sphere,
``phi_ext = sum b_lm (r/R)^l Y_lm``. The boundary condition gives
``b_lm = -a_lm`` for ``l >= 1``, so the outward normal field on the surface is

    E_r = (1 / R) sum_lm (2 l + 1) a_lm Y_lm,

a function of sphere ``j``'s own coefficients only. Hence the total current
leaving the sphere is ``gamma R sqrt(4 pi) a_00`` and the current through the
hemisphere ``e3 > 0`` minus that through ``e3 < 0`` is

    gamma R sum_{l odd} (2 l + 1) a_l0 sqrt((2 l + 1) / 4 pi) 4 pi int_0^1 P_l(x) dx,

both exact for the computed coefficients: no quadrature of the field.

Convergence is spectral: the error falls geometrically with ``n``, at a
rate set by the nearest other source (for a sphere at gap ``g`` from the
wall, its own image, ``R / (R + 2 g)`` per degree or faster).
:func:`dipole_currents_converged` raises ``n`` until two resolutions agree
to a tolerance and returns the difference as the error estimate.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from typing import TYPE_CHECKING

import numpy as np

from electroloc.errors import DomainError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = [
    "DipoleCurrents",
    "SphereSolution",
    "Wall",
    "dipole_currents",
    "dipole_currents_converged",
    "n_coefficients",
    "solve_spheres",
]

SQRT_4PI = math.sqrt(4.0 * math.pi)


def n_coefficients(degree: int) -> int:
    """Unknowns per sphere at ``degree``: the ``cos(m phi)`` harmonics, ``(n+1)(n+2)/2``."""
    return (degree + 1) * (degree + 2) // 2


@cache
def _harmonic_index(degree: int) -> tuple[np.ndarray, np.ndarray]:
    """``(l, m)`` of each coefficient, ordered by ``l`` then ``m``."""
    ls = [l for l in range(degree + 1) for _ in range(l + 1)]
    ms = [m for l in range(degree + 1) for m in range(l + 1)]
    return np.array(ls), np.array(ms)


def _normalised_legendre(x: np.ndarray, degree: int) -> np.ndarray:
    """``N_lm P_l^m(x)`` for ``0 <= m <= l <= degree``, shape ``(n_coefficients, len(x))``.

    The normalisation makes ``N_lm P_l^m(cos theta) cos(m phi)`` orthonormal
    on the unit sphere (no Condon-Shortley phase). Computed with the
    standard stable recurrences of fully normalised Legendre functions,
    written straight into the output rows (ordered by ``l``, then ``m``).
    """
    x = np.asarray(x, dtype=np.float64)
    sin = np.sqrt(np.maximum(0.0, 1.0 - x * x))
    out = np.empty((n_coefficients(degree), x.size))

    def row(l: int, m: int) -> int:
        return l * (l + 1) // 2 + m

    diag = np.full(x.shape, 1.0 / SQRT_4PI)
    for m in range(degree + 1):
        if m >= 1:
            factor = math.sqrt((2 * m + 1) / (2 * m)) * (math.sqrt(2.0) if m == 1 else 1.0)
            diag = factor * sin * diag
        out[row(m, m)] = diag
        if m + 1 <= degree:
            out[row(m + 1, m)] = math.sqrt(2 * m + 3) * x * diag
        for l in range(m + 2, degree + 1):
            a = math.sqrt((4 * l * l - 1) / (l * l - m * m))
            b = math.sqrt(((l - 1) ** 2 - m * m) / (4 * (l - 1) ** 2 - 1))
            out[row(l, m)] = a * (x * out[row(l - 1, m)] - b * out[row(l - 2, m)])
    return out


def _basis(points: np.ndarray, centre: np.ndarray, radius: float, frame: np.ndarray, degree: int) -> np.ndarray:
    """Irregular solid harmonics ``(R/r)^(l+1) Y_lm`` of one sphere at ``points`` (M, 3): shape ``(M, P)``."""
    local = (points - centre) @ frame.T
    r = np.sqrt(np.sum(local * local, axis=1))
    cos_theta = local[:, 2] / r
    phi = np.arctan2(local[:, 1], local[:, 0])
    legendre = _normalised_legendre(cos_theta, degree)
    ls, ms = _harmonic_index(degree)
    # One power per degree and one cosine per order, then gathered: no
    # transcendental function is evaluated per (coefficient, point).
    ratio = radius / r
    powers = np.empty((degree + 1, len(r)))
    powers[0] = ratio
    for l in range(1, degree + 1):
        powers[l] = powers[l - 1] * ratio
    cosines = np.cos(np.arange(degree + 1)[:, None] * phi[None, :])
    legendre *= powers[ls]
    legendre *= cosines[ms]
    return legendre.T


#: Coupling entries below this fraction of the leading one are not computed.
COUPLING_CUTOFF = 1e-18


def _coupling_degree(source_radius: float, target_radius: float, distance: float, degree: int) -> int:
    """The source degree beyond which a block's entries are below :data:`COUPLING_CUTOFF`.

    The coupling of source degree ``l`` to the target sphere falls like
    ``rho**l`` with ``rho = R_source / (D - R_target)`` for centres ``D``
    apart (the source's field at the target's far side); a distant
    sphere (the other pole, 20 radii away, or its image) needs a dozen
    degrees where the wall's own image near contact needs them all.
    Dropping the rest changes no digit of the result.
    """
    gap = distance - target_radius
    if gap <= 0:
        return degree
    rho = source_radius / gap
    if rho >= 0.5:
        return degree
    return int(min(degree, max(1, math.ceil(math.log(COUPLING_CUTOFF) / math.log(rho)))))


@dataclass(frozen=True)
class _Quadrature:
    directions: np.ndarray  # (M, 3) unit vectors in the local frame
    weights: np.ndarray  # (M,)
    projector: np.ndarray  # (P, M): Y_lm(node) * weight


_QUADRATURES: dict[int, _Quadrature] = {}


def _quadrature(degree: int) -> _Quadrature:
    """Product rule exact for the Galerkin products of degree ``<= 2 degree + 3`` (even in ``phi``)."""
    if degree not in _QUADRATURES:
        n_theta = degree + 2
        x, w = np.polynomial.legendre.leggauss(n_theta)
        # Even in phi: the midpoint rule on [0, pi] with doubled weights equals
        # the midpoint rule on [0, 2 pi) with 2 n_phi nodes, exact for
        # trigonometric polynomials of degree < 2 n_phi.
        n_phi = degree + 2
        phi = (np.arange(n_phi) + 0.5) * math.pi / n_phi
        X, PHI = np.meshgrid(x, phi, indexing="ij")
        weights = (w[:, None] * np.full(n_phi, 2.0 * math.pi / n_phi)[None, :]).ravel()
        sin = np.sqrt(1.0 - X * X)
        directions = np.stack([sin * np.cos(PHI), sin * np.sin(PHI), X], axis=-1).reshape(-1, 3)
        own = _basis(directions, np.zeros(3), 1.0, np.eye(3), degree)
        _QUADRATURES[degree] = _Quadrature(directions, weights, (own * weights[:, None]).T)
    return _QUADRATURES[degree]


def _hemisphere_weights(degree: int) -> np.ndarray:
    """Per coefficient: its contribution to (upper minus lower hemisphere) flux, per ``gamma R``."""
    ls, ms = _harmonic_index(degree)
    p_at_zero = np.zeros(degree + 3)
    p_at_zero[0] = 1.0
    for l in range(0, degree + 1, 2):
        p_at_zero[l + 2] = -(l + 1) / (l + 2) * p_at_zero[l]
    out = np.zeros(len(ls))
    for i, (l, m) in enumerate(zip(ls, ms)):
        if m == 0 and l % 2 == 1:
            half_integral = (p_at_zero[l - 1] - p_at_zero[l + 1]) / (2 * l + 1)  # int_0^1 P_l
            out[i] = (2 * l + 1) * math.sqrt((2 * l + 1) / (4 * math.pi)) * 4 * math.pi * half_integral
    return out


@dataclass(frozen=True)
class Wall:
    """A plane wall: a point on it (m), its unit normal, and the reflection coefficient ``k`` (-1..1)."""

    point: tuple[float, float, float]
    normal: tuple[float, float, float]
    reflection: float

    def mirror(self, points: np.ndarray) -> np.ndarray:
        """The mirror images of ``points`` (M, 3) in the wall's plane."""
        n = np.asarray(self.normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        offset = (points - np.asarray(self.point, dtype=np.float64)) @ n
        return points - 2.0 * offset[:, None] * n[None, :]


@dataclass(frozen=True)
class SphereSolution:
    """The solved multipole coefficients (V) of every sphere.

    Attributes
    ----------
    coefficients : ndarray, shape (S, P)
        ``a_jlm`` ordered by degree ``l`` then order ``m``.
    radii : ndarray (S,), m
    potentials : ndarray (S,), V
        The spheres' potentials (solved for, when floating).
    degree : int
    """

    coefficients: np.ndarray
    radii: np.ndarray
    potentials: np.ndarray
    degree: int

    def total_current(self, conductivity: float) -> np.ndarray:
        """Current (A) leaving each sphere into the water."""
        return conductivity * self.radii * SQRT_4PI * self.coefficients[:, 0]

    def hemisphere_difference(self, conductivity: float) -> np.ndarray:
        """Current (A) leaving through each sphere's ``e3 > 0`` half minus its ``e3 < 0`` half."""
        return conductivity * self.radii * (self.coefficients @ _hemisphere_weights(self.degree))


def _check_geometry(centres: np.ndarray, radii: np.ndarray, wall: Wall | None) -> None:
    """Raise :class:`DomainError` unless the spheres are disjoint and all in the water, clear of the wall.

    Without this the solver returns numbers for impossible geometries: the
    Galerkin system stays solvable, and a sphere beyond the wall simply sees
    its own image inside the water, so the answer looks converged.
    """
    for i in range(len(centres)):
        for j in range(i):
            if np.linalg.norm(centres[i] - centres[j]) <= radii[i] + radii[j]:
                raise DomainError(f"spheres {j} and {i} touch or overlap")
    if wall is None or wall.reflection == 0.0:
        return
    normal = np.asarray(wall.normal, dtype=np.float64)
    signed = (centres - np.asarray(wall.point, dtype=np.float64)) @ (normal / np.linalg.norm(normal))
    if np.any(np.abs(signed) <= radii):
        raise DomainError(f"sphere {int(np.argmax(np.abs(signed) <= radii))} touches or crosses the wall")
    if np.any(signed > 0) and np.any(signed < 0):
        raise DomainError("the spheres are on both sides of the wall: the water must hold them all")


def solve_spheres(
    centres: ArrayLike,
    radii: ArrayLike,
    frame: np.ndarray,
    degree: int,
    *,
    potentials: ArrayLike | None = None,
    differences: ArrayLike | None = None,
    wall: Wall | None = None,
) -> SphereSolution:
    """Solve for the surface charges of conducting spheres (see the module docstring).

    Parameters
    ----------
    centres : (S, 3), m
        Sphere centres; all must lie in the plane through the origin
        perpendicular to ``frame[1]``.
    radii : (S,), m
    frame : ndarray (3, 3)
        Orthonormal rows ``e1, e2, e3``; harmonics have polar axis ``e3``.
    degree : int
        Highest multipole degree ``n`` (>= 1), the resolution.
    potentials : (S,), V, optional
        Fixed potentials of the spheres.
    differences : (S,), V, optional
        Instead of ``potentials``: the potentials up to a common floating
        offset, which is solved for so that the net current is zero (an
        isolated, battery-driven electrode set).
    wall : Wall, optional
        Its normal must be perpendicular to ``e2``.

    Returns
    -------
    SphereSolution

    Raises
    ------
    DomainError
        Two spheres touch or overlap, or (with a reflecting wall) a sphere
        touches or crosses the wall, or the spheres are on both sides of it.
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    radii = np.broadcast_to(np.asarray(radii, dtype=np.float64), (len(centres),)).copy()
    frame = np.asarray(frame, dtype=np.float64)
    if (potentials is None) == (differences is None):
        raise ValueError("give exactly one of potentials and differences")
    if degree < 1:
        raise ValueError(f"degree must be >= 1, got {degree}")
    if np.any(np.abs(centres @ frame[1]) > 1e-9 * (1.0 + np.abs(centres).max())):
        raise ValueError("every centre must lie in the plane perpendicular to frame[1] (the symmetry plane)")
    if wall is not None and abs(float(np.dot(wall.normal, frame[1]))) > 1e-12:
        raise ValueError("the wall's normal must be perpendicular to frame[1] (the symmetry plane)")
    _check_geometry(centres, radii, wall)
    S = len(centres)
    quad = _quadrature(degree)
    P = quad.projector.shape[0]
    A = np.zeros((S * P, S * P))
    for j in range(S):
        nodes = centres[j] + radii[j] * (quad.directions @ frame)
        A[j * P:(j + 1) * P, j * P:(j + 1) * P] += np.eye(P)
        mirrored = wall.mirror(nodes) if wall is not None and wall.reflection != 0.0 else None
        for i in range(S):
            sources = []
            if i != j:
                sources.append((1.0, nodes, centres[i]))
            if mirrored is not None and wall is not None:  # (mirrored implies a wall)
                # k phi_i(P x) is the field of sphere i's image, centred at P c_i.
                sources.append((wall.reflection, mirrored, wall.mirror(centres[i:i + 1])[0]))
            for factor, points, seen_from in sources:
                n_source = _coupling_degree(radii[i], radii[j], float(np.linalg.norm(seen_from - centres[j])), degree)
                cols = n_coefficients(n_source)
                block = _basis(points, centres[i], radii[i], frame, n_source)
                A[j * P:(j + 1) * P, i * P:i * P + cols] += factor * (quad.projector @ block)
    rhs = np.zeros(S * P)
    if potentials is not None:
        volts = np.asarray(potentials, dtype=np.float64)
        rhs[::P] = volts * SQRT_4PI
        coefficients = np.linalg.solve(A, rhs)
    else:
        volts = np.asarray(differences, dtype=np.float64)
        full = np.zeros((S * P + 1, S * P + 1))
        full[:S * P, :S * P] = A
        full[np.arange(S) * P, -1] = -SQRT_4PI  # the common offset enters every l = 0 row
        full[-1, np.arange(S) * P] = radii  # zero net current: sum_j R_j a_j00 = 0
        rhs[::P] = volts * SQRT_4PI
        solution = np.linalg.solve(full, np.append(rhs, 0.0))
        coefficients = solution[:-1]
        volts = volts + solution[-1]
    return SphereSolution(coefficients.reshape(S, P), radii, np.asarray(volts, dtype=np.float64), degree)


@dataclass(frozen=True)
class DipoleCurrents:
    """The measured currents of the two-sphere sensor at one state.

    Attributes
    ----------
    I : float, A
        The current entering the head sphere (and leaving the tail).
    dI_front : float, A
        ``I_fr - I_fl``: current entering the head through its right
        hemisphere minus through its left one.
    dI_rear : float, A
        ``I_rr - I_rl``: current leaving the tail through its right
        hemisphere minus through its left one.
    error : float, A
        Estimated discretisation error, the largest change of any channel
        between the two resolutions compared.
    degree : int
        The multipole degree of the values returned.
    """

    I: float
    dI_front: float
    dI_rear: float
    error: float
    degree: int

    def channels(self) -> tuple[float, float, float]:
        return (self.I, self.dI_front, self.dI_rear)


def _dipole_geometry(d: float, alpha: float, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Centres (head, tail) and the frame ``(axis, up, right)`` for the state ``(d, alpha)``.

    The robot's centre is the origin, the wall the plane ``x = d`` (normal
    ``+x``), the robot swims in the horizontal plane ``z = 0``. Its axis, tail
    to head, is ``(cos alpha, sin alpha, 0)``; its right is axis x up, so a
    positive ``alpha`` puts the wall on the robot's right.
    """
    axis = np.array([math.cos(alpha), math.sin(alpha), 0.0])
    up = np.array([0.0, 0.0, 1.0])
    right = np.cross(axis, up)
    centres = np.stack([0.5 * spacing * axis, -0.5 * spacing * axis])
    return centres, np.stack([axis, up, right])


def dipole_currents(
    d: float,
    alpha: float,
    *,
    conductivity: float,
    tension: float,
    radius: float,
    spacing: float,
    wall_reflection: float,
    degree: int,
) -> tuple[float, float, float]:
    """``(I, dI_front, dI_rear)`` (A) of the dipole at ``(d, alpha)`` at one resolution.

    The tail is held ``tension`` volts above the head, the pair floats (no
    net current), and the wall is the plane at distance ``d`` from the
    dipole's centre. ``d = inf`` or ``wall_reflection = 0`` is free space.

    Raises
    ------
    DomainError
        ``d`` is not ``+inf`` and ``(d, alpha)`` is outside the sensor's domain:
        the nearer sphere's gap to the wall, ``d - (L/2)|cos(alpha)| - R``, is
        not positive (this includes ``d <= 0``, a wall behind the centre).
    """
    if math.isnan(d) or not math.isfinite(alpha):
        raise ValueError(f"d and alpha must be numbers (alpha finite), got d = {d}, alpha = {alpha}")
    if d != math.inf and not d - 0.5 * spacing * abs(math.cos(alpha)) - radius > 0.0:
        raise DomainError(
            f"d = {d:.6g} m, alpha = {alpha:.6g} rad puts a sphere at or beyond the wall "
            f"(gap d - (L/2)|cos(alpha)| - R must be > 0)"
        )
    centres, frame = _dipole_geometry(d, alpha, spacing)
    wall = None
    if math.isfinite(d) and wall_reflection != 0.0:
        wall = Wall((d, 0.0, 0.0), (1.0, 0.0, 0.0), wall_reflection)
    sol = solve_spheres(centres, radius, frame, degree, differences=(-0.5 * tension, 0.5 * tension), wall=wall)
    total = sol.total_current(conductivity)
    halves = sol.hemisphere_difference(conductivity)
    # Head: current enters (so minus the outflow difference); tail: it leaves.
    return float(total[1]), float(-halves[0]), float(halves[1])


def _starting_degree(d: float, alpha: float, radius: float, spacing: float, tol: float) -> int:
    """A degree that should nearly reach ``tol``: where the search of :func:`dipole_currents_converged` starts.

    For two spheres of radius ``R`` with centres ``2 h`` apart (a pole and
    its image, ``h = gap + R``) the bispherical parameter ``u`` with
    ``cosh u = h / R`` sets the rate: the total current converges like
    ``exp(-2 u)`` per degree (verified against the bispherical series in
    tests/test_solver.py) and the hemisphere differences, whose split is
    not smooth, more slowly. The start uses the faster rate of the nearer
    pair (the pole and its image, or the two poles ``L`` apart), so it is
    optimistic: the loop then raises the degree until two resolutions agree.
    """
    u = math.acosh(max(spacing / (2.0 * radius), 1.0 + 1e-12))
    if math.isfinite(d):
        gap = d - 0.5 * spacing * abs(math.cos(alpha)) - radius
        if gap > 0:
            u = min(u, math.acosh(1.0 + gap / radius))
    return int(min(max(math.ceil(-math.log(tol) / (2.0 * max(u, 1e-3))), 4), 200))


def dipole_currents_converged(
    d: float,
    alpha: float,
    *,
    conductivity: float,
    tension: float,
    radius: float,
    spacing: float,
    wall_reflection: float,
    tolerance: float,
    max_degree: int,
    step: int = 4,
) -> DipoleCurrents:
    """The dipole's currents to a relative ``tolerance`` of the free current, with the error estimate.

    Starting from a degree estimated from the geometry, solves at ``n`` and
    ``n + step`` and raises ``n`` by ``step`` until the largest channel
    difference is at most ``tolerance * 2 pi gamma R e``. Returns the
    ``n + step`` values (the finer ones) and that difference as their
    error estimate (conservative: the finer values are the better ones).

    Raises
    ------
    ValueError
        ``max_degree`` is reached first; the message gives the error reached.
    DomainError
        ``(d, alpha)`` puts a sphere at or beyond the wall (see :func:`dipole_currents`).
    """
    scale = 2.0 * math.pi * conductivity * radius * tension
    kwargs = dict(conductivity=conductivity, tension=tension, radius=radius, spacing=spacing,
                  wall_reflection=wall_reflection)
    n = min(_starting_degree(d, alpha, radius, spacing, tolerance), max(1, max_degree - step))
    coarse = np.array(dipole_currents(d, alpha, degree=n, **kwargs))
    while True:
        fine = np.array(dipole_currents(d, alpha, degree=n + step, **kwargs))
        error = float(np.max(np.abs(fine - coarse)))
        if error <= tolerance * scale:
            return DipoleCurrents(float(fine[0]), float(fine[1]), float(fine[2]), error, n + step)
        if n + 2 * step > max_degree:
            raise ValueError(
                f"the multipole solver reached degree {n + step} (max_degree {max_degree}) at d = {d:.4g} m, "
                f"alpha = {alpha:.4g} rad with an estimated error of {error / scale:.2g} of the free current, "
                f"above the tolerance {tolerance:g}"
            )
        n += step
        coarse = fine
