"""The interface every landmark backend implements (built-in or third-party, found by entry point)."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any, ClassVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from hagil_landmarks.errors import InvalidInputError
from hagil_landmarks.types import HandDetection


class BackendParams(BaseModel):
    """Parameters every backend has; subclasses add their own (typed, documented, validated)."""

    model_config = ConfigDict(extra="forbid")

    mirror_left: bool = Field(
        False,
        description="flip hands reported as 'Left' into the right-hand frame (x -> 1 - x); "
        "handedness is kept",
    )


class LandmarkBackend(ABC):
    """Turns an RGB image into the 21 landmarks of every hand in it.

    Implementations must be safe to call from many threads at once. ``detect`` treats each image on
    its own; ``detect_video`` may track hands across the frames of one ``stream_id`` (timestamps in
    milliseconds, increasing). Backends that do not track can keep the default, which detects per frame.
    """

    name: ClassVar[str]
    Params: ClassVar[type[BackendParams]] = BackendParams
    version: str = "unknown"

    def __init__(self, params: BackendParams | None = None) -> None:
        self.params = params if params is not None else self.Params()

    @abstractmethod
    def detect(self, image: np.ndarray) -> list[HandDetection]:
        """All hands in an RGB uint8 H x W x 3 image, in a stable order (left to right)."""

    def detect_video(
        self, image: np.ndarray, timestamp_ms: int, stream_id: str = "default"
    ) -> list[HandDetection]:
        """Tracking mode; the default has no tracking state and detects on each frame."""
        return self.detect(image)

    def detect_landmarks(
        self, landmarks: np.ndarray, handedness: str | list[str] = "", handedness_score: float = 1.0
    ) -> list[HandDetection]:
        """Landmarks the caller already has; only backends that accept them override this."""
        raise InvalidInputError(
            f"the {self.name!r} backend detects hands on images; send an image, not landmarks"
        )

    def close(self) -> None:  # noqa: B027 - optional hook, most backends hold nothing
        """Release models, threads and tracking state."""

    def describe(self) -> dict[str, Any]:
        return {"name": self.name, "version": self.version, "params": self.params.model_dump(mode="json")}

    def __enter__(self) -> LandmarkBackend:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
