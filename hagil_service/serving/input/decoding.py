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
from hagil_service.common.errors import InvalidInputError
from hagil_service.config import LimitsSettings
from hagil_service.learning.features import validate_landmarks
from hagil_service.serving.input.decode_pool import ImageDecoder
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline

SKIP_FIELD = "AddClassRequest.skip_unreadable"  # the client's --skip-unreadable (hagil_client.cli.FLAGS)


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
    unreadable: list[tuple[int, str]] | None = None,
) -> tuple[np.ndarray | None, int]:
    """One landmark array for a class (its rows, then one hand per image), and images with no hand.

    Images go through ``decoder`` (decode pool, decoded-bytes budget, ``deadline`` checks). With
    ``unreadable``, an image that cannot be decoded is listed there (index, why) and skipped;
    without, it fails the call, naming the image and the request field that skips such images."""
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
        hands = decoder.map(sample.images, one_hand, deadline, f"class {sample.name!r}", unreadable)
    except InvalidInputError as exc:
        hint = "" if unreadable is not None else f"; {SKIP_FIELD} skips images that cannot be read"
        raise InvalidInputError(f"class {sample.name!r}, {exc}{hint}") from None
    for hand in hands:
        if hand is None:
            no_hand += 1
        else:
            parts.append(hand.landmarks[None])
    if not parts:
        return None, no_hand
    low = min(p.shape[2] for p in parts)
    return np.concatenate([p[:, :, :low] for p in parts]), no_hand


def report_skipped(job: Any, name: str, bad: list[tuple[int, str]], done: int, total: int) -> None:
    """Tell the caller which images of class ``name`` were skipped as unreadable, and why."""
    job.emit(
        "extracting",
        images_done=done,
        images_total=total,
        skipped=tuple((i, f"class {name!r}, {why}") for i, why in bad),
        message=f"class {name!r}: skipped {len(bad)} unreadable image(s)",
    )


def backend_name(backend: Any) -> str:
    name = getattr(backend, "name", type(backend).__name__)
    version = getattr(backend, "version", "")
    return f"{name} {version}".strip()
