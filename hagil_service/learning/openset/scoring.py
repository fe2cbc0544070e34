"""Known-ness in a model's scoring pass and in its exported ONNX graph.

Class scores and known-ness of a batch from ONE pass over the body, where the strategy allows it.

The learner builds one of these per model state (and drops it on any change). Two known-ness
sources:

- ``prior``: a model-independent space of ``openset.scores`` (cosine to class means of the
  canonical hand's centred features, or of a pretrained embedding's), means taken over what the
  model keeps of each class (its exemplars, or a one-class model's samples); its threshold comes
  from the shipped prior, so it holds for new people from one photo up.
- ``strategy``: the strategy's own score (``capabilities.open_set_fit``) on the penultimate features;
  through ``numpy_feature_scorer`` the class scores come from the same pass where they can.

The open-set known-ness score in the exported graph: a second output, its threshold in metadata.

Each formula is ``scores.knownness`` written as ONNX ops on the graph's shared
penultimate features and logits (one pass over the body, as the learner's fused scorer does). A
hand whose known-ness is below ``hagil.unknown_threshold`` is what the server answers "unknown".
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Literal

import numpy as np

from hagil_service.learning.embedding import EmbeddedFeatures
from hagil_service.learning.export.graph import ScoreGraph
from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.openset.scores import PRIOR_KIND, PriorSpace, knownness, l2_normalize, prior_space
from hagil_service.learning.strategies import Strategy, capabilities
from hagil_service.learning.strategies.base import mlp_np

if TYPE_CHECKING:
    from hagil_service.learning.learner import IncrementalLearner


OpenClassScorer = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(input features N x D, landmarks N x 21 x d) -> class scores N x C."""
OpenScorer = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
"""(input features N x D, landmarks N x 21 x d) -> (class scores N x C, known-ness N)."""


def solo_scorer(features: np.ndarray) -> OpenScorer:
    """A one-class detector: the cosine of a hand's input features to the mean of its class's."""
    mean = l2_normalize(features.mean(axis=0, keepdims=True))[0]

    def solo(x: np.ndarray, _lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return np.ones((len(x), 1), np.float32), l2_normalize(x) @ mean

    return solo


SpaceInput = Literal["embedding", "features", "landmarks"]
"""What of a learner's inputs the prior space can start from: its frozen embedding's outputs (the
space's own embedding), its features (the space's spec), or only the landmarks."""


def space_input(learner: IncrementalLearner, space: PriorSpace) -> SpaceInput:
    """How much of the learner's own pass the prior ``space`` reuses (one extraction a batch)."""
    if isinstance(learner.extractor, EmbeddedFeatures):
        emb = learner.extractor.embedding
        return "embedding" if space.layers and emb.weights_hash == space.weights_hash else "landmarks"
    return "features" if learner.feature_spec == space.spec else "landmarks"


def prior_scorer(
    class_scores: OpenClassScorer,
    per_class: list[np.ndarray],
    space: PriorSpace,
    reuse: SpaceInput,
) -> OpenScorer:
    """Class scores from the model, known-ness in the prior ``space`` against ``per_class`` landmarks;
    ``reuse`` says what of the model's inputs the space starts from (``space_input``)."""
    means_t = space.class_means(per_class).T.copy()

    def unit(x: np.ndarray, lm: np.ndarray) -> np.ndarray:
        if reuse == "embedding":
            return space.unit_of_embedding(x)
        return space.unit_of_features(x) if reuse == "features" else space.embed(lm[:, :, :2])

    def score(x: np.ndarray, lm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return class_scores(x, lm), (unit(x, lm) @ means_t).max(axis=1)

    return score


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


KNOWNNESS = "knownness"
"""Output: N float32, higher = more like the taught classes."""
UNKNOWN = "unknown"
"""Output: N bool, true where known-ness is below the version's threshold (what the server answers
"unknown"); all false when the version has no threshold."""


def _logsumexp(g: ScoreGraph, z: str) -> str:
    m = g.op("ReduceMax", z, axes=[1], keepdims=1)
    total = g.op("ReduceSum", g.op("Exp", g.op("Sub", z, m)), g.const([1]), keepdims=0)
    return g.op("Add", g.op("Squeeze", m, g.const([1])), g.op("Log", total))


def _max_over_classes(g: ScoreGraph, x: str) -> str:
    return g.op("ReduceMax", x, axes=[1], keepdims=0)


def knownness_tensor(g: ScoreGraph, learner: IncrementalLearner) -> tuple[str, str]:
    """(kind, tensor) of the learner's known-ness score."""
    if learner.open_set_kind == PRIOR_KIND:  # the fixed prior space (openset.scores)
        space = prior_space(learner.config.open_set_space)
        means_t = space.class_means(_prior_classes(learner)).T.copy()
        if space_input(learner, space) == "embedding":
            x = g.features()  # the frozen embedding's output is the space's, before centring
        else:
            x = g.relu_layers(g.features_of(space.spec), space.layers, "prior_space")
        centred = g.op("Sub", x, g.const(space.centre, "prior_centre"))
        sims = g.op("MatMul", g.l2_normalize(centred), g.const(means_t, "prior_means"))
        return PRIOR_KIND, _max_over_classes(g, sims)
    if learner.solo is not None:  # one-class model: cosine of input features to the samples' mean
        mean = l2_normalize(learner.extractor(learner.solo).mean(axis=0, keepdims=True))[0]
        return "cosine-input", g.op("MatMul", g.l2_normalize(g.features()), g.const(mean, "solo_mean"))
    kind, state = capabilities.open_set_fit(learner.strategy, learner.net, learner.memory)
    if kind == "msp":
        z = g.logits()
        denom = g.op("ReduceSum", g.op("Exp", g.op("Sub", z, g.op("ReduceMax", z, axes=[1], keepdims=1))),
                     g.const([1]), keepdims=0)  # fmt: skip
        return kind, g.op("Reciprocal", denom)
    if kind == "energy":
        return kind, _logsumexp(g, g.logits())
    f = g.penultimate()
    if kind == "cosine":
        return kind, _max_over_classes(g, g.op("MatMul", g.l2_normalize(f), g.const(state["means"].T)))
    if kind == "mahalanobis":
        quad = g.op(
            "ReduceSum", g.op("Mul", g.op("MatMul", f, g.const(state["p"])), f), g.const([1]), keepdims=0
        )
        near = g.op("Sub", g.op("Mul", g.const(np.float32(2.0)), g.op("MatMul", f, g.const(state["pm"]))),
                    g.const(state["mpm"]))  # fmt: skip
        return kind, g.op("Sub", _max_over_classes(g, near), quad)
    if kind == "knn":
        k = int(state["k"])
        sims = g.op("MatMul", g.l2_normalize(f), g.const(state["exemplars_t"]))
        top = g.op("TopK", sims, g.const([k]), axis=1, largest=1, sorted=1, unused_outputs=1)
        return kind, g.op("Squeeze", g.slice(top, 1, k - 1, k), g.const([1]))
    raise ValueError(f"no export for the known-ness score {kind!r}")


def knownness_extras(
    g: ScoreGraph, learner: IncrementalLearner, calibration: dict | None = None
) -> tuple[dict[str, str], dict[str, str]]:
    """The ``knownness`` output and its metadata (kind, threshold, the whole calibration)."""
    kind, tensor = knownness_tensor(g, learner)
    cal = calibration if calibration is not None else (
        learner.open_set.to_dict() if learner.open_set is not None else None
    )  # fmt: skip
    meta = {"knownness_kind": kind}
    threshold = None if cal is None else cal.get("threshold")
    has = isinstance(threshold, int | float) and math.isfinite(float(threshold))
    if cal is not None:
        meta["open_set"] = json.dumps(cal, sort_keys=True)
    if has:
        meta["unknown_threshold"] = repr(float(threshold))  # type: ignore[arg-type]
        unknown = g.op("Less", tensor, g.const(np.float32(threshold)), what="unknown")
    else:
        unknown = g.op("Less", tensor, g.const(np.float32(-np.inf)), what="unknown")
    return {KNOWNNESS: tensor, UNKNOWN: unknown}, meta


# ----- a learner's open scorer ---------------------------------------------------------------------
def _one_class(x: np.ndarray, _lm: np.ndarray) -> np.ndarray:
    return np.ones((len(x), 1), np.float32)


def _of_features(scorer: Callable[[np.ndarray], np.ndarray]) -> OpenClassScorer:
    return lambda x, _lm: scorer(x)


def open_set_kind(learner: IncrementalLearner) -> str:
    """The known-ness score this model answers with (``hagil_service.learning.openset``)."""
    prior = learner.config.open_set_score == "prior" or not learner.strategy.trains_body
    if prior and (learner.solo is not None or len(learner.memory)):
        return PRIOR_KIND
    if learner.solo is not None:
        return "cosine-input"
    return capabilities.open_set_fit(learner.strategy, learner.net, learner.memory)[0]


def _prior_classes(learner: IncrementalLearner) -> list[np.ndarray]:
    """What the model keeps of each class, whose means the prior space compares hands to."""
    if learner.solo is not None:
        return [learner.solo]
    empty = np.zeros((0, 21, learner.feature_spec.dims), np.float32)
    return [learner.memory.landmarks.get(c, empty) for c in range(learner.num_classes)]


def open_scorer_for(learner: IncrementalLearner) -> OpenScorer:
    """The scoring pass of ``learner``'s current state: class scores and known-ness at once."""
    if open_set_kind(learner) == PRIOR_KIND:
        class_scores: OpenClassScorer = _one_class
        if learner.solo is None:
            posed = capabilities.numpy_landmark_scorer(learner.strategy, learner.net)
            plain = learner.strategy.numpy_scorer(learner.net) or learner.torch_scores
            class_scores = posed or _of_features(plain)
        space = prior_space(learner.config.open_set_space)
        return prior_scorer(class_scores, _prior_classes(learner), space, space_input(learner, space))
    if learner.solo is not None:
        return solo_scorer(learner.extractor(learner.solo))
    return build_open_scorer(learner.strategy, learner.net, learner.memory, learner.torch_scores)
