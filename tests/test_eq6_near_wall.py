"""The near-wall errors of eqs. (6) and (7) in docs/results.md, from the reference solver itself (not the table).

The exact table starts at a gap of 0.36 R head-on and 1.75 R parallel to the wall, so
`electroloc validate` cannot see the worst near-wall states; docs/results.md's "near" column
(1 to 31 % and 2 to 59 % too strong over gaps of 0.25-1 R and every heading) comes from
`benchmarks/eq6_near_wall.py`. Its two ends are checked here, at the scenarios' geometry.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import electroloc
from electroloc.physics import dipole_currents_converged

R, L = 0.05, 1.0
PHYS = dict(conductivity=0.01, tension=1.0, radius=R, spacing=L, wall_reflection=1.0)


def relative_errors(gap_R: float, alpha_deg: float) -> tuple[float, float, float]:
    """eq. (6)'s wall part and eq. (7)'s differences over the solver's, minus 1, at a gap of ``gap_R`` radii."""
    a = math.radians(alpha_deg)
    d = R * (1 + gap_R) + 0.5 * L * abs(math.cos(a))
    exact = dipole_currents_converged(d, a, tolerance=1e-10, max_degree=96, **PHYS)
    free = dipole_currents_converged(math.inf, 0.0, tolerance=1e-10, max_degree=96, **PHYS)
    model = electroloc.load_sensor("four-hemispheres").bind(PHYS)
    m = np.asarray(model.measure(np.array([d]), np.array([a])))[0]
    wall = (m[0] - float(model.free_values()[0])) / (exact.I - free.I) - 1
    return wall, m[1] / exact.dI_front - 1, m[2] / exact.dI_rear - 1


@pytest.mark.slow
def test_the_worst_near_wall_state_is_parallel_to_the_wall_at_the_smallest_gap():
    wall, front, rear = relative_errors(0.25, 90.0)
    assert wall == pytest.approx(0.3067, abs=5e-4)
    assert front == pytest.approx(0.5883, abs=5e-4) and rear == pytest.approx(0.5883, abs=5e-4)


@pytest.mark.slow
def test_the_mildest_near_wall_state_is_head_on_at_one_radius():
    wall, _, _ = relative_errors(1.0, 0.0)
    assert wall == pytest.approx(0.01248, abs=5e-5)
    _, front, _ = relative_errors(1.0, 1.0)  # the differences vanish head-on: their error's limit
    assert front == pytest.approx(0.0198, abs=5e-4)


def smallest_gap_in_the_table(alpha: float) -> float:
    """The smallest gap (in R) the default exact table represents at heading ``alpha``, by bisection on its margin."""
    bound = electroloc.load_sensor("four-hemispheres-exact").bind(PHYS)  # the margin needs no table built
    reach = 0.5 * L * abs(math.cos(alpha))
    lo, hi = reach + 1e-9 * R, 5.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if float(bound.margin(mid, alpha)) > 0 else (mid, hi)
    return (hi - reach - R) / R


@pytest.mark.parametrize("alpha_deg, gap", [(0.0, 0.362), (60.0, 0.470), (83.55, 1.0), (90.0, 1.75)])
def test_the_exact_tables_reach_is_what_the_readme_states(alpha_deg, gap):
    """0.36 R head-on, 0.47 R at 60 deg, no gap under 1 R beyond 83.5 deg, 1.75 R parallel."""
    assert smallest_gap_in_the_table(math.radians(alpha_deg)) == pytest.approx(gap, abs=2e-3)
