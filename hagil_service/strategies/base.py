"""The base every strategy subclasses, in the shape of FACIL's ``Inc_Learning_Appr``.

A strategy declares its typed parameters (a pydantic model, so each is validated and documented)
and overrides a few hooks: which samples to train on, the loss, what to do after a task, and how
to score a batch at prediction time. The generic loop (Adam, lr / 3 on a 5-epoch plateau) lives
here so every strategy trains the same way and timings compare fairly.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.errors import ExportNotSupportedError
from hagil_service.memory import ExemplarMemory, herding_select, random_select
from hagil_service.nn import HagilNet

if TYPE_CHECKING:
    from hagil_service.export.graph import ScoreGraph

ProgressFn = Callable[[int, int, float], None]
"""Called after each epoch with (epoch, epochs, mean loss)."""
NumpyScorer = Callable[[np.ndarray], np.ndarray]
"""Input features (N x D float32) -> class scores (N x C)."""


def mlp_np(x: np.ndarray, layers: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """The folded eval-mode body of HagilNet in NumPy: relu(x W^T + b) per layer."""
    for weight_t, bias in layers:
        x = np.maximum(x @ weight_t + bias, 0.0)
    return x


def head_softmax_scorer(net: HagilNet) -> NumpyScorer:
    """Softmax over the classifier head, in NumPy (the base ``scores`` rule)."""
    body, head = net.numpy_layers()
    assert head is not None

    def score(x: np.ndarray) -> np.ndarray:
        return softmax_np(mlp_np(x, body) @ head[0] + head[1])

    return score


def softmax_np(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class StrategyParams(BaseModel):
    """Parameters every strategy has. Subclasses add their own fields."""

    model_config = ConfigDict(extra="forbid")

    epochs_first: int = Field(50, ge=1, description="epochs for the first task (paper: 50)")
    epochs_incremental: int = Field(15, ge=1, description="epochs for each later task (paper: 15)")
    batch_size: int = Field(64, ge=1, description="mini-batch size")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate (paper: 1e-3)")
    lr_factor: float = Field(3.0, gt=1, description="divide the lr by this on a loss plateau (paper: 3)")
    lr_patience: int = Field(5, ge=1, description="epochs without improvement before the lr drops (paper: 5)")
    weight_decay: float = Field(0.0, ge=0, description="Adam weight decay")


@dataclass
class TaskContext:
    """What a strategy sees while learning one task."""

    net: HagilNet
    memory: ExemplarMemory
    x: torch.Tensor  # input features of the new samples
    y: torch.Tensor  # their global class indices
    landmarks: np.ndarray
    new_classes: list[int]
    task_index: int
    generator: torch.Generator
    rng: np.random.Generator
    progress: ProgressFn | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def num_old(self) -> int:
        return min(self.new_classes)

    @property
    def num_classes(self) -> int:
        return max(self.new_classes) + 1


@dataclass
class TrainStats:
    epochs: int
    seconds: float
    final_loss: float
    samples: int


class Strategy:
    """Base of all strategies: plain fine-tuning on new data plus exemplars, softmax scores."""

    name: ClassVar[str] = "base"
    Params: ClassVar[type[StrategyParams]] = StrategyParams
    uses_memory: ClassVar[bool] = True
    """Whether the learner keeps exemplars for this strategy."""

    def __init__(self, params: StrategyParams | None = None) -> None:
        self.params = params if params is not None else self.Params()
        if not isinstance(self.params, self.Params):
            raise TypeError(f"{type(self).__name__} takes {self.Params.__name__}")

    # ----- hooks -------------------------------------------------------------------------------
    def before_task(self, ctx: TaskContext) -> None:
        """Runs before training (e.g. freeze a copy of the old model)."""

    def training_set(self, ctx: TaskContext) -> tuple[torch.Tensor, torch.Tensor]:
        """Samples to train on: the new task plus the exemplars of old classes."""
        if not self.uses_memory or len(ctx.memory) == 0:
            return ctx.x, ctx.y
        mx, my = ctx.memory.arrays()
        return torch.cat([ctx.x, torch.from_numpy(mx)]), torch.cat([ctx.y, torch.from_numpy(my)])

    def prepare_training(self, ctx: TaskContext, x: torch.Tensor, y: torch.Tensor) -> None:
        """Runs once on the full training set before the first epoch (e.g. cache old-model outputs)."""

    def loss(
        self, ctx: TaskContext, idx: torch.Tensor, xb: torch.Tensor, yb: torch.Tensor, logits: torch.Tensor
    ) -> torch.Tensor:
        """Loss of one mini-batch; ``idx`` indexes the batch's rows in the training set."""
        return F.cross_entropy(logits, yb)

    def after_task(self, ctx: TaskContext) -> None:
        """Runs after training: by default, adds the new classes' exemplars to memory."""
        if self.uses_memory:
            self.update_memory(ctx)

    @torch.no_grad()
    def scores(self, net: HagilNet, x: torch.Tensor) -> torch.Tensor:
        """Class scores (N x C, rows sum to 1) used for prediction."""
        return torch.softmax(net(x), dim=1)

    def numpy_scorer(self, net: HagilNet) -> NumpyScorer | None:
        """The same scores as ``scores`` computed in NumPy from frozen weights, or None.

        Prediction of one hand is dominated by torch's per-op overhead (~5 us an op); a NumPy
        path over the folded weights is several times faster. The learner uses it when given.
        """
        if type(self).scores is not Strategy.scores:
            return None  # a subclass changed the scoring rule and has no NumPy twin
        return head_softmax_scorer(net)

    def state_dict(self) -> dict[str, Any]:
        """Extra state a version must store (tensors, numbers, lists, dicts)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what ``state_dict`` returned."""

    # ----- shared machinery --------------------------------------------------------------------
    def epochs_for(self, ctx: TaskContext) -> int:
        return self.params.epochs_first if ctx.task_index == 0 else self.params.epochs_incremental

    def train_loop(self, ctx: TaskContext) -> TrainStats:
        """Adam, lr divided by ``lr_factor`` after ``lr_patience`` epochs without a lower loss."""
        start = time.perf_counter()
        net, p = ctx.net, self.params
        x, y = self.training_set(ctx)
        n = x.shape[0]
        epochs = self.epochs_for(ctx)
        self.prepare_training(ctx, x, y)
        # The fused kernel updates all parameters in one call: about 4x less optimiser time here.
        opt = torch.optim.Adam(net.parameters(), lr=p.lr, weight_decay=p.weight_decay, fused=True)
        sched = torch.optim.lr_scheduler.ReduceLROnPlateau(
            opt, mode="min", factor=1.0 / p.lr_factor, patience=p.lr_patience
        )
        batch = min(p.batch_size, n)
        mean_loss = float("nan")
        net.train()
        for epoch in range(epochs):
            perm = torch.randperm(n, generator=ctx.generator)
            # Fold a trailing batch of one into the previous batch: BN statistics of one are noise.
            starts = list(range(0, n, batch))
            if len(starts) > 1 and n - starts[-1] == 1:
                starts.pop()
            total = 0.0
            for i, s in enumerate(starts):
                e = starts[i + 1] if i + 1 < len(starts) else n
                idx = perm[s:e]
                xb, yb = x[idx], y[idx]
                logits = net(xb)
                loss = self.loss(ctx, idx, xb, yb, logits)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            mean_loss = total / n
            sched.step(mean_loss)
            if ctx.progress is not None:
                ctx.progress(epoch + 1, epochs, mean_loss)
        net.eval()
        return TrainStats(epochs, time.perf_counter() - start, mean_loss, n)

    def update_memory(self, ctx: TaskContext) -> None:
        """Choose exemplars of each new class (herding on L2-normalised features, or random)."""
        cfg = ctx.memory.config
        budget = cfg.budget(ctx.num_classes)
        ctx.net.eval()
        for c in ctx.new_classes:
            mask = (ctx.y == c).numpy()
            xc = ctx.x[mask]
            if cfg.selection == "herding":
                with torch.no_grad():
                    feats = F.normalize(ctx.net.features(xc), dim=1).numpy()
                order = herding_select(feats, budget)
            else:
                order = random_select(budget, int(mask.sum()), ctx.rng)
            ctx.memory.add_class(c, xc.numpy(), ctx.landmarks[mask], order)
        ctx.memory.shrink_to_budget()

    @classmethod
    def describe_params(cls) -> list[dict[str, Any]]:
        """Name, type, default and description of each parameter (for CLIs and docs)."""
        out = []
        for name, f in cls.Params.model_fields.items():
            out.append(
                {
                    "name": name,
                    "type": getattr(f.annotation, "__name__", str(f.annotation)),
                    "default": f.default,
                    "description": f.description or "",
                }
            )
        return out

    # ----- export (hagil export: one ONNX graph per version) ----------------------------------
    def export_scores(self, graph: ScoreGraph) -> str:
        """Write ``scores`` into an exported graph and return the name of its N x C output.

        ``graph`` offers the shared parts (``features()``, ``penultimate()``, ``logits()``) and a few
        ops; the default is the base rule, softmax of the head. A strategy that changes ``scores``
        must override this too, or its models cannot be exported.
        """
        if type(self).scores is not Strategy.scores:
            raise ExportNotSupportedError(
                f"strategy {self.name!r} ({type(self).__module__}.{type(self).__qualname__}) has its own "
                "scoring rule but does not declare how it exports: implement Strategy.export_scores"
            )
        return graph.softmax(graph.logits())
