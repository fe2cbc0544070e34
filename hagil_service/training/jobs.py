"""An AddClass job: its state machine and the event stream its caller reads."""

from __future__ import annotations

import queue
import threading
import uuid
from collections.abc import Iterator
from dataclasses import replace

from hagil_service.api.types import AddClassSpec, JobEvent
from hagil_service.registry.types import VersionRecord
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline

_END = object()


class JobCancelled(UnavailableError):
    """The caller went away (or the server stopped) before the job started."""


class Job:
    """Queued -> running -> done | failed; or queued -> cancelled.

    Cancelling only takes effect while queued: once training has started the job runs to its end,
    so what a caller saw as "started" either commits or fails, never half-commits.
    """

    def __init__(self, spec: AddClassSpec) -> None:
        self.id = uuid.uuid4().hex[:12]
        self.spec = spec
        self._events: queue.Queue[object] = queue.Queue()
        self._lock = threading.Lock()
        self.state = "queued"
        self.record: VersionRecord | None = None
        self.error: BaseException | None = None
        self._finished = threading.Event()
        self.deadline: CallDeadline = NO_DEADLINE  # the caller's: checked before extracting and training

    @property
    def model_id(self) -> str:
        return self.spec.model_id

    def emit(self, stage: str, **fields: object) -> None:
        self._events.put(replace(JobEvent(stage=stage, job_id=self.id), **fields))  # type: ignore[arg-type]

    def try_start(self) -> bool:
        with self._lock:
            if self.state != "queued":
                return False
            self.state = "running"
            return True

    def cancel(self, reason: str = "the caller cancelled the request before it started") -> bool:
        """Drop the job if it has not started; returns whether it was dropped."""
        with self._lock:
            if self.state != "queued":
                return False
            self.state = "cancelled"
        self._end(JobCancelled(reason))
        return True

    def finish(self, record: VersionRecord) -> None:
        with self._lock:
            self.state = "done"
        self.record = record
        self.emit("committed", version=record)
        self._end(None)

    def finish_uncommitted(self) -> None:
        """A dry run (validate_only) ended well: its last event was VALIDATED; nothing committed."""
        with self._lock:
            self.state = "done"
        self._end(None)

    def fail(self, error: BaseException) -> None:
        with self._lock:
            if self.state in ("done", "failed"):
                return
            self.state = "failed"
        self._end(error)

    def _end(self, error: BaseException | None) -> None:
        self.error = error
        self._events.put(_END)
        self._finished.set()

    @property
    def finished(self) -> bool:
        return self._finished.is_set()

    def events(self) -> Iterator[JobEvent]:
        """Events until the end; raises the job's error (if it failed) after the last one."""
        while True:
            item = self._events.get()
            if item is _END:
                if self.error is not None:
                    raise self.error
                return
            assert isinstance(item, JobEvent)
            yield item

    def wait(self, timeout: float | None = None) -> VersionRecord:
        """Block until the job ends; its record, or its error raised."""
        if not self._finished.wait(timeout):
            raise TimeoutError(f"job {self.id} still running after {timeout} s")
        if self.error is not None:
            raise self.error
        assert self.record is not None
        return self.record
