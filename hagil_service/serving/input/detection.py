"""DetectHands: the hands in images and their landmarks, with a model's backend, unclassified.

A teaching client without a detector of its own (a browser) needs the landmarks of each frame to draw
them and to pick the frames worth teaching, before the model exists; Predict cannot answer that, as
it needs a model with classes. Decoding goes through the predictor's decode pool and budgets, like
every other image.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from hagil_service.api.types import HandResult, ImageData
from hagil_service.common.errors import InvalidInputError
from hagil_service.serving.input.decoding import backend_name
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline
from hagil_service.serving.limits.limits import check_images
from hagil_service.serving.predictor import Predictor
from hagil_service.serving.state import READY, STOPPING


@dataclass
class Detections:
    hands: list[HandResult]
    images_without_hand: list[int] = field(default_factory=list)
    backend: str = ""
    images_unreadable: list[tuple[int, str]] = field(default_factory=list)


def detect_hands(
    predictor: Predictor, model_id: str, images: Sequence[ImageData], deadline: CallDeadline = NO_DEADLINE
) -> Detections:
    """Every hand of every image; an unreadable image is listed, unless none is readable."""
    predictor.state.require(READY, STOPPING)
    if not images:
        raise InvalidInputError("DetectHandsRequest has no images")
    check_images(predictor.settings.limits, len(images))
    backend = predictor.backend_for(model_id)
    unreadable: list[tuple[int, str]] = []
    found: list[Any] = predictor.decoder.map(
        images, lambda i, rgb: backend.detect(rgb), deadline, unreadable=unreadable
    )
    if unreadable and len(unreadable) == len(images):
        raise InvalidInputError(unreadable[0][1])
    out = Detections([], backend=backend_name(backend), images_unreadable=unreadable)
    for i, hands in enumerate(found):
        if hands is None:
            continue
        if not hands:
            out.images_without_hand.append(i)
        out.hands.extend(HandResult.from_detection(i, det) for det in hands)
    return out
