"""LwF (Li & Hoiem 2016): no exemplars, distil the previous model's outputs on new data.

``ce_scope="all"`` (default) is task-agnostic cross-entropy over every class seen. ``"task"`` is
FACIL's: cross-entropy over the current task's head only, which for one-class tasks is a single
logit and so exactly zero: the new class is never learned discriminatively. Both are reported in
docs/RESULTS.md.
"""

from __future__ import annotations

from typing import Literal

import torch
import torch.nn.functional as F
from pydantic import Field

from hagil_service.strategies import Strategy, StrategyParams, TaskContext
from hagil_strategies._distill import frozen_copy, kd_distillation


class LwFParams(StrategyParams):
    kd_weight: float = Field(1.0, ge=0, description="weight of the distillation term (FACIL's lamb)")
    kd_temperature: float = Field(2.0, gt=0, description="distillation temperature (FACIL: 2)")
    ce_scope: Literal["all", "task"] = Field(
        "all", description="cross-entropy over all classes, or over the task's head only (FACIL)"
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
        if self.params.ce_scope == "task":
            lo, hi = ctx.num_old, ctx.num_classes
            loss = F.cross_entropy(logits[:, lo:hi], yb - lo)
        else:
            loss = F.cross_entropy(logits, yb)
        if self._old_logits is not None:
            kd = kd_distillation(logits, self._old_logits[idx], self.params.kd_temperature)
            loss = loss + self.params.kd_weight * kd
        return loss

    def after_task(self, ctx: TaskContext) -> None:
        self._old_logits = None
