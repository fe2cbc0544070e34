"""What observability reads from the service, as protocols: ``ModelManager`` is one, but this
package never imports it, so service/ can depend on observability/ and not the other way round."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Protocol

if TYPE_CHECKING:
    from hagil_service.api.types import ModelSummary
    from hagil_service.config import HagilSettings
    from hagil_service.learning.learner import IncrementalLearner
    from hagil_service.observability.hooks import ServiceObserver
    from hagil_service.registry.types import VersionRecord


class ServedVersion(Protocol):
    """One version in memory (the service's ``LoadedVersion``)."""

    record: VersionRecord
    learner: IncrementalLearner
    class_names: list[str]

    @property
    def version(self) -> int: ...


class ModelSource(Protocol):
    """The models a server holds and the points where observers plug in."""

    settings: HagilSettings

    @property
    def ready(self) -> bool: ...

    @property
    def observer(self) -> ServiceObserver: ...

    @observer.setter
    def observer(self, observer: ServiceObserver) -> None: ...

    def list_models(self) -> list[ModelSummary]: ...

    def serving(self, model_id: str, version: int = 0) -> ServedVersion: ...

    def get_version(self, model_id: str, version: int = 0) -> VersionRecord: ...

    def add_listener(self, fn: Callable[[str, VersionRecord], None]) -> None: ...
