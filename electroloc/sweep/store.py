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
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from ..errors import OutputError

__all__ = ["CELLS", "CellStore", "STORE_FORMAT", "folder_state", "mark"]

#: The store's folder inside a sweep folder.
CELLS = "cells"
#: Format tag of a unit file.
STORE_FORMAT = "electroloc-sweep-cell/1"
_KEY = re.compile(r"[0-9a-f]{64}")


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
        """The stored record of ``key``, or None if absent or unreadable (it is then recomputed)."""
        try:
            record = json.loads(self.file(key).read_text(encoding="utf-8"))
        except (OSError, ValueError, UnicodeDecodeError):
            return None
        if not isinstance(record, dict) or record.get("format") != STORE_FORMAT or record.get("key") != key:
            return None
        return record

    def write(self, key: str, record: dict[str, Any]) -> Path:
        """Write ``record`` as the unit ``key``, atomically (temporary file, fsync, rename).

        Raises
        ------
        OutputError
        """
        record = {"format": STORE_FORMAT, "key": key, **record}
        text = json.dumps(record, indent=1, sort_keys=False) + "\n"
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

    def link_into(self, folder: str | Path, keys: Iterable[str]) -> None:
        """Put the unit files ``keys`` into ``folder/cells`` (hard links where possible, else copies).

        Raises
        ------
        OutputError
        """
        import shutil

        target = Path(folder) / CELLS
        try:
            target.mkdir(parents=True, exist_ok=True)
            for key in keys:
                src, dst = self.file(key), target / f"{key}.json"
                try:
                    os.link(src, dst)
                except OSError:
                    shutil.copy2(src, dst)
        except OSError as exc:
            raise OutputError(f"{folder}: cannot put the cell results in place: {exc.strerror or exc}") from None

    def clear(self) -> None:
        """Remove every unit file (``--force``: start the sweep afresh)."""
        for p in list(self.path.glob("*.json")) + list(self.path.glob(".*.tmp")):
            with contextlib.suppress(OSError):
                p.unlink()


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
