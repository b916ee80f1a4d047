"""Study files: a list of electroloc commands and where each writes, run as one reproduction.

A study file (docs/reproduce.md) lists *entries*, each one electroloc
command (``simulate``, ``observe``, ``observability``, ``validate``,
``calibrate`` or ``estimate``) with its inputs, its options and the
subfolder of the study's ``--out`` it writes. ``electroloc reproduce``
checks the whole file first (this module), then runs every entry through
the command itself, so that each subfolder is what the command typed by
hand writes.

This module reads and checks the file's structure and turns every entry
into the command's arguments; the command-line edge checks the options'
values with the commands' own declarations and loads every input before
any work.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path, PurePosixPath
from typing import Any

from .errors import ScenarioError, shown
from .scenario import load_yaml
from .scenario.schema import Key, Reader, named_document, string

__all__ = ["COMMANDS", "DEFAULT_STUDY", "Entry", "OptionShape", "Study", "load_study", "parse_study"]

#: The study ``electroloc reproduce`` runs when none is named: the paper's reproduction, from a clone.
DEFAULT_STUDY = "scenarios/reproduction.yaml"

TOP_KEYS = ("name", "description", "entries")
ENTRY_KEYS = ("command", "out", "scenarios", "log", "config", "options")
#: Per command: whether it takes scenario files (``required``, ``optional``, or not at all) and a log + config.
COMMANDS: Mapping[str, tuple[str, bool]] = {
    "simulate": ("required", False),
    "observe": ("required", False),
    "observability": ("required", False),
    "validate": ("optional", False),
    "calibrate": ("none", True),
    "estimate": ("none", True),
}
#: Options the study sets for every entry, never an entry itself.
RESERVED_OPTIONS = ("out", "force", "config", "scenarios", "log")
_PART = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
MAX_ENTRIES = 100


@dataclass(frozen=True)
class OptionShape:
    """What the study may give one option of a command: its command-line flag, and its shape.

    Attributes
    ----------
    flag : str
        ``--runs``.
    is_flag : bool
        A switch (``true`` adds it, ``false`` leaves it out).
    multiple : bool
        Repeatable: the study gives a list (or one value).
    """

    flag: str
    is_flag: bool = False
    multiple: bool = False


@dataclass(frozen=True)
class Entry:
    """One entry of a study: the command, its arguments and its output subfolder.

    Attributes
    ----------
    index : int
        Its position in the file (``entries[index]`` in messages).
    command : str
    out : str
        The subfolder of the study's ``--out``, a relative POSIX path.
    scenarios : tuple of str
        Scenario files, joined to the study file's folder.
    log, config : str or None
        The log and the observer configuration (``calibrate``, ``estimate``), joined likewise.
    options : tuple of str
        The command-line options, e.g. ``("--runs", "200")``.
    """

    index: int
    command: str
    out: str
    scenarios: tuple[str, ...] = ()
    log: str | None = None
    config: str | None = None
    options: tuple[str, ...] = ()

    @property
    def where(self) -> str:
        return f"entries[{self.index}]"

    def arguments(self, out: str | Path, force: bool) -> list[str]:
        """The command's arguments, as one would type them after ``electroloc <command>``."""
        args = [self.log] if self.log is not None else list(self.scenarios)
        if self.config is not None:
            args += ["--config", self.config]
        args += list(self.options)
        args += ["--out", str(Path(out) / self.out)]
        return [*args, "--force"] if force else args

    def files(self) -> list[str]:
        """Every input file the entry names."""
        return [*self.scenarios, *(f for f in (self.log, self.config) if f is not None)]


@dataclass(frozen=True)
class Study:
    """A validated study file.

    Attributes
    ----------
    path : str
    name, description : str
    entries : tuple of Entry
    """

    path: str
    name: str
    description: str
    entries: tuple[Entry, ...]


def load_study(path: str | Path, options: Mapping[str, Mapping[str, OptionShape]]) -> Study:
    """Read and check a study file; ``options`` gives each command's options (see :func:`parse_study`).

    Raises
    ------
    ScenarioError
        One line naming the file and the key, for any problem.
    """
    data = load_yaml(path, "study file")
    return parse_study(data, str(path), options)


def parse_study(data: Any, file: str, options: Mapping[str, Mapping[str, OptionShape]]) -> Study:
    """Check a parsed study file; ``file`` names it in errors and anchors its relative paths.

    Parameters
    ----------
    data : object
        The parsed YAML.
    file : str
    options : mapping
        Per command, its options by the name a study gives them (the
        command-line spelling without ``--``: ``runs``, ``figure-format``).

    Returns
    -------
    Study
    """
    top, name, description = named_document(file, data, TOP_KEYS)
    raw = top.raw("entries")
    if not isinstance(raw, list) or not raw:
        raise top.error("entries", f"must be a non-empty list of commands to run, got {shown(raw)}")
    if len(raw) > MAX_ENTRIES:
        raise top.error("entries", f"lists {len(raw)} commands; at most {MAX_ENTRIES}")
    folder = Path(file).parent
    entries = tuple(_entry(file, folder, i, item, options) for i, item in enumerate(raw))
    _check_outs(file, entries)
    return Study(file, name, description, entries)


def _entry(file: str, folder: Path, i: int, item: Any, options: Mapping[str, Mapping[str, OptionShape]]) -> Entry:
    where = f"entries[{i}]"
    r = Reader(file, item, where)
    r.check_keys(ENTRY_KEYS)
    command = string(file, r.key("command"), r.raw("command"), Key("command", "choice", choices=tuple(COMMANDS)))
    out = _out(file, r.key("out"), r.raw("out"))
    takes_scenarios, takes_log = COMMANDS[command]
    scenarios: tuple[str, ...] = ()
    if r.has("scenarios"):
        if takes_scenarios == "none":
            raise r.error("scenarios", f"'{command}' reads a log and a configuration, not scenarios; give 'log' "
                                       "and 'config'")
        listed = r.raw("scenarios")
        listed = [listed] if isinstance(listed, str) else listed
        if not isinstance(listed, list) or not listed:
            raise r.error("scenarios", f"must be a non-empty list of scenario files, got {shown(listed)}")
        scenarios = tuple(_file(file, folder, f"{where}.scenarios[{j}]", v) for j, v in enumerate(listed))
    elif takes_scenarios == "required":
        raise r.error(None, f"'{command}' needs 'scenarios' (a list of scenario files)")
    log = config = None
    for key in ("log", "config"):
        if r.has(key) and not takes_log:
            raise r.error(key, f"'{command}' reads scenarios, not a log and a configuration")
        if takes_log and not r.has(key):
            raise r.error(None, f"'{command}' needs '{key}'")
    if takes_log:
        log = _file(file, folder, r.key("log"), r.raw("log"))
        config = _file(file, folder, r.key("config"), r.raw("config"))
    args: list[str] = []
    if r.has("options"):
        o = r.sub("options")
        known = dict(options.get(command, {}))
        o.check_keys(known)
        for name, value in o.data.items():
            args += _option(file, o.key(name), known[name], value)
    return Entry(i, command, out, scenarios, log, config, tuple(args))


def _out(file: str, where: str, raw: Any) -> str:
    """An entry's output subfolder: a relative path of plain names, inside the study's --out."""
    text = string(file, where, raw, Key("out", "string"))
    parts = PurePosixPath(text).parts
    if not parts or PurePosixPath(text).is_absolute() or "\\" in text or not all(_PART.fullmatch(p) for p in parts) \
            or any(p in (".", "..") for p in parts):
        raise ScenarioError(file, where, f"must be a relative folder of plain names inside the study's --out "
                                         f"(letters, digits, '-', '_', '.', separated by '/'), got {shown(text)}")
    return "/".join(parts)


def _file(file: str, folder: Path, where: str, raw: Any) -> str:
    """An input file named by the study, joined to the study file's folder; it must exist."""
    text = string(file, where, raw, Key("file", "file"))
    if not text:
        raise ScenarioError(file, where, "is empty; name a file")
    # Lexically normalised, so that the command (and its run.json) names examples/x.csv, not
    # scenarios/../examples/x.csv; the check below and the command read that same path.
    joined = os.path.normpath(folder / text)
    if not os.path.isfile(joined):
        raise ScenarioError(file, where, f"{shown(text)} is not a file (paths are relative to the study file's "
                                         f"folder, {folder})")
    return joined


def _option(file: str, where: str, shape: OptionShape, value: Any) -> list[str]:
    def plain(v: Any) -> str:
        if isinstance(v, bool) or not isinstance(v, (str, int, float)):
            raise ScenarioError(file, where, f"must be a number or a text, got {shown(v)}")
        return str(v)

    if shape.is_flag:
        if not isinstance(value, bool):
            raise ScenarioError(file, where, f"is a switch: true or false, got {shown(value)}")
        return [shape.flag] if value else []
    if shape.multiple:
        values = value if isinstance(value, list) else [value]
        return [a for v in values for a in (shape.flag, plain(v))]
    return [shape.flag, plain(value)]


def _check_outs(file: str, entries: Sequence[Entry]) -> None:
    """No two entries write the same folder, and none writes inside another's."""
    for e in entries:
        for other in entries[:e.index]:
            a, b = PurePosixPath(e.out), PurePosixPath(other.out)
            if a == b or a.is_relative_to(b) or b.is_relative_to(a):
                what = "the same folder as" if a == b else "inside the folder of" if a.is_relative_to(b) \
                    else "around the folder of"
                raise ScenarioError(file, f"{e.where}.out", f"'{e.out}' is {what} {other.where} ('{other.out}'); "
                                                            "give every entry a folder of its own")
