"""The package layers the guide asks for, read from the source: who may import whom.

Every ``import`` counts, also those under ``TYPE_CHECKING`` and inside functions: a type-only
edge still ties two packages together for whoever changes one of them.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "hagil_service"


def package_imports() -> dict[str, dict[str, set[str]]]:
    """{package: {imported package: files}} over hagil_service's first-level packages and modules."""
    edges: dict[str, dict[str, set[str]]] = defaultdict(lambda: defaultdict(set))
    for path in ROOT.rglob("*.py"):
        rel = path.relative_to(ROOT)
        if rel.parts[0] == "_proto":
            continue
        here = rel.parts[0].removesuffix(".py")
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for name in names:
                parts = name.split(".")
                if parts[0] == "hagil_service" and len(parts) > 1 and parts[1] != here:
                    edges[here][parts[1]].add(str(rel))
    return edges


def test_the_scanner_sees_known_edges():
    edges = package_imports()
    assert "service/server.py" in edges["service"]["observability"]  # the server wires observability in
    assert "service/limits.py" in edges["service"]["rpc"]


@pytest.mark.parametrize(
    "low, high",
    [
        ("observability", "service"),  # metrics must not import the manager (issue 13)
        ("security", "service"),
        ("rpc", "service"),
        ("api", "service"),
        ("export", "service"),
        ("lifecycle", "service"),
        ("heldout", "service"),
        ("learner", "service"),
        ("openset", "learner"),
    ],
)
def test_lower_layers_do_not_import_higher_ones(low, high):
    edges = package_imports()
    assert not edges[low][high], f"{low}/ imports {high}/ in {sorted(edges[low][high])}"


def test_rpc_and_api_need_nothing_of_the_project_but_errors_and_records():
    edges = package_imports()
    assert set(edges["rpc"]) <= set()
    assert set(edges["api"]) <= {"registry"}
