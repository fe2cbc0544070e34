"""StreamPredict's per-stream state: backend tracking id, timestamps, and label smoothing."""

from __future__ import annotations

import contextlib
import time
import uuid
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from hagil_service.api.types import FrameResult, HandResult, ImageData
from hagil_service.common.errors import InvalidInputError

if TYPE_CHECKING:
    from hagil_service.serving.predictor import Predictor


class PredictStream:
    """One video stream. Not thread-safe: a stream's frames arrive in order on one RPC.

    Smoothing averages each hand's class scores and known-ness over its last ``window`` frames, so
    "unknown" is smoothed too. Hands are matched across frames by handedness when each is unique in
    the frame, else by position; a hand missing from a frame starts afresh, and so does every hand
    when the model version changes. With ``hold_frames`` N > 1, a new label (unknown included) is
    reported only once it has been the frame's label N frames in a row (hysteresis), so a hand
    passing from one sign to another does not fire the signs in between.
    """

    unknown_threshold: float | None = None
    hold_frames: int = 0

    def __init__(
        self,
        predictor: Predictor,
        model_id: str,
        version: int = 0,
        smoothing_window: int = 0,
        top_k: int = 0,
        skip_bad_frames: bool = False,
    ) -> None:
        self.predictor = predictor
        self.skip_bad_frames = skip_bad_frames
        self.model_id = model_id
        self.version = version
        cap = predictor.settings.limits.max_smoothing_window
        if not 0 <= smoothing_window <= cap:  # the history holds this many frames per hand
            raise InvalidInputError(
                f"smoothing_window {smoothing_window} is out of range: use 0-{cap} frames "
                "(limits.max_smoothing_window)"
            )
        self.window = max(1, smoothing_window)
        self.top_k = top_k
        self.stream_id = f"stream-{uuid.uuid4().hex[:12]}"
        self.frame_index = 0
        self._last_ts = -1
        self._t0 = time.monotonic()
        self._history: dict[str, deque[np.ndarray]] = {}
        self._known_history: dict[str, deque[float]] = {}
        self._held: dict[str, tuple[str, str, int]] = {}  # key -> (reported, candidate, run length)
        self._history_version = -1
        self._backend: Any = None
        self._on_close: list[Callable[[], None]] = []

    def _timestamp(self, timestamp_ms: int) -> int:
        if timestamp_ms <= 0:
            ts = max(int((time.monotonic() - self._t0) * 1000), self._last_ts + 1)
        else:
            ts = int(timestamp_ms)
            if ts <= self._last_ts:
                raise InvalidInputError(
                    f"frame {self.frame_index}: timestamp {ts} ms is not after the previous frame's "
                    f"{self._last_ts} ms"
                )
        self._last_ts = ts
        return ts

    def process(
        self, image: bytes | None = None, landmarks: np.ndarray | None = None, timestamp_ms: int = 0
    ) -> FrameResult:
        if (image is None) == (landmarks is None):
            raise InvalidInputError(f"frame {self.frame_index}: send either an image or landmarks")
        ts = self._timestamp(timestamp_ms)
        if image is not None:
            if self._backend is None:
                self._backend = self.predictor.backend_for(self.model_id)
                if hasattr(self._backend, "close_stream"):
                    backend, sid = self._backend, self.stream_id
                    self._on_close.append(lambda: backend.close_stream(sid))
            result = self.predictor.predict_images(
                self.model_id,
                [ImageData(image, f"frame {self.frame_index}")],
                self.version,
                self.top_k,
                video=(self._backend, ts, self.stream_id),
                unknown_threshold=self.unknown_threshold,
            )
        else:
            assert landmarks is not None
            result = self.predictor.predict_landmarks(
                self.model_id, landmarks, self.version, self.top_k, unknown_threshold=self.unknown_threshold
            )
        hands = self._smooth(
            result.model_version, result.hands, result.scores, result.knownness, result.unknown_threshold
        )
        hands = self._hold(hands)
        frame = FrameResult(self.frame_index, ts, result.model_version, hands)
        self.frame_index += 1
        return frame

    def bad_frame(self, error: InvalidInputError) -> FrameResult:
        """A frame that could not be used: raise the error, naming the frame, or with
        ``skip_bad_frames`` answer it with the error and go on."""
        where = f"frame {self.frame_index}"
        if not str(error).startswith(where):
            error = InvalidInputError(f"{where}: {error}")
        if not self.skip_bad_frames:
            raise error
        frame = FrameResult(self.frame_index, max(self._last_ts, 0), 0, [], error=str(error))
        self.frame_index += 1
        return frame

    @staticmethod
    def _keys(hands: list[HandResult]) -> list[str]:
        sides = [h.handedness for h in hands]
        return [s if s and sides.count(s) == 1 else f"#{i}" for i, s in enumerate(sides)]

    def _hold(self, hands: list[HandResult]) -> list[HandResult]:
        """Hysteresis: keep reporting the previous label until a new one lasts ``hold_frames``."""
        if self.hold_frames <= 1:
            return hands
        keys = self._keys(hands)
        for stale in set(self._held) - set(keys):
            del self._held[stale]
        for hand, key in zip(hands, keys, strict=True):
            label = "" if hand.unknown else hand.label
            reported, candidate, run = self._held.get(key, (label, label, self.hold_frames))
            run = run + 1 if label == candidate else 1
            candidate = label
            if run >= self.hold_frames:
                reported = label
            self._held[key] = (reported, candidate, run)
            if reported != label:  # still showing the previous label
                hand.raw_label = hand.raw_label or hand.label
                hand.unknown = reported == ""
                if reported:
                    hand.label = reported
                    hand.score = dict(zip(hand.top_labels, hand.top_scores, strict=True)).get(reported, 0.0)
        return hands

    def _smooth(
        self,
        version: int,
        hands: list[HandResult],
        scores: np.ndarray | None,
        known: np.ndarray | None = None,
        threshold: float | None = None,
    ) -> list[HandResult]:
        if self.window <= 1 or scores is None:
            return hands
        if version != self._history_version:
            self._history.clear()
            self._known_history.clear()
            self._history_version = version
        keys = self._keys(hands)
        for stale in set(self._history) - set(keys):
            del self._history[stale]
            self._known_history.pop(stale, None)
        loaded = self.predictor.serving(self.model_id, version)
        k = self.top_k or self.predictor.settings.prediction.top_k
        out: list[HandResult] = []
        for hand, key, row in zip(hands, keys, scores, strict=True):
            hist = self._history.setdefault(key, deque(maxlen=self.window))
            hist.append(row)
            mean = np.mean(np.stack(hist), axis=0, keepdims=True)
            top = loaded.top_k(mean, k)[0]
            hand.raw_label = hand.label
            hand.label, hand.score = top.labels[0], top.scores[0]
            hand.top_labels, hand.top_scores = top.labels, top.scores
            hand.smoothed_frames = len(hist)
            if known is not None:
                khist = self._known_history.setdefault(key, deque(maxlen=self.window))
                khist.append(float(known[len(out)]))
                # the median: one glitch frame (a blurred or half-hidden hand, whose known-ness has no
                # lower bound under some scores) must not turn a confident window unknown
                hand.knownness = float(np.median(np.fromiter(khist, np.float64, len(khist))))
                if threshold is not None:
                    hand.unknown = hand.knownness < threshold
            out.append(hand)
        return out

    def close(self) -> None:
        for fn in self._on_close:
            with contextlib.suppress(Exception):  # the backend may already be closed at shutdown
                fn()
        self._on_close.clear()
