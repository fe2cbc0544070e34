"""What a strategy MAY do beyond FACIL's training hooks: small protocols, defaults outside the base.

``Strategy`` keeps the training hooks (samples, loss, after-task, scores). Open-set fitting, the
one-pass NumPy scorer, ONNX export and the class-lifecycle hooks are capabilities: a strategy that
defines the method (with the signature of its protocol here) is asked; one that does not gets the
default below. So a new strategy that defines only ``loss`` can be served, exported, and have its
classes removed, merged or a person's samples erased, without knowing about any of them.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np
import torch

from hagil_service.common.errors import ExportNotSupportedError
from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.openset.scores import OpenState, fit_score

if TYPE_CHECKING:
    from hagil_service.learning.export.graph import ScoreGraph
    from hagil_service.learning.strategies.base import Strategy

FeatureScorer = Callable[[np.ndarray], np.ndarray]
"""Penultimate features (N x H) -> class scores (N x C)."""
LandmarkScorer = Callable[[np.ndarray, np.ndarray], np.ndarray]
"""(input features N x D, landmarks N x 21 x d) -> class scores (N x C), for a rule that needs the
hand's pose as well as its features (ncm's roll prior)."""


@runtime_checkable
class OpenSetFitting(Protocol):
    def open_set_fit(self, net: HagilNet, memory: ExemplarMemory) -> tuple[str, OpenState]: ...


@runtime_checkable
class FeatureScoring(Protocol):
    def numpy_feature_scorer(self, net: HagilNet) -> FeatureScorer | None: ...


@runtime_checkable
class ScoreExport(Protocol):
    def export_scores(self, graph: ScoreGraph) -> str: ...


@runtime_checkable
class ClassRelabelling(Protocol):
    def relabel_classes(self, mapping: np.ndarray, num_classes: int) -> None: ...


@runtime_checkable
class Rehearsing(Protocol):
    def rehearses(self, operation: str) -> bool: ...


@runtime_checkable
class ExemplarRefresh(Protocol):
    def refresh(self, net: HagilNet, memory: ExemplarMemory, num_classes: int) -> None: ...


@runtime_checkable
class SubjectForgetting(Protocol):
    def forget_subject(self, subject: str) -> int: ...


@runtime_checkable
class LandmarkScoring(Protocol):
    def numpy_landmark_scorer(self, net: HagilNet) -> LandmarkScorer | None: ...


@runtime_checkable
class InputBinding(Protocol):
    def bind_input(self, centre: np.ndarray | None) -> None: ...


CAPABILITIES: dict[str, type] = {
    "open_set_fit": OpenSetFitting,
    "numpy_feature_scorer": FeatureScoring,
    "export_scores": ScoreExport,
    "relabel_classes": ClassRelabelling,
    "rehearses": Rehearsing,
    "refresh": ExemplarRefresh,
    "forget_subject": SubjectForgetting,
    "bind_input": InputBinding,
    "numpy_landmark_scorer": LandmarkScoring,
}


# ----- defaults ------------------------------------------------------------------------------------
def default_open_set_fit(strategy: Strategy, net: HagilNet, memory: ExemplarMemory) -> tuple[str, OpenState]:
    """With exemplars: Mahalanobis distance to the nearest class mean of their penultimate
    features, one tied and shrunk covariance (Lee et al. 2018), chosen over cosine (NEM space),
    kNN, energy and MSP by ``hagil bench openset`` (docs/RESULTS.md). Without exemplars (LwF,
    finetune) there is nothing to take a mean of: the energy of the logits (Liu et al. 2020)."""
    if not strategy.uses_memory or len(memory) == 0:
        return "energy", {}
    mx, my = memory.arrays()
    with torch.inference_mode():
        feats = net.features(torch.from_numpy(mx)).numpy()
    return "mahalanobis", fit_score("mahalanobis", feats, my)


def default_numpy_feature_scorer(strategy: Strategy, net: HagilNet) -> FeatureScorer | None:
    """Softmax of the head, where the strategy keeps the base's scoring rule; else None (the
    learner then runs two passes: one for class scores, one for known-ness)."""
    from hagil_service.learning.strategies.base import Strategy, softmax_np

    cls = type(strategy)
    if cls.scores is not Strategy.scores or cls.numpy_scorer is not Strategy.numpy_scorer:
        return None
    _, head = net.numpy_layers()
    assert head is not None
    return lambda f: softmax_np(f @ head[0] + head[1])


def default_export_scores(strategy: Strategy, graph: ScoreGraph) -> str:
    """Softmax of the head in the exported graph; a strategy with its own ``scores`` must say how
    it exports (``ScoreExport``), or its models cannot be exported."""
    from hagil_service.learning.strategies.base import Strategy

    if type(strategy).scores is not Strategy.scores:
        raise ExportNotSupportedError(
            f"strategy {strategy.name!r} ({type(strategy).__module__}.{type(strategy).__qualname__}) has "
            "its own scoring rule but does not declare how it exports: define export_scores(graph) "
            "(hagil_service.learning.strategies.capabilities.ScoreExport)"
        )
    return graph.softmax(graph.logits())


def default_rehearses(strategy: Strategy, operation: str) -> bool:
    """Whether ``operation`` ("remove", "merge", "erase") ends with a short rehearsal. Removing a
    class needs none (softmax over the remaining rows is the distribution given "not that
    class"); a merge keeps the first class's head row, so a head-scored strategy with exemplars
    rehearses to teach that row the other class's samples."""
    return operation == "merge" and strategy.uses_memory


# ----- what callers use ----------------------------------------------------------------------------
def open_set_fit(strategy: Strategy, net: HagilNet, memory: ExemplarMemory) -> tuple[str, OpenState]:
    """Which known-ness score the strategy answers with, fitted on what it keeps."""
    if isinstance(strategy, OpenSetFitting):
        return strategy.open_set_fit(net, memory)
    return default_open_set_fit(strategy, net, memory)


def numpy_feature_scorer(strategy: Strategy, net: HagilNet) -> FeatureScorer | None:
    """Class scores from penultimate features (so scores and known-ness share one pass), or None."""
    if isinstance(strategy, FeatureScoring):
        return strategy.numpy_feature_scorer(net)
    return default_numpy_feature_scorer(strategy, net)


def export_scores(strategy: Strategy, graph: ScoreGraph) -> str:
    """Write the class scores into an exported graph; the name of its N x C output."""
    if isinstance(strategy, ScoreExport):
        return strategy.export_scores(graph)
    return default_export_scores(strategy, graph)


def relabel_classes(strategy: Strategy, mapping: np.ndarray, num_classes: int) -> None:
    """Class ``i`` is now ``mapping[i]`` (-1: removed; equal targets: merged, the first kept)."""
    if isinstance(strategy, ClassRelabelling):
        strategy.relabel_classes(mapping, num_classes)


def rehearses(strategy: Strategy, operation: str) -> bool:
    if isinstance(strategy, Rehearsing):
        return strategy.rehearses(operation)
    return default_rehearses(strategy, operation)


def refresh(strategy: Strategy, net: HagilNet, memory: ExemplarMemory, num_classes: int) -> None:
    """Recompute what is derived from the exemplars after they changed (merge, erase)."""
    if isinstance(strategy, ExemplarRefresh):
        strategy.refresh(net, memory, num_classes)


def forget_subject(strategy: Strategy, subject: str) -> int:
    """Drop samples of ``subject`` kept outside the exemplar memory; how many."""
    return strategy.forget_subject(subject) if isinstance(strategy, SubjectForgetting) else 0


def numpy_landmark_scorer(strategy: Strategy, net: HagilNet) -> LandmarkScorer | None:
    """The class scores of a strategy that reads the landmarks too; None: its scores are of the
    features alone (``Strategy.numpy_scorer``)."""
    return strategy.numpy_landmark_scorer(net) if isinstance(strategy, LandmarkScoring) else None


def bind_input(strategy: Strategy, centre: np.ndarray | None) -> None:
    """Tell the strategy what the learner's inputs are centred on (a frozen embedding's pretraining
    mean; None: the paper features, not centred)."""
    if isinstance(strategy, InputBinding):
        strategy.bind_input(centre)


def check_strategy_class(cls: type) -> None:
    """A strategy written against the old base, whose capability method calls ``super()`` for a
    hook the base no longer has, fails here (at class creation, so at load) saying what to change."""
    for name in CAPABILITIES:
        fn = cls.__dict__.get(name)
        code = getattr(fn, "__code__", None)
        if code is not None and "super" in code.co_names and name in code.co_names:
            default = f"default_{name}"
            hint = (
                f"call hagil_service.learning.strategies.capabilities.{default}(self, ...) instead"
                if default in globals()
                else "drop the call: the base has no state for it"
            )
            raise TypeError(
                f"{cls.__module__}.{cls.__qualname__}.{name} calls super().{name}(), which Strategy no "
                f"longer defines (a capability now: learning/strategies/capabilities.py): {hint}"
            )
