"""Open-set benchmark: how well the known-ness score tells taught gestures from others, on real data.

Each run learns a random share of the classes with the paper's protocol (2 classes, then 1 per
task); the test hands of the other classes are the unknowns. It reports the AUROC and FPR at 95 %
TPR of the model's score beside MSP (Hendrycks & Gimpel 2017) and every other candidate of
``hagil_service.learning.openset.scores`` in the same runs, the operating point at the threshold calibrated
on held-out samples as the service does, and one-class detectors for each class.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from hagil_service.cli.argtypes import int_at_least, positive_int
from hagil_service.learning.data import LandmarkDataset, load_dataset
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset import SCORE_KINDS, auroc, fit_score, fpr_at_tpr, knownness, roc_curve
from hagil_service.learning.strategies.base import mlp_np
from hagil_tools.cli.experiment import int_list
from hagil_tools.experiments.protocol import SplitConfig, make_split, make_tasks

DEFAULT_DATASET = Path(__file__).resolve().parents[3].parent / "shared/datasets/massey_asl_mediapipe"
HOLDOUT = 0.2  # the service's training.holdout_fraction default
SAME_SHAPE = "0/o,2/v,6/w"
"""Massey's identical pairs (docs/RESULTS.md, confusion): no score can tell such an unknown from its twin."""


def _fraction(text: str) -> float:
    """A share of the classes strictly between 0 and 1: some known, some left as unknowns."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"expected a share between 0 and 1 (both excluded), got {value}")
    return value


def _pairs(text: str) -> list[tuple[str, str]]:
    pairs = [tuple(p.split("/")) for p in text.split(",") if p.strip()]
    if any(len(p) != 2 for p in pairs):
        raise argparse.ArgumentTypeError(f"expected pairs like 0/o,2/v, got {text!r}")
    return [(a.strip(), b.strip()) for a, b in pairs]  # type: ignore[misc]


def _twin_known(data: LandmarkDataset, labels: np.ndarray, known: list[int], pairs: Any) -> np.ndarray:
    """Per hand: whether its class's same-shape twin is among the known classes."""
    names = list(data.class_names)
    twin = {}
    for a, b in pairs:
        if a in names and b in names:
            twin[names.index(a)], twin[names.index(b)] = names.index(b), names.index(a)
    return np.array([twin.get(int(c), -1) in known for c in labels], dtype=bool)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--dataset", type=Path, default=DEFAULT_DATASET, help="landmark .npz (or its folder)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--test-subjects", type=int_list, default=None, help="subjects held out, e.g. 3,4")
    g.add_argument("--split", choices=("frame-blocks",), default=None, help="hold out the last frame block")
    p.add_argument("--known-fraction", type=_fraction, default=0.5, help="share of the classes taught")
    p.add_argument("--strategy", default="icarl")
    p.add_argument("--runs", type=positive_int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--target-tpr", type=_fraction, default=0.95, help="calibration target (open_set.target_tpr)"
    )
    p.add_argument("--spread", type=float, default=None, help="calibration spread (default: the learner's)")
    p.add_argument(
        "--one-class",
        type=int_at_least(0),
        default=None,
        help="one-class models for this many classes (all; 0: none)",
    )
    p.add_argument(
        "--same-shape",
        type=_pairs,
        default=_pairs(SAME_SHAPE),
        help="class pairs that are one hand shape under two names (ASL: 0/o, 2/v, 6/w); the AUROC is "
        "also reported without the unknown hands whose twin is known",
    )
    p.add_argument("--plot-dir", type=Path, default=None, help="write ROC and histogram PNGs here")
    p.add_argument("--json", type=Path, default=None)


def _held_out(
    data: LandmarkDataset, classes: list[int], rng: np.random.Generator
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    train, held = {}, {}
    for c in classes:
        a = data.landmarks[data.labels == c]
        order = rng.permutation(len(a))
        k = min(max(1, round(len(a) * HOLDOUT)), len(a) - 1)
        held[c], train[c] = a[order[:k]], a[order[k:]]
    return train, held


def one_run(data: LandmarkDataset, split: Any, args: argparse.Namespace, run: int) -> dict[str, Any]:
    rng = np.random.default_rng(args.seed * 1000 + run)
    n_cls = len(data.class_names)
    taught = min(n_cls - 1, max(2, round(n_cls * args.known_fraction)))  # leave some classes unknown
    known = sorted(rng.permutation(n_cls)[:taught].tolist())
    tasks = [[known[i] for i in t] for t in make_tasks(len(known), 2, 1, rng)]
    train, held = _held_out(split.train, known, rng)
    learner = IncrementalLearner(LearnerConfig(strategy=args.strategy, seed=args.seed * 1000 + run))
    for task in tasks:
        learner.learn({data.class_names[c]: train[c] for c in task})
    cal = learner.calibrate_open_set(
        {data.class_names[c]: held[c] for c in known}, args.target_tpr, args.spread
    )
    test = split.test
    is_known = np.isin(test.labels, known)
    pred = learner.predict(test.landmarks, open_set=True)
    sk, su = pred.knownness[is_known], pred.knownness[~is_known]  # type: ignore[index]
    truth = np.array([data.class_names[c] for c in test.labels[is_known]])
    out: dict[str, Any] = {
        "score": cal.kind,
        "auroc": auroc(sk, su),
        "fpr_at_95_tpr": fpr_at_tpr(sk, su),
        "auroc_without_same_shape": auroc(
            sk,
            pred.knownness[~is_known & ~_twin_known(data, test.labels, known, args.same_shape)],  # type: ignore[index]
        ),
        "known_accepted": float((sk >= cal.threshold).mean()),
        "unknown_rejected": float((su < cal.threshold).mean()),
        "known_accuracy": float((np.array(pred.names)[is_known] == truth).mean() * 100),
        "threshold": cal.threshold,
        "calibration_samples": cal.samples,
        "_known": sk,
        "_unknown": su,
    }
    # Every candidate in the same run, on the same features (fitted on the exemplars).
    body, head = learner.net.numpy_layers()
    assert head is not None
    f = mlp_np(learner.extractor(test.landmarks), body)
    z = f @ head[0] + head[1]
    mx, my = learner.memory.arrays()
    fe = mlp_np(mx, body) if len(mx) else f[:0]
    for kind in SCORE_KINDS:
        if kind not in ("msp", "energy") and len(fe) == 0:
            continue
        kwargs: dict[str, Any] = {"k": 3} if kind == "knn" else {}
        s = knownness(kind, fit_score(kind, fe, my, **kwargs), f, z)
        out[f"{kind}_auroc"] = auroc(s[is_known], s[~is_known])
        out[f"{kind}_fpr_at_95_tpr"] = fpr_at_tpr(s[is_known], s[~is_known])
        if kind == "msp":
            out["_msp_known"], out["_msp_unknown"] = s[is_known], s[~is_known]
    return out


def one_class(data: LandmarkDataset, split: Any, args: argparse.Namespace) -> dict[str, Any]:
    """A one-class model per class: acceptance of new people's hands of it, rejection of the rest."""
    rng = np.random.default_rng(args.seed)
    classes = rng.permutation(len(data.class_names))[: args.one_class].tolist()
    train, held = _held_out(split.train, classes, rng)
    rows, known_s, unknown_s = [], [], []
    for c in tqdm(classes, desc="one-class models", unit="class", leave=False):
        learner = IncrementalLearner(LearnerConfig(strategy=args.strategy))
        name = data.class_names[c]
        learner.learn({name: train[c]})
        cal = learner.calibrate_open_set({name: held[c]}, args.target_tpr)
        s = learner.knownness(split.test.landmarks)
        pos = split.test.labels == c
        rows.append(
            (auroc(s[pos], s[~pos]), (s[pos] >= cal.threshold).mean(), (s[~pos] < cal.threshold).mean())
        )
        known_s.append(s[pos] - cal.threshold)
        unknown_s.append(s[~pos] - cal.threshold)
    a = np.array(rows)
    return {
        "classes": len(classes),
        "auroc": float(a[:, 0].mean()),
        "accepted": float(a[:, 1].mean()),
        "rejected": float(a[:, 2].mean()),
        "_known": np.concatenate(known_s),
        "_unknown": np.concatenate(unknown_s),
    }


def _plots(runs: list[dict[str, Any]], oc: dict[str, Any], out_dir: Path, title: str) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out_dir.mkdir(parents=True, exist_ok=True)
    r0 = runs[0]
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for key, label in (("", f"{r0['score']} (AUROC {r0['auroc']:.3f})"), ("_msp", "MSP")):
        fpr, tpr = roc_curve(r0[f"{key}_known"], r0[f"{key}_unknown"])
        if key == "_msp":
            label += f" (AUROC {auroc(r0['_msp_known'], r0['_msp_unknown']):.3f})"
        ax[0].plot(fpr, tpr, label=label)
    ax[0].plot([0, 1], [0, 1], "k:", lw=0.8)
    ax[0].axhline(0.95, color="grey", lw=0.8, ls="--")
    ax[0].set(xlabel="unknown hands accepted (FPR)", ylabel="known hands accepted (TPR)", title="ROC, run 0")
    ax[0].legend(loc="lower right")
    both = np.concatenate([r0["_known"], r0["_unknown"]])
    bins = np.linspace(np.percentile(both, 2), both.max(), 40)  # the far tail of unknowns squashes the rest
    ax[1].hist(
        np.maximum(r0["_known"], bins[0]),
        bins=bins,
        alpha=0.6,
        density=True,
        label="known classes (new people)",
    )
    ax[1].hist(np.maximum(r0["_unknown"], bins[0]), bins=bins, alpha=0.6, density=True, label="other classes")
    ax[1].axvline(r0["threshold"], color="k", ls="--", label="calibrated threshold")
    ax[1].set(
        xlabel=f"known-ness ({r0['score']}; lowest 2 % piled at the left edge)",
        ylabel="density",
        title="scores, run 0",
    )
    ax[1].legend(loc="upper left", fontsize=8)
    if oc:
        bins = np.linspace(min(oc["_known"].min(), oc["_unknown"].min()), max(oc["_known"].max(), 0.05), 40)
        ax[2].hist(oc["_known"], bins=bins, alpha=0.6, density=True, label="its class (new people)")
        ax[2].hist(oc["_unknown"], bins=bins, alpha=0.6, density=True, label="other classes")
        ax[2].axvline(0.0, color="k", ls="--", label="calibrated threshold")
        ax[2].set(xlabel="known-ness - threshold", title=f"one-class models (AUROC {oc['auroc']:.3f})")
        ax[2].legend(loc="upper left", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    path = out_dir / "openset.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return [path]


def run(args: argparse.Namespace) -> int:
    from hagil_tools.cli.bench import emit

    torch.set_num_threads(1)
    data = load_dataset(args.dataset)
    if args.split == "frame-blocks":
        cfg = SplitConfig(kind="frame-blocks")
    elif args.test_subjects:
        cfg = SplitConfig(kind="subjects", test_subjects=args.test_subjects)
    else:
        cfg = SplitConfig()
    split = make_split(data, cfg, args.seed)
    runs = [one_run(data, split, args, r) for r in tqdm(range(args.runs), desc="open-set runs", unit="run")]
    oc = one_class(data, split, args) if args.one_class != 0 else {}

    def ms(key: str) -> dict[str, float]:
        v = np.array([r[key] for r in runs if key in r], dtype=float)
        return {"mean": float(v.mean()), "std": float(v.std())}

    res: dict[str, Any] = {
        "dataset": data.name,
        "split": split.description,
        "strategy": args.strategy,
        "runs": args.runs,
        "known_fraction": args.known_fraction,
        "score": runs[0]["score"],
        "auroc": ms("auroc"),
        "fpr_at_95_tpr": ms("fpr_at_95_tpr"),
        "auroc_without_same_shape": ms("auroc_without_same_shape"),
        "msp_auroc": ms("msp_auroc"),
        "msp_fpr_at_95_tpr": ms("msp_fpr_at_95_tpr"),
        "known_accepted": ms("known_accepted"),
        "unknown_rejected": ms("unknown_rejected"),
        "known_accuracy": ms("known_accuracy"),
        "candidates": {
            k: {"auroc": ms(f"{k}_auroc"), "fpr_at_95_tpr": ms(f"{k}_fpr_at_95_tpr")}
            for k in SCORE_KINDS
            if f"{k}_auroc" in runs[0]
        },
        "one_class": {k: v for k, v in oc.items() if not k.startswith("_")},
    }
    if args.plot_dir:
        res["plots"] = [str(p) for p in _plots(runs, oc, args.plot_dir, f"{data.name}, {split.description}")]
    emit(res, args.json)
    return 0
