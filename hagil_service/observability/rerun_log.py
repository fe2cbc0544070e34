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

import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from prometheus_client import Counter

if TYPE_CHECKING:
    import rerun as rr

    from hagil_service.api.evaluation import EvaluationResult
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
def rrd_entity_rows(path: str | Path) -> dict[str, int]:
    """Rows logged per entity path in an ``.rrd`` (first recording), e.g. for tests and `hagil` tools."""
    from rerun.chunk import RrdReader

    counts: dict[str, int] = {}
    for chunk in RrdReader(str(path)).stream().to_chunks():
        counts[chunk.entity_path] = counts.get(chunk.entity_path, 0) + chunk.num_rows
    return counts


# ----- the service's logger ---------------------------------------------------------------------------
