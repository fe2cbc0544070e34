"""GestureService over a real gRPC server in this process (inline training, landmarks and images).

Checks the transport contract: status codes and messages, no UNKNOWN for bugs, health and
reflection, streaming progress and StreamPredict.
"""

from __future__ import annotations

import threading

import grpc
import numpy as np
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from service_helpers import landmarks, photos, requires_landmarks, requires_photos

from hagil_client import (
    AlreadyExistsError,
    FailedPreconditionError,
    HagilClient,
    InternalError,
    InvalidArgumentError,
    NotFoundError,
    UnavailableError,
)
from hagil_client.client import NO_RETRY
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.config import load_settings
from hagil_service.server.server import HagilServer
from hagil_service.server.servicer import SERVICE_NAME, GestureServicer

pytestmark = requires_landmarks


def make_settings(tmp_path):
    return load_settings(
        None,
        server={"port": 0, "grace_seconds": 2},
        storage={"data_dir": tmp_path / "data"},
        training={"isolation": "thread"},
        model_defaults={"strategy_params": {"epochs_first": 8, "epochs_incremental": 4}},
    )


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    server = HagilServer(make_settings(tmp_path_factory.mktemp("grpc")))
    port = server.start()
    client = HagilClient(f"127.0.0.1:{port}", retry=NO_RETRY, timeout=60)
    client.add_class({c: landmarks(c) for c in ("a", "b", "l")})
    yield server, client
    client.close()
    server.stop(2)


def test_every_rpc_is_guarded():
    for method in pb.DESCRIPTOR.services_by_name["GestureService"].methods:
        assert getattr(getattr(GestureServicer, method.name), "__hagil_guarded__", False), method.name


def test_health_and_reflection(served):
    server, client = served
    assert client.health("") == "SERVING" and client.health(SERVICE_NAME) == "SERVING"
    from grpc_reflection.v1alpha.proto_reflection_descriptor_database import ProtoReflectionDescriptorDatabase

    db = ProtoReflectionDescriptorDatabase(client.channel)
    services = set(db.get_services())
    assert {SERVICE_NAME, "grpc.health.v1.Health"} <= services
    assert db.FindFileContainingSymbol(SERVICE_NAME).name == "hagil/v1/gesture_service.proto"


def test_predict_landmarks_answers_with_version_and_top_k(served):
    _, client = served
    result = client.predict(landmarks=landmarks("l", (5,), 6), top_k=2)
    assert result.model_version == 1 and len(result.hands) == 6
    assert [h.input_index for h in result.hands] == list(range(6))
    assert sum(h.label == "l" for h in result.hands) >= 5
    for h in result.hands:
        assert len(h.top_k) == 2 and h.top_k[0] == (h.label, pytest.approx(h.score))
        assert h.top_k[0][1] >= h.top_k[1][1]


@pytest.mark.parametrize(
    ("call", "error", "text"),
    [
        (
            lambda c: c.predict(landmarks=landmarks("a", (5,), 1), model_id="robot"),
            NotFoundError,
            "model 'robot'",
        ),
        (lambda c: c.predict(landmarks=landmarks("a", (5,), 1), version=9), NotFoundError, "no version 9"),
        (
            lambda c: c.predict(landmarks=landmarks("a", (5,), 1), model_id="bad id"),
            InvalidArgumentError,
            "model id",
        ),
        (lambda c: c.add_class({"a": landmarks("a")}), AlreadyExistsError, "already has class 'a'"),
        (lambda c: c.rollback(7), NotFoundError, "no version 7"),
        (lambda c: c.rollback(1), FailedPreconditionError, "already current"),
        (lambda c: c.rollback(0), InvalidArgumentError, "must name the version"),
        (lambda c: c.list_versions("ghost"), NotFoundError, "model 'ghost' does not exist"),
        (lambda c: c.evaluate({"q": landmarks("q", (5,), 2)}), InvalidArgumentError, "labels not in version"),
        (lambda c: c.add_class({}), InvalidArgumentError, "at least one class"),
    ],
)
def test_errors_map_to_status_codes(served, call, error, text):
    _, client = served
    with pytest.raises(error, match=text):
        call(client)


def test_malformed_messages_are_invalid_argument(served):
    _, client = served
    stub = client.stub
    cases = [
        (
            pb.PredictRequest(landmarks=pb.LandmarkArray(dims=3, values=[0.1] * 62)),
            "not a whole number of hands",
        ),
        (pb.PredictRequest(landmarks=pb.LandmarkArray(dims=4, values=[0.1] * 84)), "dims must be 2 or 3"),
        (pb.PredictRequest(), "neither images nor landmarks"),
        (
            pb.PredictRequest(
                images=[pb.ImageInput(data=b"x")], landmarks=pb.LandmarkArray(dims=2, values=[0.0] * 42)
            ),
            "not both",
        ),
        (pb.PredictRequest(landmarks=pb.LandmarkArray(dims=2, values=[float("nan")] * 42)), "NaN"),
    ]
    for request, text in cases:
        with pytest.raises(grpc.RpcError) as info:
            stub.Predict(request, timeout=10)
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT, request
        assert text in info.value.details()


@requires_photos
def test_undecodable_image_names_the_image(served):
    _, client = served
    with pytest.raises(InvalidArgumentError, match="image 'broken.jpg'"):
        client.predict_raw(
            pb.PredictRequest(images=[pb.ImageInput(data=b"\xff\xd8\xffjunk", name="broken.jpg")])
        )
    result = client.predict(images=photos("a", (5,), 2))  # real photos through the backend
    assert len(result.hands) == 2 and result.backend.startswith("mediapipe")
    assert result.hands[0].landmarks.shape == (21, 3) and result.hands[0].bbox is not None


def test_unexpected_errors_become_internal_with_an_id(served, monkeypatch):
    server, client = served

    def boom(*a, **k):
        raise KeyError("secret detail")

    monkeypatch.setattr(server.manager, "list_models", boom)
    monkeypatch.setattr(server.manager, "submit_add_class", boom)
    with pytest.raises(InternalError, match=r"internal error [0-9a-f]{10} \(KeyError\)") as info:
        client.list_models()
    assert "secret" not in str(info.value)
    with pytest.raises(InternalError):
        client.add_class({"z": landmarks("y")})


def test_add_class_streams_progress_and_lists(served):
    _, client = served
    steps = list(client.add_class_stream({"y": landmarks("y")}, model_id="side", holdout_fraction=0.25))
    stages = [s.stage for s in steps]
    assert stages[0] == "queued" and stages[-1] == "committed" and "training" in stages
    version = steps[-1].version
    assert version is not None and version.model_id == "side" and version.class_names == ["y"]
    # a one-class model is a detector: no accuracy over one class, an acceptance threshold instead
    assert version.accuracy.samples == 0 and version.accuracy.overall is None
    assert version.open_set["threshold"] and 0 < version.open_set["accepted"] <= 1
    # known-ness in the shipped prior space (the service default), also for a detector
    assert version.open_set["score"] == "prior-cosine" and version.open_set["samples"] > 0
    assert version.current and version.strategy == "ncm"  # 'auto' on the default features: ncm on hand-v1
    assert version.strategy_params["epochs_first"] == 8 and version.epochs == 0
    assert [m.model_id for m in client.list_models()] == ["default", "side"]
    assert client.get_version("side").version == 1
    number, classes = client.list_classes("side")
    # a one-class detector keeps every training sample (they train the next task as its first)
    kept = [(c.name, c.task_index, c.exemplars) for c in classes]
    assert number == 1 and kept == [("y", 0, version.train_samples)] and version.train_samples > 5


def test_stream_predict_with_landmarks_and_smoothing(served):
    _, client = served
    frames = [(landmarks("a", (5,), 1), 10 * (i + 1)) for i in range(4)]
    out = list(client.stream_predict(frames, smoothing_window=2))
    assert [f.frame_index for f in out] == [0, 1, 2, 3]
    assert [f.timestamp_ms for f in out] == [10, 20, 30, 40]
    assert [f.hands[0].smoothed_frames for f in out] == [1, 2, 2, 2]
    assert all(f.hands[0].label == "a" and f.model_version == 1 for f in out)
    backwards = [(landmarks("a", (5,), 1), 50), (landmarks("a", (5,), 1), 40)]
    with pytest.raises(InvalidArgumentError, match="not after the previous frame"):
        list(client.stream_predict(backwards))


def test_stream_predict_skips_bad_frames_when_asked(served):
    _, client = served
    good = landmarks("a", (5,), 1)
    nan = good.copy()
    nan[0, 3, 0] = np.nan
    frames = [(good, 10), (nan, 20), (b"\xff\xd8\xffnot a jpeg", 30), (good, 25), (good, 40)]
    out = list(client.stream_predict(frames, skip_bad_frames=True))
    assert [f.frame_index for f in out] == [0, 1, 2, 3, 4]
    assert [bool(f.error) for f in out] == [False, True, True, True, False]
    assert "NaN" in out[1].error and "frame 1" in out[1].error
    assert "frame 2" in out[2].error and "not after the previous frame" in out[3].error
    assert all(not f.hands for f in out[1:4])
    assert out[0].hands[0].label == out[4].hands[0].label == "a" and out[4].timestamp_ms == 40
    # without the flag the first bad frame ends the stream, with the same message
    with pytest.raises(InvalidArgumentError, match="NaN"):
        list(client.stream_predict(frames))


def test_not_serving_until_loaded(tmp_path):
    server = HagilServer(make_settings(tmp_path))
    release = threading.Event()
    real_start = server.manager.start

    def slow_start():
        assert release.wait(30)
        real_start()

    server.manager.start = slow_start  # type: ignore[method-assign]
    thread = threading.Thread(target=server.start)
    thread.start()
    try:
        while not server.port:
            threading.Event().wait(0.01)
        channel = grpc.insecure_channel(f"127.0.0.1:{server.port}")
        health = health_pb2_grpc.HealthStub(channel)
        check = health.Check(health_pb2.HealthCheckRequest(service=SERVICE_NAME), timeout=5)
        assert check.status == health_pb2.HealthCheckResponse.NOT_SERVING
        with HagilClient(f"127.0.0.1:{server.port}", retry=NO_RETRY) as client:
            with pytest.raises(UnavailableError, match="still loading"):
                client.list_models()
            release.set()
            thread.join(30)
            client.wait_until_serving(10)
            assert client.list_models() == []
        channel.close()
    finally:
        release.set()
        thread.join(30)
        server.stop(1)
