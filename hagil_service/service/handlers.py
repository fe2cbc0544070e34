"""Wrapping the behaviour of a grpc.RpcMethodHandler, whatever its kind (for interceptors)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import grpc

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
