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

from pathlib import Path

from .publish import MARKER, OutputClaim, check_out_dir, claim_output, remove_leftovers, staged_output
from .tables import (
    FIGURE_FORMATS,
    FLOAT_FORMAT,
    PARQUET_COMPRESSION,
    PARQUET_COMPRESSION_LEVEL,
    PARQUET_HINT,
    TABLE_FORMATS,
    check_table_format,
    csv_row,
    optional_module,
    write_csv,
    write_table,
)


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
        # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
        from . import plotting
    # start-up: `electroloc --help` imports outputs, and the result modules import numpy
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
        # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
        from . import plotting
    # start-up: `electroloc --help` imports outputs, and the result modules import numpy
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
        # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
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
        # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
        from . import plotting
    # start-up: `electroloc --help` imports outputs, and the result modules import numpy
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
    # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
    from . import plotting

    # start-up: `electroloc --help` imports outputs, and the result modules import numpy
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

    # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
    from . import plotting

    # start-up: `electroloc --help` imports outputs, and the result modules import numpy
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

    # matplotlib only where figures are drawn: --no-figures imports none (tests/test_startup.py)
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
    "FIGURE_FORMATS", "PARQUET_COMPRESSION_LEVEL", "PARQUET_HINT", "optional_module",
    "FLOAT_FORMAT", "MARKER", "csv_row", "OutputClaim", "PARQUET_COMPRESSION", "TABLE_FORMATS", "check_out_dir",
    "check_table_format", "claim_output", "remove_leftovers", "staged_output", "write_csv", "write_montecarlo",
    "write_calibration_outputs", "write_estimation", "write_observability", "write_observations",
    "write_simulations", "write_table", "write_validation",
]
