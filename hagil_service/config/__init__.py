"""Service configuration: one YAML or TOML file plus ``HAGIL_...`` environment variables.

Precedence, highest first: explicit overrides (command-line flags), environment variables, the
config file, the defaults below. Nested keys use ``__`` in variable names, e.g.
``HAGIL_SERVER__PORT=50052`` or ``HAGIL_MODEL_DEFAULTS__STRATEGY=lwf``. The file is named by
``--config`` or ``HAGIL_CONFIG``. The defaults alone give a working server: loopback port 50051,
registry in ``./data``, iCaRL with the paper's parameters, the MediaPipe backend, Prometheus
``/metrics`` on port 9464 of the same (loopback) address; ``metrics_port: off`` turns it off.

This module imports neither torch nor grpc, so tools that only read the config stay light.
"""

from __future__ import annotations

import contextvars
import os
from pathlib import Path
from typing import Any

from pydantic import Field, ValidationError, model_validator
from pydantic_settings import (
    BaseSettings,
    PydanticBaseSettingsSource,
    SettingsConfigDict,
    TomlConfigSettingsSource,
    YamlConfigSettingsSource,
)

from hagil_service.common.errors import InvalidInputError
from hagil_service.config.sections import (  # re-exported: the settings tree's public names
    DEFAULT_METRICS_PORT,
    FORGETTING_RULES,
    METRICS_OFF,
    BackendSettings,
    LimitsSettings,
    ModelSettings,
    ObservabilitySettings,
    OpenSetSettings,
    PredictionSettings,
    RegistrySettings,
    RerunSettings,
    ServerSettings,
    StorageSettings,
    TeachingSettings,
    TrainingSettings,
)
from hagil_service.config.security import SecuritySettings
from hagil_service.registry.types import validate_model_id

_CONFIG_FILE: contextvars.ContextVar[Path | None] = contextvars.ContextVar("hagil_config_file", default=None)

__all__ = [
    "FORGETTING_RULES",
    "BackendSettings",
    "DEFAULT_METRICS_PORT",
    "HagilSettings",
    "LimitsSettings",
    "METRICS_OFF",
    "ModelSettings",
    "ObservabilitySettings",
    "OpenSetSettings",
    "PredictionSettings",
    "RegistrySettings",
    "RerunSettings",
    "ServerSettings",
    "StorageSettings",
    "TeachingSettings",
    "TrainingSettings",
    "load_settings",
]


class HagilSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="HAGIL_", env_nested_delimiter="__", extra="forbid")

    server: ServerSettings = Field(default_factory=ServerSettings)
    storage: StorageSettings = Field(default_factory=StorageSettings)
    registry: RegistrySettings = Field(default_factory=RegistrySettings)
    model_defaults: ModelSettings = Field(default_factory=ModelSettings)
    models: dict[str, dict[str, Any]] = Field(
        default_factory=dict, description="per model id, fields that override model_defaults"
    )
    training: TrainingSettings = Field(default_factory=TrainingSettings)
    prediction: PredictionSettings = Field(default_factory=PredictionSettings)
    limits: LimitsSettings = Field(default_factory=LimitsSettings)
    observability: ObservabilitySettings = Field(default_factory=ObservabilitySettings)
    security: SecuritySettings = Field(default_factory=SecuritySettings)
    log_level: str = "INFO"

    @model_validator(mode="after")
    def _check_models(self) -> HagilSettings:
        for model_id in self.models:
            validate_model_id(model_id)
            self.model_settings(model_id)
        return self

    def model_settings(self, model_id: str) -> ModelSettings:
        """model_defaults with the overrides of ``models[model_id]`` merged in (nested dicts merged)."""
        override = self.models.get(model_id)
        if not override:
            return self.model_defaults
        return ModelSettings.model_validate(_deep_merge(self.model_defaults.model_dump(), override))

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        sources: list[PydanticBaseSettingsSource] = [init_settings, env_settings]
        path = _CONFIG_FILE.get()
        if path is not None:
            if path.suffix.lower() == ".toml":
                sources.append(TomlConfigSettingsSource(settings_cls, toml_file=path))
            else:
                sources.append(YamlConfigSettingsSource(settings_cls, yaml_file=path))
        return tuple(sources)


def _deep_merge(base: dict[str, Any], override: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _deep_merge(out[key], value)
        else:
            out[key] = value
    return out


def load_settings(config_file: str | Path | None = None, **overrides: Any) -> HagilSettings:
    """Settings from the file (or ``$HAGIL_CONFIG``), the environment and ``overrides``.

    ``overrides`` are nested dicts (``server={"port": 0}``) merged over the other sources; a value of
    None is dropped, so unset command-line flags can be passed straight through.
    """
    path_str = config_file or os.environ.get("HAGIL_CONFIG") or None
    path = Path(path_str) if path_str else None
    if path is not None:
        if not path.is_file():
            raise InvalidInputError(f"config file not found: {path}")
        if path.suffix.lower() not in (".yaml", ".yml", ".toml"):
            raise InvalidInputError(f"config file must be .yaml, .yml or .toml, got {path.name}")
    clean = _drop_none(overrides)
    token = _CONFIG_FILE.set(path)
    try:
        return HagilSettings(**clean)
    except ValidationError as exc:
        where = f" ({path})" if path else ""
        problems = "; ".join(
            f"{'.'.join(str(p) for p in e['loc']) or 'config'}: {e['msg']}" for e in exc.errors()
        )
        raise InvalidInputError(f"invalid configuration{where}: {problems}") from None
    except InvalidInputError as exc:
        raise InvalidInputError(f"invalid configuration: {exc}") from None
    except Exception as exc:  # a YAML / TOML syntax error
        raise InvalidInputError(f"cannot read config file {path}: {exc}") from None
    finally:
        _CONFIG_FILE.reset(token)


def _drop_none(d: dict[str, Any]) -> dict[str, Any]:
    out = {}
    for key, value in d.items():
        if isinstance(value, dict):
            value = _drop_none(value)
            if not value:
                continue
        if value is not None:
            out[key] = value
    return out
