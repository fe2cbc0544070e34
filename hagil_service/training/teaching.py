"""The teaching front: checks an AddClass request and admits it as a job on its model's queue.

Everything a caller can get wrong is refused here, before a job exists: the spec's own shape
(``validate_spec``), then, under the model lock, what depends on the model (classes it knows or is
being taught, classes per model, queue length) and the per-server limits (``JobRunner.admit``).
The model's slot is created here for a model that does not exist yet (the place to make sure a
refused request leaves no empty model behind).
"""

from __future__ import annotations

import logging

from hagil_service.api.types import AddClassSpec
from hagil_service.common.errors import AlreadyExistsError, InvalidInputError, ResourceExhaustedError
from hagil_service.common.naming import MAX_CLASS_NAME, validate_class_name, validate_class_names
from hagil_service.config import HagilSettings
from hagil_service.learning.features import validate_landmarks
from hagil_service.registry import validate_model_id
from hagil_service.serving.cache import ModelSlot, VersionCache
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline
from hagil_service.serving.limits.limits import (
    check_class_names,
    check_images,
    check_note,
    check_rows,
    check_subject,
)
from hagil_service.serving.state import READY, ServiceState
from hagil_service.training.jobs import Job
from hagil_service.training.runner import JobRunner, JobWork

log = logging.getLogger("hagil.service")

__all__ = ["MAX_CLASS_NAME", "JobFront", "TeachingFront", "validate_spec"]


class JobFront:
    """What every front that queues jobs holds, and the check it makes before anything else."""

    def __init__(
        self,
        settings: HagilSettings,
        cache: VersionCache,
        runner: JobRunner,
        state: ServiceState,
        work: JobWork,
    ) -> None:
        self.settings = settings
        self.cache = cache
        self.runner = runner
        self.state = state
        self.work = work  # what an admitted job does (add_class.AddClassWork, jobs.LifecycleWork)

    def _require_open(self) -> None:
        """UNAVAILABLE while the server starts, stops or drains (jobs then go to another replica)."""
        self.state.require(READY)
        if self.state.draining:
            raise UnavailableError("server is draining: send the job to another replica")


class TeachingFront(JobFront):
    def submit_add_class(self, spec: AddClassSpec, deadline: CallDeadline = NO_DEADLINE) -> Job:
        """Validate, queue, and return the job; its events stream QUEUED ... COMMITTED."""
        self._require_open()
        validate_spec(self.settings, spec)
        slot = self.cache.slot(spec.model_id, create=True)
        try:
            return self._admit(slot, spec, deadline)
        except BaseException:  # a refused request leaves no (phantom) model behind
            self.cache.forget_if_empty(slot, lambda: bool(self.runner.queued(spec.model_id)))
            raise

    def _admit(self, slot: ModelSlot, spec: AddClassSpec, deadline: CallDeadline) -> Job:
        lim = self.settings.limits
        with slot.lock:
            self.state.require(READY)  # shutdown empties the queues under this lock
            queued = self.runner.queued(spec.model_id)
            known = set(slot.current.class_names) if slot.current else set()
            if spec.base_model_id:
                if slot.current is not None or queued:
                    raise InvalidInputError(
                        f"base_model_id only applies to a new model; {spec.model_id!r} already exists"
                    )
                base = self.cache.serving(spec.base_model_id, spec.base_version)
                known = set(base.class_names)
            pending = {c.name for j in queued for c in j.spec.classes}
            for c in spec.classes:
                if c.name in known:
                    raise AlreadyExistsError(f"model {spec.model_id!r} already has class {c.name!r}")
                if c.name in pending:
                    raise AlreadyExistsError(f"class {c.name!r} is already being taught to {spec.model_id!r}")
            allow = lim.allow_casefold_duplicate_classes
            for c in spec.classes:  # names that only differ in case or Unicode form
                validate_class_name(c.name, known | pending, allow_casefold_duplicates=allow)
            total = len(known | pending) + len(spec.classes)
            if total > lim.max_classes_per_model:
                raise ResourceExhaustedError(
                    f"model {spec.model_id!r} would have {total} classes; the limit is "
                    f"{lim.max_classes_per_model}"
                )
            if len(queued) >= lim.max_queue_per_model:
                raise ResourceExhaustedError(
                    f"{len(queued)} AddClass jobs are already queued for {spec.model_id!r} "
                    f"(limit {lim.max_queue_per_model}); try again later"
                )
            check_note(lim, spec.note)
            check_class_names([c.name for c in spec.classes])
            job = Job(spec)
            job.deadline = deadline
            self.runner.admit(job, self.work)  # server-wide limits (models, jobs), then queued
        log.info(
            "model %s: job %s queued (%s)", spec.model_id, job.id, ", ".join(c.name for c in spec.classes)
        )
        return job


def validate_spec(settings: HagilSettings, spec: AddClassSpec) -> None:
    """The request's own shape: ids, class names, sample counts and sizes, the held-out fraction."""
    validate_model_id(spec.model_id)
    lim = settings.limits
    if not spec.classes:
        raise InvalidInputError("AddClass needs at least one class")
    if len(spec.classes) > lim.max_classes_per_request:
        raise ResourceExhaustedError(
            f"{len(spec.classes)} classes in one request; the limit is {lim.max_classes_per_request}"
        )
    check_note(lim, spec.note)
    names = validate_class_names(  # NFC; no invisible or bidi characters; no look-alike pairs
        [c.name for c in spec.classes], allow_casefold_duplicates=lim.allow_casefold_duplicate_classes
    )
    for c, name in zip(spec.classes, names, strict=True):
        c.name = name
    for c in spec.classes:
        check_subject(lim, c.subject)
        if not c.count:
            raise InvalidInputError(f"class {c.name!r} has no images and no landmarks")
        if c.landmarks is not None:
            try:
                validate_landmarks(c.landmarks)
            except InvalidInputError as exc:
                raise InvalidInputError(f"class {c.name!r}: {exc}") from None
    check_images(lim, sum(len(c.images) for c in spec.classes))
    check_rows(lim, sum(0 if c.landmarks is None else len(c.landmarks) for c in spec.classes))
    if spec.holdout_fraction is not None and not 0.0 <= spec.holdout_fraction < 1.0:
        raise InvalidInputError(f"holdout_fraction must be in [0, 1), got {spec.holdout_fraction}")
    if spec.base_model_id:
        validate_model_id(spec.base_model_id)
