"""Server interceptors, in the order they wrap each call (first = outermost).

The seam for cross-cutting concerns: observability (metrics, tracing, access logs) and security
(authentication, rate limits) add their interceptors to ``default_interceptors`` rather than to the
servicer, so the servicer stays a translation layer.
"""

from __future__ import annotations

from collections.abc import Callable

import grpc

from hagil_service.config import HagilSettings
from hagil_service.observability.service import metrics_interceptor
from hagil_service.server.handlers import malformed_interceptor
from hagil_service.server.security.auth import auth_interceptor
from hagil_service.serving.limits.limits import deadline_interceptor

InterceptorFactory = Callable[[HagilSettings], "grpc.ServerInterceptor | None"]

INTERCEPTOR_FACTORIES: list[InterceptorFactory] = [
    metrics_interceptor,
    malformed_interceptor,  # before auth: it reads the request
    auth_interceptor,
    deadline_interceptor,
]
"""Factories called once per server; one that returns None adds nothing (e.g. feature turned off)."""


def default_interceptors(settings: HagilSettings) -> list[grpc.ServerInterceptor]:
    out = []
    for factory in INTERCEPTOR_FACTORIES:
        interceptor = factory(settings)
        if interceptor is not None:
            out.append(interceptor)
    return out
