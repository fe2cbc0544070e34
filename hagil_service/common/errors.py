"""Exception types the core raises; the transport maps each to a status code.

The base ``HagilError`` and the errors the landmark code raises too are defined in the small
``hagil_landmarks`` package (shared with the stand-alone client) and are the same classes here.
"""

from hagil_landmarks.errors import (
    FailedPreconditionError,
    HagilError,
    InvalidInputError,
    NotFoundError,
    ResourceExhaustedError,
)

__all__ = [
    "AlreadyExistsError",
    "ExportNotSupportedError",
    "FailedPreconditionError",
    "HagilError",
    "InvalidInputError",
    "NotFoundError",
    "PermissionDeniedError",
    "ResourceExhaustedError",
]


class AlreadyExistsError(HagilError):
    """A class, model or version with that name already exists."""


class ExportNotSupportedError(FailedPreconditionError):
    """The model's strategy does not declare how its scores are exported (e.g. to ONNX)."""


class PermissionDeniedError(HagilError):
    """The caller's token may not do this (raised where an interceptor cannot abort first)."""
