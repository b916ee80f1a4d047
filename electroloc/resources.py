"""Sizing work before it starts: the memory available, and what each command will need.

Every command estimates, from its validated scenarios and options, the
memory it will hold at its peak and roughly how long it will take, before
any work; :func:`check` refuses, in one line naming the key to change, what
cannot fit the memory this process can actually get.

**Memory available** (:func:`available_memory`) is the least of

* ``MemAvailable`` of ``/proc/meminfo`` (what the kernel can give without
  swapping),
* the memory cgroup's limit minus its usage, for cgroup v2 (``memory.max``,
  ``memory.current``) and v1 (``memory.limit_in_bytes``,
  ``memory.usage_in_bytes``), at the process's own cgroup and each of its
  ancestors; reclaimable page cache (``inactive_file`` of ``memory.stat``)
  counts as free, as container runtimes count it,
* ``RLIMIT_AS`` minus the process's current address space (``VmSize``) and
  ``RLIMIT_DATA`` minus its data segment (``VmData``), when they are set,
* ``ELECTROLOC_MEMORY`` (bytes), when set: a cap of the user's own, for a
  machine shared with others.

**Estimates** (:class:`Need`) are upper estimates built from per-sample
costs measured with ``benchmarks/bench_resources.py`` (peak RSS of each
command in a fresh process, against these figures; the estimate lies
between 1 and 3 times the measured growth at 10^5 - 10^6 samples). Each
scenario's need has a *held* part, kept until the outputs are written (the
commands keep every scenario's results and write them together, so these
add up over all scenarios), and a *transient* part, freed before the next
scenario starts (the largest counts once). The peak is

    sum over scenarios of held  +  the largest transient.

The rule and every coefficient are in ``docs/limits.md``.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import EllipsisType
from typing import TYPE_CHECKING

from .errors import ResourceError
from .plugins import load_sensor

if TYPE_CHECKING:
    from .logs import LogSize

__all__ = [
    "Memory", "Need", "Plan", "available_memory", "check", "estimate_estimate", "estimate_log", "estimate_montecarlo",
    "estimate_observability", "estimate_observe", "estimate_simulate", "format_bytes", "format_seconds",
]

#: Share of the available memory a command may plan to use (the rest is
#: headroom for the interpreter, the allocator and other processes).
USABLE_FRACTION = 0.9

# ----------------------------------------------------------- cost coefficients
# Bytes per sample (of the scenario's n_steps + 1), measured as peak RSS growth
# over a tiny run of the same command (benchmarks/bench_resources.py).

#: simulate: the trajectory and inputs (held), and formatting the tables (transient).
SIM_HELD_PER_SAMPLE = 80
SIM_HELD_PER_CHANNEL_SAMPLE = 16  # clean and noisy value of each channel of each simulated sensor
SIM_WRITE_PER_SAMPLE = 140
SIM_WRITE_PER_CHANNEL_SAMPLE = 44
#: observe: one run's stored estimates (held: x, P, NIS, flags) and the
#: per-sample record and estimates table (transient), per initial estimate;
#: a batch of several initial estimates also pays per sample for the arrays'
#: headers.
OBS_HELD_PER_RUN_SAMPLE = 64
OBS_WRITE_PER_RUN_SAMPLE = 300
OBS_BATCH_PER_SAMPLE = 600
#: observe --runs: each sensor's realisations and their log (transient, per
#: run-sample and channel), the convergence flags of a batch (per run-sample),
#: per-sample summaries of a batch (held, per sample); with --keep-runs every
#: run's estimates (held, per run-sample of every batch) and the runs table
#: of a scenario while it is written (transient).
MC_REALISATION_PER_CHANNEL = 16
MC_FLAGS_PER_RUN_SAMPLE = 2
MC_SUMMARY_PER_SAMPLE = 400
MC_KEEP_HELD_PER_RUN_SAMPLE = 64
MC_KEEP_WRITE_PER_RUN_SAMPLE = 300
#: observability: per observer and sample, the rank, Fisher and table
#: columns (held) and the Lie matrix rows being evaluated (transient, per
#: row: (order + 1) * channels rows of 2 entries).
OBSERV_HELD_PER_OBSERVER_SAMPLE = 260
OBSERV_PER_LIE_ENTRY = 48
#: The pair search of one window: the grid's block (electroloc.observability.pairs)
#: and the least-squares residuals and Jacobian, per window sample and channel.
SEARCH_PER_WINDOW_CHANNEL_SAMPLE = 160
#: A log read for estimate/calibrate: bytes of memory per byte of CSV (text
#: cells, then floats) and per byte of Parquet (decompressed columns).
LOG_PER_CSV_BYTE = 12
LOG_PER_PARQUET_BYTE = 40
#: ... and per cell of a Parquet log (its text form while it is checked, then a float).
LOG_PER_PARQUET_CELL = 160
#: ... and per cell of a CSV log (its text, then a float; measured 64 for 10^6 x 4 short cells).
LOG_PER_CSV_CELL = 100
#: What every command needs besides, whatever its size (the figures, the
#: tables' small parts, the allocator's slack).
BASE_BYTES = 64 * 2**20

# Seconds, measured on the 2-core machine of benchmarks/README.md (busy):
# rough, to say "about a minute" or "about an hour", never to refuse work.
SIM_SECONDS_PER_SAMPLE = 10e-6
SIM_SECONDS_PER_CHANNEL_SAMPLE = 5e-6
OBS_SECONDS_PER_RUN_SAMPLE = 25e-6  # a single run (the scalar path)
OBS_SECONDS_PER_BATCH_SAMPLE = 120e-6  # a batch of initial estimates (numpy path), plus per run below
MC_SECONDS_PER_RUN_SAMPLE = 0.5e-6
MC_KEEP_SECONDS_PER_RUN_SAMPLE = 12e-6  # formatting runs.csv
#: Observability: the pair search costs per window sample and start (the
#: grid's 1,152 paths and the least-squares iterations), and per window.
SEARCH_SECONDS_PER_SAMPLE = 1.2e-3 / 8
SEARCH_SECONDS_PER_WINDOW = 0.02
#: Building the Lie derivatives with sympy, by order, per sensor (once per process).
LIE_SECONDS = {1: 0.5, 2: 1.0, 3: 4.0, 4: 45.0}


@dataclass(frozen=True)
class Memory:
    """Bytes of memory this process can still get, and which limit set it.

    Attributes
    ----------
    bytes : int
    source : str
        E.g. ``MemAvailable``, ``cgroup memory.max``, ``RLIMIT_AS``.
    """

    bytes: int
    source: str


@dataclass(frozen=True)
class Need:
    """What one scenario (or input) of a command needs.

    Attributes
    ----------
    what : str
        Says what, e.g. ``scenarios/x.yaml: 3.4e+07 samples, 2 sensors``.
    held, transient : int
        Bytes kept until the outputs are written, and bytes freed before the
        next scenario starts.
    seconds : float
        Rough wall time.
    key : str
        The key or option that sizes it (``dt``, ``--runs``,
        ``observability.window``), named when the work does not fit.
    file : str or None
        The file the key is in (``None`` for a command-line option).
    hint : str
        What to do besides changing ``key`` (e.g. ``drop --keep-runs``).
    source : str or None
        For a need keyed by an option (``--runs``): the scenario file it
        comes from, named with ``dt`` when even the smallest value of the
        option does not fit.
    """

    what: str
    held: int
    transient: int
    seconds: float
    key: str
    file: str | None = None
    hint: str = ""
    source: str | None = None


@dataclass(frozen=True)
class Plan:
    """The needs of one command, and their combined peak.

    Attributes
    ----------
    command : str
    needs : tuple of Need
    runs : int
        For ``observe --runs``: the runs asked for; with ``resize``, the
        plan for another count, so that a refusal can suggest one that fits.
    """

    command: str
    needs: tuple[Need, ...] = field(default_factory=tuple)
    runs: int = 0
    resize: Callable[[int], Plan] | None = field(default=None, repr=False, compare=False)

    @property
    def peak(self) -> int:
        """Bytes at the peak: every held part, the largest transient part, and :data:`BASE_BYTES`."""
        if not self.needs:
            return BASE_BYTES
        return BASE_BYTES + sum(n.held for n in self.needs) + max(n.transient for n in self.needs)

    @property
    def seconds(self) -> float:
        return float(sum(n.seconds for n in self.needs))

    def largest(self) -> Need:
        """The need that weighs most in the peak (the one whose key to change)."""
        return max(self.needs, key=lambda n: n.held + n.transient)


# ----------------------------------------------------------------- memory available
def _read(path: Path) -> str | None:
    try:
        with open(path, encoding="ascii", errors="replace") as fh:
            return fh.read(1 << 20)
    except (OSError, ValueError):
        return None


def _number(text: str | None) -> int | None:
    if text is None:
        return None
    text = text.strip()
    if not text or text == "max":
        return None
    try:
        value = int(text.split()[0])
    except ValueError:
        return None
    # cgroup v1 writes "no limit" as a page-rounded 2^63 - 1.
    return None if value >= 2**62 else value


def _status_field(status: str | None, name: str) -> int | None:
    """A ``kB`` field of ``/proc/self/status`` in bytes."""
    if status is None:
        return None
    for line in status.splitlines():
        if line.startswith(name + ":"):
            try:
                return int(line.split()[1]) * 1024
            except (IndexError, ValueError):
                return None
    return None


def _stat_field(text: str | None, name: str) -> int:
    if text is None:
        return 0
    for line in text.splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[0] == name:
            try:
                return int(parts[1])
            except ValueError:
                return 0
    return 0


def _cgroup_dirs(root: Path) -> list[tuple[int, Path]]:
    """``(version, folder)`` of the process's memory cgroup and its ancestors, innermost first."""
    membership = _read(root / "proc/self/cgroup")
    mounts = _read(root / "proc/self/mountinfo")
    if membership is None or mounts is None:
        return []
    v2_path = v1_path = None
    for line in membership.splitlines():
        parts = line.split(":", 2)
        if len(parts) != 3:
            continue
        if parts[0] == "0" and parts[1] == "":
            v2_path = parts[2]
        elif "memory" in parts[1].split(","):
            v1_path = parts[2]
    found: list[tuple[int, Path]] = []
    for line in mounts.splitlines():
        # id parent major:minor root mountpoint options ... - fstype source superoptions
        left, sep, right = line.partition(" - ")
        if not sep:
            continue
        fields, tail = left.split(), right.split()
        if len(fields) < 5 or not tail:
            continue
        mount_root, mount_point, fstype = fields[3], fields[4], tail[0]
        if fstype == "cgroup2" and v2_path is not None:
            version, path = 2, v2_path
        elif fstype == "cgroup" and v1_path is not None and len(tail) > 2 and "memory" in tail[2].split(","):
            version, path = 1, v1_path
        else:
            continue
        # The cgroup path is relative to the hierarchy's root; the mount shows
        # the part of it below mount_root (a container sees its own as "/").
        relative = path[len(mount_root):] if path.startswith(mount_root) and mount_root != "/" else path
        base = root / mount_point.lstrip("/")
        here = base / relative.lstrip("/")
        chain = []
        while True:
            chain.append((version, here))
            if here == base or base not in here.parents:
                break
            here = here.parent
        found.extend(chain)
    return found


def _cgroup_headroom(root: Path) -> tuple[int, str] | None:
    best: tuple[int, str] | None = None
    for version, folder in _cgroup_dirs(root):
        if version == 2:
            limit = _number(_read(folder / "memory.max"))
            usage = _number(_read(folder / "memory.current"))
            name = "cgroup memory.max"
        else:
            limit = _number(_read(folder / "memory.limit_in_bytes"))
            usage = _number(_read(folder / "memory.usage_in_bytes"))
            name = "cgroup memory.limit_in_bytes"
        if limit is None:
            continue
        stat = _read(folder / "memory.stat")
        reclaimable = _stat_field(stat, "inactive_file") if version == 2 else _stat_field(stat, "total_inactive_file")
        free = limit - max(0, (usage or 0) - reclaimable)
        if best is None or free < best[0]:
            best = (max(free, 0), name)
    return best


def _rlimit_headroom(root: Path) -> list[tuple[int, str]]:
    try:
        import resource
    except ImportError:  # pragma: no cover - not on POSIX
        return []
    status = _read(root / "proc/self/status")
    out = []
    for name, field_name in (("RLIMIT_AS", "VmSize"), ("RLIMIT_DATA", "VmData")):
        which = getattr(resource, name, None)
        if which is None:
            continue
        try:
            soft, _ = resource.getrlimit(which)
        except (OSError, ValueError):
            continue
        if soft == resource.RLIM_INFINITY or soft < 0:
            continue
        used = _status_field(status, field_name) or 0
        out.append((max(0, soft - used), name))
    return out


def available_memory(root: str | Path = "/") -> Memory | None:
    """The bytes of memory this process can still allocate, or ``None`` if nothing is known.

    The least of ``MemAvailable``, the cgroup limits minus usage and the
    resource limits minus current use (see the module docstring).

    Parameters
    ----------
    root : path
        Where ``proc`` and the cgroup mounts are found (``/``; the tests
        point it at a fake tree). Resource limits are always this
        process's own.
    """
    root = Path(root)
    candidates: list[tuple[int, str]] = []
    meminfo = _read(root / "proc/meminfo")
    value = _status_field(meminfo, "MemAvailable")
    if value is not None:
        candidates.append((value, "MemAvailable"))
    cgroup = _cgroup_headroom(root)
    if cgroup is not None:
        candidates.append(cgroup)
    candidates.extend(_rlimit_headroom(root))
    cap = os.environ.get("ELECTROLOC_MEMORY", "").strip()
    if cap:
        candidates.append((memory_cap(cap), "ELECTROLOC_MEMORY"))
    if not candidates:
        return None
    value, source = min(candidates)
    return Memory(int(value), source)


_CAP = re.compile(r"(?P<number>[0-9]*\.?[0-9]+(?:[eE][+-]?[0-9]+)?)\s*(?:(?P<prefix>[kKMGT])(?P<binary>i?))?B?")


def memory_cap(text: str) -> int:
    """Bytes of an ``ELECTROLOC_MEMORY`` value: a number of bytes (``4e9``), or with a unit (``4G``, ``4 GB``,
    ``4GiB``, ``512M``, ``512MiB``): ``k``, ``M``, ``G``, ``T`` are powers of 1000, ``Ki``, ``Mi``, ``Gi``,
    ``Ti`` powers of 1024.

    Raises
    ------
    ResourceError
        Anything else: a cap that cannot be read is refused, not silently ignored.
    """
    m = _CAP.fullmatch(text.strip())
    if m is None:
        raise ResourceError(f"ELECTROLOC_MEMORY: must be a number of bytes such as 4e9, or with a unit such as "
                            f"4G or 512MiB; got {text[:40]!r}", key="ELECTROLOC_MEMORY")
    power = "KMGT".index(m.group("prefix").upper()) + 1 if m.group("prefix") else 0
    value = float(m.group("number")) * (1024 if m.group("binary") else 1000) ** power
    if not 1 <= value < 2**62:
        raise ResourceError(f"ELECTROLOC_MEMORY: must be at least 1 byte (and below 4.6e18); got {text[:40]!r}",
                            key="ELECTROLOC_MEMORY")
    return int(value)


# ---------------------------------------------------------------------- formatting
def format_bytes(n: float) -> str:
    """``1.5 GiB``, ``340 MiB``."""
    if n >= 2**30:
        return f"{n / 2**30:.1f} GiB"
    return f"{max(n, 0) / 2**20:.0f} MiB"


def format_seconds(s: float) -> str:
    """``40 s``, ``12 min``, ``3.5 h``."""
    if s < 90:
        return f"{s:.0f} s"
    if s < 5400:
        return f"{s / 60:.0f} min"
    return f"{s / 3600:.1f} h"


# ---------------------------------------------------------------------- estimates
def _samples(scenario) -> int:
    return int(scenario.n_steps) + 1


def _channels(names: Iterable[str]) -> int:

    return sum(len(load_sensor(n).channels) for n in names)


def _specs(scenario, names: Iterable[str] | None):
    wanted = None if names is None else set(names)
    return [s for s in scenario.observers if wanted is None or s.name in wanted]


def _simulation(scenario) -> tuple[int, int, float]:
    """Held and transient bytes and seconds of simulating ``scenario`` and writing its tables."""
    T = _samples(scenario)
    m = _channels(scenario.sensors)
    held = T * (SIM_HELD_PER_SAMPLE + SIM_HELD_PER_CHANNEL_SAMPLE * m)
    write = T * (SIM_WRITE_PER_SAMPLE + SIM_WRITE_PER_CHANNEL_SAMPLE * m)
    seconds = T * (SIM_SECONDS_PER_SAMPLE + SIM_SECONDS_PER_CHANNEL_SAMPLE * m)
    return held, write, seconds


def _samples_text(scenario) -> str:
    return f"{_samples(scenario):.3g} samples ({scenario.duration:g} s at dt {scenario.dt:g} s)"


def estimate_simulate(scenarios: Sequence) -> Plan:
    """What ``electroloc simulate`` needs for ``scenarios``."""
    needs = []
    for sc in scenarios:
        held, write, seconds = _simulation(sc)
        needs.append(Need(f"{sc.path}: {_samples_text(sc)}, {len(sc.sensors)} sensor(s)", held, write, seconds,
                          "dt", sc.path, "raise dt or shorten duration"))
    return Plan("simulate", tuple(needs))


def _filtering(T: int, specs: Sequence) -> tuple[int, int, float, int]:
    """Held bytes, transient bytes, seconds and observer runs of running ``specs`` once on ``T`` samples.

    The estimates table of all the observers is built at once; one batch's
    per-sample record at a time.
    """
    held = batch = table = 0
    seconds = 0.0
    for spec in specs:
        n = len(spec.initial_estimates)
        held += T * n * OBS_HELD_PER_RUN_SAMPLE
        table += T * n * OBS_WRITE_PER_RUN_SAMPLE
        batch = max(batch, T * OBS_BATCH_PER_SAMPLE if n > 1 else 0)
        seconds += T * (n * OBS_SECONDS_PER_RUN_SAMPLE + (OBS_SECONDS_PER_BATCH_SAMPLE if n > 1 else 0))
    return held, batch + table, seconds, sum(len(s.initial_estimates) for s in specs)


def estimate_observe(scenarios: Sequence, names: Iterable[str] | None = None) -> Plan:
    """What ``electroloc observe`` (one noise realisation) needs for ``scenarios``."""
    names = None if names is None else list(names)
    needs = []
    for sc in scenarios:
        held, write, seconds = _simulation(sc)
        f_held, f_transient, f_seconds, runs = _filtering(_samples(sc), _specs(sc, names))
        needs.append(Need(f"{sc.path}: {_samples_text(sc)}, {runs} observer run(s)", held + f_held,
                          max(write, f_transient), seconds + f_seconds,
                          "dt", sc.path, "raise dt, shorten duration or list fewer initial_estimates"))
    return Plan("observe", tuple(needs))


def estimate_estimate(log, config, names: Iterable[str] | None = None) -> Plan:
    """What ``electroloc estimate`` needs to run ``config``'s observers (those on the log's sensor, or
    ``names``) on the log already read (``log``, a :class:`~electroloc.logs.Log`)."""
    names = None if names is None else set(names)
    specs = [o for o in config.observers if o.sensor == log.sensor and (names is None or o.name in names)]
    T = len(log.t)
    held, transient, seconds, runs = _filtering(T, specs)
    held += int(log.y.nbytes + 8 * T * 6)  # the log itself: channels, t, inputs, truth
    return Plan("estimate", (Need(f"{log.path}: {T} samples, {runs} observer run(s)", held, transient, seconds,
                                  "observers", str(config.path), "list fewer initial_estimates or split the log"),))


def estimate_montecarlo(scenarios: Sequence, n_runs: int, names: Iterable[str] | None = None,
                        keep_runs: bool = False) -> Plan:
    """What ``electroloc observe --runs N [--keep-runs]`` needs for ``scenarios``."""

    names = None if names is None else list(names)
    N = int(n_runs)
    needs = []
    for sc in scenarios:
        T = _samples(sc)
        held, write, seconds = _simulation(sc)
        specs = _specs(sc, names)
        batches = sum(len(s.initial_estimates) for s in specs)
        widest = max((len(load_sensor(s.sensor).channels) for s in specs), default=0)
        per_sensor = max((sum(len(o.initial_estimates) for o in specs if o.sensor == s.sensor) for s in specs),
                         default=0)
        held += T * batches * MC_SUMMARY_PER_SAMPLE
        transient = T * N * (MC_REALISATION_PER_CHANNEL * widest + MC_FLAGS_PER_RUN_SAMPLE * per_sensor)
        seconds += T * N * batches * MC_SECONDS_PER_RUN_SAMPLE + T * batches * OBS_SECONDS_PER_BATCH_SAMPLE
        if keep_runs:
            held += T * N * batches * MC_KEEP_HELD_PER_RUN_SAMPLE
            transient = max(transient, T * N * batches * MC_KEEP_WRITE_PER_RUN_SAMPLE)
            seconds += T * N * batches * MC_KEEP_SECONDS_PER_RUN_SAMPLE
        needs.append(Need(f"{sc.path}: {N} runs x {batches} observer run(s) x {T:.3g} samples",
                          held, max(write, transient), seconds, "--runs", None,
                          "drop --keep-runs" if keep_runs else "", source=sc.path))
    return Plan("observe --runs", tuple(needs), N,
                lambda n: estimate_montecarlo(scenarios, n, names, keep_runs))


def estimate_observability(scenarios: Sequence, order: int | None = None) -> Plan:
    """What ``electroloc observability [--order N]`` needs for ``scenarios``.

    Memory: per observer and sample the analysis' arrays and table (held),
    and at most one of the Lie matrix's evaluation chunk or one search
    window's grid block and least-squares arrays (transient). Time: the
    pair search, window by window, and building the Lie derivatives (once
    per sensor and order).
    """
    # start-up: `electroloc --help` imports resources (through provenance), and these import numpy
    from .observability.lie import CHUNK
    from .observability.pairs import GRID_BLOCK_BYTES

    needs = []
    built: set[tuple[str, int]] = set()
    for sc in scenarios:
        T = _samples(sc)
        settings = sc.observability
        k = int(order if order is not None else settings.order)
        held, _, seconds = _simulation(sc)  # the true trajectory; no simulation tables are written
        window = max(1, int(round(settings.window / sc.dt)))
        windows = max(0, (T - 1) // window)
        transient = GRID_BLOCK_BYTES
        for spec in sc.observers:
            model = load_sensor(spec.sensor)
            m = len(model.channels)
            symbolic = model.supports("symbolic")
            held += T * OBSERV_HELD_PER_OBSERVER_SAMPLE
            lie = min(T, CHUNK) * (k + 1) * m * 2 * OBSERV_PER_LIE_ENTRY if symbolic else 0
            search = (window + 1) * m * SEARCH_PER_WINDOW_CHANNEL_SAMPLE
            transient = max(transient, GRID_BLOCK_BYTES + max(lie, search))
            seconds += windows * (SEARCH_SECONDS_PER_WINDOW
                                  + window * SEARCH_SECONDS_PER_SAMPLE * settings.search_starts)
            if symbolic and (model.name, k) not in built:
                built.add((model.name, k))
                seconds += LIE_SECONDS.get(k, LIE_SECONDS[max(LIE_SECONDS)])
        needs.append(Need(f"{sc.path}: {_samples_text(sc)}, {len(sc.observers)} observer(s), order {k}, "
                          f"{windows} search window(s) of {window + 1} samples", held, transient, seconds, "dt",
                          sc.path, "raise dt or shorten duration"))
    return Plan("observability", tuple(needs))


def estimate_log(path: str | Path, key: str = "LOG", found: LogSize | None = None) -> Plan:
    """What reading the log ``path`` needs (``estimate``, ``calibrate``), from its size on disk and its cells.

    The cells are counted through the checks the reader makes
    (:func:`electroloc.logs.log_size`): a CSV's lines times its header's
    columns, a Parquet file's values from its data pages (a footer that
    does not match them is refused), so that neither short cells nor a
    lying footer can make the reader need more than sized here.

    Raises
    ------
    ScenarioError
        What the reader would refuse about the file's kind, size or structure (one line).
    """
    # start-up: `electroloc --help` imports resources (through provenance), and these import numpy
    from .logs import log_size

    found = log_size(path) if found is None else found
    size = found.bytes
    if found.parquet:
        need = max(size * LOG_PER_PARQUET_BYTE, found.cells * LOG_PER_PARQUET_CELL)
    else:
        # Short cells (`1,0,0.0033`) cost more per byte than long ones: count the cells too.
        need = max(size * LOG_PER_CSV_BYTE, found.cells * LOG_PER_CSV_CELL)
    return Plan("log", (Need(f"{path}: {format_bytes(size)} on disk", need, 0, size * 1e-7, key, None,
                             "split the log, or use a larger dt when recording"),))


# ----------------------------------------------------------------------- checking
def check(plan: Plan, memory: Memory | EllipsisType | None = ..., fraction: float = USABLE_FRACTION) -> None:
    """Refuse ``plan`` if its peak exceeds ``fraction`` of the memory available.

    Parameters
    ----------
    plan : Plan
    memory : Memory or None
        Default: :func:`available_memory` now. ``None``: nothing is known,
        nothing is refused.

    Raises
    ------
    ResourceError
        One line: the command, the need and what is available, and the key
        of the scenario (or option) that weighs most, with what to do.
    """
    if memory is ...:
        memory = available_memory()
    if memory is None or not plan.needs:
        return
    budget = fraction * memory.bytes
    peak = plan.peak
    if peak <= budget:
        return
    big = plan.largest()
    file, key, hint = big.file, big.key, big.hint
    advice = f"; {hint}" if hint else ""
    if key == "--runs" and plan.resize is not None:
        most = _most_runs(plan, budget)
        if most >= 1:
            advice = f"; use at most about {most} runs" + (f" or {hint}" if hint else "")
        else:  # the scenario itself is too long: name its file and dt
            file, key = big.source, "dt"
            advice = "; even one run does not fit: raise dt or shorten duration"
    where = f"{file}: {key}" if file else key
    text = (f"{where}: {plan.command} would need about {format_bytes(peak)} of memory "
            f"({big.what}), and {format_bytes(memory.bytes)} is available ({memory.source}){advice}")
    raise ResourceError(text, key=key, needed=float(peak), available=float(memory.bytes))


def _most_runs(plan: Plan, budget: float) -> int:
    """The largest run count whose plan fits ``budget`` (0 if none does), by bisection on the plan."""
    lo, hi = 0, plan.runs
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if plan.resize(mid).peak <= budget:  # type: ignore[misc]  # the caller checked resize
            lo = mid
        else:
            hi = mid - 1
    return lo


def note(plan: Plan, threshold: float = 60.0) -> str | None:
    """A line saying how long ``plan`` should take, when that is more than ``threshold`` seconds."""
    if plan.seconds <= threshold:
        return None
    return (f"{plan.command}: about {format_seconds(plan.seconds)} of work expected "
            f"(peak memory about {format_bytes(plan.peak)})")
