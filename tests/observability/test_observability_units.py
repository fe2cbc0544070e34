"""Observability pieces on their own: the interceptor on every RPC kind, the timed scorer, the Rerun
logger's sampling and back-pressure, the hand topology, the plots and `hagil experiment --plot/--rerun`."""

from __future__ import annotations

import json
import threading
import time
from concurrent import futures
from pathlib import Path
from typing import Any

import grpc
import matplotlib.image
import numpy as np
import pytest
from prometheus_client import REGISTRY
from service_helpers import LANDMARKS, landmarks, requires_landmarks

from hagil_client.plots import confusion_matrix_plot
from hagil_service.api.types import HandResult, ImageData, PredictResult
from hagil_service.cli.main import main
from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.observability import rerun_log, rerun_service
from hagil_service.observability.metrics import MetricsInterceptor, MetricsServer, timed_scorer
from hagil_tools.plots import accuracy_per_task_plot, load_summaries


def sample(name: str, **labels: str) -> float:
    return REGISTRY.get_sample_value(name, labels) or 0.0


# ----- the interceptor -----------------------------------------------------------------------------
def _echo(request: bytes, context: grpc.ServicerContext) -> bytes:
    if request == b"missing":
        context.abort(grpc.StatusCode.NOT_FOUND, "no such thing")
    if request == b"bug":
        raise RuntimeError("unexpected")
    return request


def _count_up(request: bytes, context: grpc.ServicerContext) -> Any:
    for i in range(int(request)):
        yield str(i).encode()
        if request == b"100":
            time.sleep(0.01)


def _join(requests: Any, context: grpc.ServicerContext) -> bytes:
    return b"".join(requests)


def _echo_each(requests: Any, context: grpc.ServicerContext) -> Any:
    yield from requests


@pytest.fixture(scope="module")
def toy_server() -> Any:
    """A generic (bytes in, bytes out) service with one method of each kind, behind the interceptor."""
    handler = grpc.method_handlers_generic_handler(
        "toy.Toy",
        {
            "Echo": grpc.unary_unary_rpc_method_handler(_echo),
            "Count": grpc.unary_stream_rpc_method_handler(_count_up),
            "Join": grpc.stream_unary_rpc_method_handler(_join),
            "EchoEach": grpc.stream_stream_rpc_method_handler(_echo_each),
        },
    )
    server = grpc.server(futures.ThreadPoolExecutor(4), interceptors=[MetricsInterceptor()])
    server.add_generic_rpc_handlers((handler,))
    port = server.add_insecure_port("127.0.0.1:0")
    server.start()
    channel = grpc.insecure_channel(f"127.0.0.1:{port}")
    yield channel
    channel.close()
    server.stop(0)


def _requests(rpc: str, code: str) -> float:
    return sample("hagil_rpc_requests_total", service="toy.Toy", rpc=rpc, code=code)


def test_interceptor_counts_unary_calls_by_status_code(toy_server: grpc.Channel) -> None:
    echo = toy_server.unary_unary("/toy.Toy/Echo")
    before = {c: _requests("Echo", c) for c in ("OK", "NOT_FOUND", "UNKNOWN")}
    assert echo(b"hi", timeout=10) == b"hi"
    assert echo(b"again", timeout=10) == b"again"
    with pytest.raises(grpc.RpcError) as err:
        echo(b"missing", timeout=10)
    assert err.value.code() == grpc.StatusCode.NOT_FOUND
    with pytest.raises(grpc.RpcError) as err:
        echo(b"bug", timeout=10)
    assert err.value.code() == grpc.StatusCode.UNKNOWN
    assert _requests("Echo", "OK") - before["OK"] == 2
    assert _requests("Echo", "NOT_FOUND") - before["NOT_FOUND"] == 1
    assert _requests("Echo", "UNKNOWN") - before["UNKNOWN"] == 1
    labels = {"service": "toy.Toy", "rpc": "Echo", "code": "OK"}
    assert sample("hagil_rpc_duration_seconds_count", **labels) == _requests("Echo", "OK")
    assert sample("hagil_rpc_in_flight_requests", service="toy.Toy", rpc="Echo") == 0


def test_interceptor_times_and_counts_streams(toy_server: grpc.Channel) -> None:
    count = toy_server.unary_stream("/toy.Toy/Count")
    join = toy_server.stream_unary("/toy.Toy/Join")
    each = toy_server.stream_stream("/toy.Toy/EchoEach")
    sent0 = sample("hagil_rpc_stream_messages_sent_total", service="toy.Toy", rpc="Count")
    recv0 = sample("hagil_rpc_stream_messages_received_total", service="toy.Toy", rpc="Join")
    both0 = (
        sample("hagil_rpc_stream_messages_received_total", service="toy.Toy", rpc="EchoEach"),
        sample("hagil_rpc_stream_messages_sent_total", service="toy.Toy", rpc="EchoEach"),
    )
    assert list(count(b"5", timeout=10)) == [b"0", b"1", b"2", b"3", b"4"]
    assert join(iter([b"a", b"b", b"c"]), timeout=10) == b"abc"
    assert list(each(iter([b"x", b"y"]), timeout=10)) == [b"x", b"y"]
    assert sample("hagil_rpc_stream_messages_sent_total", service="toy.Toy", rpc="Count") - sent0 == 5
    assert sample("hagil_rpc_stream_messages_received_total", service="toy.Toy", rpc="Join") - recv0 == 3
    assert (
        sample("hagil_rpc_stream_messages_received_total", service="toy.Toy", rpc="EchoEach") == both0[0] + 2
    )
    assert sample("hagil_rpc_stream_messages_sent_total", service="toy.Toy", rpc="EchoEach") == both0[1] + 2
    for rpc in ("Count", "Join", "EchoEach"):
        assert _requests(rpc, "OK") >= 1
    # a client that leaves mid-stream: the call ends CANCELLED, in-flight goes back to 0
    cancelled0 = _requests("Count", "CANCELLED")
    call = count(b"100", timeout=30)
    assert next(call) == b"0"
    call.cancel()
    deadline = time.monotonic() + 10
    while _requests("Count", "CANCELLED") == cancelled0 and time.monotonic() < deadline:
        time.sleep(0.02)
    assert _requests("Count", "CANCELLED") == cancelled0 + 1
    assert sample("hagil_rpc_in_flight_requests", service="toy.Toy", rpc="Count") == 0


def test_metrics_server_serves_the_registry_on_its_own_port() -> None:
    import urllib.request

    server = MetricsServer("127.0.0.1", 0)
    try:
        text = urllib.request.urlopen(f"http://127.0.0.1:{server.port}/metrics", timeout=10).read().decode()
    finally:
        server.close()
    assert "hagil_build_info{" in text
    assert "# TYPE hagil_rpc_duration_seconds histogram" in text
    assert "_created" not in text  # created series are off


def test_metrics_server_with_a_token_refuses_requests_that_lack_it(monkeypatch, tmp_path) -> None:
    import urllib.error
    import urllib.request

    from hagil_service.config import ObservabilitySettings

    secret = "metrics-scraper-secret-0123456789"
    monkeypatch.setenv("HAGIL_TEST_METRICS_TOKEN", secret)
    obs = ObservabilitySettings(metrics_port=0, metrics_token_env="HAGIL_TEST_METRICS_TOKEN")
    assert obs.metrics_token() == secret and ObservabilitySettings().metrics_token() is None
    (tmp_path / "short").write_text("abc\n")
    with pytest.raises(InvalidInputError, match="at least"):
        ObservabilitySettings(metrics_token_file=tmp_path / "short").metrics_token()

    server = MetricsServer("127.0.0.1", 0, token=secret)
    url = f"http://127.0.0.1:{server.port}/metrics"

    def get(auth: str | None) -> tuple[int, str]:
        req = urllib.request.Request(url, headers={"Authorization": auth} if auth else {})
        try:
            with urllib.request.urlopen(req, timeout=10) as resp:
                return resp.status, resp.read().decode()
        except urllib.error.HTTPError as exc:
            return exc.code, exc.read().decode()

    try:
        assert get(None)[0] == 401 and "Bearer" in get(None)[1]
        assert get(f"Bearer {secret}x")[0] == 401 and get(secret)[0] == 401
        status, text = get(f"Bearer {secret}")
    finally:
        server.close()
    assert status == 200 and "hagil_build_info{" in text and secret not in text


# ----- stages -------------------------------------------------------------------------------------
@requires_landmarks
def test_timed_scorer_gives_the_learners_scores() -> None:
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params={"epochs_first": 3}))
    learner.learn({"a": landmarks("a"), "b": landmarks("b")})
    x = np.concatenate([landmarks("a", (3,), 5), landmarks("b", (3,), 5)])
    before = sample("hagil_inference_seconds_count"), sample("hagil_feature_computation_seconds_count")
    np.testing.assert_array_equal(timed_scorer(learner)(x), learner.scores(x))
    assert sample("hagil_inference_seconds_count") == before[0] + 1
    assert sample("hagil_feature_computation_seconds_count") == before[1] + 1


def test_hand_skeleton_is_mediapipes() -> None:
    hlc = pytest.importorskip("mediapipe.tasks.python.vision").HandLandmarksConnections
    assert {tuple(sorted(e)) for e in rerun_log.HAND_EDGES} == {
        tuple(sorted((c.start, c.end))) for c in hlc.HAND_CONNECTIONS
    }
    assert len(rerun_log.HAND_EDGES) == 21 and len(rerun_log.KEYPOINT_NAMES) == 21


# ----- the Rerun logger -------------------------------------------------------------------------------
def _result(label: str = "a") -> PredictResult:
    lm = np.random.default_rng(0).uniform(0.2, 0.8, (21, 3)).astype(np.float32)
    return PredictResult("m1", 3, [HandResult(0, label, 0.9, [label], [0.9], landmarks=lm)])


def test_rerun_logger_samples_every_nth_and_drops_when_full(tmp_path: Path) -> None:
    import cv2

    path = tmp_path / "sampled.rrd"
    recording = rerun_log.open_recording("save", path=path)
    logger = rerun_service.RerunLogger(recording, sample_every=3, queue_size=2)
    gate, started = threading.Event(), threading.Event()
    real = logger._log_predict

    def slow(payload: Any) -> None:  # the viewer (or disk) stalls: the queue fills up
        started.set()
        gate.wait(30)
        real(payload)

    logger._log_predict = slow  # type: ignore[method-assign]
    jpeg = cv2.imencode(".jpg", np.zeros((90, 120, 3), np.uint8))[1].tobytes()
    dropped0 = sample("hagil_rerun_dropped_total")
    worst = 0.0
    for i in range(30):  # calls 0, 3, ..., 27 are sampled: 10 samples
        t0 = time.perf_counter()
        logger.predicted(_result(), images=[ImageData(jpeg)])
        worst = max(worst, time.perf_counter() - t0)
        if i == 0:
            assert started.wait(10)
    # queue_size counts the sample being logged and those waiting: 0 and 3 are taken, 8 dropped
    assert sample("hagil_rerun_dropped_total") - dropped0 == 8
    assert worst < 0.05  # never waits for the stalled logger
    gate.set()
    logger.close()
    rows = rerun_log.rrd_entity_rows(path)
    assert rows["/models/m1/predict/image"] == rows["/models/m1/predict/hands"] == 2


# ----- plots ----------------------------------------------------------------------------------------
def _summary(strategy: str, curve: list[float], runs: int = 3) -> dict[str, Any]:
    t = len(curve)
    return {
        "strategy": strategy,
        "dataset": "toy",
        "split": "random",
        "runs": runs,
        "num_classes": t + 1,
        "num_tasks": t,
        "config": {"first_classes": 2, "classes_per_task": 1},
        "accuracy_per_task": {"mean": curve, "std": [2.0] * t},
        "final_accuracy": {"mean": curve[-1], "std": 2.0},
    }


def test_accuracy_per_task_plot_draws_several_strategies(tmp_path: Path) -> None:
    out = accuracy_per_task_plot(
        [_summary("icarl", [99, 95, 93, 90]), _summary("finetune", [99, 60, 40, 30])], tmp_path / "a.png"
    )
    img = matplotlib.image.imread(out)
    assert img.shape[:2] == (462, 682)  # reproduce.report's 6.2 x 4.2 in at 110 dpi
    # both curves are drawn: matplotlib's default first two colours (tab:blue, tab:orange) appear
    rgb = (img[:, :, :3] * 255).round().astype(int).reshape(-1, 3)
    for colour in ((31, 119, 180), (255, 127, 14)):
        assert (np.abs(rgb - colour).sum(axis=1) < 30).sum() > 200, colour
    with pytest.raises(ValueError):
        accuracy_per_task_plot([], tmp_path / "none.png")
    with pytest.raises(ValueError):
        accuracy_per_task_plot([_summary("x", [90])], tmp_path / "b.png", labels=["x", "y"])


def test_confusion_matrix_plot(tmp_path: Path) -> None:
    cm = np.array([[8, 2, 0], [1, 9, 0], [0, 0, 10]])
    out = confusion_matrix_plot(cm, ["a", "b", "c"], tmp_path / "cm.png")
    img = matplotlib.image.imread(out)
    assert img.shape[0] == 495 and img.shape[1] == 627  # 5.7 x 4.5 in at 110 dpi for 3 classes
    # the diagonal is the darkest: the cell of "c" (100 %) is far darker than an empty cell
    assert img[:, :, :3].min() < 0.3
    with pytest.raises(ValueError):
        confusion_matrix_plot(cm, ["a", "b"], tmp_path / "bad.png")


def test_load_summaries_rejects_what_is_not_a_report(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text('{"hello": 1}')
    with pytest.raises(InvalidInputError):
        load_summaries([bad])
    with pytest.raises(InvalidInputError):
        load_summaries([tmp_path / "missing.json"])


# ----- hagil experiment --plot --rerun ----------------------------------------------------------------
@requires_landmarks
def test_experiment_cli_writes_plot_and_recording(tmp_path: Path) -> None:
    png, rrd, other = tmp_path / "acc.png", tmp_path / "runs.rrd", tmp_path / "other.json"
    other.write_text(json.dumps(_summary("finetune", [99, 60, 40])))  # an earlier report to compare with
    args = ["experiment", "--dataset", str(LANDMARKS), "--test-subjects", "3,4", "--runs", "2"]
    args += ["--max-classes", "4", "--epochs-first", "4", "--epochs-incremental", "2", "--workers", "1"]
    args += ["--quiet", "--plot", str(png), "--plot-with", str(other), "--rerun", str(rrd)]
    assert main(args) == 0
    img = matplotlib.image.imread(png)
    assert img.shape[:2] == (462, 682)
    rgb = (img[:, :, :3] * 255).round().astype(int).reshape(-1, 3)
    for colour in ((31, 119, 180), (255, 127, 14)):  # this run's curve and the earlier report's
        assert (np.abs(rgb - colour).sum(axis=1) < 30).sum() > 200, colour
    rows = rerun_log.rrd_entity_rows(rrd)
    tasks = 3  # 2 first classes, then one class per task
    assert rows["/experiment/icarl/accuracy_per_task/mean"] == tasks + 1  # + its static SeriesLines style
    for run in (0, 1):
        assert rows[f"/experiment/icarl/runs/{run}/accuracy_per_task"] == tasks
    assert rows["/experiment/icarl/acc_matrix"] == 1
    # a bad --plot-with fails before any run starts
    assert main([*args[:-6], "--plot", str(png), "--plot-with", str(tmp_path / "missing.json")]) == 2
