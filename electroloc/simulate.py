"""Simulation stage: scenario -> true trajectory -> clean and noisy measurements."""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .errors import DomainError
from .motion import Trajectory, integrate
from .plugins import load_sensor
from .scenario import Scenario


@dataclass(frozen=True)
class Measurements:
    """One sensor's channels along a trajectory.

    Attributes
    ----------
    sensor : str
        Plugin name.
    channels : tuple of str
        Channel names (columns of the arrays).
    clean : ndarray, A
        Shape ``(n_samples, n_channels)``: the model's output.
    noisy : ndarray, A
        ``clean`` plus independent Gaussian noise of the scenario's standard
        deviation per channel.
    """

    sensor: str
    channels: tuple[str, ...]
    clean: np.ndarray
    noisy: np.ndarray


@dataclass(frozen=True)
class Simulation:
    """What :func:`simulate` returns: the scenario, its trajectory and measurements by sensor."""

    scenario: Scenario
    trajectory: Trajectory
    measurements: Mapping[str, Measurements]


def sensor_rng(seed: int, sensor: str, run: int | None = None) -> np.random.Generator:
    """The noise stream of one sensor in one scenario.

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


def check_domain(scenario: Scenario, trajectory: Trajectory, sensor: str) -> None:
    """Raise :class:`DomainError` at the first sample outside ``sensor``'s validity domain."""
    model = load_sensor(sensor)
    margin = model.margin(trajectory.d, trajectory.alpha, scenario.params)
    bad = np.flatnonzero(~(margin > 0))
    if bad.size:
        k = int(bad[0])
        raise DomainError(
            f"{scenario.path}: the trajectory leaves the validity domain of '{sensor}' at t = {trajectory.t[k]:.4g} s "
            f"(d = {trajectory.d[k]:.4g} m, alpha = {trajectory.alpha[k]:.4g} rad): a sphere comes within "
            f"radius ({scenario.params['radius']:g} m) of the wall; shorten 'duration' or change the inputs"
        )


def simulate(scenario: Scenario) -> Simulation:
    """Integrate eq. (8) and measure every sensor the scenario uses.

    Parameters
    ----------
    scenario : Scenario

    Returns
    -------
    Simulation

    Raises
    ------
    DomainError
        The trajectory brings a sphere within ``radius`` of the wall.
    """
    trajectory = integrate(scenario.inputs, scenario.times, scenario.d0, scenario.alpha0, scenario.pose0)
    measurements = {}
    for sensor in scenario.sensors:
        check_domain(scenario, trajectory, sensor)
        model = load_sensor(sensor)
        clean = model.measure(trajectory.d, trajectory.alpha, scenario.params)
        sigma = noise_sigmas(scenario, model.channels)
        noisy = clean + sensor_rng(scenario.seed, sensor).standard_normal(clean.shape) * sigma
        measurements[sensor] = Measurements(sensor, model.channels, clean, noisy)
    return Simulation(scenario, trajectory, measurements)


def trajectory_table(trajectory: Trajectory):
    """``trajectory.csv`` as a DataFrame: ``t, x, y, psi, d, alpha, V, psi_dot`` (SI, rad)."""
    import pandas as pd

    return pd.DataFrame(
        {
            "t": trajectory.t,
            "x": trajectory.x,
            "y": trajectory.y,
            "psi": trajectory.psi,
            "d": trajectory.d,
            "alpha": trajectory.alpha,
            "V": trajectory.V,
            "psi_dot": trajectory.psi_dot,
        }
    )


def measurements_table(t: np.ndarray, m: Measurements):
    """``measurements-<sensor>.csv`` as a DataFrame: ``t``, noisy channels, then ``<channel>_clean`` (A)."""
    import pandas as pd

    columns = {"t": t}
    columns.update({c: m.noisy[:, i] for i, c in enumerate(m.channels)})
    columns.update({f"{c}_clean": m.clean[:, i] for i, c in enumerate(m.channels)})
    return pd.DataFrame(columns)
