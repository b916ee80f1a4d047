"""Eq. (6) and eq. (7) against the reference solver itself (not the table), gaps under 1 R.

Geometry of the scenarios: R = 0.05 m, L = 1 m, gamma = 0.01 S/m, e = 1 V,
insulating wall (k = +1).  For every state of the grid below:

  wall part of I:  rel = (I_eq6 - I0_eq6) / (I_exact - I0_exact) - 1
  dI_front, dI_rear: rel = eq7 / exact - 1

(the same definitions as electroloc.validate.error_map; "floor" marks where
the exact wall signal exceeds 10 noise sigmas = 1e-7 A, validate's floor).

The exact values come from dipole_currents_converged(tolerance=TOL,
max_degree=96); each state's solver error estimate (A, the largest change of
any channel between the last two degrees) is kept, and at the worst states
the values are recomputed 8 degrees finer as an independent check.

Usage: python benchmarks/eq6_near_wall.py [out.csv]   (about 80 s of one core; docs/results.md's near column)
"""

from __future__ import annotations

import math
import sys
import time

import numpy as np

import electroloc
from electroloc.physics import dipole_currents, dipole_currents_converged

R, L = 0.05, 1.0
PHYS = dict(conductivity=0.01, tension=1.0, radius=R, spacing=L, wall_reflection=1.0)
TOL = 1e-10          # relative to 2 pi gamma R e = 3.14e-3 A, i.e. 3.1e-13 A
MAXDEG = 96
FLOOR = 1e-7         # 10 x the 1e-8 A noise: validate's floor on the wall signal

# Gaps of the nearer sphere, in R: 0.1 to 1 (finer towards contact).
GAPS = (0.1, 0.125, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.5, 0.6, 0.7, 0.85, 1.0)
# Headings, degrees: 0 to 80 every 5 (plus 1 and 2 for the differences'
# small-alpha limit), then 82..89.99 (nearly parallel), where the error peaks,
# and 90 itself (the limit of the open interval, the supremum).
ALPHAS = (0, 1, 2) + tuple(range(5, 81, 5)) + (82, 84, 85, 86, 87, 88, 89, 89.5, 89.7, 89.9, 89.99, 90)
# Extra gaps towards contact, at a few headings, to show the trend.
CONTACT_GAPS = (0.02, 0.05)
CONTACT_ALPHAS = (0, 30, 60, 85, 89, 89.9, 90)


def state(gap_R: float, alpha_deg: float) -> tuple[float, float]:
    a = math.radians(alpha_deg)
    return R * (1.0 + gap_R) + 0.5 * L * abs(math.cos(a)), a


def main(out: str = "eq6_near_wall.csv") -> None:
    four = electroloc.load_sensor("four-hemispheres").bind(PHYS)
    two = electroloc.load_sensor("two-spheres").bind(PHYS)
    I0_model = float(two.free_values()[0])
    free = dipole_currents_converged(math.inf, 0.0, tolerance=TOL, max_degree=MAXDEG, **PHYS)
    I0_exact = free.I
    print(f"I0 exact {I0_exact:.10e} A, eq.6 {I0_model:.10e} A ({I0_model / I0_exact - 1:+.4%})")
    rows = []
    t0 = time.process_time()
    grid = [(g, a) for g in GAPS for a in ALPHAS] + [(g, a) for g in CONTACT_GAPS for a in CONTACT_ALPHAS]
    for g, adeg in grid:
        d, a = state(g, adeg)
        c = dipole_currents_converged(d, a, tolerance=TOL, max_degree=MAXDEG, **PHYS)
        m = four.measure(np.array([d]), np.array([a]))[0]
        I6 = float(np.ravel(two.measure(d, a))[0])
        assert abs(I6 - m[0]) < 1e-15
        wall_exact = c.I - I0_exact
        row = dict(gap_R=g, alpha_deg=adeg, d=d, alpha=a, degree=c.degree, solver_error=c.error,
                   I_exact=c.I, I_eq6=I6, wall_exact=wall_exact, wall_eq6=I6 - I0_model,
                   rel_wall=(I6 - I0_model) / wall_exact - 1.0,
                   front_exact=c.dI_front, front_eq7=m[1], rear_exact=c.dI_rear, rear_eq7=m[2])
        row["rel_front"] = m[1] / c.dI_front - 1.0 if adeg > 0 else math.nan
        row["rel_rear"] = m[2] / c.dI_rear - 1.0 if adeg > 0 else math.nan
        rows.append(row)
    print(f"{len(rows)} solves, {time.process_time() - t0:.1f} s CPU")
    import pandas as pd

    df = pd.DataFrame(rows)
    df.to_csv(out, index=False)

    main_grid = df[df.gap_R >= 0.1 - 1e-12]
    lines = []
    for chan, ex in (("rel_wall", "wall_exact"), ("rel_front", "front_exact"), ("rel_rear", "rear_exact")):
        for label, sub in (("all", main_grid), (">=1e-7 A", main_grid[main_grid[ex].abs() > FLOOR])):
            sub = sub[np.isfinite(sub[chan])]
            for which in ("idxmin", "idxmax"):
                i = getattr(sub[chan], which)()
                r = sub.loc[i]
                lines.append((chan, label, which[3:], r[chan], r.gap_R, r.alpha_deg, r[ex], r.solver_error,
                              int(r.degree)))
    print("channel   subset    min/max  model/exact-1  gap/R  alpha_deg  exact(A)  solver_err(A)  degree")
    for ln in lines:
        print(f"{ln[0]:9s} {ln[1]:9s} {ln[2]:4s} {ln[3]:+10.4%}  {ln[4]:5.3g}  {ln[5]:6.4g}  {ln[6]:+.4e}  "
              f"{ln[7]:.2e}  {ln[8]}")
    # Independent check of the worst states: 8 degrees finer.
    print("worst states recomputed 8 degrees finer (change of each channel, A):")
    for ln in lines:
        d, a = state(ln[4], ln[5])
        r = df[(df.gap_R == ln[4]) & (df.alpha_deg == ln[5])].iloc[0]
        f = dipole_currents(d, a, degree=int(r.degree) + 8, **PHYS)
        print(f"  gap {ln[4]:g} R alpha {ln[5]:g}: dI {f[0] - r.I_exact:+.1e} {f[1] - r.front_exact:+.1e} "
              f"{f[2] - r.rear_exact:+.1e}")
    # Range per gap (max over headings) for docs/results.md.
    print("per gap: max over alpha of model/exact-1 (wall I, front, rear), and min")
    for g, sub in df.groupby("gap_R"):
        print(f"  {g:5.3g} R: wall {sub.rel_wall.min():+.2%}..{sub.rel_wall.max():+.2%}  "
              f"front {sub.rel_front.min():+.2%}..{sub.rel_front.max():+.2%}  "
              f"rear {sub.rel_rear.min():+.2%}..{sub.rel_rear.max():+.2%}  "
              f"max solver err {sub.solver_error.max():.1e} A")
    # Symmetries: I even and the differences odd in alpha; alpha -> 180 - alpha
    # (tail nearer) swaps the head's and the tail's channels. Checked on the solver.
    print("symmetry checks (solver):")
    for g, adeg in ((0.25, 30.0), (0.1, 89.0), (0.5, 60.0)):
        base = dipole_currents_converged(*state(g, adeg), tolerance=TOL, max_degree=MAXDEG, **PHYS)
        neg = dipole_currents_converged(*state(g, -adeg), tolerance=TOL, max_degree=MAXDEG, **PHYS)
        back = dipole_currents_converged(*state(g, 180 - adeg), tolerance=TOL, max_degree=MAXDEG, **PHYS)
        print(f"  gap {g} R, alpha {adeg}: I(-a)-I(a) {neg.I - base.I:+.1e}, dIf(-a)+dIf(a) "
              f"{neg.dI_front + base.dI_front:+.1e}, dIr(-a)+dIr(a) {neg.dI_rear + base.dI_rear:+.1e}; "
              f"180-a: I {back.I - base.I:+.1e}, dIf(180-a) vs dIr(a) {back.dI_front:+.6e} {base.dI_rear:+.6e}, "
              f"dIr(180-a) vs dIf(a) {back.dI_rear:+.6e} {base.dI_front:+.6e}")
        d, a = state(g, 180 - adeg)
        m = four.measure(np.array([d]), np.array([a]))[0]
        print(f"    eq7 at 180-a: front/exact-1 {m[1] / back.dI_front - 1:+.4%}, rear/exact-1 "
              f"{m[2] / back.dI_rear - 1:+.4%}")


if __name__ == "__main__":
    main(*sys.argv[1:])
