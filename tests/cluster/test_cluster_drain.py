"""Three real `hagil serve` replicas on one PostgreSQL registry: drain on SIGTERM, rolling restart.

The client is the project's library given the three addresses (round_robin, skipping replicas whose
grpc.health.v1 status is not SERVING). One replica is stopped with SIGTERM and started again on
the same port while Predict runs in a loop: no Predict may fail.
"""

from __future__ import annotations

import os
import signal
import threading
import time

import grpc
import pytest
from grpc_health.v1 import health_pb2, health_pb2_grpc
from hardening_helpers import FAST_TRAINING, hands
from postgres_cluster import needs_postgres
from service_helpers import write_config

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_tools.bench.replicas import Launcher

pytestmark = needs_postgres


def replica_config(tmp_path, url: str, name: str):
    return write_config(
        tmp_path / f"{name}.yaml",
        {
            "server": {"grace_seconds": 10, "drain_seconds": 1.0},
            "registry": {"url": url, "recheck_seconds": 1.0},
            "storage": {"data_dir": str(tmp_path / f"{name}-data")},
            "training": {"isolation": "thread"},
            "model_defaults": FAST_TRAINING,
        },
    )


@pytest.fixture
def cluster(tmp_path, postgres_url):
    with Launcher() as launcher:
        replicas = [
            launcher.replica(name, replica_config(tmp_path, postgres_url, name)) for name in ("a", "b", "c")
        ]
        replicas[0].start()
        with HagilClient(replicas[0].target, timeout=60) as first:
            first.add_class({"fist": hands("fist"), "palm": hands("palm")})
        for r in replicas[1:]:
            r.start()
        yield replicas


def watch_health(target: str, seen: list[str], stop: threading.Event) -> None:
    """Record each distinct health status (or 'DOWN') of one replica, as a load balancer would."""
    channel = grpc.insecure_channel(target)
    stub = health_pb2_grpc.HealthStub(channel)
    while not stop.is_set():
        try:
            resp = stub.Check(health_pb2.HealthCheckRequest(service="hagil.v1.GestureService"), timeout=1)
            status = health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)
        except grpc.RpcError:
            status = "DOWN"
        if not seen or seen[-1] != status:
            seen.append(status)
        time.sleep(0.02)
    channel.close()


def test_rolling_restart_of_one_replica_fails_no_predict(cluster):
    a, b, c = cluster
    ok, failed = 0, []
    stop = threading.Event()
    client = HagilClient([a.target, b.target, c.target], timeout=10)
    probe = hands("fist", n=1, seed=7)

    def predict_forever() -> None:
        nonlocal ok
        while not stop.is_set():
            try:
                answer = client.predict(landmarks=probe)
                assert answer.hands[0].label == "fist"
                ok += 1
            except (HagilRpcError, AssertionError) as exc:  # pragma: no cover - the failure we test for
                failed.append(repr(exc))

    statuses: list[str] = []
    watcher_stop = threading.Event()
    watcher = threading.Thread(target=watch_health, args=(b.target, statuses, watcher_stop))
    workers = [threading.Thread(target=predict_forever) for _ in range(3)]

    def answered_more_than(count: int) -> None:  # a bounded poll, not a sleep: Predicts go on
        deadline = time.monotonic() + 60
        while ok <= count + 20 and not failed:
            assert time.monotonic() < deadline, f"Predict stalled at {ok} answers"
            time.sleep(0.02)

    try:
        for t in [*workers, watcher]:
            t.start()
        answered_more_than(0)
        before = ok
        assert b.terminate() == 0  # drains: NOT_SERVING, then in-flight calls finish, then exit
        assert "NOT_SERVING" in statuses and statuses.index("NOT_SERVING") < statuses.index("DOWN")
        during = ok
        b.start()  # same port, new process
        with HagilClient(b.target) as restarted:
            restarted.wait_until_serving(60)
        answered_more_than(ok)
        deadline = time.monotonic() + 30
        while statuses[-1:] != ["SERVING"] and time.monotonic() < deadline:  # the watcher saw it back
            time.sleep(0.02)
    finally:
        stop.set()
        watcher_stop.set()
        for t in [*workers, watcher]:
            t.join(30)
        client.close()
    assert failed == []
    assert before > 0 and during > before and ok > during  # Predict ran all along, on the others too
    assert statuses[-1] == "SERVING"  # the restarted replica serves again


def test_a_draining_replica_refuses_new_jobs_but_keeps_serving(cluster):
    """During drain_seconds: Predict still answers, AddClass gets UNAVAILABLE (so a client library
    retries it elsewhere before the job was accepted), and the process then exits 0."""
    a, _, _ = cluster
    with HagilClient(a.target, timeout=10) as direct:
        os.kill(a.pid, signal.SIGTERM)
        deadline = time.monotonic() + 5
        while direct.health() != "NOT_SERVING":
            assert time.monotonic() < deadline
            time.sleep(0.02)
        assert direct.predict(landmarks=hands("palm", n=1, seed=3)).hands[0].label == "palm"
        with (
            HagilClient(a.target, timeout=10, retry=NO_RETRY) as once,
            pytest.raises(HagilRpcError, match="draining"),
        ):
            once.add_class({"ok": hands("ok")})
    assert int(a.launcher.ask(f"wait {a.pid}")) == 0
    a.pid = 0
