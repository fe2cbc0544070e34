"""The base every strategy subclasses, in the shape of FACIL's ``Inc_Learning_Appr``.

A strategy declares its typed parameters (a pydantic model, so each is validated and documented)
and overrides a few hooks: which samples to train on, the loss, what to do after a task, and how
to score a batch at prediction time. The generic loop (Adam, lr / 3 after 5 epochs without a
lower loss) lives here so every strategy trains the same way and timings compare fairly. It runs
one of two schedules: FACIL's (``train_loop`` of ``Inc_Learning_Appr``: a validation split per
task, best-model restore on each lr drop, stop below ``lr_min``) or a plateau on the training loss.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, Literal

import numpy as np
import torch
import torch.nn.functional as F
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.learning.memory import ExemplarMemory, herding_select, random_select
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.strategies.capabilities import check_strategy_class

if TYPE_CHECKING:
    pass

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


SCHEDULE_DEFAULT: Literal["facil", "plateau"] = "plateau"
"""The default schedule, chosen by the comparison in docs/RESULTS.md ('Training schedule')."""


class StrategyParams(BaseModel):
    """Parameters every strategy has. Subclasses add their own fields."""

    model_config = ConfigDict(extra="forbid")

    epochs_first: int = Field(50, ge=1, description="epochs for the first task (paper: 50)")
    epochs_incremental: int = Field(15, ge=1, description="epochs for each later task (paper: 15)")
    batch_size: int = Field(64, ge=1, description="mini-batch size")
    lr: float = Field(1e-3, gt=0, description="Adam learning rate (paper: 1e-3)")
    lr_factor: float = Field(3.0, gt=1, description="divide the lr by this on a loss plateau (paper: 3)")
    lr_patience: int = Field(
        5, ge=1, description="the lr drops after this many epochs in a row without a lower loss (paper: 5)"
    )
    weight_decay: float = Field(0.0, ge=0, description="Adam weight decay")
    schedule: Literal["facil", "plateau"] = Field(
        SCHEDULE_DEFAULT,
        description=(
            "'facil': watch the loss on a validation split of each task, restore the best model at each "
            "lr drop and at the end, stop once the lr falls below lr_min (FACIL's train_loop); "
            "'plateau': watch the training loss, no restore, no early stop"
        ),
    )
    val_fraction: float = Field(
        0.1, ge=0, lt=1, description="'facil': share of each new class held out for validation (FACIL: 0.1)"
    )
    lr_min: float = Field(1e-4, ge=0, description="'facil': stop once the lr falls below this (FACIL: 1e-4)")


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
    val_x: torch.Tensor | None = None  # 'facil' schedule: the held-out part of the new samples
    val_y: torch.Tensor | None = None
    extra: dict[str, Any] = field(default_factory=dict)  # e.g. "subjects": per-sample person tags

    @property
    def num_old(self) -> int:
        return min(self.new_classes)

    @property
    def num_classes(self) -> int:
        return max(self.new_classes) + 1


@dataclass
class TrainStats:
    epochs: int  # epochs actually run (the 'facil' schedule may stop early)
    seconds: float
    final_loss: float  # mean training loss of the last epoch
    samples: int  # training samples (without the validation split)
    lrs: list[float] = field(default_factory=list)  # lr each epoch ran with
    monitored: list[float] = field(default_factory=list)  # loss the schedule watched, per epoch
    best_epoch: int = 0  # 1-based epoch whose weights the net ends with ('facil'), else the last
    val_samples: int = 0


class Strategy:
    """Base of all strategies: plain fine-tuning on new data plus exemplars, softmax scores."""

    name: ClassVar[str] = "base"
    Params: ClassVar[type[StrategyParams]] = StrategyParams
    uses_memory: ClassVar[bool] = True
    """Whether the learner keeps exemplars for this strategy."""
    trains_body: ClassVar[bool] = True
    """False for a strategy that never trains HagilNet (ncm): a score on its body's features would
    mean nothing, so its known-ness is always the prior space's (``openset.scoring.open_set_kind``)."""

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        check_strategy_class(cls)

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
        """Runs once before the first epoch (e.g. cache old-model outputs).

        ``x`` is the training set, followed by the validation rows when the schedule holds some out;
        ``loss`` gets row indices into this ``x``.
        """

    def loss(
        self, ctx: TaskContext, idx: torch.Tensor, xb: torch.Tensor, yb: torch.Tensor, logits: torch.Tensor
    ) -> torch.Tensor:
        """Loss of one mini-batch; ``idx`` indexes the batch's rows in the training set."""
        return F.cross_entropy(logits, yb)

    def before_step(self, ctx: TaskContext) -> None:
        """Runs after each backward pass, before the optimiser step (e.g. mask gradients)."""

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
        """Adam; the lr is divided by ``lr_factor`` after ``lr_patience`` epochs without a lower loss.

        Paper, 'Network Architecture': "decreased by a factor of 3 when the loss did not decrease
        for 5 consecutive epochs": the drop comes after exactly ``lr_patience`` bad epochs (torch's
        ReduceLROnPlateau waits one more). With ``schedule='facil'`` the watched loss is the
        strategy's own loss on a validation split of the new classes, the best weights so far are
        restored at each drop and at the end, and training stops once the lr falls below
        ``lr_min``, as FACIL's ``Inc_Learning_Appr.train_loop`` does.
        """
        start = time.perf_counter()
        net, p = ctx.net, self.params
        facil = p.schedule == "facil"
        if facil:
            self.split_validation(ctx)
        x, y = self.training_set(ctx)
        n = x.shape[0]
        val_x, val_y = ctx.val_x, ctx.val_y
        has_val = facil and val_x is not None and len(val_x) > 0
        epochs = self.epochs_for(ctx)
        if has_val:
            assert val_x is not None and val_y is not None
            # Validation rows follow the training rows, so a strategy's cached per-row values
            # (e.g. the old model's logits) cover both and ``loss`` works on either.
            self.prepare_training(ctx, torch.cat([x, val_x]), torch.cat([y, val_y]))
        else:
            self.prepare_training(ctx, x, y)
        # The fused kernel updates all parameters in one call: about 4x less optimiser time here.
        opt = torch.optim.Adam(net.parameters(), lr=p.lr, weight_decay=p.weight_decay, fused=True)
        lr = p.lr
        batch = min(p.batch_size, n)
        stats = TrainStats(
            0, 0.0, float("nan"), n, val_samples=len(val_x) if val_x is not None and has_val else 0
        )
        best_loss, best_state, patience = float("inf"), None, p.lr_patience
        for epoch in range(epochs):
            net.train()
            stats.lrs.append(lr)
            stats.final_loss = self._train_epoch(ctx, opt, x, y, batch)
            watched = self._validation_loss(ctx, n, val_x, val_y) if has_val else stats.final_loss
            stats.monitored.append(watched)
            stats.epochs = epoch + 1
            if ctx.progress is not None:
                ctx.progress(epoch + 1, epochs, stats.final_loss)
            if watched < best_loss:
                best_loss, patience, stats.best_epoch = watched, p.lr_patience, epoch + 1
                if facil:
                    best_state = copy.deepcopy(net.state_dict())
                continue
            patience -= 1
            if patience > 0:
                continue
            lr /= p.lr_factor
            if facil and lr < p.lr_min:
                break
            patience = p.lr_patience
            for group in opt.param_groups:
                group["lr"] = lr
            if best_state is not None:
                net.load_state_dict(best_state)
        if best_state is not None:
            net.load_state_dict(best_state)
        else:
            stats.best_epoch = stats.epochs
        net.eval()
        stats.seconds = time.perf_counter() - start
        return stats

    def _train_epoch(
        self, ctx: TaskContext, opt: torch.optim.Optimizer, x: torch.Tensor, y: torch.Tensor, batch: int
    ) -> float:
        """One pass over shuffled mini-batches; returns the mean training loss."""
        n = x.shape[0]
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
            logits = ctx.net(xb)
            loss = self.loss(ctx, idx, xb, yb, logits)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            self.before_step(ctx)
            opt.step()
            total += float(loss.detach()) * len(idx)
        return total / n

    @torch.no_grad()
    def _validation_loss(
        self, ctx: TaskContext, offset: int, val_x: torch.Tensor | None, val_y: torch.Tensor | None
    ) -> float:
        """The strategy's loss on the validation rows, in eval mode (FACIL's ``eval``)."""
        assert val_x is not None and val_y is not None
        ctx.net.eval()
        idx = torch.arange(offset, offset + len(val_x))
        return float(self.loss(ctx, idx, val_x, val_y, ctx.net(val_x)))

    def split_validation(self, ctx: TaskContext) -> None:
        """Hold out ``val_fraction`` of each new class (FACIL's per-task validation split).

        ``ctx.x``, ``ctx.y`` and ``ctx.landmarks`` keep the training part, so exemplars and
        statistics chosen after the task see only what was trained on, as in FACIL. Each class
        keeps at least one training sample; with too few samples nothing is held out and the
        schedule watches the training loss.
        """
        frac = self.params.val_fraction
        y = ctx.y.numpy()
        val_rows: list[np.ndarray] = []
        for c in ctx.new_classes:
            rows = np.flatnonzero(y == c)
            k = min(int(np.round(len(rows) * frac)), len(rows) - 1)
            if k > 0:
                val_rows.append(ctx.rng.permutation(rows)[:k])
        if not val_rows:
            ctx.val_x = ctx.val_y = None
            return
        val = np.sort(np.concatenate(val_rows))
        keep = np.ones(len(y), dtype=bool)
        keep[val] = False
        ctx.val_x, ctx.val_y = ctx.x[val], ctx.y[val]
        ctx.x, ctx.y, ctx.landmarks = ctx.x[keep], ctx.y[keep], ctx.landmarks[keep]

    @torch.no_grad()
    def herding_features(self, net: HagilNet, x: torch.Tensor) -> np.ndarray:
        """The space herding picks exemplars in (iCaRL, alg. 4): the L2-normalised features of the
        body the strategy classifies with."""
        net.eval()
        return F.normalize(net.features(x), dim=1).numpy()

    def update_memory(self, ctx: TaskContext) -> None:
        """Choose exemplars of each new class (herding on L2-normalised features, or random)."""
        cfg = ctx.memory.config
        budget = cfg.budget(ctx.num_classes)
        ctx.net.eval()
        for c in ctx.new_classes:
            mask = (ctx.y == c).numpy()
            xc = ctx.x[mask]
            if cfg.selection == "herding":
                order = herding_select(self.herding_features(ctx.net, xc), budget)
            else:
                order = random_select(budget, int(mask.sum()), ctx.rng)
            tags = ctx.extra.get("subjects")  # per-sample person tags, when the caller gave them
            sub = None if tags is None else tags[mask]
            ctx.memory.add_class(c, xc.numpy(), ctx.landmarks[mask], order, sub)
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
