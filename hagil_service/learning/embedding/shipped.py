"""The embeddings this package ships (weights under ``weights/``, made by ``embedding.train``)."""

from __future__ import annotations

from pathlib import Path

from hagil_service.learning.embedding.base import Embedding

WEIGHTS_DIR = Path(__file__).resolve().parent / "weights"
HAND_V1 = WEIGHTS_DIR / "hand-v1.npz"


def hand_v1() -> Embedding:
    """hand-v1: pretrained (cross-entropy over a cosine head) on Massey, borisgraudt and kazuhito00
    (docs/RESULTS.md section 14)."""
    return Embedding.load(HAND_V1, "hand-v1")
