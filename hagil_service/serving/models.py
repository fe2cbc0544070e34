"""A version loaded for serving, and the combining predictor that batches concurrent calls.

``LoadedVersion`` is immutable once built: the manager swaps whole objects, so a call that picked
one up keeps using it to the end even if a newer version becomes current meanwhile.
"""

from __future__ import annotations

import functools
import threading
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from hagil_service.learning.features import validate_landmarks
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.registry.types import VersionRecord
from hagil_service.serving.limits.response_size import longest_label_bytes

SMALL_BATCH = 16
"""Up to this many hands, top-k is sorted in Python (see ``LoadedVersion.top_k``)."""


class _Pending:
    __slots__ = ("error", "event", "lead", "result", "rows", "x")

    def __init__(self, x: np.ndarray) -> None:
        self.x = x
        self.rows = len(x)
        self.event = threading.Event()
        self.lead = False
        self.result: np.ndarray | None = None
        self.error: BaseException | None = None

    @property
    def done(self) -> bool:
        return self.result is not None or self.error is not None


class CombiningPredictor:
    """Flat combining: callers that arrive while a forward pass runs are scored together in the next.

    The first caller runs at once (no added latency when alone); callers that find it busy queue up,
    and whoever leads scores the whole queue (up to ``max_batch`` rows) in one call. When the leader's
    own rows are done it hands the lead to the oldest waiter, so no caller serves others for long.
    """

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], max_batch: int = 1024) -> None:
        self._fn = fn
        self._max_batch = max(1, max_batch)
        self._lock = threading.Lock()
        self._queue: list[_Pending] = []
        self._busy = False

    def __call__(self, x: np.ndarray) -> np.ndarray:
        with self._lock:
            item: _Pending | None = None
            if self._busy:
                item = _Pending(x)
                self._queue.append(item)
            else:
                self._busy = True
        if item is None:  # nobody else here: score our own rows, no queue, no event
            try:
                return self._fn(x)
            finally:
                self._release()
        item.event.wait()
        if not item.lead:
            return self._result(item)
        while not item.done:  # we lead: score the queue (our rows among them) in batches
            with self._lock:
                batch: list[_Pending] = []
                rows = 0
                while self._queue and (not batch or rows + self._queue[0].rows <= self._max_batch):
                    nxt = self._queue.pop(0)
                    batch.append(nxt)
                    rows += nxt.rows
            self._run(batch)
        self._release()
        return self._result(item)

    def _release(self) -> None:
        """Hand the lead to the oldest waiter, or go idle."""
        with self._lock:
            if self._queue:
                self._queue[0].lead = True
                self._queue[0].event.set()
            else:
                self._busy = False

    def _run(self, batch: list[_Pending]) -> None:
        try:
            if len(batch) == 1:
                batch[0].result = self._fn(batch[0].x)
            else:
                out = self._fn(np.concatenate([b.x for b in batch]))
                start = 0
                for b in batch:
                    b.result = out[start : start + b.rows]
                    start += b.rows
        except Exception as exc:
            if len(batch) == 1:
                batch[0].error = exc
            else:  # score each on its own, so one bad input fails only its own call
                for b in batch:
                    self._run([b])
                return
        for b in batch:
            b.event.set()

    @staticmethod
    def _result(item: _Pending) -> np.ndarray:
        if item.error is not None:
            raise item.error
        assert item.result is not None
        return item.result


@dataclass(frozen=True)
class TopK:
    labels: list[str]  # best first
    scores: list[float]


class LoadedVersion:
    """One version in memory: its record, its learner, and a combining predictor over the learner."""

    def __init__(
        self,
        record: VersionRecord,
        learner: IncrementalLearner,
        max_batch: int = 1024,
        on_stages: Callable[[float, float], None] | None = None,
    ) -> None:
        """``on_stages(feature_seconds, inference_seconds)`` hears how long each scored batch took."""
        self.record = record
        self.learner = learner
        self.class_names = list(learner.class_names)
        self.label_bytes = longest_label_bytes(self.class_names)  # bounds every Predict's answer
        self.dims = learner.feature_spec.dims
        # learner.scores_open: class scores and known-ness (last column) from one pass.
        fn = functools.partial(learner.scores_open, on_stages=on_stages)
        self._predict = CombiningPredictor(fn, max_batch)
        cal = learner.open_set
        self.unknown_threshold: float | None = None if cal is None else cal.threshold
        if self.class_names:  # warm caches (folded weights) before the first request
            learner.scores_open(np.zeros((1, 21, self.dims), np.float32))

    @property
    def model_id(self) -> str:
        return self.record.model_id

    @property
    def version(self) -> int:
        return self.record.version

    def scores(self, landmarks: np.ndarray) -> np.ndarray:
        """N x C class scores; rows of concurrent calls go through one forward pass."""
        return self.open_scores(landmarks)[0]

    def open_scores(self, landmarks: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N x C class scores, N known-ness) from the same pass."""
        out = self._open(landmarks)
        return out[:, :-1], out[:, -1]

    def _open(self, landmarks: np.ndarray) -> np.ndarray:
        lm = np.asarray(landmarks, dtype=np.float32)
        if lm.ndim == 2:
            lm = lm[None]
        if (
            lm.ndim != 3
            or lm.shape[0] == 0
            or lm.shape[1] != 21
            or lm.shape[2] not in (2, 3)
            or lm.shape[2] < self.dims
        ):
            validate_landmarks(landmarks, self.dims)  # raises, naming the problem
        # Values (NaN, infinity) are checked by the learner's feature extractor.
        return self._predict(np.ascontiguousarray(lm[:, :, : self.dims]))

    def open_set(
        self, known: np.ndarray, threshold: float | None, enabled: bool = True
    ) -> tuple[np.ndarray, float | None]:
        """Which hands are unknown, and the threshold used: the caller's, else the calibrated one.

        ``enabled`` False (open_set.enabled off for the model) calls nothing unknown unless the
        caller set a threshold.
        """
        thr = threshold if threshold is not None else (self.unknown_threshold if enabled else None)
        if thr is None:
            return np.zeros(len(known), dtype=bool), None
        return known < thr, float(thr)

    def top_k(self, scores: np.ndarray, k: int) -> list[TopK]:
        """The ``k`` best classes of each row, best first; ties keep the class order."""
        k = max(1, min(k, scores.shape[1]))
        names = self.class_names
        if len(scores) <= SMALL_BATCH:
            # a few rows: Python's stable sort on plain floats. NumPy's argsort and fancy indexing
            # would each release and re-take the GIL, a thread switch under concurrent calls.
            out = []
            for row in scores.tolist():
                best = sorted(range(len(row)), key=row.__getitem__, reverse=True)[:k]
                out.append(TopK([names[i] for i in best], [row[i] for i in best]))
            return out
        order = np.argsort(-scores, axis=1, kind="stable")[:, :k]
        top = np.take_along_axis(scores, order, axis=1).tolist()
        return [TopK([names[i] for i in row], top[r]) for r, row in enumerate(order.tolist())]
