"""The RPC metrics (requests by code, duration, in flight, stream messages) and the gRPC server
interceptor that feeds them. Nothing here reads the service's models."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from typing import Any

import grpc
from prometheus_client import Counter, Gauge, Histogram, disable_created_metrics

from hagil_service.common.wrapping import Behavior, WrappingInterceptor

disable_created_metrics()  # no *_created series: half the output, and Prometheus does not need them

RPC_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300)
# ----- RPCs (fed by MetricsInterceptor) ----------------------------------------------------------------
RPC_REQUESTS = Counter("hagil_rpc_requests", "RPCs handled, by final status code", ["service", "rpc", "code"])
RPC_DURATION = Histogram(
    "hagil_rpc_duration_seconds",
    "Time from the call reaching the handler to its last response (whole stream for streaming RPCs)",
    ["service", "rpc", "code"],
    buckets=RPC_BUCKETS,
)
RPC_IN_FLIGHT = Gauge("hagil_rpc_in_flight_requests", "RPCs being handled now", ["service", "rpc"])
RPC_RECEIVED = Counter(
    "hagil_rpc_stream_messages_received", "Messages received on client-streaming RPCs", ["service", "rpc"]
)
RPC_SENT = Counter(
    "hagil_rpc_stream_messages_sent", "Messages sent on server-streaming RPCs", ["service", "rpc"]
)


def _code_name(context: grpc.ServicerContext, default: str) -> str:
    code = context.code()  # set by abort() or set_code(); None when the handler set nothing
    if isinstance(code, grpc.StatusCode):
        return code.name
    return default


class _RpcMetrics:
    """The metric children of one method, resolved once so a call costs dict look-ups only."""

    __slots__ = ("_by_code", "in_flight", "labels", "received", "sent")

    def __init__(self, service: str, rpc: str, stream_in: bool, stream_out: bool) -> None:
        self.labels = (service, rpc)
        self.in_flight = RPC_IN_FLIGHT.labels(service, rpc)
        self.received = RPC_RECEIVED.labels(service, rpc) if stream_in else None
        self.sent = RPC_SENT.labels(service, rpc) if stream_out else None
        self._by_code: dict[str, tuple[Any, Any]] = {}

    def begin(self, request: Any) -> tuple[Any, float]:
        """A call starts: its request (its messages counted as they are read, when it streams) and
        the time it started."""
        if self.received is not None:
            request = _counted(request, self.received)
        self.in_flight.inc()
        return request, time.perf_counter()

    def end(self, code: str, t0: float) -> None:
        """The call that ``begin`` started at ``t0`` ended with status ``code``."""
        self.in_flight.dec()
        self.done(code, time.perf_counter() - t0)

    def done(self, code: str, seconds: float) -> None:
        pair = self._by_code.get(code)
        if pair is None:
            pair = self._by_code[code] = (
                RPC_REQUESTS.labels(*self.labels, code),
                RPC_DURATION.labels(*self.labels, code),
            )
        pair[0].inc()
        pair[1].observe(seconds)


class MetricsInterceptor(WrappingInterceptor):
    """Counts every RPC by final status code, times it, and tracks those in flight.

    Works for the four kinds of method: a streaming response is timed until its last message (or
    until the client goes away: CANCELLED), a streaming request counts the messages it reads.
    """

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        service, _, rpc = method.lstrip("/").rpartition("/")
        stream_in, stream_out = kind.startswith("stream_"), kind.endswith("_stream")
        m = _RpcMetrics(service or "unknown", rpc or method, stream_in, stream_out)
        return _streaming(behavior, m) if stream_out else _unary(behavior, m)


def _counted(requests: Iterator[Any], counter: Any) -> Iterator[Any]:
    for r in requests:
        counter.inc()
        yield r


def _unary(behavior: Callable[..., Any], m: _RpcMetrics) -> Callable[..., Any]:
    def handle(request: Any, context: grpc.ServicerContext) -> Any:
        request, t0 = m.begin(request)
        code = "OK"
        try:
            return behavior(request, context)
        except BaseException:
            code = _code_name(context, "UNKNOWN")
            raise
        finally:
            if code == "OK":
                code = _code_name(context, "OK")
            m.end(code, t0)

    return handle


def _streaming(behavior: Callable[..., Iterator[Any]], m: _RpcMetrics) -> Callable[..., Any]:
    def handle(request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        request, t0 = m.begin(request)
        code = ""
        try:
            sent = m.sent
            assert sent is not None
            for response in behavior(request, context):
                sent.inc()
                yield response
        except GeneratorExit:  # the client went away, gRPC closed the stream
            code = "CANCELLED"
            raise
        except BaseException:
            code = _code_name(context, "UNKNOWN")
            raise
        finally:
            if not code:
                code = _code_name(context, "OK" if context.is_active() else "CANCELLED")
            m.end(code, t0)

    return handle
