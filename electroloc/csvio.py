"""Reading CSV text before pandas sees it: the header line, checked in linear time, and exact numbers.

Below the world and the log (docs/architecture.md): the scenario's input
tables (:mod:`electroloc.scenario.build`) and the logs
(:mod:`electroloc.logs`, which re-exports every name here) are read with it,
so it imports only :mod:`electroloc.errors` and :mod:`electroloc.files`.
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ScenarioError
from .files import csv_columns

#: The most columns a log may have (t, V, psi_dot, the channels, d, alpha), and the longest header or comment
#: line (a header naming one column a million times must be refused before pandas sees it).
MAX_LOG_COLUMNS = 256
MAX_HEADER_CHARS = 64 * 2**10


def parse_floats(cells: np.ndarray) -> np.ndarray:
    """Numbers from text cells, correctly rounded (so a float written with every digit reads back exactly);
    NaN where a cell is not a number.

    ``pandas.to_numeric`` is not used: before pandas 2.1 its parser drops digits
    past the 16th (a Parquet log read back 1e-14 off). Python's ``float`` is
    exact; it also takes ``1_000`` and non-ASCII digits, which a log must not
    contain, so such a cell counts as not a number.
    """
    try:
        if all(c.isascii() and "_" not in c for c in cells):
            return cells.astype(np.float64)
    except (ValueError, TypeError):
        pass

    def one(c: str) -> float:
        if "_" in c or not c.isascii():  # float() also reads '١٢٣' (Arabic-Indic digits) as 123
            return math.nan
        try:
            return float(c)
        except ValueError:
            return math.nan

    return np.array([one(c) for c in cells], dtype=np.float64)


def csv_head(data: bytes, file: str, what: str = "log", max_columns: int = MAX_LOG_COLUMNS, *,
             delimiter: str = ",", comment: str = "") -> tuple[str | None, int, int]:
    """Find and check the header line of the CSV text ``data``, in linear time, before pandas sees it.

    Returns
    -------
    comment : str or None
        The ``#`` comment first line, if there is one.
    start : int
        The offset of the header line (after the comment line and blank lines).
    skip : int
        The file lines before it.

    ``delimiter`` separates the names; a line starting with ``comment``
    (one character, or "" for none) before the header is skipped.

    Raises
    ------
    ScenarioError
        No header line within :data:`MAX_HEADER_CHARS`, a header line too long, with more than
        ``max_columns`` columns, with a quote (a quoted name may span lines: pandas would read another
        header than the one checked) or naming a column twice.
    """
    first = None
    mark = comment.encode("utf-8") if comment else b""
    at = skip = 0
    while True:
        end = data.find(b"\n", at, at + MAX_HEADER_CHARS + 1)
        if end < 0:
            if len(data) - at > MAX_HEADER_CHARS:
                raise ScenarioError(file, f"line {skip + 1}", f"is longer than {MAX_HEADER_CHARS} characters; "
                                                             f"a {what}'s header has at most {max_columns} columns")
            end = len(data)
        line = data[at:end]
        if skip == 0 and line.startswith(b"#"):
            try:
                first = line.decode("utf-8")
            except UnicodeDecodeError:
                raise ScenarioError(file, None, "is not a UTF-8 text (CSV) file") from None
        elif mark and line.lstrip().startswith(mark):
            pass
        elif line.strip():
            break
        elif end >= len(data):
            raise ScenarioError(file, None, "cannot read it as a CSV table with a header line: it has none")
        at, skip = end + 1, skip + 1
        if at > MAX_HEADER_CHARS:
            raise ScenarioError(file, None, f"has no header line in its first {MAX_HEADER_CHARS} characters")
    if b'"' in line:
        names = _DELIMITER_NAMES.get(delimiter, delimiter)
        raise ScenarioError(file, f"line {skip + 1}", f"the header line holds a quote; column names are plain names "
                                                      f"separated by {names}")
    csv_columns(line, file, max_columns, MAX_HEADER_CHARS, what, delimiter=delimiter.encode("utf-8"))
    return first, at, skip


_DELIMITER_NAMES = {",": "commas", ";": "semicolons", "\t": "tabs"}
