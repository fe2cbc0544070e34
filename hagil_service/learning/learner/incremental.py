"""IncrementalLearner: learns tasks of new classes, predicts, and saves its whole state.

Every mutating call is transactional: inputs are validated first, and if training fails the
previous state is put back, so a failed call never leaves a half-learned model behind.
"""

from __future__ import annotations

import copy
import io
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal, TypeVar

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from hagil_service.common.errors import AlreadyExistsError, FailedPreconditionError, InvalidInputError
from hagil_service.learning.embedding import EmbeddedFeatures
from hagil_service.learning.features import (
    DEFAULT_FEATURES,
    FeatureExtractor,
    FeatureSpec,
    validate_landmarks,
)
from hagil_service.learning.learner.embedding import check_embedding, embedding_input
from hagil_service.learning.memory import ExemplarMemory, MemoryConfig
from hagil_service.learning.nn import HagilNet, NetConfig
from hagil_service.learning.openset import OpenSetCalibration, calibrate
from hagil_service.learning.openset.calibration import DEFAULT_SPREAD, MIN_HELD_OUT, calibrate_prior
from hagil_service.learning.openset.prior import PRIOR_KIND, prior_temperature
from hagil_service.learning.openset.scoring import (
    OpenScorer,
    build_open_scorer,
    prior_scorer,
    solo_scorer,
    uses_prior_features,
)
from hagil_service.learning.openset.temperature import fit_temperature, temper
from hagil_service.learning.strategies import TaskContext, capabilities
from hagil_service.learning.strategies.base import ProgressFn
from hagil_service.learning.strategies.registry import load_strategy

STATE_FORMAT = 1
T = TypeVar("T")


def _one_class(x: np.ndarray) -> np.ndarray:
    return np.ones((len(x), 1), np.float32)


def _staged(
    extractor: Callable[[np.ndarray], np.ndarray],
    scorer: Callable[[np.ndarray], T],
    landmarks: np.ndarray,
    on_stages: Callable[[float, float], None] | None,
) -> T:
    """``scorer(extractor(landmarks))``, telling ``on_stages`` how long each of the two took."""
    if on_stages is None:
        return scorer(extractor(landmarks))
    t0 = time.perf_counter()
    x = extractor(landmarks)
    t1 = time.perf_counter()
    out = scorer(x)
    on_stages(t1 - t0, time.perf_counter() - t1)
    return out


class LearnerConfig(BaseModel):
    """Everything that defines a learner before it has seen data."""

    model_config = ConfigDict(extra="forbid")

    strategy: str = Field("icarl", description="entry-point name in the hagil.strategies group")
    strategy_params: dict[str, Any] = Field(default_factory=dict)
    features: str = Field(DEFAULT_FEATURES, description="'+'-joined feature representations")
    feature_dims: int = Field(2, description="2: x, y (paper); 3: x, y, z")
    feature_normalization: str = Field("none", description="'none' (paper) or 'scale'")
    feature_invariance: str = Field(
        "none", description="'none' (paper), 'all' or '+'-joined mirror, rotation, scale (features.canonical)"
    )
    open_set_score: Literal["strategy", "prior"] = Field(
        "strategy",
        description="known-ness: 'prior' (a fixed space whose threshold holds for new people, "
        "openset.prior) or 'strategy' (its own score; versions saved before 'prior' existed)",
    )
    embedding: str | None = Field(
        None, description="a pretrained embedding of the hagil.embeddings group (e.g. 'hand-v1'); None: none"
    )
    embedding_mode: Literal["frozen", "init"] = Field(
        "frozen",
        description="'frozen': the embedding is the feature extractor; 'init': HagilNet's body "
        "starts from its weights and is fine-tuned",
    )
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
    knownness: np.ndarray | None = None  # N, higher = more like the taught classes
    threshold: float | None = None  # knownness below it is "unknown"; None = open set off

    @property
    def unknown(self) -> np.ndarray:
        if self.knownness is None or self.threshold is None:
            return np.zeros(len(self.labels), dtype=bool)
        return self.knownness < self.threshold


def subject_tags(
    names: Sequence[str], arrays: Mapping[str, np.ndarray], subjects: Mapping[str, Sequence[str]] | None
) -> np.ndarray | None:
    """One subject tag per sample, in the order of ``names`` ("" where none was given)."""
    if not subjects:
        return None
    out: list[str] = []
    for n in names:
        tags = list(subjects.get(n, ())) or [""] * len(arrays[n])
        if len(tags) != len(arrays[n]):
            raise InvalidInputError(f"class {n!r} has {len(arrays[n])} samples but {len(tags)} subject tags")
        out.extend(str(t) for t in tags)
    return np.asarray(out, dtype=object)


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
        self.feature_spec = FeatureSpec.parse(
            cfg.features, cfg.feature_dims, cfg.feature_normalization, cfg.feature_invariance
        )
        self.extractor: FeatureExtractor | EmbeddedFeatures = FeatureExtractor(self.feature_spec)
        self.embedding = None
        width = self.feature_spec.size
        if cfg.embedding is not None:  # the embedding's own features, then (frozen) the embedding
            self.embedding, self.feature_spec, self.extractor, width = embedding_input(cfg)
        self.strategy = load_strategy(cfg.strategy, cfg.strategy_params)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            self.net = HagilNet(width, 0, cfg.net)
        if self.embedding is not None and cfg.embedding_mode == "init":
            self.embedding.load_into(self.net)
        self.net.eval()
        self.memory = ExemplarMemory(cfg.memory)
        self.class_names: list[str] = []
        self.tasks: list[list[str]] = []
        self.reports: list[TaskReport] = []
        self._scorer: Callable[[np.ndarray], np.ndarray] | None = None  # built lazily, reset on change
        self._open_scorer: OpenScorer | None = None
        self.solo: np.ndarray | None = None
        """Landmarks of the only class of a one-class model: a detector, trained on at the next task."""
        self.solo_subjects: list[str] | None = None
        """The subject tag of each row of ``solo`` (None: untagged), carried into the first trained task."""
        self.open_set: OpenSetCalibration | None = None
        self.temperature = 1.0
        """Class probabilities are p ** (1 / temperature), renormalised (fitted by ``calibrate_open_set``)."""
        self.class_shots: dict[str, int] = {}
        """Samples each class was taught from (the open-set prior's threshold rises with them)."""

    # ----- learning ------------------------------------------------------------------------------
    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    def learn(
        self,
        samples: Mapping[str, np.ndarray],
        progress: ProgressFn | None = None,
        subjects: Mapping[str, Sequence[str]] | None = None,
    ) -> TaskReport:
        """Learn one task: a mapping from each new class name to its landmarks (N x 21 x 2|3).

        ``subjects`` optionally tags each sample of a class with the person it shows, so that the
        exemplars kept of it can be erased later.
        """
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
        tags = subject_tags(names, arrays, subjects)
        if self.num_classes == 0 and sum(len(a) for a in arrays.values()) < 2:
            raise InvalidInputError("the first task needs at least two samples")
        if self.solo is not None and self.solo.shape[2] != next(iter(arrays.values())).shape[2]:
            arrays = {n: a[:, :, : min(a.shape[2], self.solo.shape[2])] for n, a in arrays.items()}
        dims = {a.shape[2] for a in arrays.values()}
        if len(dims) > 1:
            arrays = {n: a[:, :, : min(dims)] for n, a in arrays.items()}

        snapshot = self._snapshot()
        self._reset_scorers()
        try:
            if self.num_classes == 0 and len(names) == 1:
                return self._learn_solo(names[0], arrays[names[0]], start, tags)
            return self._learn(names, arrays, progress, start, tags)
        except BaseException:
            self._restore(snapshot)
            raise
        finally:
            self._reset_scorers()

    def _reset_scorers(self) -> None:
        self._scorer = None
        self._open_scorer = None
        self.open_set = None  # a changed model needs a new threshold (``calibrate_open_set``)
        self.temperature = 1.0

    def _learn_solo(
        self, name: str, landmarks: np.ndarray, start: float, tags: np.ndarray | None = None
    ) -> TaskReport:
        """A one-class model: a detector from the class's own samples, no training.

        Cross-entropy over one logit is 0, so training would leave the body at its random start.
        The model keeps the samples instead and answers with the cosine of a hand's input features
        to their mean (see ``_solo_knownness``); the next task trains on them as its first task.
        """
        self.solo = landmarks.copy()
        self.solo_subjects = None if tags is None else [str(t) for t in tags]
        self.class_shots[name] = len(landmarks)
        self.class_names.append(name)
        self.tasks.append([name])
        report = TaskReport(
            len(self.tasks) - 1, [name], len(landmarks), 0, 0.0, time.perf_counter() - start, 0.0
        )
        self.reports.append(report)
        return report

    @property
    def is_one_class(self) -> bool:
        return self.solo is not None

    def _learn(
        self,
        names: list[str],
        arrays: dict[str, np.ndarray],
        progress: ProgressFn | None,
        start: float,
        tags: np.ndarray | None = None,
    ) -> TaskReport:
        if self.solo is not None:
            # The first trained task: the one-class model's samples join the new ones, and the
            # strategy sees task 0 (epochs_first, nothing to distil from an untrained network).
            solo_name = self.class_names.pop()
            self.tasks.pop()
            names = [solo_name, *names]
            arrays = {solo_name: self.solo[:, :, : next(iter(arrays.values())).shape[2]], **arrays}
            if self.solo_subjects is not None or tags is not None:  # the solo samples keep their tags
                solo_tags = self.solo_subjects or [""] * len(self.solo)
                new_tags = [""] * (sum(len(a) for a in arrays.values()) - len(self.solo))
                rest = list(tags) if tags is not None else new_tags
                tags = np.asarray([*solo_tags, *rest], dtype=object)
            self.solo, self.solo_subjects = None, None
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
            extra={} if tags is None else {"subjects": tags},
        )
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.net.add_classes(len(names))
            self.strategy.before_task(ctx)
            stats = self.strategy.train_loop(ctx)
            self.strategy.after_task(ctx)
        self.net.eval()
        for n in names:
            self.class_shots[n] = int((ys == new_idx[names.index(n)]).sum())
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
        """N x C class probabilities for a batch of hands (or one hand, 21 x D), tempered by the
        version's calibrated temperature (1 until ``calibrate_open_set``).

        ``on_stages(feature_seconds, inference_seconds)`` is told how long each stage took (the
        serving metrics' hook); without it nothing is timed."""
        return self._tempered(self.raw_scores(landmarks, on_stages))

    def raw_scores(
        self, landmarks: np.ndarray, on_stages: Callable[[float, float], None] | None = None
    ) -> np.ndarray:
        """The strategy's own class scores, before temperature scaling."""
        if self.num_classes == 0:
            raise FailedPreconditionError("the model has not learned any class yet")
        if self.solo is not None:
            return self._scores_and_knownness(landmarks, on_stages)[0]
        scorer = self._scorer
        if scorer is None:
            scorer = self._scorer = self.strategy.numpy_scorer(self.net) or self._torch_scorer
        return _staged(self.extractor, scorer, landmarks, on_stages)

    def _tempered(self, p: np.ndarray) -> np.ndarray:
        return temper(p, self.temperature)

    def _scores_and_knownness(
        self, landmarks: np.ndarray, on_stages: Callable[[float, float], None] | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        if self.num_classes == 0:
            raise FailedPreconditionError("the model has not learned any class yet")
        scorer = self._open_scorer
        if scorer is None:
            scorer = self._open_scorer = self._build_open_scorer()
        lm = validate_landmarks(landmarks, self.feature_spec.dims)
        t0 = time.perf_counter()
        x = self.extractor.of_valid(lm)
        t1 = time.perf_counter()
        s, known = scorer(x, lm)
        if on_stages is not None:
            on_stages(t1 - t0, time.perf_counter() - t1)
        return self._tempered(s), known

    @property
    def open_set_kind(self) -> str:
        """The known-ness score this model answers with (``hagil_service.learning.openset``)."""
        if self.config.open_set_score == "prior" and (self.solo is not None or len(self.memory)):
            return PRIOR_KIND
        if self.solo is not None:
            return "cosine-input"
        return capabilities.open_set_fit(self.strategy, self.net, self.memory)[0]

    def _build_open_scorer(self) -> OpenScorer:
        if self.open_set_kind == PRIOR_KIND:
            if self.solo is not None:
                per_class = [self.solo]
                class_scores: Callable[[np.ndarray], np.ndarray] = _one_class
            else:
                d = self.feature_spec.dims
                empty = np.zeros((0, 21, d), np.float32)
                per_class = [self.memory.landmarks.get(c, empty) for c in range(self.num_classes)]
                class_scores = self.strategy.numpy_scorer(self.net) or self._torch_scorer
            frozen = isinstance(self.extractor, EmbeddedFeatures)  # x is the embedding, not features
            shares = uses_prior_features(self.feature_spec) and not frozen
            return prior_scorer(class_scores, per_class, shares)
        if self.solo is not None:
            return solo_scorer(self.extractor(self.solo))
        return build_open_scorer(self.strategy, self.net, self.memory, self._torch_scorer)

    def scores_open(
        self, landmarks: np.ndarray, on_stages: Callable[[float, float], None] | None = None
    ) -> np.ndarray:
        """N x (C + 1): the class scores, then the known-ness, from one scoring pass
        (``on_stages`` as in ``scores``)."""
        s, known = self._scores_and_knownness(landmarks, on_stages)
        out = np.empty((s.shape[0], s.shape[1] + 1), s.dtype)  # not concatenate: it drops the GIL
        out[:, :-1] = s
        out[:, -1] = known
        return out

    def knownness(self, landmarks: np.ndarray) -> np.ndarray:
        """N known-ness scores (higher = more like the taught classes); see ``learning.openset``."""
        return self._scores_and_knownness(landmarks)[1]

    def calibrate_open_set(
        self, held_out: Mapping[str, np.ndarray], target_tpr: float = 0.95, spread: float | None = None
    ) -> OpenSetCalibration:
        """Fit the unknown threshold on held-out hands of known classes (see openset.calibration).

        Fewer than ``MIN_HELD_OUT`` held-out hands, and it uses what the model keeps (exemplars, or
        a one-class model's samples) instead. Either way those hands come from the training people,
        so their known-ness is optimistic for new people: ``spread`` (default ``DEFAULT_SPREAD``)
        widens the threshold around their median (see ``hagil_service.learning.openset.calibration``).
        """
        dims = self.feature_spec.dims
        rows = [  # held-out sets of different classes may have 2 or 3 coordinates: use the model's
            validate_landmarks(a, dims)[:, :, :dims] for n, a in held_out.items() if n in self.class_names
        ]
        rows = [r for r in rows if len(r)]
        lms = np.concatenate(rows) if rows else np.zeros((0, 21, dims), np.float32)
        if spread is None:
            spread = DEFAULT_SPREAD
        kind = self.open_set_kind
        self.temperature = self._fit_temperature(held_out)
        if kind == PRIOR_KIND:  # the shipped prior; the teachers' own hands only lower it
            own = self.knownness(lms) if len(lms) else np.zeros(0)
            self.open_set = calibrate_prior(own, target_tpr, spread, self.fewest_shots)
            self.open_set.temperature = self.temperature
            return self.open_set
        source = "held-out"
        if len(lms) < MIN_HELD_OUT:
            source = "training"
            lms = self.solo if self.solo is not None else self.memory_landmarks()
        scores = self.knownness(lms[:, :, :dims]) if len(lms) else np.zeros(0)
        self.open_set = calibrate(kind, scores, target_tpr, spread, source)
        self.open_set.temperature = self.temperature
        return self.open_set

    def _fit_temperature(self, held_out: Mapping[str, np.ndarray]) -> float:
        """The shipped prior's temperature for this strategy (fitted on new people's hands), else
        the least-NLL one on ``held_out`` (its teachers' hands: at least ``MIN_HELD_OUT``), else 1."""
        self.temperature = 1.0
        if self.solo is not None:
            return 1.0
        if self.config.open_set_score == "prior":
            prior = prior_temperature(self.config.strategy)
            if prior is not None:
                return prior
        dims = self.feature_spec.dims
        index = {n: i for i, n in enumerate(self.class_names)}
        parts = [
            (index[n], validate_landmarks(a, dims)[:, :, :dims]) for n, a in held_out.items() if n in index
        ]
        parts = [(i, a) for i, a in parts if len(a)]
        if sum(len(a) for _, a in parts) < MIN_HELD_OUT:
            return 1.0
        lms = np.concatenate([a for _, a in parts])
        y = np.concatenate([np.full(len(a), i) for i, a in parts])
        return fit_temperature(np.log(np.maximum(self.raw_scores(lms), 1e-30)), y)

    @property
    def fewest_shots(self) -> int | None:
        """The fewest samples any class was taught from (None: not recorded, e.g. older versions)."""
        counts = [self.class_shots[n] for n in self.class_names if n in self.class_shots]
        return min(counts) if counts and len(counts) == self.num_classes else None

    def memory_landmarks(self) -> np.ndarray:
        d = self.feature_spec.dims  # exemplars of different tasks may have 2 or 3 coordinates
        parts = [
            self.memory.landmarks[c][:, :, :d] for c in self.memory.classes if c in self.memory.landmarks
        ]
        return np.concatenate(parts) if parts else np.zeros((0, 21, self.feature_spec.dims), np.float32)

    def _torch_scorer(self, x: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            return self.strategy.scores(self.net, torch.from_numpy(x)).numpy()

    def predict(
        self, landmarks: np.ndarray, open_set: bool = False, threshold: float | None = None
    ) -> Prediction:
        """Best class per hand; with ``open_set`` also the known-ness and the threshold to use
        (``threshold``, else the calibrated one, else None: nothing is called unknown)."""
        if not open_set:
            s = self.scores(landmarks)
            labels = s.argmax(axis=1)
            return Prediction(labels=labels, names=[self.class_names[i] for i in labels], scores=s)
        s, known = self._scores_and_knownness(landmarks)
        labels = s.argmax(axis=1)
        if threshold is None and self.open_set is not None:
            threshold = self.open_set.threshold
        return Prediction(labels, [self.class_names[i] for i in labels], s, known, threshold)

    # ----- state ---------------------------------------------------------------------------------
    def _snapshot(self) -> dict[str, Any]:
        return {
            "net": copy.deepcopy(self.net),
            "memory": copy.deepcopy(self.memory),
            "strategy": copy.deepcopy(self.strategy),
            "class_names": list(self.class_names),
            "tasks": copy.deepcopy(self.tasks),
            "reports": list(self.reports),
            "solo": self.solo,
            "solo_subjects": self.solo_subjects,
            "open_set": self.open_set,
            "temperature": self.temperature,
            "class_shots": dict(self.class_shots),
        }

    def _restore(self, snap: dict[str, Any]) -> None:
        self.net, self.memory, self.strategy = snap["net"], snap["memory"], snap["strategy"]
        self.class_names, self.tasks, self.reports = snap["class_names"], snap["tasks"], snap["reports"]
        self.solo, self.solo_subjects, self.open_set = snap["solo"], snap["solo_subjects"], snap["open_set"]
        self.temperature, self.class_shots = snap["temperature"], snap["class_shots"]

    def clone(self) -> IncrementalLearner:
        """An independent copy (the service trains a clone while the original keeps serving)."""
        twin = copy.deepcopy(self)
        twin._scorer = None
        twin._open_scorer = None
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
            "reports": [asdict(r) for r in self.reports],  # what each task cost, for the history
            "solo": None if self.solo is None else torch.from_numpy(np.ascontiguousarray(self.solo)),
            "solo_subjects": None if self.solo_subjects is None else list(self.solo_subjects),
            "open_set": None if self.open_set is None else self.open_set.to_dict(),
            "temperature": float(self.temperature),
            "class_shots": {str(k): int(v) for k, v in self.class_shots.items()},
            "embedding": None if self.embedding is None else self.embedding.identity,
        }

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> IncrementalLearner:
        if state.get("format") != STATE_FORMAT:
            raise InvalidInputError(f"unsupported learner state format {state.get('format')!r}")
        learner = cls(LearnerConfig.model_validate(state["config"]))
        check_embedding(learner.embedding, state.get("embedding"))
        learner.class_names = list(state["class_names"])
        learner.tasks = [list(t) for t in state["tasks"]]
        solo = state.get("solo")
        learner.solo = None if solo is None else solo.numpy()
        tags = state.get("solo_subjects")  # absent in versions saved before one-class models kept tags
        learner.solo_subjects = None if tags is None else [str(t) for t in tags]
        if learner.class_names and learner.solo is None:
            learner.net.add_classes(len(learner.class_names))
        learner.net.load_state_dict(state["net"])
        learner.net.eval()
        learner.memory = ExemplarMemory.from_state_dict(_to_numpy(state["memory"]))
        learner.strategy.load_state_dict(state["strategy"])
        learner.reports = [TaskReport(**r) for r in state.get("reports", [])]  # absent in older states
        if state.get("open_set"):
            learner.open_set = OpenSetCalibration.from_dict(state["open_set"])
        learner.temperature = float(state.get("temperature", 1.0))  # absent: saved before it existed
        learner.class_shots = {str(k): int(v) for k, v in (state.get("class_shots") or {}).items()}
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
