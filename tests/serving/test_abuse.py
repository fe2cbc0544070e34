"""A hostile caller (issue 11): each defect found by attacking the service, pinned by a test."""

from __future__ import annotations

import errno
import logging
import os
import sqlite3
import struct
import threading
import time
import unicodedata
import zlib

import grpc
import numpy as np
import pytest
from call_probes import CallsFinished
from hardening_helpers import hands, running, settings

from hagil_client import (
    NO_RETRY,
    AlreadyExistsError,
    HagilClient,
    HagilRpcError,
    InvalidArgumentError,
    NotFoundError,
    ResourceExhaustedError,
)
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
from hagil_service.api.types import ImageData
from hagil_service.cli.main import main
from hagil_service.common.errors import AlreadyExistsError as CoreAlreadyExists
from hagil_service.common.errors import InvalidInputError
from hagil_service.common.errors import ResourceExhaustedError as CoreResourceExhausted
from hagil_service.common.naming import validate_class_name, validate_class_names
from hagil_service.config import LimitsSettings
from hagil_service.registry import ModelRegistry, VersionMeta, validate_model_id
from hagil_service.registry.storage import LocalBlobStore
from hagil_service.server.interceptors import default_interceptors
from hagil_service.serving.errors import CancelledError, DeadlineExceededError
from hagil_service.serving.input.decode_pool import ImageDecoder, MiB, decoded_bytes
from hagil_service.serving.limits.deadline import CallDeadline

PRECOMPUTED = {"backend": {"name": "precomputed"}}


def client_of(srv, **kwargs) -> HagilClient:
    return HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30, **kwargs)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    config = settings(tmp_path_factory.mktemp("abuse"), model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a"), "b": hands("b")})
        yield srv, client


# ----- 6. model ids: fullmatch, not match-with-$ ----------------------------------------------------
@pytest.mark.parametrize("bad", ["default\n", "robot-1-x\n", "a\nb", "", "-a", "a" * 65])
def test_model_id_is_matched_in_full(bad):
    with pytest.raises(InvalidInputError, match="bad model id"):
        validate_model_id(bad)


def test_model_id_with_final_newline_refused_over_grpc(served):
    srv, client = served
    before = [m.model_id for m in srv.manager.registry.list_models()]
    with pytest.raises(InvalidArgumentError, match="bad model id"):
        client.add_class({"c": hands("c")}, model_id="default\n")
    assert [m.model_id for m in srv.manager.registry.list_models()] == before


# ----- 10. class names that look the same -----------------------------------------------------------
def test_class_name_normalised_to_nfc():
    nfd = unicodedata.normalize("NFD", "caf\u00e9")
    assert nfd != "caf\u00e9"
    assert validate_class_name(nfd) == "caf\u00e9"
    with pytest.raises(CoreAlreadyExists):
        validate_class_name(nfd, ["caf\u00e9"])


@pytest.mark.parametrize(
    "name", ["f\u200b", "\u202eg", "a\u2066b", "x\u00ady", "a\ufe0f", "\u3164", "a\u00a0b", "a\nb"]
)
def test_invisible_and_bidi_characters_refused(name):
    with pytest.raises(InvalidInputError, match="characters|space other"):
        validate_class_name(name)


def test_casefold_duplicates_refused_unless_allowed():
    with pytest.raises(CoreAlreadyExists, match="looks the same as the existing class 'stop'"):
        validate_class_name("Stop", ["stop"])
    assert validate_class_name("Stop", ["stop"], allow_casefold_duplicates=True) == "Stop"
    with pytest.raises(InvalidInputError, match="appears twice"):
        validate_class_names(["ok", "OK"])


def test_lookalike_class_names_refused_over_grpc(served):
    srv, client = served
    nfc = "\u00e9t\u00e9"
    client.add_class({nfc: hands("e1")}, model_id="names")
    with pytest.raises(AlreadyExistsError):
        client.add_class({unicodedata.normalize("NFD", nfc): hands("e2")}, model_id="names")
    with pytest.raises(AlreadyExistsError, match="looks the same"):
        client.add_class({nfc.upper(): hands("e3")}, model_id="names")
    with pytest.raises(InvalidArgumentError, match="invisible or bidi"):
        client.add_class({"\u202eg": hands("g")}, model_id="names")
    assert [c.name for c in client.list_classes("names")[1]] == [nfc]


# ----- 8. full disk -----------------------------------------------------------------------------------
def test_failed_blob_write_removes_its_part_file(tmp_path, monkeypatch):
    store = LocalBlobStore(tmp_path / "blobs")

    def full(fd: int) -> None:
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError):
        store.put(b"x" * 4096)
    assert list(store.tmp.iterdir()) == []


def _meta() -> VersionMeta:
    return VersionMeta(kind="train", class_names=["a"], strategy="icarl", features="f", feature_dims=2)


def test_read_only_commands_do_not_write(tmp_path, capsys):
    data = tmp_path / "data"
    reg = ModelRegistry.open(data)
    reg.commit("m", _meta(), {"learner": b"state"})
    reg.close()
    # Another process holds the write lock (as a full disk refuses every write): reads still work.
    blocker = sqlite3.connect(data / "registry.sqlite3", isolation_level=None)
    blocker.execute("BEGIN IMMEDIATE")
    try:
        t0 = time.monotonic()
        assert main(["registry", "--data-dir", str(data), "list"]) == 0
        assert main(["registry", "--data-dir", str(data), "gc", "--dry-run"]) == 0
        assert time.monotonic() - t0 < 10  # no wait for the write lock (its timeout is 30 s)
    finally:
        blocker.execute("ROLLBACK")
        blocker.close()
    out = capsys.readouterr().out
    assert "m: current 1, 1 version(s)" in out and "would remove 0 version(s)" in out
    missing = tmp_path / "nothing"
    assert main(["registry", "--data-dir", str(missing), "list"]) == 2
    assert not missing.exists()


# ----- 11. a refused --host 0.0.0.0 leaves nothing behind ------------------------------------------------
def test_refused_exposure_creates_no_registry(tmp_path, capsys):
    data = tmp_path / "data"
    assert main(["serve", "--host", "0.0.0.0", "--port", "0", "--data-dir", str(data)]) == 2
    assert "refusing to listen on '0.0.0.0'" in capsys.readouterr().err
    assert not data.exists()


# ----- 9. smoothing_window -----------------------------------------------------------------------------
def test_smoothing_window_is_capped(served):
    srv, client = served
    cap = srv.settings.limits.max_smoothing_window
    frames = [hands("a", 1)[0]]
    assert len(list(client.stream_predict(frames, smoothing_window=cap))) == 1
    message = f"smoothing_window 4294967295 is out of range: use 0-{cap}"
    with pytest.raises(InvalidArgumentError, match=message):
        list(client.stream_predict(frames, smoothing_window=2**32 - 1))


# ----- 7. a cancelled stream is not a server error ------------------------------------------------------
def test_cancelled_stream_logs_no_error(tmp_path, caplog):
    finished = CallsFinished()  # the server's own interceptors come after it
    config = settings(tmp_path, model_defaults=PRECOMPUTED)
    interceptors = [finished, *default_interceptors(config)]
    with running(config, interceptors=interceptors) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a"), "b": hands("b")})
        _cancel_streams(srv, client, finished, caplog)


def _cancel_streams(srv, client, finished, caplog) -> None:
    caplog.set_level(logging.DEBUG, logger="hagil.rpc")
    gate = threading.Event()

    def frames():
        yield hands("a", 1)[0]
        gate.wait(10)

    for _ in range(3):
        gate.clear()
        it = client.stream_predict(frames())
        next(it)
        it.close()  # cancels the call while the server waits for the next frame
        gate.set()
    end = time.monotonic() + 10
    while time.monotonic() < end and srv.servicer.admission.open_streams:  # each cancel noticed
        time.sleep(0.05)
    assert srv.servicer.admission.open_streams == 0
    finished.wait_for("StreamPredict", 3)  # each call ended, its error handling and logging done
    errors = [r for r in caplog.records if r.name == "hagil.rpc" and r.levelno >= logging.WARNING]
    assert errors == []
    assert client.predict(landmarks=hands("a", 1)).hands[0].label == "a"


# ----- servers with tokens ------------------------------------------------------------------------------
READ = "abuse-read-0123456789abcdef"
TEACH = "abuse-teach-0123456789abcdef"
ROBOT = "abuse-robot-0123456789abcdef"


@pytest.fixture(scope="module")
def authed(tmp_path_factory):
    tokens = [
        {"name": "reader", "token": READ, "roles": ["predict"]},
        {"name": "teacher", "token": TEACH, "roles": ["teach"]},
        {"name": "robot", "token": ROBOT, "roles": ["predict"], "models": ["robot-1", "robot-1-*"]},
    ]
    limits = {
        "max_streams": 4,
        "max_streams_per_token": 2,
        "stream_first_message_seconds": 1.0,
        "stream_idle_seconds": 1.5,
    }
    config = settings(
        tmp_path_factory.mktemp("authed"),
        security={"tokens": tokens},
        limits=limits,
        model_defaults=PRECOMPUTED,
    )
    with running(config) as srv:
        with client_for(srv, TEACH) as teacher:
            for model_id in ("default", "robot-1", "robot-2", "secret-customer-x"):
                teacher.add_class({"a": hands("a"), "b": hands("b")}, model_id=model_id)
        yield srv


def client_for(srv, token: str | None = None) -> HagilClient:
    metadata = (("authorization", f"Bearer {token}"),) if token else ()
    return HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30, metadata=metadata)


# ----- 11. garbage bytes before auth --------------------------------------------------------------------
def test_garbage_from_an_unauthenticated_caller_is_unauthenticated(authed):
    with grpc.insecure_channel(f"127.0.0.1:{authed.port}") as channel:
        raw = channel.unary_unary("/hagil.v1.GestureService/Predict")  # bytes in, bytes out
        with pytest.raises(grpc.RpcError) as info:
            raw(b"\xff\xff\xff\xff garbage", timeout=10)
        assert info.value.code() == grpc.StatusCode.UNAUTHENTICATED
        with pytest.raises(grpc.RpcError) as info:
            raw(b"\xff\xff\xff\xff garbage", timeout=10, metadata=(("authorization", f"Bearer {READ}"),))
        assert info.value.code() == grpc.StatusCode.INVALID_ARGUMENT  # a known caller: parsed, refused


# ----- 5. NOT_FOUND names only what the caller may see ---------------------------------------------------
def test_not_found_lists_no_model_ids(authed):
    with client_for(authed, ROBOT) as robot:
        calls = [
            lambda: robot.list_versions("robot-1-nope"),
            lambda: robot.get_version("robot-1-nope"),
            lambda: robot.predict(landmarks=hands("a", 1), model_id="robot-1-nope"),
            lambda: robot.list_classes("robot-1-nope"),
        ]
        for call in calls:
            with pytest.raises(NotFoundError) as info:
                call()
            message = str(info.value)
            assert "robot-1-nope" in message
            for hidden in ("secret-customer-x", "robot-2", "default"):
                assert hidden not in message
        assert [m.model_id for m in robot.list_models()] == ["robot-1"]


# ----- 3. idle streams ----------------------------------------------------------------------------------
class Silent:
    """A request iterator that sends nothing until released."""

    def __init__(self) -> None:
        self.release = threading.Event()

    def __iter__(self):
        return self

    def __next__(self):
        self.release.wait(30)
        raise StopIteration


def open_stream(srv, token: str, requests) -> grpc.Future:
    channel = grpc.insecure_channel(f"127.0.0.1:{srv.port}")
    stub = pb_grpc.GestureServiceStub(channel)
    call = stub.StreamPredict(requests, timeout=20, metadata=(("authorization", f"Bearer {token}"),))
    result: dict[str, object] = {"channel": channel}

    def drain() -> None:
        try:
            result["responses"] = list(call)
        except grpc.RpcError as exc:
            result["code"], result["details"] = exc.code(), exc.details()
        finally:
            channel.close()  # explicitly: a channel left to the garbage collector once hung a run

    thread = threading.Thread(target=drain, daemon=True)
    thread.start()
    result["thread"] = thread
    return result  # type: ignore[return-value]


def test_stream_caps_and_first_message_timeout(authed):
    silent = [Silent() for _ in range(5)]
    t0 = time.monotonic()
    tokens = [READ, READ, READ, TEACH, TEACH]
    streams = [open_stream(authed, tok, s) for tok, s in zip(tokens, silent, strict=True)]
    streams[2]["thread"].join(10)  # the third stream of one token: refused at once
    assert streams[2]["code"] == grpc.StatusCode.RESOURCE_EXHAUSTED
    assert "already has 2 StreamPredict streams open" in streams[2]["details"]
    extra = open_stream(authed, ROBOT, Silent())
    extra["thread"].join(10)
    assert extra["code"] == grpc.StatusCode.RESOURCE_EXHAUSTED  # 4 open: the server's cap
    assert "4 StreamPredict streams are open on this server" in extra["details"]
    with client_for(authed, READ) as reader:  # health and Predict answer while the cap is full
        assert reader.health() == "SERVING"
        assert reader.predict(landmarks=hands("a", 1)).hands[0].label == "a"
    for i in (0, 1, 3, 4):
        streams[i]["thread"].join(10)
        assert streams[i]["code"] == grpc.StatusCode.DEADLINE_EXCEEDED
        assert "no first message within 1 s" in streams[i]["details"]
    assert time.monotonic() - t0 < 8
    for s in silent:
        s.release.set()
    # The places are free again: a well-behaved stream runs.
    with client_for(authed, READ) as reader:
        assert len(list(reader.stream_predict([hands("a", 1)[0]] * 2))) == 2


def test_idle_stream_after_first_frame_is_ended(authed):
    gate = threading.Event()

    def requests():
        yield pb.StreamPredictRequest(config=pb.StreamConfig(model_id="default"))
        yield pb.StreamPredictRequest(frame=pb.VideoFrame(landmarks=_landmark_proto(hands("a", 1)[0])))
        gate.wait(20)

    s = open_stream(authed, READ, requests())
    s["thread"].join(10)
    gate.set()
    assert s["code"] == grpc.StatusCode.DEADLINE_EXCEEDED
    assert "no next message within 1.5 s" in s["details"]


def _landmark_proto(arr: np.ndarray) -> pb.LandmarkArray:
    return pb.LandmarkArray(dims=arr.shape[-1], values=arr.astype(np.float32).ravel().tolist())


# ----- 2. decode cost versus bytes sent -------------------------------------------------------------------
def bomb_png(width: int, height: int, bit_depth: int = 1, colour: int = 0) -> bytes:
    """A tiny PNG that declares ``width`` x ``height`` (all-zero rows compress to almost nothing)."""
    channels = {0: 1, 2: 3}[colour]
    row = 1 + (width * channels * bit_depth + 7) // 8
    raw = zlib.compress(b"\0" * (row * height), 9)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def test_decoded_bytes_come_from_the_header():
    small = bomb_png(7070, 7070)
    assert len(small) < 16_000
    assert decoded_bytes(small) == 7070 * 7070 * 3  # a 1-bit grey file still decodes to RGB
    assert decoded_bytes(bomb_png(100, 100, 16, 2)) == 100 * 100 * 9  # 16-bit pass, then 8-bit


def limits_for(**values) -> LimitsSettings:
    return LimitsSettings(**values)


def test_request_budget_refuses_before_decoding():
    decoder = ImageDecoder(limits_for(max_decoded_bytes_per_request=8 * MiB))
    seen: list[int] = []
    images = [ImageData(bomb_png(1000, 1000)) for _ in range(3)]  # 3 x 2.9 MiB
    with pytest.raises(CoreResourceExhausted, match="would decode to 9 MiB .* limit is 8 MiB per request"):
        decoder.map(images, lambda i, rgb: seen.append(i))
    assert seen == []
    assert decoder.map(images[:2], lambda i, rgb: rgb.shape) == [(1000, 1000, 3)] * 2
    decoder.close()


def test_server_budget_bounds_decode_memory_in_flight():
    lim = limits_for(max_decoded_bytes_in_flight=7 * MiB, decode_workers=4, decode_parallel_per_request=4)
    decoder = ImageDecoder(lim)
    with pytest.raises(CoreResourceExhausted, match="decodes at most 7 MiB at once"):
        decoder.map([ImageData(bomb_png(1600, 1600))], lambda i, rgb: None)  # 7.3 MiB alone
    images = [ImageData(bomb_png(1000, 1000)) for _ in range(8)]
    results: list[object] = []
    threads = [
        threading.Thread(target=lambda: results.append(decoder.map(images, lambda i, rgb: time.sleep(0.02))))
        for _ in range(3)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert len(results) == 3
    assert 0 < decoder.budget.peak <= 7 * MiB  # never more than two decoded images at once
    assert decoder.budget.used == 0
    decoder.close()


def test_deadline_and_cancellation_checked_between_images():
    decoder = ImageDecoder(limits_for(decode_parallel_per_request=1))
    images = [ImageData(bomb_png(64, 64)) for _ in range(20)]
    done: list[int] = []

    def slow(i: int, rgb: np.ndarray) -> None:
        time.sleep(0.1)
        done.append(i)

    with pytest.raises(DeadlineExceededError, match="deadline passed before"):
        decoder.map(images, slow, CallDeadline.after(0.25))
    assert len(done) <= 4  # stopped at the next image, not after all 20
    done.clear()
    with pytest.raises(CancelledError, match="cancelled before"):
        decoder.map(images, slow, CallDeadline(cancelled=lambda: len(done) >= 2))
    assert len(done) <= 3
    decoder.close()


# ----- 1. response amplification ---------------------------------------------------------------------------
def test_response_bounded_before_it_is_built(tmp_path):
    names = [f"{i:03d}" + "x" * 125 for i in range(10)]  # 128-character class names
    config = settings(tmp_path, limits={"max_message_bytes": 256 * 1024}, model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({n: hands(n, 6) for n in names})
        many = np.concatenate([hands(names[0], 400, seed=1)])
        with pytest.raises(
            ResourceExhaustedError, match=r"the response would be about .* send at most \d+ hands"
        ):
            client.predict(landmarks=many, top_k=10)
        assert len(client.predict(landmarks=many[:100], top_k=10).hands) == 100  # what the message says fits
        assert len(client.predict(landmarks=many, top_k=1).hands) == 400  # or a smaller top_k


# ----- 4. phantom models ------------------------------------------------------------------------------------
def test_refused_add_class_leaves_no_model(tmp_path):
    config = settings(tmp_path, limits={"max_models": 2, "max_note_chars": 5}, model_defaults=PRECOMPUTED)
    with running(config) as srv, client_of(srv) as client:
        client.add_class({"a": hands("a")}, model_id="m1")
        before = sorted(m.model_id for m in client.list_models())
        refusals = [
            lambda i: client.add_class({"a": hands("a")}, model_id=f"n{i}", note="x" * 6),
            lambda i: client.add_class({"\u202eg": hands("a")}, model_id=f"n{i}"),
            lambda i: client.add_class({"a": hands("a")}, model_id=f"n{i}", base_model_id="ghost"),
            lambda i: client.add_class({"a": hands("a")}, model_id=f"n{i}", base_model_id="m1"),
        ]
        client.add_class({"a": hands("a")}, model_id="m2")  # the server is full now
        refusals.append(lambda i: client.add_class({"a": hands("a")}, model_id=f"n{i}"))
        for i, refuse in enumerate(refusals * 5):
            with pytest.raises(HagilRpcError):
                refuse(i)
        assert sorted(m.model_id for m in client.list_models()) == sorted([*before, "m2"])
        assert sorted(srv.manager.cache.slots()) == ["m1", "m2"]
