"""Open the registry a configuration names: PostgreSQL when ``registry.url`` is set, else SQLite."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from hagil_service.registry.registry import ModelRegistry

if TYPE_CHECKING:
    from hagil_service.config import HagilSettings


def open_registry(settings: HagilSettings, **embedded_options: Any) -> ModelRegistry:
    """``embedded_options`` go to ``ModelRegistry.open`` (the SQLite registry) only."""
    reg = settings.registry
    if reg.url:
        return ModelRegistry.connect(reg.url, pool_size=reg.pool_size, connect_timeout=reg.connect_timeout)
    return ModelRegistry.open(settings.storage.data_dir, **embedded_options)
