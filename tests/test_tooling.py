"""The repository's lint and type check pass: ruff and mypy, as pyproject.toml configures them.

Both are in the ``test`` extra, so the suite (CI's test command) runs them;
where one is not installed its test skips and says so. Each runs from the
repository root, in a subprocess with a time limit, and a failure shows the
tool's own report. mypy keeps its cache in ``.mypy_cache`` at the root
(gitignored): a first run takes about half a minute, later ones a second or
two.
"""

from __future__ import annotations

import importlib.resources
import importlib.util
import subprocess
import sys
import tomllib

import pytest

from conftest import ROOT


def _tool(module: str, args: list[str], timeout: float) -> subprocess.CompletedProcess:
    if importlib.util.find_spec(module) is None:
        pytest.skip(f"{module} is not installed (it is in the test extra: pip install -e '.[test]')")
    try:
        return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                              timeout=timeout)
    except subprocess.TimeoutExpired:
        pytest.fail(f"python -m {module} {' '.join(args)} took longer than {timeout:g} s")


def test_ruff_finds_nothing():
    proc = _tool("ruff", ["check", "--no-cache", "--output-format", "concise", str(ROOT)], timeout=120)
    assert proc.returncode == 0, f"ruff check failed:\n{proc.stdout}{proc.stderr}"


@pytest.mark.slow
def test_mypy_finds_nothing():
    # The files to check, the Python version and the per-library settings come from pyproject.toml.
    proc = _tool("mypy", [], timeout=600)
    assert proc.returncode == 0, f"mypy failed:\n{proc.stdout}{proc.stderr}"
    assert "Success: no issues found" in proc.stdout, proc.stdout


def test_the_package_is_marked_typed():
    # PEP 561: the marker is in the installed package and declared as package data, so wheels carry it.
    assert importlib.resources.files("electroloc").joinpath("py.typed").is_file()
    with open(ROOT / "pyproject.toml", "rb") as f:
        package_data = tomllib.load(f)["tool"]["setuptools"]["package-data"]
    assert "py.typed" in package_data["electroloc"]
