"""How good is a sensor model? Its error against a reference model, mapped and along trajectories.

``electroloc validate`` compares a model (say ``two-spheres``, eq. 6) with a
reference (say ``two-spheres-exact``, the multipole solution of Laplace's
equation) channel by channel:

* **the error map**: over the gap between the nearer sphere and the wall,
  in sphere radii, and the angle ``alpha``, every channel's absolute error
  (A), relative error, error in units of the noise standard deviation, and
  the relative error of its wall part ``g - g_free`` (what the observers
  use; a model can be good on the total current and poor on the wall
  signal);
* **the free values**: each model's far-field value, and their difference
  in A, relative, and in noise standard deviations (an error in ``I_0``
  shifts detection);
* **along a scenario's true trajectory**: the model's error at every
  sample, in noise standard deviations.

The reference's own stated error (solver and interpolation, for a
tabulated model) is reported beside the differences, so that a difference
smaller than it is not read as the model's.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import DomainError, ElectrolocError, ParameterError
from .plugins import load_sensor
from .sensor import PHYSICAL_KEYS
from .simulate import simulate

if TYPE_CHECKING:
    from numpy.typing import ArrayLike

__all__ = ["GAP_GRID", "ALPHA_GRID", "ErrorMap", "TrajectoryErrors", "error_along", "error_map"]

#: Default gaps (nearer sphere surface to wall), in sphere radii.
GAP_GRID = (0.25, 0.35, 0.5, 0.7, 1.0, 1.4, 2.0, 2.8, 4.0, 5.6, 8.0, 11.0, 16.0, 23.0, 32.0, 45.0, 64.0)
#: Default angles, in degrees (0 to 180: head nearer, then tail nearer).
ALPHA_GRID = tuple(float(a) for a in range(0, 181, 5))

MAP_COLUMNS = ("gap_over_R", "alpha_deg", "d", "alpha", "channel", "model", "reference", "abs_error",
               "rel_error", "sigmas", "wall_model", "wall_reference", "wall_abs_error", "wall_rel_error",
               "wall_sigmas", "reference_error")


@dataclass(frozen=True)
class ErrorMap:
    """A model's error against a reference over (gap / R, alpha).

    Attributes
    ----------
    model, reference : str
    params : mapping
    noise : mapping
        Noise standard deviation per channel (A).
    gaps, alphas : ndarray
        The grid: gaps in radii, angles in rad.
    values : dict
        Per channel, arrays of shape ``(len(gaps), len(alphas))``: ``model``,
        ``reference`` (A), ``abs_error`` (A), ``rel_error``, ``sigmas``, and
        the same of the wall part ``g - g_free``: ``wall_model``,
        ``wall_reference``, ``wall_abs_error`` (A), ``wall_rel_error``,
        ``wall_sigmas``; NaN outside either model's domain.
    free : dict
        Per channel: ``(model, reference)`` far-field values (A).
    reference_error : dict
        Per channel, the reference's stated error (A), if it states one.
    """

    model: str
    reference: str
    params: Mapping[str, Any]
    noise: Mapping[str, float]
    gaps: np.ndarray
    alphas: np.ndarray
    values: dict
    free: dict
    reference_error: dict = field(default_factory=dict)

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(self.values)

    def to_frame(self):
        """``error_map.csv``: one row per (gap, alpha, channel); see :data:`MAP_COLUMNS`."""
        import pandas as pd

        frames = []
        G, A = np.meshgrid(self.gaps, self.alphas, indexing="ij")
        R, L = float(self.params["radius"]), float(self.params["spacing"])
        D = R * (1.0 + G) + 0.5 * L * np.abs(np.cos(A))
        for c, v in self.values.items():
            frames.append(pd.DataFrame({
                "gap_over_R": G.ravel(), "alpha_deg": np.degrees(A).ravel(), "d": D.ravel(), "alpha": A.ravel(),
                "channel": c, "model": v["model"].ravel(), "reference": v["reference"].ravel(),
                "abs_error": v["abs_error"].ravel(), "rel_error": v["rel_error"].ravel(),
                "sigmas": v["sigmas"].ravel(), "wall_model": v["wall_model"].ravel(),
                "wall_reference": v["wall_reference"].ravel(), "wall_abs_error": v["wall_abs_error"].ravel(),
                "wall_rel_error": v["wall_rel_error"].ravel(), "wall_sigmas": v["wall_sigmas"].ravel(),
                "reference_error": self.reference_error.get(c, np.nan),
            }))
        return pd.concat(frames, ignore_index=True)[list(MAP_COLUMNS)]

    def summary(self):
        """One row per channel: the free values and the error's range over the map."""
        import pandas as pd

        rows = []
        for c, v in self.values.items():
            fm, fr = self.free[c]
            sigma = self.noise.get(c, math.nan)
            w = v["wall_rel_error"]
            gaps = self.gaps[:, None] * np.ones_like(w)
            far = np.isfinite(w) & (gaps >= 16)
            mid = np.isfinite(w) & (gaps >= 2) & (gaps < 16)
            near = np.isfinite(w) & (gaps < 1)
            rows.append({
                "model": self.model, "reference": self.reference, "channel": c,
                "free_model": fm, "free_reference": fr, "free_abs_error": fm - fr,
                "free_rel_error": (fm - fr) / fr if abs(fr) > 0 else np.nan,
                "free_sigmas": (fm - fr) / sigma if sigma and sigma > 0 else np.nan,
                "max_sigmas": float(np.nanmax(np.abs(v["sigmas"]))) if np.isfinite(v["sigmas"]).any() else np.nan,
                "wall_rel_error_far_median": float(np.median(w[far])) if far.any() else np.nan,
                "wall_rel_error_mid_median": float(np.median(w[mid])) if mid.any() else np.nan,
                "wall_rel_error_near_min": float(np.min(w[near])) if near.any() else np.nan,
                "wall_rel_error_near_max": float(np.max(w[near])) if near.any() else np.nan,
                "reference_error": self.reference_error.get(c, np.nan),
            })
        return pd.DataFrame(rows)


def _bound(name: str, params: Mapping[str, Any]):

    model = load_sensor(name)
    own = {k: v for k, v in params.items() if k in {s.key for s in model.own_parameters()}}
    physical = {k: v for k, v in params.items() if k in ("conductivity", "tension", "radius", "spacing",
                                                          "wall_reflection")}
    return model.bind({**physical, **own})


def _check_known(params: Mapping[str, Any], *names: str) -> None:
    """Refuse a parameter that none of the models ``names`` reads (a misspelt key must not be ignored)."""

    known = set(PHYSICAL_KEYS)
    for name in names:
        known |= {s.key for s in load_sensor(name).own_parameters()}
    unknown = sorted(str(k) for k in params if k not in known)
    if unknown:
        raise ParameterError(f"validate: unknown parameter '{unknown[0][:40]}': neither {' nor '.join(names)} reads "
                             f"it; known: {', '.join(sorted(known))}", unknown[0], params[unknown[0]])


def _reference_error(bound) -> dict[str, float]:
    table = getattr(bound, "table", None)
    if table is None:
        return {}
    err = np.maximum(table.solver_error, table.interpolation_error)
    return {c: float(err[table.channels.index(c)]) for c in bound.channels if c in table.channels}


def error_map(model: str, reference: str, params: Mapping[str, Any], noise: Mapping[str, float] | None = None,
              gaps: ArrayLike = GAP_GRID, alphas_deg: ArrayLike = ALPHA_GRID,
              channels: Sequence[str] | None = None) -> ErrorMap:
    """The error map of ``model`` against ``reference`` (see the module docstring).

    Parameters
    ----------
    model, reference : str
        Installed sensor plugins; the reference must measure the model's channels.
    params : mapping
        Physical parameters and either model's own ones (each takes its own).
    noise : mapping, optional
        Noise standard deviation per channel (A), for the ``sigmas`` columns.
    gaps : sequence of float
        Gaps between the nearer sphere's surface and the wall, in radii (> 0).
    alphas_deg : sequence of float
        Angles in degrees.
    """
    _check_known(params, model, reference)
    bm, br = _bound(model, params), _bound(reference, params)
    chans = tuple(channels or bm.channels)
    missing = [c for c in chans if c not in br.channels]
    if missing:
        raise ElectrolocError(f"validate: the reference '{reference}' has no channel {', '.join(missing)} of '{model}'")
    gaps = np.asarray(gaps, dtype=np.float64)
    alphas = np.radians(np.asarray(alphas_deg, dtype=np.float64))
    if gaps.size == 0 or alphas.size == 0 or np.any(gaps <= 0):
        raise ElectrolocError("validate: the gaps (in radii, > 0) and angles must be non-empty")
    R, L = float(bm.params["radius"]), float(bm.params["spacing"])
    G, A = np.meshgrid(gaps, alphas, indexing="ij")
    D = R * (1.0 + G) + 0.5 * L * np.abs(np.cos(A))
    inside = (np.asarray(bm.margin(D, A)) > 0) & (np.asarray(br.margin(D, A)) > 0)
    noise = dict(noise or {})
    ym = np.full(D.shape + (len(bm.channels),), np.nan)
    yr = np.full(D.shape + (len(br.channels),), np.nan)
    ym[inside] = bm.measure(D[inside], A[inside])
    yr[inside] = br.measure(D[inside], A[inside])
    fm_all, fr_all = np.asarray(bm.free_values()), np.asarray(br.free_values())
    values, free = {}, {}
    for c in chans:
        jm, jr = bm.channels.index(c), br.channels.index(c)
        m, r = ym[..., jm], yr[..., jr]
        fm, fr = float(fm_all[jm]), float(fr_all[jr])
        wall_m, wall_r = m - fm, r - fr
        sigma = noise.get(c)
        # The wall part's relative error, model / reference - 1 (negative: the
        # model's wall signal is too weak), only where the reference's wall
        # signal stands clear: 10 noise sigmas, or 1e-6 of its largest value.
        floor = 10.0 * sigma if sigma else 1e-6 * float(np.nanmax(np.abs(wall_r)))
        with np.errstate(divide="ignore", invalid="ignore"):
            rel = np.where(r != 0, (m - r) / np.abs(r), np.nan)
            wall_rel = np.where(np.abs(wall_r) > floor, wall_m / wall_r - 1.0, np.nan)
        values[c] = {
            "model": m, "reference": r, "abs_error": m - r, "rel_error": rel,
            "sigmas": (m - r) / sigma if sigma else np.full(m.shape, np.nan),
            "wall_model": wall_m, "wall_reference": wall_r, "wall_abs_error": wall_m - wall_r,
            "wall_rel_error": wall_rel,
            "wall_sigmas": (wall_m - wall_r) / sigma if sigma else np.full(m.shape, np.nan),
        }
        free[c] = (fm, fr)
    return ErrorMap(model, reference, dict(params), noise, gaps, alphas, values, free, _reference_error(br))


@dataclass(frozen=True)
class TrajectoryErrors:
    """A model's error at every sample of a trajectory, in noise standard deviations."""

    scenario: str
    sensor: str
    model: str
    reference: str
    t: np.ndarray
    d: np.ndarray
    alpha: np.ndarray
    channels: tuple[str, ...]
    model_values: np.ndarray
    reference_values: np.ndarray
    sigmas: np.ndarray
    wall_sigmas: np.ndarray

    def to_frame(self):
        """``along-<sensor>.csv``: ``t, d, alpha``, then per channel the model, the reference, the error in sigmas,
        and the error of the wall part in sigmas (the free values' difference removed)."""
        import pandas as pd

        cols: dict[str, Any] = {"t": self.t, "d": self.d, "alpha": self.alpha}
        for j, c in enumerate(self.channels):
            cols[f"{c}_model"] = self.model_values[:, j]
            cols[f"{c}_reference"] = self.reference_values[:, j]
            cols[f"{c}_sigmas"] = self.sigmas[:, j]
            cols[f"{c}_wall_sigmas"] = self.wall_sigmas[:, j]
        return pd.DataFrame(cols)


def error_along(scenario, sensor: str, model: str, reference: str, trajectory=None) -> TrajectoryErrors:
    """The error of ``model`` against ``reference`` along ``scenario``'s true trajectory, in noise sigmas."""

    if trajectory is None:
        trajectory = simulate(scenario).trajectory
    bm = _bound(model, scenario.sensor_params(model))
    br = _bound(reference, scenario.sensor_params(reference))
    chans = tuple(bm.channels)
    missing = [c for c in chans if c not in br.channels]
    if missing:
        raise ElectrolocError(f"validate: the reference '{reference}' has no channel {', '.join(missing)} of '{model}'")
    cols = [br.channels.index(c) for c in chans]
    d, a = trajectory.d, trajectory.alpha
    for bound, name in ((bm, model), (br, reference)):
        margin = np.asarray(bound.margin(d, a))
        if not np.all(margin > 0):
            k = int(np.flatnonzero(~(margin > 0))[0])

            raise DomainError(f"{scenario.path}: the trajectory leaves the domain of '{name}' at t = "
                              f"{trajectory.t[k]:.4g} s: {bound.domain_reason()}")
    ym = bm.measure(d, a)
    yr = br.measure(d, a)[:, cols]
    sigma = np.array([scenario.noise.get(c, np.nan) for c in chans])
    fm = np.asarray(bm.free_values())
    fr = np.asarray(br.free_values())[cols]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (ym - yr) / sigma
        w = ((ym - fm) - (yr - fr)) / sigma
    return TrajectoryErrors(scenario.name, sensor, model, reference, trajectory.t, d, a, chans, ym, yr, s, w)
