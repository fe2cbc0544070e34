"""The registry's job table (registry/jobs.py) on SQLite and on a real PostgreSQL: a job's row through
its life, the commit that marks it in its own transaction, and how a dead replica's jobs end failed.
"""

from __future__ import annotations

import time
from collections.abc import Iterator

import pytest
from postgres_cluster import needs_postgres
from test_registry_replicas import Opener, meta, open_replica  # noqa: F401 - the fixture

from hagil_service.registry import ModelRegistry, VersionConflictError
from hagil_service.registry.jobs import JobRecord


def swept(catalogue, seconds: float = 10.0) -> list[JobRecord]:
    """Sweep until something is found: a closed session leaves pg_stat_activity a moment later."""
    deadline = time.monotonic() + seconds
    while not (found := catalogue.sweep_jobs(3600)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return found


def test_a_job_row_follows_the_job_and_its_commit_marks_it_in_the_same_transaction(
    open_replica: Opener,  # noqa: F811
) -> None:
    reg = open_replica()
    cat = reg.catalogue
    first = cat.add_job("j1", "m", "add", "replica-a")
    second = cat.add_job("j2", "m", "update", "replica-b")
    assert (first.state, first.replica, first.operation, first.version) == ("queued", "replica-a", "add", 0)
    assert second.seq > first.seq and first.started_at is None
    assert cat.first_open_job("m").job_id == "j1"  # the oldest open job: its turn
    running = cat.start_job("j1", lock_session=4321)
    assert running is not None and running.state == "running" and running.started_at is not None
    assert cat.start_job("j1") is None  # only a queued job starts
    record = reg.commit("m", meta("a"), {"learner": b"w1"}, job_id="j1")
    row = cat.get_job("j1")
    assert (row.state, row.version, row.reason) == ("committed", record.version, "")
    assert row.finished_at is not None and row.finished_at >= row.started_at
    assert cat.end_job("j1", "failed", "too late") is False  # its end is written once
    assert cat.get_job("j1").state == "committed"
    assert cat.first_open_job("m").job_id == "j2"
    assert [j.job_id for j in cat.list_jobs("m")] == ["j2", "j1"]  # newest first
    assert cat.list_jobs("other") == [] and cat.get_job("nope") is None
    other = open_replica()  # another replica reads the same rows
    assert other.catalogue.get_job("j1") == cat.get_job("j1")


def test_the_commit_of_a_job_another_replica_failed_is_refused_and_commits_nothing(
    open_replica: Opener,  # noqa: F811
) -> None:
    reg = open_replica()
    reg.commit("m", meta("a"), {"learner": b"w1"})
    reg.catalogue.add_job("j1", "m", "add", "replica-a")
    reg.catalogue.start_job("j1")
    open_replica().catalogue.fail_orphans("m", keep="j2")  # replica b holds the lock: j1 lost it
    refused = r"job j1 is failed in the registry \(replica replica-a stopped"
    with pytest.raises(VersionConflictError, match=refused):
        reg.commit("m", meta("a", "b"), {"learner": b"w2"}, job_id="j1")
    assert [v.version for v in reg.list_versions("m")] == [1]
    with pytest.raises(VersionConflictError, match="not in the registry's job table"):
        reg.commit("m", meta("a", "b"), {"learner": b"w2"}, job_id="never-recorded")
    assert reg.get("m").version == 1


def test_the_holder_of_a_models_lock_fails_the_other_running_jobs_of_that_model_only(
    open_replica: Opener,  # noqa: F811
) -> None:
    a, b = open_replica(), open_replica()
    for job_id, model, replica in (("dead", "m", "r1"), ("mine", "m", "r2"), ("elsewhere", "n", "r1")):
        a.catalogue.add_job(job_id, model, "add", replica)
    a.catalogue.start_job("dead")
    a.catalogue.start_job("elsewhere")
    with b.catalogue.model_lock("m", timeout=5):
        [orphan] = b.catalogue.fail_orphans("m", keep="mine")
    assert orphan.job_id == "dead" and orphan.state == "failed"
    assert orphan.reason.startswith("replica r1 stopped while training")
    assert "nothing was committed" in orphan.reason
    assert b.catalogue.get_job("mine").state == "queued"  # queued jobs wait their turn: not orphans
    assert b.catalogue.get_job("elsewhere").state == "running"  # another model's lock
    assert b.catalogue.first_open_job("m").job_id == "mine"


def test_open_jobs_whose_replica_stopped_heartbeating_are_failed_by_the_sweep(
    open_replica: Opener,  # noqa: F811
) -> None:
    reg = open_replica()
    cat = reg.catalogue
    cat.add_job("silent", "m", "add", "r1")
    cat.add_job("alive", "m", "add", "r2")
    cat.add_job("done", "m", "add", "r1")
    cat.end_job("done", "cancelled", "the caller left")
    time.sleep(1.2)
    cat.heartbeat_jobs(["alive", "silent-typo"])
    [dead] = cat.sweep_jobs(1.0)
    assert dead.job_id == "silent" and dead.state == "failed"
    assert dead.reason.startswith("replica r1 stopped heartbeating the job for more than 1 s")
    assert cat.get_job("alive").state == "queued"
    assert (cat.get_job("done").state, cat.get_job("done").reason) == ("cancelled", "the caller left")
    with pytest.raises(ValueError, match="not a final job state"):
        cat.end_job("alive", "running")


Replicas = tuple[ModelRegistry, ModelRegistry]


@pytest.fixture
def replicas(postgres_url: str) -> Iterator[Replicas]:
    """Two replicas' registries on one PostgreSQL database (each its own sessions), closed after the
    test (a test may close one sooner: closing again does nothing)."""
    a, b = ModelRegistry.connect(postgres_url), ModelRegistry.connect(postgres_url)
    yield a, b
    a.close()
    b.close()


@needs_postgres
def test_a_running_job_whose_lock_session_ended_is_failed_at_once_by_the_sweep(replicas: Replicas) -> None:
    a, b = replicas
    a.catalogue.add_job("j1", "m", "add", "r1")
    a.catalogue.add_job("j2", "m", "add", "r1")
    with a.catalogue.model_lock("m", timeout=5) as session:
        assert isinstance(session, int)
        a.catalogue.start_job("j1", session)
        assert b.catalogue.sweep_jobs(3600) == []  # its session holds the lock: alive
    # the lock's session ended without the job's end being written (its process was killed)
    [dead] = swept(b.catalogue)
    assert dead.job_id == "j1" and dead.state == "failed"
    assert "stopped while training (its database session holding the model's lock is gone)" in dead.reason
    assert b.catalogue.get_job("j2").state == "queued"  # heartbeated recently enough


@needs_postgres
def test_a_queued_job_whose_replica_ended_its_presence_session_is_failed_at_once(replicas: Replicas) -> None:
    a, b = replicas
    session = a.catalogue.presence()
    assert isinstance(session, int) and a.catalogue.presence() == session  # one, kept open
    a.catalogue.add_job("waiting", "m", "add", "r1", session)
    b.catalogue.add_job("other", "m", "add", "r2", b.catalogue.presence())
    assert b.catalogue.sweep_jobs(3600) == []
    a.close()  # the process ends: its sessions with it
    [dead] = swept(b.catalogue)
    assert dead.job_id == "waiting" and dead.state == "failed"
    assert dead.reason.startswith("replica r1 stopped before the job started")
    assert "nothing was committed" in dead.reason
    assert b.catalogue.get_job("other").state == "queued"


@needs_postgres
def test_a_presence_session_lost_with_the_database_is_replaced_and_restamped(
    replicas: Replicas, postgres_url: str
) -> None:
    import psycopg

    a, b = replicas
    old = a.catalogue.presence()
    a.catalogue.add_job("waiting", "m", "add", "r1", old)
    with psycopg.connect(postgres_url, autocommit=True) as admin:  # as a database restart would
        admin.execute("SELECT pg_terminate_backend(%s)", (old,))
    new = a.catalogue.presence()
    assert isinstance(new, int) and new != old
    a.catalogue.heartbeat_jobs(["waiting"], new)  # the journal's next tick
    assert b.catalogue.sweep_jobs(3600) == []
    assert b.catalogue.get_job("waiting").state == "queued"


def test_an_embedded_registry_of_schema_1_gains_the_job_table(tmp_path) -> None:
    import sqlite3

    from hagil_service.registry import ModelRegistry

    reg = ModelRegistry.open(tmp_path / "data")
    reg.commit("m", meta("a"), {"learner": b"w1"})
    reg.close()
    db = sqlite3.connect(tmp_path / "data" / "registry.sqlite3")
    db.execute("DROP TABLE jobs")
    db.execute("ALTER TABLE models DROP COLUMN rewrites")
    db.execute("PRAGMA user_version=1")  # what the release before both upgrades wrote
    db.commit()
    db.close()
    ro = ModelRegistry.open(tmp_path / "data", read_only=True)  # read-only commands still read it
    assert ro.get("m").version == 1
    ro.close()
    rw = ModelRegistry.open(tmp_path / "data")
    try:
        rw.catalogue.add_job("j", "m", "add", "r")
        assert rw.catalogue.get_job("j").state == "queued" and rw.get("m").version == 1
    finally:
        rw.close()
    db = sqlite3.connect(tmp_path / "data" / "registry.sqlite3")
    from hagil_service.registry.sqlite import SCHEMA_VERSION

    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3
    db.close()
