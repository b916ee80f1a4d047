"""The on-disk cache of tabulated sensor models, and what makes any cache entry trusted.

A numeric sensor model is tabulated once per parameter set and the table is
kept in the cache folder, so that later runs load it in well under a
second. The folder is, in order of precedence:

1. ``$ELECTROLOC_CACHE_DIR``;
2. ``$XDG_CACHE_HOME/electroloc``;
3. ``~/.cache/electroloc``.

Tables live in ``<cache>/tables/<table id>-<key hash>.npz``. The key is a
JSON document: the table's identity (plugin, distribution and version, a
fingerprint of the model's source code), electroloc's table format, every
parameter value and the grid. Files are written to a temporary name and
renamed into place, so a reader never sees half a table and two processes
building the same table at once both end with a valid file.

Trust
-----
electroloc trusts only what it wrote itself. Every entry (a table here, a
compiled-code entry in :mod:`electroloc.sensor.compiled`) carries an
HMAC-SHA256 of its key and its contents under a secret that lives outside
the cache: the *cache key*, 32 random bytes in
``$ELECTROLOC_CACHE_KEY_FILE``, else ``$XDG_CONFIG_HOME/electroloc/cache-key``,
else ``~/.config/electroloc/cache-key``, made on first use with mode 0600
and never written into the cache. An entry is used only if its stored key
equals the expected one exactly and its MAC verifies; anything else
(stale, truncated, corrupt, edited and re-hashed, written by another user
or with another key) is rebuilt with a :class:`CacheWarning`, never
trusted. So a cache folder can be copied or shared, but another user's
entries are rebuilt, not used.

As ssh refuses a private key others can read, electroloc refuses (a
:class:`~electroloc.errors.CacheTrustError`, one line naming the file or
folder and the fix):

* a cache folder, or its ``tables`` or ``compiled`` subfolder, that is
  writable by group or others or owned by another user (new folders are
  made 0700);
* a key file readable or writable by group or others, owned by another
  user, not a regular file, not a key electroloc wrote, or inside the cache
  folder; and a key folder writable by group or others (unless sticky).
"""

from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import CacheError, CacheTrustError

__all__ = ["CacheWarning", "cache_dir", "cache_secret", "check_writable", "key_file", "key_hash", "load_table",
           "mac", "store_table", "trusted_folder"]

ENV_VAR = "ELECTROLOC_CACHE_DIR"
#: Overrides where the cache key lives (tests; a user whose config folder is read-only).
KEY_ENV_VAR = "ELECTROLOC_CACHE_KEY_FILE"
#: Random bytes in a cache key (stored as hex, one line).
KEY_BYTES = 32
#: Permission bits a cache folder must not have: writable by group or others.
FOLDER_UNSAFE = 0o022
#: Permission bits the key file must not have: any access by group or others.
KEY_UNSAFE = 0o077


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


# ------------------------------------------------------------------ folders
def _uid() -> int | None:
    geteuid = getattr(os, "geteuid", None)  # POSIX only
    return geteuid() if geteuid is not None else None


def _check_folder(folder: Path) -> None:
    """Refuse ``folder`` if it exists and others could write into it (group/other write bits, another owner)."""
    uid = _uid()
    try:
        st = os.stat(folder)
    except OSError:
        return  # absent (made 0700 when written) or unusable: reported by whoever writes it
    if uid is None or not stat.S_ISDIR(st.st_mode):
        return
    if st.st_uid != uid:
        raise CacheTrustError(folder, f"cache folder {folder} belongs to uid {st.st_uid}, not to you (uid {uid})",
                              f"set {ENV_VAR} to a folder of your own")
    mode = stat.S_IMODE(st.st_mode)
    if mode & FOLDER_UNSAFE:
        raise CacheTrustError(folder, f"cache folder {folder} is writable by group or others (mode {mode:04o})",
                              f"run `chmod go-w {folder}`")


def trusted_folder(sub: str, create: bool = False) -> Path:
    """``<cache>/<sub>``, after refusing the cache folder or it if others can write them.

    With ``create``, both are made first (mode 0700; an existing folder
    keeps its mode and is checked). Creation errors (``OSError``) are the
    caller's to report.

    Raises
    ------
    CacheTrustError
        Either folder is writable by group or others, or owned by another user.
    """
    root = cache_dir()
    folder = root / sub
    if create:
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        folder.mkdir(exist_ok=True, mode=0o700)
    _check_folder(root)
    _check_folder(folder)
    return folder


# ---------------------------------------------------------------------- key
def key_file() -> Path:
    """Where the cache key lives (see the module docstring); never inside the cache folder."""
    explicit = os.environ.get(KEY_ENV_VAR)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CONFIG_HOME")
    base = Path(xdg).expanduser() if xdg and os.path.isabs(xdg) else Path.home() / ".config"
    return base / "electroloc" / "cache-key"


def _refuse_key(path: Path, reason: str, fix: str | None = None) -> CacheTrustError:
    return CacheTrustError(path, f"cache key {path} {reason}",
                           fix or f"remove it (a new one is made, and the cache is rebuilt) or set {KEY_ENV_VAR}")


def _create_key(path: Path) -> None:
    """Write a new random key at ``path``, mode 0600, atomically; a key another process made first wins."""
    path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    text = (os.urandom(KEY_BYTES).hex() + "\n").encode("ascii")
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0)
    # Written whole under a private name, then linked into place (link fails
    # if the name exists): a reader never sees half a key.
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{os.urandom(4).hex()}.tmp")
    fd = os.open(tmp, flags, 0o600)
    try:
        try:
            os.write(fd, text)
            os.fsync(fd)
        finally:
            os.close(fd)
        try:
            os.link(tmp, path)
        except FileExistsError:
            pass
        except OSError:  # a file system without hard links: create the name itself, exclusively
            try:
                fd = os.open(path, flags, 0o600)
            except FileExistsError:
                return
            try:
                os.write(fd, text)
            finally:
                os.close(fd)
    finally:
        tmp.unlink(missing_ok=True)


def _read_key(path: Path) -> bytes | None:
    """The key at ``path``, or None if there is none; refuses a key file others could read or replace."""
    uid = _uid()
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))  # a FIFO opens at once, then is refused
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise _refuse_key(path, f"cannot be read ({exc.strerror or exc})") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise _refuse_key(path, "is not a regular file")
        if uid is not None and st.st_uid != uid:
            raise _refuse_key(path, f"belongs to uid {st.st_uid}, not to you (uid {uid})")
        mode = stat.S_IMODE(st.st_mode)
        if uid is not None and mode & KEY_UNSAFE:
            raise _refuse_key(path, f"is accessible by group or others (mode {mode:04o})",
                              f"run `chmod 600 {path}`, or remove it if others may have read it (a new one is made, "
                              "and the cache is rebuilt)")
        raw = os.read(fd, 4 * KEY_BYTES)
    finally:
        os.close(fd)
    text = raw.decode("ascii", "replace").strip()
    if len(text) != 2 * KEY_BYTES or any(c not in "0123456789abcdef" for c in text):
        raise _refuse_key(path, f"is not a key electroloc wrote ({len(raw)} bytes)")
    return bytes.fromhex(text)


def _check_key_folder(folder: Path) -> None:
    uid = _uid()
    try:
        st = os.stat(folder)
    except OSError:
        return
    if uid is None:
        return
    if st.st_uid not in (uid, 0):
        raise CacheTrustError(folder, f"cache key folder {folder} belongs to uid {st.st_uid}, not to you (uid {uid})",
                              f"set {KEY_ENV_VAR} to a file in a folder of your own")
    mode = stat.S_IMODE(st.st_mode)
    if mode & FOLDER_UNSAFE and not mode & stat.S_ISVTX:  # a sticky folder (/tmp): others cannot replace the key
        raise CacheTrustError(folder, f"cache key folder {folder} is writable by group or others (mode {mode:04o})",
                              f"run `chmod go-w {folder}`")


def cache_secret() -> bytes:
    """This user's cache key, made on first use (see the module docstring).

    Raises
    ------
    CacheTrustError
        The key file (or its folder) is not safe to trust, or lies inside the cache folder.
    CacheError
        There is no key and none can be made (the message says where, and how to choose another place).
    """
    path = key_file()
    cache = cache_dir()
    try:
        inside = Path(os.path.realpath(path)).is_relative_to(os.path.realpath(cache))
    except (OSError, ValueError):
        inside = False
    if inside:
        raise _refuse_key(path, f"is inside the cache folder {cache}", f"set {KEY_ENV_VAR} to a file outside it")
    _check_key_folder(path.parent)
    secret = _read_key(path)
    if secret is None:
        try:
            _create_key(path)
        except OSError as exc:
            raise CacheError(f"cache key {path}: cannot be created ({exc.strerror or exc}); set {KEY_ENV_VAR} "
                             "to a file in a writable folder of your own") from None
        _check_key_folder(path.parent)
        secret = _read_key(path)
        if secret is None:
            raise CacheError(f"cache key {path}: vanished as it was made; run again")
    return secret


def mac(secret: bytes, kind: str, key: Mapping[str, Any], parts: Any = ()) -> str:
    """HMAC-SHA256 (hex) of an entry: its kind, its key (canonical JSON), then ``parts`` (bytes) in order."""
    h = hmac.new(secret, digestmod=hashlib.sha256)
    h.update(f"electroloc cache entry: {kind}\0".encode("ascii"))
    h.update(json.dumps(key, sort_keys=True, separators=(",", ":")).encode("utf-8") + b"\0")
    for part in parts:
        h.update(part)
    return h.hexdigest()


def key_hash(key: Mapping[str, Any]) -> str:
    """A short, stable hash of a table key (canonical JSON)."""
    text = json.dumps(key, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()[:20]


def _array_parts(arrays: Mapping[str, np.ndarray]) -> Any:
    """The bytes a table's MAC covers: each array's name, dtype, shape and data, by name."""
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        yield name.encode("utf-8") + b"\0"
        yield str(a.dtype).encode("ascii") + b"\0"
        yield repr(a.shape).encode("ascii") + b"\0"
        yield a.tobytes()


def table_path(table_id: str, key: Mapping[str, Any]) -> Path:
    """Where the table of ``key`` lives."""
    return cache_dir() / "tables" / f"{table_id}-{key_hash(key)}.npz"


def load_table(table_id: str, key: Mapping[str, Any]) -> dict[str, np.ndarray] | None:
    """The cached arrays of ``key``, or ``None`` if absent, stale, corrupt or not authenticated (then with a warning).

    Raises
    ------
    CacheTrustError
        The cache folder, or the key file, is not safe to trust.
    """
    trusted_folder("tables")
    path = table_path(table_id, key)
    if not path.is_file():
        return None
    try:
        secret = cache_secret()
    except CacheTrustError:
        raise
    except CacheError as exc:  # no key and none can be made: nothing can be trusted (storing it will say why)
        warnings.warn(f"cached table {path} cannot be authenticated ({exc}); rebuilding it", CacheWarning,
                      stacklevel=2)
        return None
    expected = json.loads(json.dumps(key, sort_keys=True))
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
        meta = json.loads(str(arrays.pop("__meta__")))
        if meta.get("key") != expected:
            raise ValueError("its key does not match")
        stored = meta.get("mac")
        if not isinstance(stored, str) or not hmac.compare_digest(stored, mac(secret, "table", expected,
                                                                                _array_parts(arrays))):
            raise ValueError("it is not authenticated by your cache key")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is rebuilt
        reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
        warnings.warn(f"cached table {path} is stale or corrupt ({reason}); rebuilding it", CacheWarning, stacklevel=2)
        return None
    return arrays


def check_writable(folder: Path) -> None:
    """Raise :class:`CacheError` unless ``folder`` can be created and written (a probe file) and the key made.

    ``folder`` is the cache folder or one of its subfolders; both are made
    0700 if absent and refused if others can write them
    (:class:`~electroloc.errors.CacheTrustError`).
    """
    try:
        root = cache_dir()
        root.mkdir(parents=True, exist_ok=True, mode=0o700)
        folder.mkdir(parents=True, exist_ok=True, mode=0o700)
        _check_folder(root)
        _check_folder(folder)
        fd, probe = tempfile.mkstemp(prefix=".probe-", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise CacheError(f"cache folder {folder}: cannot be written ({exc.strerror or exc}); set {ENV_VAR} to a "
                         "writable folder") from None
    cache_secret()


def store_table(table_id: str, key: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> Path:
    """Write ``arrays`` under ``key`` atomically; return the path.

    Raises
    ------
    CacheError
        The cache folder cannot be created or written, or the cache key
        cannot be made (the message names it and says how to choose another).
    CacheTrustError
        The cache folder or the key file is not safe to trust.
    """
    path = table_path(table_id, key)
    hint = f"set {ENV_VAR} to a writable folder"
    try:
        trusted_folder("tables", create=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise CacheError(f"cache folder {path.parent}: cannot be written ({exc.strerror or exc}); {hint}") from None
    try:
        canonical = json.loads(json.dumps(key, sort_keys=True))
        meta = json.dumps({"key": key, "mac": mac(cache_secret(), "table", canonical, _array_parts(arrays))},
                          sort_keys=True)
    except BaseException:
        os.close(fd)
        Path(tmp).unlink(missing_ok=True)
        raise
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
