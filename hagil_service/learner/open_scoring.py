"""Class scores and known-ness of a batch from ONE pass over the body, where the strategy allows it.

The learner builds one of these per model state (and drops it on any change): the strategy says
which known-ness score it answers with (``Strategy.open_set_fit``) and, through
``numpy_feature_scorer``, whether its class scores can be computed from the same penultimate
features; if not, the class scores take their own pass (two bodies a batch).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hagil_service.memory import ExemplarMemory
from hagil_service.nn import HagilNet
from hagil_service.openset import knownness
from hagil_service.openset.scores import l2_normalize
from hagil_service.strategies import Strategy
from hagil_service.strategies.base import mlp_np

OpenScorer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]
"""Input features (N x D) -> (class scores N x C, known-ness N)."""


def solo_scorer(features: np.ndarray) -> OpenScorer:
    """A one-class detector: the cosine of a hand's input features to the mean of its class's."""
    mean = l2_normalize(features.mean(axis=0, keepdims=True))[0]

    def solo(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((len(x), 1), np.float32), l2_normalize(x) @ mean

    return solo


def build_open_scorer(
    strategy: Strategy,
    net: HagilNet,
    memory: ExemplarMemory,
    torch_scorer: Callable[[np.ndarray], np.ndarray],
) -> OpenScorer:
    """The strategy's class scores and its known-ness score, fitted on what it keeps."""
    kind, state = strategy.open_set_fit(net, memory)
    body, head = net.numpy_layers()
    assert head is not None
    tail = strategy.numpy_feature_scorer(net)
    if tail is not None:

        def fused(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            f = mlp_np(x, body)
            z = f @ head[0] + head[1] if kind in ("msp", "energy") else None
            return tail(f), knownness(kind, state, f, z)

        return fused
    class_scores = strategy.numpy_scorer(net) or torch_scorer

    def two_pass(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = mlp_np(x, body)
        return class_scores(x), knownness(kind, state, f, f @ head[0] + head[1])

    return two_pass
