"""Reading YAML safely: bounded in size, depth and alias expansion, with unambiguous numbers.

Scenario, configuration and calibration files are YAML. PyYAML's safe
loader is the base, with these changes:

* **Bounded.** A file larger than :data:`MAX_BYTES` is refused before it is
  parsed; so is a document nested deeper than :data:`MAX_DEPTH` or whose
  aliases would expand to more than :data:`MAX_NODES` nodes (a few hundred
  bytes of aliased lists can stand for billions of items).
* **A key given twice** in one mapping is an error (plain YAML keeps the last).
* **Numbers as YAML 1.2 reads them.** YAML 1.1, PyYAML's default, reads
  ``010`` as 8 (octal), ``1:30`` as 90 (base 60) and ``1e-8`` as a string.
  Here integers are decimal (a leading zero is refused with a hint; ``0x1f``
  and ``0o7`` stay strings, which a number key refuses), ``1:30`` stays a
  string, and ``1e-8`` is a float. Integers
  longer than :data:`MAX_DIGITS` digits are refused.
* No tags beyond the safe ones; ``!!python/...`` is refused.

Every problem raises :class:`~electroloc.errors.ScenarioError` naming the
file (and, where known, the line).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from ..errors import ScenarioError
from ..files import read_bounded

__all__ = ["MAX_BYTES", "MAX_DEPTH", "MAX_DIGITS", "MAX_NODES", "load_yaml", "parse_yaml"]

MAX_BYTES = 4 * 2**20
MAX_DEPTH = 40
MAX_NODES = 200_000
MAX_DIGITS = 30

_INT = re.compile(r"^[-+]?(0|[1-9][0-9_]*)$")
_FLOAT = re.compile(r"^[-+]?(\.[0-9]+|[0-9][0-9_]*(\.[0-9_]*)?)([eE][-+]?[0-9]+)?$")
_SPECIAL = re.compile(r"^[-+]?\.(inf|Inf|INF)$|^\.(nan|NaN|NAN)$")
_AMBIGUOUS_INT = re.compile(r"^[-+]?(0[0-9_]+|0[xXoObB][0-9a-fA-F_]+)$")


class _Refused(Exception):
    def __init__(self, reason: str, line: int | None = None, key: str | None = None):
        self.reason, self.line, self.key = reason, line, key


_LOADER = None


def _loader():
    global _LOADER
    if _LOADER is not None:
        return _LOADER
    import yaml

    class StrictLoader(yaml.SafeLoader):
        pass

    # Forget YAML 1.1's implicit int/float rules (octal, base 60, '1e-8' as a
    # string) and resolve numbers with YAML 1.2-like rules of our own.
    StrictLoader.yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag not in ("tag:yaml.org,2002:int", "tag:yaml.org,2002:float")]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }
    # The YAML 1.1 spellings 0x1f, 0o17 and 0b101 resolve here too, so that
    # construct_number refuses them with a hint instead of reading a string.
    number = re.compile(r"^(?:[-+]?(?:0|[1-9][0-9_]*)|[-+]?(?:\.[0-9]+|[0-9][0-9_]*(?:\.[0-9_]*)?)(?:[eE][-+]?[0-9]+)?"
                        r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN)|[-+]?0[xXoObB][0-9a-fA-F_]+)$")
    StrictLoader.add_implicit_resolver("tag:yaml.org,2002:float", number, list("-+0123456789."))

    def construct_number(loader, node):
        text = loader.construct_scalar(node)
        if _AMBIGUOUS_INT.match(text):
            how = ("YAML 1.1 reads a leading 0 as octal): write it without the leading zero"
                   if text.lstrip("+-")[1:2].isdigit() or text.lstrip("+-")[1:2] == "_" else
                   "YAML 1.1 and 1.2 read a base prefix differently): write the number in decimal")
            raise _Refused(f"'{text[:20]}' is ambiguous ({how}", node.start_mark.line + 1)
        if _INT.match(text):
            digits = text.lstrip("+-").replace("_", "")
            if len(digits) > MAX_DIGITS:
                raise _Refused(f"a number of {len(digits)} digits is too long", node.start_mark.line + 1)
            return int(text.replace("_", ""))
        if _SPECIAL.match(text):
            return float(text.lower().replace(".", "", 1) if "nan" in text.lower() else text.lower().replace(".", ""))
        mantissa = text.split("e")[0].split("E")[0]
        if len(mantissa.replace("_", "").replace(".", "").lstrip("+-")) > MAX_DIGITS:
            raise _Refused("a number with that many digits is too long", node.start_mark.line + 1)
        return float(text.replace("_", ""))

    StrictLoader.add_constructor("tag:yaml.org,2002:float", construct_number)
    StrictLoader.add_constructor("tag:yaml.org,2002:int", construct_number)

    def construct_mapping(loader, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = loader.construct_object(key_node, deep=deep)
            try:
                if key in seen:
                    raise _Refused(f"duplicate key at line {key_node.start_mark.line + 1} (first given at line "
                                   f"{seen[key]}); YAML would silently keep the last one", None, str(key)[:40])
                seen[key] = key_node.start_mark.line + 1
            except TypeError:  # an unhashable key; the reader reports it
                pass
        return yaml.SafeLoader.construct_mapping(loader, node, deep=deep)

    StrictLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, construct_mapping)
    _LOADER = StrictLoader
    return _LOADER


def _check_size(node) -> None:
    """Refuse deep nesting and alias bombs on the composed node graph (iteratively, memoised)."""
    import yaml

    expanded: dict[int, int] = {}
    stack = [(node, 1, False)]
    while stack:
        current, depth, done = stack.pop()
        if depth > MAX_DEPTH:
            raise _Refused(f"nested more than {MAX_DEPTH} levels deep", current.start_mark.line + 1)
        if isinstance(current, yaml.ScalarNode):
            expanded[id(current)] = 1
            continue
        children = ([v for pair in current.value for v in pair] if isinstance(current, yaml.MappingNode)
                    else list(current.value))
        if not done:
            if id(current) in expanded:
                continue
            stack.append((current, depth, True))
            stack.extend((c, depth + 1, False) for c in children if id(c) not in expanded)
            continue
        total = 1 + sum(expanded.get(id(c), 1) for c in children)
        if total > MAX_NODES:
            raise _Refused(f"expands to more than {MAX_NODES} values (aliases of aliases?)",
                           current.start_mark.line + 1)
        expanded[id(current)] = total


def parse_yaml(text: str, file: str) -> Any:
    """Parse one YAML document from ``text``; ``file`` names it in errors."""
    import yaml

    if len(text) > MAX_BYTES:
        raise ScenarioError(file, None, f"the file is larger than {MAX_BYTES // 2**20} MiB; is it the right file?")
    if "\x00" in text:
        raise ScenarioError(file, None, "the file holds a NUL byte; it is not a text file")
    loader = None
    try:
        # The reader checks the characters as it is built: inside the try.
        loader = _loader()(text)
        node = loader.get_single_node()
        if node is None:
            return None
        _check_size(node)
        return loader.construct_document(node)
    except _Refused as exc:
        where = f"line {exc.line}: " if exc.line else ""
        raise ScenarioError(file, exc.key, f"{where}{exc.reason}") from None
    except RecursionError:
        raise ScenarioError(file, None, f"nested too deeply (more than {MAX_DEPTH} levels)") from None
    except yaml.reader.ReaderError as exc:
        # Its message quotes the character; say which, by code point only.
        raise ScenarioError(file, None, f"holds the control character U+{int(exc.character):04X} at character "
                                        f"{int(exc.position) + 1}; it is not a YAML text file") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ScenarioError(file, None, f"YAML syntax error{where}: {str(problem)[:200]}") from None
    except (ValueError, OverflowError) as exc:
        raise ScenarioError(file, None, f"cannot read a value: {str(exc)[:200]}") from None
    finally:
        if loader is not None:
            loader.dispose()


def load_yaml(path: str | Path, what: str = "file") -> Any:
    """Read and parse a YAML file with the limits above (a regular file of at most :data:`MAX_BYTES`).

    Raises
    ------
    ScenarioError
        Not found, not a regular file (a FIFO would block), larger than :data:`MAX_BYTES`, not UTF-8, or
        refused by :func:`parse_yaml`.
    """

    file = str(path)
    raw = read_bounded(path, MAX_BYTES, what)
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError(file, None, "is not UTF-8 text") from None
    return parse_yaml(text, file)


def ambiguous_integer(text: str) -> bool:
    """True for integer spellings YAML 1.1 and 1.2 read differently (``010``, ``0x1f``, ``0o7``)."""
    return bool(_AMBIGUOUS_INT.match(text))
