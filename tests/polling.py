"""Waiting in tests for what another thread or process does: poll a check until it holds."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

T = TypeVar("T")


def eventually(check: Callable[[], T], seconds: float, interval: float = 0.05) -> T:
    """The first truthy value of ``check()`` within ``seconds``, else its value at the end
    (falsy): for ``assert eventually(...)``."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        value = check()
        if value:
            return value
        time.sleep(interval)
    return check()


def until(check: Callable[[], T], seconds: float, what: str) -> T:
    """The first truthy value of ``check()``; AssertionError naming ``what`` if none comes in time."""
    value = eventually(check, seconds)
    if not value:
        raise AssertionError(f"{what} within {seconds} s")
    return value


def started_in_thread(
    work: Callable[[Callable[[], None]], Any], seconds: float = 60.0
) -> tuple[threading.Thread, dict[str, Any]]:
    """Run ``work(began)`` in a thread and return once it calls ``began`` (AssertionError if not
    within ``seconds``): the thread, and the dict that gets work's ``"result"`` or ``"error"``."""
    began = threading.Event()
    outcome: dict[str, Any] = {}

    def run() -> None:
        try:
            outcome["result"] = work(began.set)
        except BaseException as exc:
            outcome["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    assert began.wait(seconds)
    return thread, outcome


def alive(pid: int) -> bool:
    """Whether process ``pid`` runs; a zombie (exited, not yet reaped) counts as gone."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False
