"""Writing results: CSV tables and atomically published output folders.

Every command writes into a fresh temporary folder beside ``DIR`` and moves
it into place only once everything is written, so a failed run leaves no
partial output and an earlier result stays intact.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import OutputError

#: Float format of every CSV: enough digits for float64 round trips of the
#: physics (currents ~1e-3 A with ~1e-8 A noise), and byte-stable.
FLOAT_FORMAT = "%.12g"


def check_out_dir(out: str | Path, force: bool) -> Path:
    """Refuse an existing non-empty folder unless ``force``; return ``out`` as a Path."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise OutputError(f"{out}: folder exists and is not empty; pass --force to replace it")
    return out


@contextlib.contextmanager
def staged_output(out: str | Path, force: bool = False) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``out`` in one rename.

    Parameters
    ----------
    out : path
        The final output folder.
    force : bool
        Replace an existing non-empty ``out``.

    Raises
    ------
    OutputError
        ``out`` exists, is not empty and ``force`` is false.
    """
    out = check_out_dir(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    os.chmod(stage, 0o755)
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.rmdir(old)
        os.replace(out, old)
    os.replace(stage, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_csv(frame, path: str | Path) -> Path:
    """Write a DataFrame as CSV with the project's fixed float format (byte-stable)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frame.to_csv(path, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
    return path


def write_simulations(simulations, folder: str | Path) -> list[Path]:
    """Write ``simulate``'s outputs for each simulation into ``folder``.

    Per scenario: ``<name>/trajectory.csv``, ``<name>/measurements-<sensor>.csv``
    and ``<name>/path.png``; for all of them, ``paths.png``.
    """
    from . import plotting
    from .simulate import measurements_table, trajectory_table

    folder = Path(folder)
    written = []
    for sim in simulations:
        sub = folder / sim.scenario.name
        written.append(write_csv(trajectory_table(sim.trajectory), sub / "trajectory.csv"))
        for sensor, m in sim.measurements.items():
            written.append(write_csv(measurements_table(sim.trajectory.t, m), sub / f"measurements-{sensor}.csv"))
        written.append(plotting.save(plotting.path_figure(sim), sub / "path.png"))
    written.append(plotting.save(plotting.paths_figure(simulations), folder / "paths.png"))
    return written
