"""The on-disk cache of tabulated sensor models.

A numeric sensor model is tabulated once per parameter set and the table is
kept in the cache folder, so that later runs load it in well under a
second. The folder is, in order of precedence:

1. ``$ELECTROLOC_CACHE_DIR``;
2. ``$XDG_CACHE_HOME/electroloc``;
3. ``~/.cache/electroloc``.

Tables live in ``<cache>/tables/<table id>-<key hash>.npz``. The key is a
JSON document: the table's identity (plugin, distribution and version, a
fingerprint of the model's source code), electroloc's table format, every
parameter value and the grid. A file is used only if its stored key equals
the expected one exactly and the SHA-256 of its arrays matches the one
stored beside them; anything else (stale, truncated, corrupt, edited) is
rebuilt, never trusted. Files are written to a temporary name and renamed
into place, so a reader never sees half a table and two processes building
the same table at once both end with a valid file.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CacheError

__all__ = ["CacheWarning", "cache_dir", "check_writable", "key_hash", "load_table", "store_table"]

ENV_VAR = "ELECTROLOC_CACHE_DIR"


class CacheWarning(UserWarning):
    """A cached table was stale or corrupt and is being rebuilt."""


def cache_dir() -> Path:
    """The cache folder (not created here); see the module docstring for the order of precedence."""
    explicit = os.environ.get(ENV_VAR)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    if xdg:
        return Path(xdg).expanduser() / "electroloc"
    return Path.home() / ".cache" / "electroloc"


def key_hash(key: Mapping[str, Any]) -> str:
    """A short, stable hash of a table key (canonical JSON)."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def _digest(arrays: Mapping[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode("utf-8"))
        h.update(str(a.dtype).encode("ascii"))
        h.update(repr(a.shape).encode("ascii"))
        h.update(a.tobytes())
    return h.hexdigest()


def table_path(table_id: str, key: Mapping[str, Any]) -> Path:
    """Where the table of ``key`` lives."""
    return cache_dir() / "tables" / f"{table_id}-{key_hash(key)}.npz"


def load_table(table_id: str, key: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """The cached arrays of ``key``, or ``None`` if absent, stale or corrupt (with a warning for the latter)."""
    path = table_path(table_id, key)
    if not path.is_file():
        return None
    expected = json.dumps(key, sort_keys=True)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads(str(arrays.pop("__meta__")))
        if meta.get("key") != json.loads(expected):
            raise ValueError("its key does not match")
        if meta.get("sha256") != _digest(arrays):
            raise ValueError("its checksum does not match")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is rebuilt
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
        warnings.warn(f"cached table {path} is stale or corrupt ({reason}); rebuilding it", CacheWarning, stacklevel=2)
        return None
    return arrays


def check_writable(folder: Path) -> None:
    """Raise :class:`CacheError` unless ``folder`` can be created and written (a probe file)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CacheError(f"cache folder {folder}: cannot be written ({exc.strerror or exc}); set {ENV_VAR} to a "
                         "writable folder") from None


def store_table(table_id: str, key: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` under ``key`` atomically; return the path.

    Raises
    ------
    CacheError
        The cache folder cannot be created or written (the message names
        it and says how to choose another).
    """
    path = table_path(table_id, key)
    meta = json.dumps({"key": key, "sha256": _digest(arrays)}, sort_keys=True)
    hint = f"set {ENV_VAR} to a writable folder"
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise CacheError(f"cache folder {path.parent}: cannot be written ({exc.strerror or exc}); {hint}") from None
    try:
        with os.fdopen(fd, "wb") as fh:
            # Any-typed: numpy's stubs would match the arrays against savez's allow_pickle keyword.
            members: dict[str, Any] = {"__meta__": np.array(meta), **{k: np.asarray(v) for k, v in arrays.items()}}
            np.savez(fh, **members)
        os.replace(tmp, path)
    except OSError as exc:
        Path(tmp).unlink(missing_ok=True)
        raise CacheError(f"cache folder {path.parent}: cannot write {path.name} ({exc.strerror or exc}); "
                         f"{hint}") from None
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path
