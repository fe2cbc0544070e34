"""One ONNX graph per model version: landmarks in, class scores (and labels) out, no server needed.

The graph is the learner's prediction path made portable: the feature transform, HagilNet's
eval-mode body with batch norm folded, the head, and the strategy's scoring rule, which the
strategy itself writes through its ``export_scores`` hook. Everything a caller needs to read the
scores (class names, model id, version, the registry's content hash, the feature spec) goes
into the model's metadata. Building it involves no clock or randomness, computes its constants on
one thread (``fixed_threads``) and serialises deterministically, so one version always gives the
same bytes, in any process.
"""

from __future__ import annotations

import functools
import json
import threading
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

from hagil_service import __version__
from hagil_service.common.errors import FailedPreconditionError, InvalidInputError
from hagil_service.learning.export.graph import INPUT, ScoreGraph
from hagil_service.learning.export.targets import DEFAULT_TARGET, TARGETS, Target
from hagil_service.learning.features.spec import NUM_LANDMARKS
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset.scoring import UNKNOWN, knownness_extras
from hagil_service.learning.strategies import capabilities
from hagil_service.registry import ModelRegistry, VersionRecord

SCORES = "scores"
"""Output: N x C float32 class scores, rows summing to 1, in the order of ``class_names``."""
LABELS = "labels"
"""Output: N int64, the index of each row's top score."""
META_PREFIX = "hagil."
ExtraOutputs = Callable[[ScoreGraph, IncrementalLearner], tuple[dict[str, str], dict[str, str]]]
"""(graph, learner) -> ({public output name: tensor}, {metadata key: value})."""


_threads_lock = threading.Lock()


@contextmanager
def fixed_threads() -> Iterator[None]:
    """One torch and one BLAS thread while an export computes its constants (folded layers, class
    means, the known-ness fit), so a server (its own thread settings) and ``hagil export`` compute
    the same floats in the same order and write the same bytes. Exports run one at a time."""
    import torch
    from threadpoolctl import threadpool_limits

    with _threads_lock:
        before = torch.get_num_threads()
        torch.set_num_threads(1)
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                yield
        finally:
            torch.set_num_threads(before)


def export_learner(
    learner: IncrementalLearner,
    *,
    model_id: str = "",
    version: int = 0,
    content_hash: str = "",
    target: str = DEFAULT_TARGET,
    extras: Sequence[ExtraOutputs] = (),
    open_set: dict[str, Any] | None = None,
) -> bytes:
    """Serialised ONNX model of the learner's prediction path (deterministic bytes).

    ``extras`` add outputs beyond scores and labels: each hook gets the graph (whose
    ``penultimate()`` and ``logits()`` are shared with the scores) and returns N-long float outputs
    by public name plus metadata entries. The open-set known-ness always comes first (output
    ``knownness``; ``open_set``, the calibration stored with the version, sets its threshold; by
    default the learner's own).
    """
    if learner.num_classes == 0:
        raise FailedPreconditionError("the model has not learned any class yet: nothing to export")
    tgt = TARGETS.get(target)
    if tgt is None:
        raise InvalidInputError(f"unknown export target {target!r}; known: {', '.join(TARGETS)}")
    with fixed_threads():
        return _export(learner, model_id, version, content_hash, tgt, extras, open_set)


def _export(
    learner: IncrementalLearner,
    model_id: str,
    version: int,
    content_hash: str,
    tgt: Target,
    extras: Sequence[ExtraOutputs],
    open_set: dict[str, Any] | None,
) -> bytes:
    frozen = learner.embedding is not None and learner.config.embedding_mode == "frozen"
    layers = learner.embedding.numpy_layers() if frozen and learner.embedding is not None else None
    graph = ScoreGraph(learner.feature_spec, learner.net, layers)
    if learner.is_one_class:  # a detector: its one class scores 1, the known-ness says how sure
        n_by_1 = graph.op("Concat", graph.slice(graph.op("Shape", INPUT), 0, 0, 1), graph.const([1]), axis=0)
        scores = graph.op("ConstantOfShape", n_by_1, value=numpy_helper.from_array(np.ones(1, np.float32)))
    else:
        scores = capabilities.export_scores(learner.strategy, graph)
        if learner.temperature != 1.0:  # openset.temperature: p ** (1 / T), renormalised
            log_p = graph.op("Log", graph.op("Max", scores, graph.const(np.float32(1e-30))))
            scores = graph.softmax(graph.op("Div", log_p, graph.const(np.float32(learner.temperature))))
    outputs = [(scores, SCORES, [None, learner.num_classes], TensorProto.FLOAT)]
    labels = graph.op("ArgMax", scores, axis=1, keepdims=0, what="argmax")
    outputs.append((labels, LABELS, [None], TensorProto.INT64))
    extra_meta: dict[str, str] = {}
    hooks: list[ExtraOutputs] = [functools.partial(knownness_extras, calibration=open_set), *extras]
    for hook in hooks:
        more, meta_more = hook(graph, learner)
        outputs.extend(
            (tensor, name, [None], TensorProto.BOOL if name == UNKNOWN else TensorProto.FLOAT)
            for name, tensor in more.items()
        )
        extra_meta.update(meta_more)
    value_infos = []
    for inner, public, shape, dtype in outputs:
        graph.op("Identity", inner, output=public)
        value_infos.append(helper.make_tensor_value_info(public, dtype, ["N", *shape[1:]]))
    g = helper.make_graph(
        graph.nodes,
        f"hagil_{model_id or 'model'}_v{version}",
        [helper.make_tensor_value_info(INPUT, TensorProto.FLOAT, ["N", NUM_LANDMARKS, 3])],
        value_infos,
        initializer=graph.initializers,
    )
    model = helper.make_model(
        g,
        opset_imports=[helper.make_opsetid("", tgt.opset)],
        producer_name="hagil-service",
        producer_version=__version__,
        doc_string=(
            f"HAGIL gesture model {model_id!r} version {version}: {INPUT} (N x 21 x 3 float32, MediaPipe "
            f"image-normalised x, y, z) -> {SCORES} (N x C) and {LABELS} (N)."
        ),
    )
    model.ir_version = tgt.ir_version
    meta = metadata(learner, model_id, version, content_hash, tgt)
    meta.update({f"{META_PREFIX}{k}": v for k, v in extra_meta.items()})
    meta[f"{META_PREFIX}outputs"] = json.dumps([public for _, public, _, _ in outputs])
    helper.set_model_props(model, meta)
    onnx.checker.check_model(model, full_check=True)
    return model.SerializeToString(deterministic=True)


def metadata(
    learner: IncrementalLearner, model_id: str, version: int, content_hash: str, target: Target
) -> dict[str, str]:
    """The model's metadata_props: everything needed to read its outputs, as strings (JSON where lists)."""
    cfg = learner.config
    return {
        f"{META_PREFIX}model_id": model_id,
        f"{META_PREFIX}version": str(version),
        f"{META_PREFIX}content_hash": content_hash,
        f"{META_PREFIX}class_names": json.dumps(learner.class_names),
        f"{META_PREFIX}strategy": cfg.strategy,
        f"{META_PREFIX}strategy_params": json.dumps(learner.strategy.params.model_dump(), sort_keys=True),
        f"{META_PREFIX}feature_spec": json.dumps(learner.feature_spec.to_dict(), sort_keys=True),
        f"{META_PREFIX}embedding": json.dumps(
            None if learner.embedding is None else {**learner.embedding.identity, "mode": cfg.embedding_mode}
        ),
        f"{META_PREFIX}input": f"{INPUT}: N x 21 x 3 float32, MediaPipe image-normalised (x, y, z)",
        f"{META_PREFIX}target": target.name,
    }


def export_version(
    registry: ModelRegistry, model_id: str, version: int | None = None, target: str = DEFAULT_TARGET
) -> tuple[bytes, VersionRecord]:
    """Export one committed version (``None`` or 0: the current one) from the registry."""
    record = registry.get(model_id, version)
    return export_record(registry, record, target), record


def export_record(registry: ModelRegistry, record: VersionRecord, target: str = DEFAULT_TARGET) -> bytes:
    """The export of ``record`` from its stored bytes: what ``hagil export`` and the server's
    ExportVersion both compute (a learner in memory may carry state its bytes do not)."""
    learner = IncrementalLearner.from_bytes(registry.read_artifact(record))
    return export_learner(
        learner,
        model_id=record.model_id,
        version=record.version,
        content_hash=record.content_hash,
        target=target,
        open_set=record.extra.get("open_set") or None,
    )


def read_metadata(model: bytes | onnx.ModelProto) -> dict[str, Any]:
    """The hagil.* metadata of an exported model, JSON values decoded."""
    proto = onnx.load_from_string(model) if isinstance(model, bytes) else model
    out: dict[str, Any] = {}
    for prop in proto.metadata_props:
        if not prop.key.startswith(META_PREFIX):
            continue
        key = prop.key[len(META_PREFIX) :]
        try:
            out[key] = json.loads(prop.value) if prop.value[:1] in "[{" else prop.value
        except json.JSONDecodeError:
            out[key] = prop.value
    return out
