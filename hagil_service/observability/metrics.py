"""Prometheus metrics of the service: the stage, prediction and training metrics, their observer,
and the per-model collector. The RPC metrics and their interceptor are in ``rpc_metrics``, the
``/metrics`` HTTP endpoint in ``exposition`` (both re-exported here).

Names follow the Prometheus conventions: ``hagil_`` prefix, base units (seconds, ratios in [0, 1]),
``_total`` on counters. Labels stay low-cardinality: ``service``/``rpc``/``code`` (fixed by the
protocol), ``backend``, ``strategy``, ``outcome`` and ``model_id`` (one per robot or app, not per
request). The metrics live in prometheus-client's default registry, next to its process and GC
collectors; they cost a few microseconds per call whether or not ``/metrics`` is served.

Per-model gauges (version, classes, exemplars, accuracy, queue length) are read from the manager at
scrape time by ``ManagerCollector``, so they can never drift from what is actually served.
"""

from __future__ import annotations

import importlib.metadata
import logging
import platform
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from typing import TYPE_CHECKING, Any

from prometheus_client import (
    Counter,
    Gauge,
    Histogram,
    Info,
    disable_created_metrics,
)
from prometheus_client.core import GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

from hagil_service import __version__
from hagil_service.observability.exposition import MetricsServer as MetricsServer
from hagil_service.observability.exposition import bearer_guard as bearer_guard
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.observability.rpc_metrics import RPC_DURATION as RPC_DURATION
from hagil_service.observability.rpc_metrics import RPC_REQUESTS as RPC_REQUESTS
from hagil_service.observability.rpc_metrics import MetricsInterceptor as MetricsInterceptor

if TYPE_CHECKING:
    import numpy as np

    from hagil_service.api.evaluation import EvaluationResult
    from hagil_service.api.types import ImageData, PredictResult
    from hagil_service.observability.source import ModelSource

log = logging.getLogger("hagil.metrics")
disable_created_metrics()  # no *_created series: half the output, and Prometheus does not need them

STAGE_BUCKETS = (1e-5, 2.5e-5, 5e-5, 1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 0.01, 0.025, 0.05, 0.1, 0.25)
EXTRACTION_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5)
JOB_BUCKETS = (0.5, 1, 2.5, 5, 10, 30, 60, 120, 300, 600, 1800)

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
UNKNOWN_ANSWERS = Counter(
    "hagil_unknown_answers", "Hands answered 'unknown' (open set) by Predict and StreamPredict", ["model_id"]
)
EVALUATIONS = Counter("hagil_evaluations", "Evaluate calls that produced a result", ["model_id"])
ACCEPTED_WINDOW = 500
"""Hands over which the accepted share (hagil_model_accepted_ratio) is averaged, exponentially."""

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
CLASS_OPERATIONS = Histogram(
    "hagil_class_operation_duration_seconds",
    "Lifecycle jobs (update, remove, rename, merge, erase) from start to end, by outcome",
    ["operation", "outcome"],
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


def timed_scorer(learner: Any, method: str = "scores") -> Callable[[np.ndarray], np.ndarray]:
    """``learner.scores`` (or ``method``), with each batch's feature computation and inference
    timed apart (through the learner's ``on_stages`` hook)."""
    fn = getattr(learner, method)

    def scores(landmarks: np.ndarray) -> np.ndarray:
        out: np.ndarray = fn(landmarks, on_stages=observe_stages)
        return out

    return scores


# ----- the manager's side ------------------------------------------------------------------------------
class MetricsObserver(ServiceObserver):
    """Counts predictions, evaluations and training jobs; remembers the last evaluated accuracy."""

    def __init__(self, manager: ModelSource) -> None:
        self.manager = manager
        self._evaluated: dict[str, tuple[int, float]] = {}  # model_id -> (version, accuracy)
        self._accepted: dict[str, float] = {}  # model_id -> share of recent hands not called unknown
        self._lock = threading.Lock()

    def _strategy(self, model_id: str) -> str:
        try:
            return self.manager.serving(model_id).record.strategy
        except Exception:  # a new model: the strategy its config gives
            return self.manager.settings.model_settings(model_id).resolved().strategy

    def predicted(
        self,
        result: PredictResult,
        images: Sequence[ImageData] = (),
        landmarks: np.ndarray | None = None,
    ) -> None:
        if result.hands:
            n = len(result.hands)
            PREDICTED_HANDS.labels(result.model_id).inc(n)
            unknown = sum(1 for h in result.hands if h.unknown)
            if unknown:
                UNKNOWN_ANSWERS.labels(result.model_id).inc(unknown)
            share = 1.0 - unknown / n
            weight = min(1.0, n / ACCEPTED_WINDOW)
            with self._lock:
                old = self._accepted.get(result.model_id)
                self._accepted[result.model_id] = share if old is None else old + (share - old) * weight

    def accepted_shares(self) -> dict[str, float]:
        with self._lock:
            return dict(self._accepted)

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

    def class_operation(self, model_id: str, operation: str, outcome: str, seconds: float) -> None:
        CLASS_OPERATIONS.labels(operation, outcome).observe(seconds)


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
        accepted = GaugeMetricFamily(
            "hagil_model_accepted_ratio",
            f"Share of the model's recent hands (exponential average over ~{ACCEPTED_WINDOW}) that Predict "
            "and StreamPredict answered with a class, not 'unknown'",
            labels=["model_id"],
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
        shares = self.observer.accepted_shares() if self.observer else {}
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
            if mid in shares:
                accepted.add_metric([mid], shares[mid])
        yield from (version, classes, exemplars, accuracy, queue, info, updated, accepted)
