"""Errors of the service layer and the one table that maps every error to a gRPC status code.

The core raises ``hagil_service.common.errors`` types; this module adds the few that only a server has
(shutting down, a worker that died, a lost update) and the mapping the transport applies. Keeping the
table here, with no grpc import, lets the client and tests share the same names.
"""

from __future__ import annotations

from hagil_service.common.errors import (
    AlreadyExistsError,
    FailedPreconditionError,
    HagilError,
    InvalidInputError,
    NotFoundError,
    PermissionDeniedError,
    ResourceExhaustedError,
)
from hagil_service.registry.storage import IntegrityError, VersionConflictError


class UnavailableError(HagilError):
    """The server cannot take the call now (starting, shutting down); the client may retry."""


class AbortedError(HagilError):
    """The operation was abandoned (e.g. a training worker died); nothing was
    committed, and sending the request again is safe."""


class DeadlineExceededError(HagilError, TimeoutError):
    """The call's deadline passed before the work was done."""


class CancelledError(HagilError):
    """The caller cancelled the call or went away; the work was dropped."""


# Most specific first: the first matching class decides the code.
STATUS_OF: tuple[tuple[type[BaseException], str], ...] = (
    (VersionConflictError, "ABORTED"),
    (AbortedError, "ABORTED"),
    (UnavailableError, "UNAVAILABLE"),
    (IntegrityError, "DATA_LOSS"),
    (InvalidInputError, "INVALID_ARGUMENT"),
    (AlreadyExistsError, "ALREADY_EXISTS"),
    (NotFoundError, "NOT_FOUND"),
    (FailedPreconditionError, "FAILED_PRECONDITION"),
    (ResourceExhaustedError, "RESOURCE_EXHAUSTED"),
    (TimeoutError, "DEADLINE_EXCEEDED"),
    (CancelledError, "CANCELLED"),
    (PermissionDeniedError, "PERMISSION_DENIED"),
)


def status_name(exc: BaseException) -> str | None:
    """The gRPC status code name for an error the service raises on purpose; None for a bug."""
    for cls, name in STATUS_OF:
        if isinstance(exc, cls):
            return name
    return None


ERROR_BY_NAME: dict[str, type[HagilError]] = {
    cls.__name__: cls
    for cls in (
        AlreadyExistsError,
        FailedPreconditionError,
        InvalidInputError,
        NotFoundError,
        ResourceExhaustedError,
        IntegrityError,
        UnavailableError,
        AbortedError,
        VersionConflictError,
        DeadlineExceededError,
        CancelledError,
    )
}
"""Lets a training worker process send an error back by name and the server raise the same type."""
