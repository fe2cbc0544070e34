"""Client calls of the class lifecycle: update, remove, rename, merge classes, erase a subject, and
delete a whole model.

Functions over a ``HagilClient`` (kept apart from client.py, which another change restructures).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from hagil_client.client import DEFAULT_MODEL, HagilClient, SamplesLike, _fill, _samples
from hagil_client.requests import _set_present
from hagil_client.types import Progress, VersionInfo
from hagil_proto.hagil.v1 import gesture_service_pb2 as pb


def update_class_stream(
    client: HagilClient,
    name: str,
    samples: SamplesLike,
    *,
    model_id: str = DEFAULT_MODEL,
    subject: str = "",
    holdout_fraction: float | None = None,
    max_forgetting_points: float | None = None,
    validate_only: bool = False,
    note: str = "",
    timeout: float | None = 0,
    forgetting_rule: str = "",
    skip_unreadable: bool = False,
) -> Iterator[Progress]:
    """Teach an existing class more samples; progress as AddClass (last: committed or validated)."""
    req = pb.UpdateClassRequest(
        model_id=model_id,
        note=note,
        validate_only=validate_only,
        forgetting_rule=forgetting_rule,
        skip_unreadable=skip_unreadable,
    )
    req.samples.name, req.samples.subject = name, subject
    _fill(req.samples, _samples(samples))
    _set_present(req, holdout_fraction=holdout_fraction, max_forgetting_points=max_forgetting_points)
    yield from client._progress(client.stub.UpdateClass, req, timeout)


def update_class(
    client: HagilClient,
    name: str,
    samples: SamplesLike,
    *,
    on_progress: Callable[[Progress], None] | None = None,
    **kwargs: Any,
) -> VersionInfo | None:
    """Update a class and wait; the new version (None after a dry run)."""
    version = None
    for progress in update_class_stream(client, name, samples, **kwargs):
        if on_progress is not None:
            on_progress(progress)
        version = progress.version or version
    return version


def remove_class(
    client: HagilClient,
    name: str,
    *,
    model_id: str = DEFAULT_MODEL,
    note: str = "",
    timeout: float | None = None,
) -> VersionInfo:
    req = pb.RemoveClassRequest(model_id=model_id, class_name=name, note=note)
    return VersionInfo.from_proto(client._unary(client.stub.RemoveClass, req, timeout))


def rename_class(
    client: HagilClient,
    name: str,
    new_name: str,
    *,
    model_id: str = DEFAULT_MODEL,
    note: str = "",
    timeout: float | None = None,
) -> VersionInfo:
    req = pb.RenameClassRequest(model_id=model_id, class_name=name, new_name=new_name, note=note)
    return VersionInfo.from_proto(client._unary(client.stub.RenameClass, req, timeout))


def merge_classes(
    client: HagilClient,
    names: Sequence[str],
    into: str,
    *,
    model_id: str = DEFAULT_MODEL,
    note: str = "",
    timeout: float | None = None,
) -> VersionInfo:
    req = pb.MergeClassesRequest(model_id=model_id, class_names=list(names), into=into, note=note)
    return VersionInfo.from_proto(client._unary(client.stub.MergeClasses, req, timeout))


@dataclass
class Erasure:
    version: VersionInfo | None
    exemplars_removed: int
    holdout_removed: int
    rewritten_versions: list[int] = field(default_factory=list)
    deleted_versions: list[int] = field(default_factory=list)
    deleted_files: int = 0
    removed_classes: list[str] = field(default_factory=list)


def erase_subject(
    client: HagilClient, subject: str, *, model_id: str = DEFAULT_MODEL, timeout: float | None = None
) -> Erasure:
    resp = client._unary(
        client.stub.EraseSubject, pb.EraseSubjectRequest(model_id=model_id, subject=subject), timeout
    )
    return Erasure(
        VersionInfo.from_proto(resp.version) if resp.HasField("version") else None,
        resp.exemplars_removed,
        resp.holdout_removed,
        list(resp.rewritten_versions),
        list(resp.deleted_versions),
        resp.deleted_files,
        list(resp.removed_classes),
    )


@dataclass
class ModelDeletion:
    model_id: str
    deleted_versions: int
    deleted_files: int
    deleted_jobs: int


def delete_model(client: HagilClient, model_id: str, *, timeout: float | None = None) -> ModelDeletion:
    """Delete ``model_id`` with every version, file and job (the teach role; no undo). No default
    model: the id must be given."""
    if not model_id:
        raise ValueError("delete_model needs the id of the model to delete")
    req = pb.DeleteModelRequest(model_id=model_id, confirm=model_id)
    resp = client._unary(client.stub.DeleteModel, req, timeout)
    return ModelDeletion(resp.model_id, resp.deleted_versions, resp.deleted_files, resp.deleted_jobs)
