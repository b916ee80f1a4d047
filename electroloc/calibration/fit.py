"""Fitting a sensor's calibration to a log with known geometry.

The instrument is modelled per channel as ``y = gain * g(d, alpha; p) + offset
+ noise``: ``g`` is the sensor model, ``p`` its physical parameters. From a
calibration log with truth columns (the robot's ``d`` and ``alpha`` known,
from a motion-capture system or a calibration rig), the chosen unknowns
(``gain`` and ``offset`` per channel, and optionally ``conductivity``,
``radius``, ``spacing``) are fitted by least squares on the residuals
``(model - y) / sigma``, sigma the configuration's noise per channel.

Standard errors come from the Jacobian at the solution,
``cov = s^2 (J^T J)^-1`` with ``s^2`` the reduced chi-square of the fit (so
they reflect the residuals' actual scatter). A fit whose scaled Jacobian is
rank-deficient is refused as not identifiable, naming the combination of
unknowns the log cannot separate: a gain and the conductivity (the current
is proportional to both), or a difference channel's gain when the robot never
came near the wall.

The far-field segment (samples where the model's wall signal on the
detection channel is below a tenth of the noise) gives each channel's free
value ``I_0`` directly, as the mean of the measurements there with its
standard error.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from ..errors import ElectrolocError, ScenarioError
from ..plausibility import check_log
from ..plugins import load_sensor
from ..scenario.calibration import CALIBRATION_PARAMETERS, PHYSICAL_FIT, Calibration

__all__ = ["CALIBRATION_PARAMETERS", "Calibration", "calibrate"]

#: A scaled singular value below this fraction of the largest means "not identifiable".
IDENTIFIABILITY = 1e-7


def _describe_null(vector: np.ndarray, names: Sequence[str]) -> str:
    """The unknowns a null direction involves, largest first (at least two: a degeneracy needs two)."""
    order = np.argsort(-np.abs(vector))
    big = [names[i] for i in order if abs(vector[i]) >= 0.05 * abs(vector[order[0]])]
    if len(big) < 2:
        big = [names[i] for i in order[:2]]
    return " and ".join(big[:4])


def calibrate(log, config, sensor: str, fit: Sequence[str] = ("gain", "offset")) -> Calibration:
    """Fit a calibration of ``sensor`` from ``log`` (see the module docstring).

    Parameters
    ----------
    log : Log
        With truth columns ``d``, ``alpha``.
    config : Scenario
        A configuration (or scenario) giving the sensor's nominal
        parameters (physical and own) and the noise per channel.
    sensor : str
        The sensor model to calibrate.
    fit : sequence of str
        Unknowns, from :data:`CALIBRATION_PARAMETERS`.

    Returns
    -------
    Calibration

    Raises
    ------
    ScenarioError
        The log has no truth, a channel's noise is 0, an unknown is not
        fittable for this model, the fit does not converge, or it is not
        identifiable from the log (the reason names the unknowns).
    """
    import scipy.optimize


    fit = tuple(dict.fromkeys(fit))
    unknown = [f for f in fit if f not in CALIBRATION_PARAMETERS]
    if unknown or not fit:
        raise ElectrolocError(f"--fit: unknown quantity '{unknown[0] if unknown else ''}'; choose from "
                              f"{', '.join(CALIBRATION_PARAMETERS)}")
    model = load_sensor(sensor)
    if not log.has_truth:
        raise ScenarioError(log.path, "columns d, alpha", "a calibration log needs the truth columns d and alpha")
    if log.path is not None:  # a recorded log, however it was read: the same checks as the command's
        check_log(log, config, sensor)
    physical = [p for p in fit if p in PHYSICAL_FIT]
    if physical and not model.supports("symbolic"):
        raise ElectrolocError(f"--fit: fitting {', '.join(physical)} needs a symbolic model: '{model.name}' is "
                              "tabulated for one parameter set; fit gain and offset, or calibrate a symbolic "
                              "model's effective parameters")
    channels = model.channels
    sigma = np.array([config.noise[c] for c in channels], dtype=np.float64)
    if np.any(sigma <= 0):
        c = channels[int(np.argmin(sigma))]
        raise ScenarioError(config.path, f"noise.{c}", "must be > 0: the fit weighs each channel by its noise")
    base = dict(config.sensor_params(sensor))
    y = np.asarray(log.y, dtype=np.float64)
    if y.ndim != 2:
        raise ElectrolocError("calibrate: a single log is needed, not a batch")
    rows = np.isfinite(y).all(axis=1)
    d, alpha, y = log.d[rows], log.alpha[rows], y[rows]
    bound0 = model.bind(base)
    margin = np.asarray(bound0.margin(d, alpha))
    if not np.all(margin > 0):
        i = int(np.flatnonzero(~(margin > 0))[0])
        raise ScenarioError(log.path, "columns d, alpha", f"the truth at t = {log.t[rows][i]:.4g} s is outside "
                                                          f"the domain of '{model.name}': {bound0.domain_reason()}")
    m = len(channels)
    n = len(d)

    names: list[str] = []
    x0: list[float] = []
    lower: list[float] = []
    upper: list[float] = []
    if "gain" in fit:
        names += [f"gain[{c}]" for c in channels]
        x0 += [1.0] * m
        lower += [1e-6] * m
        upper += [1e6] * m
    if "offset" in fit:
        names += [f"offset[{c}]" for c in channels]
        x0 += [0.0] * m
        lower += [-np.inf] * m
        upper += [np.inf] * m
    for p in physical:
        names.append(p)
        x0.append(float(base[p]))
        lower.append(1e-12)
        upper.append(np.inf)
    scale = np.array([1.0 if nm.startswith("gain") else (sigma[channels.index(nm[7:-1])] if nm.startswith("offset")
                                                          else abs(x0[i]) or 1.0) for i, nm in enumerate(names)])
    x0 = np.array(x0) / scale
    lo, hi = np.array(lower) / scale, np.array(upper) / scale

    def unpack(z: np.ndarray):
        x = z * scale
        k = 0
        gain = np.ones(m)
        offset = np.zeros(m)
        if "gain" in fit:
            gain = x[k:k + m]
            k += m
        if "offset" in fit:
            offset = x[k:k + m]
            k += m
        params = dict(base)
        for p in physical:
            params[p] = float(x[k])
            k += 1
        return gain, offset, params

    def predicted(z: np.ndarray) -> np.ndarray:
        gain, offset, params = unpack(z)
        try:
            bound = model.bind(params)
        except ElectrolocError:
            return np.full((n, m), np.nan)
        return gain * bound.measure(d, alpha) + offset

    def residual(z: np.ndarray) -> np.ndarray:
        r = ((predicted(z) - y) / sigma).ravel()
        return np.where(np.isfinite(r), r, 1e10)

    try:
        # Tolerances of 1e-10, not tighter: the Jacobian is a finite difference, whose
        # rounding keeps a trust-region step from ever reducing the cost by 1e-12 of
        # itself on a well-posed but correlated fit (gain and offset), which then
        # ran out of evaluations; 1e-10 gives the same solution to 6 digits.
        sol = scipy.optimize.least_squares(residual, x0, bounds=(lo, hi), method="trf", x_scale="jac",
                                           max_nfev=200 * (len(x0) + 1), xtol=1e-10, ftol=1e-10, gtol=1e-10)
    except (ValueError, np.linalg.LinAlgError, FloatingPointError) as exc:
        raise ScenarioError(log.path, None, f"the calibration fit failed: {str(exc)[:200]}") from None
    if not sol.success or sol.status <= 0:
        raise ScenarioError(log.path, None, f"the calibration fit did not converge ({sol.message}); check the log "
                                            "and the configuration's nominal parameters")
    J = sol.jac
    norms = np.linalg.norm(J, axis=0)
    if np.any(norms == 0):
        raise ScenarioError(log.path, None, f"{names[int(np.argmin(norms))]} is not identifiable from this log: the "
                                            "residuals do not depend on it (did the robot come near the wall?)")
    Js = J / norms
    _, sv, vt = np.linalg.svd(Js, full_matrices=False)
    if sv[-1] < IDENTIFIABILITY * sv[0]:
        # The null direction in the column-scaled coordinates: each entry says how much its unknown takes part.
        combo = _describe_null(vt[-1], names)
        raise ScenarioError(log.path, None, f"the calibration is not identifiable from this log: {combo} change the "
                                            "residuals alike (a singular Jacobian); fit fewer quantities, or record "
                                            "nearer the wall and at more headings")
    dof = max(n * m - len(x0), 1)
    chi2 = float(2.0 * sol.cost / dof)
    # cov(z) = s^2 (J^T J)^-1 through the SVD of the column-scaled Jacobian.
    inv = (vt.T / sv**2) @ vt
    cov = chi2 * inv / np.outer(norms, norms)
    se = np.sqrt(np.diag(cov)) * scale
    gain, offset, params = unpack(sol.x)
    zero_se = np.zeros(m)
    gain_se = se[:m] if "gain" in fit else zero_se
    k = m if "gain" in fit else 0
    offset_se = se[k:k + m] if "offset" in fit else zero_se
    k += m if "offset" in fit else 0
    param_se = {p: float(se[k + i]) for i, p in enumerate(physical)}
    resid = predicted(sol.x) - y

    # The far-field segment: where the model's wall signal is below sigma / 10. Even there the wall
    # is not absent (9 m from the aquarium's wall it still adds -3e-8 A, 1.5 standard errors of a
    # 270-sample mean), so the model's own wall signal, at the fitted gain, is taken out of each
    # sample before averaging: what is left is the model's error on a signal already below sigma / 10.
    bound_fit = model.bind(params)
    free_model = np.asarray(bound_fit.free_values(), dtype=np.float64)
    wall_model = np.asarray(bound_fit.measure(d, alpha), dtype=np.float64) - free_model
    j = channels.index(model.detection)
    far = np.abs(wall_model[:, j]) < 0.1 * sigma[j]
    far_field: dict[str, Any] | None = None
    if far.sum() >= 10:
        correction = (gain * wall_model[far]).mean(axis=0)
        mean = y[far].mean(axis=0) - correction
        far_field = {"samples": int(far.sum()), "free": tuple(float(v) for v in mean),
                     "free_se": tuple(float(v) for v in sigma / math.sqrt(far.sum())),
                     "wall_correction": tuple(float(v) for v in correction)}
        if "offset" not in fit:
            # No fitted offset: the far field gives it (gain applied to the model's free value).
            offset = mean - gain * free_model
            offset_se = sigma / math.sqrt(far.sum())
    unknown_cov = cov * np.outer(scale, scale)
    sha = log.sha256  # of the bytes read_log read: the file is not opened again
    result = Calibration(
        sensor=sensor, channels=tuple(channels), gain=tuple(float(v) for v in gain),
        gain_se=tuple(float(v) for v in gain_se), offset=tuple(float(v) for v in offset),
        offset_se=tuple(float(v) for v in offset_se), parameters=dict(model.check_params(params)),
        parameter_se=param_se, fitted=fit, reduced_chi2=chi2,
        residual_rms=tuple(float(v) for v in np.sqrt(np.mean(resid**2, axis=0))), samples=int(n),
        far_field=far_field, distribution=model.distribution, version=model.version, log=log.path, log_sha256=sha,
        unknowns=tuple(names), covariance=tuple(tuple(float(v) for v in row) for row in unknown_cov),
        free_value=tuple(float(v) for v in gain * free_model + offset),
        residuals=resid / sigma, t=log.t[rows], d=d,
    )
    free_se: tuple[float, ...]
    if "offset" not in fit and far_field:
        # The offset was set so that the calibrated free value is the far-field mean: its error is the mean's.
        free_se = tuple(float(v) for v in far_field["free_se"])
    else:
        free_se = tuple(math.sqrt(v) for v in result.free_value_variance(model))
    return dataclasses.replace(result, free_value_se=free_se)
