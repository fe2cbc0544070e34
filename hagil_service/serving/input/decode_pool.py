"""Decoding images within a memory budget, in a bounded pool, a few images of a request at a time.

A small file can declare a huge bitmap (a 6 KB 1-bit PNG of 7070 x 7070 decodes to 150 MB RGB), so
what a request costs is read from the image headers before anything is decoded: width x height x
bytes per decoded pixel (3 for RGB; 16-bit PNGs pass through a 6-byte intermediate, and JPEGs may
be rotated into a copy for their EXIF orientation). The sum over a request is checked against
``limits.max_decoded_bytes_per_request``, and every decode holds its share of a server-wide budget
(``limits.max_decoded_bytes_in_flight``, a semaphore over bytes) from before decoding until its
hands are found. Decoding and detection run in one bounded thread pool
(``limits.decode_workers``), at most ``limits.decode_parallel_per_request`` images of one request
at once, and the call's deadline or cancellation is checked before each image's decode and detect.
"""

from __future__ import annotations

import contextlib
import threading
from collections import deque
from collections.abc import Callable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from hagil_service.api.types import ImageData
from hagil_service.common.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.serving.limits.deadline import NO_DEADLINE, CallDeadline

if TYPE_CHECKING:
    from collections.abc import Iterator

    from hagil_service.config import LimitsSettings

T = TypeVar("T")
MiB = 1024 * 1024
DECODE_NICE = 10
BUDGET_WAIT_S = 30.0  # longest wait for decode memory when the call has no deadline


def decoded_bytes(data: bytes, max_pixels: int | None = None) -> int:
    """Peak bytes decoding ``data`` takes, from its header alone (InvalidInputError if unreadable
    or over ``max_pixels``)."""
    from hagil_service.landmarks.decode import probe_image

    fmt, width, height = probe_image(data)
    if max_pixels is not None and width * height > max_pixels:
        raise InvalidInputError(
            f"image has too many pixels: {width} x {height} = {width * height}, the limit is {max_pixels}"
        )
    per_pixel = 3
    if fmt == "PNG" and len(data) > 24 and data[24] == 16:
        per_pixel = 3 + 6  # 16-bit RGB, then 8-bit RGB
    elif fmt == "JPEG":
        per_pixel = 3 + 3  # decoded, then rotated into a copy (EXIF orientation)
    return width * height * per_pixel


def _lower_priority() -> None:
    """Decode threads run at a lower CPU priority (Linux: per-thread nice), so a flood of images
    delays other images, not the landmark Predicts and health checks beside them."""
    import os

    with contextlib.suppress(AttributeError, OSError):
        tid = threading.get_native_id()
        os.setpriority(os.PRIO_PROCESS, tid, os.getpriority(os.PRIO_PROCESS, tid) + DECODE_NICE)


class _Unreadable:
    """An image that could not be decoded, when the caller asked for the others to be answered."""

    def __init__(self, reason: str) -> None:
        self.reason = reason


class MemoryBudget:
    """A semaphore over bytes: ``hold(n)`` waits until ``n`` bytes fit under ``capacity``."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.used = 0
        self.peak = 0
        self._cond = threading.Condition()

    @contextlib.contextmanager
    def hold(self, n: int, deadline: CallDeadline, what: str) -> Iterator[None]:
        if n > self.capacity:
            raise ResourceExhaustedError(
                f"{what} would take {n / MiB:.0f} MiB to decode; the server decodes at most "
                f"{self.capacity / MiB:.0f} MiB at once (limits.max_decoded_bytes_in_flight): "
                "send a smaller image"
            )
        waited = 0.0
        with self._cond:
            while self.used + n > self.capacity:
                deadline.check(f"decoding {what}")
                if deadline.remaining() is None and waited >= BUDGET_WAIT_S:
                    raise ResourceExhaustedError(
                        f"the server is busy decoding other images; {what} waited {waited:.0f} s, "
                        "try again later"
                    )
                self._cond.wait(0.05)  # short waits: a cancelled caller stops waiting soon
                waited += 0.05
            self.used += n
            self.peak = max(self.peak, self.used)
        try:
            yield
        finally:
            with self._cond:
                self.used -= n
                self._cond.notify_all()


class ImageDecoder:
    """The server's decode pool and budget; ``map`` runs decode + ``work`` on each image."""

    def __init__(self, limits: LimitsSettings) -> None:
        self.limits = limits
        self.budget = MemoryBudget(limits.max_decoded_bytes_in_flight)
        self._pool = ThreadPoolExecutor(
            limits.decode_workers, thread_name_prefix="hagil-decode", initializer=_lower_priority
        )

    def close(self) -> None:
        self._pool.shutdown(wait=False, cancel_futures=True)

    def plan(
        self,
        images: Sequence[ImageData],
        what: str = "the request",
        unreadable: list[tuple[int, str]] | None = None,
    ) -> list[int | None]:
        """Each image's decode cost from its header; the request's sum checked against its limit.

        With ``unreadable``, an image whose header is refused is listed there (cost None) instead
        of failing the whole request."""
        lim = self.limits
        costs: list[int | None] = []
        for i, image in enumerate(images):
            try:
                if not image.data:
                    raise InvalidInputError("image is empty (0 bytes)")
                if len(image.data) > lim.max_image_bytes:
                    raise InvalidInputError(
                        f"image is too big: {len(image.data)} bytes, the limit is {lim.max_image_bytes}"
                    )
                costs.append(decoded_bytes(image.data, lim.max_image_pixels))
            except InvalidInputError as exc:
                if unreadable is None:
                    raise InvalidInputError(f"{image.describe(i)}: {exc}") from None
                unreadable.append((i, f"{image.describe(i)}: {exc}"))
                costs.append(None)
        total = sum(c for c in costs if c is not None)
        if total > lim.max_decoded_bytes_per_request:
            raise ResourceExhaustedError(
                f"{what} would decode to {total / MiB:.0f} MiB of pixels ({len(images)} images); the limit "
                f"is {lim.max_decoded_bytes_per_request / MiB:.0f} MiB per request "
                "(limits.max_decoded_bytes_per_request): send fewer or smaller images per request"
            )
        return costs

    def decode(self, image: ImageData, index: int) -> np.ndarray:
        from hagil_service.landmarks import decode_image

        lim = self.limits
        try:
            return decode_image(image.data, max_bytes=lim.max_image_bytes, max_pixels=lim.max_image_pixels)
        except InvalidInputError as exc:
            raise InvalidInputError(f"{image.describe(index)}: {exc}") from None

    def map(
        self,
        images: Sequence[ImageData],
        work: Callable[[int, np.ndarray], T],
        deadline: CallDeadline = NO_DEADLINE,
        what: str = "the request",
        unreadable: list[tuple[int, str]] | None = None,
    ) -> list[T | None]:
        """``work(i, rgb)`` for every image, in the pool, results in order; the first error wins and
        the images not yet started are dropped.

        With ``unreadable``, an image that cannot be read (header or decode) is listed there with
        the reason, in input order, and its result is None; budgets and deadlines still fail the call."""
        costs = self.plan(images, what, unreadable)
        window = self.limits.decode_parallel_per_request
        results: list[T | None] = [None] * len(images)
        pending: deque[tuple[int, Future[T | _Unreadable]]] = deque()
        stop = threading.Event()

        def collect(j: int, fut: Future[T | _Unreadable]) -> None:
            out = fut.result()
            if isinstance(out, _Unreadable):
                assert unreadable is not None
                unreadable.append((j, out.reason))
            else:
                results[j] = out

        try:
            for i, image in enumerate(images):
                cost = costs[i]
                if cost is None:
                    continue
                deadline.check(f"decoding {image.describe(i)}")
                while len(pending) >= window:
                    collect(*pending.popleft())
                tolerate = unreadable is not None
                pending.append(
                    (i, self._pool.submit(self._one, image, i, cost, work, deadline, stop, tolerate))
                )
            while pending:
                collect(*pending.popleft())
        finally:
            stop.set()
            for _, fut in pending:
                fut.cancel()
            if unreadable is not None:
                unreadable.sort()
        return results

    def _one(
        self,
        image: ImageData,
        index: int,
        cost: int,
        work: Callable[[int, np.ndarray], T],
        deadline: CallDeadline,
        stop: threading.Event,
        tolerate: bool = False,
    ) -> T | _Unreadable:
        what = image.describe(index)
        if stop.is_set():
            raise ResourceExhaustedError(f"{what}: dropped, the request already failed")
        deadline.check(f"decoding {what}")
        with self.budget.hold(cost, deadline, what):
            try:
                rgb = self.decode(image, index)
            except InvalidInputError as exc:
                if not tolerate:
                    raise
                return _Unreadable(str(exc))
            deadline.check(f"finding hands in {what}")
            return work(index, rgb)
