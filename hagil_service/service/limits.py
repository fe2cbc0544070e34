"""Limits that need more than one request to check: models and jobs per server, and deadlines.

Per-request limits (message size, image bytes and pixels, images, landmark rows and classes per
request, classes per model, queue length per model) are checked where the request is read, in
``ModelManager`` and ``decode_image``. This module holds what spans requests: the number of models
and of AddClass jobs a server holds (each queued job keeps its samples in memory), the free-text
size of notes, and the interceptor that refuses work whose deadline has already passed.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import grpc

from hagil_service.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.naming import validate_class_name
from hagil_service.service.errors import UnavailableError
from hagil_service.service.handlers import Behavior, HandlerCache, wrap_behavior

if TYPE_CHECKING:
    from hagil_service.config import HagilSettings, LimitsSettings
    from hagil_service.service.jobs import Job
    from hagil_service.service.manager import ModelManager, _ModelSlot

log = logging.getLogger("hagil.limits")
MAX_MESSAGE_CHARS = 1000


def clip_message(text: str, limit: int = MAX_MESSAGE_CHARS) -> str:
    """A status message cut to ``limit`` characters: messages quote what the caller sent, and gRPC
    refuses metadata (where the message travels) beyond a few kilobytes, which would replace the
    real status with RESOURCE_EXHAUSTED."""
    if len(text) <= limit:
        return text
    return f"{text[: limit - 40]}... [{len(text) - limit + 40} more characters]"


def check_note(limits: LimitsSettings, note: str, what: str = "note") -> None:
    if len(note) > limits.max_note_chars:
        raise InvalidInputError(f"{what} has {len(note)} characters; the limit is {limits.max_note_chars}")


def check_class_names(names: list[str]) -> None:
    """No control, invisible or bidi characters (``hagil_service.naming``)."""
    for name in names:
        validate_class_name(name)


def admit_job(manager: ModelManager, slot: _ModelSlot, job: Job) -> None:
    """Queue ``job`` on ``slot`` unless the server-wide limits forbid it (RESOURCE_EXHAUSTED).

    Called by ``ModelManager.submit_add_class`` with ``slot.lock`` held; it reads the manager's
    slot table, so it lives next to the manager's internals on purpose. Counting and appending
    happen under the slot-table lock, so two requests creating two new models at once cannot both
    take the last place.
    """
    lim = manager.settings.limits
    spec = job.spec
    check_note(lim, spec.note)
    check_class_names([c.name for c in spec.classes])
    with manager._slots_lock:
        listed = manager._slots.get(slot.model_id)
        if listed is None:  # a refused request dropped the empty slot meanwhile: list it again
            manager._slots[slot.model_id] = slot
        elif listed is not slot:
            raise UnavailableError(f"model {spec.model_id!r} was being created by another call; send again")
        others = [s for s in manager._slots.values() if s is not slot]
        is_new = slot.current is None and not slot.queue and not slot.broken
        if is_new:
            models = sum(1 for s in others if s.current is not None or s.queue or s.broken)
            if models >= lim.max_models:
                raise ResourceExhaustedError(
                    f"the server already holds {models} models (limit {lim.max_models}); "
                    f"cannot create model {spec.model_id!r}"
                )
        jobs = len(slot.queue) + sum(len(s.queue) for s in others)
        if jobs >= lim.max_jobs_per_server:
            raise ResourceExhaustedError(
                f"{jobs} AddClass jobs are queued or running on this server (limit "
                f"{lim.max_jobs_per_server}); try again later"
            )
        slot.queue.append(job)


def forget_if_empty(manager: ModelManager, slot: _ModelSlot) -> None:
    """Drop ``slot`` when a refused AddClass created it and nothing else uses it: no phantom model
    stays listed (and slows every lookup) after a refusal. Same lock order as ``admit_job``."""
    with slot.lock, manager._slots_lock:
        empty = slot.current is None and not slot.queue and not slot.broken
        if empty and not manager._declared(slot.model_id) and manager._slots.get(slot.model_id) is slot:
            del manager._slots[slot.model_id]


class DeadlineInterceptor(grpc.ServerInterceptor):
    """Ends a call DEADLINE_EXCEEDED, unworked, when its deadline passed before a thread took it.

    Under load, calls wait in gRPC's queue for a handler thread; answering those whose caller has
    already given up would only delay the ones still waiting.
    """

    def __init__(self) -> None:
        self._cache = HandlerCache()

    def intercept_service(
        self,
        continuation: Callable[[grpc.HandlerCallDetails], grpc.RpcMethodHandler | None],
        handler_call_details: grpc.HandlerCallDetails,
    ) -> grpc.RpcMethodHandler | None:
        handler = continuation(handler_call_details)
        if handler is None:
            return None
        method = handler_call_details.method
        return self._cache.get(
            method, handler, lambda: wrap_behavior(handler, lambda behavior, kind: _checked(behavior, method))
        )


def _checked(behavior: Behavior, method: str) -> Behavior:
    def run(request: Any, context: grpc.ServicerContext) -> Any:
        if context.time_remaining() <= 0:
            log.debug("%s: deadline passed before the call started", method)
            context.abort(
                grpc.StatusCode.DEADLINE_EXCEEDED, "the call's deadline passed before the server started it"
            )
        return behavior(request, context)

    return run


def deadline_interceptor(settings: HagilSettings) -> DeadlineInterceptor:
    """Factory for ``service.interceptors`` (always on)."""
    return DeadlineInterceptor()
