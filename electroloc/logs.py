"""Logs: the one table through which truth and belief meet, simulated or recorded.

A log is what a robot records: the sample times ``t`` (s), the inputs as the
robot measured them, ``V`` (m/s) and ``psi_dot`` (rad/s), and the channels
of one sensor (A); optionally the truth ``d`` (m) and ``alpha`` (rad), from a
motion-capture system or from a simulation. ``electroloc simulate`` writes
its measurements in this format (``log-<sensor>.csv``) and
``electroloc estimate`` reads it, so a simulated run and a recorded one go
through the same path. The format and its rules are in ``docs/logs.md``.

Rules, enforced by :func:`read_log` (every violation is a one-line
:class:`~electroloc.errors.ScenarioError` naming the file, the line and the
column):

* columns ``t``, ``V``, ``psi_dot``, then the sensor's channels; ``d`` and
  ``alpha`` optional, together; other columns are refused (a misspelt
  channel must not be ignored);
* ``t`` strictly increasing (a repeated or decreasing time is refused);
  sampling may be irregular, and a gap (a step over 5 times the median) is
  reported and predicted through;
* every ``t``, ``V`` and ``psi_dot`` a finite number; a channel cell may be
  empty or ``nan`` (no measurement: the filters predict through that
  sample without an update);
* the numbers plausible for a robot (:data:`PLAUSIBILITY`, each threshold
  with its reason): the median step, the distance per step against the
  sensor's length, the speed, the yaw rate, the truth angle, and the
  detection channel within a factor 30 of the model's free value, so that
  ms read as s, deg/s read as rad/s or mA read as A is refused naming the
  likely unit.

A lab's own file (its column names, units, a units row, comment lines,
``;`` or tabs, ``NA`` cells, ISO 8601 times) is read through an observer
configuration's ``log:`` block (:class:`~electroloc.scenario.LogFormat`):
``read_log(path, config=cfg)`` is the one path of ``electroloc estimate``,
``electroloc calibrate`` and the API, and :func:`check_log` makes the
checks again in :func:`electroloc.estimate` and :func:`electroloc.calibrate`
for any log read from a file. A refusal names the ``log:`` line that fixes
it.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .csvio import _DELIMITER_NAMES, MAX_HEADER_CHARS, MAX_LOG_COLUMNS, csv_head, parse_floats
from .errors import ScenarioError
from .files import MAGIC_BYTES, csv_columns, open_regular, read_limited, refuse_compressed
from .logdata import GAP_FACTOR, Log
from .plausibility import (
    PLAUSIBILITY,
    Plausible,
    check_log,
    check_scale,
    expected_free_value,
    mapping_hint,
    plausibility_table,
)
from .plugins import load_sensor
from .scenario.build import ISO_TIME, log_column_unit
from .scenario.model import LogFormat
from .scenario.quantities import UNITS
from .tables import write_table

_MICROSECOND = datetime.timedelta(microseconds=1)

__all__ = ["GAP_FACTOR", "LOG_VERSION", "PLAUSIBILITY", "Log", "LogSize", "Plausible", "check_log", "check_scale",
           "csv_head", "describe", "expected_free_value", "log_header", "log_size", "plausibility_table", "read_log",
           "write_log"]

LOG_VERSION = 1
#: The largest log file read.
MAX_LOG_BYTES = 2 * 2**30
#: Parquet: the largest footer (the file's metadata) and the largest page once decompressed; a cell is a
#: number (INT32, INT64, FLOAT or DOUBLE), so at most 8 bytes.
MAX_PARQUET_FOOTER_BYTES = 16 * 2**20
MAX_PARQUET_PAGE_BYTES = 64 * 2**20
_PARQUET_NUMBERS = ("INT32", "INT64", "FLOAT", "DOUBLE")
_HEADER = re.compile(r"^#\s*electroloc log\b(.*)$")


def log_header(log: Log) -> str:
    """The comment line a simulated log starts with: its sensor, what made it and the truth's free values."""
    parts = [f"v{LOG_VERSION}", f"sensor={log.sensor}"]
    for key in ("truth_model", "distribution", "version"):
        if key in log.meta:
            parts.append(f"{key}={log.meta[key]}")
    if log.free_values is not None:
        parts.append("free=" + ",".join(f"{c}:{v:.17g}" for c, v in zip(log.channels, log.free_values)))
    return "# electroloc log " + " ".join(parts)


def write_log(log: Log, path_stem: str | Path, table_format: str = "csv") -> Path:
    """Write a single-run log as ``<path_stem>.csv`` (first line the :func:`log_header` comment) or ``.parquet``
    (the header in the schema's metadata)."""
    return write_table(log.to_frame(), path_stem, table_format, comment=log_header(log))


def _parse_header(line: str) -> dict[str, Any]:
    m = _HEADER.match(line.strip())
    if not m:
        return {}
    out: dict[str, Any] = {}
    for part in m.group(1).split():
        if "=" in part:
            k, v = part.split("=", 1)
            out[k] = v
        elif re.fullmatch(r"v\d+", part):
            out["_version"] = part
    return out


#: What a time cell in ISO 8601 looks like (2024-05-01T12:00:00.020Z), to say how to read it.
_ISO = re.compile(r"^\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}(:\d{2}(\.\d+)?)?(Z|[+-]\d{2}:?\d{2})?$")
#: Cell texts acquisition programs write for a missing sample (``missing:`` reads them as such).
_MISSING_WORDS = frozenset({"na", "n/a", "#n/a", "null", "none", "-", "--", "?", "nd", "missing"})
#: Other names labs give electroloc's columns (compared without case, units in brackets, or punctuation).
_ALIASES = {"t": ("t", "time", "times", "timestamp", "zeit", "temps", "clock"),
            "V": ("v", "speed", "velocity", "vel", "u", "surge", "forwardspeed"),
            "psi_dot": ("psidot", "yawrate", "yaw", "r", "omega", "w", "turnrate", "gyroz", "headingrate"),
            "d": ("d", "distance", "dist", "gap", "range", "walldistance"),
            "alpha": ("alpha", "angle", "a", "incidence")}


def _plain(name: str) -> str:
    """``name`` lower case, without a unit in brackets and without punctuation: ``Yaw rate (deg/s)`` -> ``yawrate``."""
    return re.sub(r"[^a-z0-9]", "", re.sub(r"[(\[{].*?[)\]}]", "", name.lower()))


def _resembling(name: str, candidates: Sequence[str]) -> str | None:
    """The candidate column that most resembles electroloc's ``name`` (or a known alias of it), if any does."""
    import difflib

    aliases = _ALIASES.get(name, (_plain(name), "current" if name == "I" else _plain(name)))
    best, score = None, 0.0
    for c in candidates:
        plain = _plain(c)
        if not plain or not _printable(c):
            continue
        s = max(1.0 if plain == a else difflib.SequenceMatcher(None, plain, a).ratio() for a in aliases)
        if s > score:
            best, score = c, s
    return best if score >= 0.8 else None


def _printable(name: str) -> bool:
    return 0 < len(name) <= 60 and name.isprintable() and "'" not in name and '"' not in name


def _shown_column(name: str, i: int) -> str:
    """A file's column name as messages show it: quoted if printable, else by its position."""
    return f"'{name}'" if _printable(name) else f"number {i + 1}"


def column_where(fmt: LogFormat, name: str, index: Mapping[str, int]) -> str:
    """How messages name electroloc's column ``name``: ``column t``, or for a mapped one ``column t ('Time (ms)')``
    (``index``: its position in the file, :func:`column_index`)."""
    mapped = fmt.file_column(name)
    return f"column {name}" if mapped == name else f"column {name} ({_shown_column(mapped, index[name])})"


def _for_config(config, sensor, channels, free_value, detection):
    """The sensor, channels, free value and detection channel a configuration gives a log."""

    if sensor is None:
        sensors = list(config.sensors)
        if len(sensors) != 1:
            raise ScenarioError(config.path, "observers",
                                (f"its observers use {', '.join(sensors)}; say which sensor the log holds (sensor=)"
                                 if sensors else "has no observer: say which sensor the log holds (sensor=)"))
        sensor = sensors[0]
    model = load_sensor(sensor)
    channels = model.channels if channels is None else channels
    detection = model.detection if detection is None else detection
    if free_value is None:
        free_value = expected_free_value(config, sensor)
    return sensor, tuple(channels), free_value, detection


def read_log(path: str | Path, sensor: str | None = None, channels: Sequence[str] | None = None,
             free_value: float | None = None, detection: str | None = None, sized: LogSize | None = None, *,
             config: Any = None) -> Log:
    """Read, convert and check a log file: the one path of ``electroloc estimate``, ``calibrate`` and the API.

    Parameters
    ----------
    path : path
        A CSV file (or Parquet, ``.parquet``) in the log format, or in a
        lab's own format that the configuration's ``log:`` block describes.
    sensor : str, optional
        The sensor whose channels the observers read (a simulated log's
        header names the sensor it was made for; any sensor with these
        channels may read it). Default: the configuration's one sensor.
    channels : sequence of str, optional
        The sensor's channels; every one must be a column. Default: the
        sensor's.
    free_value : float, optional
        The model's far-field value of the ``detection`` channel (A), for the
        unit check. Default: the configuration's (:func:`expected_free_value`).
    detection : str, optional
        The detection channel.
    sized : LogSize, optional
        What :func:`log_size` found for the memory check: a file that is no
        longer the one sized is refused.
    config : Scenario, optional
        The observer configuration (:func:`electroloc.load_config`): its
        ``log:`` block says how the file is written, and every plausibility
        check (:data:`PLAUSIBILITY`) is made against it. Without it, the log
        must be in electroloc's own format, and the checks that need the
        sensor's length are not made.

    Raises
    ------
    ScenarioError
        One line naming the file, the line and the column, with the fix.
    """
    if config is not None:
        sensor, channels, free_value, detection = _for_config(config, sensor, channels, free_value, detection)
    elif sensor is None or channels is None:
        raise TypeError("read_log: give config= (an observer configuration), or sensor and channels")
    fmt: LogFormat = config.log_format if config is not None else LogFormat()
    channels = tuple(channels)
    file = str(path)
    p = Path(path)
    header: dict[str, Any] = {}
    skip = 0
    start = 0
    data = b""
    units_cells: list[str] | None = None
    delimiter = fmt.delimiter
    parquet = p.suffix.lower() == ".parquet"
    if parquet:
        with open_regular(p, "log") as fh:
            _same_as_sized(fh, file, sized)
            table, header = _read_parquet(fh, file)
            digest = _sha256(fh)
    else:
        with open_regular(p, "log") as fh:
            _same_as_sized(fh, file, sized)
            data = read_limited(fh, MAX_LOG_BYTES, file, "log", "split the log")
        digest = hashlib.sha256(data).hexdigest()
        refuse_compressed(file, data[:MAGIC_BYTES], "log")
        comment, start, skip = csv_head(data, file, delimiter=delimiter, comment=fmt.comment)
        if comment is not None:
            header = _parse_header(comment)
        _check_header_format(data, start, skip, file, fmt)
        if fmt.units_row:
            units_cells = _units_row(data, start, skip, file, delimiter)
        _check_first_row(data, start, skip, file, fmt)
        import pandas as pd

        buffer = io.BytesIO(data)
        buffer.seek(start)  # pandas reads from here: the header line it parses is the one checked
        try:
            table = pd.read_csv(buffer, dtype=str, keep_default_na=False, skipinitialspace=True, compression=None,
                                encoding="utf-8", sep=delimiter, comment=fmt.comment or None,
                                skiprows=[1] if fmt.units_row else None)
        except MemoryError:
            raise
        except pd.errors.ParserError as exc:
            # "Expected 4 fields in line 3, saw 5": pandas counts the lines it read.
            m = re.search(r"Expected (\d+) fields in line (\d+), saw (\d+)", str(exc))
            if m:
                raise ScenarioError(file, f"line {int(m.group(2)) + skip}",
                                    f"has {m.group(3)} fields; the header has {m.group(1)}") from None
            raise ScenarioError(file, None, "cannot read it as a CSV table with a header line") from None
        except UnicodeDecodeError:
            raise ScenarioError(file, None, "is not a UTF-8 text (CSV) file") from None
        except Exception:  # noqa: BLE001 - never echo the content
            raise ScenarioError(file, None, "cannot read it as a CSV table with a header line") from None
        del buffer
    if header and header.get("_version") not in (None, f"v{LOG_VERSION}"):
        raise ScenarioError(file, "header", f"log format {header['_version'][:10]} is not the one this electroloc "
                                            f"reads (v{LOG_VERSION})")
    columns = [str(c).strip() for c in table.columns]
    index = column_index(file, columns, sensor, channels, fmt)

    def where(name: str) -> str:
        return column_where(fmt, name, index)

    def line_of(i: int) -> str:
        """Where data row ``i`` is (called once, for the error): its file line (pandas skips blank and comment
        lines and the units row, a message must not), or in a Parquet table its row, from 1."""
        if parquet:
            return f"row {i + 1}"
        rows, number, at = -1, skip + 1, start  # the header line is file line skip + 1
        mark = fmt.comment.encode() if fmt.comment else None
        while at < len(data):
            end = data.find(b"\n", at)
            end = len(data) if end < 0 else end
            line = data[at:end]
            if line.strip() and not (mark and line.lstrip().startswith(mark)) \
                    and not (fmt.units_row and number == skip + 2):
                rows += 1
                if rows == i + 1:
                    return f"line {number}"
            at, number = end + 1, number + 1
        return f"line {skip + 2 + i}"

    n = len(table)
    if n < 2:
        raise ScenarioError(file, None, "needs at least two rows of samples")
    if units_cells is not None:
        _check_units_row(file, f"line {skip + 2}", units_cells, index, fmt, where)
    def column(name: str, allow_nan: bool) -> np.ndarray:
        raw = table.iloc[:, index[name]].astype(str).to_numpy(dtype=object)
        return cell_values(raw, name, fmt, file, lambda i: f"{line_of(i)}, {where(name)}", allow_missing=allow_nan)

    if fmt.units.get("t") == ISO_TIME:
        raw = table.iloc[:, index["t"]].astype(str).to_numpy(dtype=object)
        t = iso_seconds(raw, lambda i: f"{line_of(i)}, {where('t')}", file, fmt.missing)
    else:
        t = column("t", False)
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.flatnonzero(steps <= 0)[0]) + 1
        raise ScenarioError(file, f"{line_of(i)}, {where('t')}", time_order_reason(float(t[i]), float(t[i - 1])))
    V = column("V", False)
    w = column("psi_dot", False)
    y = np.stack([column(c, True) for c in channels], axis=-1)
    if np.isnan(y).all():
        raise ScenarioError(file, None, "has no measurement: every channel cell is empty")
    d = alpha = None
    if "d" in index:
        d, alpha = column("d", False), column("alpha", False)
    free = None
    if "free" in header:
        try:
            pairs = dict(item.split(":", 1) for item in header["free"].split(","))
            free = np.array([float(pairs[c]) for c in channels])
        except (KeyError, ValueError):
            raise ScenarioError(file, "header", "the free values in the header line are malformed") from None
    log = Log(sensor, channels, t, V, w, y, d, alpha, free, file,
              {k: v for k, v in header.items() if k in ("truth_model", "distribution", "version")}, digest)
    spacing = float(config.params["spacing"]) if config is not None else None
    check_log(log, spacing=spacing, detection=detection, free_value=free_value, log_format=fmt, line_of=line_of,
              where=where)
    return log


def column_index(file: str, columns: list[str], sensor: str, channels: Sequence[str],
                  fmt: LogFormat) -> dict[str, int]:
    """electroloc's column name -> its position in the file, through the log: block's ``columns``."""
    names = ["t", "V", "psi_dot", *channels, "d", "alpha"]
    index: dict[str, int] = {}
    for name in names:
        mapped = fmt.file_column(name)
        if mapped in columns:
            index[name] = columns.index(mapped)
        elif name in fmt.columns:
            import difflib

            close = difflib.get_close_matches(mapped, [c for c in columns if _printable(c)], n=1, cutoff=0.6)
            hint = f"; did you mean '{close[0]}'?" if close else ""
            raise ScenarioError(file, f"column {name}", f"the log: block of {fmt.source} maps it to '{mapped}', "
                                                        f"which is not in the file's header{hint}")
    used = set(index.values())
    others = [c for i, c in enumerate(columns) if i not in used]
    required = ["t", "V", "psi_dot", *channels]
    for name in [*required, "d", "alpha"]:  # an unmapped truth column would be refused as another column
        if name not in index:
            near = _resembling(name, others)
            if near is not None:
                raise ScenarioError(file, f"column {name}",
                                    f"missing; did you mean '{near}'? map it with "
                                    f'log: {{columns: {{{name}: "{near}"}}}}'
                                    + (f" in {fmt.source}" if fmt.source else " in the observer configuration"))
    for i, c in enumerate(columns):
        if i not in used:
            name = c if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,30}", c) else f"number {i + 1}"
            raise ScenarioError(file, f"column {name}", f"is not a column of a '{sensor}' log; expected t, V, "
                                                        f"psi_dot, {', '.join(channels)} and optionally d, alpha "
                                                        "(a lab's own names: map them in the configuration's "
                                                        "log: block, docs/logs.md)")
    for c in required:
        if c not in index:
            raise ScenarioError(file, f"column {c}", f"missing; a '{sensor}' log needs t, V, psi_dot, "
                                                     f"{', '.join(channels)}")
    if ("d" in index) != ("alpha" in index):
        raise ScenarioError(file, "column d" if "d" not in index else "column alpha",
                            "missing: the truth columns d and alpha go together")
    return index


def _is_unit(cell: str) -> bool:
    """Whether ``cell`` (``ms``, ``(deg/s)``, ``[mA]``) names a unit a log column may be in."""

    text = cell.strip().strip("()[]{}").strip()
    return text == ISO_TIME or any(text in table for table in UNITS.values())


def _check_header_format(data: bytes, start: int, skip: int, file: str, fmt: LogFormat) -> None:
    """Refuse a header line that shows the file is written otherwise than ``fmt`` says, with the log: line to add."""
    end = data.find(b"\n", start)
    line = data[start:end if end >= 0 else len(data)]
    at = f"line {skip + 1}"
    if line.lstrip().startswith(b"#") and not fmt.comment:
        raise ScenarioError(file, at, "the header line starts with '#': the file has more than one comment line; "
                            + mapping_hint(fmt, "comment: '#'"))
    mark = fmt.delimiter.encode("utf-8")
    if mark not in line:
        for other, shown_as in ((b";", "';'"), (b"\t", "tab"), (b",", "','")):
            if other != mark and other in line:
                raise ScenarioError(file, at, f"the header line has no {_DELIMITER_NAMES[fmt.delimiter]} but "
                                              f"{_DELIMITER_NAMES[other.decode()]}; "
                                    + mapping_hint(fmt, f"delimiter: {shown_as}"))


def _check_first_row(data: bytes, start: int, skip: int, file: str, fmt: LogFormat) -> None:
    """Refuse a first data row with more fields than the header, before pandas reads it.

    pandas takes the leading fields of such a row (and of every row after
    it) as the table's index, silently: a delimiter at the end of each line
    shifts every column one place (``t`` reads ``V``'s values), and a row of
    a million fields takes an hour to become an index. Counted in linear
    time on the row's bytes (up to a comment, as pandas reads it; a row with
    quotes split as CSV); pandas refuses a later row of more fields itself.

    Raises
    ------
    ScenarioError
        Keyed by the row's line, naming both counts (and a trailing delimiter, if that is all the extra is).
    """
    header_end = data.find(b"\n", start)
    if header_end < 0:
        return
    mark = fmt.delimiter.encode("utf-8")
    names = data[start:header_end].rstrip(b"\r").count(mark) + 1
    comment = fmt.comment.encode("utf-8") if fmt.comment else b""
    at, number = header_end + 1, skip + 2
    while at < len(data):
        end = data.find(b"\n", at)
        end = len(data) if end < 0 else end
        line = data[at:end].rstrip(b"\r")
        if comment and comment in line:
            line = line[:line.index(comment)]
        units = fmt.units_row and number == skip + 2
        if line.strip() and not units:
            if line.count(mark) >= 2 * MAX_LOG_COLUMNS:
                # never split a row of a billion fields into a billion objects (quoted or not): its count is enough
                raise ScenarioError(file, f"line {number}", f"has {line.count(mark) + 1} fields; the header has "
                                                            f"{names}; every row must have the header's columns")
            if b'"' in line:  # quoted fields: split as a CSV row (one that goes on past the line is pandas' affair)
                import csv

                try:
                    cells = [c.encode("utf-8") for c in next(csv.reader(
                        [line.decode("utf-8")], delimiter=fmt.delimiter, skipinitialspace=True), [])]
                except (csv.Error, UnicodeDecodeError):
                    return
            else:
                cells = line.split(mark)
            fields = len(cells)
            if fields > names:
                extra = cells[names:]
                trailing = all(not cell.strip() for cell in extra)
                hint = (f"; remove the {_DELIMITER_NAMES.get(fmt.delimiter, fmt.delimiter)[:-1]} at the end of each "
                        "line" if trailing else "; every row must have the header's columns")
                raise ScenarioError(file, f"line {number}", f"has {fields} fields; the header has {names}{hint}")
            return
        at, number = end + 1, number + 1


def _units_row(data: bytes, start: int, skip: int, file: str, delimiter: str) -> list[str]:
    """The cells of the units row, the line after the header (bounded as the header is)."""
    header_end = data.find(b"\n", start)
    if header_end < 0:
        raise ScenarioError(file, f"line {skip + 2}", "missing: the log: block says units_row: true, and the file "
                                                      "ends after its header")
    end = data.find(b"\n", header_end + 1, header_end + 2 + MAX_HEADER_CHARS)
    if end < 0:
        end = len(data)
        if end - header_end - 1 > MAX_HEADER_CHARS:
            raise ScenarioError(file, f"line {skip + 2}", f"the units row is longer than {MAX_HEADER_CHARS} "
                                                          "characters")
    return units_row_cells(data[header_end + 1:end], f"line {skip + 2}", file, delimiter)


def units_row_cells(line: bytes, at: str, file: str, delimiter: str) -> list[str]:
    """The cells of a units row ``line`` (without its newline), for :func:`read_log` and a stream alike."""
    if b'"' in line:
        raise ScenarioError(file, at, "the units row holds a quote; units are plain words")
    return csv_columns(line, file, MAX_LOG_COLUMNS, MAX_HEADER_CHARS, "log's units row",
                       delimiter=delimiter.encode(), unique=False)


def _check_units_row(file: str, line: str, cells: list[str], index: Mapping[str, int], fmt: LogFormat,
                     where: Callable[[str], str]) -> None:
    """Each units-row cell that names a unit must be the one the log: block gives its column (SI by default)."""
    for name, i in index.items():
        if i >= len(cells):
            continue
        written = cells[i].strip().strip("()[]{}").strip()
        if not written:
            continue
        si = log_column_unit(name)
        declared = fmt.units.get(name, si)
        if written == declared:
            continue
        if written in UNITS[si] or (name == "t" and written == ISO_TIME):
            said = "it says" if name in fmt.units else "the default is"
            raise ScenarioError(file, f"{line}, {where(name)}",
                                f"the units row says '{written}', but the log: block gives {declared} ({said}); "
                                + (f'set "units: {{{name}: {written}}}" in the log: block of {fmt.source}'
                                   if fmt.source else f'give "units: {{{name}: {written}}}" in a log: block'))
        other = next((u for u, table in UNITS.items() if written in table), None)
        if other is not None and other != si:
            raise ScenarioError(file, f"{line}, {where(name)}",
                                f"the units row says '{written}', a unit of {other}, for a column in {si}: is the "
                                "column mapped to the right one of the file's?")


def time_order_reason(t: float, before: float, before_line: int | None = None) -> str:
    """Why a time ``t`` (s) after ``before`` is refused (equal or earlier): the rule of :func:`read_log` and of a
    stream (:mod:`electroloc.logstream`, which also names the line of the time before)."""
    what = "repeats the time before it" if t == before else "goes back in time"
    at = f" at line {before_line}" if before_line is not None else ""
    return f"{what} (t = {t:g} s after {before:g} s{at}); times must be strictly increasing"


def cell_values(cells: np.ndarray, name: str, fmt: LogFormat, file: str, at: Callable[[int], str], *,
                allow_missing: bool, first: int = 0) -> np.ndarray:
    """The SI values of one column's text cells: how a log's cells become numbers, for :func:`read_log` and for a
    stream of rows (:mod:`electroloc.logstream`) alike.

    Parameters
    ----------
    cells : ndarray of str (object)
        The column's cells, in file order (all the log's, or one row's).
    name : str
        electroloc's name of the column (``t``, ``V``, a channel, ...).
    fmt : LogFormat
        The ``log:`` block: the column's unit (its factor to SI), the
        ``missing:`` texts, and what the hints name. Not for an ``iso8601``
        time column (:func:`iso_seconds`).
    at : callable
        The location of cell ``i`` in messages (``line 9, column I``).
    allow_missing : bool
        A channel: an empty, ``nan`` or ``missing:`` cell is NaN (no
        measurement). Otherwise such a cell is refused.
    first : int
        The index of ``cells[0]`` among the log's data rows (the hint that
        the first row is a units row is given only there).

    Raises
    ------
    ScenarioError
        A cell missing where a number is needed, not a number or infinite,
        with the hint that explains it (a units row, an ISO time, a missing
        text, a comment line, a decimal comma) and the ``log:`` line to add.
    """
    stripped = [str(c).strip() for c in cells]
    no_value = {"", "nan", *(m.lower() for m in fmt.missing)}
    empty = np.fromiter((c.lower() in no_value for c in stripped), dtype=bool, count=len(stripped))
    raw = np.array(stripped, dtype=object)
    if empty.any() and not allow_missing:
        i = int(np.flatnonzero(empty)[0])
        cell = str(raw[i])
        what = "is empty or NaN" if cell.lower() in ("", "nan") else f"is '{cell}', a missing value"
        raise ScenarioError(file, at(i), f"{what}; t, V, psi_dot and the truth columns d, alpha must be finite "
                                         "numbers (only a channel may be missing)")
    numbers = raw.copy()
    numbers[empty] = "nan"
    values = parse_floats(numbers)
    bad = (np.isnan(values) & ~empty) | np.isinf(values)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        cell = str(raw[i])
        what = "must be finite" if np.isinf(values[i]) else "is not a number"
        if name == "t" and _ISO.match(cell):
            what = (f"is an ISO 8601 timestamp, not a number of {fmt.units.get('t', 's')}; "
                    + mapping_hint(fmt, "units: {t: iso8601}"))
        elif i + first == 0 and not fmt.units_row and _is_unit(cell):
            what += f" (a units row? {mapping_hint(fmt, 'units_row: true')})"
        elif allow_missing and cell.lower() in _MISSING_WORDS:
            what += f" (no measurement? {mapping_hint(fmt, 'missing: [' + repr(cell) + ']')})"
        elif cell[:1] in ("#", "%") and not fmt.comment:
            what += f" (a comment line? {mapping_hint(fmt, 'comment: ' + repr(cell[0]))})"
        elif fmt.delimiter != "," and "," in cell and not any(ch.isalpha() for ch in cell):
            what += " (a decimal comma? write numbers with a decimal point)"
        raise ScenarioError(file, at(i), what)
    factor = fmt.factors.get(name, 1.0)
    return values * factor if factor != 1.0 else values


def iso_timestamp(cell: str, at: str, file: str, missing: Sequence[str] = ()) -> datetime.datetime:
    """One ISO 8601 time cell (``units: {t: iso8601}``) as a datetime, with its UTC offset if it gives one.

    An empty, ``nan`` or ``missing`` cell (the ``log:`` block's texts) is refused: every sample needs a time."""
    text = str(cell).strip()
    if text.lower() in {"", "nan", *(m.lower() for m in missing)}:
        raise ScenarioError(file, at, "is empty or missing; every sample needs a time")
    try:
        if len(text) > 40 or not _ISO.match(text):
            raise ValueError
        return datetime.datetime.fromisoformat(text)
    except ValueError:
        raise ScenarioError(file, at, "is not an ISO 8601 timestamp (e.g. 2024-05-01T12:00:00.020, with an "
                                      "optional Z or +02:00), as the log: block's units: {t: iso8601} says") from None


def iso_offset(value: datetime.datetime, first: datetime.datetime, at: str, file: str) -> float:
    """Seconds from ``first`` to ``value`` (both from :func:`iso_timestamp`), exact to the microsecond whatever the
    clock's date; both must give a UTC offset, or neither."""
    if (value.tzinfo is None) != (first.tzinfo is None):
        raise ScenarioError(file, at, "mixes timestamps with and without a UTC offset; give every one, or none")

    # Aware minus aware is exact across offsets (astimezone overflows at year 1 and 9999).
    return float((value - first) // _MICROSECOND) * 1e-6


def iso_seconds(cells: np.ndarray, at: Callable[[int], str], file: str, missing: Sequence[str] = ()) -> np.ndarray:
    """Seconds from the first sample of ISO 8601 timestamps (:func:`iso_timestamp`, :func:`iso_offset`)."""
    first: datetime.datetime | None = None
    out = np.empty(len(cells), dtype=np.float64)
    for i, c in enumerate(cells):
        value = iso_timestamp(c, at(i), file, missing)
        first = value if first is None else first
        out[i] = iso_offset(value, first, at(i), file)
    return out


def _sha256(fh, block: int = 1 << 24) -> str:
    """The hex SHA-256 of the open file ``fh`` (already checked to be at most :data:`MAX_LOG_BYTES`)."""
    fh.seek(0)
    digest = hashlib.sha256()
    left = MAX_LOG_BYTES + 1
    while left > 0 and (chunk := fh.read(min(block, left))):
        digest.update(chunk)
        left -= len(chunk)
    return digest.hexdigest()


def _check_log_size(fh, file: str) -> int:
    import os

    size = os.fstat(fh.fileno()).st_size
    if size > MAX_LOG_BYTES:
        raise ScenarioError(file, None, f"the log is {size / 2**30:.1f} GiB, larger than the "
                                        f"{MAX_LOG_BYTES // 2**30} GiB electroloc reads; split the log")
    return size


# ------------------------------------------------------------------ Parquet, checked from its pages
def _varint(buf: bytes, at: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if at >= len(buf) or shift > 63:
            raise ValueError("truncated varint")
        byte = buf[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, at
        shift += 7


def _zigzag(n: int) -> int:
    return (n >> 1) ^ -(n & 1)


def _skip_value(buf: bytes, at: int, kind: int, depth: int = 0) -> int:
    """The offset after one Thrift compact-protocol value of ``kind`` starting at ``at``."""
    if depth > 16:
        raise ValueError("nested too deeply")
    if kind in (1, 2):  # a boolean in a field header
        return at
    if kind == 3:
        return at + 1
    if kind in (4, 5, 6):
        return _varint(buf, at)[1]
    if kind == 7:
        return at + 8
    if kind == 8:
        n, at = _varint(buf, at)
        return at + n
    if kind in (9, 10):
        if at >= len(buf):
            raise ValueError("truncated list")
        head = buf[at]
        at += 1
        n, elem = head >> 4, head & 0x0F
        if n == 15:
            n, at = _varint(buf, at)
        for _ in range(n):
            at = at + 1 if elem in (1, 2) else _skip_value(buf, at, elem, depth + 1)
            if at > len(buf):
                raise ValueError("truncated list")
        return at
    if kind == 11:
        n, at = _varint(buf, at)
        if n:
            if at >= len(buf):
                raise ValueError("truncated map")
            types = buf[at]
            at += 1
            for _ in range(n):
                at = _skip_value(buf, at, types >> 4, depth + 1)
                at = _skip_value(buf, at, types & 0x0F, depth + 1)
                if at > len(buf):
                    raise ValueError("truncated map")
        return at
    if kind == 12:
        return _struct(buf, at, depth + 1)[1]
    raise ValueError(f"unknown Thrift type {kind}")


def _struct(buf: bytes, at: int, depth: int = 0, wanted: frozenset[int] = frozenset()) -> tuple[dict, int]:
    """The integer fields ``wanted`` of the Thrift compact struct at ``at`` (nested structs as dicts), and its end."""
    fields: dict[int, Any] = {}
    last = 0
    while True:
        if at >= len(buf):
            raise ValueError("truncated struct")
        head = buf[at]
        at += 1
        if head == 0:
            return fields, at
        delta, kind = head >> 4, head & 0x0F
        if delta:
            last += delta
        else:
            raw, at = _varint(buf, at)
            last = _zigzag(raw)
        if last in wanted and kind in (4, 5, 6):
            raw, at = _varint(buf, at)
            fields[last] = _zigzag(raw)
        elif last in wanted and kind == 12:
            fields[last], at = _struct(buf, at, depth + 1, frozenset({1}))
        else:
            at = _skip_value(buf, at, kind, depth)


#: PageHeader: 1 type, 2 uncompressed_page_size, 3 compressed_page_size; 5 data_page_header,
#: 7 dictionary_page_header, 8 data_page_header_v2 (each: 1 num_values).
_PAGE_FIELDS = frozenset({1, 2, 3, 5, 7, 8})
_PAGE_HEADER_READ = 64 * 2**10


def _chunk_values(fh, start: int, length: int, size: int) -> int:
    """The values the pages of one column chunk hold, walking its page headers; ValueError if a page is
    malformed, larger than :data:`MAX_PARQUET_PAGE_BYTES` decompressed, or outside the chunk or file."""
    end = start + length
    if start < 4 or length <= 0 or end > size:
        raise ValueError("the column chunk lies outside the file")
    values, at = 0, start
    while at < end:
        fh.seek(at)
        buf = fh.read(min(_PAGE_HEADER_READ, end - at))
        header, used = _struct(buf, 0, 0, _PAGE_FIELDS)
        kind, raw_size, stored = header.get(1), header.get(2, -1), header.get(3, -1)
        if raw_size < 0 or stored < 0 or kind is None:
            raise ValueError("a page header is incomplete")
        if raw_size > MAX_PARQUET_PAGE_BYTES:
            raise OverflowError(raw_size)
        if kind in (0, 3):  # DATA_PAGE, DATA_PAGE_V2
            inner = header.get(5 if kind == 0 else 8)
            if not isinstance(inner, dict) or inner.get(1, -1) < 0:
                raise ValueError("a data page header is incomplete")
            values += inner[1]
        at += used + stored
    if at != end:
        raise ValueError("the last page runs past the column chunk")
    return values


@dataclass(frozen=True)
class LogSize:
    """What a log file holds, from a reading of its structure (no table built).

    Attributes
    ----------
    bytes : int
        On disk.
    cells : int
        Rows times columns: for CSV its lines times the header's columns;
        for Parquet the values its data pages hold (checked against the
        footer's row count).
    parquet : bool
    identity : tuple of int
        The file's device, inode, size and modification time when sized:
        :func:`read_log` given this size refuses a file that differs (a log
        swapped or grown between the memory check and the reading).
    """

    bytes: int
    cells: int
    parquet: bool
    identity: tuple[int, ...] = ()


def _parquet_file(fh, file: str, size: int):
    """A checked ``pyarrow.parquet.ParquetFile`` of ``fh`` and its cells.

    Checked before any table is built: a footer of at most
    :data:`MAX_PARQUET_FOOTER_BYTES`; flat columns, at most
    :data:`MAX_LOG_COLUMNS`, of numbers only (so a cell is at most 8 bytes);
    and in every row group, every column chunk's pages (their headers read
    here, not the footer's totals) hold exactly the rows the footer gives,
    none larger than :data:`MAX_PARQUET_PAGE_BYTES` once decompressed.
    """
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise ScenarioError(file, None, "reading Parquet needs pyarrow: pip install \"electroloc[parquet]\"") from None
    not_parquet = ScenarioError(file, None, "cannot read it as a Parquet table")
    if size < 12:
        raise not_parquet
    fh.seek(size - 8)
    tail = fh.read(8)
    fh.seek(0)
    if tail[4:] != b"PAR1" or fh.read(4) != b"PAR1":
        raise not_parquet
    footer = int.from_bytes(tail[:4], "little")
    if footer > MAX_PARQUET_FOOTER_BYTES or footer > size - 12:
        raise ScenarioError(file, None, f"its Parquet footer claims {footer / 2**20:.0f} MiB, more than the "
                                        f"{MAX_PARQUET_FOOTER_BYTES // 2**20} MiB a log's may have (or the file holds)")
    fh.seek(0)
    try:
        pf = pq.ParquetFile(fh, thrift_string_size_limit=MAX_PARQUET_FOOTER_BYTES,
                            thrift_container_size_limit=MAX_PARQUET_FOOTER_BYTES // 8)
        meta, schema = pf.metadata, pf.schema
    except MemoryError:
        raise
    except Exception:  # noqa: BLE001
        raise not_parquet from None
    columns = meta.num_columns
    if columns > MAX_LOG_COLUMNS:
        raise ScenarioError(file, None, f"has {columns} columns; a log has at most {MAX_LOG_COLUMNS}")
    if len(pf.schema_arrow) != columns:
        raise ScenarioError(file, None, "has nested columns; a log's columns are numbers")
    for i in range(columns):
        col = schema.column(i)
        if col.physical_type not in _PARQUET_NUMBERS or col.max_repetition_level != 0:
            name = col.name if re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]{0,30}", col.name) else f"number {i + 1}"
            raise ScenarioError(file, f"column {name}", f"holds {str(col.physical_type)[:20]} cells; a log's "
                                                        "cells are numbers (INT32, INT64, FLOAT or DOUBLE)")
    rows = 0
    for g in range(meta.num_row_groups):
        group = meta.row_group(g)
        claimed = group.num_rows
        for i in range(columns):
            chunk = group.column(i)
            first = chunk.data_page_offset
            if chunk.has_dictionary_page and chunk.dictionary_page_offset:
                first = min(first, chunk.dictionary_page_offset)
            try:
                values = _chunk_values(fh, first, chunk.total_compressed_size, size)
            except OverflowError as exc:
                raise ScenarioError(file, f"row group {g + 1}", f"holds a page of {int(exc.args[0]) / 2**20:.0f} "
                                    f"MiB decompressed; a log's pages are at most "
                                    f"{MAX_PARQUET_PAGE_BYTES // 2**20} MiB") from None
            except (ValueError, IndexError):
                raise ScenarioError(file, f"row group {g + 1}", "its pages are malformed: cannot read it as a "
                                                                "Parquet table") from None
            if values != claimed or chunk.num_values != claimed:
                raise ScenarioError(file, f"row group {g + 1}", f"its pages hold {values} values in a column, its "
                                    f"footer says {claimed} rows: the file is damaged or forged")
        rows += claimed
    return pf, rows * columns


def log_size(path: str | Path, log_format: LogFormat | None = None) -> LogSize:
    """The size of the log ``path`` for the memory check, read through the same checks as :func:`read_log`.

    ``log_format`` (a configuration's ``log:`` block) gives the delimiter
    and comment character the header is found with.

    Raises
    ------
    ScenarioError
        Not a regular file, too large, compressed, a CSV header :func:`read_log` would refuse, or a Parquet
        file whose pages do not match its footer.
    """
    file = str(path)
    p = Path(path)
    with open_regular(p, "log") as fh:
        size = _check_log_size(fh, file)
        identity = _identity(fh)
        if p.suffix.lower() == ".parquet":
            return LogSize(size, _parquet_file(fh, file, size)[1], True, identity)
        head = fh.read(MAX_HEADER_CHARS * 4)
        refuse_compressed(file, head[:MAGIC_BYTES], "log")
        fmt = log_format or LogFormat()
        # All it reads is in head (it refuses a longer search).
        _, start, _ = csv_head(head, file, delimiter=fmt.delimiter, comment=fmt.comment)
        line_end = head.find(b"\n", start)
        columns = head.count(fmt.delimiter.encode("utf-8"), start, line_end if line_end >= 0 else len(head)) + 1
        lines, block, read = head.count(b"\n"), 1 << 24, len(head)
        while read < size and (chunk := fh.read(min(block, MAX_LOG_BYTES + 1 - read))):
            lines += chunk.count(b"\n")
            read += len(chunk)
    return LogSize(size, lines * columns, False, identity)


def _identity(fh) -> tuple[int, ...]:
    import os

    st = os.fstat(fh.fileno())
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _same_as_sized(fh, file: str, sized: LogSize | None) -> None:
    if sized is not None and sized.identity and _identity(fh) != sized.identity:
        raise ScenarioError(file, None, "changed after it was sized for the memory check (replaced or written to); "
                                        "run the command again once the log is complete")


def _read_parquet(fh, file: str):
    """The checked Parquet log ``fh`` (:func:`_parquet_file`) as a frame of text cells, and its header."""
    pf, _ = _parquet_file(fh, file, _check_log_size(fh, file))
    try:
        table = pf.read(use_threads=False)
    except MemoryError:
        raise
    except Exception:  # noqa: BLE001
        raise ScenarioError(file, None, "cannot read it as a Parquet table") from None
    meta = table.schema.metadata or {}
    header = _parse_header(meta.get(b"electroloc", b"")[:MAX_HEADER_CHARS].decode("utf-8", "replace"))
    frame = table.to_pandas()
    # A null cell is a missing value, like an empty CSV cell (not the text "None").
    frame = frame.astype(object).where(frame.notna(), "").astype(str)
    return frame, header


def describe(log: Log) -> str:
    """One line: samples, span, rate, gaps, missing values."""
    dts = log.dts
    nan = int(np.isnan(log.y).any(axis=-1).sum()) if log.y.ndim == 2 else 0
    gaps = log.gaps()
    return (f"{log.n_samples} samples over {log.t[-1] - log.t[0]:.4g} s (median step {np.median(dts):.4g} s"
            f"{', irregular' if np.ptp(dts) > 1e-9 * np.median(dts) else ''}), {len(gaps)} gap(s), "
            f"{nan} sample(s) without a measurement" + ("" if not log.has_truth else ", with truth"))

