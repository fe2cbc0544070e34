"""Prometheus metrics of the service, the gRPC interceptor that feeds the RPC ones, and ``/metrics``.

Names follow the Prometheus conventions: ``hagil_`` prefix, base units (seconds, ratios in [0, 1]),
``_total`` on counters. Labels stay low-cardinality: ``service``/``rpc``/``code`` (fixed by the
protocol), ``backend``, ``strategy``, ``outcome`` and ``model_id`` (one per robot or app, not per
request). The metrics live in prometheus-client's default registry, next to its process and GC
collectors; they cost a few microseconds per call whether or not ``/metrics`` is served.

Per-model gauges (version, classes, exemplars, accuracy, queue length) are read from the manager at
scrape time by ``ManagerCollector``, so they can never drift from what is actually served.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import logging
import platform
import threading
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from typing import TYPE_CHECKING, Any, Protocol

import grpc
from prometheus_client import (
    REGISTRY,
    CollectorRegistry,
    Counter,
    Gauge,
    Histogram,
    Info,
    disable_created_metrics,
)
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from hagil_service import __version__
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.service.handlers import Behavior, WrappingInterceptor

if TYPE_CHECKING:
    import numpy as np

    from hagil_service.config import HagilSettings
    from hagil_service.service.evaluation import EvaluationResult
    from hagil_service.service.models import LoadedVersion
    from hagil_service.service.types import ImageData, ModelSummary, PredictResult

log = logging.getLogger("hagil.metrics")
disable_created_metrics()  # no *_created series: half the output, and Prometheus does not need them

RPC_BUCKETS = (0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30, 60, 300)
STAGE_BUCKETS = (1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25)
EXTRACTION_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5)
JOB_BUCKETS = (0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800)

# ----- RPCs (fed by MetricsInterceptor) ----------------------------------------------------------------
RPC_REQUESTS = Counter("hagil_rpc_requests", "RPCs handled, by final status code", ["service", "rpc", "code"])
RPC_DURATION = Histogram(
    "hagil_rpc_duration_seconds",
    "Time from the call reaching the handler to its last response (whole stream for streaming RPCs)",
    ["service", "rpc", "code"],
    buckets=RPC_BUCKETS,
)
RPC_IN_FLIGHT = Gauge("hagil_rpc_in_flight_requests", "RPCs being handled now", ["service", "rpc"])
RPC_RECEIVED = Counter(
    "hagil_rpc_stream_messages_received", "Messages received on client-streaming RPCs", ["service", "rpc"]
)
RPC_SENT = Counter(
    "hagil_rpc_stream_messages_sent", "Messages sent on server-streaming RPCs", ["service", "rpc"]
)

# ----- stages of a prediction --------------------------------------------------------------------------
EXTRACTION_SECONDS = Histogram(
    "hagil_landmark_extraction_seconds",
    "Landmark extraction of one image by the backend (Predict, StreamPredict, AddClass, Evaluate)",
    ["backend"],
    buckets=EXTRACTION_BUCKETS,
)
IMAGES = Counter("hagil_images_processed", "Images given to a landmark backend", ["backend"])
IMAGES_WITHOUT_HAND = Counter(
    "hagil_images_without_hand", "Images in which the backend found no hand", ["backend"]
)
FEATURE_SECONDS = Histogram(
    "hagil_feature_computation_seconds",
    "Feature computation (landmarks to the network's input) of one batch of hands",
    buckets=STAGE_BUCKETS,
)
INFERENCE_SECONDS = Histogram(
    "hagil_inference_seconds", "Network forward pass and scoring of one batch of hands", buckets=STAGE_BUCKETS
)
PREDICTED_HANDS = Counter(
    "hagil_predicted_hands", "Hands classified by Predict and StreamPredict", ["model_id"]
)
EVALUATIONS = Counter("hagil_evaluations", "Evaluate calls that produced a result", ["model_id"])

# ----- training ----------------------------------------------------------------------------------------
JOBS_STARTED = Counter("hagil_training_jobs_started", "AddClass jobs that started", ["strategy"])
JOBS_COMPLETED = Counter(
    "hagil_training_jobs_completed", "Started AddClass jobs that ended, by outcome", ["strategy", "outcome"]
)
JOB_DURATION = Histogram(
    "hagil_training_job_duration_seconds",
    "AddClass job from start to commit (or failure): extraction, training, evaluation",
    ["strategy", "outcome"],
    buckets=JOB_BUCKETS,
)
JOBS_RUNNING = Gauge("hagil_training_jobs_running", "AddClass jobs running now")

BUILD_INFO = Info("hagil_build", "Versions of hagil-service and the libraries it serves with")


def _dist_version(name: str) -> str:
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return ""


BUILD_INFO.info(
    {
        "version": __version__,
        "python": platform.python_version(),
        "grpcio": _dist_version("grpcio"),
        "torch": _dist_version("torch"),
    }
)


# ----- /metrics ----------------------------------------------------------------------------------------
def bearer_guard(app: Any, token: str) -> Any:
    """WSGI middleware: 401 unless the request carries ``Authorization: Bearer <token>``."""
    import hmac

    expected = hashlib.sha256(f"Bearer {token}".encode()).digest()

    def guarded(environ: dict[str, Any], start_response: Any) -> Any:
        got = hashlib.sha256(environ.get("HTTP_AUTHORIZATION", "").encode()).digest()
        if not hmac.compare_digest(got, expected):
            start_response(
                "401 Unauthorized",
                [("WWW-Authenticate", 'Bearer realm="hagil metrics"'), ("Content-Type", "text/plain")],
            )
            return [b"/metrics needs 'Authorization: Bearer <token>' (observability.metrics_token_*)\n"]
        return app(environ, start_response)

    return guarded


def _serve_wsgi(host: str, port: int, app: Any) -> tuple[Any, threading.Thread]:
    """prometheus_client's start_wsgi_server, but serving ``app`` (so it can be wrapped)."""
    import socket
    from wsgiref.simple_server import WSGIRequestHandler, make_server

    from prometheus_client.exposition import ThreadingWSGIServer

    class Server(ThreadingWSGIServer):
        address_family = socket.AF_INET6 if ":" in host else socket.AF_INET

    class QuietHandler(WSGIRequestHandler):
        def log_message(self, format: str, *args: Any) -> None:  # noqa: A002 - the stdlib's name
            pass

    httpd = make_server(host, port, app, Server, handler_class=QuietHandler)
    thread = threading.Thread(target=httpd.serve_forever, name="hagil-metrics", daemon=True)
    thread.start()
    return httpd, thread


class MetricsServer:
    """The ``/metrics`` HTTP endpoint on its own port (0 picks a free one), in a daemon thread;
    with ``token``, only for requests that bear it (Prometheus: ``authorization.credentials_file``)."""

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 9464,
        registry: CollectorRegistry = REGISTRY,
        token: str | None = None,
    ):
        from prometheus_client import make_wsgi_app

        host = host.strip("[]")
        app = make_wsgi_app(registry)
        try:
            self._httpd, self._thread = _serve_wsgi(host, port, bearer_guard(app, token) if token else app)
        except OSError as exc:
            from hagil_service.errors import FailedPreconditionError

            raise FailedPreconditionError(f"cannot serve /metrics on {host}:{port}: {exc}") from None
        self.host = host
        self.port = int(self._httpd.server_port)
        log.info("metrics on http://%s:%d/metrics", host, self.port)

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()


# ----- gRPC interceptor --------------------------------------------------------------------------------
def _code_name(context: grpc.ServicerContext, default: str) -> str:
    code = context.code()  # set by abort() or set_code(); None when the handler set nothing
    if isinstance(code, grpc.StatusCode):
        return code.name
    return default


class _RpcMetrics:
    """The metric children of one method, resolved once so a call costs dict look-ups only."""

    __slots__ = ("_by_code", "in_flight", "labels", "received", "sent")

    def __init__(self, service: str, rpc: str, stream_in: bool, stream_out: bool) -> None:
        self.labels = (service, rpc)
        self.in_flight = RPC_IN_FLIGHT.labels(service, rpc)
        self.received = RPC_RECEIVED.labels(service, rpc) if stream_in else None
        self.sent = RPC_SENT.labels(service, rpc) if stream_out else None
        self._by_code: dict[str, tuple[Any, Any]] = {}

    def done(self, code: str, seconds: float) -> None:
        pair = self._by_code.get(code)
        if pair is None:
            pair = self._by_code[code] = (
                RPC_REQUESTS.labels(*self.labels, code),
                RPC_DURATION.labels(*self.labels, code),
            )
        pair[0].inc()
        pair[1].observe(seconds)


class MetricsInterceptor(WrappingInterceptor):
    """Counts every RPC by final status code, times it, and tracks those in flight.

    Works for the four kinds of method: a streaming response is timed until its last message (or
    until the client goes away: CANCELLED), a streaming request counts the messages it reads.
    """

    def wrap(self, behavior: Behavior, kind: str, method: str) -> Behavior:
        service, _, rpc = method.lstrip("/").rpartition("/")
        stream_in, stream_out = kind.startswith("stream_"), kind.endswith("_stream")
        m = _RpcMetrics(service or "unknown", rpc or method, stream_in, stream_out)
        return _streaming(behavior, m, stream_in) if stream_out else _unary(behavior, m, stream_in)


def _counted(requests: Iterator[Any], counter: Any) -> Iterator[Any]:
    for r in requests:
        counter.inc()
        yield r


def _unary(behavior: Callable[..., Any], m: _RpcMetrics, stream_in: bool) -> Callable[..., Any]:
    def handle(request: Any, context: grpc.ServicerContext) -> Any:
        if stream_in:
            request = _counted(request, m.received)
        m.in_flight.inc()
        t0 = time.perf_counter()
        code = "OK"
        try:
            return behavior(request, context)
        except BaseException:
            code = _code_name(context, "UNKNOWN")
            raise
        finally:
            if code == "OK":
                code = _code_name(context, "OK")
            m.in_flight.dec()
            m.done(code, time.perf_counter() - t0)

    return handle


def _streaming(behavior: Callable[..., Iterator[Any]], m: _RpcMetrics, stream_in: bool) -> Callable[..., Any]:
    def handle(request: Any, context: grpc.ServicerContext) -> Iterator[Any]:
        if stream_in:
            request = _counted(request, m.received)
        m.in_flight.inc()
        t0 = time.perf_counter()
        code = ""
        try:
            sent = m.sent
            assert sent is not None
            for response in behavior(request, context):
                sent.inc()
                yield response
        except GeneratorExit:  # the client went away, gRPC closed the stream
            code = "CANCELLED"
            raise
        except BaseException:
            code = _code_name(context, "UNKNOWN")
            raise
        finally:
            if not code:
                code = _code_name(context, "OK" if context.is_active() else "CANCELLED")
            m.in_flight.dec()
            m.done(code, time.perf_counter() - t0)

    return handle


# ----- stages ------------------------------------------------------------------------------------------
class InstrumentedBackend:
    """A landmark backend whose ``detect``/``detect_video`` calls are timed and counted.

    Everything else (``name``, ``version``, ``close``, ``close_stream``, ...) passes through.
    """

    def __init__(self, backend: Any) -> None:
        self._backend = backend
        name = str(getattr(backend, "name", type(backend).__name__))
        self._seconds = EXTRACTION_SECONDS.labels(name)
        self._images = IMAGES.labels(name)
        self._no_hand = IMAGES_WITHOUT_HAND.labels(name)

    @property
    def wrapped(self) -> Any:
        return self._backend

    def _observe(self, t0: float, hands: Sequence[Any]) -> None:
        self._seconds.observe(time.perf_counter() - t0)
        self._images.inc()
        if not hands:
            self._no_hand.inc()

    def detect(self, image: Any) -> Any:
        t0 = time.perf_counter()
        hands = self._backend.detect(image)
        self._observe(t0, hands)
        return hands

    def detect_video(self, image: Any, timestamp_ms: int, stream_id: str = "default") -> Any:
        t0 = time.perf_counter()
        hands = self._backend.detect_video(image, timestamp_ms, stream_id)
        self._observe(t0, hands)
        return hands

    def __getattr__(self, name: str) -> Any:
        return getattr(self._backend, name)


def instrument_backend(backend: Any) -> Any:
    return backend if isinstance(backend, InstrumentedBackend) else InstrumentedBackend(backend)


def observe_stages(feature_seconds: float, inference_seconds: float) -> None:
    FEATURE_SECONDS.observe(feature_seconds)
    INFERENCE_SECONDS.observe(inference_seconds)


def timed_scorer(learner: Any) -> Callable[[np.ndarray], np.ndarray]:
    """``learner.scores``, with each batch's feature computation and inference timed apart
    (through the learner's ``on_stages`` hook)."""

    def scores(landmarks: np.ndarray) -> np.ndarray:
        out: np.ndarray = learner.scores(landmarks, on_stages=observe_stages)
        return out

    return scores


class ModelSource(Protocol):
    """What the metrics read from the service (``ModelManager`` is one): not the manager itself,
    so this module does not import it."""

    settings: HagilSettings

    @property
    def ready(self) -> bool: ...

    def list_models(self) -> list[ModelSummary]: ...

    def serving(self, model_id: str, version: int = 0) -> LoadedVersion: ...


# ----- the manager's side ------------------------------------------------------------------------------
class MetricsObserver(ServiceObserver):
    """Counts predictions, evaluations and training jobs; remembers the last evaluated accuracy."""

    def __init__(self, manager: ModelSource) -> None:
        self.manager = manager
        self._evaluated: dict[str, tuple[int, float]] = {}  # model_id -> (version, accuracy)
        self._lock = threading.Lock()

    def _strategy(self, model_id: str) -> str:
        try:
            return self.manager.serving(model_id).record.strategy
        except Exception:  # a new model: the strategy its config gives
            return self.manager.settings.model_settings(model_id).strategy

    def predicted(
        self,
        result: PredictResult,
        images: Sequence[ImageData] = (),
        landmarks: np.ndarray | None = None,
    ) -> None:
        if result.hands:
            PREDICTED_HANDS.labels(result.model_id).inc(len(result.hands))

    def scored(self, feature_seconds: float, inference_seconds: float) -> None:
        observe_stages(feature_seconds, inference_seconds)

    def evaluated(self, result: EvaluationResult, tasks: Sequence[Sequence[str]]) -> None:
        EVALUATIONS.labels(result.model_id).inc()
        with self._lock:
            self._evaluated[result.model_id] = (result.model_version, float(result.accuracy))

    def last_evaluated(self) -> dict[str, tuple[int, float]]:
        with self._lock:
            return dict(self._evaluated)

    def job_started(self, model_id: str) -> None:
        JOBS_STARTED.labels(self._strategy(model_id)).inc()
        JOBS_RUNNING.inc()

    def job_finished(self, model_id: str, outcome: str, seconds: float) -> None:
        strategy = self._strategy(model_id)
        JOBS_RUNNING.dec()
        JOBS_COMPLETED.labels(strategy, outcome).inc()
        JOB_DURATION.labels(strategy, outcome).observe(seconds)


class ManagerCollector(Collector):
    """Per-model gauges read from the manager at scrape time."""

    def __init__(self, manager: ModelSource, observer: MetricsObserver | None = None) -> None:
        self.manager = manager
        self.observer = observer

    def describe(self) -> Iterable[Metric]:
        return []  # registering must not call collect() before the manager has started

    def collect(self) -> Iterable[Metric]:
        version = GaugeMetricFamily(
            "hagil_model_version", "Current version of the model", labels=["model_id"]
        )
        classes = GaugeMetricFamily(
            "hagil_model_classes", "Classes the current version knows", labels=["model_id"]
        )
        exemplars = GaugeMetricFamily(
            "hagil_model_exemplars", "Exemplars kept in the current version's memory", labels=["model_id"]
        )
        accuracy = GaugeMetricFamily(
            "hagil_model_accuracy_ratio",
            "Accuracy of the model: 'holdout' = held-out samples at its last AddClass, "
            "'evaluate' = its last Evaluate call",
            labels=["model_id", "source"],
        )
        queue = GaugeMetricFamily(
            "hagil_training_queue_length",
            "AddClass jobs queued or running for the model",
            labels=["model_id"],
        )
        info = GaugeMetricFamily(
            "hagil_model_info",
            "Strategy and landmark backend of the model (always 1)",
            labels=["model_id", "strategy", "backend"],
        )
        updated = GaugeMetricFamily(
            "hagil_model_last_update_timestamp_seconds",
            "When the model's current version last changed (Unix time)",
            labels=["model_id"],
        )
        try:
            models = self.manager.list_models() if self.manager.ready else []
        except Exception:
            log.debug("metrics: listing models failed", exc_info=True)
            models = []
        evaluated = self.observer.last_evaluated() if self.observer else {}
        for m in models:
            mid = m.model_id
            version.add_metric([mid], m.current_version)
            classes.add_metric([mid], len(m.class_names))
            queue.add_metric([mid], m.pending_jobs)
            info.add_metric([mid, m.strategy, m.backend], 1)
            if m.updated_at:
                updated.add_metric([mid], m.updated_at)
            loaded = None
            if m.current_version:
                try:
                    loaded = self.manager.serving(mid)
                except Exception:
                    loaded = None
            if loaded is not None:
                exemplars.add_metric([mid], len(loaded.learner.memory))
                if loaded.record.accuracy.overall is not None:
                    accuracy.add_metric([mid, "holdout"], loaded.record.accuracy.overall)
            if mid in evaluated:
                accuracy.add_metric([mid, "evaluate"], evaluated[mid][1])
        yield from (version, classes, exemplars, accuracy, queue, info, updated)
