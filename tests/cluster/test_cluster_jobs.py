"""The job table with real `hagil serve` replicas on one real PostgreSQL: a replica SIGKILLed while it
trains leaves its job failed with the reason and no version, and the jobs of one model sent to
different replicas run in the order they were sent.
"""

from __future__ import annotations

import threading
import time

import pytest
from hardening_helpers import hands
from postgres_cluster import needs_postgres
from service_helpers import write_config

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_service.registry import ModelRegistry
from hagil_tools.bench.replicas import Launcher

pytestmark = needs_postgres
SLOW_TRAINING = {"strategy_params": {"epochs_first": 6, "epochs_incremental": 400}}


def config(tmp_path, url: str, name: str, training=None):
    return write_config(
        tmp_path / f"{name}.yaml",
        {
            "server": {"grace_seconds": 10, "drain_seconds": 0.2},
            "registry": {
                "url": url,
                "recheck_seconds": 1.0,
                "replica_name": name,
                "job_heartbeat_seconds": 0.5,
                "job_stale_seconds": 30,
            },
            "training": {"isolation": "thread"},
            "model_defaults": training or {"strategy_params": {"epochs_first": 6, "epochs_incremental": 3}},
        },
    )


@pytest.fixture
def launcher():
    with Launcher() as launcher:
        yield launcher


def wait_for(predicate, timeout: float = 60.0, what: str = ""):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def test_a_replica_killed_while_training_leaves_its_job_failed_with_the_reason_and_no_version(
    launcher, tmp_path, postgres_url
):
    a = launcher.replica("a", config(tmp_path, postgres_url, "a", SLOW_TRAINING)).start()
    victim = launcher.replica("victim", config(tmp_path, postgres_url, "victim", SLOW_TRAINING)).start()
    with HagilClient(a.target, timeout=120) as ca:
        ca.add_class({"fist": hands("fist"), "palm": hands("palm")})
    training = threading.Event()
    seen: dict[str, object] = {}

    def teach() -> None:
        def progress(p) -> None:
            seen["job_id"] = p.job_id
            if p.stage == "training" and p.epoch >= 1:
                training.set()

        with HagilClient(victim.target, timeout=120, retry=NO_RETRY) as client:
            try:
                client.add_class({"ok": hands("ok")}, on_progress=progress)
                seen["outcome"] = "committed"
            except HagilRpcError as exc:
                seen["outcome"] = exc.code.name

    th = threading.Thread(target=teach)
    th.start()
    assert training.wait(120), "the job never started training"
    victim.kill()  # SIGKILL: no drain, no last word to the database
    th.join(30)
    assert seen["outcome"] == "UNAVAILABLE"
    job_id = str(seen["job_id"])
    with HagilClient(a.target, timeout=30) as ca:
        # replica a notices (its journal's sweep: the victim's database session is gone) and says why
        job = wait_for(lambda: (j := ca.get_job(job_id)).state == "failed" and j, 30, "the job to fail")
        assert job.replica == "victim" and job.operation == "add" and job.version == 0
        assert job.reason.startswith("replica victim stopped while training")
        assert "nothing was committed" in job.reason
        assert job.started_at is not None and job.finished_at is not None
        assert [j.job_id for j in ca.list_jobs()][:1] == [job_id]
        with pytest.raises(HagilRpcError, match="has no job"):
            ca.get_job(job_id, model_id="elsewhere")
        # no half version: the model is still at version 1, and trains on at once on replica a
        assert [v.version for v in ca.list_versions()] == [1]
        later: list[str] = []
        assert ca.add_class({"ok": hands("ok")}, on_progress=lambda p: later.append(p.job_id)).version == 2
        after = ca.get_job(later[0])
        assert (after.state, after.version, after.replica) == ("committed", 2, "a")
    reg = ModelRegistry.connect(postgres_url)
    try:
        assert [v.version for v in reg.list_versions("default")] == [1, 2]
        for v in reg.list_versions("default"):
            for name in v.artifacts:
                reg.read_artifact(v, name)  # every artifact there and matching its hash
    finally:
        reg.close()


def test_jobs_sent_to_different_replicas_while_one_trains_run_in_the_order_they_were_sent(
    launcher, tmp_path, postgres_url
):
    """Job 0 is slowed in its commit on replica a; jobs 1..6 are sent meanwhile to a, b, c, b, a, c,
    each once the one before is queued. They commit in that order. (The model's lock alone would let
    job 2, waiting at the lock on b, overtake job 1, waiting behind job 0 in a's own queue.)"""
    a = launcher.replica(
        "a", config(tmp_path, postgres_url, "a"), env={"HAGIL_FAULTS": "commit.after_blobs=sleep:0.5"}
    ).start()
    b = launcher.replica("b", config(tmp_path, postgres_url, "b")).start()
    c = launcher.replica("c", config(tmp_path, postgres_url, "c")).start()
    with HagilClient(b.target, timeout=60) as cb:
        cb.add_class({"fist": hands("fist"), "palm": hands("palm")})
    order = [a, a, b, c, b, a, c]
    queued = [threading.Event() for _ in order]
    versions: dict[int, int] = {}
    job_ids: dict[int, str] = {}
    errors: list[str] = []

    def teach(i: int) -> None:
        def progress(p) -> None:
            job_ids[i] = p.job_id
            queued[i].set()

        with HagilClient(order[i].target, timeout=300) as client:
            try:
                versions[i] = client.add_class({f"g{i}": hands(f"g{i}", 8, i)}, on_progress=progress).version
            except HagilRpcError as exc:  # pragma: no cover - what the test rules out
                errors.append(f"job {i}: {exc}")
                queued[i].set()

    threads = []
    for i in range(len(order)):
        threads.append(threading.Thread(target=teach, args=(i,)))
        threads[-1].start()
        assert queued[i].wait(60)
    for t in threads:
        t.join(300)
    assert errors == []
    assert [versions[i] for i in range(len(order))] == list(range(2, 2 + len(order)))
    reg = ModelRegistry.connect(postgres_url)
    try:
        rows = [reg.catalogue.get_job(job_ids[i]) for i in range(len(order))]
        assert [r.replica for r in rows] == ["a", "a", "b", "c", "b", "a", "c"]
        assert [r.seq for r in rows] == sorted(r.seq for r in rows)  # seq: the order they were sent in
        assert all(r.state == "committed" for r in rows)
        started = [r.started_at for r in rows]
        finished = [r.finished_at for r in rows]
        assert started == sorted(started)
        for i in range(1, len(rows)):  # one at a time: each started after the one before committed
            assert started[i] >= finished[i - 1]
        versions_meta = reg.list_versions("default")
        for v in versions_meta[1:]:
            assert v.parent_version == v.version - 1
    finally:
        reg.close()
