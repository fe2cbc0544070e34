"""Fit the shipped open-set prior (hagil_service/learning/openset/prior.json) from ../shared/datasets.

Derived statistics, nothing else, go into the package:

1. ``average_hand``: the mean canonical hand (mirror, rotation, scale removed) of borisgraudt and
   kazuhito00_keypoints (21 x 2). Known-ness is the cosine of a hand's features, centred on the
   features of this hand, to the class means (SimpleShot's "CL2N", Wang et al. 2019, with the
   base-data mean as centre): without a centre every hand's 670 features point the same way.
2. ``quantiles``: for each true-positive rate, the known-ness that a new person's hand of a taught
   class reaches with that probability, from Massey's five people in the user's regime (teach 1-20
   photos per class of 2-10 classes from one person, score the other four). This is the part that
   no single model's own photos can tell: how much farther a stranger's hand is than the teacher's.
   ``quantiles_by_shots`` the same for each number of photos per class: class means of more photos
   lie nearer everyone's hands, so the threshold can rise with them and reject more unknown hands.
3. ``temperature``: per built-in strategy with a prior (iCaRL on the features, ncm on hand-v1), the
   one temperature that makes that model's class probabilities calibrated (least NLL) on those
   strangers' hands (Guo et al. 2017, temperature scaling), since a version's held-out hands (its
   teachers') would call for none.
4. ``spaces["hand-v1"]``: the quantile tables of (2) in the hand-v1 embedding's space (the service
   default), measured with hand-v1's recipe pretrained on borisgraudt and kazuhito00 only, since the
   shipped weights saw Massey's people (about 20 s to pretrain; cached under build/embeddings).

Deterministic: ``python scripts/openset_prior/fit.py --check`` recomputes and compares.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from hagil_service.learning.data import LandmarkDataset, load_dataset  # noqa: E402
from hagil_service.learning.features.canonical import Invariance, canonicalize  # noqa: E402
from hagil_service.learning.openset.scores import PRIOR_PATH, PriorSpace  # noqa: E402

DATASETS = ROOT.parent / "shared" / "datasets"
CACHE = ROOT / "build" / "embeddings"
TPRS = [round(x, 2) for x in np.arange(0.05, 1.0, 0.05)] + [0.97, 0.98, 0.99]
SHOTS, VOCAB, SEEDS = (1, 3, 5, 10, 20), (2, 3, 5, 10), 20


def fingerprint(*arrays: np.ndarray) -> str:
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def quantile_tables(space: PriorSpace, massey: LandmarkDataset) -> dict[str, object]:
    """How Massey's people score against one teacher's class means in ``space``: the known-ness a
    new person's hand of a taught class reaches with each probability, pooled and per shots."""
    feats = space.embed(massey.landmarks[:, :, :2])
    y, s = massey.labels, massey.subjects
    scores: list[np.ndarray] = []
    by_shots: dict[int, list[np.ndarray]] = {k: [] for k in SHOTS}
    for vocab in VOCAB:
        for shots in SHOTS:
            for seed in range(SEEDS):
                rng = np.random.default_rng(1000 * vocab + 10 * shots + seed)
                teacher = int(rng.integers(1, 6))
                classes = np.sort(rng.choice(len(massey.class_names), vocab, replace=False))
                means = []
                for c in classes:
                    idx = np.flatnonzero((y == c) & (s == teacher))
                    means.append(feats[rng.choice(idx, min(shots, len(idx)), replace=False)].mean(axis=0))
                m = np.stack(means)
                m /= np.linalg.norm(m, axis=1, keepdims=True)
                test = (s != teacher) & np.isin(y, classes)
                scores.append((feats[test] @ m.T).max(axis=1))
                by_shots[shots].append(scores[-1])
    known = np.concatenate(scores)
    return {
        "quantiles": {f"{t:.2f}": round(float(np.quantile(known, 1.0 - t)), 6) for t in TPRS},
        "quantiles_by_shots": {
            str(k): {f"{t:.2f}": round(float(np.quantile(np.concatenate(v), 1.0 - t)), 6) for t in TPRS}
            for k, v in by_shots.items()
        },
        "hands_scored": int(len(known)),
    }


def embedding_table(massey: LandmarkDataset, datasets: Path, cache: Path) -> dict[str, object]:
    """hand-v1's table, measured with the same recipe pretrained WITHOUT Massey (borisgraudt and
    kazuhito00 only): the shipped hand-v1 saw Massey's people, so their scores in it would say how
    far a person it was trained on falls, not a new one."""
    from hagil_service.learning.embedding.evaluate import pretrained_without
    from hagil_service.learning.embedding.shipped import hand_v1

    emb, others = pretrained_without("massey_asl_mediapipe", datasets, cache, "hand-v1-without-massey")
    return {
        **quantile_tables(PriorSpace.of_embedding(emb), massey),
        "space": "cosine to class means of the hand-v1 embedding of the canonical hand, centred on its "
        "pretraining mean",
        "fitted_on": {
            "quantiles": f"massey_asl_mediapipe: teach one person, score the other four, in hand-v1's recipe "
            f"pretrained on {', '.join(others)} only (weights {emb.weights_hash[:16]})",
            "shipped_weights_sha256": hand_v1().weights_hash,
        },
    }


def fit(datasets: Path = DATASETS, cache: Path = CACHE) -> dict[str, object]:
    boris = load_dataset(datasets / "borisgraudt_asl_letters")
    kaz = load_dataset(datasets / "kazuhito00_keypoints")
    base = np.concatenate([boris.landmarks[:, :, :2], kaz.landmarks[:, :, :2]]).astype(np.float32)
    average = canonicalize(base, Invariance(True, True, True)).mean(axis=0).astype(np.float32)
    massey = load_dataset(datasets / "massey_asl_mediapipe")
    tables = quantile_tables(PriorSpace.of_average_hand(average), massey)
    temperature = {"icarl": fit_temperature(massey, "icarl"), "ncm": ncm_temperature(massey, datasets, cache)}
    return {
        "format": 1,
        "space": "cosine to class means of AllEuclidean+WristDiff+AllDiff (x, y) of the canonical hand, "
        "centred on the average hand's",
        "average_hand": np.round(average, 6).tolist(),
        "quantiles": tables["quantiles"],
        "quantiles_by_shots": tables["quantiles_by_shots"],
        "temperature": temperature,
        "fitted_on": {
            "average_hand": ["borisgraudt_asl_letters", "kazuhito00_keypoints"],
            "quantiles": "massey_asl_mediapipe: teach one person, score the other four",
            "data_fingerprint": fingerprint(base, massey.landmarks, massey.labels, massey.subjects),
            "hands_scored": tables["hands_scored"],
        },
        "spaces": {"hand-v1": embedding_table(massey, datasets, cache)},
    }


def ncm_temperature(massey: LandmarkDataset, datasets: Path, cache: Path) -> float:
    """ncm's temperature on frozen hand-v1 (the service default), with hand-v1's recipe pretrained
    without Massey registered in its place while fitting: strangers, not people it was trained on."""
    from hagil_service.learning.embedding.evaluate import pretrained_without
    from hagil_service.learning.embedding.registry import register_embedding
    from hagil_service.learning.embedding.shipped import hand_v1

    shipped = hand_v1()
    pretrained_without("massey_asl_mediapipe", datasets, cache, "hand-v1")
    try:
        return fit_temperature(massey, "ncm")
    finally:
        register_embedding(shipped)


def fit_temperature(massey: LandmarkDataset, strategy: str) -> float:
    """Least-NLL temperature of ``strategy``'s probabilities on new people's hands, in the model
    settings' defaults for it (ncm: on frozen hand-v1; iCaRL: on the canonical features)."""
    from hagil_service.config import ModelSettings
    from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
    from hagil_service.learning.openset import scores as temperature
    from hagil_service.learning.openset.calibration import split_holdout

    logps, ys = [], []
    for vocab, shots in ((3, 1), (3, 5), (5, 3), (5, 5), (10, 5), (10, 20)):
        for seed in range(3):
            rng = np.random.default_rng(7 * vocab + shots + 100 * seed)
            teacher = int(rng.integers(1, 6))
            classes = np.sort(rng.choice(len(massey.class_names), vocab, replace=False))
            samples = {}
            for c in classes:
                idx = np.flatnonzero((massey.labels == c) & (massey.subjects == teacher))
                samples[massey.class_names[c]] = massey.landmarks[
                    rng.choice(idx, min(shots, len(idx)), replace=False)
                ]
            fields = {**ModelSettings(strategy=strategy).learner_fields(), "seed": seed}
            learner = IncrementalLearner(LearnerConfig.model_validate(fields))
            learner.learn(split_holdout(samples, 0.2, np.random.default_rng(seed))[0])
            test = np.flatnonzero((massey.subjects != teacher) & np.isin(massey.labels, classes))
            logps.append(np.log(np.maximum(learner.raw_scores(massey.landmarks[test]), 1e-30)))
            ys.append(np.searchsorted(classes, massey.labels[test]))
    costs = [
        sum(temperature.nll(lp, y, t) for lp, y in zip(logps, ys, strict=True)) for t in temperature.GRID
    ]
    return round(float(temperature.GRID[int(np.argmin(costs))]), 4)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, allow_abbrev=False)
    ap.add_argument("--check", action="store_true", help="compare with the shipped file, write nothing")
    ap.add_argument("--datasets", type=Path, default=DATASETS)
    ap.add_argument("--cache", type=Path, default=CACHE, help="where pretrained embeddings are kept")
    args = ap.parse_args()
    prior = fit(args.datasets, args.cache)
    text = json.dumps(prior, indent=1) + "\n"
    if args.check:
        same = PRIOR_PATH.read_text() == text
        print("shipped prior matches" if same else "shipped prior differs: re-run without --check")
        return 0 if same else 1
    PRIOR_PATH.write_text(text)
    spaces = prior["spaces"]
    assert isinstance(spaces, dict)
    print(
        f"wrote {PRIOR_PATH} ({prior['fitted_on']['hands_scored']} hands; q at tpr 0.95: "
        f"{prior['quantiles']['0.95']}; in hand-v1: {spaces['hand-v1']['quantiles']['0.95']})"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
