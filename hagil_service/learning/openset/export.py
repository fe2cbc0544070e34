"""The open-set known-ness score in the exported graph: a second output, its threshold in metadata.

Each formula is ``hagil_service.learning.openset.scores.knownness`` written as ONNX ops on the graph's shared
penultimate features and logits (one pass over the body, as the learner's fused scorer does). A
hand whose known-ness is below ``hagil.unknown_threshold`` is what the server answers "unknown".
"""

from __future__ import annotations

import json
import math
from typing import TYPE_CHECKING

import numpy as np

from hagil_service.learning.export.graph import ScoreGraph
from hagil_service.learning.openset.prior import PRIOR_KIND, PRIOR_SPEC, prior_space
from hagil_service.learning.openset.scores import l2_normalize
from hagil_service.learning.strategies import capabilities

if TYPE_CHECKING:
    from hagil_service.learning.learner import IncrementalLearner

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
    if learner.solo is not None and learner.open_set_kind == PRIOR_KIND:
        space = prior_space()
        mean_t = space.class_means([learner.solo]).T.copy()
        centred = g.op("Sub", g.features_of(PRIOR_SPEC), g.const(space.centre, "prior_centre"))
        return PRIOR_KIND, _max_over_classes(g, g.op("MatMul", g.l2_normalize(centred), g.const(mean_t)))
    if learner.solo is not None:  # one-class model: cosine of input features to the samples' mean
        mean = l2_normalize(learner.extractor(learner.solo).mean(axis=0, keepdims=True))[0]
        return "cosine-input", g.op("MatMul", g.l2_normalize(g.features()), g.const(mean, "solo_mean"))
    if learner.open_set_kind == PRIOR_KIND:  # the fixed prior space (openset.prior)
        space = prior_space()
        d = learner.feature_spec.dims
        empty = np.zeros((0, 21, d), np.float32)
        per_class = [learner.memory.landmarks.get(c, empty) for c in range(learner.num_classes)]
        means_t = space.class_means(per_class).T.copy()
        centred = g.op("Sub", g.features_of(PRIOR_SPEC), g.const(space.centre, "prior_centre"))
        sims = g.op("MatMul", g.l2_normalize(centred), g.const(means_t, "prior_means"))
        return PRIOR_KIND, _max_over_classes(g, sims)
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
