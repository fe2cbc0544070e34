"""Capabilities, not a god interface: a strategy that defines only ``loss`` gets open-set fitting,
export and the class-lifecycle hooks by default; one written against the old base, calling
``super()`` for a hook the base no longer has, fails when its class is made, saying what to change."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from hagil_service.learning.export.onnx_export import export_learner
from hagil_service.learning.export.runtime import OnnxScorer
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.strategies import Strategy, TaskContext, capabilities
from hagil_service.lifecycle.operations import erase_subject, remove_class


class OnlyLoss(Strategy):
    """Defines the loss and nothing else."""

    name = "only-loss"

    def loss(
        self, ctx: TaskContext, idx: torch.Tensor, xb: torch.Tensor, yb: torch.Tensor, logits: torch.Tensor
    ) -> torch.Tensor:
        return F.cross_entropy(logits, yb)


def hands(n: int, shift: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0.3, 0.7, size=(1, 21, 3)).astype(np.float32)
    return (base + shift + rng.normal(0, 0.01, size=(n, 21, 3))).astype(np.float32)


def test_a_strategy_that_defines_only_loss_gets_every_capability():
    learner = IncrementalLearner(strategy="finetune", strategy_params={"epochs_first": 3})
    learner.strategy = OnlyLoss(learner.strategy.params)
    for name in capabilities.CAPABILITIES:
        assert not hasattr(learner.strategy, name)  # none of them on the base any more
    data = {"x": hands(12, 0.0, 1), "y": hands(12, 0.1, 2), "z": hands(12, -0.1, 3)}
    tags = {c: [f"p{i % 2}" for i in range(12)] for c in data}
    learner.learn(data, subjects=tags)

    kind, state = capabilities.open_set_fit(learner.strategy, learner.net, learner.memory)
    assert kind == "mahalanobis" and state  # the default: fitted on the exemplars' features
    assert capabilities.numpy_feature_scorer(learner.strategy, learner.net) is not None
    assert capabilities.rehearses(learner.strategy, "merge") and not capabilities.rehearses(
        learner.strategy, "remove"
    )
    assert capabilities.forget_subject(learner.strategy, "p0") == 0

    scorer = OnnxScorer(export_learner(learner))  # the default export: softmax of the head
    probe = data["y"][:4]
    got = scorer.scores(probe)
    assert got.shape == (4, 3) and np.allclose(got.sum(axis=1), 1, atol=1e-4)
    np.testing.assert_allclose(got, learner.scores(probe), atol=1e-4)

    remove_class(learner, "z")
    assert learner.class_names == ["x", "y"]
    report = erase_subject(learner, "p0")
    assert report is not None
    assert all("p0" not in tags for tags in learner.memory.subjects.values())


def test_a_strategy_is_asked_where_it_defines_a_capability():
    class NeverRehearses(OnlyLoss):
        def rehearses(self, operation: str) -> bool:
            return False

    assert not capabilities.rehearses(NeverRehearses(), "merge")
    assert capabilities.rehearses(OnlyLoss(), "merge")


def test_a_strategy_written_against_the_old_base_gets_an_error_that_says_what_to_change():
    with pytest.raises(
        TypeError, match=r"Legacy\.rehearses calls super\(\)\.rehearses\(\).*default_rehearses"
    ):

        class Legacy(Strategy):
            def rehearses(self, operation: str) -> bool:
                return super().rehearses(operation)  # type: ignore[misc]
