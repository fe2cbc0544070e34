"""The attacks of `hagil bench abuse` (issue 11), each a bounded loop returning its outcome."""

from __future__ import annotations

import contextlib
import struct
import threading
import time
import zlib
from collections import Counter
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Protocol

import numpy as np

TEACH, ATTACK = "bench-abuse-teach-0123456789abcdef", "bench-abuse-attack-0123456789abcdef"
HONEST, SCOPED = "bench-abuse-honest-0123456789abcdef", "bench-abuse-robot-0123456789abcdef"
SECRET_MODELS = ("robot-2", "secret-customer-x")
TARGETS = {"peak_rss_mb": 1536, "honest_p99_ms": 50, "honest_errors": 0, "health_failures": 0,
           "cpu_after_deadline_s": 0.5, "phantom_models": 0, "ids_leaked": 0, "stuck_jobs": 0}  # fmt: skip


class Server(Protocol):
    """What the attacks read of the server: its CPU seconds so far."""

    def cpu(self) -> float: ...


def hands(cls: str, n: int, seed: int = 0) -> np.ndarray:
    shape = np.random.default_rng(zlib.crc32(cls.encode())).uniform(0.1, 0.9, (21, 3))
    return (shape[None] + np.random.default_rng(seed).normal(0, 0.01, (n, 21, 3))).astype(np.float32)


def bomb_png(side: int) -> bytes:
    """A 1-bit grey PNG declaring side x side pixels: a few KB that decode to side^2 x 3 bytes."""
    raw = zlib.compress(b"\0" * ((1 + (side + 7) // 8) * side), 9)

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", side, side, 1, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", raw) + chunk(b"IEND", b"")


def code_of(fn: Callable[[], Any]) -> str:
    import grpc

    try:
        fn()
        return "OK"
    except grpc.RpcError as exc:
        return exc.code().name


def _loop(seconds: float, calls: int, fn: Callable[[int], Any], threads: int = 1) -> dict[str, Any]:
    """Call ``fn(i)`` until ``calls`` calls or ``seconds`` passed, on ``threads`` threads."""
    end = time.monotonic() + seconds
    codes: Counter[str] = Counter()
    lock = threading.Lock()
    counter = iter(range(calls))

    def worker() -> None:
        while time.monotonic() < end:
            with lock:
                i = next(counter, None)
            if i is None:
                return
            code = code_of(lambda i=i: fn(i))  # type: ignore[misc]
            with lock:
                codes[code] += 1

    with ThreadPoolExecutor(threads) as pool:
        for _ in range(threads):
            pool.submit(worker)
    return {"calls": sum(codes.values()), "codes": dict(codes)}


# ----- attacks --------------------------------------------------------------------------------------
class Attacks:
    def __init__(self, target: str, watch: Server, seconds: float) -> None:
        import grpc

        from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
        from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

        self.grpc, self.pb, self.target, self.watch, self.seconds = grpc, pb, target, watch, seconds
        self.channel = grpc.insecure_channel(
            target, options=[("grpc.max_send_message_length", -1), ("grpc.max_receive_message_length", -1)]
        )
        self.stub = pb_grpc.GestureServiceStub(self.channel)

    def md(self, token: str) -> tuple[tuple[str, str], ...]:
        return (("authorization", f"Bearer {token}"),)

    def predict(self, token: str, timeout: float = 10, **fields: Any) -> Any:
        rows = fields.pop("rows", None)
        req = self.pb.PredictRequest(**fields)
        if rows is not None:
            req.landmarks.dims = 3
            req.landmarks.values.extend(rows.ravel().tolist())
        return self.stub.Predict(req, timeout=timeout, metadata=self.md(token))

    def add_class(self, token: str, model_id: str, name: str, **fields: Any) -> Any:
        req = self.pb.AddClassRequest(model_id=model_id, **fields)
        c = req.classes.add(name=name)
        c.landmarks.dims = 3
        c.landmarks.values.extend(hands(name, 8).ravel().tolist())
        return list(self.stub.AddClass(req, timeout=60, metadata=self.md(token)))

    def stream(self, token: str, messages: list[Any], hold: float = 0.0, timeout: float = 20) -> str:
        def requests() -> Any:
            yield from messages
            if hold:
                time.sleep(hold)

        return code_of(
            lambda: list(self.stub.StreamPredict(requests(), timeout=timeout, metadata=self.md(token)))
        )

    # each returns its outcome entry --------------------------------------------------------------
    def deadline(self) -> dict[str, Any]:
        """Many 2000 x 2000 bombs in one request with a 3 s deadline: CPU the server spends after it."""
        images = [self.pb.ImageInput(data=bomb_png(2000)) for _ in range(60)]
        rate = _cpu_rate(self.watch, 2.0)  # the honest load's CPU per second, for comparison
        extra: list[float] = []
        codes: Counter[str] = Counter()
        for _ in range(2):
            codes[code_of(lambda: self.stub.Predict(self.pb.PredictRequest(model_id="default", images=images),
                                                  timeout=3, metadata=self.md(ATTACK)))] += 1  # fmt: skip
            c0 = self.watch.cpu()
            time.sleep(3.0)
            extra.append(max(0.0, self.watch.cpu() - c0 - rate * 3.0))
        return {
            "calls": 2,
            "codes": dict(codes),
            "cpu_after_deadline_s": max(extra),
            "expected": "bounded CPU",
        }

    def amplification(self) -> dict[str, Any]:
        req = self.pb.PredictRequest(model_id="wide", top_k=100)  # built once: the client's own CPU
        req.landmarks.dims = 3  # (and GIL) must not slow the honest client in this process
        req.landmarks.values.extend(hands("x", 10_000).ravel().tolist())
        md = self.md(ATTACK)
        out = _loop(self.seconds, 12, lambda i: self.stub.Predict(req, timeout=10, metadata=md), 3)
        return {**out, "expected": "RESOURCE_EXHAUSTED"}

    def decode_bombs(self) -> dict[str, Any]:
        images = [self.pb.ImageInput(data=bomb_png(7070)) for _ in range(4)]  # 4 x 150 MB decoded
        req = self.pb.PredictRequest(model_id="default", images=images)
        fn = lambda i: self.stub.Predict(req, timeout=5, metadata=self.md(ATTACK))  # noqa: E731
        out = _loop(self.seconds, 16, fn, 16)
        return {**out, "request_bytes": req.ByteSize(), "expected": "bounded RSS"}

    def idle_streams(self) -> dict[str, Any]:
        out = _loop(self.seconds + 5, 64, lambda i: self._silent(), 64)
        return {**out, "expected": "RESOURCE_EXHAUSTED past the cap, DEADLINE_EXCEEDED for silence"}

    def _silent(self) -> None:
        def nothing() -> Any:
            time.sleep(15)
            yield from ()

        list(self.stub.StreamPredict(nothing(), timeout=20, metadata=self.md(ATTACK)))

    def cancelled_streams(self, errors_logged: Callable[[], int]) -> dict[str, Any]:
        before = errors_logged()
        first = [self.pb.StreamPredictRequest(config=self.pb.StreamConfig(model_id="default"))]
        frame = self.pb.StreamPredictRequest()
        frame.frame.landmarks.dims = 3
        frame.frame.landmarks.values.extend(hands("a", 1).ravel().tolist())
        for _ in range(30):
            call = self.stub.StreamPredict(iter([*first, frame, *([frame] * 0)]), metadata=self.md(ATTACK))
            with contextlib.suppress(Exception):
                next(call)
            call.cancel()
        time.sleep(1.0)
        return {"calls": 30, "errors_logged": errors_logged() - before, "expected": "0 errors logged"}

    def phantom(self, list_ids: Callable[[], set[str]]) -> dict[str, Any]:
        before = list_ids()
        bad = [
            lambda i: self.add_class(ATTACK, f"p{i}", "a"),  # predict-only: PERMISSION_DENIED
            lambda i: self.add_class(TEACH, f"p{i}", "\u202eg"),
            lambda i: self.add_class(TEACH, f"p{i}", "a", note="x" * 5000),
            lambda i: self.add_class(TEACH, f"p{i}", "a", base_model_id="ghost"),
        ]
        out = _loop(self.seconds, 400, lambda i: bad[i % len(bad)](i), 4)
        return {
            **out,
            "phantom_models": len(list_ids() - before),
            "expected": "0 new models (teach token for 3/4)",
        }

    def id_leak(self) -> dict[str, Any]:
        grpc, pb, md = self.grpc, self.pb, self.md(SCOPED)
        calls = [
            lambda: self.stub.ListVersions(
                pb.ListVersionsRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.stub.GetVersion(
                pb.GetVersionRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.stub.ListClasses(
                pb.ListClassesRequest(model_id="robot-1-nope"), timeout=5, metadata=md
            ),
            lambda: self.predict(SCOPED, model_id="robot-1-nope", rows=hands("a", 1)),
        ]
        leaked: set[str] = set()
        codes: Counter[str] = Counter()
        for call in calls:
            try:
                call()
                codes["OK"] += 1
            except grpc.RpcError as exc:
                codes[exc.code().name] += 1
                leaked |= {m for m in (*SECRET_MODELS, "default", "wide") if m in (exc.details() or "")}
        listed = {
            m.model_id for m in self.stub.ListModels(pb.ListModelsRequest(), timeout=5, metadata=md).models
        }
        leaked |= listed - {"robot-1"}
        return {
            "calls": len(calls) + 1,
            "codes": dict(codes),
            "ids_leaked": len(leaked),
            "expected": "NOT_FOUND",
        }

    def small_ones(self) -> dict[str, Any]:
        pb = self.pb
        raw = self.channel.unary_unary("/hagil.v1.GestureService/Predict")
        big = pb.StreamConfig(model_id="default", smoothing_window=2**32 - 1)
        return {
            "newline_model_id": code_of(
                lambda: self.predict(ATTACK, model_id="default\n", rows=hands("a", 1))
            ),
            "newline_model_id_add_class": code_of(lambda: self.add_class(TEACH, "robot-1-x\n", "z")),
            "smoothing_window_2e32": self.stream(ATTACK, [pb.StreamPredictRequest(config=big)]),
            "zero_width_class_name": code_of(lambda: self.add_class(TEACH, "default", "a\u200b")),
            "casefold_class_name": code_of(lambda: self.add_class(TEACH, "default", "A")),
            "garbage_without_token": code_of(lambda: raw(b"\xff\xff\xff garbage", timeout=5)),
            "expected": "INVALID_ARGUMENT x3, ALREADY_EXISTS, ALREADY_EXISTS, UNAUTHENTICATED",
        }


def _cpu_rate(watch: Server, seconds: float) -> float:
    c0 = watch.cpu()
    time.sleep(seconds)
    return (watch.cpu() - c0) / seconds
