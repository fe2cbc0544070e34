"""Erase one person's data from a model: a new version without it, then every older version rewritten.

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
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.config import OpenSetSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.learner.lifecycle import erase_subject
from hagil_service.learning.openset.calibration import (
    HOLDOUT,
    HoldoutSet,
    calibrate_version,
    holdout_from_bytes,
    holdout_subjects_from_bytes,
    holdout_to_bytes,
)
from hagil_service.learning.strategies import capabilities
from hagil_service.registry import ModelRegistry
from hagil_service.registry.faults import fault_point, storage_errors
from hagil_service.registry.registry import ERASE_JOURNAL, LEARNER
from hagil_service.registry.types import VersionMeta, VersionRecord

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
    tags = holdout_subjects_from_bytes(artifacts[HOLDOUT]) if HOLDOUT in artifacts else {}
    has_holdout = any(subject in t for t in tags.values())
    if not has_exemplars and not has_holdout:
        return None
    out = dict(artifacts)
    removed, orphans = 0, []
    if has_exemplars:
        report = erase_subject(learner, subject, remove_orphans=True)
        removed, orphans = report.exemplars_removed, report.removed_classes
    held_removed = 0
    held = holdout_from_bytes(artifacts[HOLDOUT]) if HOLDOUT in artifacts else {}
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
