"""LwF (Li & Hoiem 2016): no exemplars, distil the previous model's outputs on new data.

Two modes. ``"default"``: cross-entropy over every class seen (or over the task's head with
``ce_scope="task"``) plus Hinton's KL term scaled by T². ``"facil"`` runs LwF as FACIL's
``src/approach/lwf.py`` does, all three parts together: cross-entropy over the current task's head
only (for one-class tasks a single logit, so exactly zero: the new class is never learned
discriminatively), FACIL's temperature cross-entropy without the T² factor, and the old classes'
head rows left untouched ("if there are no exemplars, previous heads are not modified").
Both are reported in docs/RESULTS.md.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field

from hagil_service.learning.strategies import Strategy, StrategyParams, TaskContext
from hagil_strategies._distill import facil_distillation, frozen_copy, kd_distillation


class LwFParams(StrategyParams):
    kd_weight: float = Field(1.0, ge=0, description="weight of the distillation term (FACIL's lamb)")
    kd_temperature: float = Field(2.0, gt=0, description="distillation temperature (FACIL: 2)")
    ce_scope: Literal["all", "task"] = Field(
        "all", description="'default' mode: cross-entropy over all classes, or over the task's head only"
    )
    mode: Literal["default", "facil"] = Field(
        "default",
        description=(
            "'facil': task-head cross-entropy, distillation without T^2, old head rows frozen "
            "(FACIL's lwf.py); 'default': ce_scope and Hinton's KL x T^2, all rows trained"
        ),
    )


class LwF(Strategy):
    """Learning without Forgetting: distil the previous model on new data, no exemplars."""

    name = "lwf"
    Params = LwFParams
    params: LwFParams
    uses_memory = False

    def __init__(self, params: LwFParams | None = None) -> None:
        super().__init__(params)
        self._old_logits: torch.Tensor | None = None

    def prepare_training(self, ctx: TaskContext, x: torch.Tensor, y: torch.Tensor) -> None:
        self._old_logits = None
        if ctx.task_index > 0:
            with torch.no_grad():
                self._old_logits = frozen_copy(ctx.net)(x)[:, : ctx.num_old]

    def loss(
        self, ctx: TaskContext, idx: torch.Tensor, xb: torch.Tensor, yb: torch.Tensor, logits: torch.Tensor
    ) -> torch.Tensor:
        facil = self.params.mode == "facil"
        if facil or self.params.ce_scope == "task":
            lo, hi = ctx.num_old, ctx.num_classes
            loss = F.cross_entropy(logits[:, lo:hi], yb - lo)
        else:
            loss = F.cross_entropy(logits, yb)
        if self._old_logits is not None:
            old = self._old_logits[idx]
            t = self.params.kd_temperature
            kd = facil_distillation(logits, old, t) if facil else kd_distillation(logits, old, t)
            loss = loss + self.params.kd_weight * kd
        return loss

    def before_step(self, ctx: TaskContext) -> None:
        """'facil': FACIL's optimiser holds only the body and the newest head, so old rows stay."""
        head = ctx.net.head
        if self.params.mode != "facil" or ctx.task_index == 0 or head is None:
            return
        for param in (head.weight, head.bias):
            if param.grad is not None:
                param.grad[: ctx.num_old] = 0.0

    def after_task(self, ctx: TaskContext) -> None:
        self._old_logits = None
