"""Client-side exceptions: one per gRPC status code the service uses, all ``HagilRpcError``."""

from __future__ import annotations

import grpc


class HagilRpcError(Exception):
    """A call failed; ``code`` is the gRPC status code, ``details`` the server's message."""

    code: grpc.StatusCode = grpc.StatusCode.UNKNOWN

    def __init__(self, details: str, code: grpc.StatusCode | None = None) -> None:
        super().__init__(details)
        self.details = details
        if code is not None:
            self.code = code

    def __str__(self) -> str:
        return f"{self.code.name}: {self.details}"


class InvalidArgumentError(HagilRpcError):
    code = grpc.StatusCode.INVALID_ARGUMENT


class NotFoundError(HagilRpcError):
    code = grpc.StatusCode.NOT_FOUND


class AlreadyExistsError(HagilRpcError):
    code = grpc.StatusCode.ALREADY_EXISTS


class FailedPreconditionError(HagilRpcError):
    code = grpc.StatusCode.FAILED_PRECONDITION


class ResourceExhaustedError(HagilRpcError):
    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class DeadlineExceededError(HagilRpcError):
    code = grpc.StatusCode.DEADLINE_EXCEEDED


class UnavailableError(HagilRpcError):
    code = grpc.StatusCode.UNAVAILABLE


class AbortedError(HagilRpcError):
    code = grpc.StatusCode.ABORTED


class DataLossError(HagilRpcError):
    code = grpc.StatusCode.DATA_LOSS


class InternalError(HagilRpcError):
    code = grpc.StatusCode.INTERNAL


class UnauthenticatedError(HagilRpcError):
    """No, malformed or unknown credentials."""

    code = grpc.StatusCode.UNAUTHENTICATED


class PermissionDeniedError(HagilRpcError):
    """Valid credentials without the role, or the model scope, the call needs."""

    code = grpc.StatusCode.PERMISSION_DENIED


class CancelledError(HagilRpcError):
    code = grpc.StatusCode.CANCELLED


_BY_CODE: dict[grpc.StatusCode, type[HagilRpcError]] = {
    cls.code: cls
    for cls in (
        InvalidArgumentError,
        NotFoundError,
        AlreadyExistsError,
        FailedPreconditionError,
        ResourceExhaustedError,
        DeadlineExceededError,
        UnavailableError,
        AbortedError,
        DataLossError,
        InternalError,
        CancelledError,
        UnauthenticatedError,
        PermissionDeniedError,
    )
}


def from_grpc(exc: grpc.RpcError) -> HagilRpcError:
    """The typed error for a failed call (HagilRpcError with the raw code for unusual ones)."""
    code = exc.code() if hasattr(exc, "code") else grpc.StatusCode.UNKNOWN
    details = (exc.details() if hasattr(exc, "details") else None) or str(exc)
    cls = _BY_CODE.get(code)
    return cls(details) if cls is not None else HagilRpcError(details, code)
