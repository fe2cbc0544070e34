"""A test interceptor that says when the server is done with a call, so a test can wait for that
instead of sleeping before a negative check ("nothing was logged", "the handler never ran")."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import grpc

from hagil_service.common.wrapping import Behavior, WrappingInterceptor


class CallsFinished(WrappingInterceptor):
    """Put it first in a server's interceptors: it records each call's method once everything after
    it (the other interceptors, the servicer, its error handling and logging) returned or raised."""

    def __init__(self) -> None:
        super().__init__()
        self.methods: list[str] = []
        self.seen: list[str] = []  # calls whose handler was looked up (every interceptor after this ran)
        self._cond = threading.Condition()

    def intercept_service(self, continuation: Any, handler_call_details: grpc.HandlerCallDetails) -> Any:
        handler = super().intercept_service(continuation, handler_call_details)
        with self._cond:
            self.seen.append(handler_call_details.method)
            self._cond.notify_all()
        return handler

    def _done(self, method: str) -> None:
        with self._cond:
            self.methods.append(method)
            self._cond.notify_all()

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        if kind.endswith("_stream"):

            def streaming(request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
                try:
                    yield from behavior(request, context)
                finally:
                    self._done(method)

            return streaming

        def unary(request: Any, context: grpc.ServicerContext) -> Any:
            try:
                return behavior(request, context)
            finally:
                self._done(method)

        return unary

    def wait_for(self, name: str, count: int = 1, timeout: float = 30.0, *, seen: bool = False) -> None:
        """Block until ``count`` calls of the method named ``name`` (e.g. "Predict") finished (or,
        ``seen``: were looked up; gRPC does not run the handler of a call cancelled by then)."""
        calls = self.seen if seen else self.methods
        with self._cond:
            done = self._cond.wait_for(
                lambda: sum(m.rsplit("/", 1)[-1] == name for m in calls) >= count, timeout
            )
        assert done, f"the server did not get {count} {name} call(s) within {timeout} s: {calls}"
