"""The multipole solver (:mod:`electroloc.physics.spheres`) against results derived without it.

No expected value here comes from the solver. The references are:

* an isolated sphere: ``I = 4 pi gamma R V``;
* two equal spheres at ``+-V/2`` and a sphere beside a plane wall: the
  capacitance-coefficient series of bispherical coordinates (the ``sinh``
  series), which this module first checks against a direct sum of Kelvin
  image charges written here;
* the sensor dipole beside the wall: a second solver written here with a
  different method (charge simulation, also called the method of
  fundamental solutions): point sources inside each sphere, collocation on
  the surfaces, the wall by images, and the hemisphere currents by surface
  quadrature of ``gamma E.n``;
* the paper's first-order model (eqs. 6 and 7, as the four-hemispheres
  plugin writes them), for signs and for how its error scales with ``R/L``.

Units: SI throughout (m, rad, V, S/m, A).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
from scipy.spatial.distance import cdist

from electroloc import DomainError, load_sensor
from electroloc.physics.spheres import Wall, dipole_currents, dipole_currents_converged, solve_spheres

GAMMA = 0.01  # S/m, the paper's water
TENSION = 1.0  # V
RADIUS = 0.05  # m
SPACING = 1.0  # m
#: The natural current scale, 2 pi gamma R e (A): every tolerance on a current is a multiple of it.
SCALE = 2 * math.pi * GAMMA * RADIUS * TENSION
SENSOR = dict(conductivity=GAMMA, tension=TENSION, radius=RADIUS, spacing=SPACING)
#: Frame with the line of centres (or the wall's normal) along e1, the polar axis e3 across it: as the dipole uses.
ACROSS = np.eye(3)
#: Frame with the polar axis e3 along x: the two-sphere and sphere-plane problems are then axisymmetric.
ALONG = np.eye(3)[[1, 2, 0]]
#: Frame with the polar axis tilted 0.7 rad from x in the x-z plane (y stays e2, the symmetry axis).
TILTED = np.array([[math.cos(0.7), 0.0, -math.sin(0.7)], [0.0, 1.0, 0.0], [math.sin(0.7), 0.0, math.cos(0.7)]])


# ------------------------------------------------------------ closed forms
def sphere_plane_series(a: float, h: float, k: float) -> float:
    """``I / (gamma V)`` (m) of a sphere at potential ``V``, centre ``h`` from a plane of reflection ``k``.

    The sphere's charge is a sequence of Kelvin images (below); their sum is
    the capacitance-coefficient series of bispherical coordinates
    (W. R. Smythe, *Static and Dynamic Electricity*, the sphere-plane and
    two-sphere problems; J. Lekner, "Capacitance coefficients of two
    spheres", J. Electrostatics 69, 2011). With ``cosh u = h / a``, the
    ``m``-th image carries ``(-k)^(m-1) sinh u / sinh(m u)`` times the first,
    ``4 pi eps a V``, so (``I = (gamma/eps) Q``)

        I / (gamma V) = 4 pi a sinh(u) sum_{m >= 1} (-k)^(m-1) / sinh(m u).

    ``k = -1`` is the classical sphere-grounded-plane capacitance
    ``C = 4 pi eps a sinh u sum 1/sinh(m u)``; ``k = +1`` is ``C11 + C12``
    of two equal spheres at equal potentials.
    """
    u = math.acosh(h / a)
    m = np.arange(1, int(40.0 / u) + 2)  # terms fall like exp(-m u): 40/u of them reach 1e-17
    return 4 * math.pi * a * math.sinh(u) * float(np.sum((-k) ** (m - 1) / np.sinh(m * u)))


def two_sphere_series(a: float, centre_distance: float) -> float:
    """``I / (gamma V)`` (m) between two equal spheres of radius ``a`` at potentials ``+V/2`` and ``-V/2``.

    With ``cosh u = D / (2a)``, the bispherical capacitance coefficients are
    ``C11 = 4 pi eps a sinh u sum_{n>=1} 1/sinh((2n-1)u)`` and
    ``C12 = -4 pi eps a sinh u sum_{n>=1} 1/sinh(2n u)`` (Smythe; Lekner), so
    ``Q = (C11 - C12) V/2`` and

        I / (gamma V) = 2 pi a sinh(u) sum_{m >= 1} 1 / sinh(m u),

    half the ``k = -1`` sphere-plane value at ``h = D/2`` (the mid-plane of
    the antisymmetric pair is at zero potential).
    """
    return 0.5 * sphere_plane_series(a, 0.5 * centre_distance, -1.0)


def kelvin_image_sum(a: float, h: float, k: float, terms: int) -> np.ndarray:
    """The image charges (units of ``4 pi eps a V``) inside a sphere at potential ``V`` beside a plane.

    The centre charge makes the sphere's potential ``V``. Each charge ``q``
    at distance ``x`` from the centre (towards the plane) has an image
    ``k q`` in the plane, at ``s = 2h - x`` from the centre; the sphere
    cancels that image's potential on its surface with the Kelvin image
    ``-(a/s) k q`` at ``a^2/s``. Summing the sequence is the method of images
    done by hand, independent of the ``sinh`` closed form.
    """
    charges, x = [1.0], 0.0
    for _ in range(terms - 1):
        s = 2 * h - x
        charges.append(-k * charges[-1] * a / s)
        x = a * a / s
    return np.array(charges)


@pytest.mark.parametrize("k", [-1.0, 0.3, 1.0])
@pytest.mark.parametrize("h_over_a", [6.0, 2.0, 1.5, 1.1, 1.02])
def test_the_sinh_series_is_the_sum_of_kelvin_images(k, h_over_a):
    a = RADIUS
    h = h_over_a * a
    images = kelvin_image_sum(a, h, k, terms=4000)
    u = math.acosh(h_over_a)
    m = np.arange(1, 41)
    # Term by term: the m-th image is (-k)^(m-1) sinh u / sinh(m u) ...
    np.testing.assert_allclose(images[:40], (-k) ** (m - 1) * math.sinh(u) / np.sinh(m * u), rtol=1e-12)
    # ... and the sums agree.
    assert 4 * math.pi * a * images.sum() == pytest.approx(sphere_plane_series(a, h, k), rel=1e-13)


def test_the_series_have_their_known_limits():
    a = RADIUS
    # Far apart: C11 - C12 = 4 pi eps a (1 + a/D + a^2/D^2 + ...), the free dipole's (1 + R/L).
    x = a / (40 * a)
    assert two_sphere_series(a, 40 * a) / (2 * math.pi * a) == pytest.approx(1 + x + x * x, rel=3 * x**3)
    # A sphere touching an insulating plane: C11 + C12 -> 4 pi eps a ln 2.
    assert sphere_plane_series(a, 1.0005 * a, 1.0) / (4 * math.pi * a) == pytest.approx(math.log(2), rel=1e-3)


# ------------------------------------------------------- the closed forms
@pytest.mark.parametrize("degree", [1, 6])
@pytest.mark.parametrize("frame", [ACROSS, TILTED], ids=["across", "tilted"])
def test_isolated_sphere_conductance_is_4_pi_gamma_R(degree, frame):
    for radius, centre in [(0.05, (0.0, 0.0, 0.0)), (0.3, (1.2, 0.0, -0.7))]:
        sol = solve_spheres([centre], radius, frame, degree, potentials=[2.5])
        assert sol.total_current(GAMMA)[0] == pytest.approx(4 * math.pi * GAMMA * radius * 2.5, rel=1e-14)
        assert np.all(np.abs(sol.coefficients[0, 1:]) < 1e-15)
        assert sol.hemisphere_difference(GAMMA)[0] == pytest.approx(0.0, abs=1e-18)


# (D/a, degree, relative tolerance). The error falls like exp(-2 u n) with
# cosh u = D/(2a) (see test_refinement...), so the degree needed grows as the
# gap closes; each tolerance is at least ten times the error measured.
TWO_SPHERE_CASES = [
    (12.0, 8, 1e-13),
    (4.0, 12, 1e-13),
    (3.0, 16, 1e-13),
    (2.5, 20, 1e-12),
    (2.2, 28, 1e-11),
    (2.1, 32, 2e-9),  # gap 0.1 a
]


@pytest.mark.parametrize("ratio, degree, tol", TWO_SPHERE_CASES)
def test_two_equal_spheres_match_the_bispherical_series(ratio, degree, tol):
    a = RADIUS
    D = ratio * a
    sol = solve_spheres([[0.0, 0.0, 0.0], [D, 0.0, 0.0]], a, ACROSS, degree, potentials=[0.5, -0.5])
    exact = GAMMA * two_sphere_series(a, D)
    currents = sol.total_current(GAMMA)
    assert currents[0] == pytest.approx(exact, rel=tol)
    assert currents[1] == pytest.approx(-exact, rel=tol)
    # The pair is antisymmetric: the split by the plane through the line of
    # centres is even, so each sphere's hemisphere difference vanishes.
    assert np.all(np.abs(sol.hemisphere_difference(GAMMA)) < 1e-15 * exact)


def test_two_spheres_do_not_depend_on_the_frame():
    a, D = RADIUS, 2.5 * RADIUS
    exact = GAMMA * two_sphere_series(a, D)
    for frame in (ALONG, TILTED):
        sol = solve_spheres([[0.0, 0.0, 0.0], [D, 0.0, 0.0]], a, frame, 20, potentials=[0.5, -0.5])
        assert sol.total_current(GAMMA)[0] == pytest.approx(exact, rel=1e-12)


# (h/a, k, degree, relative tolerance); h is the centre's distance to the plane.
SPHERE_PLANE_CASES = [
    (h, k, 28 if h == 1.1 else 16, 1e-11 if h == 1.1 else 1e-13)
    for k in (-1.0, 1.0, 0.3)
    for h in (6.0, 2.0, 1.5, 1.1)
]


@pytest.mark.parametrize("h_over_a, k, degree, tol", SPHERE_PLANE_CASES)
def test_sphere_beside_a_plane_matches_the_image_series(h_over_a, k, degree, tol):
    a = RADIUS
    h = h_over_a * a
    wall = Wall((h, 0.0, 0.0), (1.0, 0.0, 0.0), k)
    frames = (ACROSS, ALONG, TILTED) if h_over_a == 1.5 else (ACROSS,)
    for frame in frames:
        sol = solve_spheres([[0.0, 0.0, 0.0]], a, frame, degree, potentials=[1.0], wall=wall)
        assert sol.total_current(GAMMA)[0] == pytest.approx(GAMMA * sphere_plane_series(a, h, k), rel=tol)


def test_the_wall_may_be_on_either_side_and_point_either_way():
    a, h = RADIUS, 1.5 * RADIUS
    exact = GAMMA * sphere_plane_series(a, h, -1.0)
    for wall in (Wall((-h, 0.0, 0.0), (1.0, 0.0, 0.0), -1.0), Wall((h, 0.0, 0.0), (-3.0, 0.0, 0.0), -1.0)):
        sol = solve_spheres([[0.0, 0.0, 0.0]], a, ACROSS, 16, potentials=[1.0], wall=wall)
        assert sol.total_current(GAMMA)[0] == pytest.approx(exact, rel=1e-13)


# -------------------------------------------------------------- refinement
def _errors_by_degree(solve, exact: float, degrees) -> np.ndarray:
    return np.array([abs(solve(n) / exact - 1) for n in degrees])


@pytest.mark.slow
@pytest.mark.parametrize("problem", ["two spheres", "conducting plane"])
def test_refinement_error_shrinks_geometrically_with_degree(problem):
    # Gap 0.1 a: the hardest case above. The error should fall by a constant
    # factor per degree, exp(-2u) with cosh u = D/(2a) = h/a: the sphere's
    # field continues analytically inside it down to radius a exp(-u) (the
    # limit point of its image sequence, a focus of the bispherical
    # coordinates), so its coefficients fall like exp(-u n), and the
    # currents, Galerkin functionals, at the square of that rate.
    a = RADIUS
    if problem == "two spheres":
        D = 2.1 * a
        exact = GAMMA * two_sphere_series(a, D)
        rate = math.exp(-2 * math.acosh(D / (2 * a)))

        def solve(n):
            sol = solve_spheres([[0.0, 0.0, 0.0], [D, 0.0, 0.0]], a, ACROSS, n, potentials=[0.5, -0.5])
            return sol.total_current(GAMMA)[0]

        degrees = np.arange(4, 33, 4)
    else:
        h = 1.1 * a
        wall = Wall((h, 0.0, 0.0), (1.0, 0.0, 0.0), -1.0)
        exact = GAMMA * sphere_plane_series(a, h, -1.0)
        rate = math.exp(-2 * math.acosh(h / a))

        def solve(n):
            return solve_spheres([[0.0, 0.0, 0.0]], a, ACROSS, n, potentials=[1.0], wall=wall).total_current(GAMMA)[0]

        degrees = np.arange(4, 29, 4)
    errors = _errors_by_degree(solve, exact, degrees)
    assert errors[0] > 1e-3  # a coarse solution really is coarse
    # Every step of 4 degrees gains at least 1.5 rate^4 (rate^4 = 0.081, 0.029).
    assert np.all(errors[1:] < 1.5 * rate**4 * errors[:-1]), errors
    fitted = math.exp(np.polyfit(degrees, np.log(errors), 1)[0])
    assert fitted == pytest.approx(rate, rel=0.1), (fitted, rate)
    assert errors[-1] < 1e-9


# ------------------------------------------- an independent dipole solver
def _fibonacci_sphere(n: int, twist: float = 0.0) -> np.ndarray:
    """``n`` nearly uniform unit vectors (the golden-angle spiral), polar axis ``z``; ``n`` even."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = math.pi * (1.0 + math.sqrt(5.0)) * i + twist
    s = np.sqrt(1.0 - z * z)
    return np.stack([s * np.cos(phi), s * np.sin(phi), z], axis=1)


class ChargeSimulation:
    """Conducting spheres beside the wall ``y = 0`` (water ``y > 0``), by the method of fundamental solutions.

    Each sphere holds point sources on a concentric sphere of radius
    ``depth * R``; the potential is their sum with each source's mirror image
    in the wall scaled by ``k``. The strengths are fitted by least squares
    so that the potential is the sphere's own on ``oversampling`` times as
    many surface points. Every centre lies in the plane ``z = 0``, about
    which the solution is even, so sources come in mirror pairs of equal
    strength and only the upper half of each surface is collocated.

    The fit converges exponentially in the number of sources, fastest while
    the source sphere encloses the singularities of the field's continuation
    inside the sphere (for a sphere at gap ``g`` from the wall, the limit
    point of its images, ``R exp(-u)`` from its centre with
    ``cosh u = 1 + g/R``: 0.27 R at ``g = R``, 0.32 R at ``g = 0.71 R``, the
    closest state below). The defaults (500 sources per sphere at
    ``0.3 R``, 1.5 times as many surface points) are converged on their
    own terms: at the states tested below, 800 sources at ``0.35 R`` on
    twice as many points change no current by more than 1.4e-14 of
    ``2 pi gamma R e``, and the boundary residual is below 5e-12 V.

    Sources are in units of ``q/eps`` (V m): a source ``q`` gives the
    potential ``q / (4 pi |x - s|)`` and the flux ``q`` of ``E``.
    """

    def __init__(self, centres, radius: float, k: float, *, n_sources: int = 500, depth: float = 0.3,
                 oversampling: float = 1.5):
        self.centres = np.asarray(centres, dtype=np.float64)
        self.radius = radius
        self.k = k
        upper = _fibonacci_sphere(n_sources)
        upper = upper[upper[:, 2] > 0]
        surface = _fibonacci_sphere(2 * int(oversampling * n_sources / 2), twist=0.3)
        surface = surface[surface[:, 2] > 0]
        self.sources = np.concatenate([c + depth * radius * upper for c in self.centres])
        points = np.concatenate([c + radius * surface for c in self.centres])
        copies = zip(self._copies(self.sources), self.weights())
        green = sum(weight / cdist(points, copy) for copy, weight in copies) / (4 * math.pi)
        # One column per unit potential on each sphere.
        target = np.kron(np.eye(len(self.centres)), np.ones((len(surface), 1)))
        self.unit, *_ = scipy.linalg.lstsq(green, target, lapack_driver="gelsy")
        self.residual = float(np.abs(green @ self.unit - target).max())
        self.per_sphere = len(upper)

    def _copies(self, sources):
        """The source, its mirror in ``z = 0`` and the wall images of both, with their weights."""
        flip, wall = np.array([1.0, 1.0, -1.0]), np.array([1.0, -1.0, 1.0])
        out = [sources, sources * flip]
        if self.k != 0.0:
            out += [sources * wall, sources * wall * flip]
        return out

    def weights(self):
        return [1.0, 1.0] + ([self.k, self.k] if self.k != 0.0 else [])

    def strengths(self, potentials) -> np.ndarray:
        return self.unit @ np.asarray(potentials, dtype=np.float64)

    def floating(self, differences) -> np.ndarray:
        """Strengths for potentials ``differences + V0``, ``V0`` such that the net current is zero."""
        fixed = self.strengths(differences)
        common = self.unit.sum(axis=1)
        return fixed - common * (fixed.sum() / common.sum())

    def hemisphere_flux(self, strengths: np.ndarray, sphere: int, pole: np.ndarray,
                        n_polar: int = 16, n_azimuth: int = 32) -> float:
        """Outward flux of ``E`` (V m) through the half of ``sphere`` around the unit vector ``pole``.

        Gauss-Legendre in ``cos theta`` on ``[0, 1]`` times the midpoint rule in
        azimuth: spectrally accurate, since ``E.n`` is smooth on the closed
        hemisphere (the sources sit well inside, the images outside).
        """
        x, w = np.polynomial.legendre.leggauss(n_polar)
        cos_t, w_t = 0.5 * (x + 1.0), 0.5 * w
        phi = 2 * math.pi * (np.arange(n_azimuth) + 0.5) / n_azimuth
        C, PHI = np.meshgrid(cos_t, phi, indexing="ij")
        S = np.sqrt(1.0 - C * C)
        helper = np.array([0.0, 0.0, 1.0]) if abs(pole[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        e1 = np.cross(helper, pole)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(pole, e1)
        normals = (S * np.cos(PHI))[..., None] * e1 + (S * np.sin(PHI))[..., None] * e2 + C[..., None] * pole
        normals = normals.reshape(-1, 3)
        points = self.centres[sphere] + self.radius * normals
        field_n = np.zeros(len(points))
        for copy, weight in zip(self._copies(self.sources), self.weights()):
            r = cdist(points, copy)
            radial = np.sum(points * normals, axis=1)[:, None] - normals @ copy.T  # (x - s).n
            field_n += weight * (radial / r**3) @ strengths / (4 * math.pi)
        weights = (w_t[:, None] * np.full(n_azimuth, 2 * math.pi / n_azimuth)[None, :]).ravel()
        return float(self.radius**2 * np.sum(weights * field_n))


def dipole_geometry(d: float, alpha: float):
    """Head, tail and the robot's right (unit), in the world frame of :mod:`electroloc.motion`.

    The wall is ``y = 0``, the robot's centre ``(0, d, 0)``; the heading is
    ``psi = -pi/2 + alpha`` (``alpha`` from the wall's normal towards the
    wall) and the robot's right is heading x up, so ``alpha > 0`` puts the
    wall on the right. Written from electroloc's conventions (the symbols of
    docs/plugins.md, the frame of electroloc.motion), not from the solver's
    own frame.
    """
    psi = -math.pi / 2 + alpha
    heading = np.array([math.cos(psi), math.sin(psi), 0.0])
    right = np.cross(heading, [0.0, 0.0, 1.0])
    centre = np.array([0.0, d, 0.0])
    return centre + SPACING / 2 * heading, centre - SPACING / 2 * heading, right


def charge_simulation_currents(d: float, alpha: float, k: float) -> tuple[np.ndarray, dict]:
    """``(I, dI_front, dI_rear)`` (A) by charge simulation, tail ``e`` above head, the pair floating.

    Also returns the fit's own checks: its boundary residual (V), the
    current entering the head and the tail's enclosed source times ``gamma``
    (A), both of which must equal ``I``.
    """
    head, tail, right = dipole_geometry(d, alpha)
    sim = ChargeSimulation([head, tail], RADIUS, k)
    q = sim.floating([-TENSION / 2, TENSION / 2])
    flux = {(s, side): GAMMA * sim.hemisphere_flux(q, s, side * right) for s in (0, 1) for side in (1, -1)}
    # Current enters the head (minus its outflow) and leaves the tail.
    I = flux[1, 1] + flux[1, -1]
    dI_front = -(flux[0, 1] - flux[0, -1])
    dI_rear = flux[1, 1] - flux[1, -1]
    checks = {
        "residual": sim.residual,
        "head_inflow": -(flux[0, 1] + flux[0, -1]),
        "gauss_current": GAMMA * 2 * q[sim.per_sphere:].sum(),  # each strength is a mirror pair
    }
    return np.array([I, dI_front, dI_rear]), checks


@pytest.mark.slow
def test_charge_simulation_matches_the_image_series_on_its_own():
    # The independent solver is trusted only after its own check against a closed form.
    a, h = RADIUS, 2.0 * RADIUS
    for k in (-1.0, 0.3, 1.0):
        sim = ChargeSimulation([[0.0, h, 0.0]], a, k)
        q = sim.strengths([1.0])
        total = sum(sim.hemisphere_flux(q, 0, pole) for pole in (np.array([0.0, 1.0, 0.0]), np.array([0.0, -1.0, 0.0])))
        exact = sphere_plane_series(a, h, k)
        assert total == pytest.approx(exact, rel=1e-12)
        assert 2 * q.sum() == pytest.approx(exact, rel=1e-12)  # Gauss: the flux is the enclosed source (pairs)


#: States (d m, alpha rad): the head's gap to the wall is 0.71 R, 5.8 R, the
#: tail's 2 R; parallel to the wall at a gap of 3 R; a negative alpha.
MFS_STATES = [(0.58, 0.15), (0.8, 0.4), (0.62, 2.8), (0.2, math.pi / 2), (1.5, -0.8)]
#: Agreement on every channel, as a fraction of 2 pi gamma R e (3.1e-3 A): 1e-13,
#: i.e. 3e-16 A. The largest difference measured is 2.1e-14 of it; the charge
#: simulation itself moves by up to 1.4e-14 when its sources go from 500 to 800.
MFS_TOL = 1e-13


@pytest.fixture(scope="module")
def mfs_results():
    out = {}
    for state in MFS_STATES:
        for k in (1.0, 0.3, -1.0):
            out[state, k] = charge_simulation_currents(*state, k)
    return out


@pytest.mark.slow
@pytest.mark.parametrize("k", [1.0, 0.3, -1.0])
@pytest.mark.parametrize("state", MFS_STATES)
def test_dipole_currents_agree_with_an_independent_charge_simulation(mfs_results, state, k):
    independent, checks = mfs_results[state, k]
    assert checks["residual"] < 1e-10  # V, on surfaces held near +-0.5 V
    # The quadrature conserves current: what enters the head leaves the tail, and is the enclosed source.
    assert checks["head_inflow"] == pytest.approx(independent[0], rel=1e-12)
    assert checks["gauss_current"] == pytest.approx(independent[0], rel=1e-12)
    got = dipole_currents_converged(*state, wall_reflection=k, tolerance=1e-12, max_degree=48, **SENSOR)
    np.testing.assert_allclose(got.channels(), independent, rtol=0, atol=MFS_TOL * SCALE)
    # The differences are a real signal here, far above the tolerance.
    assert min(abs(got.dI_front), abs(got.dI_rear)) > 1e4 * MFS_TOL * SCALE
    # The stated error is honest against the independent solution.
    assert np.max(np.abs(np.array(got.channels()) - independent)) <= 4 * got.error + MFS_TOL * SCALE
    # At a looser tolerance the estimate is larger, and still honest.
    loose = dipole_currents_converged(*state, wall_reflection=k, tolerance=1e-6, max_degree=48, **SENSOR)
    actual = np.max(np.abs(np.array(loose.channels()) - independent))
    assert actual <= 4 * loose.error + MFS_TOL * SCALE
    assert actual <= 1e-6 * SCALE


@pytest.mark.slow
def test_sensor_channels_converge_geometrically_to_the_charge_simulation(mfs_results):
    # The head 0.71 R from a conducting wall: cosh u = 1.71, exp(-u) = 0.32.
    state, k = (0.58, 0.15), -1.0
    independent, _ = mfs_results[state, k]
    u = math.acosh(1.0 + (state[0] - SPACING / 2 * math.cos(state[1]) - RADIUS) / RADIUS)
    degrees = range(4, 21, 4)
    errors = np.array([np.abs(np.array(dipole_currents(*state, wall_reflection=k, degree=n, **SENSOR)) - independent)
                       for n in degrees]) / SCALE
    # I, like the closed forms, at exp(-2u) per degree ...
    assert errors[1, 0] < 1.5 * math.exp(-8 * u) * errors[0, 0]
    # ... but dI_front only at about exp(-u): the half-sphere indicator is
    # not smooth, so the hemisphere difference does not gain the doubled
    # rate of a smooth Galerkin functional. Between the two rates:
    ratios = errors[1:, 1] / errors[:-1, 1]
    assert np.all(ratios < 1.5 * math.exp(-4 * u)), ratios
    assert np.all(ratios[:3] > 3 * math.exp(-8 * u)), ratios
    assert errors[-1, 1] < 1e-12


# (d, alpha, k): gaps of the nearer sphere 0.3 R to 0.46 R, closer than the
# charge simulation's states; the reference is the solver itself 12 degrees finer.
NEAR_STATES = [(0.5575, 0.25, 1.0), (0.565, 0.0, -1.0), (0.1054, 1.5, 0.3)]


@pytest.mark.slow
@pytest.mark.parametrize("d, alpha, k", NEAR_STATES)
@pytest.mark.parametrize("tolerance", [1e-5, 1e-8])
def test_stated_error_is_honest_near_the_wall(d, alpha, k, tolerance):
    got = dipole_currents_converged(d, alpha, wall_reflection=k, tolerance=tolerance, max_degree=48, **SENSOR)
    finer = np.array(dipole_currents(d, alpha, wall_reflection=k, degree=got.degree + 12, **SENSOR))
    actual = np.max(np.abs(np.array(got.channels()) - finer))
    assert got.error <= tolerance * SCALE
    # Not above the estimate by more than a small factor (an estimate from
    # two resolutions can miss when the error changes sign between them; 3.7
    # was the worst of 210 random states), nor above the tolerance.
    assert actual <= 4 * got.error + 1e-14 * SCALE
    assert actual <= tolerance * SCALE


# ---------------------------------------------------------------- physics
def free_currents(radius: float = RADIUS) -> np.ndarray:
    return np.array(dipole_currents_converged(math.inf, 0.3, wall_reflection=1.0, tolerance=1e-12, max_degree=32,
                                              **{**SENSOR, "radius": radius}).channels())


def test_free_dipole_current_is_the_two_sphere_series():
    # d = inf: the floating pair at +-e/2 is the two-sphere problem at D = L.
    free = free_currents()
    assert free[0] == pytest.approx(GAMMA * TENSION * two_sphere_series(RADIUS, SPACING), rel=1e-13)
    assert np.all(np.abs(free[1:]) < 1e-15 * SCALE)
    # The paper's I_0 = 2 pi gamma R (1 + R/L) e is 0.25 % low at R/L = 0.05:
    # it drops the (R/L)^2 term of the series.
    eq6_free = SCALE * (1 + RADIUS / SPACING)
    assert eq6_free / free[0] - 1 == pytest.approx(-0.002507, abs=2e-6)


@pytest.mark.slow
@pytest.mark.parametrize("k", [1.0, -1.0])
def test_I_is_even_and_differences_odd_in_alpha(k):
    for d, alpha in [(0.8, 0.4), (0.62, 2.8), (1.2, 1.3)]:
        plus = np.array(dipole_currents(d, alpha, wall_reflection=k, degree=16, **SENSOR))
        minus = np.array(dipole_currents(d, -alpha, wall_reflection=k, degree=16, **SENSOR))
        assert minus[0] == pytest.approx(plus[0], rel=1e-13)
        np.testing.assert_allclose(minus[1:], -plus[1:], rtol=1e-10, atol=1e-15 * SCALE)
        assert np.all(np.abs(plus[1:]) > 1e-6 * SCALE)
    # On alpha = 0 the differences vanish.
    on_axis = dipole_currents(0.8, 0.0, wall_reflection=k, degree=16, **SENSOR)
    assert abs(on_axis[1]) < 1e-15 * SCALE and abs(on_axis[2]) < 1e-15 * SCALE


@pytest.mark.parametrize("k", [1.0, -1.0])
def test_far_from_the_wall_is_free_space(k):
    free = free_currents()
    alpha = 0.7
    wall = []
    for d in (20.0, 40.0, 80.0):
        got = np.array(dipole_currents(d, alpha, wall_reflection=k, degree=8, **SENSOR))
        wall.append(got - free)
    wall = np.array(wall)
    # The dipole's image is a dipole: every wall term falls like 1/d^3 (x8 per doubling), with k's sign.
    np.testing.assert_allclose(wall[:-1] / wall[1:], 8.0, rtol=0.05)
    assert np.all(np.sign(wall[:, 0]) == -k)
    assert np.all(np.abs(wall[-1]) < 1e-7 * SCALE)
    far = np.array(dipole_currents(1e4, alpha, wall_reflection=k, degree=8, **SENSOR))
    np.testing.assert_allclose(far, free, rtol=0, atol=1e-13 * SCALE)


@pytest.mark.slow
def test_no_wall_reflection_is_free_space_and_the_limit_of_weak_walls():
    free = free_currents()
    d, alpha = 0.7, 0.5
    none = dipole_currents_converged(d, alpha, wall_reflection=0.0, tolerance=1e-12, max_degree=32, **SENSOR)
    np.testing.assert_allclose(none.channels(), free, rtol=0, atol=1e-15 * SCALE)
    # k -> 0 is continuous and first order in k: the wall terms per unit k
    # of a weak wall are the odd part of the strong walls' (k = +-1), up to
    # the k^3 of triple reflections.
    def wall_terms(k):
        return np.array(dipole_currents(d, alpha, wall_reflection=k, degree=16, **SENSOR)) - free

    weak = wall_terms(1e-4) / 1e-4
    np.testing.assert_allclose(weak, -wall_terms(-1e-4) / 1e-4, rtol=1e-3)
    np.testing.assert_allclose(weak, (wall_terms(1.0) - wall_terms(-1.0)) / 2, rtol=1e-3)


@pytest.fixture(scope="module")
def four():
    return load_sensor("four-hemispheres")


def model_params(radius: float = RADIUS, k: float = 1.0) -> dict:
    return {**SENSOR, "radius": radius, "wall_reflection": k}


#: Far states (d m, alpha rad), nearer-sphere gaps of 16 R to 50 R at R = 0.05 m.
FAR_STATES = [(1.35, 0.0), (1.204, math.pi / 4), (1.3, math.pi / 2), (2.951, 2.5), (1.654, -math.pi / 4), (2.55, -1.2)]


@pytest.mark.slow
@pytest.mark.parametrize("k", [1.0, -1.0])
def test_signs_agree_with_eqs_6_and_7_far_from_the_wall(four, k):
    free = free_currents()
    model_free = four.free_values(model_params(k=k))
    for d, alpha in FAR_STATES:
        exact = np.array(dipole_currents_converged(d, alpha, wall_reflection=k, tolerance=1e-12, max_degree=32,
                                                   **SENSOR).channels()) - free
        model = four.measure(d, alpha, model_params(k=k)) - model_free
        # Same sign on every channel, and the first-order model within 11 %
        # of the exact wall terms (it is low by about 2 R/L on I, R/L on dI).
        for channel in range(3 if alpha != 0.0 else 1):
            assert np.sign(model[channel]) == np.sign(exact[channel]), (d, alpha, channel)
            assert 0.89 < model[channel] / exact[channel] < 1.0, (d, alpha, channel, model[channel] / exact[channel])


@pytest.mark.slow
def test_eq6_wall_term_error_scales_like_R_over_L(four):
    """Eq. (6)'s wall term ``I - I_0`` is low by about 9.6 % at R/L = 0.05, halving with R."""
    states = FAR_STATES
    errors = []
    for radius in (0.05, 0.025, 0.0125):
        free = free_currents(radius)[0]
        model_free = four.free_values(model_params(radius))[0]
        row = []
        for d, alpha in states:
            exact = dipole_currents_converged(d, alpha, wall_reflection=1.0, tolerance=1e-12, max_degree=32,
                                              **{**SENSOR, "radius": radius}).I - free
            model = four.measure(d, alpha, model_params(radius))[0] - model_free
            row.append(model / exact - 1)
        errors.append(row)
    errors = np.array(errors)
    # Measured: -9.32 % .. -9.69 % at R/L = 0.05 over these states (k = +1).
    assert np.all((errors[0] > -0.098) & (errors[0] < -0.092)), errors[0]
    np.testing.assert_allclose(errors[:-1] / errors[1:], 2.0, rtol=0.04)


# ------------------------------------------------------------------ domain
@pytest.mark.parametrize(
    "d, alpha",
    [
        (0.45, 0.0),  # the head's centre beyond the wall
        (0.52, 0.0),  # the head crossing the wall
        (0.55 - 1e-9, 0.0),  # the head 1 nm into it
        (0.55 - 1e-9, math.pi),  # the tail 1 nm into it
        (-1.0, 0.0),  # the wall behind the centre
        (0.04, math.pi / 2),  # parallel, closer than R
    ],
)
@pytest.mark.parametrize("k", [1.0, -1.0, 0.0])
def test_a_sphere_at_or_beyond_the_wall_is_a_domain_error(d, alpha, k):
    with pytest.raises(DomainError, match="beyond the wall"):
        dipole_currents(d, alpha, wall_reflection=k, degree=6, **SENSOR)
    with pytest.raises(DomainError):
        dipole_currents_converged(d, alpha, wall_reflection=k, tolerance=1e-6, max_degree=12, **SENSOR)


def test_impossible_sphere_geometries_are_domain_errors():
    wall = Wall((0.1, 0.0, 0.0), (1.0, 0.0, 0.0), 1.0)
    with pytest.raises(DomainError, match="overlap"):
        solve_spheres([[0.0, 0.0, 0.0], [0.09, 0.0, 0.0]], 0.05, ACROSS, 6, potentials=[1.0, 0.0])
    with pytest.raises(DomainError, match="crosses the wall"):
        solve_spheres([[0.07, 0.0, 0.0]], 0.05, ACROSS, 6, potentials=[1.0], wall=wall)
    with pytest.raises(DomainError, match="both sides"):
        solve_spheres([[0.0, 0.0, 0.0], [0.3, 0.0, 0.0]], 0.05, ACROSS, 6, potentials=[1.0, 0.0], wall=wall)
    # Just clear of the wall is fine, and a non-reflecting plane is no wall at all.
    solve_spheres([[0.049, 0.0, 0.0]], 0.05, ACROSS, 6, potentials=[1.0], wall=wall)
    solve_spheres([[0.07, 0.0, 0.0]], 0.05, ACROSS, 6, potentials=[1.0], wall=Wall((0.1, 0, 0), (1, 0, 0), 0.0))
    assert dipole_currents(0.5505, 0.0, wall_reflection=1.0, degree=6, **SENSOR)[0] > 0
