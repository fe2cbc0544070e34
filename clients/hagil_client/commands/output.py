"""How the client commands print: text for people, ``--json`` for programs, progress bars on stderr."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence
from typing import Any

from hagil_client.types import Evaluation, Prediction, Progress, VersionInfo


def emit(args: argparse.Namespace, data: dict[str, Any], text: str) -> None:
    print(json.dumps(data, indent=2, ensure_ascii=False) if args.json else text)


def _pct(x: float | None) -> float | None:
    return None if x is None else round(100.0 * x, 2)


def version_dict(v: VersionInfo) -> dict[str, Any]:
    d = v.to_dict()
    acc = d.pop("accuracy")
    d["accuracy"] = {
        "overall": _pct(acc["overall"]),
        "new_classes": _pct(acc["new_classes"]),
        "old_classes": _pct(acc["old_classes"]),
        "per_class": {k: _pct(x) for k, x in acc["per_class"].items()},
        "samples": acc["samples"],
    }
    return d


def version_line(version: VersionInfo) -> str:
    acc = version.accuracy
    held_out = (
        f", held-out accuracy {100 * acc.overall:.1f}% on {acc.samples}" if acc.overall is not None else ""
    )
    return (
        f"model {version.model_id} version {version.version}: {', '.join(version.class_names)} "
        f"(+{', '.join(version.new_classes)}; trained {version.train_seconds:.1f} s{held_out})"
        + open_set_words(version)
    )


def open_set_words(v: VersionInfo) -> str:
    """The version's open-set threshold and the classes a new one looked like before it was taught."""
    words = ""
    os_ = v.open_set
    if os_:
        off = "" if os_.get("enabled", False) else " (open set off for this model)"
        # a server from before has_threshold and descriptions sends only a threshold (0.0: none)
        old_server = not os_.get("description") and bool(os_.get("threshold", 0.0))
        if not os_.get("has_threshold", False) and not old_server:
            words += f"; no unknown threshold: nothing is called unknown{off}"
        elif os_.get("description"):
            words += f"; {os_['description']}{off}"
        else:
            words += (
                f", unknown below {os_.get('threshold', 0.0):.3g} ({os_.get('score', '')}; accepts "
                f"{100 * os_.get('accepted', 0.0):.0f}% of {os_.get('samples', 0)} "
                f"{os_.get('source', '')} hands){off}"
            )
    looks = [c for c in v.confusable if c.get("when") == "before"]
    if looks:
        words += "; " + ", ".join(
            f"{c['new_class']} looks like {c['existing']} ({100 * c['share']:.0f}% of its samples)"
            for c in looks
        )
    after = [c for c in v.confusable if c.get("when") == "after"]
    if after:  # what is still confused once the new class is learned, on its held-out samples
        words += "; after training, held out: " + ", ".join(
            f"{c['new_class']} taken for {c['existing']} ({100 * c['share']:.0f}%)" for c in after
        )
    return words


def prediction_dict(p: Prediction, names: Sequence[str] | None = None) -> dict[str, Any]:
    hands = []
    for h in p.hands:
        hand = {
            "input_index": h.input_index,
            "label": h.label,
            "score": round(h.score, 6),
            "unknown": h.unknown,
            "knownness": round(h.knownness, 6),
            "model_version": p.model_version,
            "top_k": [{"label": lab, "score": round(s, 6)} for lab, s in h.top_k],
            "handedness": h.handedness,
        }
        if names is not None:
            hand["input"] = names[h.input_index]
        hands.append(hand)
    return {
        "model_id": p.model_id,
        "model_version": p.model_version,
        "hands": hands,
        "images_without_hand": p.images_without_hand,
        "images_unreadable": [{"input_index": i, "reason": r} for i, r in p.images_unreadable],
    }


def evaluation_dict(e: Evaluation) -> dict[str, Any]:
    return {
        "model_id": e.model_id,
        "model_version": e.model_version,
        "accuracy": _pct(e.accuracy),
        "samples": e.samples,
        "correct": e.correct,
        "unknown": e.unknown,
        "closed_set_correct": e.closed_set_correct,
        "closed_set_accuracy": _pct(e.closed_set_accuracy),
        "unknown_threshold": e.unknown_threshold,
        "per_class": {
            c.label: {
                "accuracy": _pct(c.accuracy),
                "precision": _pct(c.precision),
                "recall": _pct(c.recall),
                "samples": c.samples,
                "correct": c.correct,
                "unknown": c.unknown,
            }
            for c in e.per_class
        },
        "labels": e.labels,
        "confusion_matrix": e.confusion_matrix,
        "confusion_unknown": e.confusion_unknown,
        "per_task": [
            {"task": t.task_index, "classes": t.classes, "samples": t.samples, "accuracy": _pct(t.accuracy)}
            for t in e.per_task
        ],
        "images_without_hand": e.images_without_hand,
    }


def skip_reporter(
    args: argparse.Namespace, show: Callable[[Progress], None] | None
) -> tuple[Callable[[Progress], None], list[str]]:
    """Wrap ``show``: each image the server skipped as unreadable (--skip-unreadable) is printed on
    stderr as it is reported (also with --quiet; with --json it goes in the output instead)."""
    skipped: list[str] = []

    def seen(p: Progress) -> None:
        for why in p.skipped:
            skipped.append(why)
            if not args.json:
                print(f"skipped {why}", file=sys.stderr, flush=True)
        if show is not None:
            show(p)

    return seen, skipped


def progress_printer(
    args: argparse.Namespace,
) -> tuple[Callable[[Progress], None] | None, Callable[[], None]]:
    """(on_progress, close) for AddClass: bars for landmarks and epochs, server messages as lines."""
    if args.json or args.quiet:
        return None, lambda: None
    from tqdm import tqdm

    bar: dict[str, Any] = {}

    def show(p: Progress) -> None:
        if p.stage == "queued":
            if p.queue_position:  # a job that starts at once needs no line (its id: `hagil client jobs`)
                tqdm.write(f"queued (job {p.job_id}, {p.queue_position} ahead)", file=sys.stderr)
        elif p.stage == "extracting":
            b = bar.get("extract") or bar.setdefault(
                "extract", tqdm(total=p.images_total, desc="landmarks", unit="img", file=sys.stderr)
            )
            b.update(p.images_done - b.n)
        elif p.stage == "training" and p.epochs:
            if "extract" in bar:
                bar.pop("extract").close()
            b = bar.get("train") or bar.setdefault(
                "train", tqdm(total=p.epochs, desc="training", unit="epoch", file=sys.stderr)
            )
            b.update(p.epoch - b.n)
            b.set_postfix(loss=f"{p.loss:.3f}")
        elif p.stage == "evaluating":
            for b in bar.values():
                b.close()
        if p.message:
            tqdm.write(p.message, file=sys.stderr)

    def close() -> None:
        for b in bar.values():
            b.close()

    return show, close
