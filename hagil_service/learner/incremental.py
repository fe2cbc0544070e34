"""IncrementalLearner: learns tasks of new classes, predicts, and saves its whole state.

Every mutating call is transactional: inputs are validated first, and if training fails the
previous state is put back, so a failed call never leaves a half-learned model behind.
"""

from __future__ import annotations

import copy
import io
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.errors import AlreadyExistsError, FailedPreconditionError, InvalidInputError
from hagil_service.features import DEFAULT_FEATURES, FeatureExtractor, FeatureSpec, validate_landmarks
from hagil_service.memory import ExemplarMemory, MemoryConfig
from hagil_service.nn import HagilNet, NetConfig
from hagil_service.strategies import TaskContext
from hagil_service.strategies.base import ProgressFn
from hagil_service.strategies.registry import load_strategy

STATE_FORMAT = 1


class LearnerConfig(BaseModel):
    """Everything that defines a learner before it has seen data."""

    model_config = ConfigDict(extra="forbid")

    strategy: str = Field("icarl", description="entry-point name in the hagil.strategies group")
    strategy_params: dict[str, Any] = Field(default_factory=dict)
    features: str = Field(DEFAULT_FEATURES, description="'+'-joined feature representations")
    feature_dims: int = Field(2, description="2: x, y (paper); 3: x, y, z")
    feature_normalization: str = Field("none", description="'none' (paper) or 'scale'")
    net: NetConfig = Field(default_factory=NetConfig)
    memory: MemoryConfig = Field(default_factory=MemoryConfig)
    seed: int = 0


@dataclass
class TaskReport:
    task_index: int
    new_classes: list[str]
    samples: int
    epochs: int
    train_seconds: float
    total_seconds: float
    final_loss: float


@dataclass
class Prediction:
    labels: np.ndarray  # N class indices
    names: list[str]
    scores: np.ndarray  # N x C, rows sum to 1


def _to_storable(obj: Any) -> Any:
    """numpy -> torch so the state loads with torch.load(weights_only=True)."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, dict):
        return {k: _to_storable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_to_storable(v) for v in obj]
    return obj


def _to_numpy(obj: Any) -> Any:
    if isinstance(obj, torch.Tensor):
        return obj.numpy()
    if isinstance(obj, dict):
        return {k: _to_numpy(v) for k, v in obj.items()}
    return obj


class IncrementalLearner:
    def __init__(self, config: LearnerConfig | None = None, **overrides: Any) -> None:
        cfg = config or LearnerConfig()
        if overrides:
            cfg = cfg.model_copy(update=overrides)
            cfg = LearnerConfig.model_validate(cfg.model_dump())
        self.config = cfg
        self.feature_spec = FeatureSpec.parse(cfg.features, cfg.feature_dims, cfg.feature_normalization)
        self.extractor = FeatureExtractor(self.feature_spec)
        self.strategy = load_strategy(cfg.strategy, cfg.strategy_params)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.net = HagilNet(self.feature_spec.size, 0, cfg.net)
        self.net.eval()
        self.memory = ExemplarMemory(cfg.memory)
        self.class_names: list[str] = []
        self.tasks: list[list[str]] = []
        self.reports: list[TaskReport] = []
        self._scorer: Callable[[np.ndarray], np.ndarray] | None = None  # built lazily, reset on change

    # ----- learning ------------------------------------------------------------------------------
    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def learn(self, samples: Mapping[str, np.ndarray], progress: ProgressFn | None = None) -> TaskReport:
        """Learn one task: a mapping from each new class name to its landmarks (N x 21 x 2|3)."""
        start = time.perf_counter()
        if not samples:
            raise InvalidInputError("a task needs at least one new class")
        names = list(samples)
        for name in names:
            if not isinstance(name, str) or not name.strip():
                raise InvalidInputError(f"class names must be non-empty strings, got {name!r}")
            if name in self.class_names:
                raise AlreadyExistsError(f"class {name!r} already exists")
        if len(set(names)) != len(names):
            raise InvalidInputError("a task names the same class twice")
        arrays = {n: validate_landmarks(samples[n], self.feature_spec.dims) for n in names}
        if self.num_classes == 0 and sum(len(a) for a in arrays.values()) < 2:
            raise InvalidInputError("the first task needs at least two samples")
        dims = {a.shape[2] for a in arrays.values()}
        if len(dims) > 1:
            arrays = {n: a[:, :, : min(dims)] for n, a in arrays.items()}

        snapshot = self._snapshot()
        self._scorer = None
        try:
            return self._learn(names, arrays, progress, start)
        except BaseException:
            self._restore(snapshot)
            raise
        finally:
            self._scorer = None

    def _learn(
        self, names: list[str], arrays: dict[str, np.ndarray], progress: ProgressFn | None, start: float
    ) -> TaskReport:
        first = self.num_classes
        new_idx = list(range(first, first + len(names)))
        lms = np.concatenate([arrays[n] for n in names])
        ys = np.concatenate(
            [np.full(len(arrays[n]), i, np.int64) for n, i in zip(names, new_idx, strict=True)]
        )
        x = torch.from_numpy(self.extractor(lms))
        task_index = len(self.tasks)
        seed = self.config.seed * 100_003 + task_index
        gen = torch.Generator().manual_seed(seed)
        ctx = TaskContext(
            net=self.net,
            memory=self.memory,
            x=x,
            y=torch.from_numpy(ys),
            landmarks=lms,
            new_classes=new_idx,
            task_index=task_index,
            generator=gen,
            rng=np.random.default_rng(seed),
            progress=progress,
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net.add_classes(len(names))
            self.strategy.before_task(ctx)
            stats = self.strategy.train_loop(ctx)
            self.strategy.after_task(ctx)
        self.net.eval()
        self.class_names.extend(names)
        self.tasks.append(list(names))
        report = TaskReport(
            task_index=task_index,
            new_classes=list(names),
            samples=stats.samples,
            epochs=stats.epochs,
            train_seconds=stats.seconds,
            total_seconds=time.perf_counter() - start,
            final_loss=stats.final_loss,
        )
        self.reports.append(report)
        return report

    # ----- prediction ----------------------------------------------------------------------------
    def scores(
        self, landmarks: np.ndarray, on_stages: Callable[[float, float], None] | None = None
    ) -> np.ndarray:
        """N x C class scores for a batch of hands (or one hand, 21 x D).

        ``on_stages(feature_seconds, inference_seconds)`` is told how long each stage took (the
        serving metrics' hook); without it nothing is timed."""
        if self.num_classes == 0:
            raise FailedPreconditionError("the model has not learned any class yet")
        scorer = self._scorer
        if scorer is None:
            scorer = self._scorer = self.strategy.numpy_scorer(self.net) or self._torch_scorer
        if on_stages is None:
            return scorer(self.extractor(landmarks))
        t0 = time.perf_counter()
        x = self.extractor(landmarks)
        t1 = time.perf_counter()
        out = scorer(x)
        on_stages(t1 - t0, time.perf_counter() - t1)
        return out

    def _torch_scorer(self, x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self.strategy.scores(self.net, torch.from_numpy(x)).numpy()

    def predict(self, landmarks: np.ndarray) -> Prediction:
        s = self.scores(landmarks)
        labels = s.argmax(axis=1)
        return Prediction(labels=labels, names=[self.class_names[i] for i in labels], scores=s)

    # ----- state ---------------------------------------------------------------------------------
    def _snapshot(self) -> dict[str, Any]:
        return {
            "net": copy.deepcopy(self.net),
            "memory": copy.deepcopy(self.memory),
            "strategy": copy.deepcopy(self.strategy),
            "class_names": list(self.class_names),
            "tasks": copy.deepcopy(self.tasks),
            "reports": list(self.reports),
        }

    def _restore(self, snap: dict[str, Any]) -> None:
        self.net, self.memory, self.strategy = snap["net"], snap["memory"], snap["strategy"]
        self.class_names, self.tasks, self.reports = snap["class_names"], snap["tasks"], snap["reports"]

    def clone(self) -> IncrementalLearner:
        """An independent copy (the service trains a clone while the original keeps serving)."""
        twin = copy.deepcopy(self)
        twin._scorer = None
        return twin

    def state_dict(self) -> dict[str, Any]:
        return {
            "format": STATE_FORMAT,
            "config": self.config.model_dump(mode="json"),
            "class_names": list(self.class_names),
            "tasks": [list(t) for t in self.tasks],
            "net": self.net.state_dict(),
            "memory": _to_storable(self.memory.state_dict()),
            "strategy": _to_storable(self.strategy.state_dict()),
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> IncrementalLearner:
        if state.get("format") != STATE_FORMAT:
            raise InvalidInputError(f"unsupported learner state format {state.get('format')!r}")
        learner = cls(LearnerConfig.model_validate(state["config"]))
        learner.class_names = list(state["class_names"])
        learner.tasks = [list(t) for t in state["tasks"]]
        if learner.class_names:
            learner.net.add_classes(len(learner.class_names))
        learner.net.load_state_dict(state["net"])
        learner.net.eval()
        learner.memory = ExemplarMemory.from_state_dict(_to_numpy(state["memory"]))
        learner.strategy.load_state_dict(state["strategy"])
        return learner

    def to_bytes(self) -> bytes:
        buf = io.BytesIO()
        torch.save(self.state_dict(), buf)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes) -> IncrementalLearner:
        try:
            state = torch.load(io.BytesIO(data), weights_only=True)
        except Exception as exc:  # a corrupt or foreign file
            raise InvalidInputError(f"not a learner state: {exc}") from None
        return cls.from_state_dict(state)

    def save(self, path: str | Path) -> None:
        Path(path).write_bytes(self.to_bytes())

    @classmethod
    def load(cls, path: str | Path) -> IncrementalLearner:
        return cls.from_bytes(Path(path).read_bytes())
