"""The fixed cost of an invocation: what ``--help`` imports, and ``--no-figures``."""

from __future__ import annotations

import subprocess
import sys

import pytest
from click.testing import CliRunner

from conftest import SCENARIOS
from electroloc.cli import main

HEAVY = ("numpy", "scipy", "sympy", "pandas", "matplotlib", "yaml")


def _imported_by(args: list[str], modules=HEAVY) -> tuple[str, list[str]]:
    """Run ``electroloc ARGS`` in a fresh interpreter; its output and which of ``modules`` it imported."""
    code = (
        "import sys\n"
        "from electroloc.cli import main\n"
        f"try:\n    main({args!r}, standalone_mode=False)\nexcept SystemExit:\n    pass\n"
        f"print('IMPORTED:' + ','.join(m for m in {tuple(modules)!r} if m in sys.modules))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    last = out.strip().splitlines()[-1]
    assert last.startswith("IMPORTED:"), out
    return out, [m for m in last[len("IMPORTED:"):].split(",") if m]


@pytest.mark.parametrize("args", [["--help"], ["observe", "--help"], ["simulate", "--help"],
                                  ["observability", "--help"], ["sensors", "--help"]])
def test_help_imports_no_numpy(args):
    out, imported = _imported_by(args)
    assert "Usage:" in out
    assert imported == []


@pytest.mark.slow
def test_every_command_help_imports_no_numpy():
    # Commands added later are covered too.
    for name in main.commands:
        out, imported = _imported_by([name, "--help"])
        assert "Usage: " in out and name in out
        assert imported == [], f"electroloc {name} --help imported {imported}"


def test_the_package_import_is_light_and_names_resolve_on_use():
    code = ("import sys, electroloc; light = 'numpy' not in sys.modules; "
            "import electroloc.simulate; f = electroloc.simulate; from electroloc import load_sensor; "
            "print(light, callable(f) and f.__module__ == 'electroloc.simulate', electroloc.motion.__name__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out == ["True", "True", "electroloc.motion"]


def test_unknown_package_attribute_is_an_attribute_error():
    import electroloc

    with pytest.raises(AttributeError, match="no attribute 'no_such_name'"):
        electroloc.no_such_name  # noqa: B018 - the attribute read is the test


# ------------------------------------------------------------------ --no-figures
@pytest.mark.slow
@pytest.mark.parametrize("command, tables", [
    (["simulate"], ["perpendicular/log-four-hemispheres.csv", "perpendicular/log-two-spheres.csv",
                    "perpendicular/measurements-four-hemispheres.csv", "perpendicular/measurements-two-spheres.csv",
                    "perpendicular/trajectory.csv"]),
    (["observe"], ["perpendicular/estimates.csv", "table2.csv", "table2.md"]),
    (["observe", "--runs", "3"], ["perpendicular/consistency.csv", "perpendicular/montecarlo.csv", "table2_mc.csv"]),
    (["observability"], ["observability_summary.csv", "perpendicular/indistinguishable.csv",
                         "perpendicular/observability.csv"]),
])
def test_no_figures_writes_the_tables_only(tmp_path, command, tables):
    out = tmp_path / "out"
    res = CliRunner().invoke(main, [command[0], str(SCENARIOS / "perpendicular.yaml"), *command[1:], "--out", str(out),
                                    "--no-figures"])
    assert res.exit_code == 0, res.output
    written = sorted(str(p.relative_to(out)) for p in out.rglob("*")
                     if p.is_file() and p.name not in (".electroloc-output", "run.json"))
    assert written == tables
    # The same command with figures writes the same tables, plus figures.
    full = tmp_path / "full"
    res = CliRunner().invoke(main, [command[0], str(SCENARIOS / "perpendicular.yaml"), *command[1:],
                                    "--out", str(full)])
    assert res.exit_code == 0, res.output
    for name in tables:
        assert (out / name).read_bytes() == (full / name).read_bytes(), name
    assert list(full.rglob("*.png"))


@pytest.mark.slow
def test_no_figures_does_not_import_matplotlib(tmp_path):
    out, imported = _imported_by(["observe", str(SCENARIOS / "perpendicular.yaml"), "--runs", "2", "--out",
                                  str(tmp_path / "o"), "--no-figures"], ("matplotlib", "scipy.stats"))
    assert imported == []
    assert (tmp_path / "o" / "table2_mc.csv").is_file()


# ------------------------------------------------------------- BLAS threads
def _env_without_blas_vars():
    import os

    return {k: v for k, v in os.environ.items() if k not in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")}


@pytest.mark.parametrize("preset, expected", [(None, "1 1 False"), ("3", "3 1 False")])
def test_the_console_script_runs_blas_single_threaded_unless_told(preset, expected):
    env = _env_without_blas_vars()
    if preset is not None:
        env["OPENBLAS_NUM_THREADS"] = preset
    code = ("import os, sys\n"
            "from electroloc import cli\n"
            "cli.main = lambda: print(os.environ.get('OPENBLAS_NUM_THREADS'), os.environ.get('MKL_NUM_THREADS'),\n"
            "                         'numpy' in sys.modules)\n"
            "cli.run()\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout
    assert out.strip() == expected


def test_importing_the_cli_changes_no_environment_variable():
    code = "import os, electroloc.cli; print(os.environ.get('OPENBLAS_NUM_THREADS'))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env=_env_without_blas_vars()).stdout
    assert out.strip() == "None"


def test_the_console_script_is_run():
    import tomllib

    from conftest import ROOT

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"electroloc": "electroloc.cli:run"}
