"""The server's life-cycle state, shared by every part behind the servicer.

One small object instead of a field on each part, so that a part can refuse work the moment the
server starts shutting down (the teaching front re-checks it under the model lock, which is what
keeps a job from slipping into a queue that shutdown has already emptied).
"""

from __future__ import annotations

from hagil_service.serving.errors import UnavailableError

NEW, LOADING, READY, STOPPING, STOPPED = "new", "loading", "ready", "stopping", "stopped"


class ServiceState:
    """new -> loading -> ready -> stopping -> stopped."""

    def __init__(self) -> None:
        self.value = NEW
        self.draining = False  # SIGTERM received: still serving, but no new jobs

    @property
    def ready(self) -> bool:
        return self.value == READY

    def require(self, *states: str) -> None:
        """Raise UNAVAILABLE unless the server is in one of ``states``."""
        if self.value in states:
            return
        if self.value in (NEW, LOADING):
            raise UnavailableError("server is starting: models are still loading")
        raise UnavailableError("server is shutting down")
