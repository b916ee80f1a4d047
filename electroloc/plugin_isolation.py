"""What keeps a plugin's import from ending, hanging or printing into a command: probes, guards and their cache.

A third-party plugin's module is imported first in a *probe*: a child
``python -I`` process (no working folder, no ``PYTHON*`` variables on its
path; the host's other ``sys.path`` entries are handed to it), whose own
standard output and error go to ``/dev/null``, and which answers in JSON
lines on a private copy of its original standard output. Each stage of a
probe (the import, the description) has :func:`timeout` seconds; a probe
that ends the process or runs out of time is reported as such and the
remaining plugins are probed in a fresh child.

A probe's answer is cached (:func:`cached`, :func:`store`) in
``<cache>/plugins.json`` keyed by the entry point, its distribution and
version, the module file's size and modification time, Python and
electroloc: data only, never code, and validated field by field on every
read, like any file electroloc did not just write; a file others could
have written (not the user's own, or group- or world-writable) is ignored.

In the host, :func:`quiet` swallows what an import writes to the standard
output or error (file descriptors 1 and 2 included) and
:class:`Snapshot` notices (and undoes) an import that replaced a function
of numpy, math or builtins.
"""

from __future__ import annotations

import contextlib
import hashlib
import hmac
import io
import json
import os
import selectors
import stat
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

from .errors import PluginError

__all__ = ["ENV_TIMEOUT", "Snapshot", "cached", "child_path", "one_line", "probe", "quiet", "store", "timeout",
           "valid_result"]

ENV_TIMEOUT = "ELECTROLOC_PLUGIN_TIMEOUT"
DEFAULT_TIMEOUT = 20.0  # s per stage of a probe
#: A child that has not started its first plugin by then is broken itself (its own imports), not a plugin.
STARTUP_TIMEOUT = 120.0  # s
CACHE_FORMAT = 2  # 2: every entry carries an HMAC under the user's cache key
CACHE_FILE = "plugins.json"
MAX_CACHE_BYTES = 1 << 20
MAX_CACHE_ENTRIES = 256
MAX_ANSWER_BYTES = 1 << 20
MAX_TEXT = 500
MAX_ITEMS = 64

#: Modules whose public functions an import must leave as they were (those loaded when the import starts).
WATCHED = ("builtins", "math", "cmath", "operator", "numpy", "numpy.linalg", "numpy.random", "numpy.fft",
           "scipy.linalg", "scipy.special", "scipy.optimize", "scipy.integrate", "sympy")


def timeout() -> float:
    """Seconds each stage of a probe may take: ``$ELECTROLOC_PLUGIN_TIMEOUT``, else 20.

    Raises
    ------
    PluginError
        The variable is set but is not a number of seconds in ``(0, 3600]``.
    """
    raw = os.environ.get(ENV_TIMEOUT, "").strip()
    if not raw:
        return DEFAULT_TIMEOUT
    try:
        value = float(raw)
    except ValueError:
        value = float("nan")
    if not 0 < value <= 3600:
        from .errors import shown

        raise PluginError(f"{ENV_TIMEOUT} must be a number of seconds in (0, 3600], got {shown(raw)}")
    return value


# --------------------------------------------------------------- host guards
class Snapshot:
    """The public callables of the :data:`WATCHED` modules loaded now, to compare after an import."""

    def __init__(self) -> None:
        import math  # noqa: F401 - watched from the start, whatever the plugin imports

        import numpy  # noqa: F401

        self.modules = {name: sys.modules[name] for name in WATCHED if name in sys.modules}
        self.objects = {(name, key): value for name, module in self.modules.items()
                        for key, value in list(vars(module).items()) if not key.startswith("_") and callable(value)}

    def changed(self, restore: bool = False) -> list[str]:
        """The ``module.name`` of every watched object that is no longer the same object (restored if asked)."""
        missing = object()
        found = []
        for name, module in self.modules.items():
            if sys.modules.get(name) is not module:
                found.append(name)
                if restore:
                    sys.modules[name] = module
        for (name, key), value in self.objects.items():
            module = self.modules[name]
            if vars(module).get(key, missing) is not value:
                found.append(f"{name}.{key}")
                if restore:
                    setattr(module, key, value)
        return found


@contextlib.contextmanager
def quiet() -> Iterator[io.StringIO]:
    """Run a block with its standard output and error, Python's and file descriptors 1 and 2, captured.

    Yields the buffer; after the block it holds everything written (the
    descriptors' share included, at most 4 kB of it).
    """
    buffer = io.StringIO()
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    saved: list[tuple[int, int]] = []
    with tempfile.TemporaryFile() as sink:
        for fd in (1, 2):
            try:
                copy = os.dup(fd)
            except OSError:
                continue  # no such descriptor: nothing to protect
            saved.append((fd, copy))
            os.dup2(sink.fileno(), fd)
        try:
            with contextlib.redirect_stdout(buffer), contextlib.redirect_stderr(buffer):
                yield buffer
        finally:
            for fd, copy in saved:
                os.dup2(copy, fd)
                os.close(copy)
            sink.seek(0)
            buffer.write(sink.read(4096).decode("utf-8", "replace"))


# ----------------------------------------------------------------- the probe
def child_path() -> list[str]:
    """The host's ``sys.path`` without the working folder (``''`` or the folder itself).

    The folder electroloc itself was imported from stays, so that the child
    runs the same electroloc.
    """
    cwd = os.path.realpath(os.getcwd())
    own = os.path.realpath(str(Path(__file__).resolve().parent.parent))
    out = []
    for entry in sys.path:
        if not isinstance(entry, str) or not entry:
            continue
        real = os.path.realpath(entry)
        if real == cwd and real != own:
            continue
        out.append(entry)
    return out


#: The child: the host's path, then electroloc's probe loop (see electroloc.plugins).
_CHILD = ("import sys, json\n"
          "sys.path[:] = json.loads(sys.argv[1])\n"
          "from electroloc.plugins import probe_child\n"
          "probe_child()\n")


def one_line(value: str, limit: int = MAX_TEXT) -> str:
    """``value`` as one bounded line of printable characters (control characters, escapes included, removed)."""
    clean = "".join(c if c.isprintable() else " " for c in str(value)[: limit * 2])
    clean = " ".join(clean.split())
    return clean[:limit]


def _text(value: Any, limit: int = MAX_TEXT) -> str | None:
    """:func:`one_line` of a string, or ``None`` if ``value`` is not a string."""
    return one_line(value, limit) if isinstance(value, str) else None


def valid_result(obj: Any) -> dict[str, Any] | None:
    """A probe's answer checked field by field (it comes from plugin code or a file), or ``None``.

    Fields: ``loaded`` (bool), ``error`` (one line or ``None``), ``kind``,
    ``description``, ``parameters`` (one line each, or ``None``),
    ``channels`` (a list of at most 64 short strings, or ``None``).
    """
    if not isinstance(obj, dict) or not isinstance(obj.get("loaded"), bool):
        return None
    out: dict[str, Any] = {"loaded": obj["loaded"]}
    for key in ("error", "kind", "description", "parameters"):
        value = obj.get(key)
        if value is not None and not isinstance(value, str):
            return None
        out[key] = None if value is None else _text(value)
    channels = obj.get("channels")
    if channels is not None:
        if not isinstance(channels, list) or len(channels) > MAX_ITEMS or not all(
                isinstance(c, str) and 0 < len(c) <= 64 and c.isidentifier() for c in channels):
            return None
    out["channels"] = None if channels is None else list(channels)
    if not out["loaded"] and not out["error"]:
        return None
    return out


def probe(tasks: Sequence[Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Probe plugins in child processes; one answer (see :func:`valid_result`) per task, in order.

    Each task is ``{"group", "name", "value", "distribution", "check"}``.
    A child that ends, or whose stage runs past :func:`timeout`, costs only
    the plugin it was on: its answer says so, and the tasks after it run in
    a new child.
    """
    limit = timeout()
    results: list[dict[str, Any] | None] = [None] * len(tasks)
    pending = list(range(len(tasks)))
    while pending:
        done_before = len(pending)
        _probe_round(tasks, pending, results, limit)
        pending = [i for i in pending if results[i] is None]
        if len(pending) == done_before:  # the child failed before its first plugin: not any plugin's doing
            for i in pending:
                results[i] = _failure("the probe process could not start (try: python -I -c 'import electroloc')")
            pending = []
    return [r if r is not None else _failure("its probe gave no answer") for r in results]


def _failure(reason: str) -> dict[str, Any]:
    return {"loaded": False, "error": reason, "kind": None, "description": None, "parameters": None,
            "channels": None}


def _probe_round(tasks, pending: list[int], results: list, limit: float) -> None:
    """One child over ``pending`` (in order), filling ``results``; returns when it ends or is stopped."""
    env = dict(os.environ)
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    request = json.dumps({"tasks": [dict(tasks[i]) for i in pending]}) + "\n"
    try:
        proc = subprocess.Popen([sys.executable, "-I", "-c", _CHILD, json.dumps(child_path())],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, env=env,
                                start_new_session=True)
    except OSError:
        return  # no answer: probe() reports that the probe process could not start
    current: int | None = None  # index into pending of the plugin being probed
    stage = "at start-up"
    deadline = time.monotonic() + STARTUP_TIMEOUT
    received = 0
    buffer = b""
    selector = selectors.DefaultSelector()
    try:
        assert proc.stdin is not None and proc.stdout is not None
        try:
            proc.stdin.write(request.encode("utf-8"))
            proc.stdin.close()
        except OSError:
            pass  # the child ended already; its status tells below
        os.set_blocking(proc.stdout.fileno(), False)
        selector.register(proc.stdout, selectors.EVENT_READ)
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                if current is not None:
                    results[pending[current]] = _failure(f"it took more than {limit:g} s {stage} (the limit is "
                                                         f"{ENV_TIMEOUT})")
                return
            if not selector.select(timeout=min(left, 1.0)):
                continue
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                break
            received += len(chunk)
            if received > MAX_ANSWER_BYTES:
                if current is not None:
                    results[pending[current]] = _failure("its probe answered more than 1 MB")
                return
            buffer += chunk
            while b"\n" in buffer:
                line, buffer = buffer.split(b"\n", 1)
                try:
                    message = json.loads(line)
                    index = int(message["i"])
                    if not 0 <= index < len(pending):
                        raise ValueError
                except (ValueError, KeyError, TypeError):
                    if current is not None:
                        results[pending[current]] = _failure("its probe answered garbage")
                    return
                if "stage" in message:
                    current = index
                    stage = "at import" if message["stage"] == "import" else "while being described"
                    deadline = time.monotonic() + limit
                else:
                    answer = valid_result(message.get("result"))
                    results[pending[index]] = answer if answer is not None else _failure(
                        "its probe answered garbage")
                    current = None
                    stage = "between plugins"
                    deadline = time.monotonic() + limit
        status = proc.wait(timeout=limit)
        if current is not None:
            how = f"exit status {status}" if status >= 0 else f"signal {-status}"
            results[pending[current]] = _failure(f"it ended the process ({how}) {stage}")
    finally:
        selector.close()
        if proc.poll() is None:
            with contextlib.suppress(OSError):
                os.killpg(proc.pid, 9)
            proc.wait()
        if proc.stdout is not None:
            proc.stdout.close()


# ----------------------------------------------------------------- the cache
def _origin(value: str) -> str | None:
    """The file of the module ``value`` names (``module:attr``), found without importing anything."""
    import importlib.machinery
    import importlib.util

    module = value.split(":", 1)[0].strip()
    parts = module.split(".")
    try:
        spec = importlib.util.find_spec(parts[0])  # a top-level name: no import
        for i in range(1, len(parts)):
            if spec is None or not spec.submodule_search_locations:
                return None
            spec = importlib.machinery.PathFinder.find_spec(".".join(parts[: i + 1]),
                                                            list(spec.submodule_search_locations))
    except (ImportError, ValueError, AttributeError):
        return None
    return None if spec is None or not spec.origin else str(spec.origin)


def cache_key(task: Mapping[str, Any], version: str) -> str:
    """The key of a probe's answer: the entry point, its distribution's version, its module file, Python."""
    from ._version import __version__

    origin = _origin(str(task["value"]))
    try:
        st = os.stat(origin) if origin else None
    except OSError:
        st = None
    key = {"format": CACHE_FORMAT, **{k: task[k] for k in ("group", "name", "value", "distribution", "check")},
           "version": version, "origin": origin, "size": st.st_size if st else None,
           "mtime_ns": st.st_mtime_ns if st else None, "python": sys.version, "executable": sys.executable,
           "electroloc": __version__}
    return hashlib.sha256(json.dumps(key, sort_keys=True).encode("utf-8")).hexdigest()


def _cache_file() -> Path:
    from .sensor.cache import cache_dir

    return cache_dir() / CACHE_FILE


def _secret() -> bytes | None:
    """The user's cache key, or ``None`` when it cannot be had (the probe cache is then not used)."""
    from .errors import CacheError
    from .sensor.cache import cache_secret

    try:
        return cache_secret()
    except CacheError:
        return None  # the table cache reports the key's problem where it is needed; listing plugins goes on


def _entry_mac(secret: bytes, key: str, answer: Mapping[str, Any]) -> str:
    from .sensor.cache import mac

    return mac(secret, "plugin probe", {"entry": key}, [json.dumps(answer, sort_keys=True).encode("utf-8")])


def _read_entries() -> dict[str, dict[str, Any]]:
    """The cache's entries that pass validation and carry this user's MAC (anything else is not there)."""
    secret = _secret()
    if secret is None:
        return {}
    try:
        fd = os.open(_cache_file(), os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_NOFOLLOW", 0))
    except OSError:
        return {}
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode) or st.st_size > MAX_CACHE_BYTES:
            return {}
        if st.st_mode & 0o022 or (hasattr(os, "getuid") and st.st_uid != os.getuid()):
            return {}  # others could have written it: its answers could send a hanging plugin past the probe
        data = os.read(fd, MAX_CACHE_BYTES + 1)
    except OSError:
        return {}
    finally:
        os.close(fd)
    try:
        doc = json.loads(data)
    except (ValueError, RecursionError):
        return {}
    if not isinstance(doc, dict) or doc.get("format") != CACHE_FORMAT or not isinstance(doc.get("entries"), dict):
        return {}
    out = {}
    for key, entry in doc["entries"].items():
        if not isinstance(entry, dict) or set(entry) != {"answer", "mac"} or not isinstance(entry["mac"], str):
            continue
        answer = valid_result(entry["answer"])
        if (isinstance(key, str) and len(key) == 64 and all(c in "0123456789abcdef" for c in key) and answer
                and hmac.compare_digest(entry["mac"], _entry_mac(secret, key, entry["answer"]))):
            out[key] = answer
    return out


def cached(key: str) -> dict[str, Any] | None:
    """The stored answer for ``key``, or ``None``."""
    return _read_entries().get(key)


def store(answers: Mapping[str, dict[str, Any]]) -> None:
    """Add answers to the cache (newest last, at most 256 kept); a cache that cannot be written is skipped."""
    secret = _secret()
    if secret is None:
        return
    entries = _read_entries()
    for key, answer in answers.items():
        entries.pop(key, None)
        entries[key] = answer
    kept = {key: {"answer": answer, "mac": _entry_mac(secret, key, answer)}
            for key, answer in list(entries.items())[-MAX_CACHE_ENTRIES:]}
    path = _cache_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd, tmp = tempfile.mkstemp(prefix=".plugins-", suffix=".json", dir=path.parent)
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            json.dump({"format": CACHE_FORMAT, "entries": kept}, f)  # mkstemp: mode 0600
        os.replace(tmp, path)
    except OSError:
        with contextlib.suppress(OSError, UnboundLocalError):
            os.unlink(tmp)
