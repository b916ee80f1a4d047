"""The ``electroloc`` command line: thin commands over the pipeline stages.

This is the only module that knows about exit codes. Any
:class:`~electroloc.errors.ElectrolocError` becomes one line on stderr and
exit status 2 (``--debug`` shows the traceback instead). Heavy modules are
imported inside the commands, so ``electroloc --help`` answers at once.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .errors import ElectrolocError


class _Group(click.Group):
    """A click group that turns electroloc's errors into one line and exit 2."""

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except ElectrolocError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"electroloc: error: {exc}", err=True)
            ctx.exit(2)


def _progress(message: str) -> None:
    click.echo(message, err=True)


scenario_args = click.argument("scenarios", nargs=-1, required=True, type=click.Path(dir_okay=False, path_type=Path))
out_option = click.option(
    "--out", "out", required=True, type=click.Path(file_okay=False, path_type=Path),
    help="Output folder; written to a temporary folder first and moved into place when complete.",
)
force_option = click.option("--force", is_flag=True, help="Replace OUT if it exists and is not empty.")


def load_scenarios(paths):
    """Load and validate every scenario before any work starts (so bad input writes nothing)."""
    from .errors import ScenarioError
    from .scenario import load_scenario

    scenarios = [load_scenario(p) for p in paths]
    seen = {}
    for sc in scenarios:
        if sc.name in seen:
            raise ScenarioError(sc.path, "name", f"'{sc.name}' is also the name of {seen[sc.name]}; output folders would clash")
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
def sensors() -> None:
    """List the installed sensor plugins (entry-point group electroloc.sensors).

    Shows each plugin's name, distribution and version, channels and
    description. A plugin that fails to load is listed with its error.
    """
    from .plugins import SENSOR_GROUP, list_plugins

    infos = list_plugins(SENSOR_GROUP)
    if not infos:
        click.echo("no sensor plugins installed (entry-point group electroloc.sensors)")
        return
    for info in infos:
        click.echo(f"{info.name}  ({info.distribution} {info.version})")
        if info.error is None:
            click.echo(f"    channels: {', '.join(info.obj.channels)}")
            click.echo(f"    {info.obj.description}")
        else:
            click.echo(f"    BROKEN: {info.error}")


@main.command()
@scenario_args
@out_option
@force_option
def simulate(scenarios, out: Path, force: bool) -> None:
    """Simulate the true trajectory and every sensor's currents.

    For each SCENARIO writes OUT/<name>/trajectory.csv (t, x, y, psi, d,
    alpha, V, psi_dot; SI units, rad), OUT/<name>/measurements-<sensor>.csv
    (t, noisy channels in A, then <channel>_clean) and OUT/<name>/path.png;
    and OUT/paths.png for all of them.
    """
    from .outputs import check_out_dir, staged_output, write_simulations
    from .simulate import simulate as run

    check_out_dir(out, force)
    loaded = load_scenarios(scenarios)
    sims = []
    for sc in loaded:
        sims.append(run(sc))
        _progress(f"simulated {sc.name}: {sc.n_steps + 1} samples, sensors {', '.join(sc.sensors)}")
    with staged_output(out, force) as stage:
        write_simulations(sims, stage)
    _progress(f"wrote {out}")


@main.command()
@scenario_args
@out_option
@click.option("--observer", "observers", multiple=True, metavar="NAME",
              help="Run only this observer (repeatable); default: every observer each scenario declares.")
@force_option
def observe(scenarios, out: Path, observers, force: bool) -> None:
    """Run the observers on simulated measurements: Table II and Figs. 8-11.

    Simulates each SCENARIO, runs its observers (EKF with detection gating)
    from each initial estimate, and writes OUT/<name>/estimates.csv (t,
    observer, init, truth d and alpha, d_hat, alpha_hat, P_dd, P_da, P_aa,
    active, diverged), OUT/<name>/estimates.png, OUT/table2.csv,
    OUT/table2.md (beside the paper's values) and OUT/paths.png.
    """
    from .observe import check_observer_names, observe as run_observers
    from .outputs import check_out_dir, staged_output, write_observations
    from .simulate import simulate as run

    check_out_dir(out, force)
    loaded = load_scenarios(scenarios)
    names = check_observer_names(loaded, observers)
    results = []
    for sc in loaded:
        sim = run(sc)
        _progress(f"simulated {sc.name}: {sc.n_steps + 1} samples")
        results.append(run_observers(sim, names, progress=_progress))
    with staged_output(out, force) as stage:
        write_observations(results, stage)
    _progress(f"wrote {out}")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
