"""Provenance: the ``run.json`` record in every output folder, and re-running a folder from it.

A record holds what is needed to say how a folder was made and to make it
again: the command and its options, the process's argv and working folder,
the UTC time, every input file's content with its SHA-256 (scenarios, their
inputs CSVs; later logs and calibration files), each scenario's seed, and
the versions of Python, electroloc, its libraries and every installed
plugin distribution (both entry-point groups). Other commands add fields of
their own through the ``extra`` mapping of :func:`run_record`.

:func:`prepare_rerun` turns a record back into a command: it writes the
stored copies of the inputs into a scratch folder, so that a re-run does not
depend on the original files (it says when they changed or are gone), and
returns the command's options with the copies in place of the originals.
While :func:`rerun_context` is active, the record of the new run names the
original paths, not the scratch copies.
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
import sys
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

from .errors import OutputError

#: The record's file name inside an output folder.
RUN_FILE = "run.json"
#: The largest run record ``rerun`` reads (it holds copies of the inputs, logs of up to 2 GiB included).
MAX_RECORD_BYTES = 3 * 2**30
#: The largest input file recorded (the largest a reader takes: a log, ``electroloc.logs.MAX_LOG_BYTES``).
MAX_INPUT_BYTES = 2 * 2**30
#: The record's format tag; bumped when a field changes meaning.
RUN_FORMAT = "electroloc-run/1"
#: Distributions whose versions every record states (None when not installed).
LIBRARIES = ("electroloc", "numpy", "scipy", "sympy", "pandas", "matplotlib", "click", "PyYAML", "pyarrow")
#: Keys :func:`run_record` fills itself; ``extra`` may not use them.
RESERVED = ("format", "command", "params", "argv", "cwd", "started_utc", "written_utc", "seeds",
            "versions", "plugins", "inputs")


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


def _input_error(file: str, key: str | None, reason: str) -> OutputError:
    return OutputError(f"{file}: cannot read this input to record it: {reason}")


def snapshot(item: InputFile | str | Path) -> Snapshot:
    """Read an input file once and hash it.

    Raises
    ------
    OutputError
        The file cannot be read; or, during a re-run, it lies outside the
        stored copies and differs from the recorded one (a scenario that
        names its inputs file by an absolute path).
    """
    item = item if isinstance(item, InputFile) else InputFile(item)
    path = Path(item.path)
    from .files import read_bounded

    try:
        resolved = path.resolve()
    except OSError as exc:
        raise OutputError(f"{path}: cannot read this input to record it: {exc.strerror or exc}") from None
    data = read_bounded(resolved, MAX_INPUT_BYTES, "input", error=_input_error)
    snap = Snapshot(item, resolved, data, sha256_bytes(data))
    plan = _RERUN.get()
    if plan is not None and str(resolved) not in plan.aliases:
        recorded = plan.recorded.get(str(resolved))
        if recorded is None or recorded != snap.sha256:
            what = "is not in the record" if recorded is None else "differs from the recorded copy"
            raise OutputError(f"{resolved}: this input of the re-run {what}, and the scenario names it by a path "
                              "outside the stored copies, so the re-run cannot use the copy; restore the file")
    return snap


def snapshots(items: Iterable[Snapshot | InputFile | str | Path]) -> list[Snapshot]:
    """:func:`snapshot` of each item not read yet, once per resolved path (the first mention wins)."""
    seen: dict[Path, Snapshot] = {}
    for item in items:
        if isinstance(item, Snapshot):
            seen.setdefault(item.resolved, item)
            continue
        item = item if isinstance(item, InputFile) else InputFile(item)
        key = Path(item.path).resolve()
        if key not in seen:
            seen[key] = snapshot(item)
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
    from .plugins import load_sensor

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
    from .plugins import OBSERVER_GROUP, SENSOR_GROUP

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


def _record_error(file: str, key: str | None, reason: str) -> OutputError:
    """A refusal of :mod:`electroloc.files` about a file of a run, as an :class:`OutputError`."""
    return OutputError(f"{file}: {key + ': ' if key else ''}{reason}")


def read_run_record(folder: str | Path) -> dict[str, Any]:
    """Read and check ``folder/run.json``.

    Raises
    ------
    OutputError
        No record, not JSON, another format, or a stored input whose
        content does not match its SHA-256 (the record was edited).
    """
    folder = Path(folder)
    path = folder / RUN_FILE
    if not os.path.lexists(path):
        raise OutputError(f"{folder}: holds no {RUN_FILE}, so there is no record to re-run "
                          "(it was not written by electroloc, or by a version before 0.2)")
    from .files import open_regular, read_limited

    with open_regular(path, "run record", _record_error) as fh:
        size = os.fstat(fh.fileno()).st_size
        if size > MAX_RECORD_BYTES:
            raise OutputError(f"{path}: is {size / 2**30:.1f} GiB, larger than a run record may be "
                              f"({MAX_RECORD_BYTES // 2**30} GiB)")
        from .resources import Need, Plan, check

        # The text, the parsed record and the decoded copies of the inputs.
        check(Plan("rerun", (Need(f"{path}: {size / 2**20:.0f} MiB", 4 * size, 0, 0.0, "FOLDER", None,
                                  "re-run on a machine with more memory"),)))
        raw = read_limited(fh, MAX_RECORD_BYTES, str(path), "run record", error=_record_error)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise OutputError(f"{path}: cannot be read: {exc}") from None
    del raw
    try:
        record = json.loads(text)
    except json.JSONDecodeError as exc:
        raise OutputError(f"{path}: is not valid JSON (line {exc.lineno}: {exc.msg})") from None
    except RecursionError:
        raise OutputError(f"{path}: is nested too deeply to be a run record") from None
    if not isinstance(record, dict) or record.get("format") != RUN_FORMAT:
        found = record.get("format") if isinstance(record, dict) else type(record).__name__
        raise OutputError(f"{path}: is not an electroloc run record of format {RUN_FORMAT} (found {found!r})")
    for key, kind in (("command", str), ("params", dict), ("inputs", list)):
        if not isinstance(record.get(key), kind):
            raise OutputError(f"{path}: '{key}' is missing or malformed")
    for entry in record["inputs"]:
        stored = _stored_bytes(path, entry)
        if sha256_bytes(stored) != entry.get("sha256"):
            raise OutputError(f"{path}: the stored copy of {entry.get('path')} does not match its sha256; "
                              "the record was edited or damaged")
    return record


def _stored_bytes(path: Path, entry: Any) -> bytes:
    if (not isinstance(entry, dict) or not isinstance(entry.get("content"), str)
            or not isinstance(entry.get("path"), str)):
        raise OutputError(f"{path}: an entry of 'inputs' is malformed")
    if entry.get("encoding") == "utf-8":
        return entry["content"].encode("utf-8")
    if entry.get("encoding") == "base64":
        try:
            return base64.b64decode(entry["content"], validate=True)
        except ValueError:
            raise OutputError(f"{path}: the stored copy of {entry['path']} is not valid base64") from None
    raise OutputError(f"{path}: the stored copy of {entry['path']} has an unknown encoding {entry.get('encoding')!r}")


@dataclass
class RerunPlan:
    """What :func:`prepare_rerun` found: the command to replay and how.

    Attributes
    ----------
    command : str
        The recorded command.
    params : dict
        Its recorded options, with each recorded input replaced by its copy
        in the scratch folder (``out`` and ``force`` as recorded: the caller
        sets its own).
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
    """

    command: str
    params: dict[str, Any]
    notes: list[str] = field(default_factory=list)
    aliases: dict[str, str] = field(default_factory=dict)
    given: dict[str, str] = field(default_factory=dict)
    recorded: dict[str, str] = field(default_factory=dict)
    origin: dict[str, Any] = field(default_factory=dict)


_RERUN: contextvars.ContextVar[RerunPlan | None] = contextvars.ContextVar("electroloc_rerun", default=None)


def prepare_rerun(folder: str | Path, scratch: str | Path) -> RerunPlan:
    """Read ``folder/run.json`` and write its stored inputs under ``scratch``.

    Each input is written at ``scratch/<its original absolute path>``, so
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
        See :func:`read_run_record`; or a recorded input that no option of
        the command names.
    """
    folder = Path(folder)
    record = read_run_record(folder)
    from .files import read_bounded

    raw = read_bounded(folder / RUN_FILE, MAX_RECORD_BYTES, "run record", error=_record_error)
    scratch = Path(scratch).resolve()
    params = dict(record["params"])
    plan = RerunPlan(record["command"], params,
                     origin={"folder": str(folder.resolve()), "run_json_sha256": sha256_bytes(raw)})
    for entry in record["inputs"]:
        original = Path(entry["path"])
        data = _stored_bytes(folder / RUN_FILE, entry)
        copy = scratch / original.relative_to(original.anchor)
        copy.parent.mkdir(parents=True, exist_ok=True)
        copy.write_bytes(data)
        plan.aliases[str(copy)] = str(original)
        plan.given[str(original)] = entry.get("given", str(original))
        plan.recorded[str(original)] = entry["sha256"]
        plan.notes.extend(_compare_original(original, entry))
        param, index = entry.get("param"), entry.get("index")
        if param is not None:
            if param not in params:
                raise OutputError(f"{folder / RUN_FILE}: input {original} was given as '{param}', "
                                  "which the recorded options do not hold")
            if isinstance(params[param], list) and isinstance(index, int) and 0 <= index < len(params[param]):
                params[param] = list(params[param])
                params[param][index] = str(copy)
            elif not isinstance(params[param], list):
                params[param] = str(copy)
            else:
                raise OutputError(f"{folder / RUN_FILE}: input {original} has no place {index!r} in '{param}'")
    plan.notes.extend(_compare_versions(record))
    return plan


def _compare_original(original: Path, entry: Mapping[str, Any]) -> list[str]:
    from .files import read_bounded

    if not os.path.lexists(original):
        return [f"{original} is gone; re-running from the copy stored in run.json"]
    try:  # the recorded path may name anything (a FIFO, /dev/zero): read only a bounded regular file
        now = sha256_bytes(read_bounded(original, MAX_INPUT_BYTES, "input",
                                        error=lambda _file, _key, reason: OutputError(reason)))
    except OutputError as exc:
        return [f"{original} cannot be read ({exc}); re-running from the copy stored in run.json"]
    if now != entry["sha256"]:
        return [f"{original} changed since the recorded run (sha256 {entry['sha256'][:12]}... then, "
                f"{now[:12]}... now); re-running from the copy stored in run.json"]
    return []


def _compare_versions(record: Mapping[str, Any]) -> list[str]:
    notes = []
    then = record.get("versions") or {}
    now = versions()
    for name in ("electroloc", "numpy", "scipy", "sympy", "pandas"):
        if name in then and then[name] != now.get(name):
            notes.append(f"recorded with {name} {then[name]}, now {now.get(name)}; results may differ")
    recorded_plugins = record.get("plugins") or {}
    current = plugin_distributions()
    for group, entries in recorded_plugins.items():
        have = {e["name"]: e for e in current.get(group, [])}
        for e in entries if isinstance(entries, list) else []:
            cur = have.get(e.get("name"))
            if cur is None:
                notes.append(f"plugin {e.get('name')} ({group}) was installed then and is not now")
            elif (cur["distribution"], cur["version"]) != (e.get("distribution"), e.get("version")):
                notes.append(f"plugin {e.get('name')} was {e.get('distribution')} {e.get('version')}, "
                             f"now {cur['distribution']} {cur['version']}; results may differ")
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
    "InputFile", "LIBRARIES", "RUN_FILE", "RUN_FORMAT", "RerunPlan", "Snapshot", "plugin_distributions",
    "prepare_rerun", "read_run_record", "rerun_context", "run_record", "scenario_inputs", "scenario_seeds",
    "snapshot", "snapshots", "versions", "write_run_record",
]
