"""Training-time augmentation of raw landmarks, before canonicalisation.

Canonical pose removes mirror, in-plane rotation and scale exactly, so those three are applied for
robustness at its edges (a palm axis bent by a noisy wrist, a hand seen edge-on). What it cannot
remove is augmented for real: the hand turned out of the image plane (yaw and pitch, using
MediaPipe's z: an edge-on palm whose chirality, and so its canonical mirror, flips), landmark jitter,
stretch along one image axis (camera aspect) and fingertips dropped onto their last joint (occluded
or guessed by MediaPipe).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hagil_service.learning.features.canonical import mirror_image, rotate_about_wrist, scale_about_wrist

FINGERTIPS = np.array([4, 8, 12, 16, 20])


@dataclass(frozen=True)
class Augment:
    mirror: float = 0.5  # probability
    out_of_plane_deg: float = 30.0  # yaw and pitch about the wrist
    rotation_deg: float = 45.0
    scale: tuple[float, float] = (0.5, 2.0)
    stretch: float = 0.15  # x / y scaled by 1 +- this
    jitter: float = 0.03  # landmark noise, as a share of the hand's size
    occlude: float = 0.2  # probability of dropping 1-2 fingertips onto their last joint


def augment(lm: np.ndarray, rng: np.random.Generator, a: Augment) -> np.ndarray:
    """An augmented copy of N x 21 x 3 landmarks (z = 0 where a data set has none)."""
    n = len(lm)
    out = _out_of_plane(np.array(lm, np.float32, copy=True), rng, a.out_of_plane_deg)
    flip = rng.random(n) < a.mirror
    out[flip] = mirror_image(out[flip])
    out = rotate_about_wrist(out, rng.uniform(-a.rotation_deg, a.rotation_deg, n))
    out = scale_about_wrist(out, np.exp(rng.uniform(np.log(a.scale[0]), np.log(a.scale[1]), n)))
    wrist = out[:, :1, :2]
    stretch = 1.0 + rng.uniform(-a.stretch, a.stretch, (n, 1, 2)).astype(np.float32)
    out[:, :, :2] = (out[:, :, :2] - wrist) * stretch + wrist
    size = np.linalg.norm(out[:, 1:, :2] - out[:, :1, :2], axis=2).mean(axis=1)
    out[:, :, :2] += (rng.standard_normal((n, 21, 2)) * (a.jitter * size)[:, None, None]).astype(np.float32)
    hit = np.flatnonzero(rng.random(n) < a.occlude)
    for k in (1, 2):
        tips = FINGERTIPS[rng.integers(0, 5, len(hit))]
        rows = hit if k == 1 else hit[rng.random(len(hit)) < 0.5]
        tips = tips[: len(rows)]
        out[rows, tips] = out[rows, tips - 1]
    return out


def _out_of_plane(lm: np.ndarray, rng: np.random.Generator, degrees: float) -> np.ndarray:
    """Each hand turned about the wrist by a random yaw (about y) and pitch (about x), then seen
    from the front again (its x, y; z kept)."""
    n = len(lm)
    yaw, pitch = (np.deg2rad(rng.uniform(-degrees, degrees, (2, n, 1)))).astype(np.float32)
    c = lm - lm[:, :1]
    x, y, z = c[:, :, 0], c[:, :, 1], c[:, :, 2]
    x, z = np.cos(yaw) * x + np.sin(yaw) * z, -np.sin(yaw) * x + np.cos(yaw) * z
    y, z = np.cos(pitch) * y - np.sin(pitch) * z, np.sin(pitch) * y + np.cos(pitch) * z
    return (np.stack([x, y, z], axis=2) + lm[:, :1]).astype(np.float32)
