"""Versioned model registry: an append-only catalogue of immutable versions plus their files.

Storage sits behind two small interfaces (``Catalogue`` for metadata, ``BlobStore`` for bytes);
the embedded default is SQLite plus content-addressed files under a data directory.
"""

from hagil_service.registry.registry import GcReport, ModelRegistry
from hagil_service.registry.storage import (
    BlobStore,
    Catalogue,
    IntegrityError,
    LocalBlobStore,
    VersionConflictError,
)
from hagil_service.registry.types import (
    AccuracyFigures,
    ModelRecord,
    RetentionPolicy,
    VersionMeta,
    VersionRecord,
    validate_model_id,
)

__all__ = [
    "AccuracyFigures",
    "BlobStore",
    "Catalogue",
    "GcReport",
    "IntegrityError",
    "LocalBlobStore",
    "ModelRecord",
    "ModelRegistry",
    "RetentionPolicy",
    "VersionConflictError",
    "VersionMeta",
    "VersionRecord",
    "validate_model_id",
]
