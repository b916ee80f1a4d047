"""The ``electroloc`` command line: thin commands over the pipeline stages.

This is the only module that knows about exit codes. Any
:class:`~electroloc.errors.ElectrolocError` becomes one line on stderr and
exit status 2 (``--debug`` shows the traceback instead). Heavy modules are
imported inside the commands, so ``electroloc --help`` answers at once.
"""

from __future__ import annotations

import os
import signal
from pathlib import Path

import click

from .errors import ElectrolocError, shown
from .interrupts import Interrupted, signals_as_exceptions
from .outputs import FIGURE_FORMATS
from .progress import ProgressBar


class _Group(click.Group):
    """A click group that turns electroloc's errors into one line and exit 2, and signals into a true account.

    SIGINT, SIGTERM and SIGHUP stop a command through
    :class:`~electroloc.interrupts.Interrupted`; the message says what
    ``--out`` holds and the exit status is 128 + the signal's number, or 0
    when the signal came during the final swap and the new results are in
    place.
    """

    def invoke(self, ctx: click.Context):
        try:
            with signals_as_exceptions():
                return super().invoke(ctx)
        except KeyboardInterrupt as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            _interrupted(ctx, exc)
        except ElectrolocError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"electroloc: error: {exc}", err=True)
            ctx.exit(2)
        except MemoryError:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            command = ctx.meta.get(_RERUN_COMMAND) or ctx.invoked_subcommand or ""  # rerun: the command replayed
            hint = _OOM_HINTS.get(command, "a shorter duration or a larger dt")
            click.echo(f"electroloc: error: out of memory (memory was taken by others after the work was sized, "
                       f"or the estimate fell short); free memory, or use {hint} (docs/limits.md)", err=True)
            ctx.exit(2)


#: ctx.meta key: the command ``rerun`` is replaying (for the out-of-memory hint).
_RERUN_COMMAND = "electroloc.rerun_command"
#: What makes each command's work smaller, for the out-of-memory message.
_OOM_HINTS = {
    "observe": "fewer --runs, a shorter duration or a larger dt",
    "estimate": "a shorter log or fewer initial_estimates",
    "calibrate": "a shorter log",
    "observability": "a larger dt, a shorter duration or a smaller observability.window",
    "sweep": "a smaller chunk or fewer --workers",
}


def _progress(message: str) -> None:
    click.echo(message, err=True)


def _interrupted(ctx: click.Context, exc: KeyboardInterrupt) -> None:
    """Say what a termination signal left on disk, and exit accordingly."""
    signum = getattr(exc, "signum", signal.SIGINT)
    name = Interrupted(signum).name
    published = getattr(exc, "published", None)
    if published is not None:
        click.echo(f"electroloc: wrote {published}; {name} arrived during the final swap, "
                   "after the results were complete", err=True)
        ctx.exit(0)
    claim = ctx.meta.get(_CLAIM)
    where = f"; {claim.state()}" if claim is not None else ""
    click.echo(f"electroloc: interrupted by {name}{where}", err=True)
    ctx.exit(128 + signum)


_CLAIM = "electroloc.claim"


def _claim_out(out: Path, force: bool, scenarios=(), inputs=()) -> None:
    """Check and lock OUT for the rest of the command, before any work; clear leftovers of killed runs beside it.

    The scenario files are recorded as inputs now (``--force`` refuses to
    replace a folder that holds one); :func:`load_scenarios` adds their
    inputs CSVs.
    """
    from .outputs import claim_output
    from .provenance import InputFile

    ctx = click.get_current_context()
    inputs = [InputFile(p, "scenario", "scenarios", i) for i, p in enumerate(scenarios)] + list(inputs)
    claim = ctx.with_resource(claim_output(out, force, inputs, report=lambda line: _progress(f"note: {line}")))
    ctx.meta[_CLAIM] = claim


def _stage(out: Path, force: bool, loaded, inputs=None, **extra):
    """The command's staged output folder, with its inputs and provenance (run.json) from the click context.

    The record names, beside the command, its options and seeds, which
    distribution and version supplied every sensor model used (``models``).
    """
    from .outputs import staged_output
    from .provenance import model_providers, scenario_inputs, scenario_seeds

    ctx = click.get_current_context()
    record = {"command": ctx.info_name, "params": dict(ctx.params), "seeds": scenario_seeds(loaded),
              "models": model_providers(loaded), **extra}
    files = scenario_inputs(loaded) if inputs is None else list(inputs)
    return staged_output(out, force, files, provenance=record, report=lambda line: _progress(f"note: {line}"))


class _TableProgress:
    """Tabulation progress of numeric sensor models, as lines on stderr (a table can take minutes)."""

    def __init__(self) -> None:
        self.bars: dict[str, ProgressBar] = {}

    def __call__(self, done: int, total: int, label: str) -> None:
        bar = self.bars.get(label)
        if bar is None:
            _progress(f"{label}: {total} states (once per parameter set; the table is cached, see "
                      "docs/plugins.md)")
            bar = self.bars[label] = ProgressBar(total, label, unit="states", interval=5.0)
            bar.begin()
        bar.update(done - bar.done)
        if done >= total:
            bar.close()


def _with_table_progress(func):
    """Run a command with tabulation progress reported (a context variable the sensor package reads)."""
    import functools

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        from .sensor.numeric import TABULATION_PROGRESS

        token = TABULATION_PROGRESS.set(_TableProgress())
        try:
            return func(*args, **kwargs)
        finally:
            TABULATION_PROGRESS.reset(token)

    return wrapper


def _check_format(ctx: click.Context, param: click.Parameter, value: str) -> str:
    from .outputs import check_table_format

    return check_table_format(value)


scenario_args = click.argument("scenarios", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
out_option = click.option(
    "--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
    help="Output folder; written to a temporary folder first and moved into place when complete.",
)
force_option = click.option("--force", is_flag=True, help="Replace OUT if it exists and is not empty.")
figure_format_option = click.option(
    "--figure-format", "figure_format", type=click.Choice(FIGURE_FORMATS), default="png", show_default=True,
    help="File format of every figure written.",
)
no_figures_option = click.option(
    "--no-figures", "no_figures", is_flag=True, help="Write the tables only: no figure (and no matplotlib import).",
)
format_option = click.option(
    "--format", "table_format", type=click.Choice(["csv", "parquet"]), default="csv", show_default=True,
    callback=_check_format,
    help='Format of the large per-sample tables; parquet needs pyarrow (pip install "electroloc[parquet]").',
)


def _sized(plan) -> None:
    """Refuse work that cannot fit the memory available (one line naming the key); say when it will be long."""
    from .resources import check, note

    check(plan)
    line = note(plan)
    if line is not None:
        _progress(f"note: {line}")


def _read_pinned_log(log: Path, reader):
    """``reader``'s Log of the bytes of LOG that the record stores: read once, hashed, and parsed from that file.

    A log swapped or rewritten while it is read is refused (one line),
    never recorded as a file the run did not use.
    """
    import dataclasses

    from .logs import MAX_LOG_BYTES
    from .provenance import InputFile, pinned

    claim = click.get_current_context().meta.get(_CLAIM)
    item = InputFile(log, "log", "log")
    with pinned(item, MAX_LOG_BYTES) as pin:
        if pin is None:  # not a regular file, or too large: the reader says so in its own words
            recorded = reader(log)
        else:
            recorded = dataclasses.replace(pin.read(reader), path=str(log))
    if pin is None:  # the reader accepted what could not be pinned: a file that changed meanwhile
        from .errors import OutputError

        raise OutputError(f"{log}: changed while electroloc read it; run again when it is complete")
    if claim is not None:
        claim.add_snapshot(pin.snapshot)
    return recorded


def load_scenarios(paths):
    """Load and validate every scenario before any work starts (so bad input writes nothing)."""
    from .errors import ScenarioError
    from .scenario import load_scenario

    scenarios = [load_scenario(p) for p in paths]
    claim = click.get_current_context().meta.get(_CLAIM)
    if claim is not None:  # the inputs CSVs they name: --force must not delete them either
        from .provenance import scenario_inputs

        claim.add_inputs(scenario_inputs(scenarios))
    seen: dict[str, str] = {}
    for sc in scenarios:
        if sc.name in seen:
            raise ScenarioError(sc.path, "name",
                                f"'{sc.name}' is also the name of {seen[sc.name]}; output folders would clash")
        seen[sc.name] = sc.path
    return scenarios


@click.group(cls=_Group, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="electroloc")
@click.option("--debug", is_flag=True, help="Show the full traceback of an error.")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """Electric-sense perception for underwater robots.

    Simulate an emitter-sensor's currents near a wall, run observers on them
    to locate the wall, and analyse when its position is observable. Every
    command reads scenario YAML files (see docs/scenarios.md) and writes CSV
    tables and figures.
    """
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


@main.command()
@click.option("--check", is_flag=True, help="Also compute each model's far-field values at the default parameters "
                                            "(finds plugins whose physics cannot be derived); symbolic models only.")
def sensors(check: bool) -> None:
    """List the installed sensor plugins (entry-point group electroloc.sensors).

    Shows each plugin's name, distribution and version, kind (symbolic:
    sympy expressions; numeric: a tabulated forward model), channels, its
    own parameters and description. A plugin that fails to load, or whose
    hooks fail, is listed as BROKEN with its error. A name two
    distributions provide is listed as ambiguous, with each provider as
    name@distribution.
    """
    from .plugin_isolation import one_line
    from .plugins import NO_SENSORS_HINT, SENSOR_GROUP, describe_plugins

    described = describe_plugins(SENSOR_GROUP, check)
    if not described:
        click.echo(f"no sensor plugins installed (entry-point group electroloc.sensors); {NO_SENSORS_HINT}")
        return
    for info, about in described:
        click.echo(f"{one_line(info.name)}  ({one_line(info.distribution)} {one_line(info.version)})")
        if about.get("error") is not None:
            click.echo(f"    BROKEN: {one_line(about['error'])}")
            continue
        click.echo(f"    kind: {about['kind']}")
        click.echo(f"    channels: {', '.join(about['channels'])}")
        if about.get("parameters"):
            click.echo(f"    parameters: {one_line(about['parameters'])}")
        click.echo(f"    {one_line(about['description'] or '')}")


@main.command()
@click.option("--config", "config", is_flag=True,
              help="The schema of an observer configuration (estimate, calibrate; its log: block included) instead.")
def schema(config: bool = False) -> None:
    """Print the JSON Schema of scenario files (from the same declarations as the validation)."""
    import json

    from .scenario import json_schema

    click.echo(json.dumps(json_schema("config" if config else "scenario"), indent=2))


@main.command()
@scenario_args
@out_option
@force_option
@figure_format_option
@format_option
@no_figures_option
@_with_table_progress
def simulate(scenarios, out: Path, force: bool, figure_format: str = "png", table_format: str = "csv",
             no_figures: bool = False) -> None:
    """Simulate the true trajectory and every sensor's currents.

    For each SCENARIO writes OUT/<name>/trajectory.csv (t, x, y, psi, d,
    alpha, V, psi_dot; SI units, rad), OUT/<name>/measurements-<sensor>.csv
    (t, noisy channels in A, then <channel>_clean) and OUT/<name>/path.png;
    and OUT/paths.png for all of them (figures in --figure-format; none with
    --no-figures). With --format parquet the two tables are .parquet files
    instead. OUT/run.json records how (see docs/outputs.md; `electroloc
    rerun` replays it).
    """
    from .outputs import write_simulations
    from .resources import estimate_simulate
    from .simulate import simulate as run

    _claim_out(out, force, scenarios)
    loaded = load_scenarios(scenarios)
    _sized(estimate_simulate(loaded))
    sims = []
    for sc in loaded:
        sims.append(run(sc))
        _progress(f"simulated {sc.name}: {sc.n_steps + 1} samples, sensors {', '.join(sc.sensors)}")
    with _stage(out, force, loaded) as stage:
        write_simulations(sims, stage, figure_format, table_format, figures=not no_figures)
    _progress(f"wrote {out}")


@main.command()
@scenario_args
@out_option
@click.option("--observer", "observers", multiple=True, metavar="NAME",
              help="Run only this observer (repeatable); default: every observer each scenario declares.")
@force_option
@click.option("--runs", type=click.IntRange(min=1), default=None, metavar="N",
              help="Monte Carlo study: N noise realisations per observer and initial estimate (an integer >= 1).")
@click.option("--keep-runs", is_flag=True, help="With --runs: also write every run at every sample (runs.csv; large).")
@figure_format_option
@format_option
@no_figures_option
@_with_table_progress
def observe(scenarios, out: Path, observers, force: bool, runs: int | None = None, keep_runs: bool = False,
            figure_format: str = "png", table_format: str = "csv", no_figures: bool = False) -> None:
    """Run the observers on simulated measurements: Table II and Figs. 8-11.

    Simulates each SCENARIO, runs its observers (EKF with detection gating)
    from each initial estimate, and writes OUT/<name>/estimates.csv (t,
    observer, init, truth d and alpha, d_hat, alpha_hat, P_dd, P_da, P_aa,
    active, diverged), OUT/<name>/estimates.png, OUT/table2.csv,
    OUT/table2.md (beside the paper's values) and OUT/paths.png (the paths
    and where each run placed the wall at the end).

    With --runs N, a Monte Carlo study instead: each observer runs from each
    initial estimate on N noise realisations (reproducible from the
    scenario's seed), and the command writes OUT/<name>/montecarlo.csv (one
    row per run), OUT/<name>/consistency.csv (RMSE, ANEES and ANIS with 95%
    chi-square bounds, and the posterior Cramer-Rao bound, per sample),
    OUT/<name>/rmse.png, OUT/<name>/anees.png and OUT/table2_mc.csv;
    --keep-runs adds OUT/<name>/runs.csv (runs.parquet with --format
    parquet). Figures are written in --figure-format, or not at all with
    --no-figures. OUT/run.json records how (`electroloc rerun` replays it).
    """
    from .observe import check_observer_names
    from .observe import observe as run_observers
    from .outputs import write_observations
    from .simulate import simulate as run

    if keep_runs and runs is None:
        raise click.UsageError("--keep-runs needs --runs N")
    if table_format != "csv" and not keep_runs:
        raise click.UsageError(f"--format {table_format} applies to the runs table of --keep-runs; "
                               "add --runs N --keep-runs (the other tables are small and stay CSV)")
    _claim_out(out, force, scenarios)
    loaded = load_scenarios(scenarios)
    names = check_observer_names(loaded, observers)
    if runs is not None:
        _observe_monte_carlo(loaded, names, runs, keep_runs, out, force, figure_format, table_format,
                             figures=not no_figures)
        return
    from .resources import estimate_observe

    _sized(estimate_observe(loaded, names))
    results = []
    for sc in loaded:
        sim = run(sc)
        _progress(f"simulated {sc.name}: {sc.n_steps + 1} samples")
        results.append(run_observers(sim, names, progress=_progress))
    with _stage(out, force, loaded) as stage:
        write_observations(results, stage, figure_format, figures=not no_figures)
    _progress(f"wrote {out}")


def _observe_monte_carlo(loaded, names, runs: int, keep_runs: bool, out: Path, force: bool,
                         figure_format: str = "png", table_format: str = "csv", figures: bool = True) -> None:
    """``observe --runs``: the Monte Carlo study of every scenario, then its outputs, atomically."""
    from .montecarlo import monte_carlo, step_costs, total_steps
    from .outputs import write_montecarlo
    from .resources import estimate_montecarlo
    from .simulate import simulate as run

    _sized(estimate_montecarlo(loaded, runs, names, keep_runs))
    studies = []
    for sc in loaded:
        sim = run(sc)
        bar = ProgressBar(total_steps(sc, names), f"{sc.name}: {runs} runs", unit="filter samples",
                          costs=step_costs(sim, runs, names, keep_runs))
        bar.begin()
        try:
            studies.append(monte_carlo(sim, runs, names, keep_runs=keep_runs, on_step=bar.update))
        finally:
            bar.close()
        _progress(f"Monte Carlo {sc.name}: {runs} runs per observer and initial estimate")
        for name in dict.fromkeys(r.spec.name for r in studies[-1].runs if r.bound.form == "undefined"):
            _progress(f"note: {sc.name}/{name}: no posterior Cramer-Rao bound (a channel's noise is 0, or too "
                      "small for its information to be finite); the pcrb and efficiency columns are empty")
    _progress("writing tables and figures" if figures else "writing tables")
    with _stage(out, force, loaded) as stage:
        write_montecarlo(studies, stage, keep_runs=keep_runs, figure_format=figure_format, table_format=table_format,
                         figures=figures)
    _progress(f"wrote {out}")


@main.command()
@scenario_args
@out_option
@click.option("--order", type=click.IntRange(min=1), default=None, metavar="N",
              help="Highest Lie-derivative order (>= 1); overrides each scenario's observability.order.")
@force_option
@figure_format_option
@no_figures_option
@_with_table_progress
def observability(scenarios, out: Path, order, force: bool, figure_format: str = "png",
                  no_figures: bool = False) -> None:
    """Observability of (d, alpha) along each trajectory (Sec. III-C, IV-A).

    For each SCENARIO and each of its observers: the rank of the scaled
    observability matrix with its tolerance, singular values and weakest
    direction; the windowed Fisher information and Cramer-Rao bounds; and
    the indistinguishable state pairs (proven symmetries and a numerical
    search). Writes OUT/<name>/observability.csv,
    OUT/<name>/indistinguishable.csv, OUT/<name>/observability.png,
    OUT/<name>/indistinguishable.png (the pairs drawn as robots, Fig. 12)
    and OUT/observability_summary.csv; figures in --figure-format (none with
    --no-figures). See docs/observability.md.
    """
    import numpy as np

    from .observability import analyse, settings_for
    from .outputs import write_observability

    _claim_out(out, force, scenarios)
    loaded = load_scenarios(scenarios)
    from .resources import estimate_observability

    for sc in loaded:
        settings_for(sc, order)  # a bad --order fails before any work
    _sized(estimate_observability(loaded, order))
    results = []
    for sc in loaded:
        result = analyse(sc, order)
        for ob in result.observers:
            kinds = [p.kind for p in ob.pairs]
            ranks = ob.ranks.rank[np.isfinite(ob.ranks.rank)]
            rank = (f"rank {int(ranks.min())}..{int(ranks.max())}" if ranks.size
                    else "rank not computed (a numeric model: the Lie-derivative rank needs a symbolic one)")
            crb = ob.fisher.crb_d[np.isfinite(ob.fisher.crb_d)]
            bound = f", median CRB on d {np.median(crb):.3g} m" if crb.size else ""
            _progress(f"observability {sc.name} {ob.observer}: {rank}{bound}, "
                      f"{kinds.count('symmetry')} symmetry and {kinds.count('search')} search pair(s)")
        results.append(result)
    with _stage(out, force, loaded) as stage:
        write_observability(results, stage, figure_format, figures=not no_figures)
    _progress(f"wrote {out}")

@main.command()
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Observer configuration: the observers part of a scenario, with the sensor's parameters, "
                   "noise, detection and calibration (docs/logs.md).")
@out_option
@click.option("--observer", "observers", multiple=True, metavar="NAME",
              help="Run only this observer (repeatable); default: every observer on the log's sensor.")
@click.option("--sensor", default=None, metavar="NAME",
              help="The sensor whose channels the log holds; needed only when the configuration's observers use "
                   "more than one.")
@force_option
@figure_format_option
@_with_table_progress
def estimate(log: Path, config: Path, out: Path, observers, sensor: str | None, force: bool,
             figure_format: str = "png") -> None:
    """Run observers on a recorded log: the second half of observe.

    LOG is a CSV (or Parquet) table of t (s), the measured V (m/s) and
    psi_dot (rad/s) and the sensor's channels (A), optionally with the
    truth d (m) and alpha (rad) (docs/logs.md; `electroloc simulate`
    writes its logs in this format). Writes OUT/estimates.csv and
    OUT/estimates.png (with +-2 sigma bands); when the log has truth
    columns also OUT/table2.csv, OUT/table2.md, OUT/errors.csv (errors and
    NEES per sample) and OUT/summary.csv.
    """
    from .estimate import estimate as run
    from .logs import describe, read_log
    from .outputs import write_estimation
    from .plugins import load_sensor
    from .provenance import InputFile
    from .scenario import load_config

    inputs = [InputFile(log, "log", "log"), InputFile(config, "config", "config")]
    _claim_out(out, force, (), inputs)
    cfg = load_config(config)
    sensors = list(dict.fromkeys(o.sensor for o in cfg.observers if not observers or o.name in observers))
    if observers:
        unknown = [n for n in observers if n not in {o.name for o in cfg.observers}]
        if unknown:
            raise ElectrolocError(f"--observer: {config} declares no observer {shown(unknown[0])}")
    if sensor is None:
        if len(sensors) > 1:
            raise ElectrolocError(f"--sensor: {config}'s observers use {', '.join(sensors)}; "
                                  "say which one the log holds")
        sensor = sensors[0]
    elif sensor not in sensors:
        raise ElectrolocError(f"--sensor: no observer of {config} uses {shown(sensor)}")
    model = load_sensor(sensor)
    inputs += [InputFile(f, "inputs") for f in cfg.input_files]  # calibration files it applies
    claim = click.get_current_context().meta.get(_CLAIM)
    if claim is not None:
        claim.add_inputs(inputs[2:])
    from .logs import log_size
    from .resources import estimate_log

    size = log_size(log, cfg.log_format)
    _sized(estimate_log(log, found=size))
    # The API's path: the configuration's log: block, and every plausibility check against it.
    recorded = _read_pinned_log(log, lambda path: read_log(path, sensor, model.channels, config=cfg, sized=size))
    _progress(f"read {log}: {describe(recorded)}")
    from .resources import estimate_estimate

    _sized(estimate_estimate(recorded, cfg, observers or None))
    result = run(recorded, cfg, observers or None, progress=_progress)
    with _stage(out, force, [cfg], inputs) as stage:
        write_estimation(result, stage, figure_format)
    _progress(f"wrote {out}")


class _StreamError(Exception):
    """A track error that ends the stream whatever --on-bad-row says (a bad header, a unit error)."""

    def __init__(self, error: ElectrolocError):
        super().__init__(str(error))
        self.error = error


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null, so that nothing more (not even the exit's flush) fails."""
    import sys

    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass  # not a real file (a test's buffer): nothing to quieten


@main.command()
@click.option("--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Observer configuration (docs/logs.md).")
@click.option("--observer", default=None, metavar="NAME",
              help="The observer to run; default: the configuration's only observer.")
@click.option("--follow", default=None, type=click.Path(dir_okay=False, path_type=Path), metavar="FILE",
              help="Read FILE as it is appended to, instead of standard input; end on SIGINT or SIGTERM, or after "
                   "--idle-timeout.")
@click.option("--idle-timeout", "idle_timeout", type=float, default=None, metavar="SECONDS",
              help="With --follow: end after SECONDS without a new byte in FILE.")
@click.option("--on-bad-row", "on_bad_row", type=click.Choice(["skip", "stop"]), default="skip", show_default=True,
              help="A bad row (wrong number of cells, not a number, time not increasing): report it on stderr and "
                   "skip it, or report it and stop (exit 2).")
@_with_table_progress
def track(config: Path, observer: str | None, follow: Path | None, idle_timeout: float | None,
          on_bad_row: str) -> None:
    """Run one observer online on log rows as they arrive: one estimate row per sample.

    Reads a CSV log as `electroloc estimate` does (docs/logs.md: a header
    line t,V,psi_dot, then the sensor's channels, optionally d,alpha; or a
    lab's own columns and units as the configuration's log: block
    describes them), with its plausibility checks made as soon as there
    is enough to judge (a refusal stops the stream), from standard input,
    or from FILE as it grows with --follow, and writes to standard
    output, after each row, its rows of
    estimates.csv (one per initial estimate; the columns and number format
    of `electroloc estimate`'s, which it reproduces on the same log).
    Warnings and bad rows go to stderr, each with its line number. Ends at
    the end of the input (exit 0); on SIGINT or SIGTERM after the current
    row (exit 0 with --follow, 128 + the signal's number reading stdin);
    quietly on a broken pipe (exit 0). See docs/online.md.
    """
    import math
    import sys
    from typing import BinaryIO

    from .errors import SampleError, ScenarioError
    from .estimate import ESTIMATE_COLUMNS
    from .interrupts import stop_requests
    from .logstream import LogRowReader, PlausibilityWindow, read_lines
    from .online import OnlineEstimator
    from .outputs import csv_row
    from .plausibility import PlausibilityError, expected_free_value
    from .plugins import load_sensor
    from .scenario import load_config

    ctx = click.get_current_context()
    if idle_timeout is not None:
        if follow is None:
            raise ElectrolocError("--idle-timeout: needs --follow (standard input ends at its end of file)")
        if not (math.isfinite(idle_timeout) and idle_timeout > 0):
            raise ElectrolocError(f"--idle-timeout: must be a positive number of seconds, got {idle_timeout:g}")
    cfg = load_config(config)
    try:
        estimator = OnlineEstimator(cfg, observer)
    except ScenarioError as exc:
        if observer is None and exc.key == "observers":
            raise ElectrolocError(f"{exc}; use --observer NAME") from None
        raise
    spec = estimator.spec
    model = load_sensor(spec.sensor)
    source = str(follow) if follow is not None else "<stdin>"
    stream: BinaryIO
    if follow is not None:
        try:
            stream = open(follow, "rb")  # noqa: SIM115 - closed by the context's resources
        except FileNotFoundError:
            raise ElectrolocError(f"--follow: {follow}: not found") from None
        except OSError as exc:
            raise ElectrolocError(f"--follow: {follow}: cannot read it: {exc.strerror or exc}") from None
        ctx.call_on_close(stream.close)
    else:
        stream = sys.stdin.buffer
    out = sys.stdout
    # The configuration's log: block and plausibility checks, as read_log(path, config=cfg) applies them.
    reader = LogRowReader(source, spec.sensor, estimator.channels, cfg.log_format)
    window = PlausibilityWindow(reader, spacing=float(cfg.params["spacing"]), detection=model.detection,
                                free_value=expected_free_value(cfg, spec.sensor))
    _progress(f"track: observer {spec.name} ({spec.filter} on {spec.sensor}, {estimator.n_runs} initial "
              f"estimate(s)), reading {source}")
    samples = skipped = 0
    header_written = False

    def summary() -> str:
        when = estimator.detection_sample
        detected = "no detection" if when is None else f"detection at sample {when}"
        return f"{samples} sample(s), {skipped} bad row(s) skipped, {detected}"

    def take(number: int, raw: bytes | None):
        """The line's row (None for a header, units row or comment line).

        A bad row raises ScenarioError; a bad header or units row, or an
        implausible sample (a unit read wrong: every row would be wrong),
        raises it wrapped in _StreamError."""
        header = not reader.ready
        try:
            return reader.take(number, raw)
        except PlausibilityError as exc:
            raise _StreamError(exc) from None
        except ScenarioError as exc:
            raise (_StreamError(exc) if header else exc) from None

    def emit(row) -> None:
        nonlocal samples, header_written
        try:
            result = estimator.step(row.t, row.V, row.psi_dot, row.y)
        except SampleError as exc:  # the reader checks the rows first: a backstop
            raise ScenarioError(source, f"line {row.line}", exc.reason) from None
        samples += 1
        text = "".join(csv_row(r) for r in result.rows(spec.name, row.d, row.alpha))
        if not header_written:  # with the first row: an input refused before it writes nothing
            text = ",".join(ESTIMATE_COLUMNS) + "\n" + text
            header_written = True
        out.write(text)
        out.flush()
        for w in result.warnings:
            _progress(f"warning: {w}")
        if estimator.detection_sample == result.sample:
            _progress(f"track: detection at t = {result.t:.6g} s (line {row.line})")

    try:
        with stop_requests() as stop:
            try:
                for number, raw in read_lines(stream, stop, follow=follow is not None, idle_timeout=idle_timeout):
                    try:
                        row = take(number, raw)
                    except _StreamError as exc:
                        raise exc.error from None
                    except ScenarioError as exc:
                        if on_bad_row == "stop":
                            raise
                        skipped += 1
                        _progress(f"warning: {exc}; row skipped")
                        continue
                    if row is not None:
                        window.add(row)  # before the row is stepped (a refused row is not written); stops
                        emit(row)
            except Interrupted:
                window.finish()  # a window the input ended before filling is judged all the same
                raise
            window.finish()
    except Interrupted as exc:
        _progress(f"track: ended by {exc.name}: {summary()}")
        ctx.exit(0 if follow is not None else exc.exit_status)
    except BrokenPipeError:
        _quiet_stdout()
        ctx.exit(0)
    _progress(f"track: {summary()}")


@main.command()
@click.argument("log", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--config", "config", required=True, type=click.Path(dir_okay=False, path_type=Path),
              help="Observer configuration giving the sensor's nominal parameters and noise (docs/calibration.md).")
@click.option("--sensor", default=None, metavar="NAME",
              help="The sensor model to calibrate; needed only when the configuration's observers use more than one "
                   "(or none).")
@click.option("--fit", "fit", default="gain,offset", show_default=True, metavar="LIST",
              help="Comma-separated unknowns: gain, offset (per channel), conductivity, radius, spacing.")
@out_option
@force_option
@figure_format_option
@_with_table_progress
def calibrate(log: Path, config: Path, sensor: str | None, fit: str, out: Path, force: bool,
              figure_format: str = "png") -> None:
    """Fit a sensor's calibration from a log with known geometry (truth columns d, alpha).

    Fits by weighted least squares the chosen unknowns (a gain and an
    offset per channel by default; optionally the water's conductivity and
    the effective radius and spacing), with standard errors, and measures
    each channel's free value on the log's far-field segment. Writes
    OUT/calibration.yaml (give it to an observer as `calibration:`),
    OUT/calibration.csv (each value with its standard error),
    OUT/residuals.csv and OUT/residuals.png.
    """
    from .calibration import calibrate as run
    from .logs import read_log
    from .outputs import write_calibration_outputs
    from .plugins import load_sensor
    from .provenance import InputFile
    from .scenario import config_sensors, load_config

    inputs = [InputFile(log, "log", "log"), InputFile(config, "config", "config")]
    _claim_out(out, force, (), inputs)
    inferred = sensor is None
    if sensor is None:
        named = config_sensors(config)
        if len(named) != 1:
            raise ElectrolocError(f"--sensor: {config}'s observers use {', '.join(named)}; say which one to calibrate"
                                  if named else f"--sensor: {config} has no observer to name the sensor; say which "
                                                "one to calibrate (electroloc sensors lists them)")
        sensor = named[0]
    try:
        model = load_sensor(sensor)
    except ElectrolocError as exc:
        raise ElectrolocError(f"--sensor: {exc}") from None
    cfg = load_config(config, sensor=sensor)
    quantities = [q.strip() for q in fit.split(",") if q.strip()]
    from .logs import log_size
    from .resources import estimate_log

    size = log_size(log, cfg.log_format)
    _sized(estimate_log(log, found=size))
    recorded = _read_pinned_log(log, lambda path: read_log(path, sensor, model.channels, config=cfg, sized=size))
    if inferred:  # said once the input is known good: a refusal stays one line
        _progress(f"calibrating {sensor}, the sensor of {config}'s observers")
    result = run(recorded, cfg, sensor, quantities)
    for row in result.to_frame().itertuples(index=False):
        _progress(f"  {row.quantity}{f'[{row.channel}]' if row.channel else ''} = {row.value:.6g} "
                  f"+- {row.standard_error:.2g} {row.unit}")
    _progress(f"calibrated {sensor} on {result.samples} samples: reduced chi-square {result.reduced_chi2:.3g}")
    with _stage(out, force, [cfg], inputs) as stage:
        write_calibration_outputs(result, stage, figure_format)
    _progress(f"wrote {out}")


@main.command()
@click.argument("scenarios", nargs=-1, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--model", default=None, metavar="NAME", help="The model to judge, e.g. two-spheres (eq. 6).")
@click.option("--reference", default=None, metavar="NAME",
              help="The reference, e.g. two-spheres-exact; with SCENARIOS, default each sensor's truth model.")
@click.option("--param", "params", multiple=True, metavar="KEY=VALUE",
              help="A parameter (physical, or a model's own), repeatable; default the scenarios' or the paper's.")
@click.option("--noise", type=float, default=1e-8, show_default=True, metavar="A",
              help="Noise standard deviation per channel (A) for the errors in sigmas, without SCENARIOS.")
@out_option
@force_option
@figure_format_option
@_with_table_progress
def validate(scenarios, model: str | None, reference: str | None, params, noise: float, out: Path, force: bool,
             figure_format: str = "png") -> None:
    """How good is a model? Its error against a reference, mapped over gap/R and alpha, and along trajectories.

    Either --model and --reference (and --param), or SCENARIOS: then each
    observed sensor's observer model is judged against its truth model
    (the scenario's `truth`, or --reference), at the scenario's parameters
    and noise, over the map and along the scenario's true trajectory.
    Writes OUT/error_map-<model>-vs-<reference>.csv and .png (absolute,
    relative, in noise sigmas, and the wall part's relative error, per
    channel), OUT/summary.csv, and with SCENARIOS OUT/<name>/along-<sensor>.csv
    and .png.
    """
    from .outputs import write_validation
    from .resources import estimate_simulate
    from .validate import ErrorMap, TrajectoryErrors, error_along, error_map

    _claim_out(out, force, scenarios)
    loaded = load_scenarios(scenarios) if scenarios else []
    _sized(estimate_simulate(loaded))  # the true trajectories the errors are computed along
    pairs = []
    if not loaded:
        if not model or not reference:
            raise click.UsageError("give --model and --reference, or scenario files")
        values: dict = {"conductivity": 0.01, "tension": 1.0, "radius": 0.05, "spacing": 1.0, "wall_reflection": 1.0}
        for item in params:
            key, sep, raw = item.partition("=")
            if not sep:
                raise click.BadParameter(f"{shown(item)} is not KEY=VALUE", param_hint="--param")
            try:
                values[key.strip()] = int(raw) if raw.strip().isdigit() else float(raw)
            except ValueError:
                raise click.BadParameter(f"{shown(item)}: the value is not a number", param_hint="--param") from None
        from .plugins import load_sensor

        m = load_sensor(model)
        pairs.append((None, None, model, reference, values, {c: noise for c in m.channels}))
    else:
        if params:
            raise click.UsageError("--param applies without scenarios; with scenarios, edit them")
        for sc in loaded:
            for sensor in dict.fromkeys(o.sensor for o in sc.observers):
                ref = reference or sc.truth[sensor].model
                judged = model or sensor
                if ref == judged:
                    raise ElectrolocError(f"{sc.path}: the truth of '{sensor}' is '{ref}' itself; give --reference "
                                          "(e.g. two-spheres-exact) or a truth model in the scenario")
                values = {**sc.sensor_params(judged), **sc.sensor_params(ref)}
                pairs.append((sc, sensor, judged, ref, values, dict(sc.noise)))
    maps: list[ErrorMap] = []
    along: list[TrajectoryErrors] = []
    done = set()
    for sc, sensor, judged, ref, values, sig in pairs:
        key = (judged, ref, tuple(sorted(values.items())))
        if key not in done:
            maps.append(error_map(judged, ref, values, sig))
            done.add(key)
            _progress(f"mapped {judged} against {ref}")
        if sc is not None:
            along.append(error_along(sc, sensor, judged, ref))
            _progress(f"along {sc.name}: {judged} against {ref}")
    with _stage(out, force, loaded) as stage:
        write_validation(maps, along, stage, figure_format)
    _progress(f"wrote {out}")



@main.command()
@click.argument("sweep_file", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Sweep folder: a new one, or one an interrupted or earlier sweep wrote (it resumes).")
@click.option("--workers", type=click.IntRange(min=1), default=None, metavar="N",
              help="Run the tasks in N local worker processes (default: in this process).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help='Run the tasks on an existing Dask cluster, e.g. tcp://host:8786 (pip install "electroloc[dask]").')
@click.option("--force", is_flag=True, help="Start afresh: discard the stored cells of OUT, or replace another "
                                            "electroloc output folder.")
@click.option("--runs", type=click.IntRange(min=1, max=10_000_000), default=None, metavar="N",
              help="Replace the sweep file's runs with N, for a quick look (recorded in run.json and sweep.nc).")
@click.option("--allow-scenarios", "allow_scenarios", multiple=True, metavar="DIR",
              type=click.Path(file_okay=False, path_type=Path),
              help="A folder the sweep file's base scenario may be in, besides the sweep file's own folder "
                   "(repeatable).")
@figure_format_option
@_with_table_progress
def sweep(sweep_file: Path, out: Path, workers: int | None, scheduler: str | None, force: bool,
          runs: int | None = None, allow_scenarios: tuple[Path, ...] = (), figure_format: str = "png") -> None:
    """Run a design study: Monte Carlo statistics over a grid of scenario parameters.

    SWEEP_FILE names a base scenario and axes over its keys (docs/sweeps.md).
    Every cell is validated before any work; each (cell, observer) result
    is stored in OUT/cells as it completes, so running the same command
    again resumes an interrupted sweep, and a changed base scenario
    recomputes only the cells it changes. Writes OUT/sweep.csv (one row per
    cell, observer and initial estimate), OUT/sweep.nc (the same as an
    n-dimensional netCDF dataset; needs xarray), OUT/maps/ (heat maps, in
    --figure-format) and OUT/run.json. The base scenario must lie in the
    sweep file's folder, or in a folder given with --allow-scenarios.
    """
    from .errors import CellError
    from .provenance import InputFile
    from .sweep import CellStore, folder_state, load_sweep, make_engine, plan_sweep, run_sweep, write_outputs
    from .sweep.plan import check_resources
    from .sweep.run import published_cells
    from .sweep.store import mark

    state = folder_state(out)
    if state == "other" and not force:
        from .errors import OutputError

        raise OutputError(f"{out}: exists and is not a sweep folder (it has no cells/ store); choose another "
                          "--out, or pass --force to replace it")
    # Our own check is done: the claim may replace OUT (a sweep folder, or --force), and locks it.
    _claim_out(out, True, (), [InputFile(sweep_file, "sweep", "sweep_file")])
    spec = load_sweep(sweep_file, allow_scenarios, runs)
    if spec.runs_in_file is not None:
        _progress(f"note: --runs {spec.runs} replaces the sweep file's runs: {spec.runs_in_file} (a quick look: "
                  f"every statistic is over {spec.runs} runs; run.json and sweep.nc record both)")
    plan = plan_sweep(spec)
    inputs = [InputFile(sweep_file, "sweep", "sweep_file"), InputFile(plan.base.path, "scenario")]
    inputs += [InputFile(f, "inputs") for f in plan.base.input_files]
    click.get_current_context().meta[_CLAIM].add_inputs(inputs)
    engine = make_engine(workers, scheduler)
    try:
        check_resources(plan, 0 if scheduler else engine.workers)
        store = CellStore(out)
        if state == "sweep" and force:
            store.clear()
        mark(out)
        try:
            done = run_sweep(plan, store, engine, report=_progress)
        except CellError:
            raise  # the line says which file to delete; nothing was computed
        except (ElectrolocError, KeyboardInterrupt) as exc:
            kept = len(store.keys() & {u.key for u in plan.units})
            what = (f"{kept} of {len(plan.units)} (cell, observer) results are kept in {store.path}; "
                    "run the same command again to resume")
            if isinstance(exc, KeyboardInterrupt):  # the signal's message says what OUT holds
                click.get_current_context().meta[_CLAIM].state = lambda: what
            else:
                _progress(f"note: {what}")
            raise
    finally:
        engine.close()
    result = done.result
    with _stage(out, True, [plan.base], inputs,
                sweep={"name": spec.name, "cells": spec.n_cells, "observers": list(plan.observers),
                       "computed": done.computed, "reused": done.reused, "runs": spec.runs,
                       "runs_in_file": spec.runs_in_file}) as stage:
        store.write_into(stage, published_cells(plan, result))
        write_outputs(result, stage, figure_format, report=lambda line: _progress(f"note: {line}"))
    _progress(f"wrote {out}")


#: The commands a study file may run (electroloc.reproduce.COMMANDS), by their command-line names.
_STUDY_RESERVED = ("out", "force", "config", "scenarios", "log", "sweep_file", "folder")


def _study_options(ctx: click.Context) -> dict:
    """Per command a study may run, its options as a study names them (``runs``, ``figure-format``)."""
    from .reproduce import COMMANDS, OptionShape

    shapes: dict[str, dict[str, OptionShape]] = {}
    for name in COMMANDS:
        command = main.get_command(ctx, name)
        assert command is not None  # the study's commands are this group's
        own = shapes[name] = {}
        for param in command.params:
            if not isinstance(param, click.Option) or param.name in _STUDY_RESERVED:
                continue
            flag = max((o for o in param.opts if o.startswith("--")), key=len)
            own[flag[2:]] = OptionShape(flag, bool(param.is_flag), bool(param.multiple))
    return shapes


def _entry_plans(command: str, params: dict, loaded, log: str | None) -> list:
    """The sizing (electroloc.resources) of one study entry, from its validated inputs, as the command sizes it."""
    from . import resources

    names = params.get("observers") or None
    if command == "simulate" or command == "validate":
        return [resources.estimate_simulate(loaded)]
    if command == "observe":
        if params.get("runs") is not None:
            return [resources.estimate_montecarlo(loaded, params["runs"], names, bool(params.get("keep_runs")))]
        return [resources.estimate_observe(loaded, names)]
    if command == "observability":
        return [resources.estimate_observability(loaded, params.get("order"))]
    return [resources.estimate_log(log)] if log is not None else []


@main.command()
@click.argument("study", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="The study's folder: every entry writes its own subfolder of it.")
@click.option("--force", is_flag=True, help="Replace the entries' subfolders of OUT that exist and are not empty.")
@click.pass_context
def reproduce(ctx: click.Context, study: Path | None, out: Path, force: bool) -> None:
    """Run a study: a list of electroloc commands, each into its own subfolder of OUT (docs/reproduce.md).

    STUDY (default scenarios/reproduction.yaml, the paper's reproduction,
    from a clone of the repository) lists entries: a command (simulate,
    observe, observability, validate, calibrate, estimate), its inputs and
    options, and its subfolder of OUT. The whole study is checked first
    (its keys, every input file, every option, every scenario and
    configuration, every output folder, the memory each command needs):
    bad input writes nothing, and a line says how long the work should
    take. Then
    each entry runs as the command typed by hand would, with its own
    run.json (`electroloc rerun OUT/<subfolder>` replays it), and a line
    says which entry is running.
    """
    from .publish import check_out_dir
    from .reproduce import DEFAULT_STUDY, load_study
    from .scenario import load_config, load_scenario

    if study is None:
        study = Path(DEFAULT_STUDY)
        if not study.is_file():
            raise ElectrolocError(f"no STUDY given, and {DEFAULT_STUDY} (the paper's reproduction) is not in this "
                                  "folder; run from a clone of the repository, or name a study file")
    from .resources import check, format_seconds

    spec = load_study(study, _study_options(ctx))
    prepared = []
    seconds = 0.0
    for entry in spec.entries:
        command = main.get_command(ctx, entry.command)
        assert command is not None
        args = entry.arguments(out, force)
        try:
            with command.make_context(entry.command, list(args), parent=ctx) as checked:
                params = dict(checked.params)
        except click.ClickException as exc:
            raise ElectrolocError(f"{study}: {entry.where}: {exc.format_message()}") from None
        loaded = [load_scenario(path) for path in entry.scenarios]
        if entry.config is not None:
            load_config(entry.config, sensor=params.get("sensor") if entry.command == "calibrate" else None)
        check_out_dir(out / entry.out, force)
        for plan in _entry_plans(entry.command, params, loaded, entry.log):
            check(plan)  # the command checks again, with the memory free then; this refuses before any entry runs
            seconds += plan.seconds
        prepared.append((entry, command, args))
    _progress(f"reproduce {spec.name}: {len(prepared)} commands into {out}, about {format_seconds(seconds)} of work "
              "expected besides tabulating numeric models")
    for number, (entry, command, args) in enumerate(prepared, 1):
        _progress(f"[{number}/{len(prepared)}] electroloc {entry.command} -> {out / entry.out}")
        with command.make_context(entry.command, list(args), parent=ctx) as sub:
            command.invoke(sub)
        ctx.meta.pop(_CLAIM, None)  # the entry's claim ended with it
    _progress(f"reproduced {spec.name} into {out}")


@main.command()
@click.argument("folder", type=click.Path(file_okay=False, path_type=Path))
@out_option
@force_option
@click.pass_context
def rerun(ctx: click.Context, folder: Path, out: Path, force: bool) -> None:
    """Re-run the command that wrote FOLDER, from the inputs stored in its run.json.

    The recorded command runs again with its recorded options, into OUT,
    reading the copies of the scenario files and inputs CSVs that
    FOLDER/run.json holds, so it works even if the originals changed or
    are gone (a note says so, and names versions that differ). With the
    same versions the new CSVs are byte-identical to FOLDER's.
    """
    import tempfile

    from .provenance import read_rerun, rerun_context, write_rerun_inputs

    plan = read_rerun(folder)  # the whole record is checked; nothing is written before it passes
    record = folder / "run.json"
    command = main.get_command(ctx, plan.command)
    if command is None or plan.command == ctx.info_name:
        raise ElectrolocError(f"{folder}: run.json records the command '{plan.command}', "
                              "which this electroloc cannot re-run")
    file_options = {p.name for p in command.params
                    if isinstance(p.type, click.Path) and p.name not in ("out", "allow_scenarios")}
    for i, stored in enumerate(plan.stored):
        if stored.param is not None and stored.param not in file_options:
            raise ElectrolocError(f"{record}: inputs[{i}].param: {shown(stored.param)} is not an option of "
                                  f"'electroloc {plan.command}' that names an input file; a re-run replaces only "
                                  "those with stored copies")
    filled = plan.slots()
    if plan.command == "sweep":
        # The folders a sweep was allowed to read its base scenario from are not replayed: a re-run
        # reads the stored copy of the base, which the confinement accepts as such, and a record does
        # not choose which folders of this machine a run may read.
        plan.params["allow_scenarios"] = []
    for param in command.params:
        if not isinstance(param.type, click.Path) or param.name == "out":
            continue
        value = plan.params.get(param.name)
        for index, item in enumerate(value) if isinstance(value, list) else [(None, value)]:
            if item is not None and (param.name, index) not in filled:
                raise ElectrolocError(f"{record}: params.{param.name}: names {shown(item)}, a file of which the "
                                      "record stores no copy; a re-run reads only the stored copies")
    if plan.command == "sweep" and plan.params.get("scheduler") is not None:
        # A record does not choose which machine this one talks to (a Dask scheduler sends pickles).
        plan.notes.append(f"the sweep ran on the Dask scheduler {shown(plan.params['scheduler'])}; the re-run "
                          "runs here instead, with the recorded --workers (a cluster: `electroloc sweep --scheduler`)")
        plan.params["scheduler"] = None
    _replayed(ctx, command, {**plan.params, "out": str(out), "force": force}, folder)  # refuse before writing
    for note in plan.notes:
        _progress(f"note: {note}")
    _progress(f"re-running electroloc {plan.command} as recorded in {record}")
    ctx.meta[_RERUN_COMMAND] = plan.command
    with tempfile.TemporaryDirectory(prefix="electroloc-rerun-") as scratch:
        write_rerun_inputs(plan, scratch)
        kwargs = _replayed(ctx, command, {**plan.params, "out": str(out), "force": force}, folder)
        with rerun_context(plan):
            ctx.invoke(command, **kwargs)


def _replayed(ctx: click.Context, command: click.Command, recorded: dict, folder: Path) -> dict:
    """The recorded options as ``command``'s callback takes them (types converted, option callbacks run).

    A value of the wrong shape (a list for a single value, a mapping, a
    number for a flag) is refused in one line, as a value click refuses is.
    """
    import re

    known = {p.name: p for p in command.params}
    unknown = sorted(set(recorded) - set(known))
    if unknown:
        names = [n if re.fullmatch(r"[A-Za-z0-9_]{1,40}", n) else shown(n) for n in unknown[:5]]
        raise ElectrolocError(f"{folder}: run.json records option(s) {', '.join(names)} that "
                              f"'electroloc {command.name}' of this version does not have")
    for name, param in known.items():
        if param.required and recorded.get(name) in (None, [], ""):
            raise ElectrolocError(f"{folder}: run.json: option '{name}' is required, and the record gives it no "
                                  "value")
    kwargs = {}
    for name, value in recorded.items():
        param = known[name]
        if not _recorded_shape(param, value):
            raise ElectrolocError(f"{folder}: run.json: option '{name}': {shown(value)} is not a value it takes")
        try:
            value = param.type_cast_value(ctx, value)
            if param.callback is not None:
                value = param.callback(ctx, param, value)
        except click.BadParameter as exc:
            raise ElectrolocError(f"{folder}: run.json: option '{name}': {exc.format_message()}") from None
        except (TypeError, ValueError, AttributeError, OverflowError):
            raise ElectrolocError(f"{folder}: run.json: option '{name}': {shown(value)} is not a value it takes") \
                from None
        kwargs[name] = value
    return kwargs


def _recorded_shape(param: click.Parameter, value) -> bool:
    """Whether a value read from run.json has the shape ``param`` takes: a list of plain values or one."""
    plain = (str, int, float, bool)
    if value is None:
        return True
    if param.multiple or param.nargs != 1:
        return isinstance(value, list) and all(isinstance(v, plain) for v in value)
    if isinstance(param, click.Option) and param.is_flag:
        return isinstance(value, bool)
    if isinstance(param.type, click.Path):
        return isinstance(value, str)
    return isinstance(value, plain)


#: Thread-count variables of the BLAS libraries numpy and scipy are built with.
BLAS_THREAD_VARIABLES = ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def run() -> None:
    """The ``electroloc`` console script: :func:`main` with single-threaded BLAS unless told otherwise.

    electroloc's linear algebra is on 2x2 to 10x10 matrices, and its
    parallel work runs in worker processes, one per core: a BLAS thread
    pool only costs it. Starting one costs 0.1 to 0.15 s at every
    invocation (numpy's and scipy's OpenBLAS each start a thread per core
    on import), and its threads spin on cores other work needs. So the
    command sets ``OPENBLAS_NUM_THREADS`` and ``MKL_NUM_THREADS`` to 1,
    before numpy is first imported, unless they are set already; worker
    processes inherit them. Importing :mod:`electroloc` as a library
    changes no environment variable.
    """
    for var in BLAS_THREAD_VARIABLES:
        os.environ.setdefault(var, "1")
    main()


if __name__ == "__main__":  # pragma: no cover
    run()  # exits: click's main() ends the process with the command's status
