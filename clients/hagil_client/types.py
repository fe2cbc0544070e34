"""Typed results of the client (plain dataclasses; accuracy figures are fractions in [0, 1])."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hagil_client.records import (  # re-exported: the records of versions, jobs and evaluations
    AccuracyFigures as AccuracyFigures,
)
from hagil_client.records import ClassInfo as ClassInfo
from hagil_client.records import ClassMetrics as ClassMetrics
from hagil_client.records import Evaluation as Evaluation
from hagil_client.records import JobInfo as JobInfo
from hagil_client.records import ModelInfo as ModelInfo
from hagil_client.records import Progress as Progress
from hagil_client.records import TaskMetrics as TaskMetrics
from hagil_client.records import VersionInfo as VersionInfo
from hagil_proto.hagil.v1 import gesture_service_pb2 as pb


def _landmarks(msg: pb.LandmarkArray) -> np.ndarray | None:
    if not msg.values:
        return None
    dims = msg.dims or 3
    return np.asarray(msg.values, dtype=np.float32).reshape(-1, 21, dims)


def describe_hand(label: str, score: float, unknown: bool, knownness: float, threshold: float | None) -> str:
    """How every client shows one answer: 'a (0.97)', or, for a hand like none of the taught
    classes, 'unknown (closest: a, 0.41; known-ness 0.52 < 0.71)'. The C++ client
    (clients/cpp/src/client.cc, ``Describe``) writes the same text."""
    if unknown:
        below = f" < {threshold:.2f}" if threshold is not None else ""
        return f"unknown (closest: {label}, {score:.2f}; known-ness {knownness:.2f}{below})"
    return f"{label} ({score:.2f})"


@dataclass
class Hand:
    input_index: int
    label: str
    score: float
    top_k: list[tuple[str, float]]
    handedness: str = ""
    handedness_score: float = 0.0
    bbox: tuple[float, float, float, float] | None = None
    detection_score: float = 1.0
    landmarks: np.ndarray | None = None  # 21 x 3 (image inputs)
    world_landmarks: np.ndarray | None = None
    raw_label: str = ""
    smoothed_frames: int = 0
    unknown: bool = False  # open set: looks like no taught class; label/top_k are the closest
    knownness: float = 0.0
    unknown_threshold: float | None = None  # None: no threshold, nothing is called unknown

    @property
    def shown(self) -> str:
        """'a (0.97)', or 'unknown (closest: a, 0.41; known-ness 0.52 < 0.71)' (``describe_hand``)."""
        return describe_hand(self.label, self.score, self.unknown, self.knownness, self.unknown_threshold)

    @classmethod
    def from_proto(cls, m: pb.HandPrediction) -> Hand:
        lm = _landmarks(m.landmarks)
        wl = _landmarks(m.world_landmarks)
        return cls(
            input_index=m.input_index,
            label=m.label,
            score=m.score,
            top_k=[(c.label, c.score) for c in m.top_k],
            handedness=m.handedness,
            handedness_score=m.handedness_score,
            bbox=(m.bbox.x_min, m.bbox.y_min, m.bbox.x_max, m.bbox.y_max) if m.HasField("bbox") else None,
            detection_score=m.detection_score,
            landmarks=None if lm is None else lm[0],
            world_landmarks=None if wl is None else wl[0],
            raw_label=m.raw_label,
            smoothed_frames=m.smoothed_frames,
            unknown=m.unknown,
            knownness=m.knownness,
            unknown_threshold=m.unknown_threshold if m.HasField("unknown_threshold") else None,
        )


def _hands_found(
    m: pb.PredictResponse | pb.DetectHandsResponse,
) -> tuple[list[Hand], list[int], str, list[tuple[int, str]]]:
    """What Predict and DetectHands both answer: the hands, the images without one, the backend
    and the images that could not be read."""
    return (
        [Hand.from_proto(h) for h in m.hands],
        list(m.images_without_hand),
        m.backend,
        [(u.input_index, u.reason) for u in m.images_unreadable],
    )


@dataclass
class Prediction:
    model_id: str
    model_version: int
    hands: list[Hand]
    images_without_hand: list[int] = field(default_factory=list)
    backend: str = ""
    # (input index, reason) of each image the server could not decode (not strict mode)
    images_unreadable: list[tuple[int, str]] = field(default_factory=list)

    @classmethod
    def from_proto(cls, m: pb.PredictResponse) -> Prediction:
        return cls(m.model_id, m.model_version, *_hands_found(m))


@dataclass
class Detection:
    """DetectHands: the hands in images with their landmarks, unclassified (label and scores empty)."""

    hands: list[Hand]
    images_without_hand: list[int] = field(default_factory=list)
    backend: str = ""  # "name version" of the landmark backend that read the images
    images_unreadable: list[tuple[int, str]] = field(default_factory=list)

    @classmethod
    def from_proto(cls, m: pb.DetectHandsResponse) -> Detection:
        return cls(*_hands_found(m))


@dataclass
class FramePrediction:
    frame_index: int
    timestamp_ms: int
    model_version: int
    hands: list[Hand]
    error: str = ""  # set for a frame the server skipped (stream_predict(skip_bad_frames=True))

    @classmethod
    def from_proto(cls, m: pb.StreamPredictResponse) -> FramePrediction:
        hands = [Hand.from_proto(h) for h in m.hands]
        return cls(m.frame_index, m.timestamp_ms, m.model_version, hands, m.error)
