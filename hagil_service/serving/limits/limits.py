"""Request limits and the deadline interceptor; the per-server counts live in the job runner.

Per-request limits (message size, image bytes and pixels, images, landmark rows and classes per
request, classes per model, queue length per model) are checked where the request is read, with
the helpers here (``check_rows``, ``check_images``, ``check_note``) and in ``decode_image``. The
limits that span requests (models and AddClass jobs per server) are counted by the job runner
(``JobRunner.admit``) under its queue-table lock. This module also holds the interceptor that
refuses work whose deadline has already passed.
"""

from __future__ import annotations

import logging
import unicodedata
from typing import TYPE_CHECKING, Any

import grpc

from hagil_service.common.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.common.naming import validate_class_name
from hagil_service.common.wrapping import Behavior, WrappingInterceptor

if TYPE_CHECKING:
    from hagil_service.config import HagilSettings, LimitsSettings

log = logging.getLogger("hagil.limits")


def check_note(limits: LimitsSettings, note: str, what: str = "note") -> None:
    if len(note) > limits.max_note_chars:
        raise InvalidInputError(f"{what} has {len(note)} characters; the limit is {limits.max_note_chars}")


def check_subject(limits: LimitsSettings, subject: str) -> None:
    """A subject tag is an id, bounded like a name (it is stored with the person's samples). The
    message never quotes the tag: it may identify the person."""
    if len(subject) > limits.max_subject_chars:
        raise InvalidInputError(
            f"the subject tag has {len(subject)} characters; the limit is {limits.max_subject_chars} "
            "(limits.max_subject_chars): tag samples with a short id of the person, not their data"
        )
    if any(unicodedata.category(ch)[0] == "C" for ch in subject):
        raise InvalidInputError("the subject tag holds control, format or unassigned characters")


def check_class_names(names: list[str]) -> None:
    """No control, invisible or bidi characters (``hagil_service.common.naming``)."""
    for name in names:
        validate_class_name(name)


def check_rows(limits: LimitsSettings, rows: int) -> None:
    if rows > limits.max_landmarks_per_request:
        raise ResourceExhaustedError(
            f"{rows} landmark rows in one request; the limit is {limits.max_landmarks_per_request}"
        )


def check_images(limits: LimitsSettings, count: int) -> None:
    if count > limits.max_images_per_request:
        raise ResourceExhaustedError(
            f"{count} images in one request; the limit is {limits.max_images_per_request}"
        )


class DeadlineInterceptor(WrappingInterceptor):
    """Ends a call DEADLINE_EXCEEDED, unworked, when its deadline passed before a thread took it.

    Under load, calls wait in gRPC's queue for a handler thread; answering those whose caller has
    already given up would only delay the ones still waiting.
    """

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        return _checked(behavior, method)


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
