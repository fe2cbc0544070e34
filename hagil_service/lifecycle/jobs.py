"""Class-lifecycle jobs (update, remove, rename, merge, erase) and the forgetting gate.

Each operation is a job on its model's queue (so it applies in order with AddClass) and commits a
version whose ``extra`` records its ``operation`` and ``arguments`` (the lineage ``hagil client
versions`` shows). Update trains in the training executor like AddClass; the others are cheap
learner edits done on the queue thread. The held-out samples follow the operation (dropped,
renamed, joined), so the accuracy each version reports stays comparable.
"""

from __future__ import annotations

import logging
import time
from typing import Any

import numpy as np

from hagil_service.api.types import AddClassSpec
from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, NotFoundError
from hagil_service.common.naming import validate_class_name
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset.calibration import (
    HOLDOUT,
    HoldoutSet,
    calibrate_version,
    holdout_to_bytes,
    split_holdout,
)
from hagil_service.lifecycle.operations import merge_classes, remove_class, rename_class, update_class
from hagil_service.registry import VersionRecord, validate_model_id
from hagil_service.registry.registry import LEARNER
from hagil_service.serving.input.decoding import extract_samples, report_skipped
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline
from hagil_service.serving.limits.limits import check_class_names, check_note, check_subject
from hagil_service.serving.state import READY
from hagil_service.training.add_class import (
    ModelWork,
    Tags,
    dry_run_note,
    heldout_accuracy,
    holdout_fraction,
    read_holdout,
    version_meta,
)
from hagil_service.training.gate import GateRefusedError, check_gate
from hagil_service.training.jobs import Job
from hagil_service.training.teaching import JobFront, validate_spec
from hagil_service.training.workers import TrainRequest

log = logging.getLogger("hagil.service")
OPERATIONS = ("update", "remove", "rename", "merge", "erase")


def refresh_calibration(
    settings: HagilSettings, model_id: str, learner: IncrementalLearner, holdout: HoldoutSet
) -> dict[str, Any]:
    """The open-set threshold of the new version, fitted on its held-out samples as AddClass does
    (``calibration.calibrate_version``); returns what the version records as ``extra["open_set"]``."""
    return calibrate_version(learner, holdout, settings.model_settings(model_id).open_set)


def _edit_holdout(holdout: HoldoutSet, tags: Tags, op: str, args: dict[str, Any]) -> None:
    if op == "remove":
        holdout.pop(args["class"], None)
        tags.pop(args["class"], None)
    elif op == "rename" and args["class"] in holdout:
        holdout[args["new_name"]] = holdout.pop(args["class"])
        if args["class"] in tags:
            tags[args["new_name"]] = tags.pop(args["class"])
    elif op == "merge":
        parts = [c for c in args["classes"] if c in holdout]
        if parts:
            joined_tags = [t for c in parts for t in (tags.pop(c, None) or [""] * len(holdout[c]))]
            holdout[args["into"]] = np.concatenate([holdout.pop(c) for c in parts])
            tags[args["into"]] = joined_tags


class LifecycleWork(ModelWork):
    """The JobWork of update / remove / rename / merge / erase jobs."""

    def __call__(self, job: Job) -> VersionRecord | None:
        t0 = time.perf_counter()
        outcome = "failed"
        try:
            record = self._erase(job) if job.spec.operation == "erase" else self._edit(job)
            outcome = "validated" if record is None else "committed"
            return record
        except GateRefusedError:
            outcome = "refused"
            raise
        finally:
            seconds = time.perf_counter() - t0
            self.runner.observer.class_operation(job.model_id, job.spec.operation, outcome, seconds)

    def _edit(self, job: Job) -> VersionRecord | None:
        spec = job.spec
        t0 = time.perf_counter()
        current = self.cache.current(spec.model_id)
        if current is None:
            raise FailedPreconditionError(f"model {spec.model_id!r} has no version yet")
        record, registry = current.record, self.cache.registry
        base_bytes = registry.read_artifact(record, LEARNER)
        holdout, tags = read_holdout(registry, record)
        args = dict(spec.arguments)
        job.deadline.check(spec.operation)  # the caller may have left while it was queued
        stats = {"train_seconds": 0.0, "epochs": 0, "samples": 0}
        rows: Any = ()
        if spec.operation == "update":
            learner, stats, new = self._update(job, current.class_names, base_bytes, holdout, tags)
            args, rows = {"class": new, "samples": stats.pop("given")}, stats.pop("forgetting")
            new_classes = [new]
        else:
            learner = IncrementalLearner.from_bytes(base_bytes)
            if spec.operation == "remove":
                remove_class(learner, args["class"])
            elif spec.operation == "rename":
                rename_class(learner, args["class"], args["new_name"])
            else:
                merge_classes(learner, args["classes"], args["into"])
            _edit_holdout(holdout, tags, spec.operation, args)
            new_classes = [args["into"]] if spec.operation == "merge" else []
        job.emit("evaluating")
        holdout = {k: v for k, v in holdout.items() if k in learner.class_names}
        figures = heldout_accuracy(learner, holdout, new_classes)
        if spec.validate_only:
            job.emit("validated", message=dry_run_note(figures), forgetting=rows)
            return None
        open_set = refresh_calibration(self.settings, spec.model_id, learner, holdout)
        meta = version_meta(
            learner,
            record.version,
            figures,
            new_classes=new_classes,
            train_seconds=float(stats["train_seconds"]),
            total_seconds=time.perf_counter() - t0,
            epochs=int(stats["epochs"]),
            train_samples=int(stats["samples"]),
            note=spec.note,
            extra={"job_id": job.id, "operation": spec.operation, "arguments": args, "open_set": open_set},
        )
        artifacts = {LEARNER: learner.to_bytes(), HOLDOUT: holdout_to_bytes(holdout, tags)}
        committed = self.runner.commit(spec.model_id, meta, artifacts, record.version, learner)
        log.info(
            "model %s: version %d committed (%s %s)", spec.model_id, committed.version, spec.operation, args
        )
        return committed

    def _update(
        self, job: Job, known: list[str], base_bytes: bytes, holdout: HoldoutSet, tags: Tags
    ) -> tuple[IncrementalLearner, dict[str, Any], str]:
        spec = job.spec
        [c] = spec.classes
        if c.name not in known:
            raise NotFoundError(f"model {spec.model_id!r} has no class {c.name!r}; teach it with AddClass")
        dims = IncrementalLearner.from_bytes(base_bytes).feature_spec.dims
        backend = self.predictor.backend_for(spec.model_id) if c.images else None
        if c.images:
            job.emit("extracting", images_done=0, images_total=len(c.images))
        done = [0]

        def extracted(n: int) -> None:
            done[0] += n
            job.emit("extracting", images_done=done[0], images_total=len(c.images))

        bad: list[tuple[int, str]] | None = [] if spec.skip_unreadable else None
        arr, _missing = extract_samples(
            backend, c, dims, self.predictor.decoder, extracted, job.deadline, bad
        )
        if bad:
            report_skipped(job, c.name, bad, done[0], len(c.images))
        if arr is None:
            raise InvalidInputError(f"class {c.name!r}: no hand found in any of its {len(c.images)} images")
        fraction = holdout_fraction(self.settings, spec)
        seed = len(known) * 7919 + len(arr)
        train, held = split_holdout({c.name: arr}, fraction, np.random.default_rng(seed))
        subjects = {c.name: [c.subject] * len(train[c.name])} if c.subject else None
        job.deadline.check("training")  # the last step a caller who left can still save
        job.emit("training", epoch=0, epochs=0)
        result = self.runner.train(
            TrainRequest(base_bytes, {}, train, subjects=subjects, operation="update", run=update_class),
            progress=lambda e, n, loss: job.emit("training", epoch=e, epochs=n, loss=loss),
        )
        learner = IncrementalLearner.from_bytes(result.learner)
        if c.name in held:
            old = holdout.get(c.name)
            old_tags = tags.get(c.name) or ([""] * len(old) if old is not None else [])
            holdout[c.name] = held[c.name] if old is None else np.concatenate([old, held[c.name]])
            tags[c.name] = old_tags + [c.subject] * len(held[c.name])
        rows = check_gate(job, self.settings, base_bytes, learner, holdout, exclude={c.name})
        return learner, {**result.report, "given": int(len(arr)), "forgetting": rows}, c.name

    def _erase(self, job: Job) -> VersionRecord | None:
        from hagil_service.lifecycle.erasure import erase_subject_everywhere

        spec = job.spec
        slot, registry = self.cache.slot(spec.model_id), self.cache.registry
        # no commit, swap or rollback of this model meanwhile, in this process (slot.lock) or any other
        with slot.lock, registry.writing(spec.model_id):
            report = erase_subject_everywhere(
                registry,
                spec.model_id,
                spec.arguments["subject"],
                self.settings.model_settings(spec.model_id).open_set,
            )
            self.cache.drop_older(spec.model_id)  # loaded older versions may still hold their samples
            record = registry.get(spec.model_id)  # what the erasure left current
            if report.new_version is not None:
                self.cache.swap_in(record)
        job.erasure = report  # type: ignore[attr-defined]
        if report.new_version is not None:
            self.cache.notify(spec.model_id, record)
        return record


class LifecycleFront(JobFront):
    """Checks a lifecycle request and queues it on its model (all need an existing model)."""

    def submit(self, spec: AddClassSpec, deadline: CallDeadline = NO_DEADLINE) -> Job:
        self._require_open()
        validate_model_id(spec.model_id)
        if spec.operation not in OPERATIONS:
            raise InvalidInputError(f"unknown operation {spec.operation!r}")
        lim = self.settings.limits
        check_note(lim, spec.note)
        args = spec.arguments
        names = [c.name for c in spec.classes] + [args[k] for k in ("class", "new_name", "into") if k in args]
        names += list(args.get("classes", []))
        if any(not isinstance(n, str) or not n for n in names):
            raise InvalidInputError(f"{spec.operation} needs class names, got {names}")
        check_class_names(names)
        if spec.operation == "update":
            if len(spec.classes) != 1:
                raise InvalidInputError("UpdateClass takes the samples of exactly one class")
            validate_spec(self.settings, spec)  # sample counts and sizes, images, held-out fraction
        if spec.operation == "merge" and len(set(args.get("classes", []))) < 2:
            raise InvalidInputError("MergeClasses needs two or more different classes")
        if spec.operation == "erase":
            if not isinstance(args.get("subject"), str) or not args["subject"]:
                raise InvalidInputError("EraseSubject needs a subject")
            check_subject(lim, args["subject"])
        slot = self.cache.slot(spec.model_id)  # NOT_FOUND for an unknown model
        with slot.lock:
            self.state.require(READY)
            if slot.current is None:
                raise FailedPreconditionError(f"model {spec.model_id!r} has no version yet")
            self._check_new_name(spec, slot.current.class_names)
            job = Job(spec)
            job.deadline = deadline
            self.runner.admit(job, self.work)
        log.info("model %s: job %s queued (%s)", spec.model_id, job.id, spec.operation)
        return job

    def _check_new_name(self, spec: AddClassSpec, known: list[str]) -> None:
        """A rename's or merge's target, as AddClass checks a new class (hagil_service.common.naming): NFC,
        no invisible or bidi characters, no look-alike of another class of the model."""
        args = spec.arguments
        key = {"rename": "new_name", "merge": "into"}.get(spec.operation)
        if key is None:
            return
        leaving = {args["class"]} if spec.operation == "rename" else set(args["classes"])
        args[key] = validate_class_name(
            args[key],
            [n for n in known if n not in leaving],
            allow_casefold_duplicates=self.settings.limits.allow_casefold_duplicate_classes,
        )
