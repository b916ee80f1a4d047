"""Reading a file electroloc did not write: its kind checked first, every read bounded.

Every input a user hands electroloc (a log, an observer configuration, a
scenario, a sweep file, a calibration file, an inputs CSV, a ``run.json``)
is opened here, and only here:

* **A regular file, checked twice.** The path is ``stat``-ed and refused
  unless it is a regular file (a FIFO, ``/dev/zero``, a socket or a folder
  would block or never end); it is then opened with ``O_NONBLOCK`` (so a
  FIFO swapped in between the two cannot block the ``open``) and the open
  descriptor is ``fstat``-ed and checked again: what is read is what was
  checked. The descriptor stays non-blocking (a regular file's reads never
  wait; a "regular" file of ``/proc`` that would, fails at once).
* **Bounded.** Every read takes at most a cap of bytes, named in the
  message with the way to raise it where there is one.
* **Not compressed.** :func:`refuse_compressed` refuses a table whose name
  or first bytes say gzip, bzip2, xz, zstd, zip or tar: pandas would
  decompress it by its name, past the memory check, which counts bytes on
  disk.
* **A header read in linear time.** :func:`csv_columns` splits a CSV header
  line itself, bounded in length and in columns, and refuses a name given
  twice with a set (pandas renames duplicates in quadratic time).

Every problem is one line naming the file, by default a
:class:`~electroloc.errors.ScenarioError`; a caller passes ``error`` to get
its own kind (``run.json`` gives an :class:`~electroloc.errors.OutputError`).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import BinaryIO

from .errors import ElectrolocError, ScenarioError

__all__ = ["COMPRESSED_SUFFIXES", "Refusal", "csv_columns", "not_regular", "open_regular", "read_bounded",
           "read_limited", "refuse_compressed"]

#: Builds the error raised for ``file``, at ``key`` (or None), with ``reason``; :class:`ScenarioError` is one.
Refusal = Callable[[str, "str | None", str], ElectrolocError]

#: File names pandas (or the user) would take as compressed.
COMPRESSED_SUFFIXES = (".gz", ".gzip", ".bz2", ".xz", ".lzma", ".zst", ".zstd", ".zip", ".tar", ".tgz", ".tbz",
                       ".tbz2", ".txz", ".7z", ".lz4", ".z")
#: First bytes of compressed or archive formats, and their names.
_MAGIC = ((b"\x1f\x8b", "gzip"), (b"BZh", "bzip2"), (b"\xfd7zXZ\x00", "xz"), (b"\x28\xb5\x2f\xfd", "zstd"),
          (b"PK\x03\x04", "zip"), (b"PK\x05\x06", "zip"), (b"PK\x07\x08", "zip"), (b"7z\xbc\xaf\x27\x1c", "7z"),
          (b"\x04\x22\x4d\x18", "lz4"), (b"\x5d\x00\x00", "lzma"))
_TAR_MAGIC_OFFSET = 257
_BLOCK = 1 << 24


def file_kind(mode: int) -> str:
    """What a file of ``mode`` (``os.stat``'s ``st_mode``) is, in words: ``a named pipe (FIFO)``, ``a folder``..."""
    if stat.S_ISDIR(mode):
        return "a folder"
    if stat.S_ISFIFO(mode):
        return "a named pipe (FIFO)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def not_regular(path: str | Path) -> str | None:
    """What ``path`` is when it exists and is not a regular file (``a named pipe (FIFO)``), else None."""
    try:
        mode = os.stat(path).st_mode
    except (OSError, ValueError):
        return None
    return None if stat.S_ISREG(mode) else file_kind(mode)


def _not_regular(file: str, what: str, mode: int, error: Refusal) -> ElectrolocError:
    return error(file, None, f"is {file_kind(mode)}, not a regular file; the {what} must be a regular file")


def _size_text(n: int) -> str:
    if n >= 2**30:
        return f"{n / 2**30:.1f} GiB"
    if n >= 2**20:
        return f"{n / 2**20:.1f} MiB"
    return f"{n / 2**10:.0f} KiB" if n >= 2**10 else f"{n} bytes"


@contextlib.contextmanager
def open_regular(path: str | Path, what: str = "file", error: Refusal | None = None) -> Iterator[BinaryIO]:
    """Open ``path`` for binary reading, only if it is a regular file (checked before and after opening).

    Parameters
    ----------
    path : path
    what : str
        Names the file in messages (``log``, ``scenario file``).
    error : callable, optional
        ``error(file, key, reason)`` builds the exception; default
        :class:`~electroloc.errors.ScenarioError`.

    Raises
    ------
    ElectrolocError
        Not found, not a regular file, or cannot be opened; one line.
    """
    error = error or ScenarioError
    file = str(path)
    try:
        before = os.stat(path)
    except FileNotFoundError:
        raise error(file, None, f"{what} not found") from None
    except (OSError, ValueError) as exc:
        raise error(file, None, f"cannot read the {what}: {getattr(exc, 'strerror', None) or exc}") from None
    if not stat.S_ISREG(before.st_mode):
        raise _not_regular(file, what, before.st_mode, error)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except FileNotFoundError:
        raise error(file, None, f"{what} not found") from None
    except (OSError, ValueError) as exc:
        raise error(file, None, f"cannot read the {what}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        after = os.fstat(fd)
        if not stat.S_ISREG(after.st_mode):
            raise _not_regular(file, what, after.st_mode, error)
        # O_NONBLOCK stays: a read of a regular file never waits for it, and a "regular" file of /proc
        # that would wait (/proc/kmsg) fails at once instead.
        fh = os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise
    with fh:
        yield fh


def read_limited(fh: BinaryIO, limit: int, file: str, what: str = "file", knob: str | None = None,
                 error: Refusal | None = None) -> bytes:
    """All of the open file ``fh``, refused if it holds more than ``limit`` bytes (it may grow while read).

    Raises
    ------
    ElectrolocError
        Larger than ``limit``: one line naming the cap and ``knob`` (how to raise it), if any.
    """
    error = error or ScenarioError
    how = f"; {knob}" if knob else ""

    def too_large(size: int, exact: bool) -> ElectrolocError:
        amount = _size_text(size) if exact else f"more than {_size_text(limit)}"
        return error(file, None, f"the {what} is {amount}, larger than the {_size_text(limit)} electroloc reads{how}")

    try:
        size = os.fstat(fh.fileno()).st_size
        if size > limit:
            raise too_large(size, True)
        # Not read(limit + 1): that allocates the whole cap at once. The size first, then on in blocks to the
        # cap if the file grew since.
        want = min(size, limit) + 1
        data = fh.read(want)
        if data is None:  # it would wait (O_NONBLOCK): not a file whose content is there to read
            raise BlockingIOError(errno.EAGAIN, "it would wait for data (not an ordinary file)")
        if len(data) == want and want <= limit:
            parts, total = [data], len(data)
            while total <= limit and (chunk := fh.read(min(_BLOCK, limit + 1 - total))):
                parts.append(chunk)
                total += len(chunk)
            data = b"".join(parts)
    except OSError as exc:
        raise error(file, None, f"cannot read the {what}: {exc.strerror or exc}") from None
    if len(data) > limit:
        raise too_large(len(data), False)
    return data


def read_bounded(path: str | Path, limit: int, what: str = "file", knob: str | None = None,
                 error: Refusal | None = None) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` of them (:func:`open_regular`, :func:`read_limited`).

    Raises
    ------
    ElectrolocError
        One line: not found, not a regular file, larger than ``limit``, or unreadable.
    """
    with open_regular(path, what, error) as fh:
        return read_limited(fh, limit, str(path), what, knob, error)


def compression_of(name: str, head: bytes) -> str | None:
    """The compressed or archive format ``name`` (by its suffix) or ``head`` (its first bytes) shows, or None."""
    lower = name.lower()
    for suffix in COMPRESSED_SUFFIXES:
        if lower.endswith(suffix):
            return f"a {suffix[1:]} file (by its name)"
    for magic, kind in _MAGIC:
        if head.startswith(magic):
            return f"{kind}-compressed (by its first bytes)"
    if head[_TAR_MAGIC_OFFSET:_TAR_MAGIC_OFFSET + 5] == b"ustar":
        return "a tar archive (by its first bytes)"
    return None


#: Bytes :func:`refuse_compressed` needs to see (the tar signature's end).
MAGIC_BYTES = _TAR_MAGIC_OFFSET + 8


def refuse_compressed(file: str, head: bytes, what: str = "table", error: Refusal | None = None) -> None:
    """Refuse a file whose name or first bytes (``head``, at least :data:`MAGIC_BYTES` when there are) say compressed.

    Raises
    ------
    ElectrolocError
        One line saying to decompress it first.
    """
    found = compression_of(Path(file).name, head)
    if found is not None:
        raise (error or ScenarioError)(file, None, f"is {found}; electroloc reads a {what} only uncompressed: "
                                                     "decompress it first")


def csv_columns(line: bytes, file: str, max_columns: int, max_chars: int, what: str = "table",
                error: Refusal | None = None, *, delimiter: bytes = b",", unique: bool = True) -> list[str]:
    """The column names of a CSV header ``line`` (split at ``delimiter``, stripped), in linear time.

    Parameters
    ----------
    line : bytes
        The header line, without its newline (the caller read at most
        ``max_chars + 1`` bytes of it).
    max_columns, max_chars : int
        Caps on the columns and the line's length.
    delimiter : bytes
        One byte: ``,`` (the default), ``;`` or a tab.
    unique : bool
        Refuse a name given twice (a header's names; not a units row's cells).

    Raises
    ------
    ElectrolocError
        Too long, too many columns, not UTF-8, or a name given twice.
    """
    error = error or ScenarioError
    if len(line) > max_chars:
        raise error(file, None, f"the header line is longer than {max_chars} characters; a {what} has at most "
                          f"{max_columns} columns")
    if len(delimiter) != 1 or delimiter in b'"\r\n':
        raise ValueError(f"csv_columns: delimiter must be one byte, not a quote or a line end: {delimiter!r}")
    n = line.count(delimiter) + 1
    if n > max_columns:
        raise error(file, None, f"the header line has {n} columns; a {what} has at most {max_columns}")
    try:
        names = [c.strip() for c in line.decode("utf-8").rstrip("\r").split(delimiter.decode("ascii"))]
    except UnicodeDecodeError:
        raise error(file, None, "the header line is not UTF-8 text") from None
    seen: set[str] = set()
    for name in names if unique else ():
        if name in seen:
            raise error(file, f"column {_safe_name(name)}", "is named twice in the header")
        seen.add(name)
    return names


def _safe_name(name: str) -> str:
    """``name`` if it is a short plain identifier, else a description (never echo arbitrary content)."""
    if name.isascii() and name.replace("_", "a").isalnum() and len(name) <= 30:
        return name
    return f"'{name[:30]}'" if name.isprintable() and name.isascii() else "(an unprintable name)"
