"""The package's import graph: no cycle, and no import upwards through the layers docs/architecture.md draws.

The graph is read from the source with :mod:`ast`, not by importing it:
every ``import`` and ``from ... import`` counts, at module level, inside a
function, a method or an ``if TYPE_CHECKING:`` block alike (an import in a
function that dodges a cycle is still a cycle). Relative imports are
resolved, and ``from pkg import name`` imports the module ``pkg.name``
when there is one (else it imports ``pkg``).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "electroloc"
ARCHITECTURE = ROOT / "docs" / "architecture.md"


def modules(package: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package by dotted name (a package by its own name, for its ``__init__.py``)."""
    out = {}
    for path in sorted(package.rglob("*.py")):
        parts = (package.name, *path.relative_to(package).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imported(name: str, mods: dict[str, Path]) -> str | None:
    """The package's module that importing ``name`` runs last: ``name`` itself, or its nearest parent."""
    while name and name not in mods:
        name = name.rpartition(".")[0]
    return name or None


def imports(module: str, path: Path, mods: dict[str, Path]) -> set[str]:
    """The package's modules ``module`` imports anywhere in its source, itself and its parent packages left out."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    targets: list[str] = []
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        if isinstance(node, ast.Import):
            targets += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = package.split(".")
                base = ".".join(parts[:len(parts) - node.level + 1])
                source = f"{base}.{node.module}" if node.module else base
            else:
                source = node.module or ""
            targets.append(source)
            targets += [f"{source}.{alias.name}" for alias in node.names if f"{source}.{alias.name}" in mods]
    found = {_imported(t, mods) for t in targets}
    return {m for m in found if m and m != module and not module.startswith(m + ".")}


def import_graph(package: Path = PACKAGE) -> dict[str, set[str]]:
    mods = modules(package)
    return {m: imports(m, p, mods) for m, p in mods.items()}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (and a module importing itself), sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found = []
    for start in sorted(graph):
        if start in index:
            continue
        # Tarjan's algorithm, iteratively: (node, iterator over its successors).
        work = [(start, iter(sorted(graph[start])))]
        index[start] = low[start] = len(index)
        stack.append(start)
        on_stack.add(start)
        while work:
            node, successors = work[-1]
            for nxt in successors:
                if nxt not in graph:
                    continue
                if nxt not in index:
                    index[nxt] = low[nxt] = len(index)
                    stack.append(nxt)
                    on_stack.add(nxt)
                    work.append((nxt, iter(sorted(graph[nxt]))))
                    break
                if nxt in on_stack:
                    low[node] = min(low[node], index[nxt])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1 or node in graph[node]:
                        found.append(sorted(component))
    return sorted(found)


def layers(text: str | None = None) -> list[tuple[str, list[str]]]:
    """docs/architecture.md's layers, bottom first: ``(layer, [module names without the package prefix])``."""
    text = ARCHITECTURE.read_text(encoding="utf-8") if text is None else text
    m = re.search(r"<!-- layers -->\n(.*?)<!-- /layers -->", text, re.S)
    assert m, "docs/architecture.md has no <!-- layers --> table"
    out = []
    for line in m.group(1).splitlines()[2:]:
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        out.append((cells[0], re.findall(r"`([\w.]+)`", cells[1])))
    return out


def layer_of(module: str, table: list[tuple[str, list[str]]]) -> int | None:
    """The rank of the layer owning ``module`` (the longest listed name that is it or a parent package of it);
    ``electroloc`` stands for the package's own ``__init__`` only."""
    best: tuple[int, int] | None = None
    for rank, (_, names) in enumerate(table):
        for name in names:
            full = PACKAGE.name if name == PACKAGE.name else f"{PACKAGE.name}.{name}"
            owns = module == full or (name != PACKAGE.name and module.startswith(full + "."))
            if owns and (best is None or len(full) > best[0]):
                best = (len(full), rank)
    return None if best is None else best[1]


def upward(graph: dict[str, set[str]], table: list[tuple[str, list[str]]]) -> list[str]:
    """Every import of a module from a layer above its own, as ``"a (layer) imports b (layer)"``."""
    out = []
    for module, targets in sorted(graph.items()):
        rank = layer_of(module, table)
        for target in sorted(targets):
            other = layer_of(target, table)
            if rank is not None and other is not None and other > rank:
                out.append(f"{module} ({table[rank][0]}) imports {target} ({table[other][0]})")
    return out


# ------------------------------------------------------------------ the package
def test_the_package_has_no_import_cycle():
    found = cycles(import_graph())
    assert not found, "import cycles (docs/architecture.md: move the shared piece down, or pass it in):\n" + "\n".join(
        " -> ".join(c) for c in found)


def test_every_module_has_a_layer():
    table = layers()
    assert [name for name, _ in table] == ["foundation", "models", "world", "log", "belief", "edges"]
    homeless = [m for m in modules() if layer_of(m, table) is None]
    assert not homeless, f"modules no layer of docs/architecture.md owns: {homeless}"


def test_no_module_imports_from_a_layer_above_it():
    found = upward(import_graph(), layers())
    assert not found, "imports upwards through docs/architecture.md's layers:\n" + "\n".join(found)


# ------------------------------------------------------------------ the checks themselves
def _package(tmp_path: Path, files: dict[str, str]) -> Path:
    pkg = tmp_path / "electroloc"
    for name, source in files.items():
        path = pkg / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(source, encoding="utf-8")
    return pkg


def test_a_cycle_through_a_function_level_import_is_found(tmp_path):
    pkg = _package(tmp_path, {
        "__init__.py": "",
        "low.py": "def f():\n    from .high import g\n    return g\n",
        "high.py": "from .low import f\n",
        "other.py": "import electroloc.low\n",
    })
    assert cycles(import_graph(pkg)) == [["electroloc.high", "electroloc.low"]]


def test_from_a_package_import_a_module_is_that_module(tmp_path):
    """``from .sub import a`` runs ``sub/__init__.py``, then ``sub/a.py``: both count; a name that is not a
    module is the package's; a module's own parent packages do not count (Python has run them already)."""
    pkg = _package(tmp_path, {
        "__init__.py": "",
        "sub/__init__.py": "from .. import top\n",
        "sub/a.py": "from . import b\nfrom .b import NAME\n",
        "sub/b.py": "NAME = 1\n",
        "top.py": "from .sub import a\n",
    })
    graph = import_graph(pkg)
    assert graph["electroloc.sub.a"] == {"electroloc.sub.b"}
    assert graph["electroloc.top"] == {"electroloc.sub", "electroloc.sub.a"}
    assert graph["electroloc.sub"] == {"electroloc.top"}
    assert cycles(graph) == [["electroloc.sub", "electroloc.top"]]


def test_an_import_in_a_type_checking_block_counts(tmp_path):
    pkg = _package(tmp_path, {
        "__init__.py": "",
        "a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .b import B\n",
        "b.py": "class B:\n    def m(self):\n        import electroloc.a\n",
    })
    assert cycles(import_graph(pkg)) == [["electroloc.a", "electroloc.b"]]


def test_an_import_upwards_is_found():
    table = [("low", ["errors"]), ("high", ["cli", "electroloc"])]
    graph = {"electroloc.errors": {"electroloc.cli"}, "electroloc.cli": {"electroloc.errors"}, "electroloc": set()}
    assert upward(graph, table) == ["electroloc.errors (low) imports electroloc.cli (high)"]
    assert layer_of("electroloc.sweep.run", table) is None


@pytest.mark.parametrize("module, layer", [("electroloc.scenario.calibration", "world"),
                                           ("electroloc.calibration.fit", "belief"),
                                           ("electroloc", "edges"), ("electroloc.tables", "foundation")])
def test_layer_of_a_module(module, layer):
    table = layers()
    assert table[layer_of(module, table)][0] == layer
