"""The layout moves of issue 25 as data, and a rewriter that applies them to every text file.

    python scripts/layout/moves.py --rewrite   # rewrite dotted and slashed paths everywhere (idempotent)

The rewriter is rerun after merging a branch that was written against the old paths.
"""

from __future__ import annotations

import argparse
import re
import subprocess
from pathlib import Path

from hagil_service.common.moved import MOVED

ROOT = Path(__file__).resolve().parents[2]
P = "hagil_service"

# old module or package (dotted, under hagil_service) -> new: the old layout's paths (the same table
# that keeps them importable, common/moved.py), plus the paths of this round's intermediate steps
MOVES: dict[str, str] = {
    **MOVED,
    "learning.openset.prior": "learning.openset.scores",
    "learning.openset.temperature": "learning.openset.scores",
    "learning.openset.metrics": "learning.openset.scores",
    "learning.openset.heldout": "learning.openset.calibration",
    "learning.openset.record": "learning.openset.calibration",
    "learning.openset.export": "learning.openset.scoring",
    "learning.learner.lifecycle": "lifecycle.operations",
    "learning.learner.forgetting": "training.gate",
    "serving.export": "server.export",
}
TEXT = {".py", ".pyi", ".toml", ".md", ".sh", ".cfg", ".ini", ".yaml", ".yml", ".txt", ".json", ".cpp", ".js"}
KEEP_OLD_PATHS = {
    "scripts/layout/moves.py",
    "hagil_service/common/moved.py",
    "tests/common/test_moved_modules.py",
    "docs/ARCHITECTURE.md",
}
"""Files that name the old paths on purpose."""
SKIP = {".git", ".venv", "node_modules", "_proto", "__pycache__"}


def _pattern() -> tuple[re.Pattern[str], dict[str, str]]:
    table: dict[str, str] = {}
    for old, new in MOVES.items():
        table[f"{P}.{old}"] = f"{P}.{new}"
        table[f"{P}/{old.replace('.', '/')}"] = f"{P}/{new.replace('.', '/')}"
    keys = sorted(table, key=len, reverse=True)
    alternatives = "|".join(re.escape(k) for k in keys)
    return re.compile(r"(?<![\w.])(" + alternatives + r")(?![\w])"), table


def _from_import(m: re.Match[str]) -> str:
    """`from hagil_service import errors` / `from hagil_service.service import servicer` forms."""
    pkg, name = m.group(1), m.group(2)
    key = f"{pkg.removeprefix(P).lstrip('.')}.{name}".lstrip(".")
    if key not in MOVES:
        return m.group(0)
    parent, _, leaf = f"{P}.{MOVES[key]}".rpartition(".")
    return f"from {parent} import {leaf}" + (f" as {name}" if leaf != name else "")


def rewrite_text(text: str) -> str:
    text = re.sub(rf"from ({P}(?:\.[a-z_]+)*) import ([a-z_]+)$", _from_import, text, flags=re.MULTILINE)
    pat, table = _pattern()
    return pat.sub(lambda m: table[m.group(1)], text)


def files() -> list[Path]:
    out = subprocess.run(
        ["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, text=True, capture_output=True, check=True
    ).stdout.split()
    return [
        ROOT / f
        for f in out
        if Path(f).suffix in TEXT and not (set(Path(f).parts) & SKIP) and f not in KEEP_OLD_PATHS
    ]


def rewrite() -> int:
    n = 0
    for f in files():
        if not f.is_file():
            continue
        old = f.read_text()
        new = rewrite_text(old)
        if new != old:
            f.write_text(new)
            n += 1
    return n


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rewrite", action="store_true")
    a = ap.parse_args()
    if a.rewrite:
        print(f"rewrote {rewrite()} files")
