"""Entry-point discovery of sensor and observer plugins, and their isolated loading.

Sensor models are found through the entry-point group ``electroloc.sensors``
and observer filters through ``electroloc.observers``. The built-in models
are loaded exactly like a third party's: core code never imports a plugin by
name.

Discovery reads the installed metadata only: no plugin is imported to be
listed (:func:`discover`, cached per group; :func:`refresh` forgets it). A
plugin's module is imported only when a command uses that plugin
(:func:`load`), and then

* a third party's first goes through a *probe*: a child process with a
  clean path and a time limit (:mod:`electroloc.plugin_isolation`), so that
  one that ends the process, hangs or raises at import is reported in one
  line instead of taking the command with it; the probe's answer is cached;
* in the host, what the import writes to the standard output or error is
  captured (and reported as a :class:`PluginWarning`), and an import that
  replaced a function of numpy, math or builtins is undone and refused.

The built-in distributions (:data:`BUILTIN_DISTRIBUTIONS`) skip the probe
(it would cost every command about 0.3 s); they go through the same host
guards. A plugin that fails to load never crashes the host: using it is a
:class:`~electroloc.errors.PluginError` naming it, and ``electroloc
sensors`` lists it as BROKEN (:func:`describe_plugins`).
"""

from __future__ import annotations

import re
import sys
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

from .errors import ElectrolocError, PluginError, exception_text

if TYPE_CHECKING:  # pragma: no cover
    from importlib import metadata

SENSOR_GROUP = "electroloc.sensors"
_SAFE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
OBSERVER_GROUP = "electroloc.observers"
#: Distributions shipped with electroloc: loaded in the host with its guards, without a probe.
BUILTIN_DISTRIBUTIONS = frozenset({"electroloc", "electroloc-two-spheres", "electroloc-four-hemispheres",
                                   "electroloc-point-charge", "electroloc-exact-spheres"})
_KINDS = {SENSOR_GROUP: "sensor", OBSERVER_GROUP: "filter"}


class PluginWarning(UserWarning):
    """A plugin clashed with another, or wrote to the standard output at import; the host carries on."""


@dataclass(frozen=True)
class PluginInfo:
    """What is known of one installed plugin entry point.

    Attributes
    ----------
    name : str
        The entry-point name (what scenarios refer to).
    value : str
        The ``module:attribute`` the entry point names.
    distribution : str
        The distribution that declares it (``"?"`` if unknown).
    version : str
        That distribution's version.
    obj : object or None
        The loaded class (from :func:`load`); ``None`` in discovery's results.
    error : str or None
        Why it cannot be used, in one line.
    entry_point : importlib.metadata.EntryPoint or None
        The entry point itself.
    """

    name: str
    value: str
    distribution: str
    version: str
    obj: Any = None
    error: str | None = None
    entry_point: Any = field(default=None, repr=False, compare=False)

    @property
    def builtin(self) -> bool:
        """Shipped with electroloc (see :data:`BUILTIN_DISTRIBUTIONS`)."""
        return self.distribution in BUILTIN_DISTRIBUTIONS

    @property
    def module(self) -> str:
        """The module the entry point names."""
        return self.value.split(":", 1)[0].strip()


_CACHE: dict[str, dict[str, PluginInfo]] = {}
_LOADED: dict[tuple[str, str], PluginInfo] = {}


#: Replaceable in tests: returns the entry points of a group.
def _installed_entry_points(group: str) -> Iterable[metadata.EntryPoint]:
    # importlib.metadata costs ~40 ms to import: only when plugins are needed,
    # not for `electroloc --help`.
    from importlib import metadata

    return metadata.entry_points(group=group)


_entry_points: Callable[[str], Iterable[metadata.EntryPoint]] = _installed_entry_points


def _validate(group: str, name: str, obj: Any) -> None:
    if group == SENSOR_GROUP:
        from .sensor import NumericSensor, SensorModel, SymbolicSensor, validate_declaration

        if not (isinstance(obj, type) and issubclass(obj, SensorModel)):
            raise TypeError(f"{obj!r} is not a SensorModel subclass")
        if obj.name != name:
            raise TypeError(f"class declares name {obj.name!r} but its entry point is {name!r}")
        validate_declaration(obj)
        if issubclass(obj, SymbolicSensor):
            if getattr(obj.expressions, "__isabstractmethod__", False):
                raise TypeError("does not define expressions()")
        elif issubclass(obj, NumericSensor):
            if getattr(obj.forward, "__isabstractmethod__", False):
                raise TypeError("does not define forward()")
            missing = set(obj.channels) - set(obj.table_channels or obj.channels)
            if missing:
                raise TypeError(f"channels {sorted(missing)} are not among its table_channels")
        else:
            hint = "; subclass electroloc.SymbolicSensor" if hasattr(obj, "expressions") else ""
            raise TypeError(f"subclasses SensorModel directly; subclass SymbolicSensor or NumericSensor{hint}")
        if getattr(obj, "__abstractmethods__", None):
            raise TypeError(f"does not define {', '.join(sorted(obj.__abstractmethods__))}()")
    elif group == OBSERVER_GROUP:
        from .observers.base import BatchFilter

        if not (isinstance(obj, type) and issubclass(obj, BatchFilter)):
            raise TypeError(f"{obj!r} is not a BatchFilter subclass")
        undefined = [m for m in ("predict", "update") if getattr(obj, m) is getattr(BatchFilter, m)]
        if undefined:
            raise TypeError(f"does not define {', '.join(undefined)}()")
        if not _SAFE_NAME.match(name):
            raise TypeError(f"filter name {name!r} is not a plain name")
    elif not isinstance(obj, type):
        raise TypeError(f"{obj!r} is not a class")


def _load_guarded(ep: metadata.EntryPoint) -> Any:
    """``ep.load()``; any failure, ``SystemExit`` included, becomes an ordinary exception."""
    try:
        return ep.load()
    except KeyboardInterrupt:
        raise
    except Exception:
        raise
    except BaseException as exc:  # noqa: BLE001 - SystemExit, GeneratorExit: a plugin must not end the host
        message = exception_text(exc).partition(": ")[2]
        raise RuntimeError(f"{type(exc).__name__} raised at import ({message})") from None


class _Failed(Exception):
    """A refusal already in words (a probe's answer, or replaced functions)."""


def _reason(exc: BaseException) -> str:
    if isinstance(exc, _Failed):
        return str(exc)
    return exception_text(exc, 300)


def discover(group: str) -> dict[str, PluginInfo]:
    """Every plugin of ``group`` by name, from the installed metadata (cached; nothing is imported).

    When two distributions declare the same name, neither is used under the
    bare name: both are listed as ``name@distribution``, and the bare name
    is an error asking the user to choose one (see :func:`load_sensor`),
    with a :class:`PluginWarning`.
    """
    if group in _CACHE:
        return _CACHE[group]
    found: dict[str, PluginInfo] = {}
    providers: dict[str, list[PluginInfo]] = {}
    for ep in _entry_points(group):
        dist = getattr(ep, "dist", None)
        try:
            dist_name = getattr(dist, "name", None) or (dist.metadata["Name"] if dist is not None else "?")
            version = getattr(dist, "version", None) or "?"
        except Exception:  # noqa: BLE001 - broken metadata must not crash discovery
            dist_name, version = "?", "?"
        known = providers.setdefault(ep.name, [])
        if any(i.value == ep.value and i.distribution == dist_name for i in known):
            continue  # the same distribution seen twice on sys.path
        known.append(PluginInfo(ep.name, ep.value, str(dist_name), str(version), entry_point=ep))
    for name, infos in providers.items():
        if len(infos) == 1:
            found[name] = infos[0]
            continue
        dists = ", ".join(i.distribution for i in infos)
        warnings.warn(f"plugin '{name}' is provided by several distributions ({dists}); choose one as "
                      f"'{name}@<distribution>'", PluginWarning, stacklevel=2)
        for info in infos:
            found[f"{name}@{info.distribution}"] = replace(info, name=f"{name}@{info.distribution}")
        found[name] = PluginInfo(name, "", dists, "?", None,
                                 f"ambiguous: provided by {dists}; name one as '{name}@<distribution>'")
    _CACHE[group] = found
    return found


def refresh() -> None:
    """Forget cached discovery results, loaded plugins and sensor instances."""
    _CACHE.clear()
    _LOADED.clear()
    _INSTANCES.clear()


def list_plugins(group: str = SENSOR_GROUP) -> list[PluginInfo]:
    """All plugins of ``group``, from the metadata (none imported), sorted by name."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        return sorted(discover(group).values(), key=lambda info: info.name)


#: What to say when no sensor plugin is installed (a bare `pip install .`).
NO_SENSORS_HINT = ("the built-in sensor models are separate distributions: from a clone of electroloc, "
                   "python -m pip install ./plugins/*")


def _info(group: str, kind: str, name: str) -> PluginInfo:
    """The discovered (not loaded) plugin ``name``; unknown and ambiguous names are errors."""
    plugins = discover(group)
    info = plugins.get(name)
    if info is None:
        usable = sorted(n for n, i in plugins.items() if i.error is None and _usable(group, n))
        listed = ", ".join(usable) if usable else "none"
        hint = f"; {NO_SENSORS_HINT}" if not usable and group == SENSOR_GROUP else ""
        raise PluginError(f"unknown {kind} '{shown_name(name)}'; installed: {listed}{hint}")
    if info.error is not None:
        raise PluginError(f"{kind} '{name}' is {info.error}")
    return info


def _usable(group: str, name: str) -> bool:
    """Not known to fail (only plugins loaded already are known)."""
    loaded = _LOADED.get((group, name))
    return loaded is None or loaded.error is None


def shown_name(name: Any) -> str:
    from .errors import shown

    return shown(name)[1:-1] if isinstance(name, str) else shown(name)


def _unprobed(info: PluginInfo) -> bool:
    """Needs a probe before the host imports it: a third party's, whose module is not imported yet."""
    return not info.builtin and info.module not in sys.modules


def _task(group: str, info: PluginInfo, check: bool = False) -> dict[str, Any]:
    return {"group": group, "name": info.name.split("@", 1)[0], "value": info.value,
            "distribution": info.distribution, "check": check}


def _probed(group: str, infos: list[PluginInfo], check: bool = False) -> list[dict[str, Any]]:
    """The probe's answers for ``infos`` (from the cache, or from child processes, then cached)."""
    from . import plugin_isolation as iso

    tasks = [_task(group, info, check) for info in infos]
    keys = [iso.cache_key(task, info.version) for task, info in zip(tasks, infos, strict=True)]
    answers: list[dict[str, Any] | None] = [iso.cached(key) for key in keys]
    missing = [i for i, a in enumerate(answers) if a is None]
    if missing:
        fresh = iso.probe([tasks[i] for i in missing])
        keep = {}
        for i, answer in zip(missing, fresh, strict=True):
            answers[i] = answer
            if "took more than" not in (answer.get("error") or "") or answer["loaded"]:
                keep[keys[i]] = answer  # a time-out may be the machine's load: asked again next time
        iso.store(keep)
    return [a for a in answers if a is not None]


def _import_in_host(group: str, info: PluginInfo) -> Any:
    """Import and validate the plugin's class in this process, output captured, numpy and math watched."""
    from .plugin_isolation import Snapshot, quiet

    before = Snapshot()
    with quiet() as captured:
        try:
            obj = _load_guarded(info.entry_point)
        finally:
            replaced = before.changed(restore=True)
    if replaced:
        more = f" and {len(replaced) - 3} more" if len(replaced) > 3 else ""
        raise _Failed(f"refused: importing it replaced {', '.join(replaced[:3])}{more} (a plugin must not "
                      "change numpy's, math's or Python's functions); they were put back")
    text = " ".join(captured.getvalue().split())
    if text:
        warnings.warn(f"plugin '{info.name}' ({info.distribution}) wrote to the standard output at import; "
                      f"discarded: {text[:120]}", PluginWarning, stacklevel=3)
    _validate(group, info.name.split("@", 1)[0], obj)
    return obj


def load(group: str, name: str) -> PluginInfo:
    """The plugin ``name`` of ``group``, its module imported (once; cached), with ``obj`` its class.

    A third party's plugin is probed first in a child process (see the
    module's docstring); the host then imports it with its output captured
    and numpy's, math's and Python's functions watched.

    Raises
    ------
    PluginError
        Unknown or ambiguous name (the message lists the installed ones), or
        the plugin failed to load: it raised, ended the process or took too
        long at import, replaced a watched function, or is not of the
        expected kind. One line, naming the plugin and its distribution.
    """
    kind = _KINDS.get(group, "plugin")
    loaded = _LOADED.get((group, name))
    if loaded is None:
        from .plugin_isolation import timeout

        info = _info(group, kind, name)
        probe = _unprobed(info)
        if probe:
            timeout()  # a bad ELECTROLOC_PLUGIN_TIMEOUT is the user's error, not the plugin's
        try:
            if probe:
                (answer,) = _probed(group, [info])
                if not answer["loaded"]:
                    raise _Failed(answer["error"])
            loaded = replace(info, obj=_import_in_host(group, info))
        except Exception as exc:  # a broken plugin must never crash the host
            loaded = replace(info, error=_reason(exc))
        _LOADED[(group, name)] = loaded
    if loaded.error is not None:
        raise PluginError(f"{kind} plugin '{name}' ({loaded.distribution} {loaded.version}) did not load: "
                          f"{loaded.error}")
    return loaded


def provider(group: str, name: str) -> tuple[str, str]:
    """``(distribution, version)`` of the plugin ``name`` of ``group`` (from the metadata)."""
    info = _info(group, _KINDS.get(group, "plugin"), name)
    return info.distribution, info.version


_INSTANCES: dict[str, Any] = {}


def load_sensor(name: str):
    """Return the (shared, cached) instance of the sensor model called ``name``.

    ``name@distribution`` chooses the provider when several distributions
    declare the same name. The instance knows its ``distribution`` and
    ``version``, which every output records.

    Raises
    ------
    PluginError
        No such sensor is installed (the message lists the installed ones),
        it failed to load, its name is ambiguous, or creating it failed.
    """
    if name not in _INSTANCES:
        from .sensor import guarded

        info = load(SENSOR_GROUP, name)
        cls = info.obj

        class _Probe:  # what guarded() needs to name the plugin before an instance exists
            name: str
            distribution: str

        probe = _Probe()
        probe.name, probe.distribution = info.name, info.distribution
        model = guarded(probe, "__init__()", cls)  # type: ignore[arg-type]  # guarded() reads these two only
        model.distribution, model.version = info.distribution, info.version
        _INSTANCES[name] = model
    return _INSTANCES[name]


def sensor_names() -> list[str]:
    """Names of the installed sensor plugins (from the metadata; one that failed to load already is left out)."""
    return [i.name for i in list_plugins(SENSOR_GROUP) if i.error is None and _usable(SENSOR_GROUP, i.name)]


def load_observer(name: str) -> Any:
    """Return the observer (filter) class registered as ``name``."""
    return load(OBSERVER_GROUP, name).obj


# ------------------------------------------------------------- descriptions
#: The parameters ``electroloc sensors --check`` computes far-field values at.
CHECK_PARAMETERS = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0}


def _describe_sensor(model: Any, check: bool) -> dict[str, Any]:
    """What ``electroloc sensors`` shows of a loaded sensor model; its hooks' failures as ``error``."""
    from .errors import ElectrolocError as _Error

    out: dict[str, Any] = {"loaded": True, "error": None, "kind": None, "description": None,
                           "parameters": None, "channels": None}
    try:
        kind = "symbolic" if model.supports("symbolic") else "numeric (tabulated)"
        own = ", ".join(f"{p.key} ({p.unit}, default {p.default:g})" for p in model.own_parameters())
        if model.supports("symbolic"):
            _ = model.symbolic  # expressions() runs, guarded
        if check and model.supports("symbolic"):
            model.free_values(CHECK_PARAMETERS)
    except _Error as exc:
        out["error"] = str(exc)
        return out
    out.update(kind=kind, channels=list(model.channels), parameters=own or None,
               description=str(type(model).description))
    return out


def _describe_here(group: str, info: PluginInfo, check: bool) -> dict[str, Any]:
    """:func:`_describe_sensor` (or a filter's kind) of a plugin loaded in this process."""
    try:
        if group == SENSOR_GROUP:
            return _describe_sensor(load_sensor(info.name), check)
        load(group, info.name)
    except PluginError as exc:
        loaded = _LOADED.get((group, info.name))
        if loaded is not None and loaded.error is not None:
            return {"loaded": False, "error": loaded.error}
        return {"loaded": True, "error": str(exc)}
    return {"loaded": True, "error": None, "kind": "filter"}


def describe_plugins(group: str = SENSOR_GROUP, check: bool = False) -> list[tuple[PluginInfo, dict[str, Any]]]:
    """Every plugin of ``group`` with its description, importing no third party's module into this process.

    A built-in plugin (or one imported already) is described here; the
    others by their probe (cached). A description is a dict with
    ``loaded`` and ``error`` (why it cannot be used, or ``None``) and, for
    a sensor that works, ``kind``, ``channels``, ``parameters`` (one line,
    or ``None``) and ``description``.
    """
    infos = list_plugins(group)
    out: dict[str, dict[str, Any]] = {}
    remote = [i for i in infos if i.error is None and _unprobed(i) and (group, i.name) not in _LOADED]
    for info, answer in zip(remote, _probed(group, remote, check) if remote else [], strict=True):
        out[info.name] = answer
    for info in infos:
        if info.error is not None:
            out[info.name] = {"loaded": False, "error": info.error}
        elif info.name not in out:
            out[info.name] = _describe_here(group, info, check)
    return [(info, out[info.name]) for info in infos]


def probe_child() -> None:
    """The probe process's side (see :mod:`electroloc.plugin_isolation`): read tasks, answer in JSON lines.

    Its standard output and error go to ``/dev/null`` before any plugin is
    imported; the answers go to a private copy of the original standard
    output.
    """
    import json
    import os
    from importlib import metadata

    from .plugin_isolation import Snapshot

    request = json.loads(sys.stdin.readline())
    answers = os.fdopen(os.dup(1), "w", encoding="utf-8")
    null = os.open(os.devnull, os.O_RDWR)
    for fd in (0, 1, 2):
        os.dup2(null, fd)
    sys.stdout = sys.stderr = open(os.devnull, "w")  # noqa: SIM115 - for the rest of the process
    warnings.simplefilter("ignore")

    def send(message: dict[str, Any]) -> None:
        answers.write(json.dumps(message) + "\n")
        answers.flush()

    for i, task in enumerate(request["tasks"]):
        send({"i": i, "stage": "import"})
        group, name = task["group"], task["name"]
        ep = metadata.EntryPoint(name, task["value"], group)
        try:
            before = Snapshot()
            obj = _load_guarded(ep)
            replaced = before.changed()
            if replaced:
                raise _Failed(f"refused: importing it replaced {', '.join(replaced[:3])} (a plugin must not "
                              "change numpy's, math's or Python's functions)")
            _validate(group, name, obj)
        except Exception as exc:  # noqa: BLE001 - reported, as in the host
            send({"i": i, "result": {"loaded": False, "error": _reason(exc)}})
            continue
        send({"i": i, "stage": "describe"})
        if group != SENSOR_GROUP:
            send({"i": i, "result": {"loaded": True, "error": None, "kind": "filter"}})
            continue
        from .sensor import guarded

        class _Named:
            pass

        named = _Named()
        named.name, named.distribution = name, task["distribution"]  # type: ignore[attr-defined]
        try:
            model = guarded(named, "__init__()", obj)  # type: ignore[arg-type]
            model.distribution, model.version = task["distribution"], "?"
            result = _describe_sensor(model, bool(task["check"]))
        except ElectrolocError as exc:
            result = {"loaded": True, "error": str(exc)}
        send({"i": i, "result": result})
