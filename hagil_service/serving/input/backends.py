"""Landmark backends, loaded on first use and shared by every model that names the same settings."""

from __future__ import annotations

import json
import logging
import threading
from typing import Any

from hagil_service.common.errors import FailedPreconditionError, HagilError
from hagil_service.config import BackendSettings
from hagil_service.observability.metrics import instrument_backend

log = logging.getLogger("hagil.backends")


class BackendPool:
    """One backend instance per (name, params); the backend handles its own thread safety."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._backends: dict[tuple[str, str], Any] = {}

    def get(self, settings: BackendSettings) -> Any:
        key = (settings.name, json.dumps(settings.params, sort_keys=True, default=str))
        with self._lock:
            backend = self._backends.get(key)
            if backend is None:
                backend = instrument_backend(self._load(settings))  # extraction time, images without hand
                self._backends[key] = backend
            return backend

    @staticmethod
    def _load(settings: BackendSettings) -> Any:
        try:
            from hagil_service.landmarks import load_backend
        except ImportError as exc:
            raise FailedPreconditionError(
                f"no landmark backends are installed ({exc}); send landmarks"
            ) from None
        try:
            backend = load_backend(settings.name, dict(settings.params))
        except HagilError as exc:
            raise FailedPreconditionError(
                f"landmark backend {settings.name!r} is not available: {exc}"
            ) from None
        except Exception as exc:  # a broken install (missing model file, native library)
            log.exception("loading landmark backend %r failed", settings.name)
            raise FailedPreconditionError(
                f"landmark backend {settings.name!r} failed to load: {type(exc).__name__}: {exc}"
            ) from None
        log.info("loaded landmark backend %s %s", settings.name, getattr(backend, "version", "?"))
        return backend

    def close(self) -> None:
        with self._lock:
            backends, self._backends = list(self._backends.values()), {}
        for backend in backends:
            try:
                backend.close()
            except Exception:
                log.exception("closing a landmark backend failed")
