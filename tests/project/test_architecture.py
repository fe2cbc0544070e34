"""The package graph docs/ARCHITECTURE.md draws, read from the source: who may import whom.

Every ``import`` counts, also those under ``TYPE_CHECKING`` and inside functions: a type-only
edge still ties two packages together for whoever changes one of them.
"""

from __future__ import annotations

import re
from collections import defaultdict
from pathlib import Path

from import_helpers import imported_modules

REPO = Path(__file__).resolve().parents[2]
ROOT = REPO / "hagil_service"
GENERATED = {"_proto"}


def package_imports(root: Path = ROOT) -> dict[str, dict[str, set[str]]]:
    """{package: {imported package: files}} over hagil_service's first-level packages."""
    edges: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for path in root.rglob("*.py"):
        rel = path.relative_to(root)
        if rel.parts[0] in GENERATED or len(rel.parts) == 1:
            continue  # the root's __init__ holds the version only
        here = rel.parts[0]
        for _, name in imported_modules(path.read_text(), absolute_only=True):
            parts = name.split(".")
            if parts[0] == "hagil_service" and len(parts) > 1 and parts[1] not in (here, *GENERATED):
                edges[here][parts[1]].add(str(rel))
    return edges


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one package (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in list(graph):
        if v not in index:
            visit(v)
    return found


def allowed_imports() -> dict[str, set[str]]:
    """The table of docs/ARCHITECTURE.md: ``| package | may import |`` rows."""
    text = (REPO / "docs" / "ARCHITECTURE.md").read_text()
    table = text.split("<!-- allowed-imports -->")[1]
    rows: dict[str, set[str]] = {}
    for line in table.splitlines():
        m = re.match(r"\|\s*`(\w+)/`\s*\|[^|]*\|\s*([^|]*)\|", line)
        if m:
            rows[m.group(1)] = set(re.findall(r"`(\w+)`", m.group(2)))
    return rows


def packages() -> set[str]:
    return {p.name for p in ROOT.iterdir() if (p / "__init__.py").exists() and p.name not in GENERATED}


def test_the_scanner_sees_known_edges():
    edges = package_imports()
    assert "server/server.py" in edges["server"]["observability"]  # the server wires observability in
    assert "serving/limits/limits.py" in edges["serving"]["common"]


def test_the_cycle_finder_finds_a_planted_cycle(tmp_path):
    for pkg, other in (("a", "b"), ("b", "c"), ("c", "a"), ("d", "a")):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "__init__.py").write_text("")
        (tmp_path / pkg / "m.py").write_text(
            f"from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from hagil_service.{other} import x\n"
        )
    graph = {k: set(v) for k, v in package_imports(tmp_path).items()}
    assert cycles(graph) == [["a", "b", "c"]]


def test_no_import_cycle_between_packages():
    graph = {k: set(v) for k, v in package_imports().items()}
    assert cycles(graph) == []


def test_every_package_has_a_row_in_the_architecture_doc():
    assert packages() == set(allowed_imports())


def test_each_package_imports_only_what_the_architecture_doc_allows():
    allowed = allowed_imports()
    wrong = {
        f"{pkg} -> {dep}": sorted(files)
        for pkg, deps in package_imports().items()
        for dep, files in deps.items()
        if dep not in allowed.get(pkg, set())
    }
    assert wrong == {}


def test_the_layout_targets_of_issue_25():
    assert len(packages()) <= 12
    for pkg in ROOT.rglob("__init__.py"):
        if GENERATED & set(pkg.relative_to(ROOT).parts):
            continue
        modules = [p for p in pkg.parent.glob("*.py") if p.name != "__init__.py"]
        assert len(modules) <= 15, f"{pkg.parent.relative_to(ROOT)} holds {len(modules)} modules"


def test_the_learning_core_needs_no_serving_part():
    """Strategies, the net and the open set stay usable without the server (experiments, export)."""
    edges = package_imports()
    assert not set(edges["learning"]) & {"serving", "training", "lifecycle", "server", "cli", "observability"}


def test_the_service_never_imports_the_tools_or_the_tests():
    """hagil-tools depends on the service, never the reverse; so do the tests."""
    offenders = set()
    for path in [*ROOT.rglob("*.py"), *(REPO / "plugins").rglob("*.py")]:
        names = [n for _, n in imported_modules(path.read_text())]
        if any(n.split(".")[0] in {"hagil_tools", "tests", "conftest"} for n in names):
            offenders.add(str(path.relative_to(REPO)))
    assert offenders == set()
