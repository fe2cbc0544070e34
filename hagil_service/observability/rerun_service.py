"""The service's Rerun logger: sampled Predict calls, each AddClass and Evaluate, off the request path."""

from __future__ import annotations

import itertools
import logging
import queue
import threading
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from hagil_service.observability.hooks import ServiceObserver

if TYPE_CHECKING:
    import rerun as rr

    from hagil_service.api.evaluation import EvaluationResult
    from hagil_service.api.types import ImageData, PredictResult
    from hagil_service.observability.source import ModelSource
    from hagil_service.registry.types import VersionRecord

from hagil_service.observability.rerun_log import (
    DROPPED,
    LOGGED,
    _entity,
    _tile,
    evaluation_row,
    holdout_row,
    log_accuracy_point,
    log_hands,
    log_matrix,
    matrix_rows_to_tensor,
    service_blueprint,
)

log = logging.getLogger("hagil.rerun")

_STOP = object()


class RerunLogger(ServiceObserver):
    """Logs sampled Predict calls, every new version and every Evaluate of a running service.

    All rerun calls happen on one daemon thread. ``predicted`` costs a counter increment when the
    call is not sampled, and a small snapshot plus a non-blocking enqueue when it is; version and
    Evaluate events are rare and always queued.
    """

    def __init__(
        self,
        rec: rr.RecordingStream,
        manager: ModelSource | None = None,
        sample_every: int = 10,
        queue_size: int = 64,
    ) -> None:
        self.rec = rec
        self.manager = manager
        self.sample_every = max(1, int(sample_every))
        self.queue_size = max(1, int(queue_size))
        self._calls = itertools.count()
        self._predict_seq = itertools.count()
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._pending = 0
        self._pending_lock = threading.Lock()
        self._holdout_rows: dict[str, dict[int, list[float]]] = {}
        self._increments: dict[str, int] = {}  # tasks learned by each model's latest version
        self._models: list[str] = []  # in the blueprint
        self._eval_rows: dict[str, dict[int, list[float]]] = {}
        self._thread = threading.Thread(target=self._run, name="hagil-rerun", daemon=True)
        self._thread.start()

    # --- producer side (request and training threads) ---
    def predicted(
        self,
        result: PredictResult,
        images: Sequence[ImageData] = (),
        landmarks: np.ndarray | None = None,
    ) -> None:
        if next(self._calls) % self.sample_every:
            return
        with self._pending_lock:
            if self._pending >= self.queue_size:
                DROPPED.inc()
                return
            self._pending += 1
        hands = [h for h in result.hands if h.input_index == 0]
        if images:
            points = [h.landmarks[:, :2] for h in hands if h.landmarks is not None]
            image = images[0].data
        elif landmarks is not None:
            lm = np.asarray(landmarks)
            points = [(lm if lm.ndim == 2 else lm[0])[:, :2]]
            image = None
        else:
            points, image = [], None
        labels = [f"{h.label} {h.score:.2f}" for h in hands]
        item = (result.model_id, result.model_version, image, points, labels, [h.score for h in hands])
        self._queue.put(("predict", item))

    def version_changed(self, model_id: str, record: VersionRecord) -> None:
        """``ModelManager.add_listener`` callback: accuracy figures and exemplars of the new version."""
        exemplars: dict[str, np.ndarray] = {}
        if self.manager is not None:
            try:
                loaded = self.manager.serving(model_id)
            except Exception:
                loaded = None
            if loaded is not None and loaded.version == record.version:
                mem = loaded.learner.memory
                names = loaded.class_names
                exemplars = {names[i]: lm for i, lm in mem.landmarks.items() if i < len(names) and len(lm)}
        self._queue.put(("version", (model_id, record, exemplars)))

    def evaluated(self, result: EvaluationResult, tasks: Sequence[Sequence[str]]) -> None:
        self._queue.put(("evaluate", (result, [list(t) for t in tasks])))

    def close(self, timeout: float = 10.0) -> None:
        """Log what is queued, then flush and close the sink."""
        if self._thread.is_alive():
            self._queue.put(_STOP)
            self._thread.join(timeout)
        try:
            self.rec.flush(timeout_sec=timeout)
        finally:
            self.rec.disconnect()

    # --- consumer side (the rerun thread) ---
    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            assert isinstance(item, tuple)
            kind: str = item[0]
            payload: Any = item[1]
            try:
                self.rec.reset_time()
                handler: Callable[[Any], None] = getattr(self, f"_log_{kind}")
                handler(payload)
                LOGGED.labels(kind).inc()
            except Exception:
                log.exception("rerun: logging a %s event failed", kind)
            finally:
                if kind == "predict":
                    with self._pending_lock:
                        self._pending -= 1

    def _ensure_blueprint(self, model_id: str) -> None:
        """A model seen for the first time gets its tab in the recording's default layout."""
        if model_id in self._models:
            return
        self._models.append(model_id)
        self.rec.send_blueprint(service_blueprint(self._models), make_active=True, make_default=True)

    def _log_predict(self, payload: tuple[Any, ...]) -> None:
        import rerun as rr

        model_id, version, image, points, labels, scores = payload
        rec = self.rec
        base = _entity("models", model_id, "predict")
        self._ensure_blueprint(model_id)
        rec.set_time("predict", sequence=next(self._predict_seq))
        rec.set_time("increment", sequence=self._increments.get(model_id, 0))
        rec.set_time("version", sequence=version)
        xy = np.asarray(points, dtype=np.float32).reshape(-1, 21, 2) if points else np.zeros((0, 21, 2))
        decoded = _image_archetype(image) if image is not None else None
        if decoded is not None:
            archetype, size = decoded
            rec.log(f"{base}/image", archetype)
            xy = xy * np.array(size, dtype=np.float32)  # normalised -> pixels
        else:
            rec.log(f"{base}/image", rr.Clear(recursive=False))
        log_hands(rec, f"{base}/hands", xy, labels)
        text = ", ".join(labels) if labels else "no hand"
        rec.log(f"{base}/label", rr.TextLog(f"v{version}: {text}", level="INFO"))
        if scores:
            rec.log(f"{base}/score", rr.Scalars(float(scores[0])))

    def _log_version(self, payload: tuple[Any, ...]) -> None:
        import rerun as rr

        model_id, record, exemplars = payload
        rec = self.rec
        t = len(record.tasks)
        if t == 0:
            return
        self._ensure_blueprint(model_id)
        self._increments[model_id] = t
        rec.set_time("version", sequence=record.version)
        prefix = _entity("models", model_id, "holdout")
        row = holdout_row(record)
        acc = record.accuracy
        pct = lambda v: None if v is None else v * 100  # noqa: E731
        old = pct(acc.old_classes) if t > 1 else None
        log_accuracy_point(rec, prefix, t, row, old, pct(acc.new_classes))
        rows = self._holdout_rows.setdefault(model_id, {})
        for stale in [k for k in rows if k >= t]:  # a rollback drops the rows after it
            del rows[stale]
        rows[t - 1] = row
        log_matrix(rec, f"{prefix}/acc_matrix", matrix_rows_to_tensor(rows), ("task_learned", "task_tested"))
        for i, (name, lm) in enumerate(exemplars.items()):
            log_hands(rec, _entity("models", model_id, "exemplars", name), _tile(lm, i), [name])
        kind = "rolled back" if record.kind == "rollback" else "committed"
        operation = record.extra.get("operation", "add")
        if record.kind != "rollback" and operation != "add":  # a lifecycle operation, with its arguments
            kind = f"committed ({operation} {record.extra.get('arguments', {})})"
        overall = "n/a" if acc.overall is None else f"{acc.overall:.1%}"
        rec.log(
            _entity("models", model_id, "events"),
            rr.TextLog(
                f"version {record.version} {kind}: {len(record.class_names)} classes "
                f"(+{', '.join(record.new_classes) or '-'}), held-out accuracy {overall}",
                level="INFO",
            ),
        )

    def _log_evaluate(self, payload: tuple[Any, ...]) -> None:
        import rerun as rr

        result, tasks = payload
        rec = self.rec
        self._ensure_blueprint(result.model_id)
        t = len(tasks)
        rec.set_time("version", sequence=result.model_version)
        prefix = _entity("models", result.model_id, "evaluate")
        if t:
            row, old, new = evaluation_row(result, tasks)
            log_accuracy_point(rec, prefix, t, row, old if t > 1 else None, new)
            rows = self._eval_rows.setdefault(result.model_id, {})
            rows[t - 1] = row
            log_matrix(
                rec, f"{prefix}/acc_matrix", matrix_rows_to_tensor(rows), ("task_learned", "task_tested")
            )
        else:
            rec.set_time("increment", sequence=0)
        rec.log(f"{prefix}/accuracy", rr.Scalars(float(result.accuracy) * 100))
        cm = np.asarray(result.confusion, np.float32)
        log_matrix(rec, f"{prefix}/confusion", cm, ("true", "predicted"), (0.0, float(max(cm.max(), 1))))
        rec.log(
            f"{prefix}/report",
            rr.TextLog(
                f"version {result.model_version}: {result.correct}/{result.samples} correct "
                f"({result.accuracy:.1%})",
                level="INFO",
            ),
        )


def _media_type(data: bytes) -> str | None:
    """JPEG or PNG (which the viewer decodes itself) from the magic bytes; None for other formats."""
    if data[:3] == b"\xff\xd8\xff":
        return "image/jpeg"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "image/png"
    return None


def _image_archetype(data: bytes) -> tuple[Any, tuple[int, int]] | None:
    """The image to log and its (width, height); decoded here, on the rerun thread, never on a request.

    JPEG and PNG are logged as they came (small recordings); other formats as decoded RGB.
    """
    import cv2
    import rerun as rr

    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    size = (int(bgr.shape[1]), int(bgr.shape[0]))
    media_type = _media_type(data)
    if media_type is not None:
        return rr.EncodedImage(contents=data, media_type=media_type), size
    return rr.Image(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)), size
