"""The predictor: answers Predict, StreamPredict frames and Evaluate from a loaded version.

It reads versions from the version cache and never changes them. What plugs in here later:
known-ness / "unknown" scores next to the class scores (``_hands``), and response-size bounds;
image decoding and its budgets live in ``decoding`` (one place for a decode pool).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from hagil_service.config import BackendSettings, HagilSettings
from hagil_service.errors import InvalidInputError
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.service.backends import BackendPool
from hagil_service.service.cache import VersionCache
from hagil_service.service.decoding import backend_name, decode, extract_samples
from hagil_service.service.evaluation import EvaluationResult, score_predictions
from hagil_service.service.limits import check_images, check_rows
from hagil_service.service.models import LoadedVersion
from hagil_service.service.state import READY, STOPPING, ServiceState
from hagil_service.service.streams import PredictStream
from hagil_service.service.types import HandResult, ImageData, PredictResult, SampleSet


class Predictor:
    def __init__(
        self, settings: HagilSettings, cache: VersionCache, backends: BackendPool, state: ServiceState
    ) -> None:
        self.settings = settings
        self.cache = cache
        self.backends = backends
        self.state = state
        self.observer: ServiceObserver = ServiceObserver()  # set by the manager's ``observer``

    def serving(self, model_id: str, version: int = 0) -> LoadedVersion:
        return self.cache.serving(model_id, version)

    def backend_settings(self, model_id: str) -> BackendSettings:
        return self.settings.model_settings(model_id).backend

    def backend_for(self, model_id: str) -> Any:
        return self.backends.get(self.backend_settings(model_id))

    def _top_k(self, top_k: int) -> int:
        return top_k or self.settings.prediction.top_k

    def predict_landmarks(
        self, model_id: str, landmarks: np.ndarray, version: int = 0, top_k: int = 0
    ) -> PredictResult:
        self.state.require(READY, STOPPING)
        check_rows(self.settings.limits, len(landmarks) if np.ndim(landmarks) == 3 else 1)
        loaded = self.cache.serving(model_id, version)
        scores = loaded.scores(landmarks)
        hands = [
            HandResult(i, t.labels[0], t.scores[0], t.labels, t.scores)
            for i, t in enumerate(loaded.top_k(scores, self._top_k(top_k)))
        ]
        result = PredictResult(model_id, loaded.version, hands, scores=scores)
        self.observer.predicted(result, landmarks=landmarks)
        return result

    def predict_images(
        self,
        model_id: str,
        images: Sequence[ImageData],
        version: int = 0,
        top_k: int = 0,
        video: tuple[Any, int, str] | None = None,
    ) -> PredictResult:
        """Every hand in every image. ``video`` = (backend, timestamp_ms, stream_id) for tracking mode."""
        self.state.require(READY, STOPPING)
        if not images:
            raise InvalidInputError("no images to predict")
        check_images(self.settings.limits, len(images))
        loaded = self.cache.serving(model_id, version)
        backend = video[0] if video else self.backend_for(model_id)
        found: list[tuple[int, Any]] = []
        empty: list[int] = []
        for i, image in enumerate(images):
            rgb = decode(image, i, self.settings.limits)
            hands = backend.detect_video(rgb, video[1], video[2]) if video else backend.detect(rgb)
            if not hands:
                empty.append(i)
            found.extend((i, h) for h in hands)
        result = PredictResult(model_id, loaded.version, [], empty, backend_name(backend))
        if not found:
            self.observer.predicted(result, images)
            return result
        scores = loaded.scores(np.stack([h.landmarks for _, h in found]))
        for (i, det), top in zip(found, loaded.top_k(scores, self._top_k(top_k)), strict=True):
            result.hands.append(
                HandResult(
                    input_index=i,
                    label=top.labels[0],
                    score=top.scores[0],
                    top_labels=top.labels,
                    top_scores=top.scores,
                    landmarks=det.landmarks,
                    world_landmarks=det.world_landmarks,
                    handedness=det.handedness,
                    handedness_score=det.handedness_score,
                    bbox=det.bbox,
                    detection_score=det.score,
                )
            )
        result.scores = scores
        self.observer.predicted(result, images)
        return result

    def open_stream(
        self,
        model_id: str,
        version: int = 0,
        smoothing_window: int = 0,
        top_k: int = 0,
        skip_bad_frames: bool = False,
    ) -> PredictStream:
        self.state.require(READY)
        self.cache.slot(model_id)
        return PredictStream(self, model_id, version, smoothing_window, top_k, skip_bad_frames)

    def evaluate(self, model_id: str, samples: Sequence[SampleSet], version: int = 0) -> EvaluationResult:
        self.state.require(READY, STOPPING)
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
            arr, missing = extract_samples(backend, s, loaded.dims, lim)
            no_hand += missing
            if arr is not None:
                xs.append(arr[:, :, : loaded.dims])
                ys.append(np.full(len(arr), index[s.name], np.int64))
        if not xs:
            raise InvalidInputError(f"no hand found in any of the {no_hand} images")
        true = np.concatenate(ys)
        pred = loaded.scores(np.concatenate(xs)).argmax(axis=1)
        order = list(dict.fromkeys(s.name for s in samples if s.name in index))
        order = [n for n in order if (true == index[n]).any()]
        correct, per_class, cm, per_task = score_predictions(true, pred, names, loaded.learner.tasks, order)
        result = EvaluationResult(
            model_id=model_id,
            model_version=loaded.version,
            samples=len(true),
            correct=correct,
            accuracy=correct / len(true),
            per_class=per_class,
            labels=list(names),
            confusion=cm,
            per_task=per_task,
            images_without_hand=no_hand,
        )
        self.observer.evaluated(result, loaded.learner.tasks)
        return result
