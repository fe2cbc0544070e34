"""Observability of a real `hagil serve` process: /metrics after real calls, and its Rerun recording.

One server session (real Massey landmarks and photos, MediaPipe on the photos) makes a known set of
calls; the tests check that each counter and histogram moved by exactly what those calls imply,
that the per-model gauges match what the API reports, and that the `.rrd` written by the server
holds the entities, row counts and values of the same calls.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from prometheus_client.parser import text_string_to_metric_families
from service_helpers import landmarks, photos, requires_landmarks, requires_photos, serve

from hagil_client import AlreadyExistsError, HagilClient, InvalidArgumentError, NotFoundError
from hagil_service import __version__
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.observability.rerun_log import rrd_entity_rows

pytestmark = [requires_landmarks, requires_photos]
GS = "hagil.v1.GestureService"

Samples = dict[tuple[str, frozenset[tuple[str, str]]], float]


def scrape(port: int) -> Samples:
    text = urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10).read().decode()
    out: Samples = {}
    for family in text_string_to_metric_families(text):
        for s in family.samples:
            out[(s.name, frozenset(s.labels.items()))] = s.value
    return out


def value(samples: Samples, name: str, **labels: str) -> float:
    return samples.get((name, frozenset(labels.items())), 0.0)


def blank_jpeg() -> bytes:
    """A real, decodable photo of nothing: no backend finds a hand in it."""
    ok, buf = cv2.imencode(".jpg", np.full((160, 160, 3), 128, np.uint8))
    assert ok
    return buf.tobytes()


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("observability")
    rrd = tmp / "service.rrd"
    server = serve(
        tmp,
        training={"isolation": "thread"},
        model_defaults={"strategy": "icarl", "strategy_params": {"epochs_first": 8, "epochs_incremental": 4}},
        observability={"metrics_port": 0, "rerun": {"mode": "save", "path": str(rrd), "sample_every": 1}},
    )
    out: dict[str, Any] = {"rrd": rrd}
    try:
        port = json.loads(server.port_file.read_text())["metrics_port"]
        out["metrics_port"] = port
        with HagilClient(server.target) as c:
            c.wait_until_serving()
            out["v1"] = c.add_class({"a": landmarks("a"), "b": landmarks("b")})
            out["before"] = scrape(port)

            out["single"] = [c.predict(landmarks=landmarks("a", (3,), 1)) for _ in range(4)]
            out["batch"] = c.predict(landmarks=landmarks("b", (3,), 3))
            with pytest.raises(NotFoundError):
                c.predict(landmarks=landmarks("a", (3,), 1), model_id="nobody")
            with pytest.raises(InvalidArgumentError):
                c.predict_raw(pb.PredictRequest(model_id="default"))  # neither images nor landmarks
            out["photos"] = [c.predict(images=[str(p)]) for p in photos("b", (3,), 2)]
            out["blank"] = c.predict(images=[blank_jpeg()])
            out["frames"] = list(c.stream_predict(list(landmarks("a", (4,), 3))))
            out["eval"] = c.evaluate({"a": landmarks("a", (3,), 10), "b": landmarks("b", (3,), 10)})
            t0 = time.perf_counter()
            out["v2"] = c.add_class({"c": landmarks("c")})
            out["v2_client_seconds"] = time.perf_counter() - t0
            with pytest.raises(AlreadyExistsError):
                c.add_class({"a": landmarks("a", (4,), 5)})
            with pytest.raises(InvalidArgumentError):
                c.add_class({"z": [blank_jpeg()]})  # starts, then fails: no hand in any image
            out["classes"] = c.list_classes()[1]
            out["after"] = scrape(port)
    finally:
        assert server.stop() == 0
    out["rows"] = rrd_entity_rows(rrd)
    return out


def test_rpc_requests_and_latency_by_code(session: dict[str, Any]) -> None:
    before, after = session["before"], session["after"]

    def delta(name: str, **labels: str) -> float:
        return value(after, name, **labels) - value(before, name, **labels)

    expected = {
        ("Predict", "OK"): 8,  # 4 single + 1 batch + 2 photos + 1 blank
        ("Predict", "NOT_FOUND"): 1,
        ("Predict", "INVALID_ARGUMENT"): 1,
        ("StreamPredict", "OK"): 1,
        ("Evaluate", "OK"): 1,
        ("AddClass", "OK"): 1,
        ("AddClass", "ALREADY_EXISTS"): 1,
        ("AddClass", "INVALID_ARGUMENT"): 1,
    }
    for (rpc, code), n in expected.items():
        labels = {"service": GS, "rpc": rpc, "code": code}
        assert delta("hagil_rpc_requests_total", **labels) == n, (rpc, code)
        assert delta("hagil_rpc_duration_seconds_count", **labels) == n, (rpc, code)
        assert delta("hagil_rpc_duration_seconds_bucket", **labels, le="+Inf") == n, (rpc, code)
        assert delta("hagil_rpc_duration_seconds_sum", **labels) > 0, (rpc, code)
    assert value(after, "hagil_rpc_requests_total", service=GS, rpc="Predict", code="UNKNOWN") == 0
    # a Predict from landmarks answers in well under 100 ms on loopback, even on a busy CI machine
    fast = delta("hagil_rpc_duration_seconds_bucket", service=GS, rpc="Predict", code="OK", le="0.1")
    assert fast >= 5
    # the streams: StreamPredict reads its config and 3 frames and sends 3 predictions
    assert delta("hagil_rpc_stream_messages_received_total", service=GS, rpc="StreamPredict") == 4
    assert delta("hagil_rpc_stream_messages_sent_total", service=GS, rpc="StreamPredict") == 3
    progress = delta("hagil_rpc_stream_messages_sent_total", service=GS, rpc="AddClass")
    assert progress >= 4  # queued, training..., evaluating, committed of the successful job
    for rpc in ("Predict", "StreamPredict", "AddClass", "Evaluate"):
        assert value(after, "hagil_rpc_in_flight_requests", service=GS, rpc=rpc) == 0
    assert value(after, "hagil_build_info", version=__version__, **_build_labels(after)) == 1


def _build_labels(samples: Samples) -> dict[str, str]:
    for (name, labels), _ in samples.items():
        if name == "hagil_build_info":
            return {k: v for k, v in labels if k != "version"}
    raise AssertionError("hagil_build_info missing")


def test_stage_histograms_and_images_without_hand(session: dict[str, Any]) -> None:
    before, after = session["before"], session["after"]

    def delta(name: str, **labels: str) -> float:
        return value(after, name, **labels) - value(before, name, **labels)

    hands = (
        sum(len(p.hands) for p in session["single"])
        + len(session["batch"].hands)
        + sum(len(p.hands) for p in session["photos"])
        + sum(len(f.hands) for f in session["frames"])
    )
    assert hands == 4 + 3 + 2 + 3  # MediaPipe finds the one hand in each Massey photo
    assert delta("hagil_predicted_hands_total", model_id="default") == hands
    assert session["blank"].hands == []
    # images: 2 photos + the blank one (Predict) + the blank one of the failed AddClass
    assert delta("hagil_images_processed_total", backend="mediapipe") == 4
    assert delta("hagil_images_without_hand_total", backend="mediapipe") == 2
    assert delta("hagil_landmark_extraction_seconds_count", backend="mediapipe") == 4
    assert delta("hagil_landmark_extraction_seconds_sum", backend="mediapipe") > 0
    # every scored batch times its features and its forward pass: at least one per answered call
    batches = delta("hagil_inference_seconds_count")
    assert batches >= 4 + 1 + 2 + 3 + 1
    assert delta("hagil_feature_computation_seconds_count") == batches
    assert 0 < delta("hagil_inference_seconds_sum") < batches * 0.1
    assert delta("hagil_evaluations_total", model_id="default") == 1


def test_training_job_metrics(session: dict[str, Any]) -> None:
    before, after = session["before"], session["after"]

    def delta(name: str, **labels: str) -> float:
        return value(after, name, **labels) - value(before, name, **labels)

    # the duplicate class is refused before a job exists; the no-hand class starts and fails
    assert delta("hagil_training_jobs_started_total", strategy="icarl") == 2
    assert delta("hagil_training_jobs_completed_total", strategy="icarl", outcome="succeeded") == 1
    assert delta("hagil_training_jobs_completed_total", strategy="icarl", outcome="failed") == 1
    ok = {"strategy": "icarl", "outcome": "succeeded"}
    assert delta("hagil_training_job_duration_seconds_count", **ok) == 1
    # The job's duration covers what the server reports as training time and fits inside the
    # client's wall time of the call (bounds, not equality: a loaded machine stretches the gaps).
    duration = delta("hagil_training_job_duration_seconds_sum", **ok)
    assert session["v2"].train_seconds * 0.99 <= duration <= session["v2_client_seconds"] + 0.01
    assert value(after, "hagil_training_jobs_running") == 0
    assert value(after, "hagil_training_queue_length", model_id="default") == 0


def test_model_gauges_match_the_api(session: dict[str, Any]) -> None:
    before, after = session["before"], session["after"]
    v1, v2 = session["v1"], session["v2"]
    assert value(before, "hagil_model_version", model_id="default") == v1.version
    assert value(after, "hagil_model_version", model_id="default") == v2.version == v1.version + 1
    assert value(before, "hagil_model_classes", model_id="default") == 2
    assert value(after, "hagil_model_classes", model_id="default") == 3
    exemplars = sum(c.exemplars for c in session["classes"])
    assert exemplars > 0
    assert value(after, "hagil_model_exemplars", model_id="default") == exemplars
    assert value(after, "hagil_model_accuracy_ratio", model_id="default", source="holdout") == pytest.approx(
        v2.accuracy.overall
    )
    ev = session["eval"]
    assert value(after, "hagil_model_accuracy_ratio", model_id="default", source="evaluate") == pytest.approx(
        ev.correct / ev.samples
    )
    assert value(after, "hagil_model_info", model_id="default", strategy="icarl", backend="mediapipe") == 1


def _column(rrd: Path, entity: str, column: str) -> list[Any]:
    from rerun.chunk import RrdReader

    values: list[Any] = []
    for chunk in RrdReader(str(rrd)).stream().to_chunks():
        if chunk.entity_path == entity:
            values += chunk.to_record_batch().column(column).to_pylist()
    return values


def test_rerun_recording_has_the_session(session: dict[str, Any]) -> None:
    rows = session["rows"]
    base = "/models/default"
    # every answered Predict / StreamPredict frame (sample_every 1): 4 + 1 + 2 + 1 + 3
    calls = 11
    for entity in ("predict/hands", "predict/hands/skeleton", "predict/label", "predict/image"):
        assert rows[f"{base}/{entity}"] == calls, entity
    assert rows[f"{base}/predict/score"] == calls - 1  # the blank photo has no hand, so no score
    assert rows["/"] == 1  # the hand skeleton's AnnotationContext, static
    # two committed versions: accuracy per task, matrix, events; exemplars of each class they hold
    for entity in ("holdout/accuracy_per_task", "holdout/new_accuracy", "holdout/acc_matrix", "events"):
        assert rows[f"{base}/{entity}"] == 2, entity
    assert rows[f"{base}/holdout/old_accuracy"] == 1  # defined from the second task on
    assert rows[f"{base}/exemplars/a"] == rows[f"{base}/exemplars/b"] == 2
    assert rows[f"{base}/exemplars/c"] == rows[f"{base}/exemplars/c/skeleton"] == 1
    for entity in ("accuracy", "accuracy_per_task", "acc_matrix", "confusion", "report"):
        assert rows[f"{base}/evaluate/{entity}"] == 1, entity

    rrd = session["rrd"]
    ev = session["eval"]
    assert _column(rrd, f"{base}/evaluate/accuracy", "Scalars:scalars") == [
        [pytest.approx(ev.correct / ev.samples * 100)]
    ]
    matrices = _column(rrd, f"{base}/holdout/acc_matrix", "Tensor:data")
    assert sorted(m[0]["shape"] for m in matrices) == [[1, 1], [2, 2]]
    # image predictions are drawn in pixels over the photo, landmark ones in normalised units
    hands = _column(rrd, f"{base}/predict/hands", "Points2D:positions")
    assert len(hands) == calls and all(len(h) in (0, 21, 63) for h in hands)
    assert sum(1 for h in hands if h and max(p[0] for p in h) > 2) == 2  # the two photos
    exemplars = _column(rrd, f"{base}/exemplars/c", "Points2D:positions")[0]
    assert len(exemplars) == 21 * next(c.exemplars for c in session["classes"] if c.name == "c")


RERUN_CLI = Path(sys.executable).parent / "rerun"  # rerun-sdk's own command, in the venv


@pytest.mark.skipif(not RERUN_CLI.is_file(), reason="rerun CLI not installed beside python")
def test_rerun_cli_verifies_the_recording(session: dict[str, Any]) -> None:
    done = subprocess.run(
        [str(RERUN_CLI), "rrd", "verify", str(session["rrd"])], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
