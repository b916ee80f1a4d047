"""Publishing an output folder: one writer at a time, old-or-new at every instant, nothing left behind.

The layout, beside ``OUT`` in its parent folder (see docs/outputs.md):

``OUT/``
    An ordinary folder: the complete result of one run, with
    ``.electroloc-output`` (the marker that lets ``--force`` replace it)
    and ``run.json`` (provenance).
``.OUT.lock``
    Exists while a run writes ``OUT``; it holds an exclusive ``flock`` and
    the writer's pid. The kernel drops the lock when its holder dies, even
    by SIGKILL, so a stale file never blocks a later run.
``.OUT.tmp-XXXXXXXX/``
    The staging folder a run writes into. After the swap it briefly holds
    the earlier result, which is then deleted.
``.OUT.old-XXXXXXXX/``
    Only where the file system cannot exchange two folders atomically: the
    earlier result, moved aside for the instant between two renames.

The swap is ``renameat2(stage, OUT, RENAME_EXCHANGE)`` (Linux 3.15+, on
ext4, xfs, btrfs, tmpfs and others): one system call that exchanges the two
folders, so a reader opening ``OUT/...`` sees either the old or the new
result at every instant, never neither. Where that call is refused the
fallback is two renames with the termination signals held back between
them; only SIGKILL or a crash can then land in between, and the next run
puts the old result back. A first publish (no ``OUT`` yet) is one rename.

Every run into a parent first looks for leftovers there: staging folders
and moved-aside results whose lock is free (so their run is dead). It puts
a moved-aside result back where ``OUT`` is missing and removes the rest,
and reports each through ``report``; a folder that matches the names but
lacks the marker is named, not touched.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import signal
import stat
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import OutputError
from .interrupts import Interrupted, shielded

try:  # POSIX; elsewhere runs are not locked against each other
    import fcntl
except ImportError:  # pragma: no cover
    fcntl = None  # type: ignore[assignment]

#: Written into every output folder, so that --force replaces only folders
#: electroloc wrote (never, say, a home folder named by mistake).
MARKER = ".electroloc-output"
#: How long a run waits for another to release ``.OUT.lock`` before giving
#: up (s): long enough to outlast a run that is only removing leftovers.
LOCK_WAIT = 2.0

_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?P<kind>tmp|old)-(?P<id>[a-z0-9_]{8})$")
_AT_FDCWD = -100
_RENAME_NOREPLACE = 1
_RENAME_EXCHANGE = 2

Report = Callable[[str], None]


# ----------------------------------------------------------------- checks
def check_out_dir(out: str | Path, force: bool) -> Path:
    """Check that ``out`` can be (re)placed, before any work is done; return it as a Path.

    Refused: an existing non-empty folder without ``force``, or with
    ``force`` one that electroloc did not write (it has no :data:`MARKER`
    file); something that is not a folder; the current folder or one
    containing it (replacing it would pull the ground from under the run);
    a path whose nearest existing parent is not a writable folder, or that
    cannot be looked at (a parent without search permission).

    Raises
    ------
    OutputError
    """
    out = Path(out)
    try:
        return _check_out_dir(out, force)
    except PermissionError as exc:
        where = _unsearchable(out)
        if where is not None:
            raise OutputError(f"{out}: cannot look inside {where}: permission denied") from None
        raise OutputError(f"{out}: cannot be inspected: {exc.strerror or exc}") from None
    except OSError as exc:
        raise OutputError(f"{out}: cannot be inspected: {exc.strerror or exc}") from None


def _check_out_dir(out: Path, force: bool) -> Path:
    here = Path.cwd().resolve()
    target = out.resolve()
    if target == here or target in here.parents:
        raise OutputError(f"{out}: is the current folder or contains it; name a new subfolder, e.g. results/")
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise OutputError(f"{out}: folder exists and is not empty; pass --force to replace it")
        if not (out / MARKER).is_file():
            raise OutputError(f"{out}: folder is not empty and was not written by electroloc (no {MARKER} in it); "
                              "refusing to replace it even with --force")
    parent = target.parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise OutputError(f"{out}: cannot be created: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{out}: cannot be created: no write permission in {parent}")
    return out


def _unsearchable(out: Path) -> Path | None:
    """The first ancestor of ``out`` that may not be searched, if any."""
    path = Path(os.path.abspath(out))
    for folder in reversed(path.parents):
        if os.path.isdir(folder) and not os.access(folder, os.X_OK):
            return folder
    return None


def _inside(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


# ------------------------------------------------------------------ locks
def _lock_path(target: Path) -> Path:
    return target.parent / f".{target.name}.lock"


def _try_lock(path: Path) -> int | None:
    """An fd holding an exclusive flock on ``path``, or None if another process holds it."""
    if fcntl is None:  # pragma: no cover
        return os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    while True:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return None
        except BaseException:
            os.close(fd)
            raise
        # The holder we waited for removes the file before it lets go; a lock
        # on that unlinked file would guard nothing, so start again.
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return fd
        os.close(fd)


def _release_lock(path: Path, fd: int) -> None:
    with contextlib.suppress(OSError):
        os.unlink(path)  # while still holding it: see _try_lock
    with contextlib.suppress(OSError):
        os.close(fd)


def _holder(path: Path) -> str:
    try:
        pid = path.read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError):
        return ""
    return f" (pid {pid})" if pid.isdigit() else ""


# --------------------------------------------------------------- leftovers
def _is_ours(path: str) -> bool:
    """A staging or moved-aside folder electroloc made: a real folder that has the marker, or is empty."""
    if os.path.islink(path) or not os.path.isdir(path):
        return False
    try:
        return os.path.isfile(os.path.join(path, MARKER)) or not os.listdir(path)
    except OSError:
        return False


def _size(path: str) -> int:
    total = 0
    for root, _dirs, files in os.walk(path):
        for name in files:
            with contextlib.suppress(OSError):
                total += os.lstat(os.path.join(root, name)).st_size
    return total


def _megabytes(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 100_000 else f"{n / 1e3:.0f} kB"


def _clean_name(parent: Path, name: str, found: list[tuple[str, str, float]], report: Report) -> None:
    """Recover and remove the leftovers of runs into ``parent/name``; the caller holds its lock."""
    final = parent / name
    olds = sorted((f for f in found if f[1] == "old"), key=lambda f: f[2], reverse=True)
    rest = [f for f in found if f[1] == "tmp"]
    if olds and not os.path.lexists(final) and _is_ours(olds[0][0]):
        try:
            os.rename(olds[0][0], final)
            report(f"restored {final} from {os.path.basename(olds[0][0])}: a run was killed while replacing it")
            olds = olds[1:]
        except OSError as exc:
            report(f"could not restore {final} from {olds[0][0]}: {exc.strerror or exc}")
    for path, _kind, _ in rest + olds:
        if not _is_ours(path):
            report(f"left {path} alone: it is named like an electroloc staging folder but has no {MARKER}")
            continue
        size = _size(path)
        try:
            shutil.rmtree(path)
        except OSError as exc:
            report(f"could not remove {path}, left by an interrupted run: {exc.strerror or exc}")
            continue
        report(f"removed {path} ({_megabytes(size)}), left by an interrupted run")


def remove_leftovers(parent: str | Path, report: Report | None = None, *, held: str | None = None) -> None:
    """Find what killed runs left in ``parent``; put back moved-aside results, remove the rest.

    Only the leftovers of names whose lock is free are touched (a live run
    holds its lock). ``held`` is a name whose lock the caller already holds.

    Parameters
    ----------
    parent : path
    report : callable, optional
        Receives one line per folder restored, removed or left alone.
    held : str, optional
    """
    report = report or (lambda line: None)
    parent = Path(parent)
    try:
        entries = list(os.scandir(parent))
    except OSError:
        return
    groups: dict[str, list[tuple[str, str, float]]] = {}
    for entry in entries:
        m = _LEFTOVER.match(entry.name)
        if m is None:
            continue
        with contextlib.suppress(OSError):
            groups.setdefault(m["name"], []).append((entry.path, m["kind"], entry.stat(follow_symlinks=False).st_mtime))
    for name, found in sorted(groups.items()):
        if name == held:
            _clean_name(parent, name, found, report)
            continue
        lock = parent / f".{name}.lock"
        try:
            fd = _try_lock(lock)
        except OSError:
            continue
        if fd is None:
            continue  # a live run's staging folder, not a leftover
        try:
            _clean_name(parent, name, found, report)
        finally:
            _release_lock(lock, fd)


# ------------------------------------------------------------------- swap
class _Unsupported(Exception):
    """The platform or file system cannot rename with flags."""


_renameat2_fn: Any = None


def _renameat2(src: Path, dst: Path, flags: int) -> None:
    global _renameat2_fn
    if os.environ.get("ELECTROLOC_TEST_NO_EXCHANGE"):  # test hook: exercise the fallback
        raise _Unsupported
    if _renameat2_fn is None:
        try:
            _renameat2_fn = ctypes.CDLL(None, use_errno=True).renameat2
            _renameat2_fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
            _renameat2_fn.restype = ctypes.c_int
        except (AttributeError, OSError, TypeError):
            _renameat2_fn = False
    if _renameat2_fn is False:
        raise _Unsupported
    if _renameat2_fn(_AT_FDCWD, os.fsencode(src), _AT_FDCWD, os.fsencode(dst), flags) == 0:
        return
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, getattr(errno, "ENOTSUP", errno.EOPNOTSUPP)):
        raise _Unsupported
    raise OSError(err, os.strerror(err), str(src), None, str(dst))


def _pause(point: str) -> None:
    """Test hook: ``ELECTROLOC_TEST_PAUSE=<point>=<file>`` stops here until ``<file>.go`` exists (60 s at most).

    It writes the pid into ``<file>`` first, so a test knows when to send a
    signal into a publishing window that is otherwise microseconds wide.
    """
    spec = os.environ.get("ELECTROLOC_TEST_PAUSE")
    if not spec:
        return
    name, _, flag = spec.partition("=")
    if name != point or not flag:
        return
    Path(flag).write_text(f"{os.getpid()}\n", encoding="ascii")
    go = Path(flag + ".go")
    deadline = time.monotonic() + 60.0
    while not go.exists() and time.monotonic() < deadline:
        time.sleep(0.02)


def _swap(stage: Path, target: Path) -> Path | None:
    """Put ``stage`` at ``target``; return the folder now holding the earlier result (to delete), if any."""
    if not os.path.lexists(target):
        # A FileExistsError here means something that ignores the lock created
        # OUT meanwhile: never exchange with a folder nobody checked.
        try:
            _renameat2(stage, target, _RENAME_NOREPLACE)
        except _Unsupported:
            os.rename(stage, target)
        return None
    try:
        _renameat2(stage, target, _RENAME_EXCHANGE)
        return stage
    except _Unsupported:
        pass
    old = target.parent / f".{target.name}.old-{stage.name.rsplit('-', 1)[-1]}"
    os.rename(target, old)
    _pause("moved-aside")
    try:
        os.rename(stage, target)
    except OSError:
        os.rename(old, target)  # put the earlier result back
        raise
    return old


def _remove(folder: Path | None) -> None:
    if folder is not None:
        shutil.rmtree(folder, ignore_errors=True)


def _discard(folder: Path) -> None:
    """Remove a staging folder, without letting a second Ctrl-C cut the removal short."""
    with shielded():
        shutil.rmtree(folder, ignore_errors=True)


# ------------------------------------------------------------------ claims
@dataclass
class OutputClaim:
    """The right to write one output folder, from the first check to the publish.

    Made by :func:`claim_output`; holds ``.OUT.lock``. Inputs added with
    :meth:`add_inputs` are read and hashed at once (so the record shows what
    the run read, even if a file changes later), those given to
    :meth:`guard` when the results are published; all are checked against
    ``OUT``: ``--force`` must never delete an input of the run it serves.

    Attributes
    ----------
    out : Path
        As given.
    target : Path
        Resolved.
    force : bool
    started_utc : str
    snapshots : list of electroloc.provenance.Snapshot
    pending : list of electroloc.provenance.InputFile
        Guarded, not read yet.
    published : bool
        The new result is in place.
    existed : str or None
        What ``OUT`` was when the claim was made: ``"results"`` (a
        non-empty folder), ``"empty"`` (an empty folder) or None (absent).
    seen : dict
        Path as given -> the file's identity (device, inode, size,
        modification and change times) when it was guarded, before the run
        read it: a file recorded later must still be that one, unchanged.
    """

    out: Path
    target: Path
    force: bool
    started_utc: str
    snapshots: list = field(default_factory=list)
    pending: list = field(default_factory=list)
    published: bool = False
    existed: str | None = None
    seen: dict = field(default_factory=dict)

    def guard(self, inputs: Iterable[Any]) -> None:
        """Note input files to record when publishing, refusing any that lies inside ``OUT``; read nothing yet.

        (A file that does not exist is left for its reader to report.)

        Raises
        ------
        OutputError
        """
        # start-up: `electroloc --help` imports publish (through outputs); provenance is needed only once a run writes
        from .provenance import InputFile, identity

        items = [i if isinstance(i, InputFile) else InputFile(i) for i in inputs]
        for item in items:  # before anything reads it: the record must hold what the run read
            found = identity(item.path)
            if found is not None:
                self.seen.setdefault(os.fspath(item.path), found)
        self.pending.extend(items)
        self._refuse_inside((Path(i.path).resolve(), i) for i in items)

    def add_inputs(self, inputs: Iterable[Any]) -> None:
        """Read and record more input files now, refusing any that lies inside ``OUT``.

        Raises
        ------
        OutputError
        """
        # start-up: `electroloc --help` imports publish (through outputs); provenance is needed only once a run writes
        from .provenance import snapshots

        self.snapshots = snapshots([*self.snapshots, *inputs], self.seen)
        self.check_inputs()

    def add_snapshot(self, snap: Any) -> None:
        """Record an input already read (an :class:`~electroloc.provenance.Snapshot`), in place of its guarded entry.

        The bytes the run used are recorded, not the file's content when
        the results are published.

        Raises
        ------
        OutputError
        """
        # start-up: `electroloc --help` imports publish (through outputs); provenance is needed only once a run writes
        from .provenance import snapshots

        self.pending = [i for i in self.pending if os.fspath(i.path) != os.fspath(snap.input.path)]
        self.snapshots = snapshots([*self.snapshots, snap])
        self.check_inputs()

    def check_inputs(self) -> None:
        """Refuse to go on if ``OUT`` holds an input of this run (replacing ``OUT`` would delete it).

        Raises
        ------
        OutputError
        """
        self._refuse_inside((snap.resolved, snap.input) for snap in self.snapshots)

    def _refuse_inside(self, items) -> None:
        for resolved, item in items:
            if _inside(resolved, self.target):
                raise OutputError(
                    f"{self.out}: holds {item.path}, an input of this run ({item.role}); "
                    f"replacing {self.out} would delete it: move it out of {self.out} or choose another --out"
                )

    def state(self) -> str:
        """What ``OUT`` holds now, in words, for a message."""
        if self.published:
            return f"{self.out} holds the new results"
        if self.existed == "results":
            return f"{self.out} left as it was (the earlier results)"
        if self.existed == "empty":
            return f"{self.out} left as it was (empty)"
        return f"{self.out} not created"

    @contextlib.contextmanager
    def stage(self, provenance: Mapping[str, Any] | None = None) -> Iterator[Path]:
        """Yield a staging folder; when the block ends, record the run and publish it in one swap.

        Parameters
        ----------
        provenance : mapping, optional
            Fields of run.json: ``command``, ``params``, ``seeds``, and any
            others (passed as ``extra`` to
            :func:`electroloc.provenance.run_record`).

        Raises
        ------
        OutputError
            The file system refused a step; ``OUT`` is left as it was.
        Interrupted
            A termination signal arrived. With ``published`` set, it
            arrived during the final swap, which was completed.
        """
        # start-up: `electroloc --help` imports publish (through outputs); provenance is needed only once a run writes
        from .provenance import run_record, write_run_record

        out, target = self.out, self.target
        try:
            stage = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=target.parent))
            made = os.lstat(stage)
            os.chmod(stage, 0o755)
            (stage / MARKER).write_text("written by electroloc; `--force` may replace this folder\n", encoding="utf-8")
        except OSError as exc:
            raise OutputError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
        try:
            yield stage
            self.add_inputs(self.pending)  # those only guarded so far (read now, once each)
            fields = dict(provenance or {})
            named = {k: fields.pop(k) for k in ("command", "params", "seeds") if k in fields}
            write_run_record(stage, run_record(self.snapshots, started_utc=self.started_utc, extra=fields, **named))
            self.check_inputs()
            check_out_dir(out, self.force)  # again: someone may have put files into OUT during the run
            _pause("staged")
            self._check_stage(stage, made)
        except OSError as exc:  # (OutputError is not an OSError: it passes to the clause below)
            _discard(stage)
            raise OutputError(f"{out}: cannot write the results: {exc.strerror or exc}; {self.state()}") from None
        except BaseException:
            _discard(stage)
            raise
        self._publish(stage)

    def _check_stage(self, stage: Path, made: os.stat_result) -> None:
        """Refuse to publish a staging folder that is not the one made for this run, whole.

        A staging folder deleted while the results were written can come
        back empty: a writer that makes its subfolder makes the missing
        parents too. The folder must still be the same one (device and
        inode) and hold the marker written first.

        Raises
        ------
        OutputError
        """
        try:
            now = os.lstat(stage)
            same = (stat.S_ISDIR(now.st_mode) and (now.st_dev, now.st_ino) == (made.st_dev, made.st_ino)
                    and os.path.isfile(stage / MARKER))
        except OSError:
            same = False
        if not same:
            raise OutputError(f"{self.out}: the staging folder {stage.name} was removed or replaced while the "
                              f"results were written, so some would be missing; {self.state()}")

    def _publish(self, stage: Path) -> None:
        with shielded() as caught:
            if caught:  # arrived after the last file was written: stop, as asked
                shutil.rmtree(stage, ignore_errors=True)
                raise Interrupted(caught[0])
            try:
                old = _swap(stage, self.target)
            except OSError as exc:
                shutil.rmtree(stage, ignore_errors=True)
                raise OutputError(f"{self.out}: cannot publish the results: {exc.strerror or exc}; "
                                  f"{self.state()}") from None
            self.published = True
            _pause("published")
        if caught:
            with shielded():
                _remove(old)
            raise Interrupted(caught[0], published=self.out)
        try:
            _remove(old)  # not shielded: a large earlier result may take a while, and Ctrl-C should stop it
        except KeyboardInterrupt as exc:  # what is left of it is a leftover, which the next run removes
            raise Interrupted(getattr(exc, "signum", signal.SIGINT), published=self.out) from None


#: Claims this process holds, by resolved target: a nested claim of the same
#: folder reuses the outer one (flock would refuse a second lock here).
_HELD: dict[Path, OutputClaim] = {}


def _missing_parents(folder: Path) -> list[Path]:
    missing = []
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    return missing[::-1]


@contextlib.contextmanager
def claim_output(
    out: str | Path,
    force: bool = False,
    inputs: Iterable[Any] = (),
    report: Report | None = None,
) -> Iterator[OutputClaim]:
    """Check ``out``, lock it against other runs, and clear what killed runs left beside it.

    Use it around a whole command, so that a second run into the same
    folder is refused before it does any work; :func:`staged_output` (or
    :meth:`OutputClaim.stage`) then publishes. Nested claims of the same
    folder in one process share the outer claim.

    Parameters
    ----------
    out : path
    force : bool
        Allow replacing an existing non-empty folder that electroloc wrote.
    inputs : iterable of InputFile or path
        The run's input files known so far (:meth:`OutputClaim.add_inputs` adds more).
    report : callable, optional
        Receives one line per leftover restored, removed or left alone.

    Raises
    ------
    OutputError
        See :func:`check_out_dir`; another run holds the lock; an input lies inside ``out``.
    """
    # start-up: `electroloc --help` imports publish (through outputs); provenance is needed only once a run writes
    from .provenance import utc_now

    report = report or (lambda line: None)
    out = check_out_dir(out, force)
    target = out.resolve()
    held = _HELD.get(target)
    if held is not None:
        held.guard(inputs)
        yield held
        return
    created = _missing_parents(target.parent)
    claim = OutputClaim(out, target, force, utc_now())
    try:
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            lock = _lock_path(target)
            deadline = time.monotonic() + LOCK_WAIT
            while (fd := _try_lock(lock)) is None and time.monotonic() < deadline:
                time.sleep(0.05)
        except OSError as exc:
            raise OutputError(f"{out}: cannot create the output folder: {exc.strerror or exc}") from None
        if fd is None:
            raise OutputError(f"{out}: another electroloc run{_holder(lock)} is writing it; "
                              "wait for it to finish or choose another --out")
        _HELD[target] = claim
        try:
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode("ascii"))
            remove_leftovers(target.parent, report, held=target.name)
            check_out_dir(out, force)  # again: a moved-aside result may have been put back
            if os.path.isdir(target):
                with os.scandir(target) as entries:
                    claim.existed = "results" if any(entries) else "empty"
            claim.guard(inputs)
            yield claim
        finally:
            del _HELD[target]
            _release_lock(lock, fd)
    finally:
        if not claim.published:
            for folder in reversed(created):  # "bad input writes nothing": not even the parents
                with contextlib.suppress(OSError):
                    folder.rmdir()


@contextlib.contextmanager
def staged_output(
    out: str | Path,
    force: bool = False,
    inputs: Iterable[Any] = (),
    *,
    provenance: Mapping[str, Any] | None = None,
    report: Report | None = None,
) -> Iterator[Path]:
    """Yield a staging folder; on success it replaces ``out`` atomically, with a run.json.

    The staging folder sits beside ``out`` (same file system). If anything
    fails, it is removed and an earlier ``out`` is left as it was. If the
    process already holds a claim on ``out`` (:func:`claim_output`), it is
    used; otherwise one is made for the duration of the block.

    Parameters
    ----------
    out : path
        The final output folder.
    force : bool
        Replace an existing non-empty ``out`` that electroloc wrote.
    inputs : iterable of InputFile or path
        The run's input files: recorded in run.json (content and SHA-256),
        and ``out`` is not replaced if one of them lies inside it.
    provenance : mapping, optional
        More fields of run.json (see :meth:`OutputClaim.stage`).
    report : callable, optional
        See :func:`claim_output`.

    Raises
    ------
    OutputError
        See :func:`claim_output`; or the file system refused a step.
    Interrupted
        See :meth:`OutputClaim.stage`.
    """
    with claim_output(out, force, inputs, report) as claim, claim.stage(provenance) as stage:
        yield stage


__all__ = ["LOCK_WAIT", "MARKER", "OutputClaim", "check_out_dir", "claim_output", "remove_leftovers", "staged_output"]
