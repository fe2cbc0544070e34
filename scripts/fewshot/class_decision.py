"""Who should pick the class in the user's regime: the service's learner (iCaRL on the canonical
features) or the nearest class mean in hand-v1's space, where known-ness is already measured?

Massey, one person teaching 5 photos per class (AddClass's hold-out: 4 train), tested on the other
four; 4 draws per vocabulary. hand-v1 is its recipe pretrained without Massey (as the bench measures).
Prints top-1 % of: the learner, the nearest mean in hand-v1's space, and their product of experts
(log of the learner's tempered probabilities + k x cosine).

    .venv/bin/python scripts/fewshot/class_decision.py      # about 2 minutes
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from hagil_service.config import HagilSettings  # noqa: E402
from hagil_service.learning.data import load_dataset  # noqa: E402
from hagil_service.learning.learner import IncrementalLearner  # noqa: E402
from hagil_service.learning.openset.scores import prior_space  # noqa: E402
from hagil_service.training.add_class import learner_config  # noqa: E402
from hagil_service.training.workers import TrainRequest, train_task  # noqa: E402
from hagil_tools.bench.fewshot import embedding_for  # noqa: E402
from hagil_tools.bench.fewshot_methods import MODEL_ID, holdout_rows  # noqa: E402
from hagil_tools.cli.bench_fewshot import CACHE, DATASETS_DIR  # noqa: E402

SHOTS, RUNS, WEIGHTS = 5, 4, (4, 16)


def main() -> None:
    torch.set_num_threads(1)
    m = load_dataset(DATASETS_DIR / "massey_asl_mediapipe")
    lm, y, s = m.landmarks.astype(np.float32), m.labels, m.subjects
    names = list(m.class_names)
    cfg = learner_config(HagilSettings(), MODEL_ID)
    with embedding_for("massey_asl_mediapipe", "held-out", DATASETS_DIR, CACHE):
        space = prior_space("hand-v1")
        z = space.embed(lm[:, :, :2])
        for vocab in (5, 10, len(names)):
            top1: dict[str, list[float]] = {}
            for run in range(RUNS):
                rng = np.random.default_rng(100 * vocab + run)
                teacher = int(rng.integers(1, 6))
                classes = np.sort(rng.choice(len(names), vocab, replace=False))
                samples = {
                    names[c]: lm[rng.choice(np.flatnonzero((y == c) & (s == teacher)), SHOTS, replace=False)]
                    for c in classes
                }
                rows, _ = holdout_rows(samples, 0.2)
                train = {n: samples[n][r] for n, r in rows.items()}
                tags = {n: [str(teacher)] * len(r) for n, r in rows.items()}
                learner = IncrementalLearner.from_bytes(
                    train_task(TrainRequest(None, cfg, train, subjects=tags)).learner
                )
                order = [names.index(n) for n in learner.class_names]
                test = (s != teacher) & np.isin(y, classes)
                truth = np.array([order.index(c) for c in y[test]])
                probs = np.asarray(learner.predict(lm[test], open_set=True).scores)
                cos = z[test] @ space.class_means([train[n] for n in learner.class_names]).T
                picks = {"learner": probs.argmax(1), "hand-v1 nearest mean": cos.argmax(1)}
                for k in WEIGHTS:
                    picks[f"product k={k}"] = (np.log(np.maximum(probs, 1e-9)) + k * cos).argmax(1)
                for name, pred in picks.items():
                    top1.setdefault(name, []).append(100 * float((pred == truth).mean()))
            print(
                f"{vocab:>2} classes: " + ", ".join(f"{n} {np.mean(v):.1f}" for n, v in top1.items()),
                flush=True,
            )


if __name__ == "__main__":
    main()
