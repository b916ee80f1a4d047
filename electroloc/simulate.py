"""Simulation stage: the world of a scenario -> true trajectory -> logs.

The world is the true trajectory (eq. 8 under the true inputs), each
observed sensor's truth model (``truth``; the sensor itself by default) with
the instrument's gain and offset, the measurement noise and the odometry
errors. What an observer receives is a :class:`~electroloc.logs.Log` per
sensor: the measured inputs and the noisy channels, plus the truth.
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from .errors import DomainError, ScenarioError
from .logs import Log
from .motion import Trajectory, integrate
from .plugins import load_sensor
from .scenario import Scenario, as_scenario

__all__ = ["Measurements", "Simulation", "measured_inputs", "noise_sigmas", "sensor_rng", "simulate"]


@dataclass(frozen=True)
class Measurements:
    """One sensor's channels along a trajectory.

    Attributes
    ----------
    sensor : str
        The observed sensor (its channels).
    channels : tuple of str
    clean : ndarray, A
        Shape ``(n_samples, n_channels)``: the truth model's output through
        the instrument's response (gain, offset), without noise.
    noisy : ndarray, A
        ``clean`` plus independent Gaussian noise of the scenario's standard
        deviation per channel.
    model : str
        The truth model that computed them, with its ``distribution`` and
        ``version``.
    free_values : ndarray (m,), A
        The truth's far-field values through the same response.
    """

    sensor: str
    channels: tuple[str, ...]
    clean: np.ndarray
    noisy: np.ndarray
    model: str = ""
    distribution: str = "?"
    version: str = "?"
    free_values: np.ndarray | None = None


@dataclass(frozen=True)
class Simulation:
    """What :func:`simulate` returns: the scenario, its trajectory, the measured inputs and measurements by sensor.

    Attributes
    ----------
    V_measured, psi_dot_measured : ndarray (T,)
        The inputs as the robot measured them (m/s, rad/s): the true ones
        plus the scenario's odometry noise and bias.
    """

    scenario: Scenario
    trajectory: Trajectory
    measurements: Mapping[str, Measurements]
    V_measured: np.ndarray | None = None
    psi_dot_measured: np.ndarray | None = None

    def to_frame(self):
        """The trajectory with every sensor's noisy channels, one row per sample (``trajectory.csv`` and more)."""
        frame = trajectory_table(self.trajectory, self)
        for sensor, m in self.measurements.items():
            for j, c in enumerate(m.channels):
                frame[f"{sensor}.{c}"] = m.noisy[:, j]
        return frame

    def log(self, sensor: str, y: np.ndarray | None = None, V: np.ndarray | None = None,
            psi_dot: np.ndarray | None = None) -> Log:
        """The log of ``sensor``: measured inputs, noisy channels (or ``y``), truth columns.

        ``y`` (``(T, N, m)``) and ``V``, ``psi_dot`` (``(T, N)``) replace the
        nominal realisation by a batch of Monte Carlo runs.
        """
        m = self.measurements[sensor]
        tr = self.trajectory
        meta = {"truth_model": m.model, "distribution": m.distribution, "version": m.version}
        # simulate() sets both measured inputs.
        return Log(sensor, m.channels, tr.t,
                   self.V_measured if V is None else V, self.psi_dot_measured if psi_dot is None else psi_dot,  # type: ignore[arg-type]
                   m.noisy if y is None else y, tr.d, tr.alpha, m.free_values, None, meta)


def sensor_rng(seed: int, sensor: str, run: int | None = None) -> np.random.Generator:
    """The noise stream of one sensor (or of the odometry, ``sensor="odometry"``) in one scenario.

    Each sensor gets its own stream, keyed by its name, so adding an observer
    on another sensor never changes this sensor's noise. ``run`` selects a
    Monte Carlo realisation (child ``run`` of the sensor's
    ``SeedSequence.spawn``); ``None`` is the single, nominal realisation.
    """
    root = np.random.SeedSequence(seed, spawn_key=(zlib.crc32(sensor.encode("utf-8")),))
    if run is None:
        return np.random.default_rng(root)
    return np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=root.spawn_key + (int(run),)))


def noise_sigmas(scenario: Scenario, channels: tuple[str, ...]) -> np.ndarray:
    """The noise standard deviations (A) of ``channels``, in order."""
    return np.array([scenario.noise[c] for c in channels], dtype=np.float64)


def measured_inputs(scenario: Scenario, trajectory: Trajectory, runs=None) -> tuple[np.ndarray, np.ndarray]:
    """The inputs as measured: true inputs plus the odometry bias and white noise.

    ``runs`` (a sequence of run indices) gives Monte Carlo realisations,
    shape ``(T, len(runs))``, each from its own stream; ``None`` the nominal
    one, shape ``(T,)``. Exact odometry returns the true inputs.
    """
    od = scenario.odometry
    V, w = trajectory.V, trajectory.psi_dot
    if runs is None:
        if od.is_exact:
            return V, w
        rng = sensor_rng(scenario.seed, "odometry")
        noise = rng.standard_normal((len(V), 2))
        return V + od.V_bias + od.V_sigma * noise[:, 0], w + od.psi_dot_bias + od.psi_dot_sigma * noise[:, 1]
    runs = list(runs)
    if od.is_exact:
        return np.broadcast_to(V[:, None], (len(V), len(runs))), np.broadcast_to(w[:, None], (len(w), len(runs)))
    outV = np.empty((len(V), len(runs)))
    outw = np.empty_like(outV)
    for j, run in enumerate(runs):
        noise = sensor_rng(scenario.seed, "odometry", int(run)).standard_normal((len(V), 2))
        outV[:, j] = V + od.V_bias + od.V_sigma * noise[:, 0]
        outw[:, j] = w + od.psi_dot_bias + od.psi_dot_sigma * noise[:, 1]
    return outV, outw


def check_domain(scenario: Scenario, trajectory: Trajectory, sensor: str) -> None:
    """Raise :class:`DomainError` at the first sample outside the truth model's domain for ``sensor``."""
    spec = scenario.truth[sensor]
    model = load_sensor(spec.model)
    bound = model.bind(spec.params)
    margin = np.asarray(bound.margin(trajectory.d, trajectory.alpha), dtype=np.float64)
    bad = np.flatnonzero(~(margin > 0))
    if bad.size:
        k = int(bad[0])
        raise DomainError(
            f"{scenario.path}: the trajectory leaves the validity domain of '{spec.model}' "
            f"at t = {trajectory.t[k]:.4g} s "
            f"(d = {trajectory.d[k]:.4g} m, alpha = {trajectory.alpha[k]:.4g} rad): {bound.domain_reason()}; "
            "shorten 'duration' or change the inputs"
        )


def clean_measurements(scenario: Scenario, trajectory: Trajectory, sensor: str) -> tuple[np.ndarray, np.ndarray]:
    """The truth of ``sensor`` along the trajectory through the instrument's response, and its free values."""
    spec = scenario.truth[sensor]
    channels = load_sensor(sensor).channels
    model = load_sensor(spec.model)
    bound = model.bind(spec.params)
    columns = [model.channels.index(c) for c in channels]
    values = bound.measure(trajectory.d, trajectory.alpha)[:, columns]
    free = np.asarray(bound.free_values())[columns]
    return spec.response.apply(values), spec.response.apply(free)


def simulate(scenario: Scenario | str | os.PathLike[str]) -> Simulation:
    """Integrate eq. (8) under the true inputs and measure every sensor the scenario observes.

    Parameters
    ----------
    scenario : Scenario, or the path of a scenario file

    Returns
    -------
    Simulation

    Raises
    ------
    DomainError
        The trajectory leaves a truth model's domain.
    ScenarioError
        A path that is not a valid scenario, or an observer configuration.
    """

    scenario = as_scenario(scenario)
    if scenario.kind != "scenario":

        raise ScenarioError(scenario.path, None, "is an observer configuration; simulating needs a scenario")
    trajectory = integrate(scenario.inputs, scenario.times, scenario.d0, scenario.alpha0, scenario.pose0)
    for sensor in scenario.sensors:
        check_domain(scenario, trajectory, sensor)
    measurements = {}
    for sensor in scenario.sensors:
        spec = scenario.truth[sensor]
        truth_model = load_sensor(spec.model)
        clean, free = clean_measurements(scenario, trajectory, sensor)
        channels = load_sensor(sensor).channels
        sigma = noise_sigmas(scenario, channels)
        noisy = clean + sensor_rng(scenario.seed, sensor).standard_normal(clean.shape) * sigma
        measurements[sensor] = Measurements(sensor, channels, clean, noisy, spec.model, truth_model.distribution,
                                            truth_model.version, free)
    V_meas, w_meas = measured_inputs(scenario, trajectory)
    return Simulation(scenario, trajectory, measurements, V_meas, w_meas)


def trajectory_table(trajectory: Trajectory, simulation: Simulation | None = None):
    """``trajectory.csv`` as a DataFrame: ``t, x, y, psi, d, alpha, V, psi_dot`` (SI, rad), the true inputs.

    With odometry errors in the scenario, ``V_measured`` and
    ``psi_dot_measured`` follow.
    """
    import pandas as pd

    cols: dict[str, Any] = {
        "t": trajectory.t, "x": trajectory.x, "y": trajectory.y, "psi": trajectory.psi,
        "d": trajectory.d, "alpha": trajectory.alpha, "V": trajectory.V, "psi_dot": trajectory.psi_dot,
    }
    if simulation is not None and not simulation.scenario.odometry.is_exact:
        cols["V_measured"] = simulation.V_measured
        cols["psi_dot_measured"] = simulation.psi_dot_measured
    return pd.DataFrame(cols)


def measurements_table(t: np.ndarray, m: Measurements):
    """``measurements-<sensor>.csv`` as a DataFrame: ``t``, noisy channels, then ``<channel>_clean`` (A)."""
    import pandas as pd

    columns = {"t": t}
    columns.update({c: m.noisy[:, i] for i, c in enumerate(m.channels)})
    columns.update({f"{c}_clean": m.clean[:, i] for i, c in enumerate(m.channels)})
    return pd.DataFrame(columns)
