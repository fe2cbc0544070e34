"""Joint training: keep every sample seen and retrain on all of them (the upper bound).

By default each task continues from the previous weights on all data seen so far, as FACIL's
``src/approach/joint.py`` does. ``from_scratch=True`` re-initialises the network and trains it for
``epochs_first`` epochs on everything seen, which is what "retraining" usually means and what
Avalanche's JointTraining does at the end; docs/RESULTS.md reports both bounds.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from pydantic import Field

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.learning.strategies import Strategy, StrategyParams, TaskContext


class JointParams(StrategyParams):
    from_scratch: bool = Field(
        False, description="re-initialise and train epochs_first epochs each task (off: continue, FACIL)"
    )


class Joint(Strategy):
    """Trains on all data seen so far: from the previous weights (FACIL) or from scratch."""

    name = "joint"
    Params = JointParams
    params: JointParams
    uses_memory = False

    def __init__(self, params: JointParams | None = None) -> None:
        super().__init__(params)
        self.seen_x = torch.zeros(0)
        self.seen_y = torch.zeros(0, dtype=torch.long)

    def before_task(self, ctx: TaskContext) -> None:
        if self.params.from_scratch and ctx.task_index > 0:
            for module in ctx.net.modules():  # seeded by the learner, so reproducible
                reset = getattr(module, "reset_parameters", None)
                if callable(reset):
                    reset()

    def epochs_for(self, ctx: TaskContext) -> int:
        return self.params.epochs_first if self.params.from_scratch else super().epochs_for(ctx)

    def training_set(self, ctx: TaskContext) -> tuple[torch.Tensor, torch.Tensor]:
        if self.seen_x.numel() == 0:
            return ctx.x, ctx.y
        return torch.cat([self.seen_x, ctx.x]), torch.cat([self.seen_y, ctx.y])

    def after_task(self, ctx: TaskContext) -> None:
        self.seen_x, self.seen_y = self.training_set(ctx)

    def state_dict(self) -> dict[str, Any]:
        return {"seen_x": self.seen_x, "seen_y": self.seen_y}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.seen_x = state["seen_x"]
        self.seen_y = state["seen_y"]

    # ----- class lifecycle hooks ---------------------------------------------------------------
    def relabel_classes(self, mapping: np.ndarray, num_classes: int) -> None:
        if self.seen_y.numel():
            new_y = torch.from_numpy(np.asarray(mapping, dtype=np.int64))[self.seen_y]
            keep = new_y >= 0
            self.seen_x, self.seen_y = self.seen_x[keep], new_y[keep]

    def rehearses(self, operation: str) -> bool:
        return operation == "merge"  # retrain on every kept sample, now under the merged label

    def forget_subject(self, subject: str) -> int:
        if self.seen_y.numel():
            raise FailedPreconditionError(
                "the joint strategy keeps every sample it was taught without subject tags, so one "
                "person's samples cannot be told apart; erasure is not supported for it"
            )
        return 0
