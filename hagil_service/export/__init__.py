"""Export of a model version to ONNX, for inference without the server (robots, edge devices)."""

from hagil_service.errors import ExportNotSupportedError
from hagil_service.export.onnx_export import (
    DEFAULT_TARGET,
    LABELS,
    SCORES,
    TARGETS,
    export_learner,
    export_version,
    read_metadata,
)
from hagil_service.export.runtime import OnnxScorer

__all__ = [
    "DEFAULT_TARGET",
    "LABELS",
    "SCORES",
    "TARGETS",
    "ExportNotSupportedError",
    "OnnxScorer",
    "export_learner",
    "export_version",
    "read_metadata",
]
