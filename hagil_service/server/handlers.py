"""Requests that cannot be parsed get INVALID_ARGUMENT saying what was wrong, before the servicer."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import grpc

from hagil_service.common.errors import InvalidInputError
from hagil_service.common.wrapping import HAGIL_SERVICES, Behavior, WrappingInterceptor


class _Malformed:
    """What a request that failed to parse becomes, so the call can end INVALID_ARGUMENT."""

    __slots__ = ("problem",)

    def __init__(self, problem: str) -> None:
        self.problem = problem


def _tolerant(deserializer: Callable[[bytes], Any] | None) -> Callable[[bytes], Any] | None:
    if deserializer is None:
        return None

    def parse(data: bytes) -> Any:
        try:
            return deserializer(data)
        except Exception as exc:
            return _Malformed(f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)

    return parse


def _invalid(method: str, problem: str) -> str:
    return f"the request is not a valid {method.rpartition('/')[2]} request message ({problem})"


class MalformedRequestInterceptor(WrappingInterceptor):
    """Bytes that do not parse as the request message end INVALID_ARGUMENT, not INTERNAL.

    gRPC itself answers INTERNAL ("Exception deserializing request!") and logs a traceback; a
    malformed request is the caller's mistake, and fuzzed or hostile input must not fill the log.
    """

    def intercept(
        self, handler: grpc.RpcMethodHandler, details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler:
        if handler.request_streaming and not details.method.startswith(HAGIL_SERVICES):
            return handler  # only our servicers turn the error raised mid-stream into a status
        return super().intercept(handler, details)

    def build(self, handler: grpc.RpcMethodHandler, method: str) -> grpc.RpcMethodHandler:
        wrapped = super().build(handler, method)
        return wrapped._replace(request_deserializer=_tolerant(handler.request_deserializer))

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        return _rejecting(behavior, kind, method)


def _rejecting(behavior: Behavior, kind: str, method: str) -> Behavior:
    if kind.startswith("stream_"):

        def checked_stream(requests: Any) -> Any:
            for i, request in enumerate(requests):
                if isinstance(request, _Malformed):
                    raise InvalidInputError(f"message {i}: " + _invalid(method, request.problem))
                yield request

        return lambda requests, context: behavior(checked_stream(requests), context)

    def unary(request: Any, context: grpc.ServicerContext) -> Any:
        if isinstance(request, _Malformed):
            context.abort(grpc.StatusCode.INVALID_ARGUMENT, _invalid(method, request.problem))
        return behavior(request, context)

    return unary


def malformed_interceptor(settings: Any) -> MalformedRequestInterceptor:
    """Factory for ``service.interceptors`` (always on)."""
    return MalformedRequestInterceptor()
