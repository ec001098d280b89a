"""The station's layout: no import circles inside it, and nothing of analysis's command-line layer.

Imports inside functions count too: a circle closed by a late import is
still a circle for the reader.
"""

from __future__ import annotations

import ast
from pathlib import Path

STATION = Path(__file__).resolve().parents[1] / "station"


def _module(path: Path) -> str:
    rel = path.relative_to(STATION.parent).with_suffix("")
    return ".".join(p for p in rel.parts if p != "__init__")


def _imports(path: Path) -> set[str]:
    """Every module ``path`` imports (``from a.b import c`` names ``a.b`` and ``a.b.c``)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
    return out


def _graph() -> dict[str, set[str]]:
    files = {_module(p): p for p in STATION.rglob("*.py")}
    return {m: {i for i in _imports(p) if i in files and i != m} for m, p in files.items()}


def test_no_import_circles_in_the_station():
    graph = _graph()
    circles = []
    state: dict[str, str] = {}

    def visit(m, path):
        state[m] = "open"
        for n in sorted(graph[m]):
            if state.get(n) == "open":
                circles.append(path[path.index(n):] + [n])
            elif n not in state:
                visit(n, path + [n])
        state[m] = "done"
    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    assert circles == []


def test_the_station_does_not_import_the_analysis_command_line():
    # the results table is rendered by analysis.tables, which the `tables` verb prints too;
    # station/cli.py is the `singulate` command itself, which hands `singulate analysis` on
    offenders = {_module(p): sorted(i for i in _imports(p)
                                    if i.startswith(("analysis.cli", "analysis.verbs")))
                 for p in STATION.rglob("*.py") if p != STATION / "cli.py"}
    assert {m: i for m, i in offenders.items() if i} == {}
