"""Plain request and result types of the core (numpy and bytes, no protobuf, no torch)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from hagil_service.registry.types import VersionRecord


@dataclass
class ImageData:
    """Encoded image bytes; ``name`` only labels error messages."""

    data: bytes
    name: str = ""

    def describe(self, index: int) -> str:
        return f"image {self.name!r}" if self.name else f"image #{index}"


@dataclass
class SampleSet:
    """Samples of one class: images and/or landmark rows (N x 21 x 2|3)."""

    name: str
    images: list[ImageData] = field(default_factory=list)
    landmarks: np.ndarray | None = None
    subject: str = ""  # the person the samples show ("" untagged), for erasure

    @property
    def count(self) -> int:
        return len(self.images) + (0 if self.landmarks is None else len(self.landmarks))


@dataclass
class AddClassSpec:
    model_id: str
    classes: list[SampleSet]
    base_model_id: str = ""
    base_version: int = 0
    holdout_fraction: float | None = None
    note: str = ""
    max_forgetting_points: float | None = None  # the gate (None: the model's config default)
    forgetting_rule: str = ""  # the gate's rule: class | mean ("": the model's config)
    validate_only: bool = False
    skip_unreadable: bool = False  # images that cannot be decoded are skipped (and reported), not fatal
    operation: str = "add"  # lineage: add | update | remove | rename | merge
    arguments: dict[str, Any] = field(default_factory=dict)  # of remove / rename / merge


_DETECTED = ("landmarks", "world_landmarks", "handedness", "handedness_score", "bbox")
"""The fields a HandResult takes from the HandDetection of its hand under the same name."""


@dataclass
class HandResult:
    input_index: int
    label: str
    score: float
    top_labels: list[str]
    top_scores: list[float]
    landmarks: np.ndarray | None = None  # 21 x 3, image inputs only
    world_landmarks: np.ndarray | None = None
    handedness: str = ""
    handedness_score: float = 0.0
    bbox: tuple[float, float, float, float] | None = None
    detection_score: float = 1.0
    raw_label: str = ""
    smoothed_frames: int = 0
    unknown: bool = False  # open set: looks like no taught class
    knownness: float = 0.0
    unknown_threshold: float | None = None  # None: no threshold (nothing is called unknown)

    @classmethod
    def from_detection(cls, input_index: int, det: Any, **answer: Any) -> HandResult:
        """A hand where the landmark backend found it (``det``: a HandDetection) with the ``answer``
        fields of its classification (label, scores, open set); DetectHands leaves them empty."""
        fields: dict[str, Any] = {"label": "", "score": 0.0, "top_labels": [], "top_scores": [], **answer}
        fields.update((name, getattr(det, name)) for name in _DETECTED)
        return cls(input_index=input_index, detection_score=det.score, **fields)


@dataclass
class PredictResult:
    model_id: str
    model_version: int
    hands: list[HandResult]
    images_without_hand: list[int] = field(default_factory=list)
    backend: str = ""
    images_unreadable: list[tuple[int, str]] = field(default_factory=list)  # (index, reason)
    scores: np.ndarray | None = None  # hands x classes, for smoothing; not sent to clients
    knownness: np.ndarray | None = None  # per hand, for smoothing the open-set answer
    unknown_threshold: float | None = None  # None: open set off for this call


@dataclass
class FrameResult:
    frame_index: int
    timestamp_ms: int
    model_version: int
    hands: list[HandResult]
    error: str = ""  # a skipped frame: why (the hands are empty)


@dataclass
class ClassSummary:
    name: str
    task_index: int
    exemplars: int


@dataclass
class ModelSummary:
    model_id: str
    current_version: int
    num_versions: int
    class_names: list[str]
    strategy: str
    backend: str
    updated_at: float
    pending_jobs: int


STAGES = ("queued", "extracting", "training", "evaluating", "committed", "validated")


@dataclass(frozen=True)
class JobEvent:
    """One step of an AddClass job, as streamed to its caller."""

    stage: str  # one of STAGES
    job_id: str
    queue_position: int = 0
    images_done: int = 0
    images_total: int = 0
    epoch: int = 0
    epochs: int = 0
    loss: float = 0.0
    message: str = ""
    version: VersionRecord | None = None
    # (class, before, after, samples, taken): held-out accuracy and counts (learning.learner.forgetting)
    forgetting: tuple[tuple[str, float, float, int, int], ...] = ()
    skipped: tuple[tuple[int, str], ...] = ()  # (index in its class, why): unreadable images skipped
