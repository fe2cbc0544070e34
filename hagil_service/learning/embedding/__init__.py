"""Pretrained hand-shape embeddings behind a plugin group (``hagil.embeddings``)."""

from hagil_service.learning.embedding.base import EmbeddedFeatures, Embedding
from hagil_service.learning.embedding.registry import (
    EMBEDDING_GROUP,
    available_embeddings,
    load_embedding,
    register_embedding,
)

__all__ = [
    "EMBEDDING_GROUP",
    "EmbeddedFeatures",
    "Embedding",
    "available_embeddings",
    "load_embedding",
    "register_embedding",
]
