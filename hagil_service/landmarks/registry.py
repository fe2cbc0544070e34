"""Finds landmark backends by entry point (group ``hagil.landmark_backends``); the core knows no names."""

from __future__ import annotations

from typing import Any

from hagil_service.common.plugins import plugin_class, plugin_names, plugin_params
from hagil_service.landmarks.backend import BackendParams, LandmarkBackend

BACKEND_GROUP = "hagil.landmark_backends"
WHAT = "landmark backend"


def available_backends() -> list[str]:
    return plugin_names(BACKEND_GROUP)


def backend_class(name: str) -> type[LandmarkBackend]:
    return plugin_class(BACKEND_GROUP, name, LandmarkBackend, WHAT, (ImportError, AttributeError))


def backend_params(name: str, params: dict[str, Any] | None = None) -> BackendParams:
    """Validate ``params`` for backend ``name`` without building it (cheap: no model is loaded)."""
    return plugin_params(backend_class(name).Params, params, WHAT, name)


def load_backend(name: str, params: dict[str, Any] | None = None) -> LandmarkBackend:
    """Instantiate backend ``name``; ``params`` values may be strings ("0.5", "true")."""
    return backend_class(name)(backend_params(name, params))
