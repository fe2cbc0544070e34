"""Every configured limit, enforced on the gRPC path: the status code, a message naming the limit,
and nothing changed in the registry by the refused request."""

from __future__ import annotations

import threading
import time

import cv2
import grpc
import numpy as np
import pytest
from call_probes import CallsFinished
from hardening_helpers import GatedExecutor, hands, running, settings

from hagil_client import (
    NO_RETRY,
    DeadlineExceededError,
    HagilClient,
    InvalidArgumentError,
    NotFoundError,
    ResourceExhaustedError,
)
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.server.manager import ModelManager
from hagil_service.serving.limits.limits import DeadlineInterceptor

LIMITS = {
    "max_message_bytes": 256 * 1024,
    "max_image_bytes": 4000,
    "max_image_pixels": 64 * 64,
    "max_images_per_request": 3,
    "max_landmarks_per_request": 40,
    "max_classes_per_request": 3,
    "max_classes_per_model": 5,
    "max_note_chars": 20,
    "max_hands_per_frame": 64,  # above max_landmarks_per_request: the stream's row limit is what is tested
}
PRECOMPUTED = {"backend": {"name": "precomputed"}}


def png(side: int, noise: bool = False) -> bytes:
    rng = np.random.default_rng(side)
    img = rng.integers(0, 255, (side, side, 3), np.uint8) if noise else np.zeros((side, side, 3), np.uint8)
    ok, buf = cv2.imencode(".png", img)
    assert ok
    return buf.tobytes()


def client_of(srv, **kwargs) -> HagilClient:
    return HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30, **kwargs)


def snapshot(srv) -> list[tuple[str, int, int]]:
    return [(m.model_id, m.current_version, m.num_versions) for m in srv.manager.registry.list_models()]


@pytest.fixture(scope="module")
def limited(tmp_path_factory):
    config = settings(tmp_path_factory.mktemp("limits"), limits=LIMITS, model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a"), "b": hands("b")})
        yield srv, client


def test_message_size(limited):
    srv, client = limited
    big = pb.PredictRequest(landmarks=pb.LandmarkArray(dims=3, values=np.zeros(70_000, np.float32)))
    assert big.ByteSize() > LIMITS["max_message_bytes"]
    with pytest.raises(grpc.RpcError) as info:
        client.stub.Predict(big, timeout=10)
    assert info.value.code() == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "larger than max" in info.value.details()


def test_image_bytes_and_pixels(limited):
    srv, client = limited
    noisy, huge = png(48, noise=True), png(100)
    assert len(noisy) > LIMITS["max_image_bytes"] and len(huge) < LIMITS["max_image_bytes"]
    with pytest.raises(InvalidArgumentError, match="image '#0'.*too big.*limit is 4000"):
        client.predict(images=[noisy])
    with pytest.raises(InvalidArgumentError, match="too many pixels: 100 x 100 = 10000, the limit is 4096"):
        client.predict(images=[huge])
    before = snapshot(srv)
    with pytest.raises(InvalidArgumentError, match="too many pixels"):
        client.add_class({"c": [huge]})
    with pytest.raises(InvalidArgumentError, match="too big"):
        client.evaluate({"a": [noisy]})
    assert snapshot(srv) == before


def test_images_per_request(limited):
    srv, client = limited
    four = [png(8)] * 4
    before = snapshot(srv)
    with pytest.raises(ResourceExhaustedError, match="4 images in one request; the limit is 3"):
        client.predict(images=four)
    with pytest.raises(ResourceExhaustedError, match="4 images in one request"):
        client.add_class({"c": four[:2], "d": four[:2]})  # counted over the whole AddClass
    with pytest.raises(ResourceExhaustedError, match="4 images"):
        client.evaluate({"a": four})
    assert snapshot(srv) == before


def test_landmarks_per_request(limited):
    srv, client = limited
    before = snapshot(srv)
    with pytest.raises(ResourceExhaustedError, match="41 landmark rows in one request; the limit is 40"):
        client.predict(landmarks=hands("a", 41))
    with pytest.raises(ResourceExhaustedError, match="42 landmark rows"):
        client.add_class({"c": hands("c", 21), "d": hands("d", 21)})
    with pytest.raises(ResourceExhaustedError, match="41 landmark rows"):
        client.evaluate({"a": hands("a", 41)})
    frames = [(hands("a", 41), 0)]
    with pytest.raises(ResourceExhaustedError, match="41 landmark rows"):
        list(client.stream_predict(frames))
    assert len(client.predict(landmarks=hands("a", 40)).hands) == 40
    assert snapshot(srv) == before


def test_classes_per_request_and_per_model(limited):
    srv, client = limited
    before = snapshot(srv)
    with pytest.raises(ResourceExhaustedError, match="4 classes in one request; the limit is 3"):
        client.add_class({c: hands(c, 4) for c in "cdef"})
    assert snapshot(srv) == before
    client.add_class({c: hands(c, 4) for c in "cde"}, model_id="side")
    client.add_class({c: hands(c, 4) for c in "fg"}, model_id="side")  # 5 classes: the limit
    before = snapshot(srv)
    with pytest.raises(ResourceExhaustedError, match="'side' would have 6 classes; the limit is 5"):
        client.add_class({"h": hands("h", 4)}, model_id="side")
    assert snapshot(srv) == before


def test_notes_and_names(limited):
    srv, client = limited
    before = snapshot(srv)
    with pytest.raises(InvalidArgumentError, match="note has 21 characters; the limit is 20"):
        client.add_class({"c": hands("c")}, note="x" * 21)
    with pytest.raises(InvalidArgumentError, match="control characters"):
        client.add_class({"c\nINFO forged log line": hands("c")})
    with pytest.raises(InvalidArgumentError, match="note has 21 characters"):
        client.rollback(1, note="x" * 21)
    assert snapshot(srv) == before


def test_models_per_server(tmp_path):
    with running(settings(tmp_path, limits={"max_models": 2})) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a")}, model_id="m1")
        client.add_class({"a": hands("a")}, model_id="m2")
        before = snapshot(srv)
        with pytest.raises(
            ResourceExhaustedError, match="already holds 2 models .limit 2.; cannot create model 'm3'"
        ):
            client.add_class({"a": hands("a")}, model_id="m3")
        assert snapshot(srv) == before
        assert client.add_class({"b": hands("b")}, model_id="m1").version == 2  # existing models still learn


def test_queue_and_jobs_per_server_and_deadlines(tmp_path):
    """One job trains (held by the gate); the queue per model and the jobs per server fill up."""
    config = settings(tmp_path, limits={"max_queue_per_model": 2, "max_jobs_per_server": 3})
    gated = GatedExecutor(seconds=60)
    with running(config, manager=ModelManager(config, executor=gated)) as srv, client_of(srv) as client:
        results: dict[str, object] = {}

        def teach(key: str, model: str, cls: str, timeout: float = 0) -> None:
            try:
                results[key] = client.add_class({cls: hands(cls)}, model_id=model, timeout=timeout)
            except Exception as exc:
                results[key] = exc

        first = threading.Thread(target=teach, args=("first", "m1", "a"))
        first.start()
        assert gated.started.acquire(timeout=30)  # m1's first job is training
        # m1's second job waits in the queue; its caller gives up after 1 s.
        late = threading.Thread(target=teach, args=("late", "m1", "b", 1.0))
        late.start()
        wait_until(lambda: srv.manager.list_models()[0].pending_jobs == 2)
        with pytest.raises(ResourceExhaustedError, match="2 AddClass jobs are already queued for 'm1'"):
            client.add_class({"c": hands("c")}, model_id="m1")
        other = threading.Thread(target=teach, args=("other", "m2", "a"))
        other.start()
        wait_until(lambda: sum(m.pending_jobs for m in srv.manager.list_models()) == 3)
        with pytest.raises(
            ResourceExhaustedError, match="3 AddClass jobs are queued or running on this server"
        ):
            client.add_class({"a": hands("a")}, model_id="m3")
        late.join(30)
        assert isinstance(results["late"], DeadlineExceededError)
        gated.gate.set()
        for t in (first, other):
            t.join(60)
        assert results["first"].version == 1 and results["other"].version == 1
        # The job whose caller left before it started never trained: m1 has one version only.
        assert [v.version for v in client.list_versions("m1")] == [1]
        assert client.list_classes("m1")[1][0].name == "a" and len(client.list_classes("m1")[1]) == 1


def wait_until(cond, timeout: float = 30.0) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < deadline, "condition not reached"
        time.sleep(0.02)


class SlowInterceptor(grpc.ServerInterceptor):
    """Holds every call for ``delay`` seconds before the rest of the chain sees it (a busy server)."""

    def __init__(self, delay: float) -> None:
        self.delay = delay

    def intercept_service(self, continuation, handler_call_details):
        time.sleep(self.delay)
        return continuation(handler_call_details)


def test_expired_deadline_is_not_worked_on(tmp_path):
    config = settings(tmp_path)
    finished = CallsFinished()
    interceptors = [finished, SlowInterceptor(0.4), DeadlineInterceptor()]
    with running(config, interceptors=interceptors) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a"), "b": hands("b")}, timeout=60)
        calls = []
        real = srv.manager.predict_landmarks
        srv.manager.predict_landmarks = lambda *a, **k: calls.append(1) or real(*a, **k)
        with pytest.raises(DeadlineExceededError):
            client.predict(landmarks=hands("a", 1), timeout=0.2)
        finished.wait_for("Predict", seen=True)  # the server took the call, past its deadline
        assert calls == []
        assert client.predict(landmarks=hands("a", 1), timeout=5).hands[0].label == "a"
        assert calls == [1]


def test_concurrent_rpcs(tmp_path):
    config = settings(tmp_path, limits={"max_concurrent_rpcs": 2})
    with running(config) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a")})
        release = threading.Event()

        def held_stream():
            yield hands("a", 1)
            release.wait(30)

        streams = [client.stream_predict(held_stream()) for _ in range(2)]
        for s in streams:
            assert next(s).hands[0].label == "a"  # both streams are open on the server
        with pytest.raises(ResourceExhaustedError):
            client.list_models()
        release.set()
        for s in streams:
            list(s)
        assert client.list_models()[0].model_id == "default"


def test_found_by_fuzzing(limited):
    """Regressions: each of these once ended INTERNAL, RESOURCE_EXHAUSTED or NaN scores."""
    srv, client = limited
    stub = client.stub
    cases = [
        # uint64 versions beyond SQLite's integers (was INTERNAL: OverflowError)
        (lambda: stub.GetVersion(pb.GetVersionRequest(version=2**64 - 1), timeout=10), "NOT_FOUND"),
        (lambda: client.predict(landmarks=hands("a", 1), version=2**63), "NOT_FOUND"),
        # finite but huge coordinates (were NaN scores)
        (lambda: client.predict(landmarks=hands("a", 1) * 1e30), "INVALID_ARGUMENT"),
        # bytes that are no PredictRequest (were INTERNAL "Exception deserializing request!")
        (
            lambda: client.channel.unary_unary("/hagil.v1.GestureService/Predict")(b"\xff\xff", timeout=10),
            "INVALID_ARGUMENT",
        ),  # fmt: skip
    ]
    for call, code in cases:
        with pytest.raises((grpc.RpcError, InvalidArgumentError, NotFoundError)) as info:
            call()
        got = info.value.code() if isinstance(info.value, grpc.RpcError) else info.value.code
        assert got.name == code
    # A 20,000-character class name quoted back: the message is clipped (was RESOURCE_EXHAUSTED,
    # the status metadata being too large for the client).
    with pytest.raises(InvalidArgumentError) as err:
        client.add_class({"y" * 20_000: hands("a")})
    assert "class names must be" in err.value.details and len(err.value.details) <= 1000
