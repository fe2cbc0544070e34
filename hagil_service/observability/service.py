"""What observability adds to one server: ``/metrics``, the RPC interceptor, the Rerun logger.

``HagilServer`` builds one ``Observability`` next to its ModelManager: it becomes the manager's
observer, ``start`` serves ``/metrics`` (before the gRPC port, so the port file can name both) and
opens the recording, ``close`` flushes and stops them. With metrics off (``metrics_port: off``; they
are on by default) and Rerun off, it adds nothing to a call but one no-op method call.
"""

from __future__ import annotations

import logging
from typing import TYPE_CHECKING, Any

from hagil_service.observability.hooks import ObserverGroup

if TYPE_CHECKING:
    import grpc

    from hagil_service.config import HagilSettings
    from hagil_service.observability.exposition import MetricsServer
    from hagil_service.observability.metrics import ManagerCollector
    from hagil_service.observability.rerun_service import RerunLogger
    from hagil_service.observability.source import ModelSource
    from hagil_service.registry.types import VersionRecord

log = logging.getLogger("hagil.observability")


def metrics_interceptor(settings: HagilSettings) -> grpc.ServerInterceptor | None:
    """Factory for ``service.interceptors``: RPC metrics when ``/metrics`` is served."""
    if settings.observability.metrics_port is None:
        return None
    from hagil_service.observability.rpc_metrics import MetricsInterceptor

    return MetricsInterceptor()


class Observability:
    def __init__(self, settings: HagilSettings, manager: ModelSource) -> None:
        self.settings = settings
        self.manager = manager
        self.group = ObserverGroup()
        self.metrics_server: MetricsServer | None = None
        self.rerun: RerunLogger | None = None
        self._collector: ManagerCollector | None = None
        manager.observer = self.group
        manager.add_listener(self._version_changed)

    @property
    def metrics_port(self) -> int | None:
        return self.metrics_server.port if self.metrics_server else None

    def start(self) -> None:
        obs = self.settings.observability
        if obs.metrics_port is not None:
            from prometheus_client import REGISTRY

            from hagil_service.observability.exposition import MetricsServer
            from hagil_service.observability.metrics import ManagerCollector, MetricsObserver

            observer = MetricsObserver(self.manager)
            self._collector = ManagerCollector(self.manager, observer)
            REGISTRY.register(self._collector)
            self.group.add(observer)
            self.metrics_server = MetricsServer(
                obs.metrics_host or self.settings.server.host,
                obs.metrics_port,
                token=obs.metrics_token(),
            )
        rr_cfg = obs.rerun
        if rr_cfg.mode != "off":
            from hagil_service.observability.rerun_log import open_recording
            from hagil_service.observability.rerun_service import RerunLogger

            rec = open_recording(
                rr_cfg.mode,
                path=rr_cfg.path,
                url=rr_cfg.url,
                grpc_port=rr_cfg.grpc_port,
                web_port=rr_cfg.web_port,
                application_id="hagil_service",
            )
            self.rerun = RerunLogger(rec, self.manager, rr_cfg.sample_every, rr_cfg.queue_size)
            self.group.add(self.rerun)
            log.info("rerun: mode %s, every %d predictions", rr_cfg.mode, rr_cfg.sample_every)

    def models_loaded(self) -> None:
        """After start-up: record the versions being served (their accuracy and exemplars)."""
        if self.rerun is None:
            return
        for model in self.manager.list_models():
            if model.current_version:
                try:
                    self.rerun.version_changed(model.model_id, self.manager.get_version(model.model_id))
                except Exception:
                    log.exception("rerun: logging model %s failed", model.model_id)

    def _version_changed(self, model_id: str, record: VersionRecord) -> None:
        if self.rerun is not None:
            self.rerun.version_changed(model_id, record)

    def close(self) -> None:
        """Flush the recording, stop ``/metrics`` and drop the per-model collector."""
        rerun, self.rerun = self.rerun, None
        if rerun is not None:
            self.group.observers.remove(rerun)
            try:
                rerun.close()
            except Exception:
                log.exception("rerun: closing the recording failed")
        if self.metrics_server is not None:
            self.metrics_server.close()
            self.metrics_server = None
        if self._collector is not None:
            from prometheus_client import REGISTRY

            REGISTRY.unregister(self._collector)
            self._collector = None

    def describe(self) -> dict[str, Any]:
        return {"metrics_port": self.metrics_port, "rerun": self.settings.observability.rerun.mode}
