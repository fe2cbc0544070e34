"""The errors the landmark code raises, and the base of every error the service raises on purpose.

They live here, in the small package that the client shares with the service, so that a landmark
backend raises the very classes the service maps to status codes: ``hagil_service.common.errors`` re-exports
them (``hagil_service.common.errors.InvalidInputError is hagil_landmarks.errors.InvalidInputError``) and adds
the service's own.
"""


class HagilError(Exception):
    """Base of every error the core raises on purpose."""


class InvalidInputError(HagilError, ValueError):
    """The caller sent something malformed (shape, NaN, empty task, bad parameter)."""


class NotFoundError(HagilError, LookupError):
    """A model, version, class or plugin that does not exist."""


class FailedPreconditionError(HagilError):
    """The request is valid but the object is not in a state to serve it (e.g. untrained model)."""


class ResourceExhaustedError(HagilError):
    """A configured limit was hit (queue full, too many classes)."""
