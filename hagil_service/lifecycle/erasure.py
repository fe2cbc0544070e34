"""Removals that must not come back: erasing a person everywhere (resumable, journaled), and deleting a model.

Erase one person's data from a model: a new version without it, then every older version rewritten.

What is erased: every exemplar (its landmarks and the input features computed from them) and every
held-out sample tagged with the subject, in the new version and in every older version of the model,
then the files that held them (blobs no version references any more are deleted at once, not after
gc's grace period). A class whose exemplars all came from that person is removed from that version;
an older version left with no class at all is deleted (the current one: refused, delete the model).

What is not erased: the trained weights, the iCaRL class means and IL2M statistics of the other
classes stay a function of the data they were trained on, this person's included (recomputing
means from the remaining exemplars is done, retraining from scratch is not); samples taught without
a subject tag cannot be told apart and stay; a Joint model (it keeps every sample untagged) is
refused; copies outside the data directory (exports, backups, the disk's free blocks) are out of
reach. Interrupted (even by SIGKILL): run it again; nothing or everything was committed, and it
first deletes the files an interrupted run journaled (registry/storage.py ``journal_deletion``).

DeleteModel: a lifecycle operation like erasure, under the same cross-process model lock.

A model is deleted only when no job of it is queued or running anywhere (this replica's queue and
the registry's job table, which every replica shares): deleting under a training job would either
lose the job's work or resurrect the model at its commit. The deletion takes the model's training
lock (an flock beside the SQLite file, an advisory lock on PostgreSQL) for a short while, then
``ModelRegistry.delete_model`` removes rows and files crash-safely (registry/deletion.py). This
replica forgets the model at once; the others when their registry watcher reports it gone.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError
from hagil_service.config import HagilSettings, OpenSetSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset.calibration import (
    HOLDOUT,
    HoldoutSet,
    calibrate_version,
    holdout_to_bytes,
)
from hagil_service.learning.strategies import capabilities
from hagil_service.lifecycle.operations import erase_subject
from hagil_service.registry import ModelRegistry, validate_model_id
from hagil_service.registry.deletion import ModelDeletion
from hagil_service.registry.faults import fault_point, storage_errors
from hagil_service.registry.registry import ERASE_JOURNAL, LEARNER
from hagil_service.registry.types import VersionMeta, VersionRecord
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.replication import RegistryFollower
from hagil_service.serving.state import READY, ServiceState
from hagil_service.training.add_class import unpack_holdout
from hagil_service.training.runner import JobRunner

ERASED = "<erased>"
"""What lineage records instead of the subject's tag (the tag itself may identify them)."""


@dataclass
class ErasureReport:
    model_id: str
    new_version: int | None
    exemplars_removed: int = 0
    holdout_removed: int = 0
    rewritten_versions: list[int] = field(default_factory=list)
    deleted_versions: list[int] = field(default_factory=list)
    deleted_blobs: int = 0
    removed_classes: list[str] = field(default_factory=list)


def _erase_artifacts(
    artifacts: dict[str, bytes], subject: str, open_set: OpenSetSettings
) -> tuple[dict[str, bytes], IncrementalLearner, int, int, list[str], dict[str, Any]] | None:
    """The artifacts without ``subject`` (None when they hold nothing of theirs), and the open-set
    calibration refitted on the remaining held-out samples (the exemplars it may fall back on changed)."""
    learner = IncrementalLearner.from_bytes(artifacts[LEARNER])
    capabilities.forget_subject(learner.strategy, subject)  # raises where samples are kept untagged (Joint)
    has_exemplars = subject in (learner.solo_subjects or ()) or any(
        subject in learner.memory.subjects_of(c) for c in learner.memory.classes
    )
    held, tags = unpack_holdout(artifacts.get(HOLDOUT))
    has_holdout = any(subject in t for t in tags.values())
    if not has_exemplars and not has_holdout:
        return None
    out = dict(artifacts)
    removed, orphans = 0, []
    if has_exemplars:
        report = erase_subject(learner, subject, remove_orphans=True)
        removed, orphans = report.exemplars_removed, report.removed_classes
    held_removed = 0
    kept: HoldoutSet = {k: v for k, v in held.items() if k in learner.class_names}
    if has_holdout:
        kept, kept_tags = {}, {}
        for name, rows in held.items():
            t = np.asarray(tags.get(name) or [""] * len(rows), dtype=object)
            keep = t != subject
            held_removed += int((~keep).sum())
            if keep.any() and name in learner.class_names:
                kept[name], kept_tags[name] = rows[keep], [str(x) for x in t[keep]]
        out[HOLDOUT] = holdout_to_bytes(kept, kept_tags)
    calibration = calibrate_version(learner, kept, open_set)
    out[LEARNER] = learner.to_bytes()  # with its new threshold
    return out, learner, removed, held_removed, orphans, calibration


def _meta(record: VersionRecord, learner: IncrementalLearner, **extra: object) -> VersionMeta:
    fields = record.model_dump(include=set(VersionMeta.model_fields))
    fields["class_names"] = list(learner.class_names)
    fields["tasks"] = [list(t) for t in learner.tasks]
    fields["new_classes"] = [c for c in record.new_classes if c in learner.class_names]
    fields["extra"] = {**record.extra, **extra}
    return VersionMeta(**fields)


@dataclass
class _Rewrite:
    version: int
    meta: VersionMeta
    artifacts: dict[str, str]  # name -> hash of the rewritten file (already stored)
    size_bytes: int


def _store(registry: ModelRegistry, artifacts: dict[str, bytes]) -> tuple[dict[str, str], int]:
    return {name: registry.blobs.put(data) for name, data in artifacts.items()}, sum(
        map(len, artifacts.values())
    )


def erase_subject_everywhere(
    registry: ModelRegistry, model_id: str, subject: str, open_set: OpenSetSettings | None = None
) -> ErasureReport:
    """Commit a version of ``model_id`` without ``subject`` and rewrite every older one holding them.

    ``open_set``: the model's open-set settings, for the threshold each changed version is refitted
    with (as at AddClass).

    All of it is one catalogue transaction, under the model's write lock: every changed version is
    computed and its files stored first; then the new version, the rewritten and the deleted ones
    commit together (a crash before that COMMIT changes nothing; run it again). The files only the
    old versions used are journaled before the COMMIT and deleted after it; a crash meanwhile leaves
    the journal, which the next erasure of the model (or ``gc``) finishes first, with no grace."""
    open_set = open_set or OpenSetSettings()
    report = ErasureReport(model_id, None)
    with registry.writing(model_id):
        report.deleted_blobs += registry.finish_deletions(model_id)
        current = registry.get(model_id)
        artifacts = {name: registry.read_artifact(current, name) for name in current.artifacts}
        result = _erase_artifacts(artifacts, subject, open_set)
        new_version: tuple[VersionMeta, dict[str, str], int] | None = None
        if result is not None:
            (
                new_artifacts,
                learner,
                report.exemplars_removed,
                report.holdout_removed,
                report.removed_classes,
                cal,
            ) = result
            meta = _meta(current, learner, operation="erase", arguments={"subject": ERASED}, open_set=cal)
            meta = meta.model_copy(
                update={"kind": "train", "parent_version": current.version, "note": "erasure"}
            )
            new_version = (meta, *_store(registry, new_artifacts))
        rewrites: list[_Rewrite] = []
        doomed_blobs: set[str] = set()
        for record in registry.list_versions(model_id):
            arts = {name: registry.read_artifact(record, name) for name in record.artifacts}
            try:
                result = _erase_artifacts(arts, subject, open_set)
            except FailedPreconditionError:  # Joint (cannot tell their samples apart), or no class left
                report.deleted_versions.append(record.version)
                doomed_blobs.update(record.artifacts.values())
                continue
            if result is None:
                continue
            new_arts, learner, *_, cal = result
            hashes, size = _store(registry, new_arts)
            erased = {"erased": [*record.extra.get("erased", []), ERASED], "open_set": cal}
            rewrites.append(_Rewrite(record.version, _meta(record, learner, **erased), hashes, size))
            doomed_blobs.update(d for name, d in record.artifacts.items() if hashes[name] != d)
        fault_point("erase.planned")
        if new_version is None and not rewrites and not report.deleted_versions:
            return report
        registry.blobs.journal_deletion(model_id + ERASE_JOURNAL, doomed_blobs)
        fault_point("erase.journaled")
        cat = registry.catalogue
        with storage_errors(f"erasing a subject from {model_id!r}"), cat.batch():
            if new_version is not None:
                meta, hashes, size = new_version
                committed = cat.insert_version(
                    model_id,
                    meta,
                    content_hash=hashes[LEARNER],
                    size_bytes=size,
                    artifacts=hashes,
                    created_at=registry.now(),
                    expect_current=current.version,
                )
                report.new_version = committed.version
            for rw in rewrites:
                cat.replace_version(
                    model_id,
                    rw.version,
                    rw.meta,
                    content_hash=rw.artifacts[LEARNER],
                    size_bytes=rw.size_bytes,
                    artifacts=rw.artifacts,
                )
            cat.delete_versions(model_id, report.deleted_versions)
            report.rewritten_versions = [rw.version for rw in rewrites]
            fault_point("erase.catalogue")
            if registry.blobs.transactional:  # the old files go in the same transaction
                report.deleted_blobs += registry.delete_unreferenced(doomed_blobs)
        fault_point("erase.committed")
        report.deleted_blobs += registry.delete_unreferenced(doomed_blobs, point="erase.deleting")
        registry.blobs.end_deletion(model_id + ERASE_JOURNAL)
    return report


log = logging.getLogger("hagil.service")
LOCK_SECONDS = 5.0  # a job of the model holding the lock elsewhere: refuse soon rather than wait for it


class ModelDeleter:
    def __init__(
        self,
        settings: HagilSettings,
        registry: ModelRegistry,
        cache: VersionCache,
        runner: JobRunner,
        state: ServiceState,
        follower: RegistryFollower,
    ) -> None:
        self.settings, self.registry, self.cache = settings, registry, cache
        self.runner, self.state, self.follower = runner, state, follower

    def delete(self, model_id: str, confirm: str) -> ModelDeletion:
        """Delete ``model_id`` with every version, file and job row (NOT_FOUND if it has none);
        ``confirm`` must repeat the id, so no stray or mistyped request deletes a model."""
        self.state.require(READY)
        if self.state.draining:
            raise UnavailableError("server is draining: send DeleteModel to another replica")
        if not model_id:
            raise InvalidInputError("DeleteModelRequest.model_id must name the model to delete (no default)")
        validate_model_id(model_id)
        if confirm != model_id:
            raise InvalidInputError(
                f"DeleteModelRequest.confirm must repeat the model id ({model_id!r}) to delete the model"
            )
        self.registry.get_model(model_id)  # NOT_FOUND before any lock
        timeout = min(LOCK_SECONDS, self.settings.registry.lock_timeout or LOCK_SECONDS)
        # lock order as a job's: the model's training lock, then the slot's (runner.commit)
        with self.registry.catalogue.model_lock(model_id, timeout):
            slot = self.cache.slot(model_id, create=True)
            with slot.lock:  # no job is admitted, committed or rolled back here meanwhile
                self._check_no_jobs(model_id)
                report = self.registry.delete_model(model_id)
                self.cache.drop(model_id)
                self.runner.forget_queue(model_id)
        self.follower.forget(model_id)
        log.info(
            "model %s: deleted (%d versions, %d files, %d job rows)",
            model_id,
            report.deleted_versions,
            report.deleted_blobs,
            report.deleted_jobs,
        )
        return report

    def _check_no_jobs(self, model_id: str) -> None:
        queued = self.runner.queued(model_id)
        if queued:
            raise FailedPreconditionError(
                f"model {model_id!r} has {len(queued)} job(s) queued or running here "
                f"({', '.join(j.id for j in queued)}); wait for them (`hagil client jobs`), then delete it"
            )
        catalogue = self.registry.catalogue
        catalogue.fail_orphans(model_id, keep="")  # running jobs of replicas that lost this lock: dead
        first = catalogue.first_open_job(model_id)
        if first is not None:
            raise FailedPreconditionError(
                f"model {model_id!r} has job {first.job_id} ({first.operation}) {first.state} on "
                f"{first.replica}; wait for it (`hagil client jobs`), then delete the model"
            )
