"""Entry-point discovery of sensor and observer plugins.

Sensor models are found through the entry-point group ``electroloc.sensors``
and observer filters through ``electroloc.observers``. The built-in models
are loaded exactly like a third party's: core code never imports a plugin by
name.

Discovery is cached per group behind :func:`discover`; call
:func:`refresh` after installing a plugin in a running process. A plugin
that fails to load is reported (a :class:`PluginWarning` naming it, and an
entry in :func:`list_plugins`) and never crashes the host.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from .errors import PluginError

if TYPE_CHECKING:  # pragma: no cover
    from importlib import metadata

SENSOR_GROUP = "electroloc.sensors"
_SAFE_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_.-]{0,63}$")
OBSERVER_GROUP = "electroloc.observers"


class PluginWarning(UserWarning):
    """A plugin failed to load or clashed with another; the host carries on."""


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
        The loaded class, or ``None`` if loading failed.
    error : str or None
        Why loading failed, in one line.
    """

    name: str
    value: str
    distribution: str
    version: str
    obj: Any = None
    error: str | None = None


_CACHE: dict[str, dict[str, PluginInfo]] = {}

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
        raise RuntimeError(f"{type(exc).__name__} raised at import ({exc})") from None


def discover(group: str) -> dict[str, PluginInfo]:
    """Return every plugin of ``group`` by name, loading each once (cached).

    A plugin that raises on import (``SystemExit`` included), or is not of
    the expected kind, is kept with its ``error`` set and a
    :class:`PluginWarning` is issued. When two distributions declare the
    same name, neither is used under the bare name: both are listed as
    ``name@distribution``, and the bare name is an error asking the user
    to choose one (see :func:`load_sensor`).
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
        try:
            obj = _load_guarded(ep)
            _validate(group, ep.name, obj)
            info = PluginInfo(ep.name, ep.value, dist_name, version, obj)
        except Exception as exc:  # a broken plugin must never crash the host
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0][:300] if str(exc) else type(exc).__name__
            warnings.warn(f"plugin '{ep.name}' ({ep.value}, {dist_name}) failed to load: {reason}", PluginWarning,
                          stacklevel=2)
            info = PluginInfo(ep.name, ep.value, dist_name, version, None, reason)
        known.append(info)
    for name, infos in providers.items():
        if len(infos) == 1:
            found[name] = infos[0]
            continue
        dists = ", ".join(i.distribution for i in infos)
        warnings.warn(f"plugin '{name}' is provided by several distributions ({dists}); choose one as "
                      f"'{name}@<distribution>'", PluginWarning, stacklevel=2)
        for info in infos:
            found[f"{name}@{info.distribution}"] = PluginInfo(f"{name}@{info.distribution}", info.value,
                                                              info.distribution, info.version, info.obj, info.error)
        found[name] = PluginInfo(name, "", dists, "?", None,
                                 f"ambiguous: provided by {dists}; name one as '{name}@<distribution>'")
    _CACHE[group] = found
    return found


def refresh() -> None:
    """Forget cached discovery results (and loaded sensor instances)."""
    _CACHE.clear()
    _INSTANCES.clear()


def list_plugins(group: str = SENSOR_GROUP) -> list[PluginInfo]:
    """All plugins of ``group``, loaded or broken, sorted by name."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PluginWarning)
        return sorted(discover(group).values(), key=lambda info: info.name)


def _info(group: str, kind: str, name: str) -> PluginInfo:
    plugins = discover(group)
    info = plugins.get(name)
    usable = sorted(n for n, i in plugins.items() if i.error is None)
    if info is None:
        listed = ", ".join(usable) if usable else "none"
        raise PluginError(f"unknown {kind} '{shown_name(name)}'; installed: {listed}")
    if info.error is not None:
        if info.error.startswith("ambiguous"):
            raise PluginError(f"{kind} '{name}' is {info.error}")
        raise PluginError(f"{kind} plugin '{name}' is installed but failed to load: {info.error}")
    return info


def shown_name(name: Any) -> str:
    from .errors import shown

    return shown(name)[1:-1] if isinstance(name, str) else shown(name)


def _get(group: str, kind: str, name: str) -> Any:
    return _info(group, kind, name).obj


def provider(group: str, name: str) -> tuple[str, str]:
    """``(distribution, version)`` of the plugin ``name`` of ``group``."""
    info = _info(group, "sensor" if group == SENSOR_GROUP else "filter", name)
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

        info = _info(SENSOR_GROUP, "sensor", name)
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
    """Names of the installed sensor plugins that load."""
    return [i.name for i in list_plugins(SENSOR_GROUP) if i.error is None]


def load_observer(name: str) -> Any:
    """Return the observer (filter) class registered as ``name``."""
    return _get(OBSERVER_GROUP, "filter", name)
