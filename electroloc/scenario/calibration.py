"""The calibration file: written by ``electroloc calibrate``, applied by ``estimate`` and ``observe``.

Part of the world (docs/architecture.md): a scenario's observer names a calibration file
(``observers[i].calibration``) and :mod:`electroloc.scenario.build` applies it, so the record
(:class:`Calibration`) and its file live here, below the fit (:mod:`electroloc.calibration.fit`)
that makes one; :mod:`electroloc.calibration` re-exports every name.

A YAML document (docs/calibration.md)::

    electroloc_calibration: 1
    sensor: two-spheres
    provider: {distribution: electroloc-two-spheres, version: 0.2.0}
    fitted: [gain, offset]
    parameters: {conductivity: 0.01, tension: 1.0, radius: 0.05, spacing: 1.0, wall_reflection: 1.0}
    parameter_se: {}
    channels:
      I: {gain: 1.0201, gain_se: 1.1e-05, offset: 1.98e-07, offset_se: 3.6e-10}
    far_field: {samples: 400, free: {I: 3.3652e-03}, free_se: {I: 5.0e-10}}
    fit: {samples: 1401, reduced_chi2: 1.003, residual_rms: {I: 1.0e-08}}
    log: {file: calibration-log.csv, sha256: ...}

Applying one to an observer (``observers[i].calibration``) replaces the
observer's fitted physical parameters and sets its response (gain, offset
per channel). It is refused when made for another sensor, or when a
parameter it did not fit differs from the observer's (it was made for
another parameter set).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import ParameterError, ScenarioError, shown
from ..sensor import Response
from .schema import Reader, number
from .yamlio import load_yaml

__all__ = ["CALIBRATION_PARAMETERS", "FORMAT_VERSION", "PHYSICAL_FIT", "Calibration", "apply_calibration",
           "calibration_text", "read_calibration", "write_calibration"]

#: What may be fitted: per-channel gain and offset, and these physical parameters.
CALIBRATION_PARAMETERS = ("gain", "offset", "conductivity", "radius", "spacing")
PHYSICAL_FIT = ("conductivity", "radius", "spacing")

#: Format 2 adds the fitted unknowns' covariance and the calibrated free value; format 1 files are
#: still read (without them, so an observer's R is not inflated).
FORMAT_VERSION = 2
READ_VERSIONS = (1, 2)


@dataclass(frozen=True)
class Calibration:
    """A fitted calibration (see :mod:`electroloc.calibration.fit`).

    Attributes
    ----------
    sensor : str
        The sensor model it was fitted for, with ``distribution`` and ``version``.
    channels : tuple of str
    gain, gain_se : tuple of float
        Per channel (1).
    offset, offset_se : tuple of float
        Per channel (A).
    parameters : mapping
        Every parameter of the model as used: the fitted ones at their
        fitted values, the others as configured.
    parameter_se : mapping
        Standard errors of the fitted physical parameters.
    fitted : tuple of str
        The unknowns fitted (a subset of :data:`CALIBRATION_PARAMETERS`).
    far_field : mapping or None
        ``{"samples": n, "free": (per channel, A), "free_se": (...)}`` from
        the far-field segment, when the log has one.
    reduced_chi2 : float
        Sum of squared noise-normalised residuals over the degrees of freedom.
    residual_rms : tuple of float
        Per channel (A).
    samples : int
        Samples used.
    log : str or None, log_sha256 : str or None
        The calibration log.
    unknowns : tuple of str
        The fitted unknowns in the order of ``covariance``: ``gain[<channel>]``,
        ``offset[<channel>]`` and the physical parameters' names.
    covariance : tuple of tuples of float, or None
        Their full covariance (units: 1 for a gain, A for an offset, the
        parameter's for a physical parameter; products of those off the
        diagonal). A gain and an offset fitted together are correlated at
        nearly -1, so the standard errors alone say little about the
        calibrated model; :meth:`free_value_variance` uses the whole matrix.
        ``None`` for a file of format 1, which did not store it.
    free_value, free_value_se : tuple of float, or None
        Per channel (A): the calibrated model's far-field value
        ``gain * g(inf; p) + offset`` and its standard error from the full
        covariance; an observer's default ``R`` adds its square (docs/calibration.md).
    """

    sensor: str
    channels: tuple[str, ...]
    gain: tuple[float, ...]
    gain_se: tuple[float, ...]
    offset: tuple[float, ...]
    offset_se: tuple[float, ...]
    parameters: Mapping[str, float]
    parameter_se: Mapping[str, float]
    fitted: tuple[str, ...]
    reduced_chi2: float
    residual_rms: tuple[float, ...]
    samples: int
    far_field: Mapping[str, Any] | None = None
    distribution: str = "?"
    version: str = "?"
    log: str | None = None
    log_sha256: str | None = None
    unknowns: tuple[str, ...] = ()
    covariance: tuple[tuple[float, ...], ...] | None = None
    free_value: tuple[float, ...] | None = None
    free_value_se: tuple[float, ...] | None = None
    residuals: np.ndarray | None = field(default=None, repr=False, compare=False)
    t: np.ndarray | None = field(default=None, repr=False, compare=False)
    d: np.ndarray | None = field(default=None, repr=False, compare=False)

    def response(self):
        """The :class:`~electroloc.sensor.Response` an observer applies."""

        return Response(tuple(self.gain), tuple(self.offset))

    def free_value_variance(self, model) -> tuple[float, ...]:
        """The variance of each channel's calibrated free value ``gain * g(inf; p) + offset`` (A^2).

        First order in the fitted unknowns, with their full covariance: the
        gradient is ``g(inf)`` for a gain, 1 for an offset and ``gain * dg(inf)/dp``
        (a central difference) for a physical parameter. Zeros when the file
        holds no covariance (format 1).

        Parameters
        ----------
        model : SensorModel
            The calibrated sensor model (its ``bind`` and ``free_values``).
        """
        m = len(self.channels)
        if not self.covariance or not self.unknowns:
            return (0.0,) * m
        cov = np.asarray(self.covariance, dtype=np.float64)
        params = dict(self.parameters)
        free = np.asarray(model.bind(params).free_values(), dtype=np.float64)
        grad = np.zeros((m, len(self.unknowns)))
        for k, name in enumerate(self.unknowns):
            if name.startswith("gain["):
                c = self.channels.index(name[5:-1])
                grad[c, k] = free[c]
            elif name.startswith("offset["):
                grad[self.channels.index(name[7:-1]), k] = 1.0
            else:
                step = 1e-6 * abs(float(params[name])) or 1e-9
                up = np.asarray(model.bind({**params, name: float(params[name]) + step}).free_values())
                down = np.asarray(model.bind({**params, name: float(params[name]) - step}).free_values())
                grad[:, k] = np.asarray(self.gain) * (up - down) / (2.0 * step)
        variance = np.einsum("ck,kl,cl->c", grad, cov, grad)
        return tuple(float(max(v, 0.0)) for v in variance)

    def to_frame(self):
        """One row per fitted quantity: ``quantity, channel, value, standard_error, unit``."""
        import pandas as pd

        rows = []
        for j, c in enumerate(self.channels):
            if "gain" in self.fitted:
                rows.append(("gain", c, self.gain[j], self.gain_se[j], "1"))
            if "offset" in self.fitted:
                rows.append(("offset", c, self.offset[j], self.offset_se[j], "A"))
            elif self.offset[j] != 0.0:  # derived from the far-field segment, and applied
                rows.append(("offset_from_far_field", c, self.offset[j], self.offset_se[j], "A"))
        units = {"conductivity": "S/m", "radius": "m", "spacing": "m"}
        for p in PHYSICAL_FIT:
            if p in self.fitted:
                rows.append((p, "", float(self.parameters[p]), float(self.parameter_se[p]), units[p]))
        if self.free_value is not None and self.free_value_se is not None:
            for j, c in enumerate(self.channels):
                rows.append(("calibrated_free_value", c, self.free_value[j], self.free_value_se[j], "A"))
        if self.far_field:
            for j, c in enumerate(self.channels):
                rows.append(("far_field_value", c, self.far_field["free"][j], self.far_field["free_se"][j], "A"))
        return pd.DataFrame(rows, columns=["quantity", "channel", "value", "standard_error", "unit"])


class _Quoted(str):
    """A string value the file writes in quotes, so that no reader takes it for a number or a boolean."""


def _quote_strings(value: Any) -> Any:
    # Keys stay plain (they are electroloc's own names); every string *value* is quoted: a digest
    # such as '0b12...' or '1e5...' written plain is a number, or an ambiguous one, to a YAML reader.
    if isinstance(value, Mapping):
        return {k: _quote_strings(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_quote_strings(v) for v in value]
    if isinstance(value, str):
        return _Quoted(value)
    return value


def _dumper():
    import yaml

    class Dumper(yaml.SafeDumper):
        pass

    Dumper.add_representer(_Quoted, lambda dumper, v: dumper.represent_scalar("tag:yaml.org,2002:str", str(v),
                                                                               style='"'))
    return Dumper


def calibration_text(cal: Calibration) -> str:
    """The calibration file's content."""
    import yaml

    doc = {
        "electroloc_calibration": FORMAT_VERSION,
        "sensor": cal.sensor,
        "provider": {"distribution": cal.distribution, "version": cal.version},
        "fitted": list(cal.fitted),
        "parameters": {k: (float(v) if isinstance(v, float) else v) for k, v in cal.parameters.items()},
        "parameter_se": {k: float(v) for k, v in cal.parameter_se.items()},
        "channels": {c: {"gain": float(cal.gain[j]), "gain_se": float(cal.gain_se[j]),
                         "offset": float(cal.offset[j]), "offset_se": float(cal.offset_se[j])}
                     for j, c in enumerate(cal.channels)},
        "free_value": None if cal.free_value is None or cal.free_value_se is None else {
            "value": {c: float(v) for c, v in zip(cal.channels, cal.free_value)},
            "se": {c: float(v) for c, v in zip(cal.channels, cal.free_value_se)}},
        "covariance": None if not cal.covariance else {
            "unknowns": list(cal.unknowns), "matrix": [[float(v) for v in row] for row in cal.covariance]},
        "far_field": None if not cal.far_field else {
            "samples": int(cal.far_field["samples"]),
            "free": {c: float(v) for c, v in zip(cal.channels, cal.far_field["free"])},
            "free_se": {c: float(v) for c, v in zip(cal.channels, cal.far_field["free_se"])},
            "wall_correction": {c: float(v) for c, v in zip(cal.channels, cal.far_field.get(
                "wall_correction", (0.0,) * len(cal.channels)))}},
        "fit": {"samples": int(cal.samples), "reduced_chi2": float(cal.reduced_chi2),
                "residual_rms": {c: float(v) for c, v in zip(cal.channels, cal.residual_rms)}},
        "log": {"file": Path(cal.log).name if cal.log else None, "sha256": cal.log_sha256},
    }
    header = ("# electroloc calibration (docs/calibration.md): y = gain * model + offset per channel.\n"
              "# Written by `electroloc calibrate`; apply it with `calibration: <this file>` in an observer.\n")
    return header + yaml.dump(_quote_strings(doc), Dumper=_dumper(), sort_keys=False, default_flow_style=False,
                              allow_unicode=True)


def write_calibration(cal: Calibration, path: str | Path) -> Path:
    """Write the calibration file (see the module docstring)."""
    path = Path(path)
    path.write_text(calibration_text(cal), encoding="utf-8")
    return path


def read_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file.

    Raises
    ------
    ScenarioError
        Naming the file and the key.
    """

    file = str(path)
    data = load_yaml(path, "calibration file")
    r = Reader(file, data)
    version = r.raw("electroloc_calibration")
    if version not in READ_VERSIONS or isinstance(version, bool):
        raise r.error("electroloc_calibration", f"format {shown(version)} is not one this electroloc reads "
                                                f"({', '.join(map(str, READ_VERSIONS))})")
    r.check_keys(("electroloc_calibration", "sensor", "provider", "fitted", "parameters", "parameter_se",
                  "channels", "far_field", "fit", "log") + (("free_value", "covariance") if version >= 2 else ()))
    sensor = r.raw("sensor")
    if not isinstance(sensor, str):
        raise r.error("sensor", "must be a sensor name")
    fitted = r.raw("fitted")
    if not isinstance(fitted, list) or any(f not in CALIBRATION_PARAMETERS for f in fitted):
        raise r.error("fitted", f"must be a list from {', '.join(CALIBRATION_PARAMETERS)}")
    pr = r.sub("parameters")
    parameters = {}
    for k in pr.data:
        raw = pr.raw(k)
        parameters[str(k)] = raw if isinstance(raw, int) and not isinstance(raw, bool) else number(file, pr.key(k), raw)
    ser = r.sub("parameter_se", {})
    parameter_se = {str(k): number(file, ser.key(k), ser.raw(k)) for k in ser.data}
    cr = r.sub("channels")
    channels = tuple(str(c) for c in cr.data)
    if not channels:
        raise r.error("channels", "lists no channel")
    vals: dict[str, list[float]] = {"gain": [], "gain_se": [], "offset": [], "offset_se": []}
    for c in channels:
        cc = cr.sub(c)
        cc.check_keys(tuple(vals))
        for k in vals:
            vals[k].append(number(file, cc.key(k), cc.raw(k)))
    if any(g <= 0 for g in vals["gain"]):
        raise cr.error(None, "every gain must be > 0")
    far = None
    if r.has("far_field") and r.data["far_field"] is not None:
        fr = r.sub("far_field")
        fr.check_keys(("samples", "free", "free_se") + (("wall_correction",) if version >= 2 else ()))
        free_r, se_r = fr.sub("free"), fr.sub("free_se")
        far = {"samples": int(number(file, fr.key("samples"), fr.raw("samples"))),
               "free": tuple(number(file, free_r.key(c), free_r.raw(c)) for c in channels),
               "free_se": tuple(number(file, se_r.key(c), se_r.raw(c)) for c in channels)}
        if fr.has("wall_correction"):
            wr = fr.sub("wall_correction")
            far["wall_correction"] = tuple(number(file, wr.key(c), wr.raw(c)) for c in channels)
    free_value = free_value_se = None
    if r.has("free_value") and r.data["free_value"] is not None:
        vr = r.sub("free_value")
        vr.check_keys(("value", "se"))
        val_r, vse_r = vr.sub("value"), vr.sub("se")
        free_value = tuple(number(file, val_r.key(c), val_r.raw(c)) for c in channels)
        free_value_se = tuple(number(file, vse_r.key(c), vse_r.raw(c)) for c in channels)
        if any(v < 0 for v in free_value_se):
            raise vr.error("se", "every standard error must be >= 0")
        if any(not math.isfinite(v * v) for v in free_value_se):  # its square is added to R
            raise vr.error("se", "a standard error is too large to square (an observer adds its square to R)")
    unknowns: tuple[str, ...] = ()
    covariance = None
    if r.has("covariance") and r.data["covariance"] is not None:
        covariance, unknowns = _read_covariance(r.sub("covariance"), file, channels)
    fit_r = r.sub("fit", {})
    chi2 = number(file, fit_r.key("reduced_chi2"), fit_r.raw("reduced_chi2", math.nan)) \
        if fit_r.has("reduced_chi2") else math.nan
    samples = int(fit_r.raw("samples", 0)) if isinstance(fit_r.raw("samples", 0), int) else 0
    rms_r = fit_r.sub("residual_rms", {})
    rms = tuple(number(file, rms_r.key(c), rms_r.raw(c)) if rms_r.has(c) else math.nan for c in channels)
    prov = r.raw("provider", {}) or {}
    log = r.raw("log", {}) or {}
    return Calibration(sensor, channels, tuple(vals["gain"]), tuple(vals["gain_se"]), tuple(vals["offset"]),
                       tuple(vals["offset_se"]), parameters, parameter_se, tuple(fitted), chi2, rms, samples, far,
                       str(prov.get("distribution", "?")), str(prov.get("version", "?")),
                       log.get("file") if isinstance(log, Mapping) else None,
                       log.get("sha256") if isinstance(log, Mapping) else None,
                       unknowns, covariance, free_value, free_value_se)


def _read_covariance(cr, file: str, channels: tuple[str, ...]):
    """The ``covariance`` block: its unknowns' names and a symmetric positive semi-definite matrix."""
    import numpy as np


    cr.check_keys(("unknowns", "matrix"))
    names = cr.raw("unknowns")
    allowed = {f"{q}[{c}]" for q in ("gain", "offset") for c in channels} | set(PHYSICAL_FIT)
    if (not isinstance(names, list) or not names or len(set(map(str, names))) != len(names)
            or any(not isinstance(n, str) or n not in allowed for n in names)):
        raise cr.error("unknowns", f"must be a list of distinct names from {', '.join(sorted(allowed))}")
    rows = cr.raw("matrix")
    k = len(names)
    if not isinstance(rows, list) or len(rows) != k or any(not isinstance(row, list) or len(row) != k
                                                            for row in rows):
        raise cr.error("matrix", f"must be a {k} x {k} matrix (one row per unknown)")
    matrix = np.array([[number(file, cr.key(f"matrix[{i}][{j}]"), v) for j, v in enumerate(row)]
                       for i, row in enumerate(rows)], dtype=np.float64)
    scale = np.sqrt(np.abs(np.diag(matrix))) + 1e-300
    if (not np.allclose(matrix, matrix.T, rtol=1e-9, atol=0.0)
            or np.linalg.eigvalsh(matrix / np.outer(scale, scale)).min() < -1e-9):
        raise cr.error("matrix", "must be a symmetric positive semi-definite covariance")
    return tuple(tuple(float(v) for v in row) for row in matrix), tuple(names)


def apply_calibration(path: str | Path, sensor: str, model, physical: Mapping[str, Any], own: Mapping[str, Any],
                      key: str, file: str):
    """The physical parameters, response and measurement variance an observer gets from a calibration file.

    Returns
    -------
    physical : dict
        The observer's physical parameters with the fitted ones replaced.
    response : Response
        The gain and offset per channel.
    variance : tuple of float
        Per channel (A^2): the square of the calibrated free value's standard
        error (0 for a format-1 file), which the observer's default ``R`` adds.

    Raises
    ------
    ScenarioError
        The file is for another sensor or channels, or a parameter it did not
        fit differs from the observer's (it was made for another parameter set).
    """

    cal = read_calibration(path)
    if cal.sensor != sensor:
        raise ScenarioError(file, key, f"the calibration is for '{cal.sensor}', not '{sensor}'")
    if tuple(cal.channels) != tuple(model.channels):
        raise ScenarioError(file, key, f"the calibration has channels {', '.join(cal.channels)}, '{sensor}' has "
                                       f"{', '.join(model.channels)}")
    out = dict(physical)
    try:  # every parameter's value, defaults included: an own parameter left at its default counts too
        used = model.check_params({**dict(physical), **dict(own)})
    except ParameterError:
        used = {**dict(physical), **dict(own)}  # the observer's own check reports the bad value
    for name, value in used.items():
        if name in cal.fitted:
            continue
        made = cal.parameters.get(name)
        if made is None:
            continue
        if not math.isclose(float(made), float(value), rel_tol=1e-9, abs_tol=0.0):
            raise ScenarioError(file, key, f"the calibration was made with {name} = {made:g}, this observer has "
                                           f"{value:g}: it belongs to another parameter set")
    for name in PHYSICAL_FIT:
        if name in cal.fitted:
            out[name] = float(cal.parameters[name])
    variance = tuple(v * v for v in (cal.free_value_se or (0.0,) * len(cal.channels)))
    return out, Response(tuple(cal.gain), tuple(cal.offset)), variance
