"""ModelManager: the one object the servicer talks to, wiring the parts that do the work.

The transport is a thin layer over this class (cf. Triton's model repository manager). Each part
has one job and its own module:

- ``cache.VersionCache``: which version of each model answers calls (load, pin, swap, rollback);
- ``predictor.Predictor``: Predict, StreamPredict frames and Evaluate from a loaded version;
- ``teaching.TeachingFront``: validates AddClass requests and admits them as jobs;
- ``runner.JobRunner``: per-model job queues, the training executor, the commit;
- ``add_class.AddClassWork``: what an AddClass job does (one job kind of the runner).

This facade owns the life cycle (``state``), the catalogue calls (list models, versions, classes)
and the observer, and otherwise delegates.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from hagil_service.api.evaluation import EvaluationResult
from hagil_service.api.types import (
    AddClassSpec,
    ClassSummary,
    ImageData,
    ModelSummary,
    PredictResult,
    SampleSet,
)
from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.config import BackendSettings, HagilSettings
from hagil_service.config.registry import open_registry
from hagil_service.lifecycle.erasure import ModelDeleter
from hagil_service.lifecycle.jobs import LifecycleFront, LifecycleWork
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.registry import ModelRegistry, VersionRecord, validate_model_id
from hagil_service.registry.deletion import ModelDeletion
from hagil_service.registry.jobs import JobRecord
from hagil_service.serving.cache import DEFAULT_MODEL, VersionCache
from hagil_service.serving.input.backends import BackendPool
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline
from hagil_service.serving.limits.limits import check_note
from hagil_service.serving.models import LoadedVersion
from hagil_service.serving.predictor import Predictor
from hagil_service.serving.replication import RegistryFollower
from hagil_service.serving.state import LOADING, READY, STOPPED, STOPPING, ServiceState
from hagil_service.serving.streams import PredictStream
from hagil_service.training.add_class import AddClassWork, learner_config
from hagil_service.training.jobs import Job
from hagil_service.training.journal import JobJournal
from hagil_service.training.runner import JobRunner
from hagil_service.training.teaching import TeachingFront
from hagil_service.training.workers import TrainingExecutor, make_executor

__all__ = ["DEFAULT_MODEL", "ModelManager"]

log = logging.getLogger("hagil.service")
MAX_JOB_ID_CHARS = 64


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
        self.state = ServiceState()
        self.cache = VersionCache(settings, self.registry)
        # other replicas' commits, and one trainer per model across replicas (replication.py)
        self.follower = RegistryFollower(self.cache, self.registry, settings.registry.recheck_seconds)
        self.cache.catch_up = self.follower.catch_up  # a model committed next door a moment ago
        self.predictor = Predictor(settings, self.cache, self.backends, self.state)
        # the job table; each job's turn holds the cluster lock and catches up with other replicas
        self.journal = JobJournal(self.registry.catalogue, settings.registry, lock=self.follower.cluster_lock)
        self.runner = JobRunner(settings, self.registry, self.cache, self.executor, journal=self.journal)
        # both fronts (training.teaching.JobFront) and the work of their jobs share these
        front = (settings, self.cache, self.runner, self.state)
        work = (settings, self.cache, self.predictor, self.runner)
        self.teaching = TeachingFront(*front, AddClassWork(*work))
        self.lifecycle = LifecycleFront(*front, LifecycleWork(*work))
        self.deleter = ModelDeleter(
            settings, self.registry, self.cache, self.runner, self.state, self.follower
        )
        self._observer: ServiceObserver = ServiceObserver()

    # ----- observers -------------------------------------------------------------------------------
    @property
    def observer(self) -> ServiceObserver:
        """Metrics / Rerun hooks (observability.hooks); a no-op by default."""
        return self._observer

    @observer.setter
    def observer(self, observer: ServiceObserver) -> None:
        self._observer = self.predictor.observer = self.runner.observer = self.cache.observer = observer

    def add_listener(self, fn: Callable[[str, VersionRecord], None]) -> None:
        """Call ``fn(model_id, record)`` whenever a model's current version changes (metrics, logs)."""
        self.cache.add_listener(fn)

    # ----- life cycle ------------------------------------------------------------------------------
    @property
    def ready(self) -> bool:
        return self.state.ready

    def start(self) -> None:
        """Check the config, start training workers, load every model's current version."""
        import torch
        from threadpoolctl import threadpool_limits

        threads = self.settings.prediction.torch_threads
        torch.set_num_threads(threads)
        # NumPy's BLAS scores batches (models.LoadedVersion): left at one thread per core, its
        # threads spin against the RPC threads, and a batch of 64 hands took 60 ms instead of 2.
        self._blas_limit = threadpool_limits(limits=threads, user_api="blas")
        self.state.value = LOADING
        for model_id in {DEFAULT_MODEL, *self.settings.models}:
            learner_config(self.settings, model_id)  # a bad strategy fails here, not at the first AddClass
        self.registry.finish_model_deletions()  # files of a DeleteModel a crash interrupted
        self.runner.start()
        self.follower.start()  # before loading: a commit made while loading is reported, not missed
        self.cache.load_all()
        self.state.value = READY
        log.info("serving %d model(s)", sum(1 for s in self.cache.slots().values() if s.current is not None))

    def shutdown(self, grace: float = 0.0) -> None:
        """Stop taking jobs, drop queued ones, give running ones ``grace`` seconds, then stop them."""
        if self.state.value in (STOPPING, STOPPED):
            return
        self.state.value = STOPPING
        self.follower.close()
        self.runner.shutdown(time.monotonic() + grace)
        self.backends.close()
        self.predictor.decoder.close()
        self.registry.close()
        self.state.value = STOPPED

    def stop_accepting_jobs(self) -> None:
        """Start of a drain: new AddClass get UNAVAILABLE (the client sends it to another replica);
        Predict and the jobs already accepted go on."""
        self.state.draining = True

    # ----- prediction (predictor) ------------------------------------------------------------------
    def serving(self, model_id: str, version: int = 0) -> LoadedVersion:
        """The loaded version that answers a call: the current one (0), or a pinned older one."""
        return self.cache.serving(model_id, version)

    def backend_settings(self, model_id: str) -> BackendSettings:
        return self.predictor.backend_settings(model_id)

    def backend_for(self, model_id: str) -> Any:
        return self.predictor.backend_for(model_id)

    def predict_landmarks(
        self,
        model_id: str,
        landmarks: np.ndarray,
        version: int = 0,
        top_k: int = 0,
        unknown_threshold: float | None = None,
    ) -> PredictResult:
        return self.predictor.predict_landmarks(model_id, landmarks, version, top_k, unknown_threshold)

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
        return self.predictor.predict_images(
            model_id, images, version, top_k, video, unknown_threshold, strict, deadline
        )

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
        return self.predictor.open_stream(
            model_id, version, smoothing_window, top_k, skip_bad_frames, unknown_threshold, hold_frames
        )

    def evaluate(
        self,
        model_id: str,
        samples: Sequence[SampleSet],
        version: int = 0,
        deadline: CallDeadline = NO_DEADLINE,
    ) -> EvaluationResult:
        return self.predictor.evaluate(model_id, samples, version, deadline)

    # ----- teaching and versions -------------------------------------------------------------------
    def submit_add_class(self, spec: AddClassSpec, deadline: CallDeadline = NO_DEADLINE) -> Job:
        """Validate, queue, and return the job; its events stream QUEUED ... COMMITTED.

        ``deadline``: the caller's, checked before the job extracts landmarks and trains."""
        return self.teaching.submit_add_class(spec, deadline)

    def submit_lifecycle(self, spec: AddClassSpec, deadline: CallDeadline = NO_DEADLINE) -> Job:
        """Queue an update / remove / rename / merge / erase (``spec.operation``) on its model."""
        return self.lifecycle.submit(spec, deadline)

    def delete_model(self, model_id: str, confirm: str) -> ModelDeletion:
        """Delete the model with every version, file and job row (service/deletion.py); ``confirm``
        must repeat ``model_id``."""
        return self.deleter.delete(model_id, confirm)

    def rollback(self, model_id: str, version: int, note: str = "") -> VersionRecord:
        """Make ``version`` current again (as a new version); loaded before anything is committed."""
        self.state.require(READY)
        check_note(self.settings.limits, note)
        return self.cache.rollback(model_id, version, note)

    # ----- catalogue -------------------------------------------------------------------------------
    def list_models(self) -> list[ModelSummary]:
        self.state.require(READY, STOPPING)
        records = {m.model_id: m for m in self.registry.list_models()}
        slots = self.cache.slots()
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
                    else self.settings.model_settings(model_id).resolved().strategy,
                    backend=self.backend_settings(model_id).name,
                    updated_at=rec.updated_at if rec else 0.0,
                    pending_jobs=self.runner.pending(model_id),
                )
            )
        return out

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        self.state.require(READY, STOPPING)
        current = self.cache.current(model_id)
        if current is None and self.registry.catalogue.get_model(model_id) is None:
            return []
        return self.registry.list_versions(model_id)

    def current_version(self, model_id: str) -> int:
        current = self.cache.current(model_id)
        return current.version if current else 0

    def get_version(self, model_id: str, version: int = 0) -> VersionRecord:
        self.state.require(READY, STOPPING)
        current = self.cache.current(model_id)
        if not version and current is not None:
            return current.record
        return self.registry.get(model_id, version)

    def get_job(self, model_id: str, job_id: str) -> JobRecord:
        """A job of ``model_id`` from the registry's job table, whichever replica ran it."""
        self.state.require(READY, STOPPING)
        validate_model_id(model_id)
        if not job_id or len(job_id) > MAX_JOB_ID_CHARS:  # ids are 12 hex digits (service/jobs.py)
            raise InvalidInputError(
                "GetJob needs the job_id an AddClass progress message gave (`hagil client jobs` lists them); "
                f"got {job_id[:40]!r}{'...' if len(job_id) > 40 else ''}"
            )
        job = self.registry.catalogue.get_job(job_id)
        if job is None or job.model_id != model_id:
            raise NotFoundError(f"model {model_id!r} has no job {job_id!r}")
        return job

    def list_jobs(self, model_id: str, limit: int = 0) -> list[JobRecord]:
        """The model's newest ``limit`` jobs (0: 50; at most 1000), newest first."""
        self.state.require(READY, STOPPING)
        validate_model_id(model_id)
        return self.registry.catalogue.list_jobs(model_id, min(limit or 50, 1000))

    def list_classes(self, model_id: str, version: int = 0) -> tuple[int, list[ClassSummary]]:
        self.state.require(READY, STOPPING)
        loaded = self.cache.serving(model_id, version)
        learner = loaded.learner
        task_of = {c: t for t, classes in enumerate(learner.tasks) for c in classes}

        def kept(i: int) -> int:  # a one-class detector keeps all its samples in place of exemplars
            solo = learner.solo
            return len(solo) if solo is not None else len(learner.memory.features.get(i, ()))

        return loaded.version, [
            ClassSummary(name, task_of.get(name, 0), kept(i)) for i, name in enumerate(loaded.class_names)
        ]
