"""Rescaling and padding an image before detection, and mapping landmarks back afterwards.

Hand detectors are trained on hands that sit well inside the frame. Tightly cropped photos (the
Massey set: the hand touches the border) fail ~27% of the time as they are and <1% once a black
border moves the hand away from the edge. Tiny images are upscaled first so the landmark model's
crop has real detail, and huge ones downscaled because the model sees at most 224 pixels of hand
anyway. All of it is undone on the landmarks, which always refer to the caller's image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from hagil_landmarks.errors import InvalidInputError


def validate_rgb_image(image: np.ndarray, max_pixels: int | None = None) -> np.ndarray:
    """Return ``image`` as a C-contiguous RGB uint8 H x W x 3 array, or raise InvalidInputError."""
    if not isinstance(image, np.ndarray):
        raise InvalidInputError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise InvalidInputError(f"image must be uint8, got {image.dtype}")
    if image.ndim != 3 or image.shape[2] != 3:
        raise InvalidInputError(f"image must be H x W x 3 (RGB), got shape {image.shape}")
    h, w = image.shape[:2]
    if h == 0 or w == 0:
        raise InvalidInputError(f"image is empty ({w} x {h} pixels)")
    if max_pixels is not None and h * w > max_pixels:
        raise InvalidInputError(f"image has too many pixels: {w} x {h}, the limit is {max_pixels}")
    return np.ascontiguousarray(image)


@dataclass(frozen=True)
class InputTransform:
    """How the detector's input was made from the caller's image: scale to (scaled_w, scaled_h), then pad."""

    width: int
    height: int
    scaled_width: int
    scaled_height: int
    pad: int  # pixels of border added on every side of the scaled image

    @property
    def input_width(self) -> int:
        return self.scaled_width + 2 * self.pad

    @property
    def input_height(self) -> int:
        return self.scaled_height + 2 * self.pad

    @property
    def is_identity(self) -> bool:
        return self.pad == 0 and (self.scaled_width, self.scaled_height) == (self.width, self.height)

    def to_original(self, landmarks: np.ndarray) -> np.ndarray:
        """Map ... x 3 normalised landmarks of the detector input to normalised coords of the original.

        x' = (x * W_in - pad) / W_scaled (likewise y); z is on the scale of x, so z' = z * W_in / W_scaled.
        """
        lm = np.array(landmarks, dtype=np.float32, copy=True)
        if self.is_identity:
            return lm
        sx = self.input_width / self.scaled_width
        sy = self.input_height / self.scaled_height
        ox = self.pad / self.scaled_width
        oy = self.pad / self.scaled_height
        lm[..., 0] = lm[..., 0] * sx - ox
        lm[..., 1] = lm[..., 1] * sy - oy
        lm[..., 2] = lm[..., 2] * sx
        return lm

    def to_input(self, landmarks: np.ndarray) -> np.ndarray:
        """Inverse of to_original (used by tests and by tracking overlays)."""
        lm = np.array(landmarks, dtype=np.float32, copy=True)
        if self.is_identity:
            return lm
        sx = self.input_width / self.scaled_width
        sy = self.input_height / self.scaled_height
        lm[..., 0] = (lm[..., 0] + self.pad / self.scaled_width) / sx
        lm[..., 1] = (lm[..., 1] + self.pad / self.scaled_height) / sy
        lm[..., 2] = lm[..., 2] / sx
        return lm


def plan_transform(width: int, height: int, padding: float, min_size: int, max_size: int) -> InputTransform:
    """Scale so the shorter side is >= min_size and the longer <= max_size (the latter wins), then pad.

    ``padding`` is the border on each side as a fraction of the scaled image's longer side.
    """
    scale = 1.0
    short, long = min(width, height), max(width, height)
    if min_size > 0 and short < min_size:
        scale = min_size / short
    if max_size > 0 and long * scale > max_size:
        scale = max_size / long
    sw, sh = max(1, round(width * scale)), max(1, round(height * scale))
    pad = round(padding * max(sw, sh)) if padding > 0 else 0
    return InputTransform(width, height, sw, sh, pad)


def apply_transform(image: np.ndarray, t: InputTransform) -> np.ndarray:
    """The detector input for ``image`` under ``t``: bicubic upscale / area downscale, black border."""
    out = image
    if (t.scaled_width, t.scaled_height) != (t.width, t.height):
        interp = cv2.INTER_CUBIC if t.scaled_width > t.width else cv2.INTER_AREA
        out = cv2.resize(out, (t.scaled_width, t.scaled_height), interpolation=interp)
    if t.pad:
        out = cv2.copyMakeBorder(out, t.pad, t.pad, t.pad, t.pad, cv2.BORDER_CONSTANT, value=(0, 0, 0))
    return np.ascontiguousarray(out)
