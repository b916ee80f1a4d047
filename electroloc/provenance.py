"""Provenance: the ``run.json`` record in every output folder, and re-running a folder from it.

A record holds what is needed to say how a folder was made and to make it
again: the command and its options, the process's argv and working folder,
the UTC time, every input file's content with its SHA-256 (scenarios, their
inputs CSVs; later logs and calibration files), each scenario's seed, and
the versions of Python, electroloc, its libraries and every installed
plugin distribution (both entry-point groups). Other commands add fields of
their own through the ``extra`` mapping of :func:`run_record`.

:func:`prepare_rerun` turns a record back into a command. A record is a
file anyone may have written, so :func:`read_rerun` first checks it whole
(the file's kind and size, its JSON, every field's type, the command, each
stored input's path, place and SHA-256) and writes nothing;
:func:`write_rerun_inputs` then writes the stored copies below a new
scratch folder, at names electroloc chooses (never at a recorded path), so
that a re-run does not depend on the original files (it says when they
changed or are gone), and puts the copies in place of the originals in the
command's options. While :func:`rerun_context` is active, the record of the
new run names the original paths, not the scratch copies.

Every input is read once, through one descriptor, and only if it is a
regular file of bounded size (:func:`snapshot`); :func:`pinned` lets a
reader parse exactly the bytes that are recorded.
"""

from __future__ import annotations

import base64
import contextlib
import contextvars
import datetime as _dt
import hashlib
import json
import os
import platform
import re
import shutil
import stat
import sys
import tempfile
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from .errors import OutputError, ScenarioError, shown
from .files import file_kind
from .plugins import OBSERVER_GROUP, SENSOR_GROUP, load_sensor
from .resources import Need, Plan, check

#: The record's file name inside an output folder.
RUN_FILE = "run.json"
#: The largest run record ``rerun`` reads (it holds copies of the inputs, logs of up to 2 GiB included).
MAX_RECORD_BYTES = 3 * 2**30
#: The record's format tag; bumped when a field changes meaning.
RUN_FORMAT = "electroloc-run/1"
#: Distributions whose versions every record states (None when not installed).
LIBRARIES = ("electroloc", "numpy", "scipy", "sympy", "pandas", "matplotlib", "click", "PyYAML", "pyarrow")
#: Keys :func:`run_record` fills itself; ``extra`` may not use them.
RESERVED = ("format", "command", "params", "argv", "cwd", "started_utc", "written_utc", "seeds",
            "versions", "plugins", "inputs")
#: The commands that write a run record: the only ones ``rerun`` replays.
RECORDED_COMMANDS = ("simulate", "observe", "observability", "estimate", "calibrate", "validate", "sweep")
#: The largest input file :func:`snapshot` reads (a record holds its copy, so no input can be larger).
MAX_INPUT_BYTES = MAX_RECORD_BYTES
#: The most stored inputs a record may hold, and the longest path (characters) it may name.
MAX_RECORD_INPUTS = 10_000
MAX_PATH_CHARS = 4096
#: The folder of the scratch folder the stored inputs are written into, by :func:`write_rerun_inputs`.
COPIES = "inputs"


@dataclass(frozen=True)
class InputFile:
    """One file a run reads.

    Parameters
    ----------
    path : str or Path
        As given (on the command line, or as the file that names it resolved it).
    role : str
        What it is: ``scenario``, ``inputs`` (a scenario's inputs CSV), ...
    param : str, optional
        The command-line parameter it was given as (e.g. ``scenarios``), if any.
    index : int, optional
        Its position in that parameter's values.
    """

    path: str | Path
    role: str = "input"
    param: str | None = None
    index: int | None = None


@dataclass(frozen=True)
class Snapshot:
    """An input file read once: where it was, what it held, and its SHA-256."""

    input: InputFile
    resolved: Path
    data: bytes
    sha256: str

    def as_record(self) -> dict[str, Any]:
        """The entry of ``inputs`` in run.json (original paths while a re-run is active)."""
        plan = _RERUN.get()
        given, resolved = str(self.input.path), str(self.resolved)
        if plan is not None and resolved in plan.aliases:
            resolved = plan.aliases[resolved]
            given = plan.given.get(resolved, resolved)
        try:
            content, encoding = self.data.decode("utf-8"), "utf-8"
        except UnicodeDecodeError:
            content, encoding = base64.b64encode(self.data).decode("ascii"), "base64"
        entry: dict[str, Any] = {"role": self.input.role, "given": given, "path": resolved}
        if self.input.param is not None:
            entry["param"] = self.input.param
            entry["index"] = self.input.index
        entry.update(sha256=self.sha256, bytes=len(self.data), encoding=encoding, content=content)
        return entry


def sha256_bytes(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def _identity(st: os.stat_result) -> tuple[int, ...]:
    """What changes whenever a file's content does: device, inode, size, and modification and change times.

    The change time (``st_ctime_ns``) cannot be set back by anyone but root,
    so a file rewritten in place, or renamed away and back, never keeps it.
    """
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _open_regular(path: str | Path, limit: int) -> tuple[int, os.stat_result]:
    """A read-only descriptor of ``path`` and its status: refused unless a regular file of at most ``limit`` bytes.

    Opened without blocking (a FIFO would otherwise wait for a writer
    forever), and checked on the descriptor, so what is checked is what is read.

    Raises
    ------
    OSError
        It cannot be opened.
    ValueError
        It is not a regular file, or is larger than ``limit`` (the message says which).
    """
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise ValueError(f"is {file_kind(st.st_mode)}, not a regular file")
        if st.st_size > limit:
            raise ValueError(f"is {st.st_size / 2**30:.1f} GiB, more than the {limit / 2**30:.0f} GiB "
                             "electroloc reads")
    except BaseException:
        os.close(fd)
        raise
    return fd, st


def _read_fd(fd: int, st: os.stat_result) -> bytes:
    """The whole content of the regular file open as ``fd``, whose status was ``st``.

    Raises
    ------
    ValueError
        It changed while it was read (its size or change time moved).
    """
    chunks, total = [], 0
    while total <= st.st_size:
        chunk = os.read(fd, min(1 << 24, st.st_size + 1 - total))
        if not chunk:
            break
        chunks.append(chunk)
        total += len(chunk)
    if total != st.st_size or _identity(os.fstat(fd)) != _identity(st):
        raise ValueError("changed while electroloc read it")
    return b"".join(chunks)


def _hash_fd(fd: int, size: int) -> str | None:
    """The SHA-256 of the content of the file open as ``fd``, read from its start; None unless it holds ``size`` bytes.

    At most ``size + 1`` bytes are read, so a file that grows (or a
    pseudo-file that reports size 0 and never ends) is bounded.
    """
    digest = hashlib.sha256()
    os.lseek(fd, 0, os.SEEK_SET)
    total = 0
    while total <= size and (chunk := os.read(fd, min(1 << 24, size + 1 - total))):
        digest.update(chunk)
        total += len(chunk)
    return digest.hexdigest() if total == size else None


def read_regular(path: str | Path, limit: int) -> tuple[bytes, tuple[int, ...]]:
    """The content of a regular file of at most ``limit`` bytes, read once, and its :func:`_identity`.

    Raises
    ------
    OSError
        It cannot be opened or read.
    ValueError
        It is not a regular file, is too large, or changed while it was read.
    """
    fd, st = _open_regular(path, limit)
    try:
        return _read_fd(fd, st), _identity(st)
    finally:
        os.close(fd)


def snapshot(item: InputFile | str | Path, expect: tuple[int, ...] | None = None) -> Snapshot:
    """Read an input file once and hash it.

    Only a regular file of at most :data:`MAX_INPUT_BYTES` is read (a FIFO
    or a device is refused, never waited on), through one descriptor.

    Parameters
    ----------
    expect : tuple, optional
        The file's :func:`identity` when the run first looked at it (before
        reading it); the snapshot is refused if the file is no longer that
        one, unchanged (the run may have read another content).

    Raises
    ------
    OutputError
        The file cannot be read, is not a regular file, is too large or
        changed while it was read or since ``expect``; or, during a re-run,
        it lies outside the stored copies and differs from the recorded one
        (a scenario that names its inputs file by an absolute path).
    """
    item = item if isinstance(item, InputFile) else InputFile(item)
    path = Path(item.path)
    try:
        resolved = path.resolve()
        data, now = read_regular(resolved, MAX_INPUT_BYTES)
    except OSError as exc:
        raise OutputError(f"{path}: cannot read this input to record it: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise OutputError(f"{path}: cannot read this input to record it: it {exc}") from None
    if expect is not None and now != expect:
        raise OutputError(f"{path}: changed while electroloc ran (it was replaced or rewritten after the run first "
                          "looked at it), so the record might not hold what the run read: run again")
    return _checked(Snapshot(item, resolved, data, sha256_bytes(data)))


def identity(path: str | Path) -> tuple[int, ...] | None:
    """What changes whenever the file ``path`` names changes (see :func:`_identity`); None if it cannot be seen."""
    try:
        return _identity(os.stat(path))
    except (OSError, ValueError):
        return None


def _checked(snap: Snapshot) -> Snapshot:
    """``snap``, unless a re-run is active and it is neither a stored copy nor the recorded original."""
    plan = _RERUN.get()
    resolved = snap.resolved
    if plan is not None and str(resolved) not in plan.aliases:
        recorded = plan.recorded.get(str(resolved))
        if recorded is None or recorded != snap.sha256:
            what = "is not in the record" if recorded is None else "differs from the recorded copy"
            raise OutputError(f"{resolved}: this input of the re-run {what}, and the scenario names it by a path "
                              "outside the stored copies, so the re-run cannot use the copy; restore the file")
    return snap


@dataclass
class Pinned:
    """An input read once (:func:`pinned`): its :class:`Snapshot`, and a path that reads exactly those bytes.

    Attributes
    ----------
    path : Path
        Give this to the reader: the file that was hashed (through the open
        descriptor where the system allows it), not whatever the original
        path names by then.
    snapshot : Snapshot
    """

    path: Path
    snapshot: Snapshot

    def read(self, reader: Any) -> Any:
        """``reader(self.path)``, with a :class:`~electroloc.errors.ScenarioError` naming the original file."""

        try:
            return reader(self.path)
        except ScenarioError as exc:
            if exc.file == str(self.path):
                raise ScenarioError(str(self.snapshot.input.path), exc.key, exc.reason) from None
            raise


@contextlib.contextmanager
def pinned(item: InputFile | str | Path, limit: int = MAX_INPUT_BYTES) -> Iterator[Pinned | None]:
    """Read an input once, hash it, and let a reader parse exactly the bytes hashed.

    The record of a run must describe the bytes the run used, even if the
    file is swapped or rewritten while the run reads it. Inside the block,
    :attr:`Pinned.path` is a link, in a private folder, to the descriptor
    the bytes were hashed from (``/proc/self/fd``), with the file's own
    name: a reader that opens it several times opens that same file each
    time, whatever the original path names meanwhile. When the block ends
    that file is checked unchanged: its size and modification time, and,
    if its change time moved (a rename or removal moves it too), its
    content's SHA-256. Where ``/proc`` is missing, the reader gets the
    original path, and the block's end checks that it still names the same
    file (device, inode, size, modification and change times).

    Yields None (and checks nothing) when the file cannot be opened, is not
    a regular file or is larger than ``limit``: the reader's own checks
    report that.

    Raises
    ------
    OutputError
        The file changed while the run read it.
    """
    item = item if isinstance(item, InputFile) else InputFile(item)
    original = Path(item.path)
    try:
        resolved = original.resolve()
        fd, st = _open_regular(resolved, limit)
    except (OSError, ValueError, RuntimeError):
        yield None
        return
    private = None
    try:
        try:
            data = _read_fd(fd, st)
        except (OSError, ValueError):
            raise OutputError(f"{original}: changed while electroloc read it; run again when it is complete") from None
        snap = _checked(Snapshot(item, resolved, data, sha256_bytes(data)))
        path = original
        proc = f"/proc/self/fd/{fd}"
        if os.path.exists(proc):
            try:
                private = tempfile.mkdtemp(prefix="electroloc-read-")
                link = Path(private) / (resolved.name or "input")
                os.symlink(proc, link)
                if _identity(os.stat(link)) == _identity(st):
                    path = link
            except OSError:  # no private folder to be had: the original path, checked at the end
                pass
        yield Pinned(path, snap)
        if path != original:  # read through the descriptor: only an in-place rewrite can have changed it
            now = os.fstat(fd)
            changed = _identity(now)[2:4] != _identity(st)[2:4]  # size, modification time
            if not changed and now.st_ctime_ns != st.st_ctime_ns:
                # Renaming or removing the file moves its change time too: then its content tells.
                changed = _hash_fd(fd, st.st_size) != snap.sha256
        else:
            changed = _identity(os.stat(resolved)) != _identity(st) or original.resolve() != resolved
        if changed:
            raise OutputError(f"{original}: changed while electroloc read it (it was replaced or rewritten); "
                              "the results would not match the record: run again")
    finally:
        os.close(fd)
        if private is not None:
            shutil.rmtree(private, ignore_errors=True)


def snapshots(items: Iterable[Snapshot | InputFile | str | Path],
              expected: Mapping[str, tuple[int, ...]] | None = None) -> list[Snapshot]:
    """:func:`snapshot` of each item not read yet, once per resolved path (the first mention wins).

    ``expected`` maps a path as given to the file's :func:`identity` when
    the run first looked at it (see :func:`snapshot`).
    """
    seen: dict[Path, Snapshot] = {}
    expected = expected or {}
    for item in items:
        if isinstance(item, Snapshot):
            seen.setdefault(item.resolved, item)
            continue
        item = item if isinstance(item, InputFile) else InputFile(item)
        key = Path(item.path).resolve()
        if key not in seen:
            seen[key] = snapshot(item, expected.get(os.fspath(item.path)))
    return list(seen.values())


def scenario_inputs(scenarios: Sequence[Any], param: str = "scenarios") -> list[InputFile]:
    """The input files of loaded scenarios: each scenario file, then its inputs CSV if it has one.

    Parameters
    ----------
    scenarios : sequence of electroloc.scenario.Scenario
        In the order they were given on the command line (``index`` counts them).
    param : str
        The command-line parameter that named them.
    """
    files: list[InputFile] = []
    for i, sc in enumerate(scenarios):
        files.append(InputFile(sc.path, "scenario", param, i))
        source = getattr(sc.inputs, "source", None)
        named = [source] if source else []
        named += [f for f in getattr(sc, "input_files", ()) if f not in named]
        for other in named:
            files.append(InputFile(other, "inputs"))
    return files


def model_providers(scenarios: Sequence[Any]) -> dict[str, dict[str, str]]:
    """Which distribution and version supplied every sensor model the scenarios use (truth and observers)."""

    names: list[str] = []
    for sc in scenarios:
        names += [o.sensor for o in sc.observers]
        names += [t.model for t in getattr(sc, "truth", {}).values()]
    out = {}
    for name in dict.fromkeys(names):
        model = load_sensor(name)
        out[name] = {"distribution": model.distribution, "version": model.version,
                     "kind": "symbolic" if model.supports("symbolic") else "numeric"}
    return out


def scenario_seeds(scenarios: Sequence[Any]) -> list[dict[str, Any]]:
    """The ``seeds`` of a record: each scenario's name, file and seed."""
    return [{"scenario": sc.name, "file": str(sc.path), "seed": int(sc.seed)} for sc in scenarios]


def versions() -> dict[str, str | None]:
    """Python's version and platform, and each of :data:`LIBRARIES`' installed version (None if absent)."""
    found: dict[str, str | None] = {
        "python": platform.python_version(),
        "python_implementation": platform.python_implementation(),
        "platform": platform.platform(),
    }
    for name in LIBRARIES:
        try:
            found[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            found[name] = None
    return found


def plugin_distributions() -> dict[str, list[dict[str, str | None]]]:
    """Every installed entry point of both plugin groups, with the distribution and version declaring it.

    Read from the installed metadata; no plugin is imported.
    """

    groups: dict[str, list[dict[str, str | None]]] = {}
    for group in (SENSOR_GROUP, OBSERVER_GROUP):
        entries = []
        for ep in sorted(metadata.entry_points(group=group), key=lambda e: (e.name, e.value)):
            dist = getattr(ep, "dist", None)
            entries.append({
                "name": ep.name, "value": ep.value,
                "distribution": dist.metadata["Name"] if dist is not None else None,
                "version": dist.version if dist is not None else None,
            })
        groups[group] = entries
    return groups


def utc_now() -> str:
    """The current UTC time, ISO 8601 to the second, e.g. ``2026-12-13T09:41:07Z``."""
    return _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _plain(value: Any) -> Any:
    """A command-line value as JSON: paths as strings, tuples as lists."""
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if isinstance(value, Mapping):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return str(value)


def run_record(
    inputs: Iterable[Snapshot | InputFile | str | Path] = (),
    *,
    command: str | None = None,
    params: Mapping[str, Any] | None = None,
    seeds: Sequence[Mapping[str, Any]] | None = None,
    started_utc: str | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The provenance record of a run, as a JSON-ready dict.

    Parameters
    ----------
    inputs : iterable
        The run's input files, read now unless already :class:`Snapshot` s.
    command : str, optional
        The electroloc command (``simulate``, ``observe``, ...).
    params : mapping, optional
        Its parsed options by parameter name (what :func:`prepare_rerun` replays).
    seeds : sequence of mapping, optional
        See :func:`scenario_seeds`.
    started_utc : str, optional
        When the run started (default: not recorded).
    extra : mapping, optional
        More fields, e.g. which distribution supplied each sensor model;
        they may not reuse a key of :data:`RESERVED`.

    Raises
    ------
    ValueError
        ``extra`` reuses a reserved key.
    """
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(RESERVED))
    if clash:
        raise ValueError(f"run_record: extra fields may not reuse the reserved keys {clash}")
    plan = _RERUN.get()
    snaps = snapshots(inputs)
    plain_params = _plain(dict(params)) if params is not None else None
    plain_seeds = [_plain(dict(s)) for s in seeds] if seeds is not None else None
    if plan is not None:  # name the original inputs, not their scratch copies
        plain_params = _unalias(plain_params, plan.aliases)
        plain_seeds = _unalias(plain_seeds, plan.aliases)
        extra.setdefault("rerun_of", plan.origin)
    record: dict[str, Any] = {
        "format": RUN_FORMAT,
        "command": command,
        "params": plain_params,
        "argv": list(sys.argv),
        "cwd": os.getcwd(),
        "started_utc": started_utc,
        "written_utc": utc_now(),
        "seeds": plain_seeds,
        "versions": versions(),
        "plugins": plugin_distributions(),
        "inputs": [s.as_record() for s in snaps],
    }
    record.update(_plain(extra))
    return record


def _unalias(value: Any, aliases: Mapping[str, str]) -> Any:
    if isinstance(value, str):
        return aliases.get(value, value)
    if isinstance(value, list):
        return [_unalias(v, aliases) for v in value]
    if isinstance(value, dict):
        return {k: _unalias(v, aliases) for k, v in value.items()}
    return value


def write_run_record(folder: str | Path, record: Mapping[str, Any]) -> Path:
    """Write ``record`` as ``folder/run.json`` (UTF-8, indented, key order kept)."""
    path = Path(folder) / RUN_FILE
    path.write_text(json.dumps(record, indent=2, ensure_ascii=False) + "\n", encoding="utf-8")
    return path


def read_run_record(folder: str | Path) -> dict[str, Any]:
    """Read and check ``folder/run.json``; nothing is written.

    The whole record is checked (see :func:`read_rerun`): the file (a
    regular file, at most :data:`MAX_RECORD_BYTES`), its JSON, the type of
    every field, the command, and every stored input's path, place and
    SHA-256.

    Raises
    ------
    OutputError
        One line naming the file and the key: no record, not a regular
        file, too large, not JSON, another format, a field of the wrong
        type, a command no record is written by, a path that is not a plain
        absolute one, or a stored input whose content does not match its
        SHA-256 (the record was edited).
    """
    return _load_record(Path(folder))[2]


def _load_record(folder: Path) -> tuple[Path, bytes, dict[str, Any], list[StoredInput]]:
    """``folder/run.json``: its path, its bytes (read once), the record, and its stored inputs, all checked."""
    path = folder / RUN_FILE
    try:
        fd, st = _open_regular(path, MAX_RECORD_BYTES)
    except FileNotFoundError:
        raise OutputError(f"{folder}: holds no {RUN_FILE}, so there is no record to re-run "
                          "(it was not written by electroloc, or by a version before 0.2)") from None
    except OSError as exc:
        raise OutputError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise OutputError(f"{path}: {exc}; a run record is one electroloc wrote") from None
    try:

        # The text, the parsed record and the decoded copies of the inputs.
        size = st.st_size
        check(Plan("rerun", (Need(f"{path}: {size / 2**20:.0f} MiB", 4 * size, 0, 0.0, "FOLDER", None,
                                  "re-run on a machine with more memory"),)))
        raw = _read_fd(fd, st)
    except OSError as exc:
        raise OutputError(f"{path}: cannot be read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise OutputError(f"{path}: {exc}") from None
    finally:
        os.close(fd)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise OutputError(f"{path}: cannot be read: it is not UTF-8 text") from None
    try:
        record = json.loads(text, object_pairs_hook=_no_duplicate_keys)
    except json.JSONDecodeError as exc:
        raise OutputError(f"{path}: is not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except _DuplicateKey as exc:
        raise OutputError(f"{path}: is not a run record: the key {shown(exc.args[0])} appears twice "
                          "in one object") from None
    except RecursionError:
        raise OutputError(f"{path}: is nested too deeply to be a run record") from None
    except ValueError as exc:  # e.g. an integer of more digits than Python converts
        raise OutputError(f"{path}: is not valid JSON ({str(exc)[:80]})") from None
    if not isinstance(record, dict) or record.get("format") != RUN_FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise OutputError(f"{path}: is not an electroloc run record of format {RUN_FORMAT} (found {shown(found)})")
    _check_fields(path, record)
    stored = [_stored_input(path, i, entry, record["params"]) for i, entry in enumerate(record["inputs"])]
    _lay_out(path, stored)
    return path, raw, record, stored


class _DuplicateKey(Exception):
    pass


def _no_duplicate_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise _DuplicateKey(key)
        out[key] = value
    return out


def _malformed(path: Path, key: str, reason: str) -> OutputError:
    return OutputError(f"{path}: {key}: {reason}")


def _is_str_or_none(value: Any) -> bool:
    return value is None or isinstance(value, str)


def _check_fields(path: Path, record: dict[str, Any]) -> None:
    """Refuse a record whose fields ``rerun`` reads are missing or of the wrong type, or whose command is not one."""
    command = record.get("command")
    if not isinstance(command, str):
        raise _malformed(path, "command", "is missing or malformed")
    if command not in RECORDED_COMMANDS:
        raise _malformed(path, "command", f"{shown(command)} is not a command that writes a run record "
                                          f"({', '.join(RECORDED_COMMANDS)}); refusing to re-run it")
    if not isinstance(record.get("params"), dict):
        raise _malformed(path, "params", "is missing or malformed")
    inputs = record.get("inputs")
    if not isinstance(inputs, list):
        raise _malformed(path, "inputs", "is missing or malformed")
    if len(inputs) > MAX_RECORD_INPUTS:
        raise _malformed(path, "inputs", f"holds {len(inputs)} files; a record holds at most {MAX_RECORD_INPUTS}")
    optional: dict[str, Any] = {
        "argv": lambda v: isinstance(v, list) and all(isinstance(a, str) for a in v),
        "cwd": lambda v: isinstance(v, str),
        "started_utc": _is_str_or_none,
        "written_utc": lambda v: isinstance(v, str),
        "seeds": lambda v: v is None or (isinstance(v, list) and all(isinstance(e, dict) for e in v)),
        "versions": lambda v: isinstance(v, dict) and all(_is_str_or_none(x) for x in v.values()),
        "plugins": lambda v: isinstance(v, dict) and all(
            isinstance(entries, list) and all(
                isinstance(e, dict) and isinstance(e.get("name"), str)
                and all(_is_str_or_none(e.get(k)) for k in ("value", "distribution", "version"))
                for e in entries)
            for entries in v.values()),
    }
    for key, ok in optional.items():
        if key in record and not ok(record[key]):
            raise _malformed(path, key, "is malformed")


_SHA256 = re.compile(r"[0-9a-f]{64}")
_ENTRY_KEYS = frozenset({"role", "given", "path", "param", "index", "sha256", "bytes", "encoding", "content"})
_CONTROL = re.compile(r"[\x00-\x1f\x7f]")


@dataclass
class StoredInput:
    """One stored input of a checked record (see :func:`read_rerun`).

    Attributes
    ----------
    original : str
        The recorded path (absolute, normalised): a name, never a place to write.
    given : str
        The path as the original run was given it.
    param, index : str or None, int or None
        The option it was given as, and its place in that option's values.
    sha256 : str
    data : bytes
        The stored content (its SHA-256 checked).
    name : str
        Where the copy goes, relative to the scratch folder's :data:`COPIES`
        folder: the original's path below the deepest folder holding every
        recorded input, so that one input naming another by a relative path
        (a scenario's ``inputs.file``) still finds its copy.
    """

    original: str
    given: str
    param: str | None
    index: int | None
    sha256: str
    data: bytes
    name: str = ""


def _recorded_path(path: Path, key: str, value: Any) -> str:
    """``value`` if it is a plain absolute path (normalised, no control character); refused otherwise."""
    if not isinstance(value, str) or not value:
        raise _malformed(path, key, f"must be the absolute path of a file, got {shown(value)}")
    if len(value) > MAX_PATH_CHARS:
        raise _malformed(path, key, f"is a path of {len(value)} characters; at most {MAX_PATH_CHARS}")
    if _CONTROL.search(value):
        raise _malformed(path, key, f"{shown(value)} holds a control character (a NUL, a newline, ...)")
    if not os.path.isabs(value) or value.startswith("//"):
        raise _malformed(path, key, f"{shown(value)} is not an absolute path")
    if os.path.normpath(value) != value or value.endswith(os.sep):
        raise _malformed(path, key, f"{shown(value)} is not a normalised path (it holds '..', '.' or an empty "
                                    "part)")
    parts = value.split(os.sep)[1:]
    try:
        too_long = any(len(os.fsencode(part)) > 255 for part in parts)
    except UnicodeError:
        raise _malformed(path, key, f"{shown(value)} cannot be a file name here") from None
    if too_long:
        raise _malformed(path, key, f"{shown(value)} has a part longer than 255 bytes")
    return value


def _stored_input(path: Path, i: int, entry: Any, params: dict[str, Any]) -> StoredInput:
    where = f"inputs[{i}]"
    if not isinstance(entry, dict):
        raise _malformed(path, where, "is malformed (not an object)")
    unknown = sorted(set(entry) - _ENTRY_KEYS)
    if unknown:
        raise _malformed(path, f"{where}.{shown(unknown[0])}", "is not a key of an input entry")
    original = _recorded_path(path, f"{where}.path", entry.get("path"))
    given = entry.get("given", original)
    if not isinstance(given, str) or "\x00" in given:
        raise _malformed(path, f"{where}.given", f"must be a path, got {shown(given)}")
    if not isinstance(entry.get("role"), str):
        raise _malformed(path, f"{where}.role", "is missing or malformed")
    sha = entry.get("sha256")
    if not isinstance(sha, str) or not _SHA256.fullmatch(sha):
        raise _malformed(path, f"{where}.sha256", "must be 64 lowercase hexadecimal digits")
    content, encoding = entry.get("content"), entry.get("encoding")
    if not isinstance(content, str):
        raise _malformed(path, f"{where}.content", "is missing or malformed")
    if encoding == "utf-8":
        try:
            data = content.encode("utf-8")
        except UnicodeEncodeError:
            raise _malformed(path, f"{where}.content", "is not valid UTF-8 text") from None
    elif encoding == "base64":
        try:
            data = base64.b64decode(content, validate=True)
        except ValueError:
            raise OutputError(f"{path}: the stored copy of {shown(original)} is not valid base64") from None
    else:
        raise OutputError(f"{path}: the stored copy of {shown(original)} has an unknown encoding {shown(encoding)}")
    size = entry.get("bytes", len(data))
    if not isinstance(size, int) or isinstance(size, bool) or size != len(data):
        raise _malformed(path, f"{where}.bytes", f"is {shown(size)}, but the stored copy holds {len(data)} bytes")
    if sha256_bytes(data) != sha:
        raise OutputError(f"{path}: the stored copy of {original} does not match its sha256; "
                          "the record was edited or damaged")
    param, index = entry.get("param"), entry.get("index")
    if param is not None:
        if not isinstance(param, str) or param not in params:
            raise OutputError(f"{path}: input {original} was given as {shown(param)}, "
                              "which the recorded options do not hold")
        slot = params[param]
        if isinstance(slot, list):
            if (not isinstance(index, int) or isinstance(index, bool) or not 0 <= index < len(slot)
                    or not isinstance(slot[index], str)):
                raise OutputError(f"{path}: input {original} has no place {shown(index)} in '{param}'")
        elif not isinstance(slot, str) or index is not None:
            raise OutputError(f"{path}: input {original} has no place {shown(index)} in '{param}'")
    elif index is not None:
        raise _malformed(path, f"{where}.index", "is set, but 'param' is not")
    return StoredInput(original, given, param, index, sha, data)


def _lay_out(path: Path, stored: list[StoredInput]) -> None:
    """Choose every copy's name below the scratch folder; refuse two copies that would collide.

    Each name is the original's path relative to the deepest folder that
    holds every recorded input: checked plain absolute paths have no
    ``..``, so no name can leave the scratch folder.
    """
    files: dict[str, int] = {}
    slots: dict[tuple[str, int | None], int] = {}
    for i, s in enumerate(stored):
        if s.original in files:
            raise _malformed(path, f"inputs[{i}].path",
                             f"names {shown(s.original)} again (inputs[{files[s.original]}])")
        files[s.original] = i
        if s.param is not None:
            slot = (s.param, s.index)
            if slot in slots:
                raise _malformed(path, f"inputs[{i}].param",
                                 f"fills the place of inputs[{slots[slot]}] in '{s.param}' again")
            slots[slot] = i
    for i, s in enumerate(stored):
        folder = os.path.dirname(s.original)
        while folder != os.path.dirname(folder):
            if folder in files:
                raise _malformed(path, f"inputs[{i}].path", f"lies inside {shown(folder)}, another input's file")
            folder = os.path.dirname(folder)
    if not stored:
        return
    common = os.path.commonpath([os.path.dirname(s.original) for s in stored])
    for s in stored:
        name = os.path.relpath(s.original, common)
        if os.path.isabs(name) or name.split(os.sep)[0] in ("", ".", ".."):  # cannot happen for checked paths
            raise OutputError(f"{path}: cannot place the stored copy of {shown(s.original)}")
        s.name = name


@dataclass
class RerunPlan:
    """What :func:`read_rerun` found: the command to replay and how.

    Attributes
    ----------
    command : str
        The recorded command.
    params : dict
        Its recorded options; after :func:`write_rerun_inputs`, with each
        recorded input replaced by its copy in the scratch folder (``out``
        and ``force`` as recorded: the caller sets its own).
    notes : list of str
        One line each: inputs that changed or are gone, versions that differ.
    aliases : dict
        Copy path -> original path, for the new record.
    given : dict
        Original path -> the path as the original run was given it.
    recorded : dict
        Original path -> recorded SHA-256.
    origin : dict
        The ``rerun_of`` field of the new record: the folder and its run.json's SHA-256.
    stored : list of StoredInput
        The checked stored inputs, each with the name its copy will have.
    scratch : Path or None
        Where the copies were written (None until then).
    """

    command: str
    params: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    aliases: dict[str, str] = field(default_factory=dict)
    given: dict[str, str] = field(default_factory=dict)
    recorded: dict[str, str] = field(default_factory=dict)
    origin: dict[str, Any] = field(default_factory=dict)
    stored: list[StoredInput] = field(default_factory=list)
    scratch: Path | None = None

    def slots(self) -> set[tuple[str, int | None]]:
        """The (option, place) pairs a stored input fills (place None for a single-valued option)."""
        return {(s.param, s.index) for s in self.stored if s.param is not None}


_RERUN: contextvars.ContextVar[RerunPlan | None] = contextvars.ContextVar("electroloc_rerun", default=None)


def read_rerun(folder: str | Path) -> RerunPlan:
    """Read and check ``folder/run.json`` whole, and plan its re-run; nothing is written.

    Checked, before anything is written anywhere: that run.json is a
    regular file of at most :data:`MAX_RECORD_BYTES`, valid JSON without a
    repeated key, of format :data:`RUN_FORMAT`; the type of every field;
    that the command is one of :data:`RECORDED_COMMANDS`; and for every
    stored input, that its path is a plain absolute one (no ``..``, ``.``,
    empty part or control character), named once and not inside another
    input's path, that its place among the options exists, and that its
    content matches its SHA-256. Each copy's name below the scratch folder
    is chosen then (see :class:`StoredInput`); :func:`write_rerun_inputs`
    writes them.

    Raises
    ------
    OutputError
        See :func:`read_run_record`.
    """
    folder = Path(folder)
    _, raw, record, stored = _load_record(folder)
    plan = RerunPlan(record["command"], dict(record["params"]), stored=stored,
                     origin={"folder": str(folder.resolve()), "run_json_sha256": sha256_bytes(raw)})
    for s in stored:
        plan.given[s.original] = s.given
        plan.recorded[s.original] = s.sha256
        plan.notes.extend(_compare_original(Path(s.original), s.sha256))
    plan.notes.extend(_compare_versions(record))
    return plan


def write_rerun_inputs(plan: RerunPlan, scratch: str | Path) -> RerunPlan:
    """Write the stored inputs of a checked plan under ``scratch/inputs``, each at the name the plan chose.

    ``scratch`` must be an empty folder made for this, or not exist yet
    (the caller removes it). Folders and files are created one name at a time, relative to
    their parent's descriptor, never following a symbolic link, and never
    over an existing file. ``plan.params`` then names the copies.

    Raises
    ------
    OutputError
        ``scratch`` is not an empty folder, or a copy cannot be written.
    """
    if plan.scratch is not None:
        raise ValueError("write_rerun_inputs: this plan's inputs are written already")
    scratch = Path(scratch)
    try:
        if not os.path.lexists(scratch):
            scratch.mkdir(mode=0o700, parents=True)
        scratch = scratch.resolve()
        if not scratch.is_dir() or any(scratch.iterdir()):
            raise OutputError(f"{scratch}: the scratch folder of a re-run must be a new, empty folder")
        _write_copies(scratch, plan.stored)
    except OSError as exc:
        raise OutputError(f"{scratch}: cannot write the stored inputs of the re-run: {exc.strerror or exc}") from None
    plan.scratch = scratch
    params = plan.params
    for s in plan.stored:
        copy = str(scratch / COPIES / s.name)
        plan.aliases[copy] = s.original
        if s.param is None:
            continue
        if isinstance(params[s.param], list):
            params[s.param] = list(params[s.param])
            params[s.param][s.index] = copy
        else:
            params[s.param] = copy
    return plan


_DIR_FLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
_NEW_FILE = (os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
             | getattr(os, "O_BINARY", 0))


def _write_copies(scratch: Path, stored: list[StoredInput]) -> None:
    if not {os.open, os.mkdir} <= os.supports_dir_fd:  # pragma: no cover - Windows: by path, exclusive create
        for s in stored:
            copy = scratch / COPIES / s.name
            copy.parent.mkdir(parents=True, exist_ok=True)
            with open(copy, "xb") as fh:
                fh.write(s.data)
        return
    root = os.open(scratch, _DIR_FLAGS)
    try:
        os.mkdir(COPIES, 0o700, dir_fd=root)
        for s in stored:
            *folders, name = s.name.split(os.sep)
            fd = os.open(COPIES, _DIR_FLAGS, dir_fd=root)
            try:
                for part in folders:
                    with contextlib.suppress(FileExistsError):
                        os.mkdir(part, 0o700, dir_fd=fd)
                    inner = os.open(part, _DIR_FLAGS, dir_fd=fd)  # O_NOFOLLOW: a link here is refused
                    os.close(fd)
                    fd = inner
                out = os.open(name, _NEW_FILE, 0o600, dir_fd=fd)
                try:
                    view = memoryview(s.data)
                    while view:
                        view = view[os.write(out, view[: 1 << 24]):]
                finally:
                    os.close(out)
            finally:
                os.close(fd)
    finally:
        os.close(root)


def prepare_rerun(folder: str | Path, scratch: str | Path) -> RerunPlan:
    """Read and check ``folder/run.json`` (:func:`read_rerun`), then write its stored inputs under ``scratch``.

    Nothing is written unless the whole record passes. Each input is
    written at ``scratch/inputs/<name>`` (see :class:`StoredInput`), so
    paths that one input gives relative to another (a scenario's
    ``inputs.file``) still lead to the copy.

    Parameters
    ----------
    folder : path
        An output folder with a run.json.
    scratch : path
        An empty folder that outlives the re-run (the caller removes it).

    Raises
    ------
    OutputError
        See :func:`read_run_record` and :func:`write_rerun_inputs`.
    """
    return write_rerun_inputs(read_rerun(folder), scratch)


def _compare_original(original: Path, sha256: str) -> list[str]:
    """A note if the recorded original is gone, unreadable, not a regular file, or changed (read bounded)."""
    try:
        fd, st = _open_regular(original, MAX_INPUT_BYTES)
    except FileNotFoundError:
        return [f"{original} is gone; re-running from the copy stored in run.json"]
    except OSError as exc:
        return [f"{original} cannot be read ({exc.strerror or exc}); re-running from the copy stored in run.json"]
    except ValueError as exc:
        return [f"{original} {exc}; re-running from the copy stored in run.json"]
    try:
        now = _hash_fd(fd, st.st_size)
    except OSError as exc:
        return [f"{original} cannot be read ({exc.strerror or exc}); re-running from the copy stored in run.json"]
    finally:
        os.close(fd)
    if now is None:
        return [f"{original} changed while electroloc read it; re-running from the copy stored in run.json"]
    if now != sha256:
        return [f"{original} changed since the recorded run (sha256 {sha256[:12]}... then, "
                f"{now[:12]}... now); re-running from the copy stored in run.json"]
    return []


def _text(value: Any, limit: int = 80) -> str:
    """A value from the record, for a note: one line, bounded."""
    return _CONTROL.sub("?", str(value))[:limit]


def _compare_versions(record: Mapping[str, Any]) -> list[str]:
    notes = []
    then = record.get("versions") or {}
    now = versions()
    for name in ("electroloc", "numpy", "scipy", "sympy", "pandas"):
        if name in then and then[name] != now.get(name):
            notes.append(f"recorded with {name} {_text(then[name])}, now {now.get(name)}; results may differ")
    recorded_plugins = record.get("plugins") or {}
    current = plugin_distributions()
    for group, entries in recorded_plugins.items():
        have = {e["name"]: e for e in current.get(group, [])}
        for e in entries:
            cur = have.get(e["name"])
            if cur is None:
                notes.append(f"plugin {_text(e['name'])} ({_text(group)}) was installed then and is not now")
            elif (cur["distribution"], cur["version"]) != (e.get("distribution"), e.get("version")):
                notes.append(f"plugin {_text(e['name'])} was {_text(e.get('distribution'))} "
                             f"{_text(e.get('version'))}, now {cur['distribution']} {cur['version']}; "
                             "results may differ")
    return notes


@contextlib.contextmanager
def rerun_context(plan: RerunPlan) -> Iterator[RerunPlan]:
    """While active, new records name the original inputs and carry ``rerun_of``."""
    token = _RERUN.set(plan)
    try:
        yield plan
    finally:
        _RERUN.reset(token)


__all__ = [
    "COPIES", "InputFile", "LIBRARIES", "RECORDED_COMMANDS", "RUN_FILE", "RUN_FORMAT", "Pinned", "RerunPlan",
    "Snapshot", "StoredInput", "identity", "pinned", "plugin_distributions", "prepare_rerun", "read_regular",
    "read_rerun", "read_run_record", "rerun_context", "run_record", "scenario_inputs", "scenario_seeds", "snapshot",
    "snapshots", "versions", "write_rerun_inputs", "write_run_record",
]
