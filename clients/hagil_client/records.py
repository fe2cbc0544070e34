"""Typed records of the registry and of work done: versions, models, classes, jobs, AddClass progress
and Evaluate's figures (fractions in [0, 1])."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field, fields
from datetime import UTC, datetime
from typing import Any, TypeVar

from hagil_proto.hagil.v1 import gesture_service_pb2 as pb

STAGE_NAMES = {v: k.lower() for k, v in pb.AddClassProgress.Stage.items()}
R = TypeVar("R")


@dataclass
class AccuracyFigures:
    overall: float | None
    new_classes: float | None
    old_classes: float | None
    per_class: dict[str, float]
    samples: int

    @classmethod
    def from_proto(cls, m: pb.AccuracyFigures) -> AccuracyFigures:
        return cls(
            m.overall if m.has_overall else None,
            m.new_classes if m.has_new_classes else None,
            m.old_classes if m.has_old_classes else None,
            dict(sorted(m.per_class.items())),
            m.samples,
        )


def _time(ts: Any) -> datetime | None:
    if not ts.seconds and not ts.nanos:
        return None
    return datetime.fromtimestamp(ts.seconds + ts.nanos / 1e9, tz=UTC)


def _dict_with_time(record: Any, when: str) -> dict[str, Any]:
    """``asdict(record)`` with its datetime field ``when`` as ISO 8601 text (None when unset): JSON."""
    d = asdict(record)
    t = getattr(record, when)
    d[when] = t.isoformat() if t else None
    return d


def _by_name(cls: type[R], m: Any, **converted: Any) -> R:
    """A ``cls`` record: the fields ``converted`` gives, and every other one read from the message
    ``m`` under the same name (the records whose plain fields are the message's own)."""
    plain = {f.name: getattr(m, f.name) for f in fields(cls) if f.name not in converted}  # type: ignore[arg-type]
    return cls(**plain, **converted)


def _whole_numbers(params: dict[str, Any]) -> dict[str, Any]:
    """A protobuf Struct holds every number as a double: give whole ones back as ints (epochs: 50)."""
    return {k: int(v) if isinstance(v, float) and v.is_integer() else v for k, v in params.items()}


@dataclass
class VersionInfo:
    model_id: str
    version: int
    kind: str
    parent_version: int
    parent_model_id: str
    created_at: datetime | None
    content_hash: str
    size_bytes: int
    class_names: list[str]
    new_classes: list[str]
    num_tasks: int
    strategy: str
    strategy_params: dict[str, Any]
    features: str
    feature_dims: int
    feature_normalization: str
    backend: str
    backend_version: str
    train_seconds: float
    total_seconds: float
    epochs: int
    train_samples: int
    accuracy: AccuracyFigures
    current: bool
    note: str
    operation: str = ""  # lineage: add, update, remove, rename, merge, erase, rollback, import
    arguments: dict[str, Any] = field(default_factory=dict)
    open_set: dict[str, Any] = field(default_factory=dict)  # OpenSetInfo fields; {} = none stored
    confusable: list[dict[str, Any]] = field(default_factory=list)  # new_class, existing, share, when

    @classmethod
    def from_proto(cls, m: pb.VersionInfo) -> VersionInfo:
        from google.protobuf.json_format import MessageToDict

        return _by_name(
            cls,
            m,
            created_at=_time(m.created_at),
            class_names=list(m.class_names),
            new_classes=list(m.new_classes),
            strategy_params=_whole_numbers(MessageToDict(m.strategy_params)),
            accuracy=AccuracyFigures.from_proto(m.accuracy),
            arguments=json.loads(m.arguments_json) if m.arguments_json else {},
            open_set=MessageToDict(m.open_set, preserving_proto_field_name=True)
            if m.HasField("open_set")
            else {},
            confusable=[MessageToDict(c, preserving_proto_field_name=True) for c in m.confusable],
        )

    def to_dict(self) -> dict[str, Any]:
        return _dict_with_time(self, "created_at")


@dataclass
class Progress:
    """One AddClass progress message; ``version`` is set on the last one (stage "committed")."""

    stage: str  # queued, extracting, training, evaluating, committed
    job_id: str
    queue_position: int = 0
    images_done: int = 0
    images_total: int = 0
    epoch: int = 0
    epochs: int = 0
    loss: float = 0.0
    message: str = ""
    version: VersionInfo | None = None
    forgetting: list[tuple[str, float, float]] = field(default_factory=list)  # (class, before, after)
    # class -> (held-out samples, how many the change's classes took): what the "class" rule judges
    taken: dict[str, tuple[int, int]] = field(default_factory=dict)
    skipped: list[str] = field(default_factory=list)  # unreadable images skipped (skip_unreadable), why

    @classmethod
    def from_proto(cls, m: pb.AddClassProgress) -> Progress:
        return _by_name(
            cls,
            m,
            stage=STAGE_NAMES.get(m.stage, "unknown"),
            version=VersionInfo.from_proto(m.version) if m.HasField("version") else None,
            forgetting=[(f.label, f.before, f.after) for f in m.forgetting],
            taken={f.label: (f.samples, f.taken) for f in m.forgetting},
            skipped=[p.reason for p in m.images_skipped],
        )


@dataclass
class ClassMetrics:
    label: str
    samples: int
    correct: int
    accuracy: float
    precision: float
    recall: float
    unknown: int = 0  # open set: samples of this class answered "unknown"


@dataclass
class TaskMetrics:
    task_index: int
    classes: list[str]
    samples: int
    accuracy: float


@dataclass
class Evaluation:
    model_id: str
    model_version: int
    samples: int
    correct: int
    accuracy: float
    per_class: list[ClassMetrics]
    labels: list[str]
    confusion_matrix: list[list[int]]  # rows = true, columns = predicted, in ``labels`` order
    per_task: list[TaskMetrics]
    images_without_hand: int
    unknown: int = 0  # answered "unknown": never correct
    confusion_unknown: list[int] = field(default_factory=list)  # per true class (``labels`` order)
    closed_set_correct: int = 0  # correct by the closest class alone
    closed_set_accuracy: float = 0.0
    sample_knownness: list[float] = field(default_factory=list)
    sample_labels: list[int] = field(default_factory=list)  # true class per sample, into ``labels``
    unknown_threshold: float | None = None  # None: nothing was called unknown

    @classmethod
    def from_proto(cls, m: pb.EvaluateResponse) -> Evaluation:
        n = len(m.confusion_labels)
        flat = list(m.confusion_matrix)
        return _by_name(
            cls,
            m,
            per_class=[
                ClassMetrics(c.label, c.samples, c.correct, c.accuracy, c.precision, c.recall, c.unknown)
                for c in m.per_class
            ],
            labels=list(m.confusion_labels),
            confusion_matrix=[flat[i * n : (i + 1) * n] for i in range(n)],
            per_task=[TaskMetrics(t.task_index, list(t.classes), t.samples, t.accuracy) for t in m.per_task],
            confusion_unknown=list(m.confusion_unknown),
            sample_knownness=list(m.sample_knownness),
            sample_labels=list(m.sample_labels),
            unknown_threshold=m.unknown_threshold if m.HasField("unknown_threshold") else None,
        )


@dataclass
class ModelInfo:
    model_id: str
    current_version: int
    num_versions: int
    class_names: list[str]
    strategy: str
    backend: str
    updated_at: datetime | None
    pending_jobs: int

    @classmethod
    def from_proto(cls, m: pb.ModelInfo) -> ModelInfo:
        return _by_name(cls, m, class_names=list(m.class_names), updated_at=_time(m.updated_at))

    def to_dict(self) -> dict[str, Any]:
        return _dict_with_time(self, "updated_at")


@dataclass
class ClassInfo:
    name: str
    task_index: int
    exemplars: int


JOB_STATES = {v: k.lower() for k, v in pb.JobInfo.State.items()}


@dataclass
class JobInfo:
    """A job as the registry's job table has it (any replica answers for every replica's jobs)."""

    job_id: str
    model_id: str
    operation: str
    replica: str
    state: str  # queued, running, committed, validated, failed, cancelled
    reason: str
    version: int
    seq: int
    created_at: datetime | None
    started_at: datetime | None
    finished_at: datetime | None
    heartbeat_at: datetime | None

    @classmethod
    def from_proto(cls, m: pb.JobInfo) -> JobInfo:
        times = {t: _time(getattr(m, t)) for t in ("created_at", "started_at", "finished_at", "heartbeat_at")}
        return _by_name(cls, m, state=JOB_STATES.get(m.state, "state_unspecified"), **times)
