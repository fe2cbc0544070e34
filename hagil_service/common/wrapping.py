"""Wrapping the behaviour of a grpc.RpcMethodHandler, whatever its kind, and the interceptor base.

``WrappingInterceptor`` is the one ``intercept_service`` skeleton of the project's interceptors
(malformed requests, auth, deadlines, metrics): resolve the handler, pass unknown methods through,
and reuse the wrapped handler of a method (built once, a dict look-up per call after that).
Subclasses say how a behaviour is wrapped (``wrap``), or, when it depends on the call (auth: the
caller's token), override ``intercept``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import grpc

HAGIL_SERVICES = "/hagil."
Behavior = Callable[[Any, grpc.ServicerContext], Any]

_FACTORY = {
    "unary_unary": grpc.unary_unary_rpc_method_handler,
    "unary_stream": grpc.unary_stream_rpc_method_handler,
    "stream_unary": grpc.stream_unary_rpc_method_handler,
    "stream_stream": grpc.stream_stream_rpc_method_handler,
}


def wrap_behavior(
    handler: grpc.RpcMethodHandler, wrap: Callable[[Behavior, str], Behavior]
) -> grpc.RpcMethodHandler:
    """A handler like ``handler`` whose behaviour is ``wrap(behaviour, kind)``.

    ``kind`` is "unary_unary", "unary_stream", "stream_unary" or "stream_stream": a wrapper may need
    to know whether the request is an iterator. A wrapper that aborts must do so before it returns
    (not lazily inside a response iterator), so the abort is the call's final status.
    """
    for kind, factory in _FACTORY.items():
        behavior = getattr(handler, kind)
        if behavior is not None:
            return factory(
                wrap(behavior, kind),
                request_deserializer=handler.request_deserializer,
                response_serializer=handler.response_serializer,
            )
    return handler


class HandlerCache:
    """Wrapped handlers by key, reused while the inner handler is the same object.

    An interceptor runs on every call; building a handler costs microseconds, reusing one a dict
    lookup. Keys must come from a small set (methods, token names), never from request data.
    """

    def __init__(self) -> None:
        self._entries: dict[Any, tuple[grpc.RpcMethodHandler, grpc.RpcMethodHandler]] = {}

    def get(
        self, key: Any, inner: grpc.RpcMethodHandler, build: Callable[[], grpc.RpcMethodHandler]
    ) -> grpc.RpcMethodHandler:
        hit = self._entries.get(key)
        if hit is not None and hit[0] is inner:
            return hit[1]
        wrapped = build()
        self._entries[key] = (inner, wrapped)
        return wrapped


Continuation = Callable[[grpc.HandlerCallDetails], "grpc.RpcMethodHandler | None"]


class WrappingInterceptor(grpc.ServerInterceptor):
    def __init__(self) -> None:
        self._cache = HandlerCache()

    def intercept_service(
        self, continuation: Continuation, handler_call_details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler | None:
        handler = continuation(handler_call_details)
        if handler is None:  # unknown method: gRPC answers UNIMPLEMENTED itself
            return None
        return self.intercept(handler, handler_call_details)

    def intercept(
        self, handler: grpc.RpcMethodHandler, details: grpc.HandlerCallDetails
    ) -> grpc.RpcMethodHandler:
        """The handler this call runs; by default the method's wrapped handler, built once."""
        method = details.method
        return self._cache.get(method, handler, lambda: self.build(handler, method))

    def build(self, handler: grpc.RpcMethodHandler, method: str) -> grpc.RpcMethodHandler:
        return wrap_behavior(handler, lambda behavior, kind: self.wrap(behavior, kind, method))

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        """``behavior`` of ``method`` (of ``kind``, see ``wrap_behavior``) with this interceptor's work."""
        raise NotImplementedError
