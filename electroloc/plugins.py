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

import warnings
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, Iterable

from .errors import PluginError

if TYPE_CHECKING:  # pragma: no cover
    from importlib import metadata

SENSOR_GROUP = "electroloc.sensors"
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
def _installed_entry_points(group: str) -> Iterable["metadata.EntryPoint"]:
    # importlib.metadata costs ~40 ms to import: only when plugins are needed,
    # not for `electroloc --help`.
    from importlib import metadata

    return metadata.entry_points(group=group)


_entry_points: Callable[[str], Iterable["metadata.EntryPoint"]] = _installed_entry_points


def _validate(group: str, name: str, obj: Any) -> None:
    if group == SENSOR_GROUP:
        from .sensor import SensorModel

        if not (isinstance(obj, type) and issubclass(obj, SensorModel)):
            raise TypeError(f"{obj!r} is not a SensorModel subclass")
        if obj.name != name:
            raise TypeError(f"class declares name {obj.name!r} but its entry point is {name!r}")
        if not obj.channels:
            raise TypeError("declares no channels")
        if obj.expressions is SensorModel.expressions:
            raise TypeError("does not define expressions()")
    elif group == OBSERVER_GROUP:
        from .observers.base import BatchFilter

        if not (isinstance(obj, type) and issubclass(obj, BatchFilter)):
            raise TypeError(f"{obj!r} is not a BatchFilter subclass")
        missing = [m for m in ("predict", "update") if getattr(obj, m) is getattr(BatchFilter, m)]
        if missing:
            raise TypeError(f"does not define {', '.join(missing)}()")
    elif not isinstance(obj, type):
        raise TypeError(f"{obj!r} is not a class")


def discover(group: str) -> dict[str, PluginInfo]:
    """Return every plugin of ``group`` by name, loading each once (cached).

    A plugin that raises on import, or is not of the expected kind, is kept
    with its ``error`` set and a :class:`PluginWarning` is issued. When two
    distributions declare the same name, the first one found is used and the
    other is reported as a clash.
    """
    if group in _CACHE:
        return _CACHE[group]
    found: dict[str, PluginInfo] = {}
    for ep in _entry_points(group):
        dist = getattr(ep, "dist", None)
        dist_name = getattr(dist, "name", None) or (dist.metadata["Name"] if dist is not None else "?")
        version = getattr(dist, "version", None) or "?"
        if ep.name in found:
            first = found[ep.name]
            if first.value == ep.value and first.distribution == dist_name:
                continue  # the same distribution seen twice on sys.path
            message = (
                f"plugin '{ep.name}' from {dist_name} clashes with the one from {first.distribution}; "
                f"using {first.distribution}"
            )
            warnings.warn(message, PluginWarning, stacklevel=2)
            found[f"{ep.name} ({dist_name})"] = PluginInfo(
                ep.name, ep.value, dist_name, version, None, "duplicate name: " + message
            )
            continue
        try:
            obj = ep.load()
            _validate(group, ep.name, obj)
            found[ep.name] = PluginInfo(ep.name, ep.value, dist_name, version, obj)
        except Exception as exc:  # a broken plugin must never crash the host
            reason = f"{type(exc).__name__}: {exc}".splitlines()[0]
            warnings.warn(f"plugin '{ep.name}' ({ep.value}, {dist_name}) failed to load: {reason}", PluginWarning, stacklevel=2)
            found[ep.name] = PluginInfo(ep.name, ep.value, dist_name, version, None, reason)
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


def _get(group: str, kind: str, name: str) -> Any:
    plugins = discover(group)
    info = plugins.get(name)
    usable = sorted(n for n, i in plugins.items() if i.error is None)
    if info is None:
        listed = ", ".join(usable) if usable else "none"
        raise PluginError(f"unknown {kind} '{name}'; installed: {listed}")
    if info.error is not None:
        raise PluginError(f"{kind} plugin '{name}' is installed but failed to load: {info.error}")
    return info.obj


_INSTANCES: dict[str, Any] = {}


def load_sensor(name: str):
    """Return the (shared, cached) instance of the sensor model called ``name``.

    Raises
    ------
    PluginError
        No such sensor is installed (the message lists the installed ones),
        or it failed to load.
    """
    if name not in _INSTANCES:
        _INSTANCES[name] = _get(SENSOR_GROUP, "sensor", name)()
    return _INSTANCES[name]


def sensor_names() -> list[str]:
    """Names of the installed sensor plugins that load."""
    return [i.name for i in list_plugins(SENSOR_GROUP) if i.error is None]


def load_observer(name: str) -> Any:
    """Return the observer (filter) class registered as ``name``."""
    return _get(OBSERVER_GROUP, "filter", name)
