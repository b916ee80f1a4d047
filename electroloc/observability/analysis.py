"""The observability analysis of a scenario: the three answers for each observer, and its tables.

See :mod:`electroloc.observability` for the method.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import ScenarioError, shown
from ..motion import StepInputs, Trajectory, wrap_angle
from ..plugins import load_sensor
from ..scenario import as_scenario
from ..scenario.schema import block
from ..simulate import simulate
from ..symmetry import Symmetry, find_symmetries, zero_runs
from .fisher import FisherResult, fisher_along
from .lie import LieMatrix, RankResult, check_alpha_dependence, exact_rank, input_derivatives, lie_matrix, rank_along
from .pairs import Pair, WindowPaths, _noise, output_gap, search_pairs

if TYPE_CHECKING:  # pragma: no cover
    import pandas as pd

    from ..scenario import ObservabilitySettings, Scenario

#: Columns of ``observability.csv``, ``indistinguishable.csv`` and the summary, in order.
OBSERVABILITY_COLUMNS = (
    "t", "observer", "rank", "tol", "sigma_min", "sigma_max", "cond", "weak_d", "weak_alpha", "rank_exact",
    "fim_eig_min", "fim_eig_max", "crb_d", "crb_alpha",
)
PAIR_COLUMNS = ("observer", "t_start", "t_end", "d1", "alpha1", "d2", "alpha2", "output_gap", "kind", "map")
SUMMARY_COLUMNS = (
    "test", "observer", "rank_min", "rank_max", "share_full_rank",
    "crb_d_median", "crb_d_worst", "crb_alpha_median", "crb_alpha_worst", "share_practically_observable",
)

#: A sample is *practically observable* when one window of its data alone
#: bounds the state this tightly (Cramer-Rao, one standard deviation):
#: ``crb_d <= PRACTICAL_D_FRACTION * d`` and ``crb_alpha <= PRACTICAL_ALPHA``.
#: At d = 1 m these are the convergence tolerances of Table II (0.05 m,
#: 0.05 rad); the distance bound scales with d, because what a robot needs
#: from a far wall is its distance to a few per cent, not to 5 cm.
PRACTICAL_D_FRACTION = 0.05
PRACTICAL_ALPHA = 0.05  # rad


@dataclass(frozen=True)
class ObserverObservability:
    """Everything the analysis found for one observer (arrays over the samples)."""

    observer: str
    sensor: str
    lie: LieMatrix | None  # None for a numeric model (no Lie derivatives)
    ranks: RankResult
    rank_exact: np.ndarray  # float, NaN where no exact check was done
    fisher: FisherResult
    symmetries: tuple[Symmetry, ...]
    pairs: tuple[Pair, ...]


@dataclass(frozen=True)
class ObservabilityResult:
    """The observability analysis of one scenario.

    Attributes
    ----------
    scenario : Scenario
    settings : ObservabilitySettings
        The settings used (the scenario's, with any override applied).
    trajectory : Trajectory
        The true trajectory analysed.
    observers : tuple of ObserverObservability
        One per observer of the scenario, in order.
    """

    scenario: Any
    settings: Any
    trajectory: Trajectory
    observers: tuple[ObserverObservability, ...]

    def to_frame(self) -> pd.DataFrame:
        """``observability.csv``: rank, singular values and Fisher information per sample and observer."""
        return self.table()

    def table(self) -> pd.DataFrame:
        """``observability.csv``: one row per observer and sample."""
        import pandas as pd

        # Each column is built once, at its final length, and handed over
        # uncopied: at 10^6 samples a concat of per-observer frames would
        # hold the whole table twice.
        t = self.trajectory.t
        obs = self.observers

        def column(get) -> np.ndarray:
            return np.concatenate([np.asarray(get(ob)) for ob in obs])

        names = [ob.observer for ob in obs]
        codes = np.repeat(np.arange(len(obs)), len(t))
        if len(set(names)) == len(names):
            observer = pd.Categorical.from_codes(codes, categories=names)
        else:  # pragma: no cover - the scenario's observer names are unique
            observer = np.array(names, dtype=object)[codes]
        exact = column(lambda ob: ob.rank_exact)
        missing = np.isnan(exact)
        data = {
            "t": np.tile(t, len(obs)), "observer": observer,
            "rank": column(lambda ob: ob.ranks.rank), "tol": column(lambda ob: ob.ranks.tol),
            "sigma_min": column(lambda ob: ob.ranks.sigma_min), "sigma_max": column(lambda ob: ob.ranks.sigma_max),
            "cond": column(lambda ob: ob.ranks.cond),
            "weak_d": column(lambda ob: ob.ranks.weak_d), "weak_alpha": column(lambda ob: ob.ranks.weak_alpha),
            "rank_exact": pd.arrays.IntegerArray(np.where(missing, 0, exact).astype(np.int64), missing),
            "fim_eig_min": column(lambda ob: ob.fisher.eig_min), "fim_eig_max": column(lambda ob: ob.fisher.eig_max),
            "crb_d": column(lambda ob: ob.fisher.crb_d), "crb_alpha": column(lambda ob: ob.fisher.crb_alpha),
        }
        return pd.DataFrame(data, columns=list(OBSERVABILITY_COLUMNS), copy=False)

    def pairs_table(self) -> pd.DataFrame:
        """``indistinguishable.csv``: one row per pair."""
        import pandas as pd

        rows = [p.__dict__ for ob in self.observers for p in ob.pairs]
        return pd.DataFrame(rows, columns=list(PAIR_COLUMNS))

    def summary(self) -> pd.DataFrame:
        """Rows of ``observability_summary.csv`` for this scenario."""
        import pandas as pd

        rows = []
        for ob in self.observers:
            rank = ob.ranks.rank
            known = np.isfinite(rank)  # a numeric model has no rank (NaN): left empty
            rows.append({
                "test": self.scenario.name, "observer": ob.observer,
                "rank_min": int(rank[known].min()) if known.any() else None,
                "rank_max": int(rank[known].max()) if known.any() else None,
                "share_full_rank": float(np.mean(rank[known] == 2)) if known.any() else np.nan,
                **practical_observability(ob.fisher, self.trajectory.d),
            })
        return pd.DataFrame(rows, columns=list(SUMMARY_COLUMNS))


def practical_observability(fisher: FisherResult, d: np.ndarray) -> dict[str, float]:
    """What the rank means in practice: the Cramer-Rao bounds over a run, and how often they are tight.

    Parameters
    ----------
    fisher : FisherResult
        The windowed Fisher information along the run.
    d : ndarray, m
        The true distance at each sample.

    Returns
    -------
    dict
        ``crb_d_median``, ``crb_d_worst`` (m), ``crb_alpha_median``,
        ``crb_alpha_worst`` (rad): median and largest bound over the samples
        whose window fits in the run (``inf`` where the FIM is singular);
        ``share_practically_observable``: the fraction of those samples with
        ``crb_d <= PRACTICAL_D_FRACTION * d`` and ``crb_alpha <=
        PRACTICAL_ALPHA``. All NaN if no window fits.
    """
    full = ~np.isnan(fisher.crb_d)
    if not full.any():
        return dict.fromkeys(SUMMARY_COLUMNS[5:], float("nan"))
    crb_d, crb_alpha = fisher.crb_d[full], fisher.crb_alpha[full]
    tight = (crb_d <= PRACTICAL_D_FRACTION * np.asarray(d, dtype=np.float64)[full]) & (crb_alpha <= PRACTICAL_ALPHA)
    return {
        "crb_d_median": float(np.median(crb_d)), "crb_d_worst": float(np.max(crb_d)),
        "crb_alpha_median": float(np.median(crb_alpha)), "crb_alpha_worst": float(np.max(crb_alpha)),
        "share_practically_observable": float(np.mean(tight)),
    }


def settings_for(scenario: Scenario, order: int | None = None) -> ObservabilitySettings:
    """The scenario's observability settings with an optional ``order`` override.

    Raises
    ------
    ScenarioError
        ``order`` is given and is not an integer from 1 to the documented
        maximum of ``observability.order`` (4: the symbolic Lie derivatives
        grow several-fold per order; order 4 takes about a minute to build,
        order 5 several, order 8 hours).
    """

    settings = scenario.observability
    if order is None:
        return settings
    most = int(block("observability")["order"].maximum)  # type: ignore[arg-type]  # the schema sets it
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) or not 1 <= order <= most:
        raise ScenarioError(scenario.path, "observability.order",
                            f"the --order override must be an integer from 1 to {most} (the documented maximum), "
                            f"got {shown(order)}")
    return replace(settings, order=int(order))



def analyse_observer(scenario: Scenario, settings: ObservabilitySettings, trajectory: Trajectory,
                     observer) -> ObserverObservability:
    """Run the three analyses for one observer (see the module docstring).

    Parameters
    ----------
    scenario : Scenario
    settings : ObservabilitySettings
    trajectory : Trajectory
        The true trajectory (from :func:`electroloc.simulate.simulate`).
    observer : ObserverSpec

    Returns
    -------
    ObserverObservability
    """

    model = load_sensor(observer.sensor)
    symbolic = model.supports("symbolic")
    if symbolic:
        check_alpha_dependence(model)
    sigma = _noise(scenario, model)
    # The observer's own model parameters (calibrated ones included), not the world's.
    params = dict(observer.params) if getattr(observer, "params", None) else scenario.sensor_params(observer.sensor)
    t = trajectory.t
    dt = scenario.dt
    refs = np.array([settings.d_ref, settings.alpha_ref], dtype=np.float64)

    lie = None
    rank_exact = np.full(len(t), np.nan)
    if symbolic:
        # Rank along the trajectory.
        lie = lie_matrix(model, settings.order)
        u_all = input_derivatives(t, trajectory.V, trajectory.psi_dot, settings.order - 1)
        row_scale = settings.time_scale ** lie.row_order / np.tile(sigma, settings.order + 1)
        ranks = rank_along(lie, trajectory.d, trajectory.alpha, u_all, params, row_scale, refs, settings.rank_tol)

        # Exact rank at the structural points alpha = k pi, psi_dot (and derivatives) = 0.
        k_pi = np.round(trajectory.alpha / np.pi)
        on_axis = np.abs(trajectory.alpha - k_pi * np.pi) <= 1e-12
        still = np.ones(len(t), dtype=bool)
        for (name, _k), values in u_all.items():
            if name == "psi_dot":
                still &= values == 0.0
        structural = on_axis & still
        for k in np.unique(k_pi[structural]).astype(int):
            rank_exact[structural & (k_pi == k)] = exact_rank(lie, int(k))
    else:
        # A numeric model has no Lie derivatives: the rank is left empty and
        # the Fisher information below gives the (practical) observability.
        nan = np.full(len(t), np.nan)
        ranks = RankResult(nan, nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy(), nan.copy())

    # Degree of observability.
    steps = StepInputs.sample(scenario.inputs, t[:-1], dt)
    window_steps = max(1, int(round(settings.window / dt)))
    fisher = fisher_along(model, params, trajectory, steps, dt, sigma, window_steps, refs, settings.rank_tol)

    # Indistinguishable pairs: proven symmetries on the windows where they apply...
    pairs: list[Pair] = []
    symmetries = find_symmetries(model) if symbolic else ()
    inputs_now = {"V": trajectory.V, "psi_dot": trajectory.psi_dot}
    for sym in symmetries:
        for first, last in zero_runs(t, inputs_now, sym.required_zero):
            d1, a1 = float(trajectory.d[first]), float(trajectory.alpha[first])
            d2, a2 = sym.map.apply(d1, a1)
            sl = slice(first, last + 1)
            paths = WindowPaths.build(trajectory.alpha[sl] - trajectory.alpha[first], steps.at(slice(first, last)), dt)
            path1 = (trajectory.d[sl], trajectory.alpha[sl])
            if abs(float(d2) - d1) < 1e-12 and abs(float(wrap_angle(float(a2) - a1))) < 1e-12:
                # The truth lies on the map's fixed line (alpha = 0 for the
                # mirror), so T(X1) = X1. What is indistinguishable there are
                # the neighbours either side of it (the paper's X1, X2 of
                # Fig. 12): report the pair at alpha1 +- xi/2 instead.
                half = 0.5 * settings.search_separation * settings.alpha_ref
                a1 = a1 + half
                d2, a2 = sym.map.apply(d1, a1)
                path1 = paths.path(d1, a1)[:2]
            # The image starts at T(X1) and is driven by the same inputs.
            p2 = paths.path(float(d2), float(a2))
            if not (np.all(model.bind(params).margin(p2[0], p2[1]) > 0)
                    and np.all(model.bind(params).margin(path1[0], path1[1]) > 0)):
                continue
            gap = output_gap(model, params, sigma, path1, p2[:2])
            pairs.append(Pair(observer.name, float(t[first]), float(t[last]), d1,
                              float(wrap_angle(a1)), float(d2), float(a2), gap, "symmetry", sym.label))

    # ... and a numerical search on consecutive windows.
    pairs += search_pairs(scenario, settings, trajectory, observer.name, model, steps, params)
    return ObserverObservability(observer.name, model.name, lie, ranks, rank_exact, fisher, symmetries, tuple(pairs))


def analyse(
    scenario: Scenario | str | os.PathLike[str], order: int | None = None, trajectory: Trajectory | None = None
) -> ObservabilityResult:
    """The observability analysis of every observer of a scenario.

    Parameters
    ----------
    scenario : Scenario, or the path of a scenario file
    order : int, optional
        Overrides ``observability.order`` (>= 1).
    trajectory : Trajectory, optional
        The true trajectory; simulated from the scenario when omitted.

    Returns
    -------
    ObservabilityResult

    Raises
    ------
    ScenarioError
        A bad ``order``, a zero noise, or no observer to analyse.
    PluginError
        An observer's sensor does not depend on ``alpha``.
    DomainError
        The trajectory leaves a sensor's validity domain.
    """

    scenario = as_scenario(scenario)
    settings = settings_for(scenario, order)
    if not scenario.observers:
        raise ScenarioError(scenario.path, "observers", "the observability analysis needs at least one observer")
    if trajectory is None:

        trajectory = simulate(scenario).trajectory
    # The analysis depends on the sensor, not on the filter: two observers on
    # one sensor (e.g. an EKF and a UKF) share it, relabelled.
    by_sensor: dict[str, ObserverObservability] = {}
    observers = []
    for ob in scenario.observers:
        if ob.sensor not in by_sensor:
            by_sensor[ob.sensor] = analyse_observer(scenario, settings, trajectory, ob)
        done = by_sensor[ob.sensor]
        observers.append(replace(done, observer=ob.name, pairs=tuple(replace(p, observer=ob.name) for p in done.pairs)))
    return ObservabilityResult(scenario, settings, trajectory, tuple(observers))
