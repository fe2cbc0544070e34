"""Which space known-ness should be measured in, on Massey in the user's regime (docs/RESULTS.md
section 15): teach 1-20 photos per class of 2-10 classes from one person, score the other four.

Per cell (20 draws): AUROC of known hands against untaught ones (same-shape twins count as known), and
the share of untaught hands rejected at the threshold that accepts 95 % of the known ones (an oracle
threshold, the same rule for every space). hand-v1 is measured as shipped (it saw these people: the
leak) and in its recipe pretrained without Massey (what the bench and the prior use).

    .venv/bin/python scripts/openset_prior/compare_spaces.py      # about 3 minutes
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1].parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from hagil_service.learning.data import load_dataset  # noqa: E402
from hagil_service.learning.embedding.evaluate import pretrained_without  # noqa: E402
from hagil_service.learning.embedding.shipped import hand_v1  # noqa: E402
from hagil_service.learning.features import FeatureExtractor, FeatureSpec  # noqa: E402
from hagil_service.learning.openset import auroc  # noqa: E402
from hagil_service.learning.openset.scores import PriorSpace, l2_normalize, prior_space  # noqa: E402
from hagil_tools.bench.fewshot_splits import twin_classes  # noqa: E402

DATASETS = ROOT.parent / "shared" / "datasets"
CACHE = ROOT / "build" / "embeddings"


def spaces(lm: np.ndarray) -> dict[str, np.ndarray]:
    """Unit vectors of every hand in each candidate space."""
    features = prior_space()
    raw = l2_normalize(FeatureExtractor(FeatureSpec.parse(invariance="none"))(lm))
    norot = FeatureExtractor(FeatureSpec.parse(invariance="mirror+scale"))(lm) - features.centre
    held, _ = pretrained_without("massey_asl_mediapipe", DATASETS, CACHE, "hand-v1-without-massey")
    out = {
        "features": features.embed(lm),
        "features-norot": l2_normalize(norot),
        "ncm-raw": raw,
        "hand-v1 shipped (leaks)": PriorSpace.of_embedding(hand_v1()).embed(lm),
        "hand-v1 without Massey": PriorSpace.of_embedding(held).embed(lm),
    }
    out["hand-v1 without Massey + raw"] = np.concatenate([out["hand-v1 without Massey"], raw], 1) / np.sqrt(2)
    return out


def main() -> None:
    m = load_dataset(DATASETS / "massey_asl_mediapipe")
    lm, y, s = m.landmarks[:, :, :2].astype(np.float32), m.labels, m.subjects
    twins = twin_classes(list(m.class_names))
    space = spaces(lm)
    print("cell  " + "  ".join(f"{n}: AUROC / rejected %" for n in space))
    for vocab in (2, 3, 5, 10):
        for shots in (1, 5, 20):
            known_scores: dict[str, list[np.ndarray]] = {n: [] for n in space}
            unknown_scores: dict[str, list[np.ndarray]] = {n: [] for n in space}
            aurocs: dict[str, list[float]] = {n: [] for n in space}
            for seed in range(20):
                rng = np.random.default_rng(5000 + 1000 * vocab + 10 * shots + seed)
                teacher = int(rng.integers(1, 6))
                classes = np.sort(rng.choice(len(m.class_names), vocab, replace=False))
                picks = []
                for c in classes:
                    pool = np.flatnonzero((y == c) & (s == teacher))
                    picks.append(rng.choice(pool, min(shots, len(pool)), replace=False))
                known = set(classes.tolist()) | {twins[c] for c in classes if c in twins}
                test = s != teacher
                is_known = np.isin(y[test], list(known))
                for name, unit in space.items():
                    means = l2_normalize(np.stack([unit[p].mean(axis=0) for p in picks]))
                    score = (unit[test] @ means.T).max(axis=1)
                    known_scores[name].append(score[is_known])
                    unknown_scores[name].append(score[~is_known])
                    aurocs[name].append(auroc(score[is_known], score[~is_known]))
            row = []
            for name in space:
                k, u = np.concatenate(known_scores[name]), np.concatenate(unknown_scores[name])
                row.append(f"{np.mean(aurocs[name]):.3f} / {100 * np.mean(u < np.quantile(k, 0.05)):.0f}")
            print(f"{vocab:>2} classes, {shots:>2} shots  " + "  ".join(row), flush=True)


if __name__ == "__main__":
    main()
