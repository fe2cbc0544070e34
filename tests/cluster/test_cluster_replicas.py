"""Real `hagil serve` replicas on one real PostgreSQL: hot reload across replicas, one trainer per
model, and a replica killed mid-commit.
"""

from __future__ import annotations

import threading
import time

import pytest
from hardening_helpers import hands
from postgres_cluster import needs_postgres
from test_cluster_drain import replica_config

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_service.registry import ModelRegistry
from hagil_tools.bench.replicas import Launcher

pytestmark = needs_postgres


@pytest.fixture
def launcher():
    with Launcher() as launcher:
        yield launcher


def start(launcher, tmp_path, url, names, env=None):
    return [launcher.replica(n, replica_config(tmp_path, url, n), env=env).start() for n in names]


def test_a_commit_on_one_replica_is_served_by_all_never_half_loaded(launcher, tmp_path, postgres_url):
    (a,) = start(launcher, tmp_path, postgres_url, ["a"])
    with HagilClient(a.target, timeout=60) as ca:
        ca.add_class({"fist": hands("fist"), "palm": hands("palm")})
    b, c = start(launcher, tmp_path, postgres_url, ["b", "c"])
    probe = hands("ok", n=1, seed=5)
    answers: dict[str, list[tuple[int, str]]] = {"b": [], "c": []}
    stop = threading.Event()

    def poll(name: str, target: str) -> None:
        with HagilClient(target, timeout=10) as client:
            while not stop.is_set():
                p = client.predict(landmarks=probe)
                answers[name].append((p.model_version, p.hands[0].label))

    pollers = [threading.Thread(target=poll, args=(n, r.target)) for n, r in (("b", b), ("c", c))]
    for t in pollers:
        t.start()
    try:
        with HagilClient(a.target, timeout=60) as ca:
            v2 = ca.add_class({"ok": hands("ok")}).version
            committed_at = time.monotonic()
            deadline = committed_at + 10
            while not all(ans and ans[-1][0] == v2 for ans in answers.values()):
                assert time.monotonic() < deadline, f"not propagated: {[a[-1:] for a in answers.values()]}"
                time.sleep(0.01)
            with HagilClient(b.target, timeout=60) as cb:  # a rollback on B reaches A and C
                v3 = cb.rollback(1).version
            for target in (a.target, c.target):
                with HagilClient(target, timeout=10) as other:
                    deadline = time.monotonic() + 10
                    while other.predict(landmarks=probe).model_version != v3:
                        assert time.monotonic() < deadline
                        time.sleep(0.01)
    finally:
        stop.set()
        for t in pollers:
            t.join(30)
    for name, seen in answers.items():
        versions = [v for v, _ in seen]
        assert versions == sorted(versions), name  # never back to an older version
        # version 1 knows only fist and palm; version 2 knows "ok" and (nearly) always says so
        assert all(label in ("fist", "palm") for v, label in seen if v == 1), name
        assert {label for v, label in seen if v == v2} == {"ok"}, name
        assert {label for v, label in seen if v == v3} <= {"fist", "palm"}, name


def test_jobs_of_one_model_run_one_at_a_time_across_replicas(launcher, tmp_path, postgres_url):
    replicas = start(launcher, tmp_path, postgres_url, ["a", "b", "c"])
    reported: dict[str, int] = {}
    errors: list[str] = []

    def teach(i: int) -> None:
        with HagilClient(replicas[i % 3].target, timeout=300) as client:
            try:
                reported[f"g{i}"] = client.add_class({f"g{i}": hands(f"g{i}", 8, i)}).version
            except HagilRpcError as exc:  # pragma: no cover - what the test rules out
                errors.append(str(exc))

    threads = [threading.Thread(target=teach, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []
    assert sorted(reported.values()) == list(range(1, 7))  # none lost, none duplicated
    reg = ModelRegistry.connect(postgres_url)
    try:
        versions = reg.list_versions("default")
        assert [v.version for v in versions] == list(range(1, 7))
        for v in versions[1:]:  # each trained on top of the one before, whichever replica ran it
            assert v.parent_version == v.version - 1
        assert sorted(reg.get("default").class_names) == sorted(reported)
    finally:
        reg.close()


def test_a_replica_killed_mid_commit_leaves_no_half_version_and_frees_the_model(
    launcher, tmp_path, postgres_url
):
    (a,) = start(launcher, tmp_path, postgres_url, ["a"])
    (victim,) = start(
        launcher, tmp_path, postgres_url, ["victim"], env={"HAGIL_FAULTS": "catalogue.commit=sleep:5"}
    )
    with HagilClient(a.target, timeout=60) as ca:
        ca.add_class({"fist": hands("fist"), "palm": hands("palm")})
    outcome: list[str] = []

    def teach() -> None:
        with HagilClient(victim.target, timeout=60, retry=NO_RETRY) as client:
            try:
                client.add_class({"ok": hands("ok")})
                outcome.append("committed")
            except HagilRpcError as exc:
                outcome.append(exc.code.name)

    th = threading.Thread(target=teach)
    th.start()
    deadline = time.monotonic() + 60
    while "hagil-fault: catalogue.commit" not in victim.log.read_text():  # inside the transaction
        assert time.monotonic() < deadline
        time.sleep(0.02)
    victim.kill()
    th.join(30)
    assert outcome == ["UNAVAILABLE"]  # the client hears that its job failed
    reg = ModelRegistry.connect(postgres_url)
    try:
        assert [v.version for v in reg.list_versions("default")] == [1]  # no half version
        with reg.catalogue.model_lock("default", timeout=5):  # the dead replica's lock is gone
            pass
    finally:
        reg.close()
    with HagilClient(a.target, timeout=60) as ca:  # the model trains on at once, on another replica
        assert ca.add_class({"ok": hands("ok")}).version == 2
