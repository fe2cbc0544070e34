import datetime

from google.protobuf import struct_pb2 as _struct_pb2
from google.protobuf import timestamp_pb2 as _timestamp_pb2
from google.protobuf.internal import containers as _containers
from google.protobuf.internal import enum_type_wrapper as _enum_type_wrapper
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class LandmarkArray(_message.Message):
    __slots__ = ("dims", "values")
    DIMS_FIELD_NUMBER: _ClassVar[int]
    VALUES_FIELD_NUMBER: _ClassVar[int]
    dims: int
    values: _containers.RepeatedScalarFieldContainer[float]
    def __init__(self, dims: _Optional[int] = ..., values: _Optional[_Iterable[float]] = ...) -> None: ...

class ImageInput(_message.Message):
    __slots__ = ("data", "name")
    DATA_FIELD_NUMBER: _ClassVar[int]
    NAME_FIELD_NUMBER: _ClassVar[int]
    data: bytes
    name: str
    def __init__(self, data: _Optional[bytes] = ..., name: _Optional[str] = ...) -> None: ...

class PredictRequest(_message.Message):
    __slots__ = ("model_id", "version", "images", "landmarks", "top_k", "unknown_threshold", "strict")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    STRICT_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    images: _containers.RepeatedCompositeFieldContainer[ImageInput]
    landmarks: LandmarkArray
    top_k: int
    unknown_threshold: float
    strict: bool
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., images: _Optional[_Iterable[_Union[ImageInput, _Mapping]]] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., top_k: _Optional[int] = ..., unknown_threshold: _Optional[float] = ..., strict: _Optional[bool] = ...) -> None: ...

class ImageProblem(_message.Message):
    __slots__ = ("input_index", "reason")
    INPUT_INDEX_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    input_index: int
    reason: str
    def __init__(self, input_index: _Optional[int] = ..., reason: _Optional[str] = ...) -> None: ...

class ClassScore(_message.Message):
    __slots__ = ("label", "score")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    label: str
    score: float
    def __init__(self, label: _Optional[str] = ..., score: _Optional[float] = ...) -> None: ...

class BoundingBox(_message.Message):
    __slots__ = ("x_min", "y_min", "x_max", "y_max")
    X_MIN_FIELD_NUMBER: _ClassVar[int]
    Y_MIN_FIELD_NUMBER: _ClassVar[int]
    X_MAX_FIELD_NUMBER: _ClassVar[int]
    Y_MAX_FIELD_NUMBER: _ClassVar[int]
    x_min: float
    y_min: float
    x_max: float
    y_max: float
    def __init__(self, x_min: _Optional[float] = ..., y_min: _Optional[float] = ..., x_max: _Optional[float] = ..., y_max: _Optional[float] = ...) -> None: ...

class HandPrediction(_message.Message):
    __slots__ = ("input_index", "label", "score", "top_k", "landmarks", "world_landmarks", "handedness", "handedness_score", "bbox", "detection_score", "raw_label", "smoothed_frames", "unknown", "knownness", "unknown_threshold")
    INPUT_INDEX_FIELD_NUMBER: _ClassVar[int]
    LABEL_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    WORLD_LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    HANDEDNESS_FIELD_NUMBER: _ClassVar[int]
    HANDEDNESS_SCORE_FIELD_NUMBER: _ClassVar[int]
    BBOX_FIELD_NUMBER: _ClassVar[int]
    DETECTION_SCORE_FIELD_NUMBER: _ClassVar[int]
    RAW_LABEL_FIELD_NUMBER: _ClassVar[int]
    SMOOTHED_FRAMES_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_FIELD_NUMBER: _ClassVar[int]
    KNOWNNESS_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    input_index: int
    label: str
    score: float
    top_k: _containers.RepeatedCompositeFieldContainer[ClassScore]
    landmarks: LandmarkArray
    world_landmarks: LandmarkArray
    handedness: str
    handedness_score: float
    bbox: BoundingBox
    detection_score: float
    raw_label: str
    smoothed_frames: int
    unknown: bool
    knownness: float
    unknown_threshold: float
    def __init__(self, input_index: _Optional[int] = ..., label: _Optional[str] = ..., score: _Optional[float] = ..., top_k: _Optional[_Iterable[_Union[ClassScore, _Mapping]]] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., world_landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., handedness: _Optional[str] = ..., handedness_score: _Optional[float] = ..., bbox: _Optional[_Union[BoundingBox, _Mapping]] = ..., detection_score: _Optional[float] = ..., raw_label: _Optional[str] = ..., smoothed_frames: _Optional[int] = ..., unknown: _Optional[bool] = ..., knownness: _Optional[float] = ..., unknown_threshold: _Optional[float] = ...) -> None: ...

class PredictResponse(_message.Message):
    __slots__ = ("model_id", "model_version", "hands", "images_without_hand", "backend", "images_unreadable")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    IMAGES_WITHOUT_HAND_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    IMAGES_UNREADABLE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    model_version: int
    hands: _containers.RepeatedCompositeFieldContainer[HandPrediction]
    images_without_hand: _containers.RepeatedScalarFieldContainer[int]
    backend: str
    images_unreadable: _containers.RepeatedCompositeFieldContainer[ImageProblem]
    def __init__(self, model_id: _Optional[str] = ..., model_version: _Optional[int] = ..., hands: _Optional[_Iterable[_Union[HandPrediction, _Mapping]]] = ..., images_without_hand: _Optional[_Iterable[int]] = ..., backend: _Optional[str] = ..., images_unreadable: _Optional[_Iterable[_Union[ImageProblem, _Mapping]]] = ...) -> None: ...

class StreamConfig(_message.Message):
    __slots__ = ("model_id", "version", "smoothing_window", "top_k", "skip_bad_frames", "unknown_threshold", "hold_frames")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SMOOTHING_WINDOW_FIELD_NUMBER: _ClassVar[int]
    TOP_K_FIELD_NUMBER: _ClassVar[int]
    SKIP_BAD_FRAMES_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    HOLD_FRAMES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    smoothing_window: int
    top_k: int
    skip_bad_frames: bool
    unknown_threshold: float
    hold_frames: int
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., smoothing_window: _Optional[int] = ..., top_k: _Optional[int] = ..., skip_bad_frames: _Optional[bool] = ..., unknown_threshold: _Optional[float] = ..., hold_frames: _Optional[int] = ...) -> None: ...

class VideoFrame(_message.Message):
    __slots__ = ("image", "landmarks", "timestamp_ms")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_MS_FIELD_NUMBER: _ClassVar[int]
    image: bytes
    landmarks: LandmarkArray
    timestamp_ms: int
    def __init__(self, image: _Optional[bytes] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., timestamp_ms: _Optional[int] = ...) -> None: ...

class StreamPredictRequest(_message.Message):
    __slots__ = ("config", "frame")
    CONFIG_FIELD_NUMBER: _ClassVar[int]
    FRAME_FIELD_NUMBER: _ClassVar[int]
    config: StreamConfig
    frame: VideoFrame
    def __init__(self, config: _Optional[_Union[StreamConfig, _Mapping]] = ..., frame: _Optional[_Union[VideoFrame, _Mapping]] = ...) -> None: ...

class StreamPredictResponse(_message.Message):
    __slots__ = ("frame_index", "timestamp_ms", "model_version", "hands", "error")
    FRAME_INDEX_FIELD_NUMBER: _ClassVar[int]
    TIMESTAMP_MS_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    HANDS_FIELD_NUMBER: _ClassVar[int]
    ERROR_FIELD_NUMBER: _ClassVar[int]
    frame_index: int
    timestamp_ms: int
    model_version: int
    hands: _containers.RepeatedCompositeFieldContainer[HandPrediction]
    error: str
    def __init__(self, frame_index: _Optional[int] = ..., timestamp_ms: _Optional[int] = ..., model_version: _Optional[int] = ..., hands: _Optional[_Iterable[_Union[HandPrediction, _Mapping]]] = ..., error: _Optional[str] = ...) -> None: ...

class ClassSamples(_message.Message):
    __slots__ = ("name", "images", "landmarks", "subject")
    NAME_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    SUBJECT_FIELD_NUMBER: _ClassVar[int]
    name: str
    images: _containers.RepeatedCompositeFieldContainer[ImageInput]
    landmarks: LandmarkArray
    subject: str
    def __init__(self, name: _Optional[str] = ..., images: _Optional[_Iterable[_Union[ImageInput, _Mapping]]] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., subject: _Optional[str] = ...) -> None: ...

class AddClassRequest(_message.Message):
    __slots__ = ("model_id", "classes", "base_model_id", "base_version", "holdout_fraction", "note", "max_forgetting_points", "validate_only", "forgetting_rule", "skip_unreadable")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    BASE_MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    BASE_VERSION_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_FRACTION_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    MAX_FORGETTING_POINTS_FIELD_NUMBER: _ClassVar[int]
    VALIDATE_ONLY_FIELD_NUMBER: _ClassVar[int]
    FORGETTING_RULE_FIELD_NUMBER: _ClassVar[int]
    SKIP_UNREADABLE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    classes: _containers.RepeatedCompositeFieldContainer[ClassSamples]
    base_model_id: str
    base_version: int
    holdout_fraction: float
    note: str
    max_forgetting_points: float
    validate_only: bool
    forgetting_rule: str
    skip_unreadable: bool
    def __init__(self, model_id: _Optional[str] = ..., classes: _Optional[_Iterable[_Union[ClassSamples, _Mapping]]] = ..., base_model_id: _Optional[str] = ..., base_version: _Optional[int] = ..., holdout_fraction: _Optional[float] = ..., note: _Optional[str] = ..., max_forgetting_points: _Optional[float] = ..., validate_only: _Optional[bool] = ..., forgetting_rule: _Optional[str] = ..., skip_unreadable: _Optional[bool] = ...) -> None: ...

class ClassForgetting(_message.Message):
    __slots__ = ("label", "before", "after", "samples", "taken")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    BEFORE_FIELD_NUMBER: _ClassVar[int]
    AFTER_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    TAKEN_FIELD_NUMBER: _ClassVar[int]
    label: str
    before: float
    after: float
    samples: int
    taken: int
    def __init__(self, label: _Optional[str] = ..., before: _Optional[float] = ..., after: _Optional[float] = ..., samples: _Optional[int] = ..., taken: _Optional[int] = ...) -> None: ...

class AddClassProgress(_message.Message):
    __slots__ = ("stage", "job_id", "queue_position", "images_done", "images_total", "epoch", "epochs", "loss", "message", "version", "forgetting", "images_skipped")
    class Stage(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        STAGE_UNSPECIFIED: _ClassVar[AddClassProgress.Stage]
        QUEUED: _ClassVar[AddClassProgress.Stage]
        EXTRACTING: _ClassVar[AddClassProgress.Stage]
        TRAINING: _ClassVar[AddClassProgress.Stage]
        EVALUATING: _ClassVar[AddClassProgress.Stage]
        COMMITTED: _ClassVar[AddClassProgress.Stage]
        VALIDATED: _ClassVar[AddClassProgress.Stage]
    STAGE_UNSPECIFIED: AddClassProgress.Stage
    QUEUED: AddClassProgress.Stage
    EXTRACTING: AddClassProgress.Stage
    TRAINING: AddClassProgress.Stage
    EVALUATING: AddClassProgress.Stage
    COMMITTED: AddClassProgress.Stage
    VALIDATED: AddClassProgress.Stage
    STAGE_FIELD_NUMBER: _ClassVar[int]
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    QUEUE_POSITION_FIELD_NUMBER: _ClassVar[int]
    IMAGES_DONE_FIELD_NUMBER: _ClassVar[int]
    IMAGES_TOTAL_FIELD_NUMBER: _ClassVar[int]
    EPOCH_FIELD_NUMBER: _ClassVar[int]
    EPOCHS_FIELD_NUMBER: _ClassVar[int]
    LOSS_FIELD_NUMBER: _ClassVar[int]
    MESSAGE_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    FORGETTING_FIELD_NUMBER: _ClassVar[int]
    IMAGES_SKIPPED_FIELD_NUMBER: _ClassVar[int]
    stage: AddClassProgress.Stage
    job_id: str
    queue_position: int
    images_done: int
    images_total: int
    epoch: int
    epochs: int
    loss: float
    message: str
    version: VersionInfo
    forgetting: _containers.RepeatedCompositeFieldContainer[ClassForgetting]
    images_skipped: _containers.RepeatedCompositeFieldContainer[ImageProblem]
    def __init__(self, stage: _Optional[_Union[AddClassProgress.Stage, str]] = ..., job_id: _Optional[str] = ..., queue_position: _Optional[int] = ..., images_done: _Optional[int] = ..., images_total: _Optional[int] = ..., epoch: _Optional[int] = ..., epochs: _Optional[int] = ..., loss: _Optional[float] = ..., message: _Optional[str] = ..., version: _Optional[_Union[VersionInfo, _Mapping]] = ..., forgetting: _Optional[_Iterable[_Union[ClassForgetting, _Mapping]]] = ..., images_skipped: _Optional[_Iterable[_Union[ImageProblem, _Mapping]]] = ...) -> None: ...

class UpdateClassRequest(_message.Message):
    __slots__ = ("model_id", "samples", "holdout_fraction", "note", "max_forgetting_points", "validate_only", "forgetting_rule", "skip_unreadable")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_FRACTION_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    MAX_FORGETTING_POINTS_FIELD_NUMBER: _ClassVar[int]
    VALIDATE_ONLY_FIELD_NUMBER: _ClassVar[int]
    FORGETTING_RULE_FIELD_NUMBER: _ClassVar[int]
    SKIP_UNREADABLE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    samples: ClassSamples
    holdout_fraction: float
    note: str
    max_forgetting_points: float
    validate_only: bool
    forgetting_rule: str
    skip_unreadable: bool
    def __init__(self, model_id: _Optional[str] = ..., samples: _Optional[_Union[ClassSamples, _Mapping]] = ..., holdout_fraction: _Optional[float] = ..., note: _Optional[str] = ..., max_forgetting_points: _Optional[float] = ..., validate_only: _Optional[bool] = ..., forgetting_rule: _Optional[str] = ..., skip_unreadable: _Optional[bool] = ...) -> None: ...

class RemoveClassRequest(_message.Message):
    __slots__ = ("model_id", "class_name", "note")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    class_name: str
    note: str
    def __init__(self, model_id: _Optional[str] = ..., class_name: _Optional[str] = ..., note: _Optional[str] = ...) -> None: ...

class RenameClassRequest(_message.Message):
    __slots__ = ("model_id", "class_name", "new_name", "note")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAME_FIELD_NUMBER: _ClassVar[int]
    NEW_NAME_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    class_name: str
    new_name: str
    note: str
    def __init__(self, model_id: _Optional[str] = ..., class_name: _Optional[str] = ..., new_name: _Optional[str] = ..., note: _Optional[str] = ...) -> None: ...

class MergeClassesRequest(_message.Message):
    __slots__ = ("model_id", "class_names", "into", "note")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAMES_FIELD_NUMBER: _ClassVar[int]
    INTO_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    class_names: _containers.RepeatedScalarFieldContainer[str]
    into: str
    note: str
    def __init__(self, model_id: _Optional[str] = ..., class_names: _Optional[_Iterable[str]] = ..., into: _Optional[str] = ..., note: _Optional[str] = ...) -> None: ...

class EraseSubjectRequest(_message.Message):
    __slots__ = ("model_id", "subject")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    SUBJECT_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    subject: str
    def __init__(self, model_id: _Optional[str] = ..., subject: _Optional[str] = ...) -> None: ...

class EraseSubjectResponse(_message.Message):
    __slots__ = ("version", "exemplars_removed", "holdout_removed", "rewritten_versions", "deleted_versions", "deleted_files", "removed_classes")
    VERSION_FIELD_NUMBER: _ClassVar[int]
    EXEMPLARS_REMOVED_FIELD_NUMBER: _ClassVar[int]
    HOLDOUT_REMOVED_FIELD_NUMBER: _ClassVar[int]
    REWRITTEN_VERSIONS_FIELD_NUMBER: _ClassVar[int]
    DELETED_VERSIONS_FIELD_NUMBER: _ClassVar[int]
    DELETED_FILES_FIELD_NUMBER: _ClassVar[int]
    REMOVED_CLASSES_FIELD_NUMBER: _ClassVar[int]
    version: VersionInfo
    exemplars_removed: int
    holdout_removed: int
    rewritten_versions: _containers.RepeatedScalarFieldContainer[int]
    deleted_versions: _containers.RepeatedScalarFieldContainer[int]
    deleted_files: int
    removed_classes: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, version: _Optional[_Union[VersionInfo, _Mapping]] = ..., exemplars_removed: _Optional[int] = ..., holdout_removed: _Optional[int] = ..., rewritten_versions: _Optional[_Iterable[int]] = ..., deleted_versions: _Optional[_Iterable[int]] = ..., deleted_files: _Optional[int] = ..., removed_classes: _Optional[_Iterable[str]] = ...) -> None: ...

class DeleteModelRequest(_message.Message):
    __slots__ = ("model_id", "confirm")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CONFIRM_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    confirm: str
    def __init__(self, model_id: _Optional[str] = ..., confirm: _Optional[str] = ...) -> None: ...

class DeleteModelResponse(_message.Message):
    __slots__ = ("model_id", "deleted_versions", "deleted_files", "deleted_jobs")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    DELETED_VERSIONS_FIELD_NUMBER: _ClassVar[int]
    DELETED_FILES_FIELD_NUMBER: _ClassVar[int]
    DELETED_JOBS_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    deleted_versions: int
    deleted_files: int
    deleted_jobs: int
    def __init__(self, model_id: _Optional[str] = ..., deleted_versions: _Optional[int] = ..., deleted_files: _Optional[int] = ..., deleted_jobs: _Optional[int] = ...) -> None: ...

class LabelledSamples(_message.Message):
    __slots__ = ("label", "images", "landmarks")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    label: str
    images: _containers.RepeatedCompositeFieldContainer[ImageInput]
    landmarks: LandmarkArray
    def __init__(self, label: _Optional[str] = ..., images: _Optional[_Iterable[_Union[ImageInput, _Mapping]]] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ...) -> None: ...

class EvaluateRequest(_message.Message):
    __slots__ = ("model_id", "version", "samples")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    samples: _containers.RepeatedCompositeFieldContainer[LabelledSamples]
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., samples: _Optional[_Iterable[_Union[LabelledSamples, _Mapping]]] = ...) -> None: ...

class ClassMetrics(_message.Message):
    __slots__ = ("label", "samples", "correct", "accuracy", "precision", "recall", "unknown", "closed_set_correct")
    LABEL_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    CORRECT_FIELD_NUMBER: _ClassVar[int]
    ACCURACY_FIELD_NUMBER: _ClassVar[int]
    PRECISION_FIELD_NUMBER: _ClassVar[int]
    RECALL_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_FIELD_NUMBER: _ClassVar[int]
    CLOSED_SET_CORRECT_FIELD_NUMBER: _ClassVar[int]
    label: str
    samples: int
    correct: int
    accuracy: float
    precision: float
    recall: float
    unknown: int
    closed_set_correct: int
    def __init__(self, label: _Optional[str] = ..., samples: _Optional[int] = ..., correct: _Optional[int] = ..., accuracy: _Optional[float] = ..., precision: _Optional[float] = ..., recall: _Optional[float] = ..., unknown: _Optional[int] = ..., closed_set_correct: _Optional[int] = ...) -> None: ...

class TaskMetrics(_message.Message):
    __slots__ = ("task_index", "classes", "samples", "accuracy")
    TASK_INDEX_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    ACCURACY_FIELD_NUMBER: _ClassVar[int]
    task_index: int
    classes: _containers.RepeatedScalarFieldContainer[str]
    samples: int
    accuracy: float
    def __init__(self, task_index: _Optional[int] = ..., classes: _Optional[_Iterable[str]] = ..., samples: _Optional[int] = ..., accuracy: _Optional[float] = ...) -> None: ...

class EvaluateResponse(_message.Message):
    __slots__ = ("model_id", "model_version", "samples", "correct", "accuracy", "per_class", "confusion_labels", "confusion_matrix", "per_task", "images_without_hand", "unknown", "confusion_unknown", "closed_set_correct", "closed_set_accuracy", "sample_knownness", "sample_labels", "unknown_threshold")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    CORRECT_FIELD_NUMBER: _ClassVar[int]
    ACCURACY_FIELD_NUMBER: _ClassVar[int]
    PER_CLASS_FIELD_NUMBER: _ClassVar[int]
    CONFUSION_LABELS_FIELD_NUMBER: _ClassVar[int]
    CONFUSION_MATRIX_FIELD_NUMBER: _ClassVar[int]
    PER_TASK_FIELD_NUMBER: _ClassVar[int]
    IMAGES_WITHOUT_HAND_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_FIELD_NUMBER: _ClassVar[int]
    CONFUSION_UNKNOWN_FIELD_NUMBER: _ClassVar[int]
    CLOSED_SET_CORRECT_FIELD_NUMBER: _ClassVar[int]
    CLOSED_SET_ACCURACY_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_KNOWNNESS_FIELD_NUMBER: _ClassVar[int]
    SAMPLE_LABELS_FIELD_NUMBER: _ClassVar[int]
    UNKNOWN_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    model_version: int
    samples: int
    correct: int
    accuracy: float
    per_class: _containers.RepeatedCompositeFieldContainer[ClassMetrics]
    confusion_labels: _containers.RepeatedScalarFieldContainer[str]
    confusion_matrix: _containers.RepeatedScalarFieldContainer[int]
    per_task: _containers.RepeatedCompositeFieldContainer[TaskMetrics]
    images_without_hand: int
    unknown: int
    confusion_unknown: _containers.RepeatedScalarFieldContainer[int]
    closed_set_correct: int
    closed_set_accuracy: float
    sample_knownness: _containers.RepeatedScalarFieldContainer[float]
    sample_labels: _containers.RepeatedScalarFieldContainer[int]
    unknown_threshold: float
    def __init__(self, model_id: _Optional[str] = ..., model_version: _Optional[int] = ..., samples: _Optional[int] = ..., correct: _Optional[int] = ..., accuracy: _Optional[float] = ..., per_class: _Optional[_Iterable[_Union[ClassMetrics, _Mapping]]] = ..., confusion_labels: _Optional[_Iterable[str]] = ..., confusion_matrix: _Optional[_Iterable[int]] = ..., per_task: _Optional[_Iterable[_Union[TaskMetrics, _Mapping]]] = ..., images_without_hand: _Optional[int] = ..., unknown: _Optional[int] = ..., confusion_unknown: _Optional[_Iterable[int]] = ..., closed_set_correct: _Optional[int] = ..., closed_set_accuracy: _Optional[float] = ..., sample_knownness: _Optional[_Iterable[float]] = ..., sample_labels: _Optional[_Iterable[int]] = ..., unknown_threshold: _Optional[float] = ...) -> None: ...

class AccuracyFigures(_message.Message):
    __slots__ = ("overall", "new_classes", "old_classes", "per_class", "samples", "has_overall", "has_new_classes", "has_old_classes")
    class PerClassEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    OVERALL_FIELD_NUMBER: _ClassVar[int]
    NEW_CLASSES_FIELD_NUMBER: _ClassVar[int]
    OLD_CLASSES_FIELD_NUMBER: _ClassVar[int]
    PER_CLASS_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    HAS_OVERALL_FIELD_NUMBER: _ClassVar[int]
    HAS_NEW_CLASSES_FIELD_NUMBER: _ClassVar[int]
    HAS_OLD_CLASSES_FIELD_NUMBER: _ClassVar[int]
    overall: float
    new_classes: float
    old_classes: float
    per_class: _containers.ScalarMap[str, float]
    samples: int
    has_overall: bool
    has_new_classes: bool
    has_old_classes: bool
    def __init__(self, overall: _Optional[float] = ..., new_classes: _Optional[float] = ..., old_classes: _Optional[float] = ..., per_class: _Optional[_Mapping[str, float]] = ..., samples: _Optional[int] = ..., has_overall: _Optional[bool] = ..., has_new_classes: _Optional[bool] = ..., has_old_classes: _Optional[bool] = ...) -> None: ...

class VersionInfo(_message.Message):
    __slots__ = ("model_id", "version", "kind", "parent_version", "parent_model_id", "created_at", "content_hash", "size_bytes", "class_names", "new_classes", "num_tasks", "strategy", "strategy_params", "features", "feature_dims", "feature_normalization", "backend", "backend_version", "train_seconds", "total_seconds", "epochs", "train_samples", "accuracy", "current", "note", "operation", "arguments_json", "open_set", "confusable")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    PARENT_VERSION_FIELD_NUMBER: _ClassVar[int]
    PARENT_MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    CONTENT_HASH_FIELD_NUMBER: _ClassVar[int]
    SIZE_BYTES_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAMES_FIELD_NUMBER: _ClassVar[int]
    NEW_CLASSES_FIELD_NUMBER: _ClassVar[int]
    NUM_TASKS_FIELD_NUMBER: _ClassVar[int]
    STRATEGY_FIELD_NUMBER: _ClassVar[int]
    STRATEGY_PARAMS_FIELD_NUMBER: _ClassVar[int]
    FEATURES_FIELD_NUMBER: _ClassVar[int]
    FEATURE_DIMS_FIELD_NUMBER: _ClassVar[int]
    FEATURE_NORMALIZATION_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    BACKEND_VERSION_FIELD_NUMBER: _ClassVar[int]
    TRAIN_SECONDS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_SECONDS_FIELD_NUMBER: _ClassVar[int]
    EPOCHS_FIELD_NUMBER: _ClassVar[int]
    TRAIN_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    ACCURACY_FIELD_NUMBER: _ClassVar[int]
    CURRENT_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    OPERATION_FIELD_NUMBER: _ClassVar[int]
    ARGUMENTS_JSON_FIELD_NUMBER: _ClassVar[int]
    OPEN_SET_FIELD_NUMBER: _ClassVar[int]
    CONFUSABLE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    kind: str
    parent_version: int
    parent_model_id: str
    created_at: _timestamp_pb2.Timestamp
    content_hash: str
    size_bytes: int
    class_names: _containers.RepeatedScalarFieldContainer[str]
    new_classes: _containers.RepeatedScalarFieldContainer[str]
    num_tasks: int
    strategy: str
    strategy_params: _struct_pb2.Struct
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
    operation: str
    arguments_json: str
    open_set: OpenSetInfo
    confusable: _containers.RepeatedCompositeFieldContainer[Confusable]
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., kind: _Optional[str] = ..., parent_version: _Optional[int] = ..., parent_model_id: _Optional[str] = ..., created_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., content_hash: _Optional[str] = ..., size_bytes: _Optional[int] = ..., class_names: _Optional[_Iterable[str]] = ..., new_classes: _Optional[_Iterable[str]] = ..., num_tasks: _Optional[int] = ..., strategy: _Optional[str] = ..., strategy_params: _Optional[_Union[_struct_pb2.Struct, _Mapping]] = ..., features: _Optional[str] = ..., feature_dims: _Optional[int] = ..., feature_normalization: _Optional[str] = ..., backend: _Optional[str] = ..., backend_version: _Optional[str] = ..., train_seconds: _Optional[float] = ..., total_seconds: _Optional[float] = ..., epochs: _Optional[int] = ..., train_samples: _Optional[int] = ..., accuracy: _Optional[_Union[AccuracyFigures, _Mapping]] = ..., current: _Optional[bool] = ..., note: _Optional[str] = ..., operation: _Optional[str] = ..., arguments_json: _Optional[str] = ..., open_set: _Optional[_Union[OpenSetInfo, _Mapping]] = ..., confusable: _Optional[_Iterable[_Union[Confusable, _Mapping]]] = ...) -> None: ...

class OpenSetInfo(_message.Message):
    __slots__ = ("enabled", "score", "threshold", "target_tpr", "accepted", "samples", "source", "has_threshold", "own_rejected", "has_own_rejected", "prior_threshold", "temperature", "description")
    ENABLED_FIELD_NUMBER: _ClassVar[int]
    SCORE_FIELD_NUMBER: _ClassVar[int]
    THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    TARGET_TPR_FIELD_NUMBER: _ClassVar[int]
    ACCEPTED_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SOURCE_FIELD_NUMBER: _ClassVar[int]
    HAS_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    OWN_REJECTED_FIELD_NUMBER: _ClassVar[int]
    HAS_OWN_REJECTED_FIELD_NUMBER: _ClassVar[int]
    PRIOR_THRESHOLD_FIELD_NUMBER: _ClassVar[int]
    TEMPERATURE_FIELD_NUMBER: _ClassVar[int]
    DESCRIPTION_FIELD_NUMBER: _ClassVar[int]
    enabled: bool
    score: str
    threshold: float
    target_tpr: float
    accepted: float
    samples: int
    source: str
    has_threshold: bool
    own_rejected: float
    has_own_rejected: bool
    prior_threshold: float
    temperature: float
    description: str
    def __init__(self, enabled: _Optional[bool] = ..., score: _Optional[str] = ..., threshold: _Optional[float] = ..., target_tpr: _Optional[float] = ..., accepted: _Optional[float] = ..., samples: _Optional[int] = ..., source: _Optional[str] = ..., has_threshold: _Optional[bool] = ..., own_rejected: _Optional[float] = ..., has_own_rejected: _Optional[bool] = ..., prior_threshold: _Optional[float] = ..., temperature: _Optional[float] = ..., description: _Optional[str] = ...) -> None: ...

class Confusable(_message.Message):
    __slots__ = ("new_class", "existing", "share", "when")
    NEW_CLASS_FIELD_NUMBER: _ClassVar[int]
    EXISTING_FIELD_NUMBER: _ClassVar[int]
    SHARE_FIELD_NUMBER: _ClassVar[int]
    WHEN_FIELD_NUMBER: _ClassVar[int]
    new_class: str
    existing: str
    share: float
    when: str
    def __init__(self, new_class: _Optional[str] = ..., existing: _Optional[str] = ..., share: _Optional[float] = ..., when: _Optional[str] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("model_id", "current_version", "num_versions", "class_names", "strategy", "backend", "updated_at", "pending_jobs")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    CURRENT_VERSION_FIELD_NUMBER: _ClassVar[int]
    NUM_VERSIONS_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAMES_FIELD_NUMBER: _ClassVar[int]
    STRATEGY_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    UPDATED_AT_FIELD_NUMBER: _ClassVar[int]
    PENDING_JOBS_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    current_version: int
    num_versions: int
    class_names: _containers.RepeatedScalarFieldContainer[str]
    strategy: str
    backend: str
    updated_at: _timestamp_pb2.Timestamp
    pending_jobs: int
    def __init__(self, model_id: _Optional[str] = ..., current_version: _Optional[int] = ..., num_versions: _Optional[int] = ..., class_names: _Optional[_Iterable[str]] = ..., strategy: _Optional[str] = ..., backend: _Optional[str] = ..., updated_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., pending_jobs: _Optional[int] = ...) -> None: ...

class ListModelsRequest(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...

class ListVersionsRequest(_message.Message):
    __slots__ = ("model_id",)
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    def __init__(self, model_id: _Optional[str] = ...) -> None: ...

class ListVersionsResponse(_message.Message):
    __slots__ = ("versions",)
    VERSIONS_FIELD_NUMBER: _ClassVar[int]
    versions: _containers.RepeatedCompositeFieldContainer[VersionInfo]
    def __init__(self, versions: _Optional[_Iterable[_Union[VersionInfo, _Mapping]]] = ...) -> None: ...

class GetVersionRequest(_message.Message):
    __slots__ = ("model_id", "version")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ...) -> None: ...

class RollbackRequest(_message.Message):
    __slots__ = ("model_id", "version", "note")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    NOTE_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    note: str
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., note: _Optional[str] = ...) -> None: ...

class ListClassesRequest(_message.Message):
    __slots__ = ("model_id", "version")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ...) -> None: ...

class ClassInfo(_message.Message):
    __slots__ = ("name", "task_index", "exemplars")
    NAME_FIELD_NUMBER: _ClassVar[int]
    TASK_INDEX_FIELD_NUMBER: _ClassVar[int]
    EXEMPLARS_FIELD_NUMBER: _ClassVar[int]
    name: str
    task_index: int
    exemplars: int
    def __init__(self, name: _Optional[str] = ..., task_index: _Optional[int] = ..., exemplars: _Optional[int] = ...) -> None: ...

class ListClassesResponse(_message.Message):
    __slots__ = ("model_id", "model_version", "classes")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    model_version: int
    classes: _containers.RepeatedCompositeFieldContainer[ClassInfo]
    def __init__(self, model_id: _Optional[str] = ..., model_version: _Optional[int] = ..., classes: _Optional[_Iterable[_Union[ClassInfo, _Mapping]]] = ...) -> None: ...

class GetJobRequest(_message.Message):
    __slots__ = ("model_id", "job_id")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    job_id: str
    def __init__(self, model_id: _Optional[str] = ..., job_id: _Optional[str] = ...) -> None: ...

class ListJobsRequest(_message.Message):
    __slots__ = ("model_id", "limit")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    limit: int
    def __init__(self, model_id: _Optional[str] = ..., limit: _Optional[int] = ...) -> None: ...

class JobInfo(_message.Message):
    __slots__ = ("job_id", "model_id", "operation", "replica", "state", "reason", "version", "seq", "created_at", "started_at", "finished_at", "heartbeat_at")
    class State(int, metaclass=_enum_type_wrapper.EnumTypeWrapper):
        __slots__ = ()
        STATE_UNSPECIFIED: _ClassVar[JobInfo.State]
        QUEUED: _ClassVar[JobInfo.State]
        RUNNING: _ClassVar[JobInfo.State]
        COMMITTED: _ClassVar[JobInfo.State]
        VALIDATED: _ClassVar[JobInfo.State]
        FAILED: _ClassVar[JobInfo.State]
        CANCELLED: _ClassVar[JobInfo.State]
    STATE_UNSPECIFIED: JobInfo.State
    QUEUED: JobInfo.State
    RUNNING: JobInfo.State
    COMMITTED: JobInfo.State
    VALIDATED: JobInfo.State
    FAILED: JobInfo.State
    CANCELLED: JobInfo.State
    JOB_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    OPERATION_FIELD_NUMBER: _ClassVar[int]
    REPLICA_FIELD_NUMBER: _ClassVar[int]
    STATE_FIELD_NUMBER: _ClassVar[int]
    REASON_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    CREATED_AT_FIELD_NUMBER: _ClassVar[int]
    STARTED_AT_FIELD_NUMBER: _ClassVar[int]
    FINISHED_AT_FIELD_NUMBER: _ClassVar[int]
    HEARTBEAT_AT_FIELD_NUMBER: _ClassVar[int]
    job_id: str
    model_id: str
    operation: str
    replica: str
    state: JobInfo.State
    reason: str
    version: int
    seq: int
    created_at: _timestamp_pb2.Timestamp
    started_at: _timestamp_pb2.Timestamp
    finished_at: _timestamp_pb2.Timestamp
    heartbeat_at: _timestamp_pb2.Timestamp
    def __init__(self, job_id: _Optional[str] = ..., model_id: _Optional[str] = ..., operation: _Optional[str] = ..., replica: _Optional[str] = ..., state: _Optional[_Union[JobInfo.State, str]] = ..., reason: _Optional[str] = ..., version: _Optional[int] = ..., seq: _Optional[int] = ..., created_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., started_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., finished_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ..., heartbeat_at: _Optional[_Union[datetime.datetime, _timestamp_pb2.Timestamp, _Mapping]] = ...) -> None: ...

class ListJobsResponse(_message.Message):
    __slots__ = ("jobs",)
    JOBS_FIELD_NUMBER: _ClassVar[int]
    jobs: _containers.RepeatedCompositeFieldContainer[JobInfo]
    def __init__(self, jobs: _Optional[_Iterable[_Union[JobInfo, _Mapping]]] = ...) -> None: ...

class ExportVersionRequest(_message.Message):
    __slots__ = ("model_id", "version", "format", "target")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    format: str
    target: str
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., format: _Optional[str] = ..., target: _Optional[str] = ...) -> None: ...

class ExportVersionResponse(_message.Message):
    __slots__ = ("model_id", "version", "format", "target", "model", "sha256", "content_hash", "class_names")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    FORMAT_FIELD_NUMBER: _ClassVar[int]
    TARGET_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    SHA256_FIELD_NUMBER: _ClassVar[int]
    CONTENT_HASH_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAMES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    format: str
    target: str
    model: bytes
    sha256: str
    content_hash: str
    class_names: _containers.RepeatedScalarFieldContainer[str]
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., format: _Optional[str] = ..., target: _Optional[str] = ..., model: _Optional[bytes] = ..., sha256: _Optional[str] = ..., content_hash: _Optional[str] = ..., class_names: _Optional[_Iterable[str]] = ...) -> None: ...

class DetectHandsRequest(_message.Message):
    __slots__ = ("model_id", "images")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    IMAGES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    images: _containers.RepeatedCompositeFieldContainer[ImageInput]
    def __init__(self, model_id: _Optional[str] = ..., images: _Optional[_Iterable[_Union[ImageInput, _Mapping]]] = ...) -> None: ...

class DetectHandsResponse(_message.Message):
    __slots__ = ("hands", "images_without_hand", "backend", "images_unreadable")
    HANDS_FIELD_NUMBER: _ClassVar[int]
    IMAGES_WITHOUT_HAND_FIELD_NUMBER: _ClassVar[int]
    BACKEND_FIELD_NUMBER: _ClassVar[int]
    IMAGES_UNREADABLE_FIELD_NUMBER: _ClassVar[int]
    hands: _containers.RepeatedCompositeFieldContainer[HandPrediction]
    images_without_hand: _containers.RepeatedScalarFieldContainer[int]
    backend: str
    images_unreadable: _containers.RepeatedCompositeFieldContainer[ImageProblem]
    def __init__(self, hands: _Optional[_Iterable[_Union[HandPrediction, _Mapping]]] = ..., images_without_hand: _Optional[_Iterable[int]] = ..., backend: _Optional[str] = ..., images_unreadable: _Optional[_Iterable[_Union[ImageProblem, _Mapping]]] = ...) -> None: ...

class ListExemplarsRequest(_message.Message):
    __slots__ = ("model_id", "version", "class_names", "limit")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    CLASS_NAMES_FIELD_NUMBER: _ClassVar[int]
    LIMIT_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    version: int
    class_names: _containers.RepeatedScalarFieldContainer[str]
    limit: int
    def __init__(self, model_id: _Optional[str] = ..., version: _Optional[int] = ..., class_names: _Optional[_Iterable[str]] = ..., limit: _Optional[int] = ...) -> None: ...

class ClassExemplars(_message.Message):
    __slots__ = ("name", "landmarks", "total")
    NAME_FIELD_NUMBER: _ClassVar[int]
    LANDMARKS_FIELD_NUMBER: _ClassVar[int]
    TOTAL_FIELD_NUMBER: _ClassVar[int]
    name: str
    landmarks: LandmarkArray
    total: int
    def __init__(self, name: _Optional[str] = ..., landmarks: _Optional[_Union[LandmarkArray, _Mapping]] = ..., total: _Optional[int] = ...) -> None: ...

class ListExemplarsResponse(_message.Message):
    __slots__ = ("model_id", "model_version", "classes")
    MODEL_ID_FIELD_NUMBER: _ClassVar[int]
    MODEL_VERSION_FIELD_NUMBER: _ClassVar[int]
    CLASSES_FIELD_NUMBER: _ClassVar[int]
    model_id: str
    model_version: int
    classes: _containers.RepeatedCompositeFieldContainer[ClassExemplars]
    def __init__(self, model_id: _Optional[str] = ..., model_version: _Optional[int] = ..., classes: _Optional[_Iterable[_Union[ClassExemplars, _Mapping]]] = ...) -> None: ...
