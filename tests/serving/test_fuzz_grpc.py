"""Property-based fuzzing of every RPC's request message against one running server.

Random and adversarial fields: NaN / inf / huge / denormal coordinates, wrong landmark counts and
dims, empty, huge and unicode names, truncated, random and header-forged image bytes, unknown model
ids and versions, out-of-range numbers, and raw bytes that are no valid message at all. For every
request: no UNKNOWN, INTERNAL or DATA_LOSS status (nothing unhandled), the server stays up, and a
request that failed left the registry exactly as it was (read-only RPCs never change it). At the
end Predict still answers, with the same scores as before the fuzzing on a pinned version.

``HAGIL_FUZZ_SCALE=10`` runs ten times as many examples; ``HAGIL_FUZZ_RANDOM=1`` draws new ones
instead of the fixed (derandomised) sequence the test suite uses.
"""

from __future__ import annotations

import os
import time
import zlib
from collections import Counter
from typing import Any

import cv2
import grpc
import numpy as np
import pytest
from hardening_helpers import hands, running, settings
from hypothesis import HealthCheck, given
from hypothesis import settings as hsettings
from hypothesis import strategies as st

from hagil_client import NO_RETRY, HagilClient
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.server.security.auth import SERVICE

SCALE = float(os.environ.get("HAGIL_FUZZ_SCALE", "1"))
FORBIDDEN = {
    grpc.StatusCode.UNKNOWN,
    grpc.StatusCode.INTERNAL,
    grpc.StatusCode.DATA_LOSS,
    grpc.StatusCode.UNAVAILABLE,
    grpc.StatusCode.UNIMPLEMENTED,
}
MUTATING = {"AddClass", "Rollback"}
LIMITS = {
    "max_message_bytes": 4 * 1024 * 1024,
    "max_classes_per_model": 6,
    "max_models": 4,
    "max_images_per_request": 8,
    "max_landmarks_per_request": 400,
}


def fuzz_settings(n: int):
    return hsettings(
        max_examples=max(1, int(n * SCALE)),
        deadline=None,
        database=None,
        derandomize=os.environ.get("HAGIL_FUZZ_RANDOM") != "1",
        suppress_health_check=list(HealthCheck),
        print_blob=True,
    )


class Target:
    """The server, a channel to it, and the registry state every failed request must leave alone."""

    def __init__(self, srv: Any) -> None:
        self.srv = srv
        self.channel = grpc.insecure_channel(
            f"127.0.0.1:{srv.port}",
            options=[("grpc.max_send_message_length", -1), ("grpc.max_receive_message_length", -1)],
        )
        self.methods = pb.DESCRIPTOR.services_by_name["GestureService"].methods_by_name
        self.probe: np.ndarray = np.zeros(0)  # hands asked before and after the fuzzing
        self.pinned: Any = None  # what anchor v1 answered to them before
        self.sent: Counter[str] = Counter()  # requests per RPC, over the module's fuzz tests
        self.statuses: Counter[str] = Counter()  # answers per status code
        self.started = time.perf_counter()

    def snapshot(self) -> tuple:
        reg = self.srv.manager.registry
        return tuple((m.model_id, m.current_version, m.num_versions) for m in reg.list_models())

    def call(self, method: str, request: Any, raw: bool = False) -> grpc.StatusCode:
        """Send one request (or a list, for StreamPredict); check the status and the registry."""
        m = self.methods[method]
        out = m.output_type._concrete_class.FromString
        ser = (lambda b: b) if raw else (lambda r: r.SerializeToString())
        timeout = 120 if method == "AddClass" else 30
        before = self.snapshot()
        code, details = grpc.StatusCode.OK, ""
        try:
            if m.client_streaming:
                stream = self.channel.stream_stream(SERVICE + method, ser, out)
                list(stream(iter(request if isinstance(request, list) else [request]), timeout=timeout))
            elif m.server_streaming:
                list(self.channel.unary_stream(SERVICE + method, ser, out)(request, timeout=timeout))
            else:
                self.channel.unary_unary(SERVICE + method, ser, out)(request, timeout=timeout)
        except grpc.RpcError as exc:
            code, details = exc.code(), exc.details() or ""
        assert len(details) <= 1000, f"{method}: a {len(details)}-character status message"
        self.sent[method] += 1
        self.statuses[code.name] += 1
        assert code not in FORBIDDEN, f"{method} -> {code.name}: {details}\nrequest: {str(request)[:2000]}"
        after = self.snapshot()
        if code != grpc.StatusCode.OK or method not in MUTATING:
            assert after == before, f"{method} ({code.name}: {details}) changed the registry"
        return code


@pytest.fixture(scope="module")
def target(tmp_path_factory):
    config = settings(tmp_path_factory.mktemp("fuzz"), limits=LIMITS)
    with running(config) as srv:
        with HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60) as client:
            client.add_class({c: hands(c) for c in "abc"})
            client.add_class({c: hands(c) for c in "ab"}, model_id="anchor")
            client.add_class({"c": hands("c")}, model_id="anchor")
            probe = np.concatenate([hands(c, 4, seed=99) for c in "abc"])
            pinned = client.predict(landmarks=probe, model_id="anchor", version=1, top_k=2)
        target = Target(srv)
        target.probe, target.pinned = probe, pinned
        yield target
        target.channel.close()


# ----- strategies -------------------------------------------------------------------------------------
def weighted(*options: tuple[int, st.SearchStrategy[Any]]) -> st.SearchStrategy[Any]:
    """Choose among strategies by weight (``one_of`` would pick each branch equally often)."""
    total = sum(w for w, _ in options)

    def pick(i: int) -> st.SearchStrategy[Any]:
        for w, strategy in options:
            if i < w:
                return strategy
            i -= w
        raise AssertionError(i)

    return st.integers(0, total - 1).flatmap(pick)


MODEL_IDS = weighted(
    (12, st.sampled_from(["", "default", "anchor"])),
    (3, st.sampled_from(["ghost", "robot-1", "a" * 64, "a" * 65, "../etc", "bad id", "ä", "-x"])),
    (2, st.text(max_size=70)),
)
VERSIONS = weighted((8, st.sampled_from([0, 0, 1, 2, 3, 4, 99])), (1, st.integers(0, 2**64 - 1)))
UINT32 = weighted((8, st.sampled_from([0, 1, 2, 3, 1000])), (1, st.integers(0, 2**32 - 1)))
NAMES = weighted(
    (10, st.sampled_from(["a", "b", "c", "d", "e", "f", "new", "x" * 128])),
    (4, st.sampled_from([" a", "a ", "", "x" * 129, "😀", "a\nb", "\0", "\u202e"])),
    (4, st.text(max_size=40)),
    (1, st.just("y" * 20_000)),
)
COUNTS = weighted((8, st.just(1)), (3, st.integers(2, 4)), (1, st.just(0)))  # classes, samples
SPECIAL = np.array([np.nan, np.inf, -np.inf, 3.4e38, -3.4e38, 1e-45, 0.0, -0.0, 1e30], np.float32)


@st.composite
def landmark_arrays(draw: Any) -> pb.LandmarkArray:
    """Mostly hand-shaped arrays (fast to make in numpy), with adversarial values and shapes."""
    if draw(st.integers(0, 19)) == 19:
        values = draw(st.lists(st.floats(width=32, allow_nan=True, allow_infinity=True), max_size=130))
        return pb.LandmarkArray(dims=draw(st.sampled_from([0, 2, 3, 4, 2**32 - 1])), values=values)
    bad = st.sampled_from(["nan", "special", "huge", "noise", "wrong", "empty"])
    kind = draw(weighted((12, st.just("good")), (6, bad)))
    dims = draw(weighted((12, st.sampled_from([3, 2, 0])), (2, st.sampled_from([1, 4, 2**32 - 1]))))
    n = draw(st.integers(0, 12).map(lambda v: 0 if v == 12 else 1 + v % 6))  # seldom no hands
    seed = draw(st.integers(0, 2**16))
    rng = np.random.default_rng(seed)
    d = dims if dims in (2, 3) else 3
    arr = hands(draw(st.sampled_from("abcdef")), n, seed, 3)[:, :, :d] if n else np.zeros((0, 21, d))
    flat = arr.astype(np.float32).ravel()
    if kind == "nan" and flat.size:
        flat[rng.integers(0, flat.size)] = np.nan
    elif kind == "special" and flat.size:
        idx = rng.integers(0, flat.size, rng.integers(1, 5))
        flat[idx] = rng.choice(SPECIAL, idx.size)
    elif kind == "huge":
        flat = flat * np.float32(rng.choice([1e6, 1e20, 1e38, -1e38]))
    elif kind == "noise":
        flat = rng.normal(0, rng.choice([1e-30, 1.0, 1e10]), flat.size).astype(np.float32)
    elif kind == "wrong":
        flat = np.concatenate([flat, np.zeros(draw(st.integers(1, 62)), np.float32)])
    elif kind == "empty":
        flat = flat[:0]
    return pb.LandmarkArray(dims=dims, values=flat)


def _encoded(seed: int, side: int, ext: str) -> bytes:
    img = np.random.default_rng(seed).integers(0, 255, (side, side, 3), np.uint8)
    ok, buf = cv2.imencode(ext, img)
    assert ok
    return buf.tobytes()


_JPEG = _encoded(1, 32, ".jpg")
_PNG = _encoded(2, 24, ".png")


def _forged_png(width: int, height: int) -> bytes:
    """A PNG header claiming ``width`` x ``height`` pixels (a decompression bomb's header)."""
    ihdr = b"IHDR" + width.to_bytes(4, "big") + height.to_bytes(4, "big") + b"\x08\x02\x00\x00\x00"
    crc = zlib.crc32(ihdr).to_bytes(4, "big")
    return b"\x89PNG\r\n\x1a\n" + (13).to_bytes(4, "big") + ihdr + crc + _PNG[33:]


IMAGE_BYTES = st.one_of(
    st.binary(max_size=300),
    st.integers(0, len(_JPEG)).map(lambda i: _JPEG[:i]),
    st.integers(0, len(_PNG)).map(lambda i: _PNG[:i]),
    st.sampled_from([_JPEG, _PNG, b"", b"\xff\xd8\xff", b"\x89PNG\r\n\x1a\n", b"BM" + b"\0" * 60]),
    st.tuples(st.integers(0, 2**32 - 1), st.integers(0, 2**32 - 1)).map(lambda wh: _forged_png(*wh)),
    st.tuples(st.integers(0, len(_JPEG) - 1), st.binary(min_size=1, max_size=8)).map(
        lambda ib: _JPEG[: ib[0]] + ib[1] + _JPEG[ib[0] + len(ib[1]) :]  # bytes flipped mid-file
    ),
)
IMAGES = st.lists(st.builds(pb.ImageInput, data=IMAGE_BYTES, name=st.text(max_size=30)), max_size=3)
FEW_IMAGES = weighted((4, st.just([])), (1, IMAGES))  # images cost a detector pass: fewer of them


# ----- one test per RPC -------------------------------------------------------------------------------
@st.composite
def predict_requests(draw: Any) -> pb.PredictRequest:
    req = pb.PredictRequest(model_id=draw(MODEL_IDS), version=draw(VERSIONS), top_k=draw(UINT32))
    send = draw(weighted((14, st.just("landmarks")), (4, st.just("images")), (1, st.just("both"))))
    if send != "images":
        req.landmarks.CopyFrom(draw(landmark_arrays()))
    if send != "landmarks":
        req.images.extend(draw(IMAGES))
    return req


@fuzz_settings(1800)
@given(request=predict_requests())
def test_fuzz_predict(target, request):
    target.call("Predict", request)


def _fill_inputs(draw: Any, entry: Any) -> None:
    """A class's or a sample's inputs (AddClass, Evaluate): maybe images, most often landmarks."""
    entry.images.extend(draw(FEW_IMAGES))
    if draw(st.integers(0, 3)) != 3:
        entry.landmarks.CopyFrom(draw(landmark_arrays()))


@st.composite
def stream_messages(draw: Any) -> list[pb.StreamPredictRequest]:
    out = []
    for _ in range(draw(st.integers(0, 5))):
        if draw(st.integers(0, 3)) == 0:
            config = pb.StreamConfig(
                model_id=draw(MODEL_IDS),
                version=draw(VERSIONS),
                smoothing_window=draw(UINT32),
                top_k=draw(UINT32),
            )
            out.append(pb.StreamPredictRequest(config=config))
        elif draw(st.integers(0, 5)) == 5:
            out.append(pb.StreamPredictRequest())  # neither config nor frame
        else:
            frame = pb.VideoFrame(timestamp_ms=draw(st.integers(-(2**63), 2**63 - 1) | st.integers(0, 100)))
            if draw(st.integers(0, 4)) == 4:
                frame.image = draw(IMAGE_BYTES)
            if draw(st.integers(0, 4)) != 4:
                frame.landmarks.CopyFrom(draw(landmark_arrays()))
            out.append(pb.StreamPredictRequest(frame=frame))
    return out


@fuzz_settings(600)
@given(messages=stream_messages())
def test_fuzz_stream_predict(target, messages):
    target.call("StreamPredict", messages)


@st.composite
def add_class_requests(draw: Any) -> pb.AddClassRequest:
    req = pb.AddClassRequest(
        model_id=draw(weighted((3, MODEL_IDS), (1, st.sampled_from(["m1", "m2", "m3", "m4"])))),
        base_model_id=draw(weighted((6, st.just("")), (1, st.sampled_from(["anchor", "ghost", "bad id"])))),
        base_version=draw(VERSIONS),
        note=draw(weighted((6, st.text(max_size=50)), (1, st.just("n" * 5000)))),
    )
    holdout = draw(
        weighted((4, st.none()), (1, st.floats(0, 0.9)), (1, st.floats(width=32, allow_infinity=True)))
    )
    if holdout is not None:
        req.holdout_fraction = holdout
    for _ in range(draw(COUNTS)):
        c = req.classes.add(
            name=draw(weighted((2, st.sampled_from(["d", "e", "f", "g", "new"])), (3, NAMES)))
        )
        _fill_inputs(draw, c)
    return req


@fuzz_settings(800)
@given(request=add_class_requests())
def test_fuzz_add_class(target, request):
    target.call("AddClass", request)


@st.composite
def evaluate_requests(draw: Any) -> pb.EvaluateRequest:
    req = pb.EvaluateRequest(model_id=draw(MODEL_IDS), version=draw(VERSIONS))
    for _ in range(draw(COUNTS)):
        s = req.samples.add(label=draw(NAMES))
        _fill_inputs(draw, s)
    return req


@fuzz_settings(800)
@given(request=evaluate_requests())
def test_fuzz_evaluate(target, request):
    target.call("Evaluate", request)


@fuzz_settings(1100)
@given(
    method=st.sampled_from(["ListVersions", "GetVersion", "ListClasses", "Rollback"]),
    model_id=MODEL_IDS,
    version=VERSIONS,
    note=st.text(max_size=30) | st.just("n" * 5000),
)
def test_fuzz_catalogue(target, method, model_id, version, note):
    if method == "ListVersions":
        request: Any = pb.ListVersionsRequest(model_id=model_id)
    elif method == "GetVersion":
        request = pb.GetVersionRequest(model_id=model_id, version=version)
    elif method == "ListClasses":
        request = pb.ListClassesRequest(model_id=model_id, version=version)
    else:
        request = pb.RollbackRequest(model_id=model_id, version=version, note=note)
    target.call(method, request)


@st.composite
def raw_requests(draw: Any) -> tuple[str, bytes]:
    """Bytes that may or may not parse: random, or a real message with bytes flipped or cut."""
    method = draw(st.sampled_from(sorted(pb.DESCRIPTOR.services_by_name["GestureService"].methods_by_name)))
    if draw(st.booleans()):
        return method, draw(st.binary(max_size=200))
    real = pb.PredictRequest(
        model_id="default", landmarks=pb.LandmarkArray(dims=3, values=hands("a", 1).ravel())
    )
    data = bytearray(real.SerializeToString())
    for _ in range(draw(st.integers(1, 4))):
        data[draw(st.integers(0, len(data) - 1))] = draw(st.integers(0, 255))
    return method, bytes(data[: draw(st.integers(0, len(data)))])


@fuzz_settings(1200)
@given(case=raw_requests())
def test_fuzz_raw_bytes(target, case):
    method, data = case
    code = target.call(method, data, raw=True)
    assert code != grpc.StatusCode.INTERNAL


def test_after_fuzzing(target):
    """At least 5,000 requests across every RPC, and the server still answers Predict correctly."""
    sent, statuses = target.sent, target.statuses  # the module's target fixture owns the counters
    total = sum(sent.values())
    elapsed = time.perf_counter() - target.started
    print(f"\nfuzz: {total} requests in {elapsed:.0f} s; by RPC {dict(sent)}; by status {dict(statuses)}")
    assert set(sent) == set(pb.DESCRIPTOR.services_by_name["GestureService"].methods_by_name)
    assert total >= 5000 * min(SCALE, 1.0)
    with HagilClient(f"127.0.0.1:{target.srv.port}", retry=NO_RETRY, timeout=60) as client:
        assert client.health() == "SERVING"
        # A pinned version answers exactly as before the fuzzing (anchor v1 knows a and b only).
        again = client.predict(landmarks=target.probe, model_id="anchor", version=1, top_k=2)
        labels = [h.label for h in again.hands]
        assert labels == [h.label for h in target.pinned.hands] and labels[:8] == ["a"] * 4 + ["b"] * 4
        for h, p in zip(again.hands, target.pinned.hands, strict=True):
            assert [s for _, s in h.top_k] == pytest.approx([s for _, s in p.top_k], abs=1e-5)
        # The current versions answer too, from the version the registry says is current.
        for model in client.list_models():
            if model.current_version:
                answer = client.predict(landmarks=target.probe, model_id=model.model_id)
                assert answer.model_version == model.current_version and len(answer.hands) == 12
