"""Tables as files: CSV (byte-stable) or Parquet, and the formats outputs can be written in.

The lowest layer of the package, with :mod:`electroloc.errors` and
:mod:`electroloc.files`: the log writer (:mod:`electroloc.logs`), the
figures (:mod:`electroloc.plotting`) and the output folders
(:mod:`electroloc.outputs`, which re-exports every name here) all write
through it, so it imports nothing of the package above it
(docs/architecture.md).
"""

from __future__ import annotations

import csv
import importlib
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import OutputError

#: Float format of every CSV: enough digits for float64 round trips of the
#: physics (currents ~1e-3 A with ~1e-8 A noise), and byte-stable.
FLOAT_FORMAT = "%.12g"

#: Formats figures can be written in (``--figure-format``); png is the default.
FIGURE_FORMATS = ("png", "svg", "pdf")
#: Formats of :func:`write_table`; the first is the default.
TABLE_FORMATS = ("csv", "parquet")
#: Parquet compression: zstd, level 1 (see benchmarks/bench_formats.py:
#: about as fast to write as snappy and a third smaller for these tables).
PARQUET_COMPRESSION = "zstd"
PARQUET_COMPRESSION_LEVEL = 1
PARQUET_HINT = 'pip install "electroloc[parquet]"'


def check_table_format(table_format: str) -> str:
    """Check that ``table_format`` can be written here, before any work; return it.

    Raises
    ------
    OutputError
        An unknown format, or ``parquet`` without pyarrow installed.
    """
    if table_format not in TABLE_FORMATS:
        raise OutputError(f"format: unknown table format {table_format!r}; choose one of {', '.join(TABLE_FORMATS)}")
    if table_format == "parquet":
        _pyarrow()
    return table_format


def optional_module(name: str, purpose: str, hint: str) -> Any:
    """Import ``name`` (a module of an optional dependency, e.g. ``pyarrow.parquet``) for ``purpose``.

    Raises
    ------
    OutputError
        It cannot be imported: the message says how to install it (``hint``),
        and why the import failed when the package is there but broken.
    """
    package = name.partition(".")[0]
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        detail = "" if isinstance(exc, ModuleNotFoundError) and exc.name == package else f" ({exc})"
        raise OutputError(f"{purpose} needs {package}, which is not installed{detail}: {hint}") from None


def _pyarrow():
    pyarrow = optional_module("pyarrow", "format parquet", PARQUET_HINT)
    optional_module("pyarrow.parquet", "format parquet", PARQUET_HINT)
    return pyarrow


def write_table(frame, path_stem: str | Path, table_format: str = "csv", comment: str | None = None) -> Path:
    """Write a DataFrame as ``<path_stem>.csv`` or ``<path_stem>.parquet``; return the path.

    CSV goes through :func:`write_csv` (fixed float format, byte-stable).
    Parquet keeps every column's dtype (float64, int64, strings), with
    :data:`PARQUET_COMPRESSION` compression and no index; ``pandas.read_parquet``
    reads it back equal to ``frame`` (negative zeros become zeros, as in CSV).

    Parameters
    ----------
    frame : pandas.DataFrame
    path_stem : path
        The file's path without its suffix, e.g. ``OUT/slalom/trajectory``.
    table_format : {"csv", "parquet"}

    Raises
    ------
    OutputError
        See :func:`check_table_format`.
    """
    check_table_format(table_format)
    path = Path(f"{path_stem}.{table_format}")
    if table_format == "csv":
        write_csv(frame, path)
        if comment is not None:
            # A first line of metadata (a log's header), '#'-prefixed as readers expect.
            body = path.read_text(encoding="utf-8")
            path.write_text(comment.rstrip("\n") + "\n" + body, encoding="utf-8")
        return path
    pa = _pyarrow()
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    for i, column in enumerate(table.schema):
        if pa.types.is_floating(column.type):  # -0.0 + 0.0 is 0.0, as in CSV; in Arrow, 5x cheaper than in pandas
            table = table.set_column(i, column, pc.add(table.column(i), 0.0))
    if comment is not None:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"electroloc": comment.encode("utf-8")})
    pq.write_table(table, path, compression=PARQUET_COMPRESSION, compression_level=PARQUET_COMPRESSION_LEVEL)
    return path


def _no_negative_zero(frame):
    floats = frame.select_dtypes(include="float").columns
    if len(floats):
        frame = frame.copy()
        frame[floats] = frame[floats] + 0.0  # -0.0 + 0.0 is 0.0: no "-0" in the tables
    return frame


def csv_row(values: Sequence[Any]) -> str:
    """One line of a table as :func:`write_csv` writes it, for a table written row by row (``electroloc track``).

    Floats with :data:`FLOAT_FORMAT`, ``-0`` as ``0`` and NaN as an empty
    cell; integers as digits; text quoted where the CSV needs it (the
    minimal quoting pandas uses). Ends with a newline.
    """
    cells = []
    for v in values:
        if isinstance(v, float):
            cells.append("" if v != v else FLOAT_FORMAT % (v + 0.0))
        else:
            cells.append(str(v))
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    return buffer.getvalue()


def write_csv(frame, path: str | Path) -> Path:
    """Write a DataFrame as CSV with the project's fixed float format (byte-stable)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _to_csv(_no_negative_zero(frame), path)
    return path


def _to_csv(frame, path: Path) -> None:
    import numpy as np

    kinds = [frame[c].dtype.kind for c in frame.columns]
    # Floats and integers that float64 holds exactly; pandas writes booleans
    # as True/False and would write a huge integer digit for digit.
    exact = kinds and all(k in "fiu" for k in kinds) and all(
        k == "f" or not len(frame) or int(np.abs(frame[c].to_numpy()).max()) < 2**53
        for c, k in zip(frame.columns, kinds)
    )
    values = frame.to_numpy(dtype=np.float64) if exact else None
    if values is None or not np.isfinite(values).all():
        frame.to_csv(path, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
        return
    # All-numeric and finite (the simulator's long tables): format whole rows
    # with one %-operation each, about 3 times faster than pandas' per-value
    # calls and byte-identical to its output (the tests check that).
    row = ",".join(FLOAT_FORMAT if k == "f" else "%d" for k in kinds)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(map(str, frame.columns)) + "\n")
        step = 65536
        for start in range(0, len(values), step):
            chunk = values[start:start + step]
            fh.write("".join(row % tuple(r) + "\n" for r in chunk.tolist()))
