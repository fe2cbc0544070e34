"""The result type every landmark backend returns, and the geometry helpers around it."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from hagil_landmarks.errors import InvalidInputError

NUM_LANDMARKS = 21
HANDEDNESS_VALUES = ("Left", "Right", "")

BBox = tuple[float, float, float, float]


def bbox_of(landmarks: np.ndarray, clip: bool = True) -> BBox:
    """x_min, y_min, x_max, y_max of the landmarks' x/y; clipped to the image ([0, 1]) by default.

    Landmarks may lie past the image edge (MediaPipe guesses a cut-off wrist), so the box is
    clipped while the landmarks themselves are not.
    """
    xy = np.asarray(landmarks, dtype=np.float64)[:, :2]
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    if clip:
        lo, hi = np.clip(lo, 0.0, 1.0), np.clip(hi, 0.0, 1.0)
    return (float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1]))


def _frozen(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=np.float32, copy=True)
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class HandDetection:
    """One hand found in one image.

    ``landmarks`` are in normalised coordinates of the image the caller passed (x = column / width,
    y = row / height; padding or rescaling inside a backend is already undone). ``z`` is MediaPipe's
    relative depth, wrist = origin, on the scale of x. ``handedness`` follows MediaPipe Tasks: the
    subject's own hand in an unmirrored (non-selfie) image. ``score`` is the backend's confidence
    that this is a hand; backends document where it comes from. ``mirrored`` is True when x was
    flipped (x -> 1 - x) to bring a left hand into the right-hand frame.
    """

    landmarks: np.ndarray
    world_landmarks: np.ndarray | None
    handedness: str
    handedness_score: float
    bbox: BBox
    score: float
    mirrored: bool = False

    def __post_init__(self) -> None:
        lm = np.asarray(self.landmarks)
        if lm.shape != (NUM_LANDMARKS, 3):
            raise InvalidInputError(f"HandDetection.landmarks must be 21 x 3, got {lm.shape}")
        object.__setattr__(self, "landmarks", _frozen(lm))
        if self.world_landmarks is not None:
            wl = np.asarray(self.world_landmarks)
            if wl.shape != (NUM_LANDMARKS, 3):
                raise InvalidInputError(f"HandDetection.world_landmarks must be 21 x 3, got {wl.shape}")
            object.__setattr__(self, "world_landmarks", _frozen(wl))
        if self.handedness not in HANDEDNESS_VALUES:
            raise InvalidInputError(f"handedness must be 'Left', 'Right' or '', got {self.handedness!r}")
        object.__setattr__(self, "bbox", tuple(float(v) for v in self.bbox))
        object.__setattr__(self, "handedness_score", float(self.handedness_score))
        object.__setattr__(self, "score", float(self.score))

    def mirror(self) -> HandDetection:
        """The same hand seen in a horizontally flipped image (x -> 1 - x); handedness is kept."""
        lm = self.landmarks.copy()
        lm[:, 0] = 1.0 - lm[:, 0]
        world = None
        if self.world_landmarks is not None:
            world = self.world_landmarks.copy()
            world[:, 0] = -world[:, 0]
        x0, y0, x1, y1 = self.bbox
        return replace(
            self,
            landmarks=lm,
            world_landmarks=world,
            bbox=(1.0 - x1, y0, 1.0 - x0, y1),
            mirrored=not self.mirrored,
        )

    def to_dict(self) -> dict[str, object]:
        return {
            "landmarks": self.landmarks.tolist(),
            "world_landmarks": None if self.world_landmarks is None else self.world_landmarks.tolist(),
            "handedness": self.handedness,
            "handedness_score": self.handedness_score,
            "bbox": list(self.bbox),
            "score": self.score,
            "mirrored": self.mirrored,
        }


def mirror_left_hands(detections: list[HandDetection]) -> list[HandDetection]:
    """Bring left hands into the right-hand frame so one model serves both hands.

    Only hands reported as "Left" are flipped; "Right" and unknown ("") hands are left as they are.
    The order of the list is kept.
    """
    return [d.mirror() if d.handedness == "Left" and not d.mirrored else d for d in detections]


def sort_detections(detections: list[HandDetection]) -> list[HandDetection]:
    """A stable, meaningful order for several hands: left to right in the image, then top to bottom."""
    return sorted(detections, key=lambda d: (round(d.bbox[0], 4), round(d.bbox[1], 4), -d.score))
