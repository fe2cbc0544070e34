"""The cost of a pretrained embedding in ``hagil bench core``: one hand's features + embedding, and
iCaRL learning the new class on top of it (frozen), beside the same step on the 670 features."""

from __future__ import annotations

import time

import numpy as np

from hagil_service.learning.data import LandmarkDataset
from hagil_service.learning.embedding import load_embedding
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_tools.bench.timer import median_us


def embedding_figures(
    name: str, data: LandmarkDataset, old: np.ndarray, new: np.ndarray, repeats: int, params: dict
) -> dict[str, object]:
    emb = load_embedding(name)
    one = data.landmarks[0]
    out: dict[str, object] = {"embedding": name, "embedding_weights_sha256": emb.weights_hash[:16]}
    out["features_canonical_one_hand_us"] = median_us(lambda: emb.extractor(one), 3000)
    out["features_plus_embedding_one_hand_us"] = median_us(lambda: emb.embed(one), 3000)
    times: list[float] = []
    learner = None
    for rep in range(repeats):
        learner = IncrementalLearner(
            LearnerConfig(strategy="icarl", strategy_params=params, seed=rep, embedding=name)
        )
        learner.learn(data.by_class(old))
        t = time.perf_counter()
        learner.learn(data.by_class(new))
        times.append(time.perf_counter() - t)
    assert learner is not None
    hand = data.landmarks[data.labels == new[0]][0]
    out["learn_new_class_icarl_frozen_embedding_s"] = float(np.median(times))
    out["learn_times"] = times
    out["predict_one_hand_icarl_frozen_embedding_us"] = median_us(lambda: learner.predict(hand), 2000)
    return out
