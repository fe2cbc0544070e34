"""Several registries on one storage (what replicas do): no lost update, the watcher, the model lock.

Parametrised over the embedded SQLite file (shared by processes on one machine) and a real
PostgreSQL (shared by replicas anywhere). Each ``open_replica()`` is an independent registry object
with its own connections, as a second ``hagil serve`` process would have.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable

import psycopg
import pytest
from postgres_cluster import needs_postgres

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.registry import ModelRegistry, VersionConflictError, VersionMeta
from hagil_service.registry.postgres import SCHEMA_VERSION, PostgresCatalogue
from hagil_service.registry.watch import LockTimeoutError

Opener = Callable[[], ModelRegistry]


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def open_replica(request, tmp_path):
    opened: list[ModelRegistry] = []
    if request.param == "sqlite":
        target = str(tmp_path / "data")

        def opener() -> ModelRegistry:
            opened.append(ModelRegistry.open(target))
            return opened[-1]
    else:
        target = request.getfixturevalue("postgres_cluster").create_database()

        def opener() -> ModelRegistry:
            opened.append(ModelRegistry.connect(target, pool_size=4))
            return opened[-1]

    opener.target = target  # type: ignore[attr-defined]
    opener.kind = request.param  # type: ignore[attr-defined]
    yield opener
    for r in opened:
        r.close()


def meta(*classes: str) -> VersionMeta:
    return VersionMeta(class_names=list(classes), new_classes=list(classes), strategy="icarl")


def test_racing_replicas_never_lose_an_update(open_replica: Opener) -> None:
    """8 writers each read the current version and commit on top of it: every commit that succeeds
    moved the version by exactly one, the others got VersionConflictError, nothing was lost."""
    first = open_replica()
    first.commit("m", meta("a"), {"learner": b"w0"})
    replicas = [open_replica() for _ in range(4)]
    won: list[int] = []
    conflicts = 0
    lock = threading.Lock()
    barrier = threading.Barrier(8)

    def writer(i: int) -> None:
        nonlocal conflicts
        reg = replicas[i % len(replicas)]
        barrier.wait()
        for j in range(5):
            seen = reg.get("m").version
            try:
                v = reg.commit("m", meta(f"c{i}-{j}"), {"learner": f"w{i}-{j}".encode()}, expect_current=seen)
            except VersionConflictError:
                with lock:
                    conflicts += 1
                continue
            assert v.version == seen + 1
            with lock:
                won.append(v.version)

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    versions = [v.version for v in first.list_versions("m")]
    assert sorted(won) == versions[1:]  # every committed version came from exactly one winner
    assert versions == list(range(1, len(versions) + 1))  # contiguous, none duplicated
    assert len(won) + conflicts == 40 and len(won) >= 1


def test_unconditional_commits_from_replicas_are_numbered_contiguously(open_replica: Opener) -> None:
    replicas = [open_replica() for _ in range(3)]

    def burst(reg: ModelRegistry, i: int) -> None:
        for j in range(10):
            reg.commit("m", meta(f"{i}-{j}"), {"learner": f"{i}-{j}".encode()})

    threads = [threading.Thread(target=burst, args=(r, i)) for i, r in enumerate(replicas)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    versions = replicas[0].list_versions("m")
    assert [v.version for v in versions] == list(range(1, 31))
    assert len({v.content_hash for v in versions}) == 30
    assert replicas[1].get_model("m").current_version == 30


def test_watcher_reports_another_replicas_commit(open_replica: Opener) -> None:
    a, b = open_replica(), open_replica()
    a.commit("m", meta("a"), {"learner": b"w1"})
    seen: queue.Queue[tuple[str, int]] = queue.Queue()
    # The timed re-check only every 30 s: PostgreSQL reacts to LISTEN/NOTIFY, SQLite to its change
    # counter (PRAGMA data_version, polled), both well within a second
    watcher = b.catalogue.watch(lambda m, v: seen.put((m, v)), interval=30.0)
    try:
        t0 = time.monotonic()
        a.commit("m", meta("b"), {"learner": b"w2"})
        a.commit("other", meta("z"), {"learner": b"z"})
        got = {seen.get(timeout=10), seen.get(timeout=10)}
        assert got == {("m", 2), ("other", 1)}  # not ("m", 1): the watcher started after it
        assert time.monotonic() - t0 < 5.0
        a.rollback("m", 1)
        assert seen.get(timeout=5) == ("m", 3)
        with pytest.raises(queue.Empty):  # each change once, even if re-check and notify both see it
            seen.get(timeout=0.5)
    finally:
        watcher.close()


@needs_postgres
def test_watcher_recheck_catches_a_missed_notification(postgres_url: str) -> None:
    """The LISTEN connection is killed (a database failover, a network blip); a commit made while it
    is down is still reported, by the re-check after the reconnection."""
    url = postgres_url
    a, b = ModelRegistry.connect(url), ModelRegistry.connect(url)
    seen: queue.Queue[tuple[str, int]] = queue.Queue()
    watcher = b.catalogue.watch(lambda m, v: seen.put((m, v)), interval=0.3)
    try:
        with psycopg.connect(url, autocommit=True) as admin:
            pid = watcher._conn.info.backend_pid  # type: ignore[attr-defined]
            admin.execute("SELECT pg_terminate_backend(%s)", (pid,))
        a.commit("m", meta("a"), {"learner": b"w1"})
        assert seen.get(timeout=10) == ("m", 1)
        # The re-check that follows the lost connection may report it before the LISTEN is back.
        deadline = time.monotonic() + 10
        while watcher._conn is None and time.monotonic() < deadline:  # type: ignore[attr-defined]
            time.sleep(0.05)
        assert watcher._conn is not None and watcher._conn.info.backend_pid != pid  # type: ignore[attr-defined]
        a.commit("m", meta("b"), {"learner": b"w2"})  # and notifications flow again
        assert seen.get(timeout=10) == ("m", 2)
    finally:
        watcher.close()
        a.close()
        b.close()


def test_model_lock_admits_one_trainer_per_model(open_replica: Opener) -> None:
    a, b = open_replica(), open_replica()
    with a.catalogue.model_lock("m"):
        with pytest.raises(LockTimeoutError, match="'m'"), b.catalogue.model_lock("m", timeout=0.3):
            pass
        with b.catalogue.model_lock("other", timeout=5):  # other models are not blocked
            pass
    with b.catalogue.model_lock("m", timeout=5):  # free again once released
        pass


def test_model_lock_waiters_run_one_at_a_time(open_replica: Opener) -> None:
    replicas = [open_replica() for _ in range(3)]
    inside = 0
    most = 0
    guard = threading.Lock()

    def trainer(reg: ModelRegistry) -> None:
        nonlocal inside, most
        for _ in range(3):
            with reg.catalogue.model_lock("m", timeout=30):
                with guard:
                    inside += 1
                    most = max(most, inside)
                time.sleep(0.02)
                with guard:
                    inside -= 1

    threads = [threading.Thread(target=trainer, args=(r,)) for r in replicas]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert most == 1


_HOLDER = """
import sys, time
from hagil_service.registry import ModelRegistry
target = sys.argv[1]
reg = ModelRegistry.connect(target) if target.startswith("postgresql") else ModelRegistry.open(target)
with reg.catalogue.model_lock("m"):
    print("locked", flush=True)
    time.sleep(600)
"""


def test_a_killed_trainer_releases_its_model(open_replica: Opener) -> None:
    """SIGKILL, so no cleanup code runs: the kernel (flock) or PostgreSQL (session end) frees it."""
    target = open_replica.target  # type: ignore[attr-defined]
    holder = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, target], stdout=subprocess.PIPE, text=True, cwd=os.getcwd()
    )
    try:
        assert holder.stdout is not None and holder.stdout.readline().strip() == "locked"
        reg = open_replica()
        with pytest.raises(LockTimeoutError), reg.catalogue.model_lock("m", timeout=0.3):
            pass
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        with reg.catalogue.model_lock("m", timeout=10):
            pass
    finally:
        holder.kill()
        holder.wait(10)


@needs_postgres
def test_migrations_are_recorded_once_and_a_newer_schema_is_refused(postgres_url: str) -> None:
    url = postgres_url
    threads = [threading.Thread(target=lambda: PostgresCatalogue(url).close()) for _ in range(4)]
    for t in threads:  # replicas starting together
        t.start()
    for t in threads:
        t.join()
    with psycopg.connect(url, autocommit=True) as conn:
        rows = conn.execute("SELECT version FROM hagil_schema ORDER BY version").fetchall()
        assert [r[0] for r in rows] == list(range(1, SCHEMA_VERSION + 1))
        conn.execute("INSERT INTO hagil_schema (version, description) VALUES (%s, 'from the future')",
                     (SCHEMA_VERSION + 1,))  # fmt: skip
    with pytest.raises(FailedPreconditionError, match=f"schema {SCHEMA_VERSION + 1}"):
        PostgresCatalogue(url)


def test_unreachable_database_is_a_clear_error() -> None:
    from hagil_service.registry.faults import StorageUnavailableError

    with pytest.raises(StorageUnavailableError, match=r"opening the registry at postgresql://u:\*\*\*@"):
        ModelRegistry.connect("postgresql://u:secret@127.0.0.1:1/x", connect_timeout=1)


def test_watcher_reports_rewritten_older_versions(open_replica: Opener) -> None:
    """An erasure rewrites older versions in place and may delete some: another replica's watcher
    reports the model's rewrite count (its current version did not move), once per change."""
    a, b = open_replica(), open_replica()
    for c in ("a", "b", "c"):
        a.commit("m", meta(c), {"learner": c.encode()})
    seen: queue.Queue[tuple[str, str, int]] = queue.Queue()
    interval = 30.0 if open_replica.kind == "postgres" else 0.1  # type: ignore[attr-defined]
    watcher = b.catalogue.watch(
        lambda m, v: seen.put(("commit", m, v)), interval, on_rewrite=lambda m, n: seen.put(("rewrite", m, n))
    )
    try:
        old = a.get("m", 1)
        blob = a.blobs.put(b"a, rewritten")
        a.catalogue.replace_version(
            "m", 1, meta("a"), content_hash=blob, size_bytes=12, artifacts={"learner": blob}
        )
        assert seen.get(timeout=10) == ("rewrite", "m", 1)
        a.catalogue.delete_versions("m", [2])
        assert seen.get(timeout=10) == ("rewrite", "m", 2)
        with pytest.raises(queue.Empty):  # no commit reported, and each rewrite once
            seen.get(timeout=0.5)
        assert b.catalogue.rewrites() == {"m": 2} and b.get("m", 1).content_hash != old.content_hash
        assert b.get_model("m").current_version == 3
    finally:
        watcher.close()


def test_a_schema_1_sqlite_catalogue_is_upgraded_in_place(tmp_path) -> None:
    """Files written before the rewrite count (schema 1) gain the column and keep their versions."""
    import sqlite3

    reg = ModelRegistry.open(tmp_path / "data")
    reg.commit("m", meta("a"), {"learner": b"w1"})
    path = reg.catalogue.path  # type: ignore[attr-defined]
    reg.close()
    with sqlite3.connect(path) as db:  # as an older hagil-service left it
        db.execute("ALTER TABLE models DROP COLUMN rewrites")
        db.execute("DROP TABLE jobs")
        db.execute("PRAGMA user_version=1")
    ro = ModelRegistry.open(tmp_path / "data", read_only=True)  # `hagil registry list` before an upgrade
    try:
        assert ro.get("m").class_names == ["a"] and ro.catalogue.rewrites() == {}
    finally:
        ro.close()
    reg = ModelRegistry.open(tmp_path / "data")
    try:
        assert reg.get("m").class_names == ["a"] and reg.catalogue.rewrites() == {}
        reg.catalogue.delete_versions("m", [])
        reg.commit("m", meta("b"), {"learner": b"w2"})
        reg.catalogue.delete_versions("m", [1])
        assert reg.catalogue.rewrites() == {"m": 1}
    finally:
        reg.close()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 3
        assert db.execute("SELECT count(*) FROM jobs").fetchone()[0] == 0  # and the job table
