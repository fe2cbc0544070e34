"""Merge modules into one (issue 25: a feature's logic in a few files): docstrings kept as a list,
imports gathered and deduplicated, bodies in the given order. ``git rm`` the sources afterwards.

    python scripts/layout/merge_modules.py OUT.py "why this module" A.py B.py ...
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path


def split(path: Path) -> tuple[str, list[str], list[str], str]:
    src = path.read_text()
    lines = src.split("\n")
    tree = ast.parse(src)
    doc = ast.get_docstring(tree) or ""
    imports: list[str] = []
    type_only: list[str] = []
    body_start = None
    for node in tree.body:
        if isinstance(node, ast.Expr) and isinstance(node.value, ast.Constant) and node is tree.body[0]:
            continue
        seg = "\n".join(lines[node.lineno - 1 : node.end_lineno])
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            if not (isinstance(node, ast.ImportFrom) and node.module == "__future__"):
                imports.append(seg)
            continue
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            type_only += [ast.unparse(n) for n in node.body]
            continue
        body_start = node.lineno - 1
        # keep comments right above the first statement
        while body_start > 0 and lines[body_start - 1].startswith("#"):
            body_start -= 1
        break
    body = "\n".join(lines[body_start:]) if body_start is not None else ""
    return doc, imports, type_only, body


def main() -> None:
    out, why, *sources = sys.argv[1:]
    docs, imports, type_only, bodies = [], [], [], []
    for s in sources:
        d, i, t, b = split(Path(s))
        docs.append(d)
        imports += [x for x in i if x not in imports]
        type_only += [x for x in t if x not in type_only]
        bodies.append(b.strip("\n"))
    text = f'"""{why}\n'
    for d in docs:
        if d:
            text += "\n" + d.strip() + "\n"
    text += '"""\n\nfrom __future__ import annotations\n\n' + "\n".join(imports) + "\n"
    if type_only:
        if "from typing import TYPE_CHECKING" not in text:
            text += "from typing import TYPE_CHECKING\n"
        text += "\nif TYPE_CHECKING:\n" + "\n".join("    " + x for x in type_only) + "\n"
    text += "\n\n" + "\n\n\n".join(bodies) + "\n"
    Path(out).write_text(text)


if __name__ == "__main__":
    main()
