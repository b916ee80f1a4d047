"""The sensor plugins' formulas against numbers derived independently of them.

Nothing here builds an expected value by calling a plugin. The references are
written again, in numpy, from the physics:

* :func:`exact_current` solves eqs. (1)-(4) for ``Q`` with no expansion in
  ``R``: four point charges (the two poles and their images in the wall),
  ``e = V_q - V_t`` solved exactly for ``Q``, and ``I = (gamma/eps) Q``.
* :func:`hemisphere_differences` derives eq. (7) from vector geometry in the
  world frame of :mod:`electroloc.motion`: the field of the three other
  charges at a pole, projected on the robot's right-hand side, and the flux
  difference ``6 pi gamma R^2 E_n`` between two hemispheres of a conducting
  sphere in a near-uniform external field (the ``3 E cos(theta)`` term of the
  sphere's surface field).

Units: SI throughout (m, rad, V, S/m, A).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import electroloc
from electroloc import ParameterError, load_sensor

GAMMA = 0.01  # S/m, the paper's water
TENSION = 1.0  # V
RADIUS = 0.05  # m
SPACING = 1.0  # m


def params(radius: float = RADIUS, k: float | None = None, **extra) -> dict:
    p = {"conductivity": GAMMA, "tension": TENSION, "radius": radius, "spacing": SPACING, **extra}
    if k is not None:
        p["wall_reflection"] = k
    return p


def free_current(radius: float = RADIUS) -> float:
    """``I_0 = 2 pi gamma R (1 + R/L) e`` (A), docs/model.md#the-free-current."""
    return 2 * math.pi * GAMMA * radius * (1 + radius / SPACING) * TENSION


def pole_distances(d, alpha):
    """Head and tail distances to the wall (m) and the head-to-tail-image distance."""
    d_t = d - SPACING / 2 * np.cos(alpha)
    d_q = d + SPACING / 2 * np.cos(alpha)
    return d_t, d_q, np.sqrt(4 * d_t * d_q + SPACING**2)


def exact_current(d, alpha, radius: float = RADIUS, k: float = 1.0):
    """Eqs. (1)-(4) before the R-expansion, each image charge scaled by ``k``.

    The head carries ``-Q``, the tail ``+Q``; their images carry ``-kQ`` and
    ``+kQ``. Summing the four potentials at each pole (self term ``Q/R``)
    and setting ``V_q - V_t = e`` gives ``e = Q B / (4 pi eps)`` with the
    bracket ``B`` below; ``I = (gamma/eps) Q = 4 pi gamma e / B``, so the
    permittivity drops out.
    """
    d_t, d_q, s = pole_distances(d, alpha)
    bracket = 2 / radius - 2 / SPACING + k * (1 / (2 * d_t) + 1 / (2 * d_q) - 2 / s)
    return 4 * math.pi * GAMMA * TENSION / bracket


def hemisphere_differences(d: float, alpha: float, charge: float, k: float = 1.0, radius: float = RADIUS):
    """Right-minus-left currents (A) at the head and tail, from the field of the other charges.

    The wall is the world line ``y = 0`` and the robot's centre is at
    ``(0, d)``, so the wall normal towards the wall points along ``-y``
    (world angle ``-pi/2``) and, as in :mod:`electroloc.motion`, the heading is
    ``psi = -pi/2 + alpha``; "right" is the heading turned by -90 deg.
    ``charge`` is ``Q/eps`` (V m), the head holding ``-Q``.

    A conducting sphere of radius ``R`` in an external field ``E`` has a
    surface normal field ``q/(4 pi eps R^2) + 3 E . r_hat``. Integrating
    ``3 E . r_hat`` over a hemisphere gives ``3 pi R^2 E_n``; so, with current
    entering the head and leaving the tail,
    ``I_fr - I_fl = -6 pi gamma R^2 E_n(head)`` and
    ``I_rr - I_rl = +6 pi gamma R^2 E_n(tail)``.
    """
    psi = -math.pi / 2 + alpha
    heading = np.array([math.cos(psi), math.sin(psi)])
    right = np.array([math.sin(psi), -math.cos(psi)])
    centre = np.array([0.0, d])
    head = centre + SPACING / 2 * heading
    tail = centre - SPACING / 2 * heading
    mirror = np.array([1.0, -1.0])
    charges = [(-charge, head), (charge, tail), (-k * charge, head * mirror), (k * charge, tail * mirror)]

    def lateral_field(at: np.ndarray, own: int) -> float:
        field = np.zeros(2)
        for i, (q, where) in enumerate(charges):
            if i != own:
                r = at - where
                field += q / (4 * math.pi) * r / np.linalg.norm(r) ** 3
        return float(field @ right)

    factor = 6 * math.pi * GAMMA * radius**2
    return -factor * lateral_field(head, 0), factor * lateral_field(tail, 1)


@pytest.fixture(scope="module")
def two():
    return load_sensor("two-spheres")


@pytest.fixture(scope="module")
def four():
    return load_sensor("four-hemispheres")


def domain_grid(radius: float = RADIUS, min_margin: float = 0.1):
    """A (d, alpha) grid (m, rad) over the whole circle, kept ``min_margin`` clear of the wall."""
    d, alpha = np.meshgrid(np.linspace(0.6, 4.0, 15), np.linspace(-math.pi, math.pi, 25), indexing="ij")
    inside = d - SPACING / 2 * np.abs(np.cos(alpha)) - radius > min_margin
    return d[inside], alpha[inside]


# --------------------------------------------------------------- eqs. (1)-(4)
@pytest.mark.parametrize("k", [1.0, -1.0, 0.4])
def test_two_spheres_matches_unexpanded_images_to_order_R_squared(two, k):
    d, alpha = domain_grid(radius=0.05)
    errors = []
    for radius in (0.05, 0.025, 0.0125):
        model = two.measure(d, alpha, params(radius, k))[..., 0]
        exact = exact_current(d, alpha, radius, k)
        rel = (model - exact) / exact
        # |x| <= R (1/L + 1/(2 d_min)) bounds the expansion parameter of
        # 1/(1 - x), whose first-order truncation errs by O(x^2).
        d_t, d_q, _ = pole_distances(d, alpha)
        bound = (radius * (1 / SPACING + 1 / (2 * np.minimum(d_t, d_q)))) ** 2
        assert np.all(np.abs(rel) <= bound), f"R={radius}: worst {np.abs(rel).max():.3g}"
        errors.append(rel)
    # Halving R must quarter the error everywhere: the signature of O(R^2).
    big = np.abs(errors[0]) > 1e-9
    assert big.sum() > 0.9 * big.size
    for coarse, fine in zip(errors, errors[1:]):
        ratio = coarse[big] / fine[big]
        assert np.allclose(ratio, 4.0, rtol=1e-3), f"ratios span {ratio.min():.4f}..{ratio.max():.4f}"


def test_four_hemispheres_main_current_is_the_two_spheres_current(two, four):
    d, alpha = domain_grid()
    np.testing.assert_allclose(four.measure(d, alpha, params())[..., 0], exact_current(d, alpha), rtol=4e-3)
    np.testing.assert_array_equal(four.measure(d, alpha, params())[..., 0], two.measure(d, alpha, params())[..., 0])


@pytest.mark.parametrize("k", [1.0, -1.0])
@pytest.mark.parametrize("d, alpha", [(1.0, 0.3), (1.5, 1.2), (0.9, -0.5), (2.0, 2.5), (0.7, 3.0), (3.0, -1.9)])
def test_eq7_differences_follow_from_the_image_field(four, d, alpha, k):
    got = four.measure(d, alpha, params(k=k))[1:]
    # With the leading-order charge Q/eps = 2 pi R e of eq. (3), eq. (7) is the
    # hemisphere formula exactly, sign included: an insulating wall on the
    # right (alpha > 0) starves the right hemispheres.
    leading = hemisphere_differences(d, alpha, 2 * math.pi * RADIUS * TENSION, k)
    np.testing.assert_allclose(got, leading, rtol=1e-10)
    # With the exact charge the model is off by O(R): halving R halves it.
    rel = []
    for radius in (0.05, 0.025, 0.0125):
        charge = exact_current(d, alpha, radius, k) / GAMMA
        exact = np.array(hemisphere_differences(d, alpha, charge, k, radius))
        rel.append(np.abs(four.measure(d, alpha, params(radius, k))[1:] / exact - 1))
    assert np.all(rel[0] < 0.1)
    np.testing.assert_allclose(rel[0] / rel[1], 2.0, rtol=0.1)
    np.testing.assert_allclose(rel[1] / rel[2], 2.0, rtol=0.05)


def test_wall_on_the_right_lowers_the_right_currents_near_an_insulator(four):
    # alpha = +0.4 rad puts the wall to the robot's right (motion.py's frame).
    _, front, rear = four.measure(0.8, 0.4, params())
    assert front < 0 and rear < 0
    _, front, rear = four.measure(0.8, 0.4, params(k=-1.0))
    assert front > 0 and rear > 0


# ------------------------------------------------------------------- limits
def test_far_from_the_wall_the_current_is_the_free_current(two, four):
    i0 = free_current()
    assert i0 == pytest.approx(3.2986722862692828e-3, rel=1e-15)  # 2 pi * 0.01 * 0.05 * 1.05
    alpha = np.linspace(-math.pi, math.pi, 9)
    far = four.measure(1e4, alpha, params())
    np.testing.assert_allclose(far[:, 0], i0, rtol=1e-12)
    assert np.all(np.abs(far[:, 1:]) < 1e-12 * i0)
    np.testing.assert_allclose(two.free_values(params()), [i0], rtol=1e-14)
    np.testing.assert_allclose(four.free_values(params()), [i0, 0.0, 0.0], rtol=1e-14, atol=0)
    np.testing.assert_allclose(four.free_values(params(0.02)), [free_current(0.02), 0, 0], rtol=1e-14, atol=0)
    assert four.free_value("I", params()) == pytest.approx(i0, rel=1e-14)
    with pytest.raises(electroloc.PluginError, match="no channel 'dI_left'"):
        four.free_value("dI_left", params())


def test_wall_terms_decay_like_inverse_cube_distance(four):
    # Expanding eq. (6) in L/d: the two wall terms cancel to O(L^2/d^3); the
    # differences of eq. (7) go as sin(alpha) L cos(alpha) / (8 d^3).
    alpha = 0.7
    d = np.array([50.0, 100.0, 200.0])
    values = four.measure(d, alpha, params())
    wall = np.column_stack([values[:, 0] - free_current(), values[:, 1], values[:, 2]])
    np.testing.assert_allclose(wall[:-1] / wall[1:], 8.0, rtol=0.03)


# --------------------------------------------------------------- symmetries
def test_I_is_even_and_differences_odd_in_alpha(four):
    d, alpha = domain_grid()
    plus = four.measure(d, alpha, params())
    minus = four.measure(d, -alpha, params())
    np.testing.assert_allclose(minus[..., 0], plus[..., 0], rtol=1e-14)
    np.testing.assert_allclose(minus[..., 1:], -plus[..., 1:], rtol=1e-12, atol=1e-25)
    # Not trivially zero: the differences are a sizeable signal off alpha = 0, pi.
    assert np.abs(plus[..., 1]).max() > 1e-3 * free_current()


def test_reversing_the_robot_swaps_front_and_rear(four):
    # alpha -> pi - alpha is the mirror image (along the wall) of the robot
    # with head and tail exchanged, and all charges negated; the mirror keeps
    # "right" on the right of the new heading, so the head pair becomes the
    # tail pair: dI_front(d, pi - alpha) = dI_rear(d, alpha), I unchanged.
    d, alpha = domain_grid()
    here = four.measure(d, alpha, params())
    turned = four.measure(d, math.pi - alpha, params())
    np.testing.assert_allclose(turned[..., 0], here[..., 0], rtol=1e-13)
    # sin(pi) is 1.2e-16, not 0: judge values on the alpha = +-pi line by scale.
    scale = np.abs(here[..., 1:]).max()
    np.testing.assert_allclose(turned[..., 1], here[..., 2], rtol=1e-10, atol=1e-14 * scale)
    np.testing.assert_allclose(turned[..., 2], here[..., 1], rtol=1e-10, atol=1e-14 * scale)
    # The same relation holds for the independent hemisphere derivation.
    q = 2 * math.pi * RADIUS * TENSION
    front, rear = hemisphere_differences(1.1, 0.6, q)
    front_t, rear_t = hemisphere_differences(1.1, math.pi - 0.6, q)
    assert front_t == pytest.approx(rear, rel=1e-12) and rear_t == pytest.approx(front, rel=1e-12)


# ----------------------------------------------------------- wall_reflection
def test_non_reflecting_wall_gives_the_free_current_exactly(four):
    d, alpha = domain_grid()
    values = four.measure(d, alpha, params(k=0.0))
    np.testing.assert_allclose(values[..., 0], free_current(), rtol=1e-15)
    assert np.all(values[..., 1:] == 0.0)


@pytest.mark.parametrize("k", [-1.0, 0.35])
def test_wall_reflection_scales_every_wall_term(four, k):
    d, alpha = domain_grid()
    insulator = four.measure(d, alpha, params(k=1.0))
    other = four.measure(d, alpha, params(k=k))
    np.testing.assert_allclose(other[..., 0] - free_current(), k * (insulator[..., 0] - free_current()), rtol=1e-9)
    np.testing.assert_allclose(other[..., 1:], k * insulator[..., 1:], rtol=1e-12, atol=1e-25)
    if k == -1.0:
        # A conductor raises the current where an insulator lowers it.
        assert np.all(other[..., 0] > free_current()) and np.all(insulator[..., 0] < free_current())


def test_wall_reflection_defaults_to_an_insulator(four):
    np.testing.assert_array_equal(four.measure(1.2, 0.3, params()), four.measure(1.2, 0.3, params(k=1.0)))


# ---------------------------------------------------------------- jacobians
@pytest.mark.parametrize("name", ["two-spheres", "four-hemispheres"])
@pytest.mark.parametrize("k", [1.0, -1.0])
def test_jacobian_matches_central_differences(name, k):
    model = load_sensor(name)
    p = params(k=k)
    d, alpha = domain_grid(min_margin=0.05)
    h = 1e-5  # m and rad: truncation O(h^2) ~ 1e-10 relative, round-off ~ 1e-11
    by_d = (model.measure(d + h, alpha, p) - model.measure(d - h, alpha, p)) / (2 * h)
    by_alpha = (model.measure(d, alpha + h, p) - model.measure(d, alpha - h, p)) / (2 * h)
    numeric = np.stack([by_d, by_alpha], axis=-1)
    jac = model.jacobian(d, alpha, p)
    assert jac.shape == d.shape + (len(model.channels), 2)
    for c, channel in enumerate(model.channels):
        for j, wrt in enumerate(("d", "alpha")):
            # Entries vanish on symmetry lines (alpha = 0, pi); judge those
            # against the entry's scale over the grid.
            scale = np.abs(jac[:, c, j]).max()
            assert scale > 0
            np.testing.assert_allclose(
                jac[:, c, j], numeric[:, c, j], rtol=1e-6, atol=1e-8 * scale, err_msg=f"d{channel}/d{wrt}"
            )


def test_jacobian_of_I_in_d_has_the_hand_derived_value(two):
    # At alpha = 0: I = 2 pi gamma R e [1 + R/L - R (2d/(4d^2 - L^2) - 1/(2d))],
    # dI/dd = -2 pi gamma R^2 e [ -2 (4d^2 + L^2)/(4d^2 - L^2)^2 + 1/(2d^2) ].
    d = 1.3
    expected = -2 * math.pi * GAMMA * RADIUS**2 * TENSION * (
        -2 * (4 * d**2 + SPACING**2) / (4 * d**2 - SPACING**2) ** 2 + 1 / (2 * d**2)
    )
    jac = two.jacobian(d, 0.0, params())
    assert jac[0, 0] == pytest.approx(expected, rel=1e-12)
    assert jac[0, 1] == pytest.approx(0.0, abs=1e-20)


# ------------------------------------------------------------------- shapes
@pytest.mark.parametrize("name, m", [("two-spheres", 1), ("four-hemispheres", 3)])
@pytest.mark.parametrize(
    "d, alpha, shape",
    [
        (1.5, 0.2, ()),
        (np.array([1.0, 1.5, 2.0, 3.0]), 0.2, (4,)),
        (1.5, np.array([-0.3, 0.0, 0.3]), (3,)),
        (np.array([[1.0], [2.0]]), np.array([[0.1, 0.5, 1.0]]), (2, 3)),
        (np.full((2, 2), 1.2), np.array([[0.1, 0.2], [0.3, 0.4]]), (2, 2)),
    ],
)
def test_output_shapes_broadcast_and_values_match_pointwise(name, m, d, alpha, shape):
    model = load_sensor(name)
    values = model.measure(d, alpha, params())
    jac = model.jacobian(d, alpha, params())
    assert values.shape == shape + (m,) and values.dtype == np.float64
    assert jac.shape == shape + (m, 2) and jac.dtype == np.float64
    dd, aa = np.broadcast_arrays(np.asarray(d, float), np.asarray(alpha, float))
    for index in np.ndindex(shape):
        np.testing.assert_allclose(values[index][0], exact_current(dd[index], aa[index]), rtol=4e-3)
        # Vectorised and scalar numpy may round differently in the last bit.
        np.testing.assert_allclose(values[index], model.measure(float(dd[index]), float(aa[index]), params()),
                                   rtol=1e-14)
        np.testing.assert_allclose(jac[index], model.jacobian(float(dd[index]), float(aa[index]), params()), rtol=1e-13)


# ------------------------------------------------------------ bad parameters
@pytest.mark.parametrize(
    "change, key, words",
    [
        ({"radius": None}, "radius", "missing"),
        ({"conductivity": None}, "conductivity", "missing"),
        ({"radiuss": 0.05}, "radiuss", "unknown"),
        ({"tension": math.nan}, "tension", "finite"),
        ({"spacing": math.inf}, "spacing", "finite"),
        ({"conductivity": 0.0}, "conductivity", "> 0"),
        ({"conductivity": -0.01}, "conductivity", "> 0"),
        ({"spacing": 0.1}, "spacing", "2*radius"),
        ({"spacing": 0.09}, "spacing", "2*radius"),
        ({"wall_reflection": 1.5}, "wall_reflection", "[-1, 1]"),
        ({"wall_reflection": -1.01}, "wall_reflection", "[-1, 1]"),
        ({"radius": "0.05"}, "radius", "real number"),
    ],
)
@pytest.mark.parametrize("method", ["measure", "jacobian"])
def test_bad_parameters_raise_parameter_error_naming_the_key(four, change, key, words, method):
    p = params()
    for name, value in change.items():
        if value is None:
            del p[name]
        else:
            p[name] = value
    with pytest.raises(ParameterError) as info:
        getattr(four, method)(1.2, 0.3, p)
    message = str(info.value)
    assert f"'{key}'" in message or key in message.split("parameter(s) ")[-1]
    assert words in message
    assert isinstance(info.value, electroloc.ElectrolocError)


def test_free_values_and_margin_validate_parameters_too(two):
    with pytest.raises(ParameterError, match="'radius' must be > 0"):
        two.free_values(params(radius=-0.05))
    with pytest.raises(ParameterError, match="missing sensor parameter 'tension'"):
        two.margin(1.0, 0.0, {"conductivity": GAMMA, "radius": RADIUS, "spacing": SPACING})


# ------------------------------------------------------------------- domain
@pytest.mark.parametrize("name", ["two-spheres", "four-hemispheres"])
def test_margin_is_the_gap_between_the_nearer_sphere_and_the_wall(name):
    model = load_sensor(name)
    d, alpha = np.meshgrid(np.linspace(0.2, 3.0, 8), np.linspace(-4.0, 4.0, 17))
    for radius in (0.05, 0.2):
        expected = d - SPACING / 2 * np.abs(np.cos(alpha)) - radius
        got = model.margin(d, alpha, params(radius))
        assert got.shape == d.shape
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-14)
    # Zero exactly when the head sphere touches the wall head-on, and when
    # swimming parallel only the radius counts.
    assert model.margin(0.55, 0.0, params()) == pytest.approx(0.0, abs=1e-15)
    assert model.margin(0.55, math.pi, params()) == pytest.approx(0.0, abs=1e-15)
    assert model.margin(0.3, math.pi / 2, params()) == pytest.approx(0.25, abs=1e-15)
