"""The documentation cannot drift from the code.

* Every key table of ``docs/scenarios.md`` is exactly what
  :func:`electroloc.scenario.markdown_table` generates from the declarations
  in ``electroloc/scenario/schema.py``, and every declared block has one.
  ``python tests/test_docs.py`` rewrites the tables from the declarations
  (review the diff, then commit).
* Every relative link of ``README.md`` and ``docs/*.md`` (among them
  ``docs/results.md``) points to a file that exists, and a ``#anchor`` to a
  heading of that file (GitHub's heading slugs).
* No file users get mentions the authors' private notes on the paper's
  equations, or their shared folder: users do not have them. The repository
  stands alone, and its physics is in ``docs/model.md``.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
SCENARIOS_DOC = DOCS / "scenarios.md"
LOGS_DOC = DOCS / "logs.md"
#: The documents that hold generated key tables: a scenario's blocks, and a configuration's log: block.
KEY_DOCS = (SCENARIOS_DOC, LOGS_DOC)
PLAUSIBILITY = re.compile(r"(<!-- plausibility -->\n)(?P<body>.*?)(<!-- /plausibility -->)", re.S)

TABLE = re.compile(r"<!-- table: (?P<name>[A-Za-z0-9_]+) -->\n(?P<body>.*?)<!-- /table -->", re.S)
# [text](target), not images' alt text clashes: targets without spaces.
LINK = re.compile(r"\[(?:[^\]\[]|\[[^\]]*\])*\]\(([^()\s]+)\)")
FENCE = re.compile(r"^(```|~~~)")


# ------------------------------------------------------------ generated tables
def marked_tables(text: str) -> list[tuple[str, str]]:
    """``(block name, table text)`` of every ``<!-- table: NAME -->`` ... ``<!-- /table -->``."""
    return [(m.group("name"), m.group("body").rstrip("\n")) for m in TABLE.finditer(text)]


def regenerate(text: str) -> str:
    """``text`` with every marked table replaced by the generator's output."""
    from electroloc.scenario import markdown_table

    return TABLE.sub(lambda m: f"<!-- table: {m.group('name')} -->\n{markdown_table(m.group('name'))}\n<!-- /table -->",
                     text)


def test_every_block_has_exactly_one_table():
    from electroloc.scenario import BLOCKS

    names = [name for doc in KEY_DOCS for name, _ in marked_tables(doc.read_text(encoding="utf-8"))]
    missing = sorted(set(BLOCKS) - set(names))
    unknown = sorted(set(names) - set(BLOCKS))
    twice = sorted({n for n in names if names.count(n) > 1})
    assert not missing, f"docs/scenarios.md and docs/logs.md have no <!-- table: NAME --> for block(s) {missing}"
    assert not unknown, f"docs/scenarios.md or docs/logs.md marks table(s) of undeclared block(s) {unknown}"
    assert not twice, f"docs/scenarios.md and docs/logs.md mark block(s) {twice} more than once"
    assert [n for n, _ in marked_tables(LOGS_DOC.read_text(encoding="utf-8"))] == ["log"]


def test_marked_tables_are_the_generated_ones():
    from electroloc.scenario import markdown_table

    for doc in KEY_DOCS:
        stale = [name for name, body in marked_tables(doc.read_text(encoding="utf-8")) if body != markdown_table(name)]
        assert not stale, (f"docs/{doc.name}: the table(s) of {stale} differ from the declarations in "
                           "electroloc/scenario/schema.py; run `python tests/test_docs.py` and review the diff")


def test_the_plausibility_table_is_the_declared_one():
    """docs/logs.md's table of plausibility checks is :data:`electroloc.plausibility.PLAUSIBILITY`, generated."""
    from electroloc.plausibility import plausibility_table

    m = PLAUSIBILITY.search(LOGS_DOC.read_text(encoding="utf-8"))
    assert m, "docs/logs.md has no <!-- plausibility --> table"
    assert m.group("body").rstrip("\n") == plausibility_table(), (
        "docs/logs.md: the plausibility table differs from electroloc.plausibility.PLAUSIBILITY; run "
        "`python tests/test_docs.py` and review the diff")


def test_table_check_catches_a_changed_table():
    """The comparison above fails for a table that is one character off, or missing."""
    text = SCENARIOS_DOC.read_text(encoding="utf-8")
    name, body = marked_tables(text)[0]
    edited = text.replace(body, body.replace("|", "| ", 1), 1)
    assert marked_tables(edited)[0][1] != body
    assert regenerate(edited) == regenerate(text)
    emptied = text.replace(body, "", 1)
    assert [n for n, b in marked_tables(emptied) if b == ""] == [name]


def test_markdown_table_shape():
    """Every row of every generated table has the header's six cells (a stray '|' would add one)."""
    from electroloc.scenario import BLOCKS, markdown_table

    for name, keys in BLOCKS.items():
        lines = markdown_table(name).splitlines()
        assert len(lines) == 2 + len(keys)
        for line in lines:
            cells = re.split(r"(?<!\\)\|", line)[1:-1]
            assert len(cells) == 6, (name, line)
        assert [line.split("`")[1] for line in lines[2:]] == [k.name for k in keys]


def keys_between(text: str, marker: str) -> list[str]:
    """The first-column keys of the table between ``<!-- marker -->`` and ``<!-- /marker -->``."""
    m = re.search(rf"<!-- {marker} -->\n(.*?)<!-- /{marker} -->", text, re.S)
    assert m, f"no <!-- {marker} --> table"
    return [re.match(r"\| `([^`]+)` \|", line).group(1) for line in m.group(1).splitlines()[2:]]


def test_configuration_keys_are_documented():
    """docs/logs.md lists exactly the top-level keys an observer configuration accepts, in order."""
    from electroloc.scenario.schema import CONFIG_TOP

    assert keys_between((DOCS / "logs.md").read_text(encoding="utf-8"), "config keys") == list(CONFIG_TOP)


def test_calibration_file_keys_are_documented(tmp_path):
    """docs/calibration.md lists exactly the keys electroloc writes in a calibration file, in order."""
    import yaml

    from electroloc.calibration import read_calibration
    from electroloc.calibration.files import calibration_text

    example = ROOT / "examples" / "aquarium" / "calibration.yaml"
    written = list(yaml.safe_load(calibration_text(read_calibration(example))))
    assert keys_between((DOCS / "calibration.md").read_text(encoding="utf-8"), "calibration keys") == written


def test_calibration_example_shows_the_committed_file():
    """docs/calibration.md's condensed example has the numbers of examples/aquarium/calibration.yaml (which
    tests/test_aquarium.py checks against a fresh calibration), digit for digit; only the digest is cut."""
    import yaml

    text = (DOCS / "calibration.md").read_text(encoding="utf-8")
    block = re.search(r"```text\n(# electroloc calibration.*?)```", text, re.S).group(1)
    shown = yaml.safe_load(block)
    committed = yaml.safe_load((ROOT / "examples" / "aquarium" / "calibration.yaml").read_text(encoding="utf-8"))
    digest = shown["log"].pop("sha256")
    assert digest.endswith("...") and committed["log"].pop("sha256").startswith(digest[:-3])
    assert shown == committed


# ---------------------------------------------------------------------- links
def slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"`([^`]*)`", r"\1", heading.strip()).lower()
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text)
    text = re.sub(r"[^\w\- ]", "", text)
    return text.replace(" ", "-")


def outside_fences(text: str) -> list[str]:
    """The lines of ``text`` outside fenced code blocks."""
    lines, fenced = [], False
    for line in text.splitlines():
        if FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(line)
    return lines


def anchors(path: Path) -> set[str]:
    seen: dict[str, int] = {}
    out = set()
    for line in outside_fences(path.read_text(encoding="utf-8")):
        m = re.match(r"^#{1,6}\s+(.*?)\s*#*\s*$", line)
        if not m:
            continue
        base = slug(m.group(1))
        n = seen.get(base, 0)
        out.add(base if n == 0 else f"{base}-{n}")
        seen[base] = n + 1
    return out


def relative_links(path: Path) -> list[str]:
    text = "\n".join(outside_fences(path.read_text(encoding="utf-8")))
    text = re.sub(r"`[^`\n]*`", "", text)  # inline code is not a link
    return [t for t in LINK.findall(text) if not re.match(r"^[a-z][a-z0-9+.-]*:", t)]


def test_slug_matches_github():
    assert slug("`state`: the initial true state") == "state-the-initial-true-state"
    assert slug("How accurate are eqs. (6) and (7)?") == "how-accurate-are-eqs-6-and-7"
    assert slug("`run.json`: provenance") == "runjson-provenance"
    assert slug("Corrections to the paper's text") == "corrections-to-the-papers-text"


#: The pages whose relative links are checked: the README and every page of docs/.
LINKED_DOCS = [ROOT / "README.md", *sorted(DOCS.glob("*.md"))]


def test_link_check_covers_the_readme_and_the_results():
    assert {ROOT / "README.md", DOCS / "results.md", DOCS / "development.md"} <= set(LINKED_DOCS)


@pytest.mark.parametrize("doc", LINKED_DOCS, ids=lambda p: str(p.relative_to(ROOT)))
def test_relative_links_resolve(doc):
    broken = []
    for target in relative_links(doc):
        file, _, anchor = target.partition("#")
        path = (doc.parent / file).resolve() if file else doc
        if not path.exists():
            broken.append(f"{target} (no file {path.relative_to(ROOT) if ROOT in path.parents else path})")
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(f"{target} (no heading with anchor #{anchor} in {path.name})")
    assert not broken, f"{doc.relative_to(ROOT)}: broken link(s): " + "; ".join(broken)


def test_link_check_catches_a_broken_link(tmp_path):
    doc = tmp_path / "a.md"
    (tmp_path / "b.md").write_text("# Title\n\n## Some `code` here\n", encoding="utf-8")
    doc.write_text("[ok](b.md#some-code-here) [bad](b.md#nothing) [gone](c.md) `[no](link.md)`\n"
                   "```\n[not](inside.md)\n```\n[web](https://example.org)\n", encoding="utf-8")
    assert relative_links(doc) == ["b.md#some-code-here", "b.md#nothing", "c.md"]
    assert anchors(tmp_path / "b.md") == {"title", "some-code-here"}


# ------------------------------------------------------------ the README's first scenario
def readme_section(title: str) -> str:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index(f"## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end != -1 else len(text)]


def test_the_readmes_first_scenario_runs_as_it_says(tmp_path, monkeypatch):
    """"Your first scenario": its YAML, saved under its name, and its command write the files it lists."""
    from click.testing import CliRunner

    from electroloc.cli import main

    section = readme_section("Your first scenario")
    (scenario,) = re.findall(r"^```yaml\n(.*?)^```", section, re.M | re.S)
    (command,) = re.findall(r"^```bash\n(.*?)^```", section, re.M | re.S)
    name = re.search(r"Save this as `([\w.-]+\.yaml)`", section).group(1)
    args = command.split()
    assert args[:2] == ["electroloc", "observe"] and name in args
    monkeypatch.chdir(tmp_path)
    (tmp_path / name).write_text(scenario, encoding="utf-8")
    result = CliRunner().invoke(main, args[1:])
    assert result.exit_code == 0, result.output
    out = tmp_path / args[args.index("--out") + 1]
    for spelt, listed in (("table2.md", "table2.md"), ("my-wall/estimates.csv", "my-wall/estimates.csv"),
                          ("estimates.png", "my-wall/estimates.png"), ("paths.png", "paths.png")):
        assert f"`{spelt}`" in section and (out / listed).is_file(), listed
    rows = [r for r in (out / "table2.md").read_text(encoding="utf-8").splitlines() if r.startswith("| my-wall")]
    assert len(rows) == 2  # one row per initial estimate


def test_the_readmes_first_scenario_is_refused_when_too_long(tmp_path):
    """The README says a too long `duration` is refused, naming the time a sphere would touch the wall."""
    from click.testing import CliRunner

    from electroloc.cli import main

    (scenario,) = re.findall(r"^```yaml\n(.*?)^```", readme_section("Your first scenario"), re.M | re.S)
    path = tmp_path / "long.yaml"
    path.write_text(scenario.replace("duration: 5 s", "duration: 6 s"), encoding="utf-8")
    result = CliRunner().invoke(main, ["observe", str(path), "--out", str(tmp_path / "out")])
    assert result.exit_code == 2 and "leaves the validity domain" in result.output and "at t = " in result.output
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------ private sources
SHIPPED = ("docs", "scenarios", "electroloc", "plugins", "examples")
TEXT_SUFFIXES = {".md", ".py", ".yaml", ".yml", ".toml", ".txt", ".csv", ".cfg", ".ini", ".json", ".rst"}
# Spelt in pieces, so that a search of the repository for them finds no hit here.
PRIVATE = re.compile("MODEL" + "-NOTES" + r"|\.\./" + "shared" + r"\b")


def shipped_files():
    for top in SHIPPED:
        for path in sorted((ROOT / top).rglob("*")):
            parts = set(path.relative_to(ROOT).parts)
            if path.is_file() and path.suffix in TEXT_SUFFIXES and "__pycache__" not in parts \
                    and not any(p.endswith(".egg-info") for p in parts):
                yield path


def test_no_reference_to_private_notes():
    files = list(shipped_files())
    assert any(p.name == "model.md" for p in files)  # the walk does reach the docs
    hits = []
    for path in files:
        for i, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            if PRIVATE.search(line):
                hits.append(f"{path.relative_to(ROOT)}:{i}")
    assert not hits, ("files users get refer to notes they do not have (cite docs/model.md instead): "
                      + ", ".join(hits))


if __name__ == "__main__":
    # Rewrite the generated tables of docs/scenarios.md and docs/logs.md from the declarations.
    sys.path.insert(0, str(ROOT))
    from electroloc.plausibility import plausibility_table

    for doc in KEY_DOCS:
        old = doc.read_text(encoding="utf-8")
        new = regenerate(old)
        new = PLAUSIBILITY.sub(lambda m: f"{m.group(1)}{plausibility_table()}\n{m.group(3)}", new)
        doc.write_text(new, encoding="utf-8")
        print(f"{doc.relative_to(ROOT)}: {'rewritten' if new != old else 'already up to date'}")
