"""Synthetic hand landmarks for unit tests (never for accuracy claims)."""

from __future__ import annotations

import numpy as np

SHARED = __import__("pathlib").Path(__file__).resolve().parents[1].parent / "shared" / "datasets"


def synthetic_gestures(num_classes: int, per_class: int, seed: int = 0, dims: int = 2, noise: float = 0.01):
    """Each class is a random 'pose' (21 points) jittered, shifted and scaled per sample."""
    rng = np.random.default_rng(seed)
    poses = rng.uniform(0.2, 0.8, size=(num_classes, 21, dims)).astype(np.float32)
    out = {}
    for c in range(num_classes):
        base = poses[c][None].repeat(per_class, axis=0)
        jitter = rng.normal(0, noise, size=base.shape)
        shift = rng.uniform(-0.1, 0.1, size=(per_class, 1, dims))
        out[f"g{c}"] = (base + jitter + shift).astype(np.float32)
    return out
