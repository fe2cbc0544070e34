"""What a Python source imports, read from its syntax tree (imports inside functions and under
TYPE_CHECKING included): for the tests that check which package may import which."""

from __future__ import annotations

import ast
from collections.abc import Iterator


def imported_modules(source: str | bytes, absolute_only: bool = False) -> Iterator[tuple[int, str]]:
    """(line, dotted module name) of every ``import x`` and ``from x import ...`` in ``source``;
    ``from . import y`` names no module and is passed over, ``from .x import y`` gives ``x``
    unless ``absolute_only``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom) and node.module and not (absolute_only and node.level):
            yield node.lineno, node.module
        elif isinstance(node, ast.Import):
            yield from ((node.lineno, a.name) for a in node.names)
