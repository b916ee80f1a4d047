"""The on-disk cache of compiled symbolic sensor code.

A :class:`~electroloc.sensor.symbolic.SymbolicSensor` turns its sympy
expressions into Python functions with ``sympy.lambdify`` (about 0.3 s to
import sympy, then 0.1 s to compile and up to 0.4 s for the far-field
limits of one model). This module keeps the *generated Python source* of
those functions in ``<cache>/compiled/<sensor>-<key hash>.json``
(``<cache>`` is :func:`electroloc.sensor.cache.cache_dir`), so that a later
process re-creates the same functions by compiling that source, without
importing sympy: the same text compiled against the same numpy and
``math`` functions, so the results are bit-identical.

The key
-------
Looking an entry up must not need sympy, so the key cannot be the
expressions themselves. It is what determines them
(:func:`source_fingerprint`): the source code of the plugin's class, of
every module its class and module reach through their global names
(``four-hemispheres`` imports ``main_current`` from ``two-spheres``: both
are hashed) and of electroloc's own symbolic-sensor modules; the plugin's
name, class, distribution, version, channels and parameters; and the
versions of electroloc, Python, sympy, mpmath and numpy. The entry also
stores the SHA-256 of the expressions' ``srepr``: whenever a process builds
the expressions anyway (the observability analysis does), it compares them
and replaces an entry the key failed to tell apart (with a warning).

A model is cached only if that key can be trusted to change with its
expressions: its class must be importable by module and qualified name
(not defined inside a function), every function reached must be free of
closures, and every module reached must have its source. Others are
compiled in memory every time, as before. A plugin opts out with
``compiled_cache = False``.

Integrity
---------
An entry is used only if its stored key equals the expected one, its
SHA-256 matches, every global name it needs resolves to the numpy,
``math`` or builtin object it names, and its source compiles to functions
of the expected arguments; anything else (stale, truncated, corrupt,
edited) is rebuilt with a :class:`~electroloc.sensor.cache.CacheWarning`,
never trusted. Files are written to a temporary name and renamed into
place. An unwritable cache folder is not an error here (the code is then
compiled in memory): a warning says so, once per process.
"""

from __future__ import annotations

import builtins
import hashlib
import importlib
import json
import linecache
import os
import sys
import tempfile
import types
import warnings
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path
from typing import Any

from ..errors import CacheError
from .cache import ENV_VAR, CacheWarning, cache_dir, key_hash

__all__ = [
    "COMPILED_FORMAT", "compiled_path", "function_record", "library_versions", "load_entry", "load_function",
    "source_fingerprint", "store_entry",
]

#: Bump when the entry layout or what lambdify is asked for changes: old entries are then rebuilt.
COMPILED_FORMAT = 1

#: The modules a compiled function may take its global names from.
NAMESPACE_MODULES = ("numpy", "math", "builtins")

#: Libraries whose version (not their source) goes into the key.
VERSIONED = ("sympy", "mpmath", "numpy")

#: Top-level packages the fingerprint does not walk into: the versioned
#: libraries, electroloc (whose relevant modules are hashed explicitly) and
#: large libraries that cannot shape a sympy expression's compiled code.
NOT_WALKED = frozenset(VERSIONED) | {"electroloc", "scipy", "pandas", "matplotlib", "yaml", "click", "pytest",
                                     "_pytest", "pluggy"}

#: electroloc's modules that shape the compiled code: the symbols and the
#: default domain (symbolic), the argument order (parameters), this module.
OWN_MODULES = ("electroloc.sensor.symbolic", "electroloc.sensor.parameters", "electroloc.sensor.compiled")

#: A walk reaching more modules than this gives up (the model is then not cached).
MAX_MODULES = 200

_VERSIONS: dict[str, str] | None = None
_WARNED_UNWRITABLE = False


def library_versions() -> dict[str, str]:
    """Installed versions of :data:`VERSIONED` (from their metadata: nothing is imported)."""
    global _VERSIONS
    if _VERSIONS is None:
        from importlib import metadata

        out = {}
        for name in VERSIONED:
            try:
                out[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                out[name] = "?"
        _VERSIONS = out
    return dict(_VERSIONS)


# ----------------------------------------------------------------- fingerprint
class Uncacheable(Exception):
    """The model's key could not be trusted to change with its expressions (the message says why)."""


def _top(module_name: str) -> str:
    return module_name.partition(".")[0]


def _walked(module_name: str) -> bool:
    top = _top(module_name)
    return top not in NOT_WALKED and top not in sys.stdlib_module_names and top != "__main__"


def _source_bytes(module: types.ModuleType) -> bytes:
    path = getattr(module, "__file__", None)
    if not path or not str(path).endswith(".py"):
        raise Uncacheable(f"module {module.__name__} has no Python source file")
    try:
        return Path(path).read_bytes()
    except OSError as exc:
        raise Uncacheable(f"module {module.__name__}: source unreadable ({exc.strerror or exc})") from None


def _functions_of(value: Any) -> list:
    """The plain functions behind a class attribute (methods, static/class methods, properties)."""
    if isinstance(value, (staticmethod, classmethod)):
        value = value.__func__
    if isinstance(value, property):
        return [f for f in (value.fget, value.fset, value.fdel) if f is not None]
    inner = getattr(value, "func", None)  # functools.cached_property, partial
    if isinstance(inner, types.FunctionType):
        return [inner]
    wrapped = getattr(value, "__wrapped__", None)  # functools.wraps, lru_cache
    if isinstance(wrapped, types.FunctionType):
        return [wrapped]
    return [value] if isinstance(value, types.FunctionType) else []


def _module_of(value: Any) -> types.ModuleType | None:
    if isinstance(value, types.ModuleType):
        return value
    try:
        name = getattr(value, "__module__", None)
    except Exception:  # noqa: BLE001 - exotic objects with a failing __getattr__
        return None
    return sys.modules.get(name) if isinstance(name, str) else None


def source_fingerprint(cls: type, extra: Iterable[Any] = ()) -> str:
    """SHA-256 of the source code that determines a symbolic model's expressions (see the module docstring).

    Parameters
    ----------
    cls : type
        The plugin's class.
    extra : iterable
        More objects (modules, classes, functions) whose modules to include
        (the plugin's ``fingerprint_sources()``).

    Raises
    ------
    Uncacheable
        The class is not importable by name, a function reached has a
        closure, a module has no source, or the walk reaches too many modules.
    """
    module = sys.modules.get(cls.__module__)
    if module is None or "<locals>" in cls.__qualname__:
        raise Uncacheable(f"class {cls.__qualname__} is not defined at the top level of a module")
    found: Any = module
    for part in cls.__qualname__.split("."):
        found = getattr(found, part, None)
    if found is not cls:
        raise Uncacheable(f"{cls.__module__}.{cls.__qualname__} is not the class itself")

    sources: dict[str, bytes] = {}
    queue: list[types.ModuleType] = []

    def visit(value: Any) -> None:
        for fn in _functions_of(value):
            if fn.__closure__:
                raise Uncacheable(f"function {fn.__qualname__} has a closure")
        mod = _module_of(value)
        if mod is not None and mod.__name__ not in sources and _walked(mod.__name__):
            sources[mod.__name__] = _source_bytes(mod)
            queue.append(mod)
            if len(sources) > MAX_MODULES:
                raise Uncacheable(f"its code reaches more than {MAX_MODULES} modules")

    for klass in cls.__mro__:
        if _walked(klass.__module__):
            visit(klass)
            for value in list(vars(klass).values()):
                visit(value)
    for obj in extra:
        visit(obj)
    while queue:
        for value in list(vars(queue.pop()).values()):
            visit(value)
    for name in OWN_MODULES:
        sources[name] = _source_bytes(importlib.import_module(name))
    h = hashlib.sha256()
    for name in sorted(sources):
        h.update(name.encode("utf-8") + b"\0" + hashlib.sha256(sources[name]).digest())
    return h.hexdigest()


# ------------------------------------------------------------------- functions
def _code_names(code: types.CodeType) -> set[str]:
    names = set(code.co_names)
    for const in code.co_consts:
        if isinstance(const, types.CodeType):
            names |= _code_names(const)
    return names


def _resolve(name: str, value: Any) -> list[str] | None:
    """``[module, attribute]`` among :data:`NAMESPACE_MODULES` holding exactly ``value``, or None."""
    def same(other: Any) -> bool:
        return other is value or (type(other) is float and type(value) is float and other.hex() == value.hex())

    if value is None:
        return None
    modules = [(m, importlib.import_module(m)) for m in NAMESPACE_MODULES]
    for module_name, module in modules:  # the usual case: the same name
        if same(getattr(module, name, None)):
            return [module_name, name]
    with warnings.catch_warnings():  # an alias (lambdify may bind acos to numpy.arccos)
        warnings.simplefilter("ignore")
        for module_name, module in modules:
            for attr in dir(module):
                try:
                    if same(getattr(module, attr)):
                        return [module_name, attr]
                except Exception:  # noqa: BLE001 - deprecated or lazy attributes
                    continue
    return None


def function_record(fn: Callable) -> dict[str, Any] | None:
    """The generated source of a lambdified function and where its global names come from.

    Returns ``None`` (do not cache) when the source is not available or a
    global name is bound to anything but a numpy, ``math`` or builtin object.
    """
    code = getattr(fn, "__code__", None)
    if code is None:
        return None
    lines = linecache.getlines(code.co_filename)
    if not lines:
        return None
    names = {}
    for name in sorted(_code_names(code)):
        if name in fn.__globals__:
            where = _resolve(name, fn.__globals__[name])
        elif hasattr(builtins, name):
            where = ["builtins", name]
        else:
            where = None
        if where is None:
            return None
        names[name] = where
    return {
        "source": "".join(lines),
        "name": fn.__name__,
        "args": list(code.co_varnames[:code.co_argcount]),
        "globals": names,
    }


def load_function(record: Mapping[str, Any], label: str) -> Callable:
    """Re-create a function from :func:`function_record`'s record.

    Raises
    ------
    ValueError
        The record is malformed, names a module outside
        :data:`NAMESPACE_MODULES` or an attribute it lacks, does not
        compile, or does not define a function of the recorded arguments.
    """
    source, name, args = record["source"], record["name"], list(record["args"])
    namespace: dict[str, Any] = {"__builtins__": builtins}
    for global_name, (module_name, attr) in dict(record["globals"]).items():
        if module_name not in NAMESPACE_MODULES:
            raise ValueError(f"global name {global_name!r} from module {module_name!r}")
        namespace[global_name] = getattr(importlib.import_module(module_name), attr)
    filename = f"<electroloc-compiled {label}>"
    exec(compile(source, filename, "exec"), namespace)  # noqa: S102 - electroloc's own generated code
    fn = namespace.get(name)
    if not isinstance(fn, types.FunctionType) or list(fn.__code__.co_varnames[:fn.__code__.co_argcount]) != args:
        raise ValueError(f"the source does not define {name}({', '.join(args)})")
    # Keep the text findable (inspect.getsource, tracebacks), as lambdify does.
    linecache.cache[filename] = (len(source), None, source.splitlines(True), filename)
    return fn


# ---------------------------------------------------------------------- entries
def compiled_path(sensor: str, key: Mapping[str, Any]) -> Path:
    """Where the compiled code of ``key`` lives."""
    return cache_dir() / "compiled" / f"{sensor}-{key_hash(key)}.json"


def _digest(payload: Mapping[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def load_entry(sensor: str, key: Mapping[str, Any]) -> dict[str, Any] | None:
    """The stored payload of ``key`` (its ``functions``, ``free`` and ``srepr``), or None.

    Absent: ``None`` silently. Stale or corrupt: ``None`` with a
    :class:`CacheWarning` (the caller rebuilds and overwrites it).
    """
    path = compiled_path(sensor, key)
    if not path.is_file():
        return None
    try:
        stored = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(stored, dict) or stored.get("key") != json.loads(json.dumps(key)):
            raise ValueError("its key does not match")
        payload = stored.get("payload")
        if not isinstance(payload, dict) or stored.get("sha256") != _digest(payload):
            raise ValueError("its checksum does not match")
    except Exception as exc:  # noqa: BLE001 - any unreadable file is rebuilt
        warn_rebuild(path, exc)
        return None
    return payload


def warn_rebuild(path: Path, exc: BaseException) -> None:
    """Warn that the entry at ``path`` is stale or corrupt and is being rebuilt."""
    reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:120]
    warnings.warn(f"compiled sensor code {path} is stale or corrupt ({reason}); rebuilding it", CacheWarning,
                  stacklevel=3)


def store_entry(sensor: str, key: Mapping[str, Any], payload: Mapping[str, Any]) -> Path | None:
    """Write ``payload`` under ``key`` atomically; return the path, or None if the cache cannot be written.

    An unwritable cache folder gives one :class:`CacheWarning` per process
    (the code is then compiled in memory each time), never an error.
    """
    global _WARNED_UNWRITABLE
    path = compiled_path(sensor, key)
    text = json.dumps({"key": key, "payload": payload, "sha256": _digest(payload)}, sort_keys=True)
    tmp = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        if not _WARNED_UNWRITABLE:
            _WARNED_UNWRITABLE = True
            error = CacheError(f"cache folder {path.parent}: cannot be written ({exc.strerror or exc}); "
                               f"sensor code is compiled in memory each run; set {ENV_VAR} to a writable folder")
            warnings.warn(str(error), CacheWarning, stacklevel=3)
        return None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path
