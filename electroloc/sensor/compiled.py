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

Trust
-----
A cache file never decides what runs. An entry is used only if its
stored key equals the expected one and its HMAC-SHA256, under this user's
cache key kept outside the cache (:func:`electroloc.sensor.cache.cache_secret`),
verifies: an entry electroloc did not write itself with that key (edited
and re-hashed, copied from another user) is rebuilt, never compiled. And
even an authenticated entry's source is only compiled if it parses to the
shape lambdify writes and nothing else (:func:`check_source`): one plain
function of assignments and a return, over names, numbers, arithmetic,
comparisons and calls of pure numeric functions (numpy's ufuncs and a few
of its array functions, ``math``'s functions, a few builtins such as
``abs``); no attribute, subscript, import, string, lambda or other
statement. The global names it needs must resolve to such functions or
to numbers. Anything else (stale, truncated, corrupt, edited, not
authenticated) is rebuilt with a :class:`~electroloc.sensor.cache.CacheWarning`;
a cache folder others can write is refused
(:class:`~electroloc.errors.CacheTrustError`). Files are written to a
temporary name and renamed into place. An unwritable cache folder (or a
cache key that cannot be made) is not an error here (the code is then
compiled in memory): a warning says so, once per process.
"""

from __future__ import annotations

import ast
import builtins
import functools
import hashlib
import hmac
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

from ..errors import CacheError, CacheTrustError, shown
from .cache import ENV_VAR, CacheWarning, cache_dir, cache_secret, key_hash, mac, trusted_folder

__all__ = [
    "COMPILED_FORMAT", "check_source", "compiled_path", "function_record", "library_versions", "load_entry",
    "load_function", "source_fingerprint", "store_entry",
]

#: Bump when the entry layout or what lambdify is asked for changes: old entries are then rebuilt.
COMPILED_FORMAT = 1

#: The modules a compiled function may take its global names from.
NAMESPACE_MODULES = ("numpy", "math", "builtins")

#: numpy functions other than ufuncs a compiled function may call (what NumPyPrinter writes for
#: Piecewise, Min, Max and matrices); every numpy ufunc is allowed too.
NUMPY_FUNCTIONS = frozenset({"select", "where", "amin", "amax", "array", "asarray"})
#: builtins a compiled function may call (the math printer writes abs, min and max).
BUILTIN_FUNCTIONS = frozenset({"abs", "min", "max", "pow", "round", "float", "int", "complex", "bool"})

#: Syntax a compiled function's expressions may contain (see :func:`check_source`), each with the
#: fields holding its sub-expressions (operators and contexts are plain markers): names, numbers,
#: arithmetic, comparisons, conditional expressions, lists, tuples and calls.
SYNTAX: dict[type, tuple[str, ...]] = {
    ast.Name: (), ast.Constant: (), ast.BinOp: ("left", "right"), ast.UnaryOp: ("operand",),
    ast.BoolOp: ("values",), ast.Compare: ("left", "comparators"), ast.IfExp: ("test", "body", "orelse"),
    ast.Call: ("func", "args", "keywords"), ast.keyword: ("value",), ast.List: ("elts",), ast.Tuple: ("elts",),
}
#: Types a constant may have.
CONSTANTS = frozenset({int, float, complex, bool, type(None)})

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

#: An entry file larger than this is not read (the shipped models' entries are about 5 kB).
MAX_ENTRY_BYTES = 16 * 2**20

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
    record = {
        "source": "".join(lines),
        "name": fn.__name__,
        "args": list(code.co_varnames[:code.co_argcount]),
        "globals": names,
    }
    try:
        check_source(record)
    except ValueError:
        return None  # not the plain arithmetic the cache holds: compiled in memory each time
    return record


@functools.lru_cache(maxsize=512)
def _safe_global(module_name: str, attr: str) -> Any:
    """The object ``module.attr`` if a compiled function may use it (a pure numeric function or a number)."""
    if module_name not in NAMESPACE_MODULES:
        raise ValueError(f"a global name from module {module_name!r}")
    if not isinstance(attr, str) or not attr.isidentifier() or attr.startswith("_"):
        raise ValueError(f"global {module_name}.{shown(attr)} is not allowed")
    module = importlib.import_module(module_name)
    value = getattr(module, attr, None)
    if type(value) in (int, float, complex, bool):
        return value
    if module_name == "numpy":
        import numpy

        ok = isinstance(value, numpy.ufunc) or (attr in NUMPY_FUNCTIONS and callable(value))
    elif module_name == "math":
        ok = isinstance(value, types.BuiltinFunctionType)
    else:
        ok = attr in BUILTIN_FUNCTIONS and callable(value)
    if not ok:
        raise ValueError(f"global {module_name}.{attr} is not a numeric function or a number")
    return value


def check_source(record: Mapping[str, Any]) -> ast.Module:
    """Parse a record's source and check that it is plain arithmetic, as lambdify writes; return the tree.

    Allowed: one function ``def name(args):`` (plain positional arguments,
    no defaults, decorators or annotations) whose body is assignments to
    names and a final return, over names, numbers, arithmetic, comparisons,
    conditional expressions, lists, tuples and calls of a global name. Every
    global name must be one of the record's ``globals``, each a numpy ufunc,
    one of :data:`NUMPY_FUNCTIONS`, a ``math`` function, one of
    :data:`BUILTIN_FUNCTIONS` or a number. No name may start with ``_``
    except the function's own.

    Raises
    ------
    ValueError
        Anything else (the message names the first offence).
    """
    source, name, args = record["source"], record["name"], record["args"]
    globals_ = record["globals"]
    if not isinstance(source, str) or not isinstance(name, str) or not isinstance(globals_, Mapping) \
            or not isinstance(args, list) or not all(isinstance(a, str) for a in args):
        raise ValueError("the record's fields have the wrong types")
    tree = ast.parse(source, mode="exec")
    if len(tree.body) != 1 or not isinstance(tree.body[0], ast.FunctionDef):
        raise ValueError("the source is not one function definition")
    fn = tree.body[0]
    a = fn.args
    if fn.name != name or fn.decorator_list or fn.returns is not None or getattr(fn, "type_params", None) \
            or a.posonlyargs or a.vararg or a.kwonlyargs \
            or a.kwarg or a.defaults or a.kw_defaults or [x.arg for x in a.args] != list(args) \
            or any(x.annotation is not None for x in a.args):
        raise ValueError(f"the source does not define a plain function {name}({', '.join(args)})")
    body = fn.body
    if not body or not isinstance(body[-1], ast.Return) or body[-1].value is None \
            or not all(isinstance(st, ast.Assign) for st in body[:-1]):
        raise ValueError("the function's body is not assignments then a return")
    local = set(args)
    stack: list[Any] = []
    for st in body:
        if isinstance(st, ast.Assign):
            if len(st.targets) != 1 or type(st.targets[0]) is not ast.Name:
                raise ValueError(f"line {st.lineno}: an assignment to something other than one name")
            stack.append(st.targets[0])
            local.add(st.targets[0].id)
        stack.append(st.value)  # type: ignore[attr-defined]  # an Assign or the Return (checked above)
    checked: set[str] = set()
    while stack:  # a walk of the expressions only: this runs for every function of every entry loaded
        node = stack.pop()
        kind = type(node)
        fields = SYNTAX.get(kind)
        if fields is None:
            raise ValueError(f"line {getattr(node, 'lineno', '?')}: {kind.__name__} is not allowed")
        if kind is ast.Name:
            ident = node.id
            if ident.startswith("_"):
                raise ValueError(f"line {node.lineno}: the name {ident!r} is not allowed")
            if ident not in local and ident not in checked:
                where = globals_.get(ident)
                if where is None:
                    raise ValueError(f"line {node.lineno}: the name {ident!r} is not bound")
                if not isinstance(where, (list, tuple)) or len(where) != 2 \
                        or not all(isinstance(w, str) for w in where):
                    raise ValueError(f"global {ident!r}: not a [module, attribute] pair")
                _safe_global(*where)
                checked.add(ident)
        elif kind is ast.Constant:
            if type(node.value) not in CONSTANTS:
                raise ValueError(f"line {node.lineno}: a {type(node.value).__name__} constant is not allowed")
        elif kind is ast.Call:
            if type(node.func) is not ast.Name or node.func.id in local:
                raise ValueError(f"line {node.lineno}: a call of something other than a global name")
        elif kind is ast.keyword and node.arg is None:
            raise ValueError(f"line {node.value.lineno}: ** arguments are not allowed")
        for field in fields:
            value = getattr(node, field)
            if type(value) is list:
                stack.extend(value)
            else:
                stack.append(value)
    return tree


def load_function(record: Mapping[str, Any], label: str) -> Callable:
    """Re-create a function from :func:`function_record`'s record (after :func:`check_source` accepts it).

    Raises
    ------
    ValueError
        The record is malformed, is not the plain arithmetic
        :func:`check_source` allows, names a global outside the numeric
        functions and numbers of :data:`NAMESPACE_MODULES`, or does not
        define a function of the recorded arguments.
    """
    tree = check_source(record)
    source, name, args = record["source"], record["name"], list(record["args"])
    namespace: dict[str, Any] = {"__builtins__": {}}
    for global_name, (module_name, attr) in dict(record["globals"]).items():
        if not isinstance(global_name, str) or not global_name.isidentifier() or global_name.startswith("_"):
            raise ValueError(f"global name {shown(global_name)} is not allowed")
        namespace[global_name] = _safe_global(module_name, attr)
    filename = f"<electroloc-compiled {label}>"
    exec(compile(tree, filename, "exec"), namespace)  # noqa: S102 - checked arithmetic of an authenticated entry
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


def _mac(secret: bytes, key: Mapping[str, Any], payload: Mapping[str, Any]) -> str:
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"))
    return mac(secret, "compiled", key, [text.encode("utf-8")])


def _warn_unwritable(exc: OSError | CacheError, folder: Path) -> None:
    """Say once per process that the cache cannot be used (its folder cannot be written, or no key can be made)."""
    global _WARNED_UNWRITABLE
    if not _WARNED_UNWRITABLE:
        _WARNED_UNWRITABLE = True
        if isinstance(exc, OSError):
            text = (f"cache folder {folder}: cannot be written ({exc.strerror or exc}); sensor code is compiled in "
                    f"memory each run; set {ENV_VAR} to a writable folder")
        else:
            text = f"{exc}; sensor code is compiled in memory each run"
        warnings.warn(text, CacheWarning, stacklevel=4)


def load_entry(sensor: str, key: Mapping[str, Any]) -> dict[str, Any] | None:
    """The stored payload of ``key`` (its ``functions``, ``free`` and ``srepr``), or None.

    Absent: ``None`` silently. Stale, corrupt or not authenticated by this
    user's cache key: ``None`` with a :class:`CacheWarning` (the caller
    rebuilds and overwrites it).

    Raises
    ------
    CacheTrustError
        The cache folder, its ``compiled`` subfolder or the key file is not safe to trust.
    """
    trusted_folder("compiled")
    path = compiled_path(sensor, key)
    if not path.is_file():
        return None
    try:
        secret = cache_secret()
    except CacheTrustError:
        raise
    except CacheError as exc:  # no key and none can be made: nothing is trusted, nothing stored
        _warn_unwritable(exc, path.parent)
        return None
    try:
        with open(path, "rb") as fh:
            raw = fh.read(MAX_ENTRY_BYTES + 1)
        if len(raw) > MAX_ENTRY_BYTES:
            raise ValueError(f"it is larger than {MAX_ENTRY_BYTES // 2**20} MB")
        stored = json.loads(raw.decode("utf-8"))
        expected = json.loads(json.dumps(key))
        if not isinstance(stored, dict) or stored.get("key") != expected:
            raise ValueError("its key does not match")
        payload, tag = stored.get("payload"), stored.get("mac")
        if not isinstance(payload, dict) or not isinstance(tag, str) \
                or not hmac.compare_digest(tag, _mac(secret, expected, payload)):
            raise ValueError("it is not authenticated by your cache key")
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
    """Write ``payload`` under ``key`` atomically, with its MAC; return the path, or None if it cannot be written.

    An unwritable cache folder, or a cache key that cannot be made, gives
    one :class:`CacheWarning` per process (the code is then compiled in
    memory each time), never an error.

    Raises
    ------
    CacheTrustError
        The cache folder, its ``compiled`` subfolder or the key file is not safe to trust.
    """
    path = compiled_path(sensor, key)
    tmp = None
    try:
        trusted_folder("compiled", create=True)
        secret = cache_secret()
        canonical = json.loads(json.dumps(key))
        text = json.dumps({"key": key, "payload": payload, "mac": _mac(secret, canonical, payload)}, sort_keys=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
        os.replace(tmp, path)
    except CacheTrustError:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    except (OSError, CacheError) as exc:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        _warn_unwritable(exc, path.parent)
        return None
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise
    return path
