"""Writing results: tables (CSV or Parquet), and atomically published output folders.

Every command writes into a staging folder beside ``OUT`` and swaps it into
place only once everything is written, with a ``run.json`` recording how it
was made; the machinery is in :mod:`electroloc.publish` (re-exported here)
and :mod:`electroloc.provenance`. A failed or interrupted run leaves no
partial output and an earlier result stays intact.

Tables are CSV by default (the golden-file format, byte-stable). The large
per-sample tables can be Parquet instead (:func:`write_table`), through the
optional ``parquet`` extra (pyarrow).
"""

from __future__ import annotations

import csv
import importlib
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .errors import OutputError
from .publish import MARKER, OutputClaim, check_out_dir, claim_output, remove_leftovers, staged_output

#: Float format of every CSV: enough digits for float64 round trips of the
#: physics (currents ~1e-3 A with ~1e-8 A noise), and byte-stable.
FLOAT_FORMAT = "%.12g"

#: Formats figures can be written in (``--figure-format``); png is the default.
FIGURE_FORMATS = ("png", "svg", "pdf")
#: Formats of :func:`write_table`; the first is the default.
TABLE_FORMATS = ("csv", "parquet")
#: Parquet compression: zstd, level 1 (see benchmarks/bench_formats.py:
#: about as fast to write as snappy and a third smaller for these tables).
PARQUET_COMPRESSION = "zstd"
PARQUET_COMPRESSION_LEVEL = 1
PARQUET_HINT = 'pip install "electroloc[parquet]"'


def check_table_format(table_format: str) -> str:
    """Check that ``table_format`` can be written here, before any work; return it.

    Raises
    ------
    OutputError
        An unknown format, or ``parquet`` without pyarrow installed.
    """
    if table_format not in TABLE_FORMATS:
        raise OutputError(f"format: unknown table format {table_format!r}; choose one of {', '.join(TABLE_FORMATS)}")
    if table_format == "parquet":
        _pyarrow()
    return table_format


def optional_module(name: str, purpose: str, hint: str) -> Any:
    """Import ``name`` (a module of an optional dependency, e.g. ``pyarrow.parquet``) for ``purpose``.

    Raises
    ------
    OutputError
        It cannot be imported: the message says how to install it (``hint``),
        and why the import failed when the package is there but broken.
    """
    package = name.partition(".")[0]
    try:
        return importlib.import_module(name)
    except ImportError as exc:
        detail = "" if isinstance(exc, ModuleNotFoundError) and exc.name == package else f" ({exc})"
        raise OutputError(f"{purpose} needs {package}, which is not installed{detail}: {hint}") from None


def _pyarrow():
    pyarrow = optional_module("pyarrow", "format parquet", PARQUET_HINT)
    optional_module("pyarrow.parquet", "format parquet", PARQUET_HINT)
    return pyarrow


def write_table(frame, path_stem: str | Path, table_format: str = "csv", comment: str | None = None) -> Path:
    """Write a DataFrame as ``<path_stem>.csv`` or ``<path_stem>.parquet``; return the path.

    CSV goes through :func:`write_csv` (fixed float format, byte-stable).
    Parquet keeps every column's dtype (float64, int64, strings), with
    :data:`PARQUET_COMPRESSION` compression and no index; ``pandas.read_parquet``
    reads it back equal to ``frame`` (negative zeros become zeros, as in CSV).

    Parameters
    ----------
    frame : pandas.DataFrame
    path_stem : path
        The file's path without its suffix, e.g. ``OUT/slalom/trajectory``.
    table_format : {"csv", "parquet"}

    Raises
    ------
    OutputError
        See :func:`check_table_format`.
    """
    check_table_format(table_format)
    path = Path(f"{path_stem}.{table_format}")
    if table_format == "csv":
        write_csv(frame, path)
        if comment is not None:
            # A first line of metadata (a log's header), '#'-prefixed as readers expect.
            body = path.read_text(encoding="utf-8")
            path.write_text(comment.rstrip("\n") + "\n" + body, encoding="utf-8")
        return path
    pa = _pyarrow()
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    path.parent.mkdir(parents=True, exist_ok=True)
    table = pa.Table.from_pandas(frame, preserve_index=False)
    for i, column in enumerate(table.schema):
        if pa.types.is_floating(column.type):  # -0.0 + 0.0 is 0.0, as in CSV; in Arrow, 5x cheaper than in pandas
            table = table.set_column(i, column, pc.add(table.column(i), 0.0))
    if comment is not None:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"electroloc": comment.encode("utf-8")})
    pq.write_table(table, path, compression=PARQUET_COMPRESSION, compression_level=PARQUET_COMPRESSION_LEVEL)
    return path


def _no_negative_zero(frame):
    floats = frame.select_dtypes(include="float").columns
    if len(floats):
        frame = frame.copy()
        frame[floats] = frame[floats] + 0.0  # -0.0 + 0.0 is 0.0: no "-0" in the tables
    return frame


def csv_row(values: Sequence[Any]) -> str:
    """One line of a table as :func:`write_csv` writes it, for a table written row by row (``electroloc track``).

    Floats with :data:`FLOAT_FORMAT`, ``-0`` as ``0`` and NaN as an empty
    cell; integers as digits; text quoted where the CSV needs it (the
    minimal quoting pandas uses). Ends with a newline.
    """
    cells = []
    for v in values:
        if isinstance(v, float):
            cells.append("" if v != v else FLOAT_FORMAT % (v + 0.0))
        else:
            cells.append(str(v))
    buffer = io.StringIO()
    csv.writer(buffer, lineterminator="\n").writerow(cells)
    return buffer.getvalue()


def write_csv(frame, path: str | Path) -> Path:
    """Write a DataFrame as CSV with the project's fixed float format (byte-stable)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _to_csv(_no_negative_zero(frame), path)
    return path


def _to_csv(frame, path: Path) -> None:
    import numpy as np

    kinds = [frame[c].dtype.kind for c in frame.columns]
    # Floats and integers that float64 holds exactly; pandas writes booleans
    # as True/False and would write a huge integer digit for digit.
    exact = kinds and all(k in "fiu" for k in kinds) and all(
        k == "f" or not len(frame) or int(np.abs(frame[c].to_numpy()).max()) < 2**53
        for c, k in zip(frame.columns, kinds)
    )
    values = frame.to_numpy(dtype=np.float64) if exact else None
    if values is None or not np.isfinite(values).all():
        frame.to_csv(path, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
        return
    # All-numeric and finite (the simulator's long tables): format whole rows
    # with one %-operation each, about 3 times faster than pandas' per-value
    # calls and byte-identical to its output (the tests check that).
    row = ",".join(FLOAT_FORMAT if k == "f" else "%d" for k in kinds)
    with open(path, "w", encoding="utf-8", newline="\n") as fh:
        fh.write(",".join(map(str, frame.columns)) + "\n")
        step = 65536
        for start in range(0, len(values), step):
            chunk = values[start:start + step]
            fh.write("".join(row % tuple(r) + "\n" for r in chunk.tolist()))


def write_simulations(simulations, folder: str | Path, figure_format: str = "png",
                      table_format: str = "csv", figures: bool = True) -> list[Path]:
    """Write ``simulate``'s outputs for each simulation into ``folder``.

    Per scenario: ``<name>/trajectory.csv``, ``<name>/measurements-<sensor>.csv``
    (``.parquet`` for both with ``table_format="parquet"``), ``<name>/log-<sensor>.csv``
    (the log format of ``electroloc estimate``, docs/logs.md) and
    ``<name>/path.<figure_format>``; for all of them, ``paths.<figure_format>``.
    With ``figures=False`` no figure is drawn (nor matplotlib imported).
    """
    if figures:
        from . import plotting
    from .logs import write_log
    from .simulate import measurements_table, trajectory_table

    folder = Path(folder)
    written = []
    for sim in simulations:
        sub = folder / sim.scenario.name
        written.append(write_table(trajectory_table(sim.trajectory, sim), sub / "trajectory", table_format))
        for sensor, m in sim.measurements.items():
            written.append(write_table(measurements_table(sim.trajectory.t, m), sub / f"measurements-{sensor}",
                                       table_format))
            written.append(write_log(sim.log(sensor), sub / f"log-{sensor}", table_format))
        if figures:
            written.append(plotting.save(plotting.path_figure(sim), sub / f"path.{figure_format}"))
    if figures:
        written.append(plotting.save(plotting.paths_figure(simulations), folder / f"paths.{figure_format}"))
    return written


def write_observations(observations, folder: str | Path, figure_format: str = "png",
                       figures: bool = True) -> list[Path]:
    """Write ``observe``'s outputs for each observation into ``folder``.

    Per scenario: ``<name>/estimates.csv`` and ``<name>/estimates.<figure_format>``
    (Figs. 9-11); for all of them ``table2.csv``, ``table2.md`` (beside the
    paper's values) and ``paths.<figure_format>`` (the end of each path, with
    where each run placed the wall). With ``figures=False`` no figure is drawn.
    """
    if figures:
        from . import plotting
    from .observe import estimates_table, table2, table2_markdown

    folder = Path(folder)
    written = []
    for obs in observations:
        sub = folder / obs.scenario.name
        written.append(write_csv(estimates_table(obs), sub / "estimates.csv"))
        if figures:
            written.append(plotting.save(plotting.estimates_figure(obs), sub / f"estimates.{figure_format}"))
    table = table2(observations)
    written.append(write_csv(table, folder / "table2.csv"))
    md = folder / "table2.md"
    md.write_text(table2_markdown(table, observations), encoding="utf-8")
    written.append(md)
    if figures:
        written.append(plotting.save(plotting.final_walls_figure(observations), folder / f"paths.{figure_format}"))
    return written


def write_observability(results, folder: str | Path, figure_format: str = "png",
                        figures: bool = True) -> list[Path]:
    """Write ``observability``'s outputs for each analysed scenario into ``folder``.

    Per scenario: ``<name>/observability.csv`` (rank, singular values and
    Fisher information at every sample), ``<name>/indistinguishable.csv``
    (one row per pair), ``<name>/observability.<figure_format>`` and
    ``<name>/indistinguishable.<figure_format>`` (Fig. 12); for all of
    them, ``observability_summary.csv``.

    Parameters
    ----------
    results : sequence of electroloc.observability.ObservabilityResult
    folder : path
    figure_format : {"png", "svg", "pdf"}
    figures : bool
        Draw the figures (``False``: tables only, and matplotlib is not imported).
    """
    import pandas as pd

    if figures:
        from . import plotting

    folder = Path(folder)
    written = []
    for result in results:
        sub = folder / result.scenario.name
        written.append(write_csv(result.table(), sub / "observability.csv"))
        written.append(write_csv(result.pairs_table(), sub / "indistinguishable.csv"))
        if figures:
            written.append(plotting.save(plotting.observability_figure(result), sub / f"observability.{figure_format}"))
            written.append(plotting.save(plotting.indistinguishable_figure(result),
                                         sub / f"indistinguishable.{figure_format}"))
    summary = pd.concat([r.summary() for r in results], ignore_index=True)
    written.append(write_csv(summary, folder / "observability_summary.csv"))
    return written


def write_montecarlo(studies, folder: str | Path, keep_runs: bool = False, figure_format: str = "png",
                     table_format: str = "csv", figures: bool = True) -> list[Path]:
    """Write ``observe --runs``'s outputs for each Monte Carlo study into ``folder``.

    Per scenario: ``<name>/montecarlo.csv`` (one row per run),
    ``<name>/consistency.csv`` (one row per sample and observer and initial
    estimate), ``<name>/rmse.<figure_format>`` (RMSE bands beside the PCRB) and
    ``<name>/anees.<figure_format>`` (ANEES in its chi-square band), and with
    ``keep_runs`` ``<name>/runs.csv`` (every run at every sample;
    ``runs.parquet`` with ``table_format="parquet"``); for all of them
    ``table2_mc.csv``. With ``figures=False`` no figure is drawn.
    """
    if figures:
        from . import plotting
    from .montecarlo import consistency_table, montecarlo_table, runs_table, table2_mc

    folder = Path(folder)
    written = []
    for study in studies:
        sub = folder / study.scenario.name
        written.append(write_csv(montecarlo_table(study), sub / "montecarlo.csv"))
        written.append(write_csv(consistency_table(study), sub / "consistency.csv"))
        if keep_runs:
            written.append(write_table(runs_table(study), sub / "runs", table_format))
        if figures:
            written.append(plotting.save(plotting.rmse_figure(study), sub / f"rmse.{figure_format}"))
            written.append(plotting.save(plotting.anees_figure(study), sub / f"anees.{figure_format}"))
    written.append(write_csv(table2_mc(studies), folder / "table2_mc.csv"))
    return written



def write_estimation(estimation, folder: str | Path, figure_format: str = "png") -> list[Path]:
    """Write ``estimate``'s outputs into ``folder``.

    ``estimates.csv`` and ``estimates.<figure_format>`` (+-2 sigma bands);
    with truth columns in the log also ``table2.csv``, ``table2.md``,
    ``errors.csv`` and ``summary.csv``.
    """
    from . import plotting
    from .estimate import errors_table, estimates_table, summary_table
    from .observe import table2, table2_markdown

    folder = Path(folder)
    written = [write_csv(estimates_table([estimation]), folder / "estimates.csv")]
    written.append(plotting.save(plotting.estimates_figure(estimation), folder / f"estimates.{figure_format}"))
    if estimation.log.has_truth:
        table = table2([estimation])
        written.append(write_csv(table, folder / "table2.csv"))
        md = folder / "table2.md"
        md.write_text(table2_markdown(table, [estimation]), encoding="utf-8")
        written.append(md)
        written.append(write_csv(errors_table(estimation), folder / "errors.csv"))
        written.append(write_csv(summary_table(estimation), folder / "summary.csv"))
    return written


def write_calibration_outputs(calibration, folder: str | Path, figure_format: str = "png") -> list[Path]:
    """Write ``calibrate``'s outputs: ``calibration.yaml``, ``calibration.csv``, ``residuals.csv`` and the figure."""
    import pandas as pd

    from . import plotting
    from .calibration import write_calibration

    folder = Path(folder)
    written = [write_calibration(calibration, folder / "calibration.yaml")]
    written.append(write_csv(calibration.to_frame(), folder / "calibration.csv"))
    cols = {"t": calibration.t, "d": calibration.d}
    cols.update({f"{c}_residual_sigmas": calibration.residuals[:, j] for j, c in enumerate(calibration.channels)})
    written.append(write_csv(pd.DataFrame(cols), folder / "residuals.csv"))
    written.append(plotting.save(plotting.calibration_figure(calibration), folder / f"residuals.{figure_format}"))
    return written


def write_validation(maps, along, folder: str | Path, figure_format: str = "png") -> list[Path]:
    """Write ``validate``'s outputs: error maps (CSV and figure), the summary, and errors along trajectories."""
    import pandas as pd

    from . import plotting

    folder = Path(folder)
    written = []
    summaries = []
    seen: dict[str, int] = {}
    for emap in maps:
        stem = f"error_map-{emap.model}-vs-{emap.reference}"
        # The same pair at another parameter set (two scenarios) gets its own files, numbered in order.
        seen[stem] = seen.get(stem, 0) + 1
        if seen[stem] > 1:
            stem = f"{stem}-{seen[stem]}"
        written.append(write_csv(emap.to_frame(), folder / f"{stem}.csv"))
        written.append(plotting.save(plotting.error_map_figure(emap), folder / f"{stem}.{figure_format}"))
        summaries.append(emap.summary().assign(error_map=f"{stem}.csv"))
    written.append(write_csv(pd.concat(summaries, ignore_index=True), folder / "summary.csv"))
    for tr in along:
        stem = folder / tr.scenario / f"along-{tr.sensor}"
        written.append(write_csv(tr.to_frame(), Path(f"{stem}.csv")))
        written.append(plotting.save(plotting.along_figure(tr), Path(f"{stem}.{figure_format}")))
    return written

__all__ = [
    "FLOAT_FORMAT", "MARKER", "csv_row", "OutputClaim", "PARQUET_COMPRESSION", "TABLE_FORMATS", "check_out_dir",
    "check_table_format", "claim_output", "remove_leftovers", "staged_output", "write_csv", "write_montecarlo",
    "write_calibration_outputs", "write_estimation", "write_observability", "write_observations",
    "write_simulations", "write_table", "write_validation",
]
