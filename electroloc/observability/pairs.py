"""Indistinguishable state pairs: proven symmetries and the numerical search.

See :mod:`electroloc.observability` for the method.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..errors import ScenarioError
from ..motion import StepInputs, Trajectory, rk4_increment, wrap_angle
from ..symmetry import StateMap, Symmetry, find_symmetries, zero_mask

if TYPE_CHECKING:  # pragma: no cover
    from ..scenario import ObservabilitySettings, Scenario
    from ..sensor import SensorModel

#: A pair is indistinguishable when its RMS noise-normalised output gap is at most this.
GAP_LIMIT = 1.0

#: Grid over (d, alpha) whose local minima of the output gap seed the least-squares starts.
GRID_D = 24
GRID_ALPHA = 48

#: Penalty weight (noise units per scaled unit) keeping the search outside the ball around X1.
BALL_PENALTY = 1.0e4

#: Two answers of one window tie when their output gaps differ by at most
#: ``TIE_RTOL * smaller + TIE_ATOL`` (noise units): well above rounding and
#: the spread of the optimiser's converged gaps between scipy releases, well
#: below any difference the data could show.
TIE_RTOL = 1.0e-6
TIE_ATOL = 1.0e-9

#: A symmetry fixes the true state when it moves its angle by at most this (rad).
FIXED_TOL = 1.0e-9


#: Memory (bytes) one block of the grid's paths may take in the pair search,
#: and the bytes one path sample costs there per channel and besides
#: (measured: the four-hemispheres model's compiled expressions take about
#: 100 bytes per point and channel at their peak).
GRID_BLOCK_BYTES = 64 * 2**20
GRID_BYTES_PER_SAMPLE = 48
GRID_BYTES_PER_CHANNEL_SAMPLE = 130


def grid_blocks(points: int, samples: int, channels: int) -> list[slice]:
    """Slices of ``points`` grid points whose paths of ``samples`` samples fit :data:`GRID_BLOCK_BYTES`."""
    per_point = samples * (GRID_BYTES_PER_SAMPLE + GRID_BYTES_PER_CHANNEL_SAMPLE * channels)
    size = max(1, min(points, GRID_BLOCK_BYTES // max(per_point, 1)))
    return [slice(i, min(i + size, points)) for i in range(0, points, size)]


# --------------------------------------------------------------- window simulation
@dataclass(frozen=True)
class WindowPaths:
    """RK4 paths of eq. (8) over one window, for any initial state at once.

    The stage angles of step ``k`` are ``alpha_0 + dalpha_k + c`` with ``c``
    fixed by the inputs, so each step's ``delta_d`` is
    ``cos(alpha_0) delta_d(dalpha_k) + sin(alpha_0) delta_d(dalpha_k + pi/2)``
    exactly (the cosine addition formula). Two calls of
    :func:`electroloc.motion.rk4_increment` therefore give the path from any
    ``(d_0, alpha_0)`` in a few operations: what makes the search cheap.

    Attributes
    ----------
    dalpha : ndarray, rad
        ``alpha_k - alpha_0``, shape ``(n + 1,)``; it depends on the inputs only.
    cum0, cum90 : ndarray, m
        Cumulative ``delta_d`` of the steps started from ``dalpha`` and from
        ``dalpha + pi/2``, shape ``(n + 1,)``, starting at 0.
    """

    dalpha: np.ndarray
    cum0: np.ndarray
    cum90: np.ndarray

    @classmethod
    def build(cls, dalpha: np.ndarray, u: StepInputs, dt: float) -> WindowPaths:
        """From the window's angle increments and its ``n`` steps' inputs (``dt`` in s)."""
        dalpha = np.asarray(dalpha, dtype=np.float64)
        step0, _, _ = rk4_increment(dalpha[:-1], u, dt, jacobian=False)
        step90, _, _ = rk4_increment(dalpha[:-1] + np.pi / 2, u, dt, jacobian=False)
        zero = np.zeros(1)
        return cls(dalpha, np.concatenate([zero, np.cumsum(step0)]), np.concatenate([zero, np.cumsum(step90)]))

    def path(self, d0: float, alpha0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The path from ``(d0, alpha0)`` (m, rad).

        Returns
        -------
        d, alpha : ndarray
            Shape ``(n + 1,)`` (m, rad).
        A : ndarray, m/rad
            ``d d_k / d alpha0`` along the path (``d d_k / d d0 = 1``).
        """
        c, s = math.cos(alpha0), math.sin(alpha0)
        d = d0 + c * self.cum0 + s * self.cum90
        A = -s * self.cum0 + c * self.cum90
        return d, alpha0 + self.dalpha, A


def gap_of(y1: np.ndarray, y2: np.ndarray, sigma: np.ndarray) -> np.ndarray:
    """RMS over the samples of the whitened output difference ``|R^-1/2 (y2 - y1)|``.

    ``y1``, ``y2`` have shape ``(..., n_samples, m)`` (A); the result is
    dimensionless, shape ``(...)``. 1 means the outputs differ by one noise
    standard deviation per sample on average. Summing the channels before
    averaging (rather than averaging over channels too) keeps a sensor with
    more channels from diluting a difference seen in one of them.
    """
    return np.sqrt(np.mean(np.sum(((y2 - y1) / sigma) ** 2, axis=-1), axis=-1))


def output_gap(model: SensorModel, params: Mapping[str, float], sigma: np.ndarray, path1, path2,
               chunk: int = 8192) -> float:
    """:func:`gap_of` between the outputs along two paths ``(d, alpha)`` (m, rad).

    The outputs are made ``chunk`` samples at a time, so that a symmetry
    holding over a whole long run costs no more memory than its paths.
    """
    n = len(path1[0])
    total = 0.0
    for start in range(0, n, max(1, int(chunk))):
        block = slice(start, start + max(1, int(chunk)))
        y1 = model.bind(params).measure(path1[0][block], path1[1][block])
        y2 = model.bind(params).measure(path2[0][block], path2[1][block])
        total += float(np.sum(((y2 - y1) / sigma) ** 2))
    return math.sqrt(total / n) if n else float("nan")


def _lowest_valid_distance(model: SensorModel, params: Mapping[str, float]) -> float:
    """Smallest ``d`` (m) inside the domain for every angle, plus a radius of clearance.

    Assumes the domain clearance has the form ``d - h(alpha)`` (true of the
    default :meth:`SensorModel.domain_expression`), sampled on 721 angles.
    """
    probe = 10.0
    angles = np.linspace(-np.pi, np.pi, 721)
    h = probe - model.bind(params).margin(np.full_like(angles, probe), angles)
    return float(np.max(h)) + float(params["radius"])


@dataclass(frozen=True)
class Pair:
    """One pair of states found indistinguishable over ``[t_start, t_end]`` (s; m, rad)."""

    observer: str
    t_start: float
    t_end: float
    d1: float
    alpha1: float
    d2: float
    alpha2: float
    output_gap: float
    kind: str
    map: str = ""


def angle_offset(alpha2: float, alpha1: float) -> float:
    """``alpha2 - alpha1`` taken in ``[0, 2 pi)`` (rad): the tie-break key of :func:`search_window`."""
    return float(np.mod(alpha2 - alpha1, 2.0 * np.pi))


def stabiliser(symmetries: Sequence[Symmetry], x1: tuple[float, float], holds: Sequence[bool]) -> tuple[StateMap, ...]:
    """The maps of the proven symmetries that hold on a window and fix its true state.

    Parameters
    ----------
    symmetries : sequence of Symmetry
        The sensor's proven symmetries (:func:`electroloc.symmetry.find_symmetries`).
    x1 : (float, float)
        The true state at the window start (m, rad).
    holds : sequence of bool
        For each symmetry, whether its input condition holds on the whole window.

    Returns
    -------
    tuple of StateMap
        Maps ``T`` with ``T(X1) = X1`` (to :data:`FIXED_TOL` rad). For such a
        map, ``X2`` and ``T(X2)`` match ``X1``'s output equally well: the
        search must choose between them by a rule, not by the optimiser.
    """
    out = []
    for sym, ok in zip(symmetries, holds):
        if not ok:
            continue
        _, image = sym.map.apply(x1[0], x1[1])
        if abs(float(wrap_angle(float(image) - x1[1]))) <= FIXED_TOL:
            out.append(sym.map)
    return tuple(out)


def _orbit(z: np.ndarray, maps: Sequence[StateMap]) -> list[np.ndarray]:
    """``z`` and its images under ``maps`` (which leave ``d`` unchanged)."""
    out = [np.asarray(z, dtype=np.float64)]
    for tmap in maps:
        d, a = tmap.apply(z[0], z[1])
        out.append(np.array([float(d), float(a)]))
    return out


def _canonical(z: np.ndarray, z1: np.ndarray, maps: Sequence[StateMap]) -> np.ndarray:
    """The member of ``z``'s orbit under ``maps`` with the smallest :func:`angle_offset` from ``z1``.

    Maps that fix ``z1`` keep the box round it (``alpha1 +- pi``) and the
    excluded ball: the image is kept in the box by unwrapping it next to ``z1``.
    """
    best = min(_orbit(z, maps), key=lambda w: (angle_offset(w[1], z1[1]), w[0]))
    return np.array([best[0], z1[1] + float(wrap_angle(best[1] - z1[1]))])


def _quantised(values: np.ndarray) -> np.ndarray:
    """Each value rounded to 9 significant digits, for orderings that last-bit rounding cannot flip."""
    return np.array([float(f"{v:.9g}") for v in np.asarray(values, dtype=np.float64)])


def _grid_starts(
    model: SensorModel, params: Mapping[str, float], sigma: np.ndarray, y1: np.ndarray, paths: WindowPaths,
    z1: np.ndarray, lo: np.ndarray, hi: np.ndarray, refs: np.ndarray, separation: float, starts: int,
    maps: Sequence[StateMap] = (),
) -> list[np.ndarray]:
    """The ``starts`` best local minima of the output gap on a grid over the box, outside the ball.

    Minima are taken canonical under ``maps`` (:func:`_canonical`) and
    duplicates dropped, so that two mirror images of one basin take one
    start; they are ordered by their gap to 9 significant digits, then by
    angle offset and distance, so that near-equal gaps are ordered by rule.
    """
    d_grid = np.linspace(lo[0], hi[0], GRID_D)
    a_grid = lo[1] + (hi[1] - lo[1]) * np.arange(GRID_ALPHA) / GRID_ALPHA  # periodic: hi is lo + 2 pi
    D, Al = np.meshgrid(d_grid, a_grid, indexing="ij")
    bound = model.bind(params)
    flat_d, flat_a = D.ravel(), Al.ravel()
    valid = np.empty(flat_d.shape, dtype=bool)
    gap = np.empty(flat_d.shape)
    # The grid's paths in blocks of points, so that a window of many samples
    # costs GRID_BLOCK_BYTES, not GRID_D * GRID_ALPHA paths at once (a 10^5-sample
    # window would need tens of GB). Each point's arithmetic is unchanged.
    for block in grid_blocks(len(flat_d), len(paths.dalpha), len(sigma)):
        c, s = np.cos(flat_a[block])[:, None], np.sin(flat_a[block])[:, None]
        d_path = flat_d[block][:, None] + c * paths.cum0 + s * paths.cum90
        a_path = flat_a[block][:, None] + paths.dalpha
        with np.errstate(all="ignore"):
            valid[block] = np.all(bound.margin(d_path, a_path) > 0, axis=-1)
            gap[block] = gap_of(y1, bound.measure(d_path, a_path), sigma)
        del d_path, a_path
    valid, gap = valid.reshape(D.shape), gap.reshape(D.shape)
    outside = np.hypot((D - z1[0]) / refs[0], (Al - z1[1]) / refs[1]) > separation
    gap = np.where(valid & outside & np.isfinite(gap), gap, np.inf)
    # A local minimum is no worse than its 8 neighbours (the angle wraps round).
    padded = np.pad(gap, ((1, 1), (0, 0)), constant_values=np.inf)
    is_min = np.isfinite(gap)
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            if di or dj:
                neighbour = np.roll(padded, -dj, axis=1)[1 + di : 1 + di + GRID_D]
                is_min &= gap <= neighbour
    idx = np.flatnonzero(is_min.ravel())
    points = [_canonical(np.array([D.ravel()[i], Al.ravel()[i]]), z1, maps) for i in idx]
    if not points:
        return []
    offsets = np.array([angle_offset(p[1], z1[1]) for p in points])
    dists = np.array([p[0] for p in points])
    order = np.lexsort((dists, offsets, _quantised(gap.ravel()[idx])))
    kept: list[np.ndarray] = []
    for i in order:
        if all(np.linalg.norm((points[i] - k) / refs) > 1e-9 for k in kept):
            kept.append(points[i])
        if len(kept) == starts:
            break
    return kept


def search_window(
    model: SensorModel,
    params: Mapping[str, float],
    sigma: np.ndarray,
    x1: tuple[float, float],
    paths: WindowPaths,
    refs: np.ndarray,
    separation: float,
    starts: int,
    d_low: float,
    maps: Sequence[StateMap] = (),
) -> tuple[float, float, float] | None:
    """Search one window for a state far from ``x1`` with the same output.

    Parameters
    ----------
    model, params, sigma
        The sensor, its parameters and the channels' noise (A).
    x1 : (float, float)
        The true state at the window start (m, rad).
    paths : WindowPaths
        The window's motion (inputs and step).
    refs : ndarray
        ``(d_ref, alpha_ref)``: the scaled distance is ``|(X2 - X1) / refs|``.
    separation : float
        Radius of the excluded ball, in scaled units.
    starts : int
        Number of least-squares starts.
    d_low : float, m
        Lower bound of ``d2``.
    maps : sequence of StateMap, optional
        Proven symmetries that hold on the window and fix ``x1``
        (:func:`stabiliser`): each answer's images under them are
        candidates too, equally good.

    Returns
    -------
    (d2, alpha2, gap) or None
        The best state found outside the ball whose path stays inside the
        model's domain (``alpha2`` wrapped into ``(-pi, pi]``), with its
        output gap (:func:`gap_of`); ``None`` if no start produced one.

    Notes
    -----
    The box is ``d2 in [d_low, 2 d1 + d_ref]``, ``alpha2 in [alpha1 - pi,
    alpha1 + pi]``. The starts are the ``starts`` lowest local minima of the
    gap on a ``GRID_D x GRID_ALPHA`` grid over the box, outside the ball:
    every basin the grid resolves gets a start, and nothing is placed at a
    known symmetric state. From each, ``least_squares`` (TRF, analytic
    Jacobian) minimises the noise-normalised output difference plus a
    penalty ``BALL_PENALTY * max(0, separation - |(X2 - X1)/refs|)``. A
    minimiser the penalty holds just inside the ball (within 10 % of its
    radius) is moved radially onto the sphere, and its gap is evaluated
    there; one deeper inside is dropped.

    **Ties are broken by rule, never by the optimiser.** The candidates are
    every admissible minimiser and its images under ``maps``. Those whose
    gap is within ``TIE_RTOL`` (relative) plus ``TIE_ATOL`` of the smallest
    tie, and the one reported among them has the smallest angle offset
    ``(alpha2 - alpha1) mod 2 pi``, then the smallest ``d2``. Under a
    mirror fixing ``X1`` (``alpha -> -alpha`` at ``alpha1 = 0``) that is
    the image with ``alpha2 - alpha1`` in ``[0, pi]``.
    """
    from scipy.optimize import least_squares

    z1 = np.array(x1, dtype=np.float64)
    d1_path, a1_path, _ = paths.path(z1[0], z1[1])
    y1 = model.bind(params).measure(d1_path, a1_path)
    lo = np.array([min(d_low, z1[0]), z1[1] - np.pi])
    hi = np.array([2.0 * z1[0] + refs[0], z1[1] + np.pi])
    cache: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}

    def evaluate(z):
        key = (float(z[0]), float(z[1]))
        if key not in cache:
            cache.clear()  # least_squares asks for fun and jac at the same point, then moves on
            d, alpha, A = paths.path(*key)
            r = ((model.bind(params).measure(d, alpha) - y1) / sigma).ravel()
            H = model.bind(params).jacobian(d, alpha) / sigma[None, :, None]  # (n+1, m, 2)
            jac = np.stack([H[:, :, 0].ravel(), (H[:, :, 0] * A[:, None] + H[:, :, 1]).ravel()], axis=1)
            delta = (np.array(key) - z1) / refs
            dist = float(np.linalg.norm(delta))
            pen_row = np.zeros(2)
            if 0 < dist < separation:
                pen_row = -BALL_PENALTY * delta / (refs * dist)
            r = np.concatenate([r, [BALL_PENALTY * max(0.0, separation - dist)]])
            cache[key] = (r, np.vstack([jac, pen_row[None, :]]))
        return cache[key]

    candidates: list[tuple[float, float, float]] = []
    with np.errstate(all="ignore"):
        for z0 in _grid_starts(model, params, sigma, y1, paths, z1, lo, hi, refs, separation, starts, maps):
            try:
                sol = least_squares(lambda z: evaluate(z)[0], z0, jac=lambda z: evaluate(z)[1], bounds=(lo, hi),
                                    x_scale=refs, method="trf", max_nfev=100)
            except (ValueError, np.linalg.LinAlgError):  # a start that met the singularity (non-finite residual)
                continue
            z = sol.x
            dist = float(np.linalg.norm((z - z1) / refs))
            if dist < separation:
                # The penalty leaves a minimiser pressed against the ball a hair
                # inside it: move it radially onto the sphere, where it is admissible.
                if dist < 0.9 * separation:
                    continue
                z = z1 + (z - z1) * (separation / dist)
            for w in _orbit(z, maps):
                d, alpha, _ = paths.path(float(w[0]), float(w[1]))
                if not np.all(model.bind(params).margin(d, alpha) > 0):
                    continue
                gap = float(gap_of(y1, model.bind(params).measure(d, alpha), sigma))
                if np.isfinite(gap):
                    candidates.append((float(w[0]), float(wrap_angle(w[1])), gap))
    if not candidates:
        return None
    smallest = min(c[2] for c in candidates)
    tied = [c for c in candidates if c[2] <= smallest * (1.0 + TIE_RTOL) + TIE_ATOL]
    return min(tied, key=lambda c: (angle_offset(c[1], z1[1]), c[0]))


def _noise(scenario: Scenario, model: SensorModel) -> np.ndarray:
    sigma = np.array([scenario.noise[c] for c in model.channels], dtype=np.float64)
    for c, value in zip(model.channels, sigma):
        if not value > 0:
            raise ScenarioError(scenario.path, f"noise.{c}", "must be > 0 for the observability analysis, "
                                                             "which measures everything against the noise")
    return sigma


def search_pairs(
    scenario: Scenario,
    settings: ObservabilitySettings,
    trajectory: Trajectory,
    observer: str,
    model: SensorModel,
    steps: StepInputs | None = None,
    params: Mapping[str, float] | None = None,
) -> list[Pair]:
    """The numerical search for indistinguishable pairs on consecutive windows.

    Windows of ``settings.window`` seconds tile the trajectory from ``t = 0``
    (a last, shorter remainder is not searched). Each window's best match
    (:func:`search_window`) becomes a ``search`` pair when its output gap is
    at most :data:`GAP_LIMIT`. The sensor's proven symmetries that hold on a
    window and fix its true state (:func:`stabiliser`) decide between
    equally good mirror answers.

    Parameters
    ----------
    scenario, settings, trajectory
        The scenario, the settings in force and its true trajectory.
    observer : str
        Observer name written in each pair.
    model : SensorModel
        The observer's sensor.
    steps : StepInputs, optional
        The trajectory's RK4 step inputs (sampled from the scenario if omitted).
    params : mapping, optional
        The model's parameters, its own included (``sensor_parameters``: a
        numeric model's grid); default the scenario's for ``model``.

    Returns
    -------
    list of Pair
    """
    t = trajectory.t
    dt = scenario.dt
    if steps is None:
        steps = StepInputs.sample(scenario.inputs, t[:-1], dt)
    sigma = _noise(scenario, model)
    refs = np.array([settings.d_ref, settings.alpha_ref], dtype=np.float64)
    window_steps = max(1, int(round(settings.window / dt)))
    if params is None:
        params = scenario.sensor_params(model.name) if hasattr(scenario, "sensor_params") else scenario.params
    d_low = _lowest_valid_distance(model, params)
    # Symmetry proofs need the model's expressions; a numeric model has none to prove.
    symmetries = find_symmetries(model) if model.supports("symbolic") else ()
    inputs_now = {"V": trajectory.V, "psi_dot": trajectory.psi_dot}
    # Where each symmetry's input condition holds; a window needs it at every sample.
    conditions = [zero_mask(len(t), inputs_now, sym.required_zero) for sym in symmetries]
    pairs = []
    for first in range(0, len(t) - window_steps, window_steps):
        last = first + window_steps
        paths = WindowPaths.build(trajectory.alpha[first:last + 1] - trajectory.alpha[first],
                                  steps.at(slice(first, last)), dt)
        x1 = (float(trajectory.d[first]), float(trajectory.alpha[first]))
        maps = stabiliser(symmetries, x1, [bool(mask[first:last + 1].all()) for mask in conditions])
        found = search_window(model, params, sigma, x1, paths, refs,
                              settings.search_separation, settings.search_starts, d_low, maps)
        if found is not None and found[2] <= GAP_LIMIT:
            pairs.append(Pair(observer, float(t[first]), float(t[last]), x1[0], float(wrap_angle(x1[1])),
                              found[0], found[1], found[2], "search"))
    return pairs


