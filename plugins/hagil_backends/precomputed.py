"""The ``precomputed`` backend: the caller already has landmarks (its own tracker, a phone SDK).

Landmarks are validated (21 x 2|3, finite) and wrapped as HandDetections, never re-detected; a
2-D input gets z = 0. Asking this backend to look at an image is an error, not a silent no-op.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pydantic import Field

from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import BackendParams, HandDetection, LandmarkBackend, bbox_of, mirror_left_hands
from hagil_service.learning.features import validate_landmarks


class PrecomputedParams(BackendParams):
    clip_bbox: bool = Field(
        False,
        description="clip the bounding box to [0, 1]; leave off when landmarks are not image-normalised "
        "(e.g. wrist-relative)",
    )


class PrecomputedBackend(LandmarkBackend):
    name: ClassVar[str] = "precomputed"
    Params: ClassVar[type[BackendParams]] = PrecomputedParams
    version = "precomputed-1"

    def detect(self, image: np.ndarray) -> list[HandDetection]:
        raise InvalidInputError(
            "the 'precomputed' backend takes landmarks (21 x 2 or 21 x 3), not images; "
            "use a detecting backend such as 'mediapipe' for images"
        )

    def detect_landmarks(
        self, landmarks: np.ndarray, handedness: str | list[str] = "", handedness_score: float = 1.0
    ) -> list[HandDetection]:
        """Wrap one hand (21 x 2|3) or several (N x 21 x 2|3), in the order given."""
        lm = validate_landmarks(landmarks)
        if lm.shape[2] == 2:
            lm = np.concatenate([lm, np.zeros((*lm.shape[:2], 1), dtype=np.float32)], axis=2)
        labels = [handedness] * len(lm) if isinstance(handedness, str) else list(handedness)
        if len(labels) != len(lm):
            raise InvalidInputError(f"got {len(labels)} handedness values for {len(lm)} hands")
        clip = bool(self.params.clip_bbox)  # type: ignore[attr-defined]
        hands = [
            HandDetection(
                landmarks=hand,
                world_landmarks=None,
                handedness=label,
                handedness_score=handedness_score if label else 0.0,
                bbox=bbox_of(hand, clip=clip),
                score=1.0,
            )
            for hand, label in zip(lm, labels, strict=True)
        ]
        return mirror_left_hands(hands) if self.params.mirror_left else hands
