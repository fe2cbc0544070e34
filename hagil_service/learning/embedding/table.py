"""Markdown tables of embedding.evaluate JSON: ``python -m hagil_service.learning.embedding.table F.json``."""

from __future__ import annotations

import json
import sys
from pathlib import Path

COLUMNS = ("top1_plain", "top1_mirrored", "top1_rotated", "top1_scaled")


def table(summary: list[dict], loss: str) -> str:
    protocol = summary[0]["protocol"]
    methods = list(dict.fromkeys(s["method"] for s in summary))
    shots = sorted({s["shots"] for s in summary})
    out = [
        f"**{protocol}** (embedding loss {loss}): top-1 %, plain test set, mean ± std over runs and folds",
        "",
    ]
    out.append(
        "| method | " + " | ".join(f"{k} shot{'s' * (k > 1)}" for k in shots) + " | AUROC 5 shots | "
        "5 shots mirrored / rotated / scaled |"
    )
    out.append("|---" * (len(shots) + 3) + "|")
    for m in methods:
        cells = {s["shots"]: s for s in summary if s["method"] == m and "top1_plain" in s}
        au = [s for s in summary if s["method"] == m and "auroc" in s]
        row = [
            f"{cells[k]['top1_plain']:.1f} ± {cells[k]['top1_plain_std']:.1f}" if k in cells else "-"
            for k in shots
        ]
        five = cells.get(5)
        var = " / ".join(f"{five[c]:.1f}" for c in COLUMNS[1:]) if five else "-"
        auc = f"{au[0]['auroc']:.3f}" if au else "-"
        out.append(f"| {m} | " + " | ".join(row) + f" | {auc} | {var} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    for path in argv if argv is not None else sys.argv[1:]:
        doc = json.loads(Path(path).read_text())
        print(table(doc["summary"], doc["config"].get("loss", "?")))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
