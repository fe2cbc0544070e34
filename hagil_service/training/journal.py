"""This replica's side of the registry's job table (registry/jobs.py).

``JobJournal`` records each job the replica admits, gives it its turn (the model's training lock,
and no older open job of the model anywhere in the cluster), writes how it ended, and runs one
thread that heartbeats the replica's open jobs and marks failed those of replicas that died.

Order: the model's lock alone (a PostgreSQL advisory lock) queues waiters in the order they reach
the lock, which is not the order the jobs were sent in: a job's thread reaches it a few ms after
admission, and a replica's later jobs wait in its own queue. The job table's ``seq`` is the
cluster-wide submission order, so a job that holds the lock while an older job of the model is
still queued elsewhere lets go and retries (with a short backoff); the older one, which is at the
head of its own replica's queue, takes the lock meanwhile. Jobs of one model therefore start in
``seq`` order across the cluster, and one at a time.

No job stays open by accident: a failure anywhere in ``turn`` (a transient EMFILE before the job
even started) writes the job's end; an end the registry could not take is written again at the
next heartbeat; a shutdown writes the end of every job it leaves; and a restarted replica fails at
once the open rows of the replica it replaces (its own name, or a dead process on this host),
instead of showing them RUNNING until the stale limit.
"""

from __future__ import annotations

import contextlib
import errno
import logging
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager

from hagil_service.config import RegistrySettings
from hagil_service.registry import VersionRecord
from hagil_service.registry.faults import fault_point
from hagil_service.registry.jobs import JobRecord, JobState, died_while_running, job_lost
from hagil_service.registry.storage import Catalogue
from hagil_service.registry.watch import LockTimeoutError
from hagil_service.serving.errors import UnavailableError, status_name
from hagil_service.training.jobs import Job

log = logging.getLogger("hagil.service.jobs")
ModelLock = Callable[[str, "float | None"], AbstractContextManager["int | None"]]
_BACKOFF = (0.02, 0.5)  # first and longest wait before asking for the turn again


def default_replica_name() -> str:
    return f"{socket.gethostname()}/{os.getpid()}"


def reason_of(exc: BaseException) -> str:
    return f"{status_name(exc) or 'INTERNAL'}: {exc or type(exc).__name__}"


REDACTED = "<erased>"  # as lineage records an erased subject (lifecycle/erasure.py's ERASED)


def redact(job: Job, text: str) -> str:
    """``text`` without the job's subject tags: a job's reason is shown to every caller of the model
    (GetJob, ListJobs) and logged, and the tag may identify the person."""
    tags = {c.subject for c in job.spec.classes if c.subject}
    subject = job.spec.arguments.get("subject") if job.spec.arguments else None
    if isinstance(subject, str) and subject:
        tags.add(subject)
    for tag in sorted(tags, key=len, reverse=True):
        text = text.replace(tag, REDACTED)
    return text


def _process_gone(replica: str) -> bool:
    """A replica named by the default ``host/pid`` of a process on this host that no longer runs."""
    host, _, pid = replica.rpartition("/")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except OSError:  # another user's process: alive
        return False
    return False


class JobJournal:
    def __init__(
        self, catalogue: Catalogue, settings: RegistrySettings, lock: ModelLock | None = None
    ) -> None:
        self.catalogue = catalogue
        self.replica = settings.replica_name or default_replica_name()
        self.heartbeat = settings.job_heartbeat_seconds
        self.stale = settings.job_stale_seconds
        self.timeout = settings.lock_timeout
        self._lock_model: ModelLock = lock or catalogue.model_lock
        self._open: dict[str, Job] = {}
        self._unrecorded: dict[str, tuple[JobState, str, int]] = {}  # ends to write again
        self._guard = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # ----- a job's life ----------------------------------------------------------------------------
    def queued(self, job: Job) -> None:
        """Record an admitted job (StorageUnavailableError: the registry is unreachable, not admitted)."""
        session = self.catalogue.presence()
        self.catalogue.add_job(job.id, job.model_id, job.spec.operation, self.replica, session)
        with self._guard:
            self._open[job.id] = job

    @contextlib.contextmanager
    def turn(self, job: Job) -> Iterator[None]:
        """Held while the job runs: the model's lock, its turn, and its row ``running``. A failure
        inside is written to the row before the lock is released (so no one takes it for a death)."""
        ran = False
        try:
            deadline = None if self.timeout is None else time.monotonic() + self.timeout
            wait, told = _BACKOFF[0], ""
            while True:
                fault_point("jobs.turn")
                left = None if deadline is None else max(0.001, deadline - time.monotonic())
                with self._lock_model(job.model_id, left) as session:
                    for orphan in self.catalogue.fail_orphans(job.model_id, keep=job.id):
                        log.warning(
                            "model %s: job %s failed: %s", orphan.model_id, orphan.job_id, orphan.reason
                        )
                    first = self.catalogue.first_open_job(job.model_id)
                    if first is None or first.job_id == job.id:
                        if self.catalogue.start_job(job.id, session) is None:
                            raise job_lost(job.id, self.catalogue.get_job(job.id))
                        ran = True
                        try:
                            yield
                        except BaseException as exc:
                            self.end(job, "failed", reason_of(exc))
                            raise
                        return
                if first.job_id != told:  # an older job of the model is queued on another replica
                    told = first.job_id
                    job.emit(
                        "queued", queue_position=0, message=f"after job {first.job_id} on {first.replica}"
                    )
                if deadline is not None and time.monotonic() >= deadline:
                    raise LockTimeoutError(
                        f"model {job.model_id!r}: job {first.job_id} (on {first.replica}) is ahead of this "
                        f"one; gave up after {self.timeout:.0f} s"
                    )
                if self._stop.wait(wait):
                    raise UnavailableError("server shutting down: the job had not started; send it again")
                wait = min(_BACKOFF[1], wait * 2)
        except OSError as exc:
            if ran or exc.errno not in (errno.EMFILE, errno.ENFILE):
                raise
            out = UnavailableError(  # transient: the caller sends it again (no INTERNAL for EMFILE)
                f"the server ran out of file descriptors ({exc.strerror}) before the job started; "
                "nothing was committed, send it again"
            )
            self.end(job, "failed", reason_of(out))
            raise out from exc
        except BaseException as exc:
            if not ran:  # it never started (the turn itself failed): its row must not stay queued
                self.end(job, "failed", reason_of(exc))
            raise

    def end(self, job: Job, state: JobState, reason: str = "", version: int = 0) -> None:
        """Write the job's end (best effort: if the registry is unreachable the row goes stale and
        the sweep fails it)."""
        with self._guard:
            self._open.pop(job.id, None)
        self._write_end(job.id, state, redact(job, reason), version)

    def _write_end(self, job_id: str, state: JobState, reason: str, version: int) -> bool:
        try:
            fault_point("jobs.end")
            self.catalogue.end_job(job_id, state, reason, version)
        except Exception as exc:  # written again at the next heartbeat
            log.warning("job %s: cannot record that it %s (will try again): %s", job_id, state, exc)
            with self._guard:
                self._unrecorded[job_id] = (state, reason, version)
            return False
        with self._guard:
            self._unrecorded.pop(job_id, None)
        return True

    def done(self, job: Job, record: VersionRecord | None) -> None:
        """Its work returned: a dry run (None) or a version (already marked by its commit, except
        for work that commits outside ``JobRunner.commit``, such as an erasure)."""
        if record is None:
            self.end(job, "validated")
        else:
            self.end(job, "committed", version=record.version)

    # ----- heartbeats and the sweep ----------------------------------------------------------------
    def start(self) -> None:
        if self._thread is None:
            try:
                self.fail_replaced()
            except Exception as exc:  # the registry may be restarting: the sweep catches them later
                log.warning("cannot fail the jobs of the replica this one replaces: %s", exc)
            self._thread = threading.Thread(target=self._loop, name="hagil-job-journal", daemon=True)
            self._thread.start()

    def fail_replaced(self) -> list[JobRecord]:
        """At start: the open rows of the replica this one replaces (its name, or a process of this
        host that is gone) cannot end any more; fail them now rather than after the stale limit."""
        failed = []
        for row in self.catalogue.open_jobs():
            if row.job_id in self._open or not (row.replica == self.replica or _process_gone(row.replica)):
                continue
            if row.state == "running":  # the wording of the stale sweep's, so readers see one reason
                why = died_while_running(row.replica, "a new process took its place")
            else:
                why = (
                    f"replica {row.replica} stopped before the job started; nothing was committed, "
                    "send it again"
                )
            if self.catalogue.end_job(row.job_id, "failed", why):
                log.warning("model %s: job %s failed: %s", row.model_id, row.job_id, why)
                failed.append(row)
        return failed

    def close(self) -> None:
        """Stop heartbeating, and write the end of every job still open here (a shutdown leaves them)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
            self._thread = None
        with self._guard:
            left = list(self._open.values())
        for job in left:
            started = job.state not in ("queued", "cancelled")
            self.end(
                job,
                "failed" if started else "cancelled",
                "server shut down before the job ended; nothing was committed, send it again"
                if started
                else "server shut down before the job started; send it again",
            )
        self._retry_ends()

    def _retry_ends(self) -> None:
        with self._guard:
            pending = list(self._unrecorded.items())
        for job_id, (state, reason, version) in pending:
            self._write_end(job_id, state, reason, version)

    def tick(self) -> None:
        """Write the ends the registry could not take before, heartbeat this replica's open jobs,
        then fail other replicas' dead ones."""
        self._retry_ends()
        with self._guard:
            ids = list(self._open)
        if ids:
            self.catalogue.heartbeat_jobs(ids, self.catalogue.presence())
        for dead in self.catalogue.sweep_jobs(self.stale):
            log.warning("model %s: job %s failed: %s", dead.model_id, dead.job_id, dead.reason)

    def _loop(self) -> None:
        while not self._stop.wait(self.heartbeat):
            try:
                self.tick()
            except Exception as exc:  # the database may be restarting: try again next time
                log.warning("job table heartbeat failed: %s", exc)
