"""ModelManager: owns the models, their current versions, and one training queue per model.

The transport is a thin layer over this class (cf. Triton's model repository manager): it holds
every loaded version, answers predictions from the current one, queues AddClass jobs per model
and commits their results through the registry, swapping the new version in atomically.

Concurrency model:
- ``slot.current`` is replaced, never mutated; a call reads it once and keeps that version.
- Each model has a FIFO of jobs drained by one thread, so a model's increments apply in order;
  different models' threads run side by side, bounded by the training executor's workers.
- A commit names the version it trained on; if the model moved meanwhile (a Rollback), the commit
  fails (ABORTED) instead of silently discarding the rollback.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hagil_service.config import BackendSettings, HagilSettings
from hagil_service.errors import (
    AlreadyExistsError,
    FailedPreconditionError,
    HagilError,
    InvalidInputError,
    NotFoundError,
    ResourceExhaustedError,
)
from hagil_service.features import validate_landmarks
from hagil_service.learner import IncrementalLearner, LearnerConfig
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.registry import ModelRegistry, VersionMeta, VersionRecord, validate_model_id
from hagil_service.registry.open import open_registry
from hagil_service.registry.registry import LEARNER
from hagil_service.service.backends import BackendPool
from hagil_service.service.errors import UnavailableError
from hagil_service.service.evaluation import EvaluationResult, holdout_figures, score_predictions
from hagil_service.service.holdout import HoldoutSet, holdout_from_bytes, holdout_to_bytes, split_holdout
from hagil_service.service.jobs import Job
from hagil_service.service.limits import admit_job, check_note
from hagil_service.service.models import LoadedVersion
from hagil_service.service.streams import PredictStream
from hagil_service.service.training import TrainingExecutor, TrainRequest, make_executor
from hagil_service.service.types import (
    AddClassSpec,
    ClassSummary,
    HandResult,
    ImageData,
    ModelSummary,
    PredictResult,
    SampleSet,
)

log = logging.getLogger("hagil.service")

HOLDOUT = "holdout"
DEFAULT_MODEL = "default"
MAX_CLASS_NAME = 128


class _ModelSlot:
    """A model's serving state: its current version, a few pinned ones, and its job queue."""

    def __init__(self, model_id: str) -> None:
        self.model_id = model_id
        self.lock = threading.RLock()  # commit + swap, rollback, queue changes
        self.current: LoadedVersion | None = None
        self.broken: str = ""  # why the current version could not be loaded at start-up
        self.pinned: OrderedDict[int, LoadedVersion] = OrderedDict()
        self.queue: deque[Job] = deque()
        self.worker: threading.Thread | None = None


class ModelManager:
    def __init__(
        self,
        settings: HagilSettings,
        registry: ModelRegistry | None = None,
        executor: TrainingExecutor | None = None,
        backends: BackendPool | None = None,
    ) -> None:
        self.settings = settings
        self.registry = registry or open_registry(settings)  # SQLite, or PostgreSQL (registry.url)
        t = settings.training
        self.executor = executor or make_executor(
            t.isolation, t.workers, t.torch_threads, t.nice, t.idle_priority, t.cpus
        )
        self.backends = backends or BackendPool()
        self._slots: dict[str, _ModelSlot] = {}
        self._slots_lock = threading.Lock()
        self._state = "new"  # new -> loading -> ready -> stopping -> stopped
        self._accepting_jobs = True  # False from the start of a drain (SIGTERM)
        self._listeners: list[Callable[[str, VersionRecord], None]] = []
        self.observer = ServiceObserver()  # metrics / Rerun hooks (observability.hooks); no-op default

    # ----- life cycle ------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self._state == "ready"

    def start(self) -> None:
        """Check the config, start training workers, load every model's current version."""
        import torch

        torch.set_num_threads(self.settings.prediction.torch_threads)
        self._state = "loading"
        for model_id in {DEFAULT_MODEL, *self.settings.models}:
            self._learner_config(
                model_id
            )  # a bad strategy or parameter fails here, not at the first AddClass
        self.executor.start()
        for model in self.registry.list_models():
            slot = self._slot(model.model_id, create=True)
            if not model.current_version:
                continue
            try:
                slot.current = self._load(self.registry.get(model.model_id, model.current_version))
            except HagilError as exc:
                slot.broken = (
                    f"version {model.current_version} of model {model.model_id!r} cannot be loaded: {exc}"
                )
                log.error("%s", slot.broken)
        self._state = "ready"
        log.info("serving %d model(s)", sum(1 for s in self._slots.values() if s.current is not None))

    def shutdown(self, grace: float = 0.0) -> None:
        """Stop taking jobs, drop queued ones, give running ones ``grace`` seconds, then stop them."""
        if self._state in ("stopping", "stopped"):
            return
        self._state = "stopping"
        deadline = time.monotonic() + grace
        with self._slots_lock:
            slots = list(self._slots.values())
        for slot in slots:
            with slot.lock:
                for job in list(slot.queue):
                    job.cancel("server shutting down: the job had not started; send it again")
        for slot in slots:
            worker = slot.worker
            if worker is not None:
                worker.join(max(0.0, deadline - time.monotonic()))
        self.executor.close(max(0.0, deadline - time.monotonic()))
        for slot in slots:
            if slot.worker is not None:
                slot.worker.join(10)
        self.backends.close()
        self.registry.close()
        self._state = "stopped"

    def stop_accepting_jobs(self) -> None:
        """Start of a drain: new AddClass get UNAVAILABLE (the client sends it to another replica);
        Predict and the jobs already accepted go on."""
        self._accepting_jobs = False

    def add_listener(self, fn: Callable[[str, VersionRecord], None]) -> None:
        """Call ``fn(model_id, record)`` whenever a model's current version changes (metrics, logs)."""
        self._listeners.append(fn)

    def _require(self, *states: str) -> None:
        if self._state in states:
            return
        if self._state in ("new", "loading"):
            raise UnavailableError("server is starting: models are still loading")
        raise UnavailableError("server is shutting down")

    # ----- models ----------------------------------------------------------------------------------
    def _declared(self, model_id: str) -> bool:
        return model_id == DEFAULT_MODEL or model_id in self.settings.models

    def _slot(self, model_id: str, create: bool = False) -> _ModelSlot:
        validate_model_id(model_id)
        with self._slots_lock:
            slot = self._slots.get(model_id)
            if slot is None:
                if not (create or self._declared(model_id)):
                    known = ", ".join(sorted(self._slots)) or "none yet"
                    raise NotFoundError(f"model {model_id!r} does not exist (models: {known})")
                slot = self._slots[model_id] = _ModelSlot(model_id)
            return slot

    def _load(self, record: VersionRecord) -> LoadedVersion:
        learner = IncrementalLearner.from_bytes(self.registry.read_artifact(record, LEARNER))
        return LoadedVersion(record, learner, self.settings.prediction.max_batch)

    def serving(self, model_id: str, version: int = 0) -> LoadedVersion:
        """The loaded version that answers a call: the current one (0), or a pinned older one."""
        slot = self._slot(model_id)
        current = slot.current
        if not version:
            if current is None:
                if slot.broken:
                    raise FailedPreconditionError(slot.broken)
                raise FailedPreconditionError(
                    f"model {model_id!r} has not learned any class yet; teach it with AddClass"
                )
            return current
        if current is not None and current.version == version:
            return current
        with slot.lock:
            loaded = slot.pinned.get(version)
            if loaded is not None:
                slot.pinned.move_to_end(version)
                return loaded
        loaded = self._load(self.registry.get(model_id, version))
        with slot.lock:
            slot.pinned[version] = loaded
            while len(slot.pinned) > self.settings.prediction.version_cache:
                slot.pinned.popitem(last=False)
        return loaded

    def _learner_config(self, model_id: str) -> dict[str, Any]:
        fields = self.settings.model_settings(model_id).learner_fields()
        try:
            config = LearnerConfig.model_validate(fields)
        except Exception as exc:
            raise InvalidInputError(f"config for model {model_id!r} is invalid: {exc}") from None
        IncrementalLearner(config)  # the strategy exists and accepts its parameters
        return config.model_dump(mode="json")

    def backend_settings(self, model_id: str) -> BackendSettings:
        return self.settings.model_settings(model_id).backend

    def backend_for(self, model_id: str) -> Any:
        return self.backends.get(self.backend_settings(model_id))

    # ----- prediction ------------------------------------------------------------------------------
    def _top_k(self, top_k: int) -> int:
        return top_k or self.settings.prediction.top_k

    def predict_landmarks(
        self, model_id: str, landmarks: np.ndarray, version: int = 0, top_k: int = 0
    ) -> PredictResult:
        self._require("ready", "stopping")
        self._check_rows(len(landmarks) if np.ndim(landmarks) == 3 else 1)
        loaded = self.serving(model_id, version)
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
        self._require("ready", "stopping")
        if not images:
            raise InvalidInputError("no images to predict")
        self._check_images(len(images))
        loaded = self.serving(model_id, version)
        backend = video[0] if video else self.backend_for(model_id)
        found: list[tuple[int, Any]] = []
        empty: list[int] = []
        for i, image in enumerate(images):
            rgb = self._decode(image, i)
            hands = backend.detect_video(rgb, video[1], video[2]) if video else backend.detect(rgb)
            if not hands:
                empty.append(i)
            found.extend((i, h) for h in hands)
        result = PredictResult(model_id, loaded.version, [], empty, _backend_name(backend))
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
        self._require("ready")
        self._slot(model_id)
        return PredictStream(self, model_id, version, smoothing_window, top_k, skip_bad_frames)

    def _decode(self, image: ImageData, index: int) -> np.ndarray:
        from hagil_service.landmarks import decode_image

        lim = self.settings.limits
        try:
            return decode_image(image.data, max_bytes=lim.max_image_bytes, max_pixels=lim.max_image_pixels)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{image.describe(index)}: {exc}") from None

    def _check_rows(self, rows: int) -> None:
        limit = self.settings.limits.max_landmarks_per_request
        if rows > limit:
            raise ResourceExhaustedError(f"{rows} landmark rows in one request; the limit is {limit}")

    def _check_images(self, count: int) -> None:
        limit = self.settings.limits.max_images_per_request
        if count > limit:
            raise ResourceExhaustedError(f"{count} images in one request; the limit is {limit}")

    def _extract(
        self,
        backend: Any,
        sample: SampleSet,
        dims: int,
        progress: Callable[[int], None] | None = None,
    ) -> tuple[np.ndarray | None, int]:
        """One landmark array for a class (its rows, then one hand per image), and images with no hand."""
        from hagil_service.landmarks.extract import pick_hand

        parts = []
        if sample.landmarks is not None:
            parts.append(validate_landmarks(sample.landmarks, dims))
        no_hand = 0
        for i, image in enumerate(sample.images):
            try:
                hand = pick_hand(backend.detect(self._decode(image, i)))
            except InvalidInputError as exc:
                raise InvalidInputError(f"class {sample.name!r}, {exc}") from None
            if hand is None:
                no_hand += 1
            else:
                parts.append(hand.landmarks[None])
            if progress is not None:
                progress(1)
        if not parts:
            return None, no_hand
        low = min(p.shape[2] for p in parts)
        return np.concatenate([p[:, :, :low] for p in parts]), no_hand

    # ----- evaluation ------------------------------------------------------------------------------
    def evaluate(self, model_id: str, samples: Sequence[SampleSet], version: int = 0) -> EvaluationResult:
        self._require("ready", "stopping")
        if not samples or not any(s.count for s in samples):
            raise InvalidInputError("no labelled samples to evaluate")
        self._check_images(sum(len(s.images) for s in samples))
        self._check_rows(sum(0 if s.landmarks is None else len(s.landmarks) for s in samples))
        loaded = self.serving(model_id, version)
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
            arr, missing = self._extract(backend, s, loaded.dims)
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

    # ----- catalogue -------------------------------------------------------------------------------
    def list_models(self) -> list[ModelSummary]:
        self._require("ready", "stopping")
        records = {m.model_id: m for m in self.registry.list_models()}
        with self._slots_lock:
            slots = dict(self._slots)
        out = []
        for model_id in sorted(set(records) | set(slots) | set(self.settings.models)):
            rec = records.get(model_id)
            slot = slots.get(model_id)
            current = slot.current if slot else None
            out.append(
                ModelSummary(
                    model_id=model_id,
                    current_version=rec.current_version if rec else 0,
                    num_versions=rec.num_versions if rec else 0,
                    class_names=list(current.class_names) if current else [],
                    strategy=current.record.strategy
                    if current
                    else self.settings.model_settings(model_id).strategy,
                    backend=self.backend_settings(model_id).name,
                    updated_at=rec.updated_at if rec else 0.0,
                    pending_jobs=len(slot.queue) if slot else 0,
                )
            )
        return out

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        self._require("ready", "stopping")
        slot = self._slot(model_id)
        if slot.current is None and self.registry.catalogue.get_model(model_id) is None:
            return []
        return self.registry.list_versions(model_id)

    def current_version(self, model_id: str) -> int:
        slot = self._slot(model_id)
        return slot.current.version if slot.current else 0

    def get_version(self, model_id: str, version: int = 0) -> VersionRecord:
        self._require("ready", "stopping")
        slot = self._slot(model_id)
        if not version and slot.current is not None:
            return slot.current.record
        return self.registry.get(model_id, version)

    def list_classes(self, model_id: str, version: int = 0) -> tuple[int, list[ClassSummary]]:
        self._require("ready", "stopping")
        loaded = self.serving(model_id, version)
        memory = loaded.learner.memory
        task_of = {c: t for t, classes in enumerate(loaded.learner.tasks) for c in classes}
        return loaded.version, [
            ClassSummary(name, task_of.get(name, 0), len(memory.features.get(i, ())))
            for i, name in enumerate(loaded.class_names)
        ]

    def rollback(self, model_id: str, version: int, note: str = "") -> VersionRecord:
        """Make ``version`` current again (as a new version); loaded before anything is committed."""
        self._require("ready")
        check_note(self.settings.limits, note)
        slot = self._slot(model_id)
        with slot.lock:
            target = self.registry.get(model_id, version)
            learner = IncrementalLearner.from_bytes(self.registry.read_artifact(target, LEARNER))
            record = self.registry.set_current(model_id, version, note)
            slot.current = LoadedVersion(record, learner, self.settings.prediction.max_batch)
            slot.broken = ""
        log.info("model %s: rolled back to version %d as version %d", model_id, version, record.version)
        self._notify(model_id, record)
        return record

    def _notify(self, model_id: str, record: VersionRecord) -> None:
        for fn in self._listeners:
            try:
                fn(model_id, record)
            except Exception:
                log.exception("version listener failed")

    # ----- training --------------------------------------------------------------------------------
    def submit_add_class(self, spec: AddClassSpec) -> Job:
        """Validate, queue, and return the job; its events stream QUEUED ... COMMITTED."""
        self._require("ready")
        if not self._accepting_jobs:
            raise UnavailableError("server is draining: send the job to another replica")
        self._validate_spec(spec)
        slot = self._slot(spec.model_id, create=True)
        with slot.lock:
            self._require("ready")
            known = set(slot.current.class_names) if slot.current else set()
            if spec.base_model_id:
                if slot.current is not None or slot.queue:
                    raise InvalidInputError(
                        f"base_model_id only applies to a new model; {spec.model_id!r} already exists"
                    )
                base = self.serving(spec.base_model_id, spec.base_version)
                known = set(base.class_names)
            pending = {c.name for j in slot.queue for c in j.spec.classes}
            for c in spec.classes:
                if c.name in known:
                    raise AlreadyExistsError(f"model {spec.model_id!r} already has class {c.name!r}")
                if c.name in pending:
                    raise AlreadyExistsError(f"class {c.name!r} is already being taught to {spec.model_id!r}")
            total = len(known | pending) + len(spec.classes)
            if total > self.settings.limits.max_classes_per_model:
                raise ResourceExhaustedError(
                    f"model {spec.model_id!r} would have {total} classes; the limit is "
                    f"{self.settings.limits.max_classes_per_model}"
                )
            if len(slot.queue) >= self.settings.limits.max_queue_per_model:
                raise ResourceExhaustedError(
                    f"{len(slot.queue)} AddClass jobs are already queued for {spec.model_id!r} "
                    f"(limit {self.settings.limits.max_queue_per_model}); try again later"
                )
            job = Job(spec)
            admit_job(self, slot, job)  # server-wide limits (models, jobs), then queued
            job.emit("queued", queue_position=len(slot.queue) - 1)
            if slot.worker is None:
                slot.worker = threading.Thread(
                    target=self._drain, args=(slot,), name=f"hagil-jobs-{spec.model_id}", daemon=True
                )
                slot.worker.start()
        log.info(
            "model %s: job %s queued (%s)", spec.model_id, job.id, ", ".join(c.name for c in spec.classes)
        )
        return job

    def _validate_spec(self, spec: AddClassSpec) -> None:
        validate_model_id(spec.model_id)
        lim = self.settings.limits
        if not spec.classes:
            raise InvalidInputError("AddClass needs at least one class")
        if len(spec.classes) > lim.max_classes_per_request:
            raise ResourceExhaustedError(
                f"{len(spec.classes)} classes in one request; the limit is {lim.max_classes_per_request}"
            )
        seen: set[str] = set()
        for c in spec.classes:
            if not c.name or not c.name.strip() or c.name != c.name.strip() or len(c.name) > MAX_CLASS_NAME:
                raise InvalidInputError(
                    f"class names must be 1-{MAX_CLASS_NAME} characters without surrounding spaces, "
                    f"got {c.name!r}"
                )
            if c.name in seen:
                raise InvalidInputError(f"class {c.name!r} appears twice in the request")
            seen.add(c.name)
            if not c.count:
                raise InvalidInputError(f"class {c.name!r} has no images and no landmarks")
            if c.landmarks is not None:
                try:
                    validate_landmarks(c.landmarks)
                except InvalidInputError as exc:
                    raise InvalidInputError(f"class {c.name!r}: {exc}") from None
        self._check_images(sum(len(c.images) for c in spec.classes))
        self._check_rows(sum(0 if c.landmarks is None else len(c.landmarks) for c in spec.classes))
        if spec.holdout_fraction is not None and not 0.0 <= spec.holdout_fraction < 1.0:
            raise InvalidInputError(f"holdout_fraction must be in [0, 1), got {spec.holdout_fraction}")
        if spec.base_model_id:
            validate_model_id(spec.base_model_id)

    def _drain(self, slot: _ModelSlot) -> None:
        """The model's job thread: run its queue in order, then exit (restarted by the next submit)."""
        while True:
            with slot.lock:
                if not slot.queue:
                    slot.worker = None
                    return
                job = slot.queue[0]
            if job.try_start():
                self.observer.job_started(slot.model_id)
                t0 = time.perf_counter()
                try:
                    record = self._run_job(slot, job)
                except BaseException as exc:
                    self.observer.job_finished(slot.model_id, "failed", time.perf_counter() - t0)
                    if not isinstance(exc, HagilError):
                        log.exception("model %s: job %s failed", slot.model_id, job.id)
                    else:
                        log.info("model %s: job %s failed: %s", slot.model_id, job.id, exc)
                    job.fail(exc)
                else:
                    self.observer.job_finished(slot.model_id, "succeeded", time.perf_counter() - t0)
                    job.finish(record)
            with slot.lock:
                slot.queue.popleft()
                for position, waiting in enumerate(slot.queue):
                    waiting.emit("queued", queue_position=position)

    def _run_job(self, slot: _ModelSlot, job: Job) -> VersionRecord:
        t0 = time.perf_counter()
        spec = job.spec
        current = slot.current
        base_holdout: HoldoutSet = {}
        parent_model = ""
        if current is not None:
            base_record: VersionRecord | None = current.record
            expect, base_classes = current.version, current.class_names
        elif spec.base_model_id:
            base_record = self.serving(spec.base_model_id, spec.base_version).record
            expect, base_classes = 0, base_record.class_names
            parent_model = spec.base_model_id
        else:
            base_record, expect, base_classes = None, 0, []
        for c in spec.classes:  # a job queued before this one may have taught it meanwhile
            if c.name in base_classes:
                raise AlreadyExistsError(f"model {spec.model_id!r} already has class {c.name!r}")
        if base_record is not None:
            base_bytes: bytes | None = self.registry.read_artifact(base_record, LEARNER)
            if HOLDOUT in base_record.artifacts:
                base_holdout = holdout_from_bytes(self.registry.read_artifact(base_record, HOLDOUT))
            learner_config = {}
            dims = base_record.feature_dims
        else:
            base_bytes = None
            learner_config = self._learner_config(spec.model_id)
            dims = int(learner_config["feature_dims"])

        # 1. landmarks from images
        images_total = sum(len(c.images) for c in spec.classes)
        backend = self.backend_for(spec.model_id) if images_total else None
        done = [0]

        def extracted(n: int) -> None:
            done[0] += n
            if done[0] == images_total or done[0] % max(1, images_total // 20) == 0:
                job.emit("extracting", images_done=done[0], images_total=images_total)

        if images_total:
            job.emit("extracting", images_done=0, images_total=images_total)
        samples: dict[str, np.ndarray] = {}
        no_hand: dict[str, int] = {}
        for c in spec.classes:
            arr, missing = self._extract(backend, c, dims, extracted)
            if missing:
                no_hand[c.name] = missing
            if arr is None:
                raise InvalidInputError(
                    f"class {c.name!r}: no hand found in any of its {len(c.images)} images"
                )
            samples[c.name] = arr

        # 2. held-out split, then training (in a worker process by default)
        fraction = (
            self.settings.training.holdout_fraction
            if spec.holdout_fraction is None
            else spec.holdout_fraction
        )
        seed = (base_record.version if base_record else 0) * 7919 + len(base_classes)
        train, held = split_holdout(samples, fraction, np.random.default_rng(seed))
        note = ""
        if no_hand:
            note = "no hand found in " + ", ".join(f"{n} image(s) of {k!r}" for k, n in no_hand.items())
        if not self.executor.available():
            note = "; ".join(filter(None, [note, "waiting for a free training worker"]))
        job.emit("training", epoch=0, epochs=0, message=note)
        result = self.executor.train(
            TrainRequest(base_bytes, learner_config, train),
            progress=lambda e, n, loss: job.emit("training", epoch=e, epochs=n, loss=loss),
        )

        # 3. accuracy on the held-out samples of every class the new version knows
        job.emit("evaluating")
        learner = IncrementalLearner.from_bytes(result.learner)
        holdout = {k: v for k, v in base_holdout.items() if k in learner.class_names}
        holdout.update(held)
        figures = self._holdout_figures(learner, holdout, list(samples))

        # 4. commit and swap
        report = result.report
        meta = VersionMeta(
            kind="train",
            parent_model_id=parent_model,
            parent_version=base_record.version if base_record else 0,
            class_names=list(learner.class_names),
            new_classes=list(samples),
            tasks=[list(t) for t in learner.tasks],
            strategy=learner.config.strategy,
            strategy_params=learner.strategy.params.model_dump(mode="json"),
            features=learner.feature_spec.name,
            feature_dims=learner.feature_spec.dims,
            feature_normalization=learner.feature_spec.normalization,
            backend=self.backend_settings(spec.model_id).name if images_total else "",
            backend_version=str(getattr(backend, "version", "")) if images_total else "",
            train_seconds=float(report["train_seconds"]),
            total_seconds=time.perf_counter() - t0,
            epochs=int(report["epochs"]),
            train_samples=int(report["samples"]),
            accuracy=figures,
            note=spec.note,
            extra={
                "job_id": job.id,
                "samples_per_class": {k: int(len(v)) for k, v in samples.items()},
                "holdout_per_class": {k: int(len(v)) for k, v in held.items()},
                "images_without_hand": no_hand,
            },
        )
        artifacts = {LEARNER: result.learner, HOLDOUT: holdout_to_bytes(holdout)}
        with slot.lock:
            record = self.registry.commit(spec.model_id, meta, artifacts, expect_current=expect)
            slot.current = LoadedVersion(record, learner, self.settings.prediction.max_batch)
            slot.broken = ""
        log.info(
            "model %s: version %d committed (+%s) in %.1f s, held-out accuracy %s",
            spec.model_id,
            record.version,
            ", ".join(samples),
            record.total_seconds,
            "n/a" if figures.overall is None else f"{figures.overall:.1%}",
        )
        self._notify(spec.model_id, record)
        if self.settings.storage.gc_after_commit:
            self.registry.gc(self.settings.storage.retention)
        return record

    @staticmethod
    def _holdout_figures(learner: IncrementalLearner, holdout: HoldoutSet, new_classes: list[str]) -> Any:
        names = learner.class_names
        index = {n: i for i, n in enumerate(names)}
        dims = learner.feature_spec.dims
        parts = [(index[k], v) for k, v in holdout.items() if k in index and len(v) and v.shape[2] >= dims]
        if not parts:
            return holdout_figures(np.zeros(0, np.int64), np.zeros(0, np.int64), names, new_classes)
        x = np.concatenate([v[:, :, :dims] for _, v in parts])
        true = np.concatenate([np.full(len(v), i, np.int64) for i, v in parts])
        pred = learner.scores(x).argmax(axis=1)
        return holdout_figures(true, pred, names, new_classes)


def _backend_name(backend: Any) -> str:
    name = getattr(backend, "name", type(backend).__name__)
    version = getattr(backend, "version", "")
    return f"{name} {version}".strip()
