"""The cell store of a sweep folder: one JSON file per (cell, observer), written atomically, keyed by hash.

``OUT/cells/<key>.json`` holds one unit's statistics (per initial
estimate) and what they describe. A file is written to a temporary name in
the same folder, flushed to disk and renamed over its final name, so it is
either complete or absent, whatever interrupts the sweep; a resumed sweep
reads the units whose key it needs and computes the rest. Files whose key
no cell needs any more (a changed base scenario) stay until the sweep
completes, and are then left out of the published folder.

JSON keeps every float exactly (Python writes the shortest repr that reads
back to the same float64) and NaN as ``NaN``.

A stored file is read without following a symbolic link, only if it is a
regular file of at most :data:`MAX_CELL_BYTES`, and a file that is there
but cannot be read as a record is an error, never a silent recomputation
(electroloc never leaves a partial file: whatever is there, something else
wrote). What is published is not the stored file itself but the record
read from it and checked (:mod:`electroloc.sweep.verify`), written anew.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import re
import stat
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..errors import CellError, OutputError

__all__ = ["CELLS", "CellStore", "MAX_CELL_BYTES", "STORE_FORMAT", "folder_state", "mark"]

#: The store's folder inside a sweep folder.
CELLS = "cells"
#: Format tag of a unit file.
STORE_FORMAT = "electroloc-sweep-cell/1"
_KEY = re.compile(r"[0-9a-f]{64}")
#: The largest cell file read (a record is about 1.5 kB per initial estimate).
MAX_CELL_BYTES = 2**20


class CellStore:
    """Unit results under ``folder/cells``.

    Parameters
    ----------
    folder : path
        The sweep folder (created with its ``cells`` folder by :meth:`create`).
    """

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)
        self.path = self.folder / CELLS

    def create(self) -> None:
        """Make the folder and its store if missing.

        Raises
        ------
        OutputError
        """
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"{self.folder}: cannot create the cell store: {exc.strerror or exc}") from None

    def file(self, key: str) -> Path:
        return self.path / f"{key}.json"

    def keys(self) -> set[str]:
        """Keys of the unit files present."""
        try:
            return {p.stem for p in self.path.glob("*.json") if _KEY.fullmatch(p.stem)}
        except OSError:
            return set()

    def read(self, key: str) -> dict[str, Any] | None:
        """The stored record of ``key`` as parsed, or None if there is no file for it.

        Raises
        ------
        CellError
            The file is there but is not a regular file (a link, a pipe, a
            folder), is larger than :data:`MAX_CELL_BYTES`, is not UTF-8
            JSON, or is not a record of this key (format tag, ``key``).
            Its values are checked by :func:`electroloc.sweep.verify.check_record`.
        """
        path = self.file(key)
        try:
            fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
        except FileNotFoundError:
            return None
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                raise CellError(str(path), key, "it is a symbolic link, not a file electroloc wrote") from None
            raise CellError(str(path), key, f"it cannot be read ({exc.strerror or exc})") from None
        try:
            info = os.fstat(fd)
            if not stat.S_ISREG(info.st_mode):
                raise CellError(str(path), key, "it is not a regular file")
            if info.st_size > MAX_CELL_BYTES:
                raise CellError(str(path), key, f"it is {info.st_size:,} bytes; a cell file is at most "
                                                f"{MAX_CELL_BYTES:,}")
            with os.fdopen(fd, "rb", closefd=False) as fh:
                data = fh.read(MAX_CELL_BYTES + 1)
        except OSError as exc:
            raise CellError(str(path), key, f"it cannot be read ({exc.strerror or exc})") from None
        finally:
            os.close(fd)
        if len(data) > MAX_CELL_BYTES:
            raise CellError(str(path), key, f"it is larger than {MAX_CELL_BYTES:,} bytes")
        try:
            record = json.loads(data.decode("utf-8"))
        except (UnicodeDecodeError, ValueError, RecursionError):
            raise CellError(str(path), key, "it is not UTF-8 JSON") from None
        if not isinstance(record, dict) or record.get("format") != STORE_FORMAT:
            raise CellError(str(path), key, f"it is not a cell record ({STORE_FORMAT})")
        if record.get("key") != key:
            raise CellError(str(path), key, "the key it holds is not the one in its name")
        return record

    def write(self, key: str, record: dict[str, Any]) -> Path:
        """Write ``record`` as the unit ``key``, atomically (temporary file, fsync, rename).

        Raises
        ------
        OutputError
        """
        text = _text(key, record)
        final = self.file(key)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{key[:16]}.", suffix=".tmp", dir=self.path)
            try:
                with os.fdopen(fd, "w", encoding="utf-8") as fh:
                    fh.write(text)
                    fh.flush()
                    os.fsync(fh.fileno())
                os.replace(tmp, final)
            except BaseException:
                with contextlib.suppress(OSError):
                    os.unlink(tmp)
                raise
        except OSError as exc:
            raise OutputError(f"{final}: cannot write this cell's result: {exc.strerror or exc}") from None
        return final

    def write_into(self, folder: str | Path, records: Mapping[str, Mapping[str, Any]]) -> None:
        """Write ``records`` (key -> checked record) as ``folder/cells/<key>.json``, for publishing.

        The records are written anew from what was read and checked, not
        linked or copied from the store, so what is published is what was
        checked, whatever happens to the stored file meanwhile.

        Raises
        ------
        OutputError
        """
        target = Path(folder) / CELLS
        try:
            target.mkdir(parents=True, exist_ok=True)
            for key, record in records.items():
                if not _KEY.fullmatch(key):
                    raise OutputError(f"{folder}: {key[:80]!r} is not a unit key")
                with open(target / f"{key}.json", "x", encoding="utf-8") as fh:
                    fh.write(_text(key, record))
        except OSError as exc:
            raise OutputError(f"{folder}: cannot put the cell results in place: {exc.strerror or exc}") from None

    def clear(self) -> None:
        """Remove every unit file (``--force``: start the sweep afresh), whatever stands at a unit's name.

        A folder or a link at ``<key>.json`` is removed too (a link itself,
        never what it points to), so that ``--force`` always starts afresh.
        """
        import shutil

        for p in list(self.path.glob("*.json")) + list(self.path.glob(".*.tmp")):
            with contextlib.suppress(OSError):
                if p.is_dir() and not p.is_symlink():
                    if _KEY.fullmatch(p.stem):
                        shutil.rmtree(p)
                else:
                    p.unlink()


def _text(key: str, record: Mapping[str, Any]) -> str:
    """A record as electroloc writes it: format and key first, one field a line, floats exact."""
    body = {k: v for k, v in record.items() if k not in ("format", "key")}
    return json.dumps({"format": STORE_FORMAT, "key": key, **body}, indent=1, sort_keys=False) + "\n"


def folder_state(folder: str | Path) -> str:
    """What ``folder`` is, for ``electroloc sweep --out``: ``absent``, ``empty``, ``sweep`` or ``other``.

    A sweep folder holds electroloc's output marker and a ``cells`` store;
    ``other`` is anything else that is not empty (another command's
    output, or files electroloc did not write).
    """
    from ..publish import MARKER

    folder = Path(folder)
    if not folder.exists():
        return "absent"
    if not folder.is_dir():
        return "other"
    try:
        entries = list(folder.iterdir())
    except OSError:
        return "other"
    if not entries:
        return "empty"
    return "sweep" if (folder / MARKER).is_file() and (folder / CELLS).is_dir() else "other"


def mark(folder: str | Path) -> None:
    """Make ``folder`` an electroloc output (the marker ``--force`` looks for) with an empty cell store.

    Raises
    ------
    OutputError
    """
    from ..publish import MARKER

    folder = Path(folder)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        marker = folder / MARKER
        if not marker.exists():
            marker.write_text("written by electroloc; `--force` may replace this folder\n", encoding="utf-8")
    except OSError as exc:
        raise OutputError(f"{folder}: cannot create the sweep folder: {exc.strerror or exc}") from None
    CellStore(folder).create()
