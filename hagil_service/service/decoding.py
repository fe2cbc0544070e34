"""From request bytes to landmarks: decoding an image under the size limits, and extracting one
landmark array per labelled sample set (AddClass and Evaluate).

Kept apart from prediction and teaching so that decoding budgets and a decode pool (parallel
decoding of multi-image requests) plug in at one place.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from hagil_service.api.types import ImageData, SampleSet
from hagil_service.config import LimitsSettings
from hagil_service.errors import InvalidInputError
from hagil_service.features import validate_landmarks
from hagil_service.service.deadline import NO_DEADLINE, CallDeadline
from hagil_service.service.decode_pool import ImageDecoder


def decode(image: ImageData, index: int, limits: LimitsSettings) -> np.ndarray:
    """RGB pixels of ``image`` (the ``index``-th of its request), or INVALID_ARGUMENT naming it."""
    from hagil_service.landmarks import decode_image

    try:
        return decode_image(image.data, max_bytes=limits.max_image_bytes, max_pixels=limits.max_image_pixels)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{image.describe(index)}: {exc}") from None


def extract_samples(
    backend: Any,
    sample: SampleSet,
    dims: int,
    decoder: ImageDecoder,
    progress: Callable[[int], None] | None = None,
    deadline: CallDeadline = NO_DEADLINE,
) -> tuple[np.ndarray | None, int]:
    """One landmark array for a class (its rows, then one hand per image), and images with no hand.

    Images go through ``decoder`` (decode pool, decoded-bytes budget, ``deadline`` checks)."""
    from hagil_service.landmarks.extract import pick_hand

    parts = []
    if sample.landmarks is not None:
        parts.append(validate_landmarks(sample.landmarks, dims))
    no_hand = 0

    def one_hand(i: int, rgb: np.ndarray) -> Any:
        hand = pick_hand(backend.detect(rgb))
        if progress is not None:
            progress(1)
        return hand

    try:
        hands = decoder.map(sample.images, one_hand, deadline, f"class {sample.name!r}")
    except InvalidInputError as exc:
        raise InvalidInputError(f"class {sample.name!r}, {exc}") from None
    for hand in hands:
        if hand is None:
            no_hand += 1
        else:
            parts.append(hand.landmarks[None])
    if not parts:
        return None, no_hand
    low = min(p.shape[2] for p in parts)
    return np.concatenate([p[:, :, :low] for p in parts]), no_hand


def backend_name(backend: Any) -> str:
    name = getattr(backend, "name", type(backend).__name__)
    version = getattr(backend, "version", "")
    return f"{name} {version}".strip()
