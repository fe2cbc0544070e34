"""No job row stays open by accident (issue 22, item 7): a transient EMFILE in a job's turn or in
the write of its end, a shutdown that leaves queued and running jobs, and a restart after a kill.
Failures are injected through the registry's fault points (hagil_service/registry/faults.py)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time

import grpc
import pytest
from hardening_helpers import GatedExecutor, hands, running, settings
from polling import eventually

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_service.config.registry import open_registry
from hagil_service.registry.faults import set_faults
from hagil_service.server.manager import ModelManager

PRECOMPUTED = {"backend": {"name": "precomputed"}}
FAST_HEARTBEAT = {"job_heartbeat_seconds": 0.2, "job_stale_seconds": 60}


@pytest.fixture(autouse=True)
def _no_faults_left():
    yield
    set_faults(None)


def _rows(srv, model_id: str = "default"):
    return srv.manager.registry.catalogue.list_jobs(model_id, 50)


def test_a_transient_emfile_in_a_jobs_turn_fails_that_job_and_the_queue_goes_on(tmp_path):
    config = settings(tmp_path, model_defaults=PRECOMPUTED, registry={"lock_timeout": 20})
    with running(config) as srv, HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60) as c:
        set_faults({"jobs.turn": "emfile*1"})  # the next job's turn fails once, before it started
        with pytest.raises(HagilRpcError, match="UNAVAILABLE.*out of file descriptors.*send it again"):
            c.add_class({"a": hands("a"), "b": hands("b")})
        [failed] = _rows(srv)
        assert failed.state == "failed" and "Too many open files" in failed.reason
        t0 = time.monotonic()
        assert c.add_class({"a": hands("a"), "b": hands("b")}).version == 1  # not stuck behind it
        assert time.monotonic() - t0 < 15
        assert [r.state for r in _rows(srv)] == ["committed", "failed"]


def test_an_end_the_registry_could_not_take_is_written_at_the_next_heartbeat(tmp_path):
    config = settings(tmp_path, model_defaults=PRECOMPUTED, registry=FAST_HEARTBEAT)
    with running(config) as srv, HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60) as c:
        c.add_class({"a": hands("a"), "b": hands("b")})
        set_faults({"jobs.end": "emfile*1"})
        with pytest.raises(grpc.RpcError, match="no class"):
            c.stub.RenameClass(_rename("missing", "z"), timeout=30)
        newest = _rows(srv)[0]
        assert newest.operation == "rename"
        assert eventually(lambda: _rows(srv)[0].state == "failed", 5), _rows(srv)[0]
        assert srv.manager.runner.journal._unrecorded == {}


def _rename(name: str, new: str):
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

    return pb.RenameClassRequest(model_id="default", class_name=name, new_name=new)


def test_a_shutdown_writes_the_end_of_every_job_it_leaves(tmp_path):
    config = settings(tmp_path, model_defaults=PRECOMPUTED)
    held = GatedExecutor(strict=False)  # keeps a job running while the test stops the server
    manager = ModelManager(config, executor=held)
    calls = []
    with running(config, manager=manager) as srv:
        client = HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY, timeout=60)

        def teach(name: str) -> None:
            try:
                client.add_class({name: hands(name), name + "2": hands(name + "2")})
            except HagilRpcError as exc:
                calls.append(exc)

        threads = [threading.Thread(target=teach, args=(n,), daemon=True) for n in ("a", "b", "c")]
        threads[0].start()
        assert held.entered.wait(30)
        for t in threads[1:]:
            t.start()
        assert eventually(lambda: len(_rows(srv)) == 3, 15)
        # stop (grace 1 s) while one job trains past the grace and two wait behind it
    held.gate.set()
    for t in threads:
        t.join(30)
    client.close()
    registry = open_registry(config)
    states = sorted(r.state for r in registry.catalogue.list_jobs("default", 50))
    registry.close()
    assert "queued" not in states and "running" not in states, states


def test_a_restart_fails_at_once_the_open_jobs_of_the_replica_it_replaces(tmp_path):
    config = settings(tmp_path, model_defaults=PRECOMPUTED, registry={"replica_name": "edge-1"})
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait(30)
    gone = f"{socket.gethostname()}/{dead.pid}"  # a process of this host that no longer runs
    alive = f"{socket.gethostname()}/{os.getpid()}"
    registry = open_registry(config)
    cat = registry.catalogue
    cat.add_job("killed-run", "default", "add", "edge-1")
    cat.start_job("killed-run")
    cat.add_job("killed-queue", "default", "add", "edge-1")
    cat.add_job("other-dead", "m2", "add", gone)
    cat.start_job("other-dead")
    cat.add_job("other-alive", "m3", "add", alive)
    registry.close()
    with running(config) as srv:  # well before the 30 s stale limit
        cat = srv.manager.registry.catalogue
        assert cat.get_job("killed-run").state == "failed"
        assert "stopped while training" in cat.get_job("killed-run").reason
        assert cat.get_job("killed-queue").state == "failed"
        assert "before the job started" in cat.get_job("killed-queue").reason
        assert cat.get_job("other-dead").state == "failed"
        assert cat.get_job("other-alive").state == "queued"  # a live process's job is left alone
