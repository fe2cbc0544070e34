"""Canonical hand pose: the same hand shape gives the same landmarks, whichever hand, camera roll or
distance from the camera.

A user teaches a gesture with one hand in front of one camera; everyone else shows it with either
hand, to another robot's camera. The paper's features are signed coordinate differences, so a
mirrored hand, a rolled camera or a farther hand is a different shape to them. Canonicalising the
landmarks before the features takes these nuisances out exactly, with no training:

- ``mirror``: the landmarks' own chirality, the sign of (index MCP - wrist) x (pinky MCP - wrist),
  tells a left hand from a right one seen from the same side; a negative sign flips x. MediaPipe's
  handedness label is not used: it flips with a mirrored (selfie) camera.
- ``rotation``: the palm axis (wrist to the mean of the four finger MCPs) is turned to point up.
- ``scale``: coordinates are divided by the hand's size (mean wrist distance of the 20 other
  landmarks, in the image plane).

Any of them moves the wrist to the origin. Each is exact: a mirrored, rotated or scaled copy of a
hand maps to the same canonical landmarks (up to float rounding). A vocabulary that needs what one
takes away (point left against point right, thumbs up against thumbs down) turns it off per model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

WRIST = 0
INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP = 5, 9, 13, 17
PALM_BASE = (INDEX_MCP, MIDDLE_MCP, RING_MCP, PINKY_MCP)
_EPS = 1e-6
INVARIANCE_NAMES = ("mirror", "rotation", "scale")


@dataclass(frozen=True)
class Invariance:
    """Which nuisances the features ignore (all off: the paper's features)."""

    mirror: bool = False
    rotation: bool = False
    scale: bool = False

    @property
    def any(self) -> bool:
        return self.mirror or self.rotation or self.scale

    @property
    def name(self) -> str:
        """``"mirror+rotation+scale"``, or ``"none"``."""
        on = [n for n in INVARIANCE_NAMES if getattr(self, n)]
        return "+".join(on) or "none"

    @classmethod
    def parse(cls, text: str) -> Invariance:
        """``"mirror+scale"``, ``"all"`` or ``"none"``."""
        words = [w.strip().lower() for w in text.split("+") if w.strip()]
        if words in (["none"], []):
            return cls()
        if words == ["all"]:
            return cls(True, True, True)
        unknown = sorted(set(words) - set(INVARIANCE_NAMES))
        if unknown:
            raise ValueError(
                f"unknown invariance {'+'.join(unknown)!r}; use 'none', 'all' or '+'-joined "
                f"{', '.join(INVARIANCE_NAMES)}"
            )
        return cls(**{w: True for w in words})

    def to_dict(self) -> dict[str, bool]:
        return {n: bool(getattr(self, n)) for n in INVARIANCE_NAMES}

    @classmethod
    def from_dict(cls, d: dict[str, Any] | None) -> Invariance:
        d = d or {}
        return cls(**{n: bool(d.get(n, False)) for n in INVARIANCE_NAMES})


def chirality(lm: np.ndarray) -> np.ndarray:
    """N signs (+1 or -1) of the palm's orientation in the image plane; 0 counts as +1."""
    a = lm[:, INDEX_MCP, :2] - lm[:, WRIST, :2]
    b = lm[:, PINKY_MCP, :2] - lm[:, WRIST, :2]
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return np.where(cross < 0, -1.0, 1.0).astype(lm.dtype)


def canonicalize(landmarks: np.ndarray, invariance: Invariance) -> np.ndarray:
    """N x 21 x D landmarks in canonical pose (a new array; the input is returned as is when all is off).

    Each hand's mirror and rotation fold into one 2 x 2 matrix, and scale into one factor, so the
    whole batch takes a couple of dozen array operations: this runs on every Predict."""
    if not invariance.any:
        return landmarks
    if len(landmarks) == 1:
        return _canonical_one(landmarks, invariance)
    c = landmarks - landmarks[:, WRIST : WRIST + 1]
    xy = c[:, :, :2]
    n = len(c)
    sign = np.ones(n, c.dtype)
    if invariance.mirror or invariance.rotation:
        base = xy[:, list(PALM_BASE)]  # N x 4 x 2: index, middle, ring, pinky MCPs
        if invariance.mirror:
            i, p = base[:, 0], base[:, 3]
            sign = np.where(i[:, 0] * p[:, 1] - i[:, 1] * p[:, 0] < 0, -1.0, 1.0).astype(c.dtype)
        if invariance.rotation:
            v = base.sum(axis=1)  # the palm axis (a mean's direction needs no division by 4)
            vx, vy = v[:, 0] * sign, v[:, 1]
            norm = np.maximum(np.sqrt(vx * vx + vy * vy), _EPS)
            ux, uy = vx / norm, vy / norm
            # R M: M flips x where the chirality is negative, R takes u to (0, -1), "up" in image
            # coordinates (y grows downwards): R = [[-uy, ux], [-ux, -uy]].
            a = np.stack([-uy * sign, ux, -ux * sign, -uy], axis=1).reshape(n, 2, 2)
            c[:, :, :2] = np.matmul(xy, a.transpose(0, 2, 1))
        else:
            c[:, :, 0] *= sign[:, None]
    if invariance.scale:
        rest = c[:, 1:, :2]
        size = np.sqrt(np.einsum("npc,npc->np", rest, rest)).mean(axis=1)
        c *= (1.0 / np.maximum(size, _EPS))[:, None, None]
    return c.astype(landmarks.dtype, copy=False)


def _canonical_one(landmarks: np.ndarray, invariance: Invariance) -> np.ndarray:
    """``canonicalize`` of one hand (most Predict calls): the same arithmetic on Python floats, with
    mirror, rotation and scale folded into one matrix, so a call costs a handful of NumPy ops."""
    c = landmarks[0] - landmarks[0, WRIST]
    pts = c[:, :2].tolist()
    (ix, iy), (mx, my), (rx, ry), (px, py) = (pts[j] for j in PALM_BASE)
    sign = -1.0 if invariance.mirror and ix * py - iy * px < 0 else 1.0
    if invariance.rotation:
        vx, vy = (ix + mx + rx + px) * sign, iy + my + ry + py
        norm = max(math.sqrt(vx * vx + vy * vy), _EPS)
        ux, uy = vx / norm, vy / norm
        a, b, cc, d = -uy * sign, ux, -ux * sign, -uy  # as in canonicalize: R M
    else:
        a, b, cc, d = sign, 0.0, 0.0, 1.0
    k = 1.0
    if invariance.scale:  # rotation and mirror keep lengths: the size is the same before them
        k = 1.0 / max(sum(map(math.hypot, *zip(*pts[1:], strict=True))) / (len(pts) - 1), _EPS)
    m = [[a * k, b * k], [cc * k, d * k]]
    if c.shape[1] > 2:
        m = [[*m[0], 0.0], [*m[1], 0.0], [0.0, 0.0, k]]
    return (c @ np.array(m, c.dtype).T)[None].astype(landmarks.dtype, copy=False)


def mirror_image(landmarks: np.ndarray) -> np.ndarray:
    """The hands of a horizontally flipped image (x -> 1 - x in normalised coordinates)."""
    out = np.array(landmarks, dtype=np.float32, copy=True)
    out[..., 0] = 1.0 - out[..., 0]
    return out


def rotate_about_wrist(landmarks: np.ndarray, degrees: np.ndarray) -> np.ndarray:
    """Each hand turned in the image plane by its own angle (N degrees) about its wrist."""
    lm = np.array(landmarks, dtype=np.float32, copy=True)
    t = np.deg2rad(np.asarray(degrees, np.float64)).reshape(-1, 1)
    c, s = np.cos(t), np.sin(t)
    wrist = lm[:, WRIST : WRIST + 1, :2].copy()
    x, y = lm[:, :, 0] - wrist[:, :, 0], lm[:, :, 1] - wrist[:, :, 1]
    lm[:, :, 0] = (c * x - s * y + wrist[:, :, 0]).astype(np.float32)
    lm[:, :, 1] = (s * x + c * y + wrist[:, :, 1]).astype(np.float32)
    return lm


def scale_about_wrist(landmarks: np.ndarray, factors: np.ndarray) -> np.ndarray:
    """Each hand scaled in the image plane by its own factor (N) about its wrist (nearer or farther)."""
    lm = np.array(landmarks, dtype=np.float32, copy=True)
    f = np.asarray(factors, np.float32).reshape(-1, 1, 1)
    wrist = lm[:, WRIST : WRIST + 1, :2].copy()
    lm[:, :, :2] = (lm[:, :, :2] - wrist) * f + wrist
    return lm
