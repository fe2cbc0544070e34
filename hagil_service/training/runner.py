"""The job runner: one FIFO of jobs per model, the training executor, and the commit.

Each model's queue is drained by one thread, so a model's changes apply in order; different
models' threads run side by side, bounded by the training executor's workers. What a job does is
not wired in here: ``admit`` takes the job and its ``JobWork`` (a callable that returns the
committed record), so AddClass (``add_class.AddClassWork``) is one kind of job among those to come
(update, remove, rename, merge, erase). Work commits through ``commit``, which names the version
it started from: if the model moved meanwhile (a Rollback), the commit fails (ABORTED) instead of
silently discarding the rollback.

The per-server limits (models held, jobs queued or running) are counted and the job appended
under one lock, so two requests creating two new models at once cannot both take the last place.
That lock comes after the model lock and before the slot table's (service/locks.py); the job's row
is written to the registry after it is released, under the model lock alone.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping

from hagil_service.common.errors import HagilError, ResourceExhaustedError
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.registry import ModelRegistry, VersionMeta, VersionRecord
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.locks import RUNNER, RankedLock
from hagil_service.training.jobs import Job
from hagil_service.training.journal import JobJournal, reason_of, redact
from hagil_service.training.workers import TrainingExecutor, TrainRequest, TrainResult

log = logging.getLogger("hagil.service")

JobWork = Callable[[Job], VersionRecord | None]
"""What a job does, run on its model's queue thread; returns the version it committed (None: a
dry run that committed nothing)."""


class ModelQueue:
    """A model's jobs (the running one first) and the thread draining them."""

    def __init__(self, model_id: str, lock: RankedLock) -> None:
        self.model_id = model_id
        self.lock = lock  # the model lock (``ModelSlot.lock``)
        self.entries: deque[tuple[Job, JobWork]] = deque()
        self.worker: threading.Thread | None = None

    @property
    def jobs(self) -> list[Job]:
        return [job for job, _ in self.entries]


class JobRunner:
    def __init__(
        self,
        settings: HagilSettings,
        registry: ModelRegistry,
        cache: VersionCache,
        executor: TrainingExecutor,
        journal: JobJournal | None = None,
    ) -> None:
        self.settings = settings
        self.registry = registry
        self.cache = cache
        self.executor = executor
        # the job table: rows, the cluster-wide turn (one trainer per model, in order), heartbeats
        self.journal = journal or JobJournal(registry.catalogue, settings.registry)
        self.observer: ServiceObserver = ServiceObserver()  # set by the manager's ``observer``
        self._queues: dict[str, ModelQueue] = {}
        self._lock = RankedLock(RUNNER, "job runner")

    def start(self) -> None:
        self.executor.start()
        self.journal.start()

    # ----- queues ----------------------------------------------------------------------------------
    def queued(self, model_id: str) -> list[Job]:
        """The model's jobs, running one first."""
        with self._lock:
            q = self._queues.get(model_id)
        return q.jobs if q is not None else []

    def pending(self, model_id: str) -> int:
        with self._lock:
            q = self._queues.get(model_id)
        return len(q.entries) if q is not None else 0

    def admit(self, job: Job, work: JobWork) -> None:
        """Queue ``job`` unless the server-wide limits forbid it (RESOURCE_EXHAUSTED); emits its
        first QUEUED event and starts the model's queue thread if it is idle."""
        lim = self.settings.limits
        model_id = job.model_id
        lock = self.cache.slot(model_id, create=True).lock
        with lock:
            with self._lock:
                q = self._queues.get(model_id)
                if q is None or (q.lock is not lock and not q.entries and q.worker is None):
                    q = self._queues[model_id] = ModelQueue(model_id, lock)  # a new slot: its lock
                held = {m for m, s in self.cache.slots().items() if s.current is not None or s.broken}
                held |= {m for m, other in self._queues.items() if other.entries}
                if model_id not in held and len(held) >= lim.max_models:
                    raise ResourceExhaustedError(
                        f"the server already holds {len(held)} models (limit {lim.max_models}); "
                        f"cannot create model {model_id!r}"
                    )
                jobs = sum(len(other.entries) for other in self._queues.values())
                if jobs >= lim.max_jobs_per_server:
                    raise ResourceExhaustedError(
                        f"{jobs} AddClass jobs are queued or running on this server (limit "
                        f"{lim.max_jobs_per_server}); try again later"
                    )
                q.entries.append((job, work))  # its place, held while the row is written
            try:
                self.journal.queued(job)  # in the registry's job table, in the model's admission order
            except BaseException:
                with self._lock:
                    q.entries.remove((job, work))
                raise
            job.emit("queued", queue_position=len(q.entries) - 1)
            if q.worker is None:
                q.worker = threading.Thread(
                    target=self._drain, args=(q,), name=f"hagil-jobs-{model_id}", daemon=True
                )
                q.worker.start()

    def _drain(self, q: ModelQueue) -> None:
        """The model's job thread: run its queue in order, then exit (restarted by the next admit)."""
        while True:
            with q.lock:
                if not q.entries:
                    q.worker = None
                    # a new model whose jobs all failed: no empty model stays listed or counted
                    slot = self.cache.slots().get(q.model_id)
                    if slot is not None and slot.lock is q.lock:
                        self.cache.forget_if_empty(slot, lambda: False)
                    return
                job, work = q.entries[0]
            if job.try_start():
                self.observer.job_started(q.model_id)
                t0 = time.perf_counter()
                try:
                    with self.journal.turn(job):  # writes a failure to the job table before unlocking
                        record = work(job)
                        self.journal.done(job, record)
                except BaseException as exc:
                    self.observer.job_finished(q.model_id, "failed", time.perf_counter() - t0)
                    if not isinstance(exc, HagilError):
                        log.exception("model %s: job %s failed", q.model_id, job.id)
                    else:
                        log.info("model %s: job %s failed: %s", q.model_id, job.id, redact(job, str(exc)))
                    job.fail(exc)
                else:
                    self.observer.job_finished(q.model_id, "succeeded", time.perf_counter() - t0)
                    if record is None:
                        job.finish_uncommitted()
                    else:
                        job.finish(record)
            else:
                self.journal.end(job, "cancelled", reason_of(job.error) if job.error else "cancelled")
            with q.lock:
                q.entries.popleft()
                for position, (waiting, _) in enumerate(q.entries):
                    waiting.emit("queued", queue_position=position)

    def forget_queue(self, model_id: str) -> None:
        """Drop the model's idle queue (the model was deleted)."""
        with self._lock:
            q = self._queues.get(model_id)
            if q is not None and not q.entries and q.worker is None:
                del self._queues[model_id]

    # ----- what work uses --------------------------------------------------------------------------
    def training_worker_free(self) -> bool:
        return self.executor.available()

    def train(self, request: TrainRequest, progress: Callable[[int, int, float], None]) -> TrainResult:
        """Train in the executor (a worker process by default), reporting (epoch, epochs, loss)."""
        return self.executor.train(request, progress=progress)

    def commit(
        self,
        model_id: str,
        meta: VersionMeta,
        artifacts: Mapping[str, bytes],
        expect_current: int,
        learner: IncrementalLearner,
    ) -> VersionRecord:
        """Commit a new version (ABORTED if the model is no longer at ``expect_current``), swap it in,
        tell the listeners, and collect garbage if configured."""
        slot = self.cache.slot(model_id, create=True)
        job_id = meta.extra.get("job_id")  # its row is marked committed in the commit's transaction
        with slot.lock:
            record = self.registry.commit(
                model_id, meta, artifacts, expect_current=expect_current, job_id=job_id or None
            )
            self.cache.swap_in(record, learner)
        self.cache.notify(model_id, record)
        if self.settings.storage.gc_after_commit:
            self.registry.gc(self.settings.storage.retention)
        return record

    # ----- shutdown --------------------------------------------------------------------------------
    def shutdown(self, deadline: float) -> None:
        """Drop queued jobs (UNAVAILABLE), let running ones finish until ``deadline``, then stop."""
        with self._lock:
            queues = list(self._queues.values())
        for q in queues:
            with q.lock:
                for job in q.jobs:
                    job.cancel("server shutting down: the job had not started; send it again")
        for q in queues:
            worker = q.worker
            if worker is not None:
                worker.join(max(0.0, deadline - time.monotonic()))
        self.executor.close(max(0.0, deadline - time.monotonic()))
        for q in queues:
            worker = q.worker
            if worker is not None:
                worker.join(10)
        self.journal.close()
