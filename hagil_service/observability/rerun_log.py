"""Rerun recordings: what the model sees (images, landmarks, labels) and how accuracy evolves.

Modes: ``off`` (the default; rerun is never imported), ``save`` (an ``.rrd`` file), ``connect`` (a
running viewer, ``rerun+http://HOST:9876/proxy``) and ``serve`` (an in-process gRPC server plus the
web viewer over HTTP). In the service, logging never runs on the request path: Predict is sampled
(every Nth call) and a sample is handed to one background thread through a bounded queue; when the
queue is full the sample is dropped (``hagil_rerun_dropped_total``), never waited for.

Entity layout (``{m}`` = model id, ``{c}`` = class name):

- ``models/{m}/predict/image`` (EncodedImage), ``.../hands`` (Points2D, 21 keypoints per hand, the
  skeleton comes from the static AnnotationContext at ``/``), ``.../skeleton`` (LineStrips2D with
  the label and score), ``.../label`` (TextLog), ``.../score`` (Scalars); timeline ``predict``.
- ``models/{m}/{source}/accuracy_per_task`` (A_t), ``.../old_accuracy``, ``.../new_accuracy``
  (Scalars, percent) on timeline ``increment`` (tasks learned), and ``.../acc_matrix`` (Tensor
  a_{t,k}, NaN above the diagonal), for ``source`` = ``holdout`` (after each AddClass) and
  ``evaluate`` (after each Evaluate, which also logs ``.../confusion``).
- ``models/{m}/exemplars/{c}`` (Points2D) and ``.../skeleton`` (LineStrips2D): the exemplars kept
  for each class, side by side, each normalised to its own bounding box.
- ``experiment/{strategy}/...``: ``hagil experiment --rerun``'s runs (see ``log_experiment``).
"""

from __future__ import annotations

import itertools
import logging
import queue
import threading
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from prometheus_client import Counter

from hagil_service.observability.hooks import ServiceObserver

if TYPE_CHECKING:
    import rerun as rr

    from hagil_service.api.evaluation import EvaluationResult
    from hagil_service.api.types import ImageData, PredictResult
    from hagil_service.observability.source import ModelSource
    from hagil_service.registry.types import VersionRecord

log = logging.getLogger("hagil.rerun")

RerunMode = Literal["off", "save", "connect", "serve"]

KEYPOINT_NAMES = (
    "wrist",
    "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip",
    "index_mcp", "index_pip", "index_dip", "index_tip",
    "middle_mcp", "middle_pip", "middle_dip", "middle_tip",
    "ring_mcp", "ring_pip", "ring_dip", "ring_tip",
    "pinky_mcp", "pinky_pip", "pinky_dip", "pinky_tip",
)  # fmt: skip
"""The 21 landmarks of MediaPipe's hand model, in index order."""

HAND_CHAINS: tuple[tuple[int, ...], ...] = (
    (0, 1, 2, 3, 4),  # thumb
    (0, 5, 6, 7, 8),  # index
    (9, 10, 11, 12),  # middle
    (13, 14, 15, 16),  # ring
    (0, 17, 18, 19, 20),  # pinky
    (5, 9, 13, 17),  # knuckles across the palm
)
"""The hand skeleton as polylines: together they draw every edge of ``HAND_EDGES`` once."""

HAND_EDGES: tuple[tuple[int, int], ...] = tuple(
    (chain[i], chain[i + 1]) for chain in HAND_CHAINS for i in range(len(chain) - 1)
)
"""MediaPipe's 21 hand connections (``mediapipe.solutions.hands.HAND_CONNECTIONS``)."""

HAND_CLASS_ID = 0

LOGGED = Counter("hagil_rerun_logged", "Items written to the Rerun recording", ["kind"])
DROPPED = Counter("hagil_rerun_dropped", "Sampled Predict calls not logged because the Rerun queue was full")


# ----- recordings ------------------------------------------------------------------------------
def open_recording(
    mode: RerunMode,
    *,
    path: str | Path | None = None,
    url: str | None = None,
    grpc_port: int | None = None,
    web_port: int | None = None,
    application_id: str = "hagil",
    recording_id: str | None = None,
) -> rr.RecordingStream:
    """A recording stream with its sink set up and the hand skeleton logged (statically)."""
    import rerun as rr

    rec = rr.RecordingStream(application_id, recording_id=recording_id)
    if mode == "save":
        if path is None:
            raise ValueError("rerun mode 'save' needs a path")
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        rec.save(path)
    elif mode == "connect":
        rec.connect_grpc(url)
    elif mode == "serve":
        uri = rec.serve_grpc(grpc_port=grpc_port, server_memory_limit="512MiB")
        rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=uri)
        log.info("rerun: gRPC at %s, web viewer on port %s", uri, web_port or 9090)
    else:
        raise ValueError(f"unknown rerun mode {mode!r} (off, save, connect, serve)")
    log_hand_annotation(rec)
    return rec


def log_hand_annotation(rec: rr.RecordingStream) -> None:
    """Names the 21 keypoints and their connections, so the viewer draws any hand's Points2D as one."""
    import rerun as rr

    rec.log(
        "/",
        rr.AnnotationContext(
            [
                rr.ClassDescription(
                    info=rr.AnnotationInfo(id=HAND_CLASS_ID, label="hand", color=(80, 200, 120)),
                    keypoint_annotations=[
                        rr.AnnotationInfo(id=i, label=name) for i, name in enumerate(KEYPOINT_NAMES)
                    ],
                    keypoint_connections=list(HAND_EDGES),
                )
            ]
        ),
        static=True,
    )


def _entity(*parts: str) -> str:
    import rerun as rr

    return "/".join(rr.escape_entity_path_part(p) for p in parts)


def _skeleton_strips(hands_xy: np.ndarray) -> list[np.ndarray]:
    """Line strips (6 per hand) of H x 21 x 2 points."""
    return [hand[list(chain)] for hand in hands_xy for chain in HAND_CHAINS]


def log_hands(
    rec: rr.RecordingStream, entity: str, hands_xy: np.ndarray, labels: Sequence[str] | None = None
) -> None:
    """H hands (H x 21 x 2) as keypoints plus explicit skeleton strips; ``labels`` name the first hands.

    The keypoints' own names (from the AnnotationContext) stay hidden: they would cover the hand.
    """
    import rerun as rr

    hands_xy = np.asarray(hands_xy, dtype=np.float32).reshape(-1, 21, 2)
    n = len(hands_xy)
    rec.log(
        entity,
        rr.Points2D(
            hands_xy.reshape(-1, 2),
            class_ids=np.full(n * 21, HAND_CLASS_ID, np.uint16),
            keypoint_ids=np.tile(np.arange(21, dtype=np.uint16), n),
            show_labels=False,
        ),
    )
    strip_labels = None
    if labels:
        per_hand = [*labels[:n], *[""] * max(0, n - len(labels))]
        strip_labels = [lab if j == 0 else "" for lab in per_hand for j in range(len(HAND_CHAINS))]
    rec.log(
        f"{entity}/skeleton",
        rr.LineStrips2D(
            _skeleton_strips(hands_xy),
            labels=strip_labels,
            show_labels=bool(labels),
            class_ids=HAND_CLASS_ID,
        ),
    )


def _tile(landmarks: np.ndarray, row: int = 0, gap: float = 0.25) -> np.ndarray:
    """N hands normalised to a unit box each, laid out left to right on ``row`` (exemplar galleries)."""
    xy = np.asarray(landmarks, dtype=np.float32)[:, :, :2]
    lo = xy.min(axis=1, keepdims=True)
    span = (xy.max(axis=1, keepdims=True) - lo).max(axis=2, keepdims=True)
    out = (xy - lo) / np.maximum(span, 1e-6)
    out[:, :, 0] += np.arange(len(xy), dtype=np.float32)[:, None] * (1 + gap)
    out[:, :, 1] += row * (1 + 2 * gap)
    return out


def service_blueprint(model_ids: Sequence[str]) -> Any:
    """One tab per model: last prediction, exemplars, accuracy over increments, a[t, k], events."""
    import rerun.blueprint as rrb

    tabs = []
    for m in model_ids:
        base = "/" + _entity("models", m)
        tabs.append(
            rrb.Vertical(
                rrb.Horizontal(
                    rrb.Spatial2DView(origin=f"{base}/predict", name=f"{m}: sampled prediction"),
                    rrb.Spatial2DView(origin=f"{base}/exemplars", name=f"{m}: exemplars per class"),
                ),
                rrb.Horizontal(
                    rrb.TimeSeriesView(origin=f"{base}/holdout", name="held-out accuracy per increment (%)"),
                    rrb.TimeSeriesView(origin=f"{base}/evaluate", name="Evaluate accuracy (%)"),
                    rrb.TensorView(origin=f"{base}/holdout/acc_matrix", name="a[t, k], held-out (%)"),
                ),
                rrb.TextLogView(origin=base, name=f"{m}: versions, evaluations, predictions"),
                row_shares=[3, 2, 1],
                name=m,
            )
        )
    root = tabs[0] if len(tabs) == 1 else rrb.Tabs(*tabs)
    return rrb.Blueprint(root, rrb.TimePanel(timeline="increment"), collapse_panels=False)


def experiment_blueprint(strategies: Sequence[str]) -> Any:
    """A_t (mean, mean +- std, each run), old / new accuracy and the mean a[t, k] of experiments.

    Entity filters take no mid-path wildcard, so each strategy's paths are listed.
    """
    import rerun.blueprint as rrb

    bases = ["/" + _entity("experiment", s) for s in strategies]
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.TimeSeriesView(
                origin="/experiment",
                contents=[f"{b}/accuracy_per_task/**" for b in bases],
                name="accuracy per task A_t (%)",
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(
                    origin="/experiment",
                    contents=[f"{b}/{k}" for b in bases for k in ("old_accuracy", "new_accuracy")],
                    name="old / new class accuracy (%)",
                ),
                rrb.Tabs(
                    *[rrb.TensorView(origin=f"{b}/acc_matrix", name=f"{s}: mean a[t, k]") for b, s in
                      zip(bases, strategies, strict=True)],
                    *[rrb.TextDocumentView(origin=f"{b}/summary", name=f"{s}: summary") for b, s in
                      zip(bases, strategies, strict=True)],
                ),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="increment"),
    )  # fmt: skip


# ----- accuracy over increments ----------------------------------------------------------------
def matrix_rows_to_tensor(rows: Mapping[int, Sequence[float]]) -> np.ndarray:
    """a[t, k] (T x T, NaN where undefined) from rows keyed by t."""
    t_count = max(rows) + 1 if rows else 0
    out = np.full((t_count, t_count), np.nan, np.float32)
    for t, row in rows.items():
        vals = np.asarray(row, dtype=np.float32)[: t + 1]
        out[t, : len(vals)] = vals
    return out


def log_accuracy_point(
    rec: rr.RecordingStream,
    prefix: str,
    increment: int,
    per_task: Sequence[float],
    old: float | None,
    new: float | None,
) -> None:
    """A_t, old and new accuracy (percent) at ``increment`` (= tasks learned) on timeline ``increment``."""
    import rerun as rr

    rec.set_time("increment", sequence=increment)
    vals = [v for v in per_task if v is not None and np.isfinite(v)]
    if vals:
        rec.log(f"{prefix}/accuracy_per_task", rr.Scalars(float(np.mean(vals))))
    if old is not None and np.isfinite(old):
        rec.log(f"{prefix}/old_accuracy", rr.Scalars(float(old)))
    if new is not None and np.isfinite(new):
        rec.log(f"{prefix}/new_accuracy", rr.Scalars(float(new)))


def log_matrix(
    rec: rr.RecordingStream,
    entity: str,
    matrix: np.ndarray,
    dims: Sequence[str],
    value_range: tuple[float, float] | None = (0.0, 100.0),
) -> None:
    import rerun as rr

    rec.log(
        entity,
        rr.Tensor(np.asarray(matrix, dtype=np.float32), dim_names=list(dims), value_range=value_range),
    )


def holdout_row(record: VersionRecord) -> list[float]:
    """a[t, k] (percent) of a version from its held-out per-class accuracy, averaged per task.

    The record keeps per-class accuracy, not per-class counts, so a task of several classes gets
    the mean of its classes (exact for the paper's one-class tasks).
    """
    per_class = record.accuracy.per_class
    row = []
    for task in record.tasks:
        vals = [per_class[c] for c in task if c in per_class]
        row.append(float(np.mean(vals) * 100) if vals else float("nan"))
    return row


def evaluation_row(
    result: EvaluationResult, tasks: Sequence[Sequence[str]]
) -> tuple[list[float], float, float]:
    """a[t, k] (percent, pooled over each task's samples), old and new accuracy of an Evaluate."""
    by_class = {c.label: c for c in result.per_class}

    def pooled(classes: Iterable[str]) -> float:
        found = [by_class[c] for c in classes if c in by_class and by_class[c].samples]
        samples = sum(c.samples for c in found)
        return sum(c.correct for c in found) / samples * 100 if samples else float("nan")

    row = [pooled(t) for t in tasks]
    old = pooled(c for t in tasks[:-1] for c in t)
    new = pooled(tasks[-1]) if tasks else float("nan")
    return row, old, new


# ----- hagil experiment --rerun --------------------------------------------------------------------
PALETTE = ((31, 119, 180), (255, 127, 14), (44, 160, 44), (214, 39, 40), (148, 103, 189), (140, 86, 75))
"""matplotlib's tab10 (as the accuracy-per-task plot of hagil_tools): strategy i has one colour in both."""


def log_experiment(rec: rr.RecordingStream, summary: Mapping[str, Any], index: int = 0) -> None:
    """An experiment's runs: A_t per run and its mean +- std, old/new accuracy, the mean a[t, k].

    Logged under ``experiment/{strategy}``, so recordings of several strategies can be opened
    together and compared on one plot, as the paper's accuracy-per-task figures.
    """
    import rerun as rr

    name = str(summary.get("strategy", "strategy"))
    base = _entity("experiment", name)
    colour = PALETTE[index % len(PALETTE)]
    styles = {
        "accuracy_per_task/mean": rr.SeriesLines(colors=colour, widths=3.0, names=f"{name} mean"),
        "accuracy_per_task/mean_plus_std": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} +std"),
        "accuracy_per_task/mean_minus_std": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} -std"),
        "old_accuracy": rr.SeriesLines(colors=colour, widths=2.0, names=f"{name} old classes"),
        "new_accuracy": rr.SeriesLines(colors=colour, widths=1.0, names=f"{name} new classes"),
    }
    for path, style in styles.items():
        rec.log(f"{base}/{path}", style, static=True)
    mean = summary["accuracy_per_task"]["mean"]
    std = summary["accuracy_per_task"]["std"]
    old = summary.get("old_class_accuracy", {}).get("mean", [])
    new = summary.get("new_class_accuracy", {}).get("mean", [])
    for t, (m, s) in enumerate(zip(mean, std, strict=True)):
        rec.set_time("increment", sequence=t + 1)
        if m is None:
            continue
        rec.log(f"{base}/accuracy_per_task/mean", rr.Scalars(m))
        rec.log(f"{base}/accuracy_per_task/mean_plus_std", rr.Scalars(m + (s or 0.0)))
        rec.log(f"{base}/accuracy_per_task/mean_minus_std", rr.Scalars(m - (s or 0.0)))
        if t < len(old) and old[t] is not None:
            rec.log(f"{base}/old_accuracy", rr.Scalars(old[t]))
        if t < len(new) and new[t] is not None:
            rec.log(f"{base}/new_accuracy", rr.Scalars(new[t]))
    for run in summary.get("per_run", []):
        mat = np.array(run["acc_matrix"], dtype=float)
        for t in range(len(mat)):
            vals = mat[t, : t + 1]
            vals = vals[np.isfinite(vals)]
            if len(vals):
                rec.set_time("increment", sequence=t + 1)
                rec.log(f"{base}/runs/{run['run']}/accuracy_per_task", rr.Scalars(float(vals.mean())))
    rec.set_time("increment", sequence=len(mean))
    if summary.get("acc_matrix"):
        mat = np.array([[np.nan if v is None else v for v in row] for row in summary["acc_matrix"]], float)
        log_matrix(rec, f"{base}/acc_matrix", mat, ("task_learned", "task_tested"))
    rec.log(
        f"{base}/summary",
        rr.TextDocument(
            f"{summary.get('strategy')} on {summary.get('dataset')}: {summary.get('runs')} runs, "
            f"{summary.get('num_classes')} classes, final accuracy "
            f"{summary['final_accuracy']['mean']:.2f} +- {summary['final_accuracy']['std']:.2f} %"
        ),
        static=True,
    )


def save_experiment(path: str | Path, summaries: Sequence[Mapping[str, Any]]) -> Path:
    """Write the summaries of one or more experiments to an ``.rrd`` file."""
    rec = open_recording("save", path=path, application_id="hagil_experiment")
    try:
        strategies = list(dict.fromkeys(str(x.get("strategy", "strategy")) for x in summaries))
        rec.send_blueprint(experiment_blueprint(strategies), make_active=True, make_default=True)
        for i, s in enumerate(summaries):
            log_experiment(rec, s, i)
    finally:
        rec.flush()
        rec.disconnect()
    return Path(path)


# ----- reading recordings back -----------------------------------------------------------------------
def rrd_entity_rows(path: str | Path) -> dict[str, int]:
    """Rows logged per entity path in an ``.rrd`` (first recording), e.g. for tests and `hagil` tools."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


# ----- the service's logger ---------------------------------------------------------------------------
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
