"""Protobuf messages <-> core types. No torch, no business logic: shapes and field names only."""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np
from google.protobuf import struct_pb2, timestamp_pb2
from google.protobuf.message import Message

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.api.evaluation import EvaluationResult
from hagil_service.api.types import (
    STAGES,
    AddClassSpec,
    ClassSummary,
    FrameResult,
    HandResult,
    ImageData,
    JobEvent,
    ModelSummary,
    PredictResult,
    SampleSet,
)
from hagil_service.common.errors import InvalidInputError
from hagil_service.config import FORGETTING_RULES
from hagil_service.learning.openset.calibration import OpenSetCalibration
from hagil_service.registry.jobs import JobRecord
from hagil_service.registry.types import AccuracyFigures, VersionRecord

if TYPE_CHECKING:
    from hagil_service.lifecycle.erasure import ErasureReport  # torch: only for the type

NUM_LANDMARKS = 21
M = TypeVar("M", bound=Message)
_STAGE = {name: pb.AddClassProgress.Stage.Value(name.upper()) for name in STAGES}


def _by_name(message: type[M], source: object, **given: Any) -> M:
    """A ``message``: the fields ``given``, and every other plain (not message-typed) field read from
    ``source``'s attribute of the same name, where it has one (the core records name theirs alike)."""
    plain = {
        f.name: getattr(source, f.name)
        for f in message.DESCRIPTOR.fields
        if f.name not in given and f.type != f.TYPE_MESSAGE and hasattr(source, f.name)
    }
    return message(**plain, **given)


def model_id_of(value: str) -> str:
    return value or "default"


def landmarks_from_proto(msg: pb.LandmarkArray, what: str = "landmarks") -> np.ndarray | None:
    """N x 21 x dims float32, or None when the message is empty."""
    n_values = len(msg.values)
    if n_values == 0:
        return None
    dims = msg.dims or 3
    if dims not in (2, 3):
        raise InvalidInputError(f"{what}: dims must be 2 or 3, got {msg.dims}")
    per_hand = NUM_LANDMARKS * dims
    if n_values % per_hand:
        raise InvalidInputError(
            f"{what}: {n_values} values is not a whole number of hands of 21 x {dims} = {per_hand} values"
        )
    # fromiter is quicker for one hand, np.array for more (504 values: 7 us against 35 us)
    if n_values <= 2 * per_hand:
        arr = np.fromiter(msg.values, dtype=np.float32, count=n_values)
    else:
        arr = np.array(msg.values, dtype=np.float32)
    return arr.reshape(-1, NUM_LANDMARKS, dims)


def landmarks_to_proto(arr: np.ndarray, out: pb.LandmarkArray) -> None:
    a = np.asarray(arr, dtype=np.float32)
    out.dims = int(a.shape[-1])
    out.values.extend(a.ravel().tolist())


def images_from_proto(images: Iterable[pb.ImageInput]) -> list[ImageData]:
    return [ImageData(bytes(img.data), img.name) for img in images]


def samples_from_proto(name: str, images: Iterable[pb.ImageInput], landmarks: pb.LandmarkArray) -> SampleSet:
    return SampleSet(name, images_from_proto(images), landmarks_from_proto(landmarks, f"class {name!r}"))


def class_samples(c: pb.ClassSamples) -> SampleSet:
    out = samples_from_proto(c.name, c.images, c.landmarks)
    out.subject = c.subject
    return out


def add_class_spec(req: pb.AddClassRequest) -> AddClassSpec:
    return AddClassSpec(
        model_id=model_id_of(req.model_id),
        classes=[class_samples(c) for c in req.classes],
        base_model_id=req.base_model_id,
        base_version=req.base_version,
        holdout_fraction=req.holdout_fraction if req.HasField("holdout_fraction") else None,
        note=req.note,
        max_forgetting_points=req.max_forgetting_points if req.HasField("max_forgetting_points") else None,
        forgetting_rule=forgetting_rule_of(req.forgetting_rule),
        validate_only=req.validate_only,
        skip_unreadable=req.skip_unreadable,
    )


def forgetting_rule_of(rule: str) -> str:
    if rule and rule not in FORGETTING_RULES:
        raise InvalidInputError(
            f"forgetting_rule must be one of {', '.join(FORGETTING_RULES)} (or empty), got {rule!r}"
        )
    return rule


def lifecycle_spec(req: Any) -> AddClassSpec:
    """UpdateClass / RemoveClass / RenameClass / MergeClasses / EraseSubject requests as a job spec."""
    model_id = model_id_of(req.model_id)
    if isinstance(req, pb.UpdateClassRequest):
        return AddClassSpec(
            model_id=model_id,
            classes=[class_samples(req.samples)],
            holdout_fraction=req.holdout_fraction if req.HasField("holdout_fraction") else None,
            note=req.note,
            max_forgetting_points=req.max_forgetting_points
            if req.HasField("max_forgetting_points")
            else None,
            forgetting_rule=forgetting_rule_of(req.forgetting_rule),
            validate_only=req.validate_only,
            skip_unreadable=req.skip_unreadable,
            operation="update",
        )
    if isinstance(req, pb.RemoveClassRequest):
        return AddClassSpec(
            model_id, [], note=req.note, operation="remove", arguments={"class": req.class_name}
        )
    args: dict[str, Any]
    if isinstance(req, pb.RenameClassRequest):
        args = {"class": req.class_name, "new_name": req.new_name}
        return AddClassSpec(model_id, [], note=req.note, operation="rename", arguments=args)
    if isinstance(req, pb.MergeClassesRequest):
        args = {"classes": list(req.class_names), "into": req.into}
        return AddClassSpec(model_id, [], note=req.note, operation="merge", arguments=args)
    return AddClassSpec(model_id, [], operation="erase", arguments={"subject": req.subject})


def unknown_threshold_of(msg: pb.PredictRequest | pb.StreamConfig) -> float | None:
    """The caller's open-set threshold, or None (use the version's); must be a finite number."""
    if not msg.HasField("unknown_threshold"):
        return None
    value = float(msg.unknown_threshold)
    if not math.isfinite(value):
        raise InvalidInputError(f"unknown_threshold must be a finite number, got {value}")
    return value


def hand_to_proto(hand: HandResult, out: pb.HandPrediction) -> None:
    out.input_index = hand.input_index
    out.label = hand.label
    out.score = hand.score
    for label, score in zip(hand.top_labels, hand.top_scores, strict=True):
        out.top_k.add(label=label, score=score)
    if hand.landmarks is not None:
        landmarks_to_proto(hand.landmarks, out.landmarks)
    if hand.world_landmarks is not None:
        landmarks_to_proto(hand.world_landmarks, out.world_landmarks)
    out.handedness = hand.handedness
    out.handedness_score = hand.handedness_score
    if hand.bbox is not None:
        out.bbox.x_min, out.bbox.y_min, out.bbox.x_max, out.bbox.y_max = hand.bbox
    out.detection_score = hand.detection_score
    out.raw_label = hand.raw_label
    out.smoothed_frames = hand.smoothed_frames
    out.unknown = hand.unknown
    out.knownness = hand.knownness
    if hand.unknown_threshold is not None:
        out.unknown_threshold = hand.unknown_threshold


def predict_to_proto(result: PredictResult) -> pb.PredictResponse:
    resp = _by_name(pb.PredictResponse, result)
    for hand in result.hands:
        hand_to_proto(hand, resp.hands.add())
    for index, reason in result.images_unreadable:
        resp.images_unreadable.add(input_index=index, reason=reason)
    return resp


def frame_to_proto(frame: FrameResult) -> pb.StreamPredictResponse:
    resp = _by_name(pb.StreamPredictResponse, frame)
    for hand in frame.hands:
        hand_to_proto(hand, resp.hands.add())
    return resp


def _timestamp(seconds: float) -> timestamp_pb2.Timestamp:
    ts = timestamp_pb2.Timestamp()
    if seconds:
        ts.FromNanoseconds(int(seconds * 1e9))
    return ts


def job_to_proto(job: JobRecord) -> pb.JobInfo:
    return _by_name(
        pb.JobInfo,
        job,
        state=pb.JobInfo.State.Value(job.state.upper()),
        created_at=_timestamp(job.created_at),
        started_at=_timestamp(job.started_at or 0.0),
        finished_at=_timestamp(job.finished_at or 0.0),
        heartbeat_at=_timestamp(job.heartbeat_at),
    )


def accuracy_to_proto(acc: AccuracyFigures, out: pb.AccuracyFigures) -> None:
    out.samples = acc.samples
    for field in ("overall", "new_classes", "old_classes"):
        value = getattr(acc, field)
        setattr(out, f"has_{field}", value is not None)
        setattr(out, field, value or 0.0)
    for name, value in acc.per_class.items():
        out.per_class[name] = value


def version_to_proto(record: VersionRecord, current: int = 0) -> pb.VersionInfo:
    params = struct_pb2.Struct()
    params.update(record.strategy_params)
    info = _by_name(
        pb.VersionInfo,
        record,
        created_at=_timestamp(record.created_at),
        num_tasks=len(record.tasks),
        strategy_params=params,
        current=record.version == current,
        operation=str(record.extra.get("operation", "add" if record.kind == "train" else record.kind)),
        arguments_json=json.dumps(record.extra.get("arguments", {}), sort_keys=True),
    )
    accuracy_to_proto(record.accuracy, info.accuracy)
    open_set = record.extra.get("open_set")
    if isinstance(open_set, dict):
        info.open_set.enabled = bool(open_set.get("enabled", True))
        info.open_set.score = str(open_set.get("kind", ""))
        open_set_to_proto(open_set, info.open_set)
    for c in record.extra.get("confusable", []):
        info.confusable.add(
            new_class=str(c["new_class"]),
            existing=str(c["existing"]),
            share=float(c["share"]),
            when=str(c.get("when", "before")),
        )
    return info


def open_set_to_proto(open_set: dict[str, Any], out: pb.OpenSetInfo) -> None:
    """A version's stored calibration; a missing or non-finite threshold is "none" (has_threshold)."""
    threshold = open_set.get("threshold")
    has = isinstance(threshold, int | float) and math.isfinite(float(threshold))
    out.has_threshold = has
    out.threshold = float(threshold) if has else 0.0  # type: ignore[arg-type]
    out.target_tpr = float(open_set.get("target_tpr") or 0.0)
    out.accepted = float(open_set.get("accepted") or 0.0)
    out.samples = int(open_set.get("samples") or 0)
    out.source = str(open_set.get("source") or "")
    own = open_set.get("own_rejected")
    out.has_own_rejected = own is not None
    out.own_rejected = float(own or 0.0)
    out.prior_threshold = float(open_set.get("prior") or 0.0)
    out.temperature = float(open_set.get("temperature") or 1.0)
    if has:
        try:
            out.description = OpenSetCalibration.from_dict(open_set).describe()
        except (TypeError, ValueError):
            out.description = ""


def event_to_proto(event: JobEvent, current: int = 0) -> pb.AddClassProgress:
    msg = pb.AddClassProgress(
        stage=_STAGE[event.stage],
        job_id=event.job_id,
        queue_position=event.queue_position,
        images_done=event.images_done,
        images_total=event.images_total,
        epoch=event.epoch,
        epochs=event.epochs,
        loss=event.loss,
        message=event.message,
    )
    for label, before, after, samples, taken in event.forgetting:
        msg.forgetting.add(label=label, before=before, after=after, samples=samples, taken=taken)
    for index, reason in event.skipped:
        msg.images_skipped.add(input_index=index, reason=reason)
    if event.version is not None:
        msg.version.CopyFrom(version_to_proto(event.version, event.version.version))
    return msg


def evaluation_to_proto(result: EvaluationResult) -> pb.EvaluateResponse:
    resp = pb.EvaluateResponse(
        model_id=result.model_id,
        model_version=result.model_version,
        samples=result.samples,
        correct=result.correct,
        accuracy=result.accuracy,
        confusion_labels=result.labels,
        confusion_matrix=result.confusion.ravel().tolist(),
        images_without_hand=result.images_without_hand,
        unknown=result.unknown,
        closed_set_correct=result.closed_set_correct,
        closed_set_accuracy=result.closed_set_accuracy,
    )
    if result.confusion_unknown is not None:
        resp.confusion_unknown.extend(int(v) for v in result.confusion_unknown)
    if result.knownness is not None and result.true is not None:
        resp.sample_knownness.extend(result.knownness.tolist())
        resp.sample_labels.extend(result.true.tolist())
    if result.unknown_threshold is not None:
        resp.unknown_threshold = result.unknown_threshold
    for c in result.per_class:
        resp.per_class.add(
            label=c.label,
            samples=c.samples,
            correct=c.correct,
            accuracy=c.accuracy,
            precision=c.precision,
            recall=c.recall,
            unknown=c.unknown,
            closed_set_correct=c.closed_set_correct,
        )
    for t in result.per_task:
        resp.per_task.add(task_index=t.task_index, classes=t.classes, samples=t.samples, accuracy=t.accuracy)
    return resp


def model_to_proto(model: ModelSummary) -> pb.ModelInfo:
    return _by_name(pb.ModelInfo, model, updated_at=_timestamp(model.updated_at))


def classes_to_proto(model_id: str, version: int, classes: list[ClassSummary]) -> pb.ListClassesResponse:
    resp = pb.ListClassesResponse(model_id=model_id, model_version=version)
    for c in classes:
        resp.classes.add(name=c.name, task_index=c.task_index, exemplars=c.exemplars)
    return resp


def erasure_to_proto(report: ErasureReport, record: VersionRecord) -> pb.EraseSubjectResponse:
    """What EraseSubject answers; ``record`` (the model's current version) only when it made one."""
    resp = _by_name(pb.EraseSubjectResponse, report, deleted_files=report.deleted_blobs)
    if report.new_version is not None:
        resp.version.CopyFrom(version_to_proto(record, record.version))
    return resp
