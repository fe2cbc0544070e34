"""The predictor: answers Predict, StreamPredict frames and Evaluate from a loaded version.

It reads versions from the version cache and never changes them. Every hand gets its known-ness
from the same scoring pass as its class scores, and "unknown" against the caller's threshold or the
version's calibrated one (open_set.enabled per model). What plugs in here later: response-size
bounds; image decoding and its budgets live in ``decoding`` (one place for a decode pool).
"""

from __future__ import annotations

import dataclasses
import unicodedata
from collections.abc import Sequence
from typing import Any

import numpy as np

from hagil_service.api.evaluation import EvaluationResult
from hagil_service.api.types import HandResult, ImageData, PredictResult, SampleSet
from hagil_service.common.errors import InvalidInputError
from hagil_service.config import BackendSettings, HagilSettings
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.evaluation import UNKNOWN_LABEL, score_predictions
from hagil_service.serving.input.backends import BackendPool
from hagil_service.serving.input.decode_pool import ImageDecoder
from hagil_service.serving.input.decoding import backend_name, extract_samples
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline
from hagil_service.serving.limits.limits import check_images, check_rows
from hagil_service.serving.models import LoadedVersion
from hagil_service.serving.state import READY, STOPPING, ServiceState
from hagil_service.serving.streams import PredictStream


class Predictor:
    def __init__(
        self, settings: HagilSettings, cache: VersionCache, backends: BackendPool, state: ServiceState
    ) -> None:
        self.settings = settings
        self.cache = cache
        self.backends = backends
        self.state = state
        self.observer: ServiceObserver = ServiceObserver()  # set by the manager's ``observer``
        self._open_set_enabled: dict[str, bool] = {}  # open_set.enabled per model, read once
        self.decoder = ImageDecoder(settings.limits)  # decode pool and decoded-bytes budget

    def serving(self, model_id: str, version: int = 0) -> LoadedVersion:
        return self.cache.serving(model_id, version)

    def backend_settings(self, model_id: str) -> BackendSettings:
        return self.settings.model_settings(model_id).backend

    def backend_for(self, model_id: str) -> Any:
        return self.backends.get(self.backend_settings(model_id))

    def _top_k(self, top_k: int) -> int:
        return top_k or self.settings.prediction.top_k

    def _open_enabled(self, model_id: str) -> bool:
        cached = self._open_set_enabled.get(model_id)
        if cached is None:
            cached = self.settings.model_settings(model_id).open_set.enabled
            self._open_set_enabled[model_id] = cached
        return cached

    def predict_landmarks(
        self,
        model_id: str,
        landmarks: np.ndarray,
        version: int = 0,
        top_k: int = 0,
        unknown_threshold: float | None = None,
    ) -> PredictResult:
        """``unknown_threshold``: the caller's open-set threshold (None: the version's calibrated one)."""
        self.state.require(READY, STOPPING)
        check_rows(self.settings.limits, len(landmarks) if np.ndim(landmarks) == 3 else 1)
        loaded = self.cache.serving(model_id, version)
        scores, known = loaded.open_scores(landmarks)  # one pass: class scores and known-ness
        unknown, thr = loaded.open_set(known, unknown_threshold, self._open_enabled(model_id))
        hands = [
            HandResult(
                i,
                t.labels[0],
                t.scores[0],
                t.labels,
                t.scores,
                unknown=bool(unknown[i]),
                knownness=float(known[i]),
                unknown_threshold=thr,
            )
            for i, t in enumerate(loaded.top_k(scores, self._top_k(top_k)))
        ]
        result = PredictResult(
            model_id, loaded.version, hands, scores=scores, knownness=known, unknown_threshold=thr
        )
        self.observer.predicted(result, landmarks=landmarks)
        return result

    def predict_images(
        self,
        model_id: str,
        images: Sequence[ImageData],
        version: int = 0,
        top_k: int = 0,
        video: tuple[Any, int, str] | None = None,
        unknown_threshold: float | None = None,
        strict: bool = False,
        deadline: CallDeadline = NO_DEADLINE,
    ) -> PredictResult:
        """Every hand in every image. ``video`` = (backend, timestamp_ms, stream_id) for tracking mode.

        Images are decoded and searched in the decode pool within the decoded-bytes budget, and
        ``deadline`` is checked before each image's decode and detection (``decode_pool``). An image
        that cannot be decoded is reported in ``images_unreadable`` and the others are answered,
        unless ``strict`` (or a video frame, or no image at all is readable): then the call fails
        with INVALID_ARGUMENT naming it."""
        self.state.require(READY, STOPPING)
        if not images:
            raise InvalidInputError("no images to predict")
        check_images(self.settings.limits, len(images))
        loaded = self.cache.serving(model_id, version)
        backend = video[0] if video else self.backend_for(model_id)
        found: list[tuple[int, Any]] = []
        empty: list[int] = []
        unreadable: list[tuple[int, str]] | None = None if (strict or video) else []

        def detect(i: int, rgb: np.ndarray) -> Any:
            return backend.detect_video(rgb, video[1], video[2]) if video else backend.detect(rgb)

        detected = self.decoder.map(images, detect, deadline, unreadable=unreadable)
        if unreadable and len(unreadable) == len(images):
            raise InvalidInputError(unreadable[0][1])
        for i, hands in enumerate(detected):
            if hands is None:
                continue  # unreadable: listed in images_unreadable
            if not hands:
                empty.append(i)
            found.extend((i, h) for h in hands)
        deadline.check("scoring the hands")
        result = PredictResult(model_id, loaded.version, [], empty, backend_name(backend))
        result.images_unreadable = unreadable or []
        if not found:
            self.observer.predicted(result, images)
            return result
        scores, known = loaded.open_scores(np.stack([h.landmarks for _, h in found]))
        unknown, thr = loaded.open_set(known, unknown_threshold, self._open_enabled(model_id))
        tops = loaded.top_k(scores, self._top_k(top_k))
        for j, ((i, det), top) in enumerate(zip(found, tops, strict=True)):
            result.hands.append(
                HandResult.from_detection(
                    i,
                    det,
                    label=top.labels[0],
                    score=top.scores[0],
                    top_labels=top.labels,
                    top_scores=top.scores,
                    unknown=bool(unknown[j]),
                    knownness=float(known[j]),
                    unknown_threshold=thr,
                )
            )
        result.scores, result.knownness, result.unknown_threshold = scores, known, thr
        self.observer.predicted(result, images)
        return result

    def open_stream(
        self,
        model_id: str,
        version: int = 0,
        smoothing_window: int = 0,
        top_k: int = 0,
        skip_bad_frames: bool = False,
        unknown_threshold: float | None = None,
        hold_frames: int = 0,
    ) -> PredictStream:
        self.state.require(READY)
        self.cache.slot(model_id)
        stream = PredictStream(self, model_id, version, smoothing_window, top_k, skip_bad_frames)
        stream.unknown_threshold, stream.hold_frames = unknown_threshold, hold_frames
        return stream

    def evaluate(
        self,
        model_id: str,
        samples: Sequence[SampleSet],
        version: int = 0,
        deadline: CallDeadline = NO_DEADLINE,
    ) -> EvaluationResult:
        self.state.require(READY, STOPPING)
        for s in samples:  # labels are looked up as class names are stored: NFC
            s.name = unicodedata.normalize("NFC", s.name)
        lim = self.settings.limits
        if not samples or not any(s.count for s in samples):
            raise InvalidInputError("no labelled samples to evaluate")
        check_images(lim, sum(len(s.images) for s in samples))
        check_rows(lim, sum(0 if s.landmarks is None else len(s.landmarks) for s in samples))
        loaded = self.cache.serving(model_id, version)
        names = loaded.class_names
        unknown = sorted({s.name for s in samples} - set(names))
        if unknown:
            raise InvalidInputError(
                f"labels not in version {loaded.version} of model {model_id!r}: "
                + ", ".join(map(repr, unknown))
            )
        needs_backend = any(s.images for s in samples)
        backend = self.backend_for(model_id) if needs_backend else None
        xs, ys, no_hand = [], [], 0
        index = {n: i for i, n in enumerate(names)}
        for s in samples:
            arr, missing = extract_samples(backend, s, loaded.dims, self.decoder, deadline=deadline)
            no_hand += missing
            if arr is not None:
                xs.append(arr[:, :, : loaded.dims])
                ys.append(np.full(len(arr), index[s.name], np.int64))
        if not xs:
            raise InvalidInputError(f"no hand found in any of the {no_hand} images")
        true = np.concatenate(ys)
        scores, known = loaded.open_scores(np.concatenate(xs))
        closest = scores.argmax(axis=1)
        is_unknown, _ = loaded.open_set(known, None, self._open_enabled(model_id))
        pred = np.where(is_unknown, len(names), closest)  # "unknown" is an answer, never a correct one
        order = list(dict.fromkeys(s.name for s in samples if s.name in index))
        order = [n for n in order if (true == index[n]).any()]
        correct, per_class, cm, per_task = score_predictions(
            true, pred, [*names, UNKNOWN_LABEL], loaded.learner.tasks, order
        )
        per_class = [
            dataclasses.replace(
                c,
                unknown=int(is_unknown[true == index[c.label]].sum()),
                closed_set_correct=int((closest[true == index[c.label]] == index[c.label]).sum()),
            )
            for c in per_class
        ]
        closed = int((closest == true).sum())
        result = EvaluationResult(
            model_id=model_id,
            model_version=loaded.version,
            samples=len(true),
            correct=correct,
            accuracy=correct / len(true),
            per_class=per_class,
            labels=list(names),
            confusion=cm[: len(names), : len(names)],
            per_task=per_task,
            images_without_hand=no_hand,
            unknown=int(is_unknown.sum()),
            confusion_unknown=cm[: len(names), len(names)].copy(),
            closed_set_correct=closed,
            closed_set_accuracy=closed / len(true),
            knownness=known,
            true=true,
            unknown_threshold=loaded.open_set(known[:1], None, self._open_enabled(model_id))[1],
        )
        self.observer.evaluated(result, loaded.learner.tasks)
        return result
