"""Class scores and known-ness of a batch from ONE pass over the body, where the strategy allows it.

The learner builds one of these per model state (and drops it on any change). Two known-ness
sources:

- ``prior``: the model-independent space of ``openset.prior`` (cosine to class means of the
  canonical hand's centred features), means taken over what the model keeps of each class (its
  exemplars, or a one-class model's samples); its threshold comes from the shipped prior, so it
  holds for new people from one photo up.
- ``strategy``: the strategy's own score (``capabilities.open_set_fit``) on the penultimate features;
  through ``numpy_feature_scorer`` the class scores come from the same pass where they can.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.openset import knownness
from hagil_service.learning.openset.prior import PRIOR_SPEC, prior_space
from hagil_service.learning.openset.scores import l2_normalize
from hagil_service.learning.strategies import Strategy, capabilities
from hagil_service.learning.strategies.base import mlp_np

OpenScorer = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(input features N x D, landmarks N x 21 x d) -> (class scores N x C, known-ness N)."""


def solo_scorer(features: np.ndarray) -> OpenScorer:
    """A one-class detector: the cosine of a hand's input features to the mean of its class's."""
    mean = l2_normalize(features.mean(axis=0, keepdims=True))[0]

    def solo(x: np.ndarray, _lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((len(x), 1), np.float32), l2_normalize(x) @ mean

    return solo


def prior_scorer(
    class_scores: Callable[[np.ndarray], np.ndarray],
    per_class: list[np.ndarray],
    model_spec_is_prior: bool,
) -> OpenScorer:
    """Class scores from the model, known-ness in the prior space against ``per_class`` landmarks.

    When the model's own features are the prior space's (the service default), they are reused:
    one feature extraction a batch."""
    space = prior_space()
    means_t = space.class_means(per_class).T.copy()

    def unit(x: np.ndarray, lm: np.ndarray) -> np.ndarray:
        if not model_spec_is_prior:
            return space.embed(lm[:, :, :2])
        f = x - space.centre
        return f / np.maximum(np.sqrt(np.einsum("nf,nf->n", f, f)), 1e-12)[:, None]

    def score(x: np.ndarray, lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return class_scores(x), (unit(x, lm) @ means_t).max(axis=1)

    return score


def uses_prior_features(spec: object) -> bool:
    return spec == PRIOR_SPEC


def build_open_scorer(
    strategy: Strategy,
    net: HagilNet,
    memory: ExemplarMemory,
    torch_scorer: Callable[[np.ndarray], np.ndarray],
) -> OpenScorer:
    """The strategy's class scores and its known-ness score, fitted on what it keeps."""
    kind, state = capabilities.open_set_fit(strategy, net, memory)
    body, head = net.numpy_layers()
    assert head is not None
    tail = capabilities.numpy_feature_scorer(strategy, net)
    if tail is not None:

        def fused(x: np.ndarray, _lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            f = mlp_np(x, body)
            z = f @ head[0] + head[1] if kind in ("msp", "energy") else None
            return tail(f), knownness(kind, state, f, z)

        return fused
    class_scores = strategy.numpy_scorer(net) or torch_scorer

    def two_pass(x: np.ndarray, _lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = mlp_np(x, body)
        return class_scores(x), knownness(kind, state, f, f @ head[0] + head[1])

    return two_pass
