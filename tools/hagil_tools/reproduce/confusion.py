"""Where the errors on Massey go: a ceiling that the paper's data does not have.

Massey labels the same ASL hand shape twice (0/o, 2/v, 6/w; 1 and d, 9 and f are nearly the same),
so a landmark classifier cannot be right on both classes of a pair. This experiment trains the
non-incremental HagilNet on the subject split and reports its accuracy as is, with the identical
pairs merged, and with the near-identical ones merged too: how much of the gap to the paper is
the data rather than the method.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from hagil_service.common.confusion import confusion_matrix
from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import IncrementalLearner
from hagil_tools.experiments import SplitConfig
from hagil_tools.experiments.protocol import make_split
from hagil_tools.reproduce.base import (
    EPOCHS_FIRST,
    MASSEY,
    Experiment,
    ExperimentOutput,
    Progress,
    RenderContext,
    Settings,
    learner,
)
from hagil_tools.reproduce.common import write_outputs
from hagil_tools.reproduce.report import table

IDENTICAL = (("0", "o"), ("2", "v"), ("6", "w"))
"""Pairs that ASL signs with one hand shape (told apart by context, not by the hand)."""
NEAR_IDENTICAL = (("1", "d"), ("9", "f"))
"""Pairs whose hand shapes differ by one finger's contact, hard to see in 2D landmarks."""


def merged_accuracy(true: np.ndarray, pred: np.ndarray, pairs: tuple[tuple[str, str], ...]) -> float:
    """Accuracy in % when each pair counts as one class."""
    alias = {b: a for a, b in pairs}
    t = np.array([alias.get(c, c) for c in true])
    p = np.array([alias.get(c, c) for c in pred])
    return float((t == p).mean() * 100)


def top_errors(cm: np.ndarray, classes: list[str], n: int = 10) -> list[tuple[str, str, int]]:
    """The ``n`` most frequent (true, predicted, count) off-diagonal cells of a confusion matrix."""
    off = cm.copy()
    np.fill_diagonal(off, 0)
    cells = [(classes[i], classes[j], int(off[i, j])) for i, j in zip(*np.nonzero(off), strict=True)]
    return sorted(cells, key=lambda e: -e[2])[:n]


def confusion_counts(
    true: np.ndarray, pred: np.ndarray, classes: list[str]
) -> tuple[np.ndarray, list[tuple[str, str, int]]]:
    """Confusion matrix (rows true) and the most frequent (true, predicted, count) errors."""
    index = {c: i for i, c in enumerate(classes)}
    rows = np.array([index[c] for c in true], np.int64)
    cm = confusion_matrix(rows, np.array([index[c] for c in pred], np.int64), len(classes))
    return cm, top_errors(cm, classes)


class ConfusionAnalysis(Experiment):
    name = "confusion"
    title = "Where the errors go on Massey (all classes in one task, split by subject)"
    paper_ref = "no counterpart (UniPd has no classes that share a hand shape)"

    def runs(self, s: Settings) -> int:
        return 1 if s.quick else 3

    def steps(self, s: Settings) -> int:
        return self.runs(s)

    def measure(
        self, s: Settings, paths: dict[str, Path], progress: Progress | None = None
    ) -> dict[str, Any]:
        data = load_dataset(paths[MASSEY])
        split = make_split(data, SplitConfig())
        train, test = split.train, split.test
        if s.quick:  # the pairs and a few other classes, so the smoke test still sees merging
            keep = [c for pair in IDENTICAL for c in pair] + ["a", "b"]
            train = train.subset(np.isin(np.array(train.class_names)[train.labels], keep))
            test = test.subset(np.isin(np.array(test.class_names)[test.labels], keep))
        classes = sorted({str(train.class_names[i]) for i in np.unique(train.labels)})
        true_names = np.array(test.class_names)[test.labels]
        train_names = np.array(train.class_names)[train.labels]
        per_class = {c: train.landmarks[train_names == c] for c in classes}
        total = np.zeros((len(classes), len(classes)), dtype=np.int64)
        per_run: list[dict[str, float]] = []
        threads = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            for run in range(self.runs(s)):
                lc = learner("joint", params={"epochs_first": s.epochs(EPOCHS_FIRST)})
                lrn = IncrementalLearner(lc.model_copy(update={"seed": s.seed * 1000 + run}))
                lrn.learn(per_class)
                pred = np.array(lrn.class_names)[lrn.predict(test.landmarks).labels]
                cm, _ = confusion_counts(true_names, pred, classes)
                total += cm
                per_run.append(
                    {
                        "accuracy": float((pred == true_names).mean() * 100),
                        "identical_merged": merged_accuracy(true_names, pred, IDENTICAL),
                        "all_pairs_merged": merged_accuracy(true_names, pred, IDENTICAL + NEAR_IDENTICAL),
                    }
                )
                if progress is not None:
                    progress(1)
        finally:
            torch.set_num_threads(threads)
        errors = top_errors(total, classes, n=len(classes) ** 2)
        alias = {c: frozenset(p) for p in IDENTICAL + NEAR_IDENTICAL for c in p}
        n_errors = sum(n for _, _, n in errors)
        in_pairs = sum(n for t, p, n in errors if t in alias and p in alias[t])
        return {
            "dataset": data.name,
            "split": split.description,
            "classes": classes,
            "test_samples": int(len(true_names)),
            "runs": per_run,
            "confusion_matrix": total.tolist(),
            "top_errors": errors[:10],
            "errors_within_pairs_share": in_pairs / n_errors * 100 if n_errors else 0.0,
        }

    def render(self, ctx: RenderContext, variants: list[Any]) -> ExperimentOutput:
        from hagil_client.plots import confusion_matrix_plot

        m = ctx.measured
        runs = m["runs"]

        def stat(key: str) -> str:
            v = np.array([r[key] for r in runs])
            return f"{v.mean():.2f} ± {v.std():.2f}"

        pairs = ", ".join("/".join(p) for p in IDENTICAL)
        near = ", ".join("/".join(p) for p in NEAR_IDENTICAL)
        body = (
            f"HagilNet (HAGIL features, {EPOCHS_FIRST} epochs) trained on all classes of `{m['dataset']}` at "
            f"once, {m['split']}, {len(runs)} seeds, {m['test_samples']} test hands.\n\n"
        )
        body += table(
            ["scoring", "accuracy (%)"],
            [
                ["every class on its own", stat("accuracy")],
                [f"identical hand shapes merged ({pairs})", stat("identical_merged")],
                [f"and near-identical ones ({near})", stat("all_pairs_merged")],
            ],
        )
        body += (
            f"\n{m['errors_within_pairs_share']:.0f} % of all errors fall inside these five pairs. "
            "Most frequent errors (true → predicted, summed over seeds): "
            + ", ".join(f"{t} → {p} ({n})" for t, p, n in m["top_errors"][:8])
            + ".\n"
        )
        fig = confusion_matrix_plot(
            np.array(m["confusion_matrix"]),
            m["classes"],
            ctx.out / "confusion.png",
            title=f"Massey, {m['split']}: confusions summed over {len(runs)} seeds",
        )
        headline = (
            f"{stat('accuracy')} as is, {stat('identical_merged')} with {pairs} merged, "
            f"{m['errors_within_pairs_share']:.0f} % of errors within the pairs"
        )
        return write_outputs(self, ctx, [], body, [fig], extra_json={"measured": m}, headline=headline)
