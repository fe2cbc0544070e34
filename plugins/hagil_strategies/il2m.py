"""IL2M (Belouadah & Popescu 2019): exemplars, then rectify old-class scores at prediction time.

When a class is first learned, the mean score of its true class and the model's mean top score
on that task are stored. Later models are biased towards new classes; when the top prediction is
a new class, each old class's score is scaled by (score when it was learned / score now) x
(confidence now / confidence then) (Belouadah & Popescu 2019, Eq. 1).

``scores="logits"`` computes the statistics and rectifies on raw logits, as FACIL's
``src/approach/il2m.py`` does (the ratios then carry the logits' signs); ``"softmax"`` on
softmax probabilities, where every ratio is positive. Either way the rectified scores are
returned as probabilities (a softmax of rectified logits keeps FACIL's ranking).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
from pydantic import Field

from hagil_service.learning.nn import HagilNet
from hagil_service.learning.strategies import Strategy, StrategyParams, TaskContext
from hagil_service.learning.strategies.base import NumpyScorer, mlp_np, softmax_np
from hagil_service.learning.strategies.relabel import first_sources

IL2M_SCORES_DEFAULT: Literal["logits", "softmax"] = "softmax"
"""Chosen by the comparison in docs/RESULTS.md ('IL2M on logits or softmax')."""

if TYPE_CHECKING:
    from hagil_service.learning.export.graph import ScoreGraph


class IL2MParams(StrategyParams):
    scores: Literal["logits", "softmax"] = Field(
        IL2M_SCORES_DEFAULT,
        description="what the statistics and the rectification use: raw logits (FACIL) or softmax",
    )


class IL2M(Strategy):
    """Exemplars, then old-class scores rectified by the statistics stored when each was learned."""

    name = "il2m"
    Params = IL2MParams
    params: IL2MParams

    def __init__(self, params: IL2MParams | None = None) -> None:
        super().__init__(params)
        self.init_means = torch.zeros(0)  # per class: mean true-class score when first learned
        self.current_means = torch.zeros(0)  # per old class: mean true-class score now
        self.confidence: list[float] = []  # per task: mean top score on its new classes
        self.class_task = torch.zeros(0, dtype=torch.long)  # per class: task that learned it
        self.num_old = 0  # classes learned before the last task

    @torch.no_grad()
    def after_task(self, ctx: TaskContext) -> None:
        ctx.net.eval()
        x, y = self.training_set(ctx)
        probs = self._raw_scores(ctx.net, x)
        true = probs.gather(1, y[:, None]).squeeze(1)
        c_total = ctx.num_classes
        sums = torch.zeros(c_total).index_add_(0, y, true)
        counts = torch.zeros(c_total).index_add_(0, y, torch.ones_like(true)).clamp_min(1)
        means = sums / counts
        init = torch.zeros(c_total)
        init[: len(self.init_means)] = self.init_means
        new = torch.tensor(ctx.new_classes)
        init[new] = means[new]
        self.init_means = init
        self.current_means = means[: ctx.num_old].clone()
        is_new = torch.isin(y, new)
        self.confidence.append(float(probs[is_new].max(dim=1).values.mean()))
        task = torch.zeros(c_total, dtype=torch.long)
        task[: len(self.class_task)] = self.class_task
        task[new] = ctx.task_index
        self.class_task = task
        self.num_old = ctx.num_old
        self.update_memory(ctx)

    def _raw_scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        logits = net(x)
        return logits if self.params.scores == "logits" else torch.softmax(logits, dim=1)

    def _factor(self) -> torch.Tensor:
        """Per old class: (score when learned / score now) x (confidence now / then) (Eq. 1)."""
        k = self.num_old
        conf = torch.tensor(self.confidence)
        if self.params.scores == "logits":  # FACIL divides as is
            return (self.init_means[:k] / self.current_means[:k]) * (conf[-1] / conf[self.class_task[:k]])
        return (self.init_means[:k] / self.current_means[:k].clamp_min(1e-8)) * (
            conf[-1] / conf[self.class_task[:k]].clamp_min(1e-8)
        )

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        raw = self._raw_scores(net, x)
        logits_mode = self.params.scores == "logits"
        k = self.num_old
        if k == 0 or not self.confidence:
            return torch.softmax(raw, dim=1) if logits_mode else raw
        factor = self._factor()
        rectify = raw.argmax(dim=1) >= k
        out = raw.clone()
        out[rectify, :k] = raw[rectify, :k] * factor
        if logits_mode:
            return torch.softmax(out, dim=1)
        return out / out.sum(dim=1, keepdim=True)

    def numpy_feature_scorer(self, net: HagilNet) -> Callable[[np.ndarray], np.ndarray] | None:
        """``scores`` from penultimate features in NumPy, so class scores and known-ness share one pass."""
        _, head = net.numpy_layers()
        assert head is not None
        w_t, b = head
        logits_mode = self.params.scores == "logits"
        k = self.num_old
        factor = self._factor().numpy().astype(np.float32) if k and self.confidence else None

        def score(f: np.ndarray) -> np.ndarray:
            z = f @ w_t + b
            raw = z if logits_mode else softmax_np(z)
            if factor is not None:
                rectify = raw.argmax(axis=1) >= k
                raw = raw.copy()
                raw[rectify, :k] *= factor
            if logits_mode:
                return softmax_np(raw)
            return raw / raw.sum(axis=1, keepdims=True) if factor is not None else raw

        return score

    def numpy_scorer(self, net: HagilNet) -> NumpyScorer | None:
        body, _ = net.numpy_layers()
        tail = self.numpy_feature_scorer(net)
        assert tail is not None
        return lambda x: tail(mlp_np(x, body))

    def state_dict(self) -> dict[str, Any]:
        return {
            "init_means": self.init_means,
            "current_means": self.current_means,
            "confidence": list(self.confidence),
            "class_task": self.class_task,
            "num_old": self.num_old,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.init_means = state["init_means"]
        self.current_means = state["current_means"]
        self.confidence = list(state["confidence"])
        self.class_task = state["class_task"]
        self.num_old = int(state["num_old"])

    @torch.no_grad()
    def export_scores(self, graph: ScoreGraph) -> str:
        """``scores`` in the graph: old-class scores scaled by the stored factors when a new class wins."""
        logits_mode = self.params.scores == "logits"
        raw = graph.logits() if logits_mode else graph.softmax(graph.logits())
        k = self.num_old
        if k == 0 or not self.confidence:
            return graph.softmax(raw) if logits_mode else raw
        full = np.ones(graph.net.num_classes, dtype=np.float32)
        full[:k] = self._factor().numpy()
        top = graph.op("ArgMax", raw, axis=1, keepdims=1)
        rectify = graph.op("GreaterOrEqual", top, graph.const(np.array([k], dtype=np.int64)))
        out = graph.op("Where", rectify, graph.op("Mul", raw, graph.const(full, "il2m_factor")), raw)
        if logits_mode:
            return graph.softmax(out)
        return graph.op("Div", out, graph.op("ReduceSum", out, graph.const([1]), keepdims=1))

    # ----- class lifecycle hooks ---------------------------------------------------------------
    def relabel_classes(self, mapping: np.ndarray, num_classes: int) -> None:
        """Keep each surviving class's statistics; the old classes stay a prefix of the order."""
        src = first_sources(mapping, num_classes)
        if len(self.init_means):
            self.init_means = self.init_means[src]
            self.class_task = self.class_task[src]
        k = 0
        while k < num_classes and src[k] < self.num_old:
            k += 1
        self.current_means = self.current_means[src[:k]]
        self.num_old = k
