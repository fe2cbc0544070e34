"""What ``hagil bench fewshot`` prints and draws: a table per data set, top-1 and acceptance against shots.

One row per cell; each figure column holds the methods' means in the order of the legend
(``a / b / c``), so the methods of one run sit side by side.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hagil_tools.bench.fewshot_splits import TRANSFORMS

COLUMNS = (
    ("top1", "top-1"),
    ("accepted", "accepted"),
    ("accepted_correct", "acc+right"),
    ("unknown_rejected", "unk. rejected"),
    ("auroc", "AUROC"),
    ("drop_mirrored", "drop mirror"),
    ("drop_rotated", "drop rotate"),
    ("drop_scaled", "drop scale"),
)


def _value(cell: dict[str, Any], method: str, figure: str) -> str:
    m = cell.get("methods", {}).get(method)
    if m is None or m[figure]["mean"] is None:
        return "-"
    v = m[figure]["mean"]
    return f"{v:.3f}" if figure == "auroc" else f"{v:.0f}" if abs(v) >= 9.95 else f"{v:.1f}"


def _rows(result: dict[str, Any], methods: Sequence[str]) -> list[list[str]]:
    rows = []
    for c in result["cells"]:
        if "cannot" in c:
            continue
        head = [str(c["people"]), str(c["vocab"]), str(c["shots"]), str(c["runs"])]
        rows.append(head + [" / ".join(_value(c, m, f) for m in methods) for f, _ in COLUMNS])
    return rows


def cannot_lines(result: dict[str, Any]) -> list[str]:
    """The cells a data set cannot give, grouped by why."""
    why: dict[str, list[str]] = {}
    for c in result["cells"]:
        if "cannot" in c:
            why.setdefault(c["cannot"], []).append(f"{c['people']}p/{c['vocab']}v/{c['shots']}s")
        elif c.get("runs_not_drawn"):
            why.setdefault("some runs not drawn: " + "; ".join(c["runs_not_drawn"]), []).append(
                f"{c['people']}p/{c['vocab']}v/{c['shots']}s ({c['runs']} runs)"
            )
    return [f"{reason}: {', '.join(cells)}" for reason, cells in why.items()]


def table(result: dict[str, Any], methods: Sequence[str], markdown: bool = False) -> str:
    """The data set's cells as aligned text (or markdown), with what it teaches, tests and cannot give."""
    header = ["people", "vocab", "shots", "runs"] + [label for _, label in COLUMNS]
    rows = _rows(result, methods)
    about = [
        f"teach: {result['teach']}",
        f"test: {result['test']}",
        f"each figure column: {' / '.join(methods)} (shares in %, drops in points of top-1)",
    ]
    if "embedding" in result:  # runs before the held-out embedding did not record it
        emb = result["embedding"]
        about.append(f"hand-v1 (known-ness space): {emb['hand-v1']} (weights {emb['weights_sha256']})")
    cannot = [f"cannot give: {line}" for line in cannot_lines(result)]
    if markdown:
        lines = [f"**{result['dataset']}**", ""] + [f"- {a}" for a in about + cannot] + [""]
        lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(header)]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    lines = [f"== {result['dataset']}"] + [f"   {a}" for a in about] + [fmt.format(*header)]
    return "\n".join(lines + [fmt.format(*r) for r in rows] + [f"   {c}" for c in cannot])


def plot(results: Sequence[dict[str, Any]], methods: Sequence[str], path: Path, vocab: int | str) -> Path:
    """Per data set: top-1 and known hands accepted against shots, one line per method (1 person
    teaching; the vocabulary ``vocab``, else the largest the data set has)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(results), 2, figsize=(9, 2.8 * len(results)), squeeze=False)
    for row, res in zip(axes, results, strict=True):
        cells = [c for c in res["cells"] if "methods" in c and c["people"] == 1]
        sizes = {c["vocab"] for c in cells}
        chosen = (
            vocab if vocab in sizes else max(sizes, key=lambda v: 10**6 if v == "all" else v, default=None)
        )
        cells = sorted((c for c in cells if c["vocab"] == chosen), key=lambda c: c["shots"])
        for ax, (figure, label) in zip(
            row, (("top1", "top-1 (%)"), ("accepted", "known accepted (%)")), strict=True
        ):
            for m in methods:
                pts = [(c["shots"], c["methods"][m][figure]["mean"]) for c in cells if m in c["methods"]]
                pts = [(s, v) for s, v in pts if v is not None]
                if pts:
                    ax.plot(*zip(*pts, strict=True), marker="o", label=m)
            ax.set(xscale="log", xlabel="photos per class", ylabel=label, ylim=(0, 102))
            ax.minorticks_off()
            ax.set_xticks([c["shots"] for c in cells], [str(c["shots"]) for c in cells])
            ax.set_title(f"{res['dataset']}: vocabulary {chosen}, 1 person teaching", fontsize=9)
            ax.grid(alpha=0.3)
        row[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def _worst(cells: list[dict[str, Any]], method: str, value: Any, want_high: bool) -> tuple[float, str] | None:
    """The worst cell's value (lowest when ``want_high``) and its name; None when no cell has one."""
    pairs = []
    for c in cells:
        v = value(c["methods"]) if method in c["methods"] else None
        if v is not None:
            pairs.append((v, f"{c['vocab']}v/{c['shots']}s"))
    if not pairs:
        return None
    return min(pairs) if want_high else max(pairs)


def target_lines(result: dict[str, Any], method: str, baselines: Sequence[str]) -> list[str]:
    """Issue 21's targets for ``method``, taught by one person: the worst cell of each, pass or not."""
    cells = [c for c in result["cells"] if "methods" in c and c["people"] == 1]

    def mean(ms: dict[str, Any], m: str, f: str) -> float | None:
        return ms[m][f]["mean"] if m in ms else None

    def diff(ms: dict[str, Any], f: str, against: Sequence[str]) -> float | None:
        own, others = mean(ms, method, f), [mean(ms, b, f) for b in against]
        if own is None or any(o is None for o in others) or not others:
            return None
        return own - max(o for o in others if o is not None)

    checks: list[tuple[str, list[dict[str, Any]], Any, bool, float]] = [
        ("known accepted, 3+ shots >= 90", [c for c in cells if c["shots"] >= 3],
         lambda ms: mean(ms, method, "accepted"), True, 90.0),
        *((f"top-1 drop {t}, 3+ shots <= 1", [c for c in cells if c["shots"] >= 3],
           lambda ms, t=t: mean(ms, method, f"drop_{t}"), False, 1.0) for t in TRANSFORMS),
        ("top-1 at 5 shots - best baseline >= 0", [c for c in cells if c["shots"] == 5],
         lambda ms: diff(ms, "top1", baselines), True, 0.0),
        ("unknown rejected at 5 shots >= 50", [c for c in cells if c["shots"] == 5],
         lambda ms: mean(ms, method, "unknown_rejected"), True, 50.0),
        ("unknown rejected at 20 shots >= 65", [c for c in cells if c["shots"] == 20],
         lambda ms: mean(ms, method, "unknown_rejected"), True, 65.0),
        (f"AUROC - {baselines[0]}'s >= 0", cells, lambda ms: diff(ms, "auroc", baselines[:1]), True, 0.0),
    ]  # fmt: skip
    lines = []
    for label, chosen, value, high, bound in checks:
        worst = _worst(chosen, method, value, high)
        if worst is None:
            lines.append(f"   {label}: no cell")
            continue
        v, where = worst
        ok = v >= bound if high else v <= bound
        shown = f"{v:+.3f}" if "AUROC" in label else f"{v:.1f}"
        lines.append(f"   {'met    ' if ok else 'NOT met'} {label}: worst {shown} ({where})")
    return [f"== {result['dataset']}: issue 21's targets for {method}, 1 person teaching"] + lines
