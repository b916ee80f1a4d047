"""The paper's sensors from exact physics: electroloc's multipole solver, tabulated.

``four-hemispheres-exact`` measures the channels of the 4-hemispheres sensor
(``I``, ``dI_front``, ``dI_rear``) and ``two-spheres-exact`` the total
current ``I`` alone, both computed by :mod:`electroloc.physics.spheres`:
two conducting spheres held ``e`` apart in water of conductivity ``gamma``,
floating (no net current), beside a plane wall of reflection coefficient
``k``, with the poles' mutual polarisation and the wall's images to all
orders. Each value comes with the solver's error estimate; ``solver_tolerance``
and ``max_degree`` set the resolution. Both models share one table (the same
solution gives all three channels), which electroloc builds once per
parameter set and caches (docs/plugins.md, "Numeric models").

The table of the paper's parameter set (:data:`SHIPPED_PARAMETERS`, every
other parameter at its default) ships with the plugin, as
``tables/exact-spheres.npz``: ``build_shipped_table.py`` (beside this
package) writes it from the solver, and electroloc checks it against the
solver at a few dozen states before its first use (docs/solver.md,
"The shipped table"), so the first exact-physics run needs no minutes of
tabulation.

Signs follow eq. (7): ``dI_front`` is the current entering the head through
its right hemisphere minus its left one, ``dI_rear`` the current leaving
the tail through its right hemisphere minus its left one; positive
``alpha`` puts the wall on the robot's right.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np

from electroloc import NumericSensor, ParameterSpec

if TYPE_CHECKING:
    from electroloc.physics import DipoleCurrents

__all__ = ["SHIPPED_PARAMETERS", "FourHemispheresExact", "TwoSpheresExact"]

SOLVER_PARAMETERS = (
    ParameterSpec("solver_tolerance", "1", "target discretisation error of the multipole solver, relative to "
                  "the free current", 1e-8, minimum=1e-13, maximum=1e-2),
    ParameterSpec("max_degree", "1", "highest multipole degree the solver may use", 64, minimum=8, maximum=160,
                  integer=True),
)


#: The physical parameters of the shipped table: the paper's sensor (R = 5 cm, L = 1 m, e = 1 V) in water of
#: 0.01 S/m beside an insulating wall; the solver and table parameters at their defaults.
SHIPPED_PARAMETERS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0, "wall_reflection": 1.0}
#: The shipped table, in this package (written by build_shipped_table.py, never by hand).
SHIPPED_TABLE = "tables/exact-spheres.npz"


class _ExactSpheres(NumericSensor):
    table_id = "exact-spheres"
    table_channels = ("I", "dI_front", "dI_rear")
    parameters = SOLVER_PARAMETERS

    def shipped_tables(self):
        from importlib.resources import files

        shipped = files(__name__.partition(".")[0]).joinpath(SHIPPED_TABLE)
        return [shipped] if shipped.is_file() else []

    def fingerprint_sources(self):
        from electroloc.physics import spheres

        return [type(self), spheres]

    def forward(self, d, alpha, params):
        from electroloc.physics import dipole_currents_converged

        physical: dict[str, Any] = {k: float(params[k])
                                    for k in ("conductivity", "tension", "radius", "spacing", "wall_reflection")}
        values = np.empty((len(d), 3))
        errors = np.empty((len(d), 3))
        solved: dict[tuple[float, float], DipoleCurrents] = {}
        for i, (di, ai) in enumerate(zip(np.asarray(d, float), np.asarray(alpha, float))):
            # Mirror symmetry: (d, -alpha) is (d, alpha) reflected through the
            # plane of the wall normal and the vertical, which swaps left and
            # right: I is even in alpha, the differences odd.
            a = math.remainder(ai, 2 * math.pi)
            sign = -1.0 if a < 0 else 1.0
            key = (di, abs(a))
            if key not in solved:
                try:
                    solved[key] = dipole_currents_converged(
                        di, abs(a), tolerance=float(params["solver_tolerance"]),
                        max_degree=int(params["max_degree"]), **physical)
                except ValueError as exc:
                    from electroloc import ParameterError

                    raise ParameterError(f"{exc}; raise max_degree or solver_tolerance, or table_min_gap",
                                         "max_degree", params["max_degree"]) from None
            r = solved[key]
            values[i] = (r.I, sign * r.dI_front, sign * r.dI_rear)
            errors[i] = r.error
        return values, errors


class TwoSpheresExact(_ExactSpheres):
    name = "two-spheres-exact"
    description = "2-spheres sensor from the exact solution of Laplace's equation (multipole solver, tabulated)"
    channels = ("I",)


class FourHemispheresExact(_ExactSpheres):
    name = "four-hemispheres-exact"
    description = "4-hemispheres sensor from the exact solution of Laplace's equation (multipole solver, tabulated)"
    channels = ("I", "dI_front", "dI_rear")
