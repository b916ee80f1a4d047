"""Every stored cell file checked again before it is used or published: a record is data, not trust.

A sweep folder can be resumed long after it was written, copied from
someone else, or edited by hand; its ``cells/<key>.json`` are files
electroloc did not necessarily write. :func:`check_record` re-validates a
record against the unit that needs it, with explicit bounds:

* its form: the format tag, the key (the file's name), exactly the fields
  electroloc writes, JSON types;
* what it describes: the observer, its filter plugin, ``runs``, the
  initial estimates and electroloc's version, equal to the unit's;
* every statistic, from what the runs could have given: each share is
  ``k / runs`` for a whole ``k``, the three ends (truth, mirror, neither) add
  up to the runs; counts are whole numbers within the runs (``converged`` at
  most the runs at the truth, ``live_final`` between the detected runs less
  the diverged ones and the detected runs); times lie within the scenario's
  duration, quantiles in order, NaN exactly where no run stands behind a
  statistic (an RMSE or the ANEES may also be NaN or infinite over live
  runs: a NEES is NaN where the covariance is not positive definite); RMSEs,
  ANEES and bounds not negative (a bound is NaN where the noise-free signal
  never crosses the threshold), one bound for every start; the efficiencies
  equal to RMSE / bound and the chi-square interval to that of the live
  runs, recomputed (the interval to a relative 1e-9: scipy may move it in
  the last bits).

This refuses impossible values (``share_true = 123``, a negative RMSE, an
interval that does not follow from the live runs); it cannot tell a
plausible forgery from a computed result. A folder from someone else is
only as good as they are: ``--force`` recomputes every cell.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import CellError
from .metrics import CONVERGENCE_QUANTILES, METRICS

__all__ = ["RECORD_FIELDS", "check_record"]

#: The fields of a stored record, in the order electroloc writes them.
RECORD_FIELDS = ("format", "key", "cell", "coords", "observer", "filter", "runs", "inits", "metrics", "electroloc")
_COUNTS = ("runs", "converged", "live_final")
_SHARES = ("share_true", "share_mirror", "share_none", "share_diverged", "share_detected", "share_false_detection")
_QUANTILES = ("convergence_time_q05", "convergence_time_q25", "convergence_time_median", "convergence_time_q75",
              "convergence_time_q95")
assert len(_QUANTILES) == len(CONVERGENCE_QUANTILES)


class _Bad(Exception):
    pass


def check_record(record: Any, key: str, unit, runs: int, file: str) -> dict[str, Any]:
    """Return ``record`` if it is a result electroloc could have written for ``unit``; else raise.

    Parameters
    ----------
    record : object
        The parsed cell file.
    key : str
        The key it is stored under (its file's name).
    unit : Unit
        A unit of the plan with this key (the units sharing a key share
        their observer, filter, initial estimates and runs).
    runs : int
        The sweep's runs per initial estimate.
    file : str
        The cell file, for the message.

    Raises
    ------
    CellError
        Naming the file, the key and the first field found wrong.
    """
    try:
        _check(record, key, unit, int(runs))
    except _Bad as exc:
        raise CellError(file, key, str(exc)) from None
    return record


def _check(record: Any, key: str, unit, runs: int) -> None:
    from .. import __version__
    from .store import STORE_FORMAT

    if not isinstance(record, dict):
        raise _Bad("it does not hold a JSON object")
    fields = tuple(record)
    if fields != RECORD_FIELDS:
        extra = [f for f in fields if f not in RECORD_FIELDS]
        missing = [f for f in RECORD_FIELDS if f not in fields]
        raise _Bad(f"it has the field {_value(extra[0])}, which electroloc does not write" if extra else
                   f"it has no field '{missing[0]}'" if missing else "its fields are not in electroloc's order")
    if record["format"] != STORE_FORMAT:
        raise _Bad(f"its format is {_value(record['format'])}, not {STORE_FORMAT}")
    if record["key"] != key:
        raise _Bad("the key it holds is not the one in its name")
    if not _whole(record["cell"]) or record["cell"] < 0:
        raise _Bad(f"cell is {_value(record['cell'])}, not a cell index")
    coords = record["coords"]
    if not isinstance(coords, dict) or not all(isinstance(k, str) for k in coords):
        raise _Bad("coords is not a mapping of axis names to values")
    spec = next(o for o in unit.cell.scenario.observers if o.name == unit.observer)
    for name, want in (("observer", unit.observer), ("filter", spec.filter), ("runs", runs),
                       ("electroloc", __version__)):
        got = record[name]
        if type(got) is not type(want) or got != want:
            raise _Bad(f"{name} is {_value(got)}; this sweep's unit has {_value(want)}")
    inits = [[float(v) for v in x] for x in spec.initial_estimates]
    if not _same_inits(record["inits"], inits):
        raise _Bad("inits are not the observer's initial estimates")
    metrics = record["metrics"]
    if not isinstance(metrics, list) or len(metrics) != len(inits):
        raise _Bad(f"metrics must hold one entry per initial estimate ({len(inits)})")
    sc = unit.cell.scenario
    duration = float(sc.n_steps * sc.dt)  # the last sample's time, as the runs' clock has it
    pcrb = None
    for s, entry in enumerate(metrics):
        _check_metrics(entry, runs, duration, f"metrics[{s}]")
        here = (entry["pcrb_d_final"], entry["pcrb_alpha_final"])
        if pcrb is not None and not (_equal(here[0], pcrb[0]) and _equal(here[1], pcrb[1])):
            raise _Bad(f"metrics[{s}]: the PCRB differs from metrics[0]'s (one bound per cell and observer)")
        pcrb = here


def _check_metrics(m: Any, runs: int, duration: float, at: str) -> None:
    from ..consistency import STATE_DIM, chi2_bounds

    if not isinstance(m, dict) or set(m) != set(METRICS) or len(m) != len(METRICS):
        raise _Bad(f"{at} does not hold exactly the statistics electroloc writes")
    for name in METRICS:
        value = m[name]
        if name in _COUNTS:
            if not _whole(value):
                raise _Bad(f"{at}.{name} is {_value(value)}, not a whole number")
        elif name not in _SHARES and not isinstance(value, float):
            # electroloc writes every other statistic as a float (NaN included); shares are checked below.
            raise _Bad(f"{at}.{name} is {_value(value)}, not a number written as a float")
    if m["runs"] != runs:
        raise _Bad(f"{at}.runs is {_value(m['runs'])}; the sweep has {runs}")
    counts = {}
    for name in _SHARES:
        share = m[name]
        if not isinstance(share, float) or not 0.0 <= share <= 1.0 or float(round(share * runs)) / runs != share:
            raise _Bad(f"{at}.{name} is {_value(share)}, not a share of {runs} runs (k / {runs}, in [0, 1])")
        counts[name] = round(share * runs)
    if counts["share_true"] + counts["share_mirror"] + counts["share_none"] != runs:
        raise _Bad(f"{at}: share_true, share_mirror and share_none do not add up to 1")
    if counts["share_false_detection"] > counts["share_detected"]:
        raise _Bad(f"{at}: share_false_detection is larger than share_detected")
    detected, diverged = counts["share_detected"], counts["share_diverged"]
    if not 0 <= m["converged"] <= counts["share_true"]:
        raise _Bad(f"{at}.converged is {_value(m['converged'])}, not between 0 and the {counts['share_true']} runs "
                   "at the truth")
    live = m["live_final"]
    if not max(0, detected - diverged) <= live <= detected:
        raise _Bad(f"{at}.live_final is {_value(live)}, not between the detected runs less the diverged ones and the "
                   f"{detected} detected")
    limit = duration * (1 + 1e-9) + 1e-9
    _nan_unless(m, "detection_time_median", detected > 0, at, 0.0, limit)
    last = 0.0
    for name in _QUANTILES:
        _nan_unless(m, name, m["converged"] > 0, at, 0.0, limit)
        if m["converged"] > 0:
            # Linear interpolation is monotone up to rounding: allow a few ulps, not an order made up.
            if m[name] < last - 1e-12 * max(1.0, abs(last)):
                raise _Bad(f"{at}: the convergence-time quantiles are not in order")
            last = max(last, m[name])
    for name in ("rmse_d_final", "rmse_alpha_final", "anees_final"):
        # NaN also with live runs: a NEES is NaN where P is not positive definite, and it spreads.
        _nan_unless(m, name, live > 0, at, 0.0, math.inf, nan_ok=True)
    for name in ("pcrb_d_final", "pcrb_alpha_final"):
        # NaN where the noise-free signal never crosses the threshold (the bound starts at that detection).
        if not (math.isnan(m[name]) or (math.isfinite(m[name]) and m[name] >= 0)):
            raise _Bad(f"{at}.{name} is {_value(m[name])}, not a finite bound >= 0 (or NaN)")
    with np.errstate(divide="ignore", invalid="ignore"):
        for name, rmse, bound in (("efficiency_d", "rmse_d_final", "pcrb_d_final"),
                                  ("efficiency_alpha", "rmse_alpha_final", "pcrb_alpha_final")):
            want = float(np.float64(m[rmse]) / np.float64(m[bound]))
            if not _equal(m[name], want):
                raise _Bad(f"{at}.{name} is {_value(m[name])}, not {rmse} / {bound}")
    lower, upper = chi2_bounds(live, STATE_DIM)
    # scipy's inverse incomplete gamma may move in the last bits between versions: a relative 1e-9.
    if not (_close(m["anees_lower"], float(lower)) and _close(m["anees_upper"], float(upper))):
        raise _Bad(f"{at}: anees_lower and anees_upper are not the 95 % interval of {live} live runs")


def _nan_unless(m: Mapping[str, Any], name: str, present: bool, at: str, low: float, high: float,
                nan_ok: bool = False) -> None:
    """``m[name]`` is NaN if not ``present``; else in ``[low, high]`` (finite unless ``high`` is inf), or NaN if
    ``nan_ok``."""
    value = m[name]
    if not present:
        if not math.isnan(value):
            raise _Bad(f"{at}.{name} is {_value(value)}, where no run stands behind it (it must be NaN)")
    elif math.isnan(value):
        if not nan_ok:
            raise _Bad(f"{at}.{name} is NaN, though runs stand behind it")
    elif not (low <= value <= high and (math.isfinite(value) or math.isinf(high))):
        raise _Bad(f"{at}.{name} is {_value(value)}, not a value in [{low:g}, {high:g}]")


def _whole(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _equal(a: float, b: float) -> bool:
    return a == b or (math.isnan(a) and math.isnan(b))


def _close(a: float, b: float) -> bool:
    return _equal(a, b) or (math.isfinite(a) and math.isfinite(b) and abs(a - b) <= 1e-9 * abs(b))


def _same_inits(got: Any, want: list[list[float]]) -> bool:
    if not isinstance(got, list) or len(got) != len(want):
        return False
    for g, w in zip(got, want):
        if not isinstance(g, list) or len(g) != len(w):
            return False
        if not all(isinstance(v, float) and v == x for v, x in zip(g, w)):
            return False
    return True


def _value(value: Any) -> str:
    from ..errors import shown

    return shown(value, 40)
