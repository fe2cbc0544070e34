"""IncrementalLearner: learns tasks of new classes, predicts, and saves its whole state.

Every mutating call is transactional: inputs are validated first, and if training fails the
previous state is put back, so a failed call never leaves a half-learned model behind.
"""

from __future__ import annotations

import copy
import io
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch

from hagil_service.common.errors import AlreadyExistsError, FailedPreconditionError, InvalidInputError
from hagil_service.learning.embedding import EmbeddedFeatures
from hagil_service.learning.features import (
    FeatureExtractor,
    FeatureSpec,
    validate_landmarks,
)
from hagil_service.learning.learner.embedding import embedding_input
from hagil_service.learning.learner.records import (
    LearnerConfig,
    Prediction,
    TaskReport,
    subject_tags,
)
from hagil_service.learning.learner.state import learner_from_state, learner_state, restore, snapshot
from hagil_service.learning.memory import ExemplarMemory
from hagil_service.learning.nn import HagilNet
from hagil_service.learning.openset import OpenSetCalibration
from hagil_service.learning.openset.calibration import (
    calibrate_learner,
)
from hagil_service.learning.openset.scores import temper
from hagil_service.learning.openset.scoring import (
    OpenScorer,
    open_scorer_for,
    open_set_kind,
)
from hagil_service.learning.strategies import TaskContext, capabilities
from hagil_service.learning.strategies.base import ProgressFn
from hagil_service.learning.strategies.registry import load_strategy

T = TypeVar("T")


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
        frozen = self.embedding is not None and isinstance(self.extractor, EmbeddedFeatures)
        capabilities.bind_input(self.strategy, self.embedding.centre if frozen and self.embedding else None)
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
        self._posed: tuple[Callable[[np.ndarray, np.ndarray], np.ndarray] | None] | None = None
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
        self._posed = None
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
        report = TaskReport.of_training(task_index, list(names), stats, start)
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
        if self._posed is None:  # looked up once per state, like ``_scorer``
            self._posed = (capabilities.numpy_landmark_scorer(self.strategy, self.net),)
        posed = self._posed[0]
        if posed is not None:  # the rule reads the hand's pose too (ncm's roll prior)
            lm = validate_landmarks(landmarks, self.feature_spec.dims)
            return _staged(self.extractor.of_valid, lambda x: posed(x, lm), lm, on_stages)
        scorer = self._scorer
        if scorer is None:
            scorer = self._scorer = self.strategy.numpy_scorer(self.net) or self.torch_scores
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
        """The known-ness score this model answers with (``learning.openset.scoring``)."""
        return open_set_kind(self)

    def _build_open_scorer(self) -> OpenScorer:
        return open_scorer_for(self)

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
        """Fit the unknown threshold and the temperature (``learning.openset.calibration``)."""
        return calibrate_learner(self, held_out, target_tpr, spread)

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

    def torch_scores(self, x: np.ndarray) -> np.ndarray:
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
        return snapshot(self)

    def _restore(self, snap: dict[str, Any]) -> None:
        restore(self, snap)

    def clone(self) -> IncrementalLearner:
        """An independent copy (the service trains a clone while the original keeps serving)."""
        twin = copy.deepcopy(self)
        twin._scorer = None
        twin._posed = None
        twin._open_scorer = None
        return twin

    def state_dict(self) -> dict[str, Any]:
        return learner_state(self)

    @classmethod
    def from_state_dict(cls, state: dict[str, Any]) -> IncrementalLearner:
        return learner_from_state(cls, state)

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
