"""Finds landmark backends by entry point (group ``hagil.landmark_backends``); the core knows no names."""

from __future__ import annotations

from typing import Any

from pydantic import ValidationError

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.common.plugins import group_entry_points
from hagil_service.landmarks.backend import BackendParams, LandmarkBackend

BACKEND_GROUP = "hagil.landmark_backends"


def available_backends() -> list[str]:
    return sorted({ep.name for ep in group_entry_points(BACKEND_GROUP)})


def backend_class(name: str) -> type[LandmarkBackend]:
    matches = [ep for ep in group_entry_points(BACKEND_GROUP) if ep.name == name]
    if not matches:
        raise NotFoundError(
            f"unknown landmark backend {name!r}; installed: {', '.join(available_backends()) or 'none'}"
        )
    try:
        cls = matches[0].load()
    except (ImportError, AttributeError) as exc:
        raise NotFoundError(
            f"landmark backend {name!r} cannot be loaded ({matches[0].value}): {exc}"
        ) from None
    if not (isinstance(cls, type) and issubclass(cls, LandmarkBackend)):
        raise NotFoundError(f"entry point {name!r} of {BACKEND_GROUP} is not a LandmarkBackend subclass")
    return cls


def backend_params(name: str, params: dict[str, Any] | None = None) -> BackendParams:
    """Validate ``params`` for backend ``name`` without building it (cheap: no model is loaded)."""
    cls = backend_class(name)
    try:
        return cls.Params(**(params or {}))
    except ValidationError as exc:
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'params'}: {e['msg']}" for e in exc.errors()
        )
        raise InvalidInputError(f"bad parameters for landmark backend {name!r}: {problems}") from None


def load_backend(name: str, params: dict[str, Any] | None = None) -> LandmarkBackend:
    """Instantiate backend ``name``; ``params`` values may be strings ("0.5", "true")."""
    return backend_class(name)(backend_params(name, params))
