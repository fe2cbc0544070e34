"""IL2M (Belouadah & Popescu 2019): exemplars, then rectify old-class scores at prediction time.

When a class is first learned, the mean score of its true class and the model's mean top score
on that task are stored. Later models are biased towards new classes; when the top prediction is
a new class, each old class's score is scaled by (score when it was learned / score now) x
(confidence now / confidence then). Scores are softmax probabilities (FACIL uses raw logits, whose
signs make the ratios ill-defined).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from hagil_service.nn import HagilNet
from hagil_service.strategies import Strategy, StrategyParams, TaskContext
from hagil_service.strategies.relabel import first_sources


class IL2MParams(StrategyParams):
    pass


class IL2M(Strategy):
    """Exemplars, then old-class scores rectified by the statistics stored when each was learned."""

    name = "il2m"
    Params = IL2MParams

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
        probs = torch.softmax(ctx.net(x), dim=1)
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

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        probs = torch.softmax(net(x), dim=1)
        k = self.num_old
        if k == 0 or not self.confidence:
            return probs
        conf = torch.tensor(self.confidence)
        factor = (self.init_means[:k] / self.current_means[:k].clamp_min(1e-8)) * (
            conf[-1] / conf[self.class_task[:k]].clamp_min(1e-8)
        )
        rectify = probs.argmax(dim=1) >= k
        out = probs.clone()
        out[rectify, :k] = probs[rectify, :k] * factor
        return out / out.sum(dim=1, keepdim=True)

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
