"""The layout moves of issue 25 as data, and a rewriter that applies them to every text file.

    python scripts/layout/moves.py --move      # git mv the files (once)
    python scripts/layout/moves.py --rewrite   # rewrite dotted and slashed paths everywhere (idempotent)

The rewriter is rerun after merging a branch that was written against the old paths.
"""

from __future__ import annotations

import argparse
import re
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
P = "hagil_service"

# old module or package (dotted, under hagil_service) -> new
MOVES: dict[str, str] = {
    "errors": "common.errors",
    "naming": "common.naming",
    "entrypoints": "common.plugins",
    "confusion": "common.confusion",
    "port_owner": "common.ports",
    "rpc.status": "common.status",
    "rpc.wrapping": "common.wrapping",
    "security.settings": "config.security",
    "registry.open": "config.registry",
    "security": "server.security",
    "console": "server.console",
    "features": "learning.features",
    "nn": "learning.nn",
    "memory": "learning.memory",
    "strategies": "learning.strategies",
    "data": "learning.data",
    "embedding": "learning.embedding",
    "openset.prior": "learning.openset.scores",
    "openset.temperature": "learning.openset.scores",
    "openset.metrics": "learning.openset.scores",
    "learning.openset.prior": "learning.openset.scores",
    "learning.openset.temperature": "learning.openset.scores",
    "learning.openset.metrics": "learning.openset.scores",
    "learning.openset.heldout": "learning.openset.calibration",
    "learning.openset.record": "learning.openset.calibration",
    "learning.openset.export": "learning.openset.scoring",
    "export.openset": "learning.openset.scoring",
    "export": "learning.export",
    "learner.open_scoring": "learning.openset.scoring",
    "learner": "learning.learner",
    "heldout.samples": "learning.openset.calibration",
    "heldout.calibration": "learning.openset.calibration",
    "openset": "learning.openset",
    "lifecycle.erasure": "lifecycle.erasure",
    "learner.lifecycle": "lifecycle.operations",
    "learning.learner.lifecycle": "lifecycle.operations",
    "learner.forgetting": "training.gate",
    "learning.learner.forgetting": "training.gate",
    "lifecycle.deletion": "lifecycle.erasure",
    "service.lifecycle": "lifecycle.jobs",
    "service.deletion": "lifecycle.erasure",
    "service.add_class": "training.add_class",
    "service.jobs": "training.jobs",
    "service.journal": "training.journal",
    "service.runner": "training.runner",
    "service.training": "training.workers",
    "service.teaching": "training.teaching",
    "service.confusability": "training.confusability",
    "service.gate": "training.gate",
    "service.limits": "serving.limits.limits",
    "service.admission": "serving.limits.admission",
    "service.answer_budget": "serving.limits.answer_budget",
    "service.connections": "serving.limits.connections",
    "service.response_size": "serving.limits.response_size",
    "service.deadline": "serving.limits.deadline",
    "service.decoding": "serving.input.decoding",
    "service.decode_pool": "serving.input.decode_pool",
    "service.detection": "serving.input.detection",
    "service.backends": "serving.input.backends",
    "service.server": "server.server",
    "service.servicer": "server.servicer",
    "service.handlers": "server.handlers",
    "service.interceptors": "server.interceptors",
    "service.convert": "server.convert",
    "service.manager": "server.manager",
    "service": "serving",
}
TEXT = {".py", ".pyi", ".toml", ".md", ".sh", ".cfg", ".ini", ".yaml", ".yml", ".txt", ".json", ".cpp", ".js"}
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
        if Path(f).suffix in TEXT and not (set(Path(f).parts) & SKIP) and f != "scripts/layout/moves.py"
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


def move() -> None:
    base = ROOT / P
    for old, new in MOVES.items():
        src = base / old.replace(".", "/")
        dst = base / new.replace(".", "/")
        if not src.exists():
            src = src.with_suffix(".py")
            dst = dst.with_suffix(".py")
        if src == dst or not src.exists():
            continue
        if src.is_dir() and dst.is_dir():  # merge a package into an existing one
            for child in src.iterdir():
                if child.name != "__pycache__" and not (dst / child.name).exists():
                    subprocess.run(["git", "mv", str(child), str(dst / child.name)], cwd=ROOT, check=True)
            continue
        dst.parent.mkdir(parents=True, exist_ok=True)
        init = dst.parent / "__init__.py"
        if not init.exists():
            init.write_text(f'"""{dst.parent.name}."""\n')
            subprocess.run(["git", "add", str(init)], cwd=ROOT, check=True)
        subprocess.run(["git", "mv", str(src), str(dst)], cwd=ROOT, check=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--move", action="store_true")
    ap.add_argument("--rewrite", action="store_true")
    a = ap.parse_args()
    if a.move:
        move()
    if a.rewrite:
        print(f"rewrote {rewrite()} files")
