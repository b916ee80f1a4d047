"""The ``slow`` marker: registered, strict, and never covering a whole test file.

``python -m pytest -q -m "not slow"`` is the everyday subset (benchmarks/README.md
gives its time); the full run, without ``-m``, runs every test. These checks keep
that split honest: the marker is registered and ``--strict-markers`` is on (so a
typo such as ``@pytest.mark.slwo`` is an error rather than a test silently kept
in the fast subset), and every test file keeps at least one test outside
``slow``, so the subset still runs each file's basic checks.
"""

from __future__ import annotations

import ast
import tomllib

from conftest import ROOT


def _pytest_config() -> dict:
    with open(ROOT / "pyproject.toml", "rb") as f:
        return tomllib.load(f)["tool"]["pytest"]["ini_options"]


def test_the_slow_marker_is_registered_and_markers_are_strict():
    config = _pytest_config()
    names = [line.split(":", 1)[0].strip() for line in config.get("markers", [])]
    assert "slow" in names, names
    assert "--strict-markers" in config["addopts"].split(), config["addopts"]


def test_the_registration_reaches_pytest(pytestconfig):
    # What pytest itself read (the ini file it found), not only what the file says.
    assert any(line.startswith("slow:") for line in pytestconfig.getini("markers"))
    assert pytestconfig.option.strict_markers


def _is_slow(node: ast.expr) -> bool:
    # pytest.mark.slow, or pytest.mark.slow(...)
    if isinstance(node, ast.Call):
        node = node.func
    return isinstance(node, ast.Attribute) and node.attr == "slow"


def _fast_tests(path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for stmt in tree.body:  # a module-wide pytestmark = pytest.mark.slow (or a list holding it)
        if isinstance(stmt, ast.Assign) and any(isinstance(t, ast.Name) and t.id == "pytestmark"
                                                 for t in stmt.targets):
            values = stmt.value.elts if isinstance(stmt.value, ast.List | ast.Tuple) else [stmt.value]
            if any(_is_slow(v) for v in values):
                return []
    fast = []
    for stmt in tree.body:
        if isinstance(stmt, ast.FunctionDef) and stmt.name.startswith("test"):
            if not any(_is_slow(d) for d in stmt.decorator_list):
                fast.append(stmt.name)
        elif isinstance(stmt, ast.ClassDef) and stmt.name.startswith("Test"):
            if any(_is_slow(d) for d in stmt.decorator_list):
                continue
            fast += [f"{stmt.name}.{f.name}" for f in stmt.body
                     if isinstance(f, ast.FunctionDef) and f.name.startswith("test")
                     and not any(_is_slow(d) for d in f.decorator_list)]
    return fast


def test_every_test_file_keeps_checks_outside_slow():
    files = sorted((ROOT / "tests").glob("test_*.py"))
    assert len(files) > 40, files
    only_slow = [p.name for p in files if not _fast_tests(p)]
    assert not only_slow, f"these files would be skipped entirely by -m 'not slow': {only_slow}"
