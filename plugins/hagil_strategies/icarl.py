"""iCaRL (Rebuffi et al. 2017) as HAGIL uses it: herding exemplars, distillation, NEM classifier."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import Field

from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.strategies import Strategy, StrategyParams, TaskContext, capabilities
from hagil_service.learning.strategies.base import NumpyScorer, head_softmax_scorer, mlp_np, softmax_np
from hagil_service.learning.strategies.relabel import first_sources
from hagil_strategies._distill import bce_distillation, frozen_copy, kd_distillation

if TYPE_CHECKING:
    from hagil_service.learning.export.graph import ScoreGraph


class ICaRLParams(StrategyParams):
    distillation: bool = Field(True, description="distil the frozen previous model (off = 'iCaRL -kdl')")
    distillation_loss: Literal["bce", "kd"] = Field(
        "bce", description="'bce': FACIL's per-old-class sigmoid BCE; 'kd': softened KL (Hinton)"
    )
    kd_weight: float = Field(1.0, ge=0, description="weight of the distillation term (FACIL's lamb)")
    kd_temperature: float = Field(2.0, gt=0, description="temperature of the 'kd' loss")
    nem: bool = Field(True, description="nearest-exemplar-mean classifier (off = softmax of the head)")
    nem_temperature: float = Field(
        0.05, gt=0, description="softmax temperature turning NEM distances into scores (ranking unaffected)"
    )


class ICaRL(Strategy):
    """Classification + distillation on new data and exemplars; predicts by nearest exemplar mean."""

    name = "icarl"
    Params = ICaRLParams
    params: ICaRLParams

    def __init__(self, params: ICaRLParams | None = None) -> None:
        super().__init__(params)
        self.class_means: torch.Tensor | None = None  # C x F, L2-normalised
        self._old_logits: torch.Tensor | None = None

    def prepare_training(self, ctx: TaskContext, x: torch.Tensor, y: torch.Tensor) -> None:
        # The previous model is frozen and in eval mode: its outputs are fixed, so compute them once.
        self._old_logits = None
        if ctx.task_index > 0 and self.params.distillation:
            with torch.no_grad():
                self._old_logits = frozen_copy(ctx.net)(x)[:, : ctx.num_old]

    def loss(
        self, ctx: TaskContext, idx: torch.Tensor, xb: torch.Tensor, yb: torch.Tensor, logits: torch.Tensor
    ) -> torch.Tensor:
        loss = F.cross_entropy(logits, yb)
        if self._old_logits is not None:
            old_logits = self._old_logits[idx]
            if self.params.distillation_loss == "bce":
                kd = bce_distillation(logits, old_logits)
            else:
                kd = kd_distillation(logits, old_logits, self.params.kd_temperature)
            loss = loss + self.params.kd_weight * kd
        return loss

    def after_task(self, ctx: TaskContext) -> None:
        self._old_logits = None
        self.update_memory(ctx)
        self.class_means = self.exemplar_means(ctx.net, ctx)

    @torch.no_grad()
    def exemplar_means(self, net: HagilNet, ctx: TaskContext) -> torch.Tensor:
        """Per class, the re-normalised mean of the L2-normalised features of its exemplars."""
        net.eval()
        means = torch.zeros(ctx.num_classes, net.feature_dim)
        for c in ctx.memory.classes:
            f = F.normalize(net.features(torch.from_numpy(ctx.memory.features[c])), dim=1)
            means[c] = F.normalize(f.mean(dim=0), dim=0)
        return means

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        if not self.params.nem or self.class_means is None:
            return torch.softmax(net(x), dim=1)
        f = F.normalize(net.features(x), dim=1)
        dist2 = 2.0 - 2.0 * (f @ self.class_means.t())  # both sides have unit norm
        return torch.softmax(-dist2 / self.params.nem_temperature, dim=1)

    def numpy_scorer(self, net: HagilNet) -> NumpyScorer | None:
        if not self.params.nem or self.class_means is None:
            return head_softmax_scorer(net)
        body, _ = net.numpy_layers()
        means_t = self.class_means.numpy().T.copy()
        temperature = self.params.nem_temperature

        def score(x: np.ndarray) -> np.ndarray:
            f = mlp_np(x, body)
            f = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
            return softmax_np(-(2.0 - 2.0 * (f @ means_t)) / temperature)

        return score

    def state_dict(self) -> dict[str, Any]:
        return {"class_means": self.class_means}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.class_means = state.get("class_means")

    def numpy_feature_scorer(self, net: HagilNet) -> Callable[[np.ndarray], np.ndarray] | None:
        """NEM (or head softmax) scores from penultimate features: the tail of ``numpy_scorer``."""
        if not self.params.nem or self.class_means is None:
            _, head = net.numpy_layers()
            assert head is not None
            return lambda f: softmax_np(f @ head[0] + head[1])
        means_t = self.class_means.numpy().T.copy()
        temperature = self.params.nem_temperature

        def score(f: np.ndarray) -> np.ndarray:
            fn = f / np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
            return softmax_np(-(2.0 - 2.0 * (fn @ means_t)) / temperature)

        return score

    def export_scores(self, graph: ScoreGraph) -> str:
        """NEM in the graph: softmax(-(2 - 2 f.mu) / T) over unit-norm features and class means."""
        if not self.params.nem or self.class_means is None:
            return graph.softmax(graph.logits())
        f = graph.l2_normalize(graph.penultimate())
        means_t = graph.const(self.class_means.numpy().T, "class_means_t")
        # Gemm: alpha * f @ means_t + beta * 2 = 2 - 2 f.mu, the squared distance of unit vectors.
        dist2 = graph.op("Gemm", f, means_t, graph.const(np.float32(2.0)), alpha=-2.0, beta=1.0, what="nem")
        return graph.softmax(graph.op("Div", dist2, graph.const(np.float32(-self.params.nem_temperature))))

    # ----- class lifecycle hooks ---------------------------------------------------------------
    def relabel_classes(self, mapping: np.ndarray, num_classes: int) -> None:
        if self.class_means is not None:
            self.class_means = self.class_means[first_sources(mapping, num_classes)]

    def rehearses(self, operation: str) -> bool:
        # NEM: the classifier is the exemplar means, recomputed in ``refresh``; no training needed.
        return False if self.params.nem else capabilities.default_rehearses(self, operation)

    @torch.no_grad()
    def refresh(self, net: HagilNet, memory: ExemplarMemory, num_classes: int) -> None:
        """Class means from the exemplars, all classes in one forward pass."""
        net.eval()
        means = torch.zeros(num_classes, net.feature_dim)
        x, y = memory.arrays()
        if len(x):
            f = F.normalize(net.features(torch.from_numpy(x)), dim=1)
            sums = means.index_add(0, torch.from_numpy(y), f)
            means = F.normalize(sums, dim=1)
        self.class_means = means
