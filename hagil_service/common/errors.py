"""Exception types the core raises; the transport maps each to a status code."""


class HagilError(Exception):
    """Base of every error the core raises on purpose."""


class InvalidInputError(HagilError, ValueError):
    """The caller sent something malformed (shape, NaN, empty task, bad parameter)."""


class AlreadyExistsError(HagilError):
    """A class, model or version with that name already exists."""


class NotFoundError(HagilError, LookupError):
    """A model, version, class or plugin that does not exist."""


class FailedPreconditionError(HagilError):
    """The request is valid but the object is not in a state to serve it (e.g. untrained model)."""


class ResourceExhaustedError(HagilError):
    """A configured limit was hit (queue full, too many classes)."""


class ExportNotSupportedError(FailedPreconditionError):
    """The model's strategy does not declare how its scores are exported (e.g. to ONNX)."""


class PermissionDeniedError(HagilError):
    """The caller's token may not do this (raised where an interceptor cannot abort first)."""
