"""What every RPC handler does with its call: abort with the status its error maps to, guard a
handler so no exception escapes as UNKNOWN, read the deadline, name the caller, end a stream."""

from __future__ import annotations

import functools
import hashlib
import inspect
import logging
import uuid
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

import grpc

from hagil_service.common.status import clip_message
from hagil_service.serving.errors import status_name
from hagil_service.serving.limits.deadline import CallDeadline

log = logging.getLogger("hagil.rpc")
F = TypeVar("F", bound=Callable[..., Any])


def abort_with(context: grpc.ServicerContext, exc: BaseException, method: str) -> None:
    """Abort the call with the status code of ``exc`` (INTERNAL, logged with an id, for a bug)."""
    name = status_name(exc)
    if name is not None:
        context.abort(grpc.StatusCode[name], clip_message(str(exc) or type(exc).__name__))
    error_id = uuid.uuid4().hex[:10]
    log.error("%s failed with an unexpected error (error id %s)", method, error_id, exc_info=exc)
    context.abort(
        grpc.StatusCode.INTERNAL,
        f"internal error {error_id} ({type(exc).__name__}); the server log has the details",
    )


def _guarded(fn: F) -> F:
    """Map exceptions of a unary or streaming handler to status codes."""
    method = fn.__name__
    if inspect.isgeneratorfunction(fn):

        @functools.wraps(fn)
        def stream(self: Any, request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
            try:
                yield from fn(self, request, context)
            except Exception as exc:
                if not context.is_active():  # the client cancelled or went away: not a server bug
                    log.debug("%s ended: the client cancelled or disconnected (%r)", method, exc)
                    return
                abort_with(context, exc, method)

        stream.__hagil_guarded__ = True  # type: ignore[attr-defined]
        return stream  # type: ignore[return-value]

    @functools.wraps(fn)
    def unary(self: Any, request: Any, context: grpc.ServicerContext) -> Any:
        try:
            return fn(self, request, context)
        except Exception as exc:
            abort_with(context, exc, method)

    unary.__hagil_guarded__ = True  # type: ignore[attr-defined]
    return unary  # type: ignore[return-value]


def call_deadline(context: grpc.ServicerContext) -> CallDeadline:
    """The call's deadline and cancellation for the core, which never sees a grpc object."""
    return CallDeadline(context.time_remaining, lambda: not context.is_active())


def caller_key(context: grpc.ServicerContext) -> str:
    """Who holds a stream place: the bearer token (as a digest), else the connection."""
    for key, value in context.invocation_metadata() or ():
        if key.lower() == "authorization" and isinstance(value, str):
            return "token:" + hashlib.sha256(value.encode("utf-8")).hexdigest()[:32]
    return "peer:" + context.peer()


def end_call(context: grpc.ServicerContext, message: str) -> None:
    """End a call from another thread (the stream watchdog) with DEADLINE_EXCEEDED and ``message``.

    ``ServicerContext.abort`` only works from the handler's own thread, which is blocked waiting
    for the caller; the call object's cancel with a status ends it and wakes that thread. Without
    it (another grpc implementation) the call is cancelled plainly."""
    call = getattr(getattr(context, "_rpc_event", None), "call", None)
    try:
        from grpc._cython import cygrpc

        call.cancel(cygrpc.StatusCode.deadline_exceeded, message)  # type: ignore[union-attr]
    except Exception:
        context.cancel()
