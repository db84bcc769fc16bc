"""Each numbered equation of the algorithm and the plants is implemented once and tagged where it is:
its `# (n)` tag stands in exactly one source file, and the function docs/paper-notes.md names first
for it carries the tag on its `def` line."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TAGS = [3, 4, 5, 6, 7, 12, 16, 23, 24, 26, 29, 35, 41, 48, 49]
SOURCES = [p for d in ("arms", "controllers", "benchmarks", "scripts") for p in (ROOT / d).rglob("*.py")]


def _rows() -> dict[int, list[str]]:
    """{equation: the function names of its row in docs/paper-notes.md's table}."""
    out: dict[int, list[str]] = {}
    for line in (ROOT / "docs" / "paper-notes.md").read_text().splitlines():
        cells = [c.strip() for c in line.replace("\\|", "¦").split("|")]  # (an escaped \| inside a cell)
        if len(cells) < 5 or not cells[1].startswith("("):
            continue
        names = [n.split("::")[-1] for n in re.findall(r"`([^`]+)`", cells[3])]
        for eq in map(int, re.findall(r"\((\d+)\)", cells[1])):
            out.setdefault(eq, names)
    return out


@pytest.mark.parametrize("eq", TAGS)
def test_each_equation_is_tagged_in_one_file_on_the_function_the_notes_name(eq):
    tag = re.compile(rf"#\s*(\(\d+\),\s*)*\({eq}\)")
    files = [p for p in SOURCES if tag.search(p.read_text())]
    assert len(files) == 1, (eq, [str(f.relative_to(ROOT)) for f in files])
    names = _rows().get(eq)
    assert names, f"docs/paper-notes.md has no row for ({eq})"
    defs = [ln for ln in files[0].read_text().splitlines() if re.match(rf"def {re.escape(names[0])}\(", ln)]
    assert len(defs) == 1 and tag.search(defs[0]), (eq, names[0], defs)
