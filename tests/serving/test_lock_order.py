"""The service's locks are taken in one order (hagil_service/serving/locks.py), so no mix of calls
can deadlock; and health stops saying SERVING when model calls cannot make progress.

The mixed load is the one that froze every model RPC in round 3 of hardening: AddClass to new models
with a missing base model, RenameClass of a missing class, and AddClass near ``max_models``. It
runs for a bounded while under a watchdog that dumps every thread's stack and fails when no call
has ended for a while (a stall), instead of hanging the suite.
"""

from __future__ import annotations

import faulthandler
import itertools
import sys
import threading
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hardening_helpers import hands, running, settings
from polling import eventually

from hagil_client import NO_RETRY, HagilClient
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc
from hagil_service.serving.locks import LockOrderError, RankedLock

PRECOMPUTED = {"backend": {"name": "precomputed"}}
LOAD_SECONDS = 4.0
STALL_SECONDS = 8.0  # no call ended for this long: a deadlock (each call takes milliseconds)


def _classes(req: pb.AddClassRequest, name: str) -> None:
    c = req.classes.add(name=name)
    rows = hands(name, 8)
    c.landmarks.values.extend(rows.reshape(-1).tolist())
    c.landmarks.dims = 3


def _add_with_missing_base(stub: pb_grpc.GestureServiceStub, n: int) -> None:
    req = pb.AddClassRequest(model_id=f"new-{n}", base_model_id="no-such-base")
    _classes(req, "x")
    list(stub.AddClass(req, timeout=15))


def _rename_missing(stub: pb_grpc.GestureServiceStub, n: int) -> None:
    stub.RenameClass(pb.RenameClassRequest(class_name=f"missing-{n}", new_name=f"z{n}"), timeout=15)


def _add_near_max_models(stub: pb_grpc.GestureServiceStub, n: int) -> None:
    req = pb.AddClassRequest(model_id=f"over-{n}")
    _classes(req, "y")
    list(stub.AddClass(req, timeout=15))


def test_the_mixed_lock_order_load_never_stalls(tmp_path):
    from hagil_service.server.server import HagilServer

    config = settings(
        tmp_path, model_defaults=PRECOMPUTED, limits={"max_models": 1, "max_concurrent_rpcs": 64}
    )
    srv = HagilServer(config)
    srv.start()
    with HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=30) as client:
        client.add_class({"a": hands("a"), "b": hands("b")})  # the default model: the only place
    channel = grpc.insecure_channel(f"127.0.0.1:{srv.port}")
    stub = pb_grpc.GestureServiceStub(channel)
    counter = itertools.count()
    busy_since: dict[int, float] = {}  # thread -> when its call in progress started
    unexpected: list[str] = []
    stop = threading.Event()

    def hammer(call) -> None:
        me = threading.get_ident()
        while not stop.is_set():
            busy_since[me] = time.monotonic()
            try:
                call(stub, next(counter))
            except grpc.RpcError as exc:
                if exc.code() in (grpc.StatusCode.DEADLINE_EXCEEDED, grpc.StatusCode.INTERNAL):
                    unexpected.append(f"{call.__name__}: {exc.code().name}")
            busy_since.pop(me, None)

    def stalled() -> bool:
        now = time.monotonic()
        return any(now - t > STALL_SECONDS for t in list(busy_since.values()))

    calls = [_add_with_missing_base] * 2 + [_rename_missing] * 2 + [_add_near_max_models] * 2
    threads = [threading.Thread(target=hammer, args=(c,), daemon=True) for c in calls]
    for t in threads:
        t.start()
    end = time.monotonic() + LOAD_SECONDS
    while time.monotonic() < end and not stalled():
        time.sleep(0.1)
    stop.set()
    while any(t.is_alive() for t in threads) and not stalled():
        time.sleep(0.1)
    if stalled() or unexpected:
        faulthandler.dump_traceback(file=sys.stderr, all_threads=True)
        # no server.stop: a deadlocked server cannot drain; its threads are left to the process end
        pytest.fail(f"model calls stalled under the mixed load (stacks dumped above): {unexpected[:3]}")
    try:
        one = pb.LandmarkArray(values=hands("a", 1).reshape(-1).tolist(), dims=3)
        assert stub.Predict(pb.PredictRequest(landmarks=one), timeout=10).hands[0].label == "a"
        assert sorted(m.model_id for m in srv.manager.list_models()) == ["default"]  # no phantom left
    finally:
        channel.close()
        srv.stop(1)


def test_taking_locks_against_the_order_is_refused():
    low, high = RankedLock(1, "model"), RankedLock(3, "cache")
    with low, high:
        pass
    with high, pytest.raises(LockOrderError, match="model.*after.*cache"):
        low.acquire()
    reentrant = RankedLock(1, "model", reentrant=True)
    with reentrant, reentrant:  # a re-entrant lock may be taken again by its holder
        pass


def _health(port: int) -> int:
    with grpc.insecure_channel(f"127.0.0.1:{port}") as channel:
        stub = health_pb2_grpc.HealthStub(channel)
        return stub.Check(health_pb2.HealthCheckRequest(service=""), timeout=5).status


def test_health_says_not_serving_while_model_calls_cannot_make_progress(tmp_path):
    config = settings(tmp_path, model_defaults=PRECOMPUTED, server={"progress_stall_seconds": 0.5})
    with running(config) as srv:
        serving = health_pb2.HealthCheckResponse.SERVING
        assert _health(srv.port) == serving
        stuck = srv.manager.cache._lock  # every model call takes the slot table's lock
        stuck.acquire()
        try:
            assert eventually(lambda: _health(srv.port) != serving, 20), (
                "health still SERVING with a stuck lock"
            )
        finally:
            stuck.release()
        assert eventually(lambda: _health(srv.port) == serving, 20), "health did not recover"
