"""Registries written by the hand-written SQL catalogues (before SQLAlchemy and Alembic) open in place.

"v-today" (tests/registry/registry_v_today.py) is the schema those releases created, copied verbatim from
their code, filled with rows the way their statements wrote them. The new code must recognise the
schema number, stamp the matching Alembic revision, read every row back unchanged and write on; and a
registry it creates from nothing must have exactly that schema (same tables, columns, types,
defaults, keys, indexes and checks), so both kinds stay one.
"""

from __future__ import annotations

import sqlite3
import threading
from pathlib import Path

import psycopg
import pytest
from postgres_cluster import needs_postgres
from registry_v_today import (
    BLOBS,
    JOBS,
    META,
    MODELS,
    V_TODAY_POSTGRES,
    VERSIONS,
    _hashes,
    _size,
    schema_of,
    write_v_today_postgres,
    write_v_today_sqlite,
)

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.registry import ModelRegistry, VersionMeta
from hagil_service.registry.migrations import HEAD, REVISIONS
from hagil_service.registry.schema import SCHEMA_VERSION
from hagil_service.registry.storage import content_hash


def check_reads_everything_back(reg: ModelRegistry) -> None:
    assert [
        (m.model_id, m.current_version, m.num_versions, m.created_at, m.updated_at) for m in reg.list_models()
    ] == [
        (mid, cur, sum(v[0] == mid for v in VERSIONS), created, updated)
        for mid, cur, _, created, updated, _ in MODELS
    ]
    for model, number, created, meta, arts in VERSIONS:
        record = reg.get(model, number)
        assert record.model_dump(include=set(VersionMeta.model_fields)) == meta.model_dump()
        assert (record.created_at, record.size_bytes, record.artifacts) == (
            created,
            _size(arts),
            _hashes(arts),
        )
        assert record.content_hash == content_hash(BLOBS[arts["learner"]])
        assert {n: reg.read_artifact(record, n) for n in record.artifacts} == {
            n: BLOBS[k] for n, k in arts.items()
        }
    assert [v.version for v in reg.list_versions("m")] == [1, 2]
    assert reg.catalogue.rewrites() == {"m": 1}
    jobs = {j.job_id: j for j in reg.catalogue.list_jobs("m") + reg.catalogue.list_jobs("z")}
    for job_id, model, op, replica, state, reason, version, created, started, finished, beat in JOBS:
        got = jobs[job_id]
        assert (got.model_id, got.operation, got.replica, got.state, got.reason, got.version) == (
            model, op, replica, state, reason, version
        )  # fmt: skip
        assert (got.created_at, got.started_at, got.finished_at, got.heartbeat_at) == (
            created,
            started,
            finished,
            beat,
        )
    assert [j.job_id for j in reg.catalogue.open_jobs()] == ["j3"]
    assert reg.catalogue.referenced_blobs() == {content_hash(v) for v in BLOBS.values()}


def check_writes_on(reg: ModelRegistry) -> None:
    """The numbering goes on where the old rows left it (next_version 4: version 3 was gc'd)."""
    new = reg.commit("m", META[1], {"learner": b"weights four"}, expect_current=2)
    assert new.version == 4 and reg.get("m").version == 4
    job = reg.catalogue.add_job("j4", "m", "add", "r3")
    assert job.seq > 3 and reg.catalogue.first_open_job("m").job_id == "j4"
    reg.catalogue.delete_versions("m", [1])
    assert reg.catalogue.rewrites() == {"m": 2}


# ----- SQLite ----------------------------------------------------------------------------------------
def test_a_v_today_sqlite_registry_is_stamped_read_back_and_written_on(tmp_path: Path) -> None:
    data = tmp_path / "data"
    write_v_today_sqlite(data)
    before = schema_of(f"sqlite:///{data / 'registry.sqlite3'}")
    ro = ModelRegistry.open(data, read_only=True)  # a read-only command first: it stamps nothing
    try:
        check_reads_everything_back(ro)
    finally:
        ro.close()
    db = sqlite3.connect(data / "registry.sqlite3")
    assert db.execute("SELECT name FROM sqlite_master WHERE name = 'alembic_version'").fetchall() == []
    db.close()

    reg = ModelRegistry.open(data)
    try:
        check_reads_everything_back(reg)
        check_writes_on(reg)
    finally:
        reg.close()
    db = sqlite3.connect(data / "registry.sqlite3")
    assert db.execute("SELECT version_num FROM alembic_version").fetchall() == [(HEAD,)]
    assert db.execute("PRAGMA user_version").fetchone()[0] == SCHEMA_VERSION == 3  # what old releases read
    db.close()
    assert schema_of(f"sqlite:///{data / 'registry.sqlite3'}") == before  # stamped, not changed


def test_a_new_sqlite_registry_has_the_v_today_schema(tmp_path: Path) -> None:
    old, new = tmp_path / "old", tmp_path / "new"
    write_v_today_sqlite(old)
    ModelRegistry.open(new).close()
    assert schema_of(f"sqlite:///{new / 'registry.sqlite3'}") == schema_of(
        f"sqlite:///{old / 'registry.sqlite3'}"
    )


def test_an_unknown_alembic_revision_is_refused(tmp_path: Path) -> None:
    ModelRegistry.open(tmp_path).close()
    db = sqlite3.connect(tmp_path / "registry.sqlite3")
    db.execute("UPDATE alembic_version SET version_num = '0099_future'")
    db.commit()
    db.close()
    for read_only in (False, True):
        with pytest.raises(FailedPreconditionError, match="revision '0099_future'"):
            ModelRegistry.open(tmp_path, read_only=read_only)


def test_each_schema_number_maps_to_a_revision() -> None:
    assert sorted(REVISIONS) == list(range(1, SCHEMA_VERSION + 1)) and REVISIONS[SCHEMA_VERSION] == HEAD


# ----- PostgreSQL ------------------------------------------------------------------------------------
def _sa(url: str) -> str:
    return url.replace("postgresql://", "postgresql+psycopg://", 1)


@needs_postgres
def test_a_v_today_postgres_registry_is_stamped_read_back_and_written_on(postgres_url: str) -> None:
    write_v_today_postgres(postgres_url)
    before = schema_of(_sa(postgres_url))
    replicas: list[ModelRegistry] = []
    lock = threading.Lock()

    def start() -> None:
        reg = ModelRegistry.connect(postgres_url)
        with lock:
            replicas.append(reg)

    threads = [threading.Thread(target=start) for _ in range(3)]  # replicas upgrading together
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    try:
        assert len(replicas) == 3
        check_reads_everything_back(replicas[0])
        check_writes_on(replicas[1])
    finally:
        for reg in replicas:
            reg.close()
    with psycopg.connect(postgres_url) as conn:
        assert conn.execute("SELECT version_num FROM hagil_alembic_version").fetchall() == [(HEAD,)]
        rows = conn.execute("SELECT version, description FROM hagil_schema ORDER BY version").fetchall()
        assert rows == [(n, d) for n, d, _ in V_TODAY_POSTGRES]  # untouched: nothing to migrate
    assert schema_of(_sa(postgres_url)) == before


@needs_postgres
def test_a_new_postgres_registry_has_the_v_today_schema(postgres_cluster) -> None:
    old, new = postgres_cluster.create_database(), postgres_cluster.create_database()
    write_v_today_postgres(old)
    ModelRegistry.connect(new).close()
    assert schema_of(_sa(new)) == schema_of(_sa(old))
    with psycopg.connect(new) as conn:  # the numbers old releases read, as they wrote them
        rows = conn.execute("SELECT version, description FROM hagil_schema ORDER BY version").fetchall()
        assert rows == [(n, d) for n, d, _ in V_TODAY_POSTGRES]


# ----- down and up again (what a developer does while writing a revision) -----------------------------
@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def reopen(request, tmp_path):
    if request.param == "sqlite":
        return lambda: ModelRegistry.open(tmp_path / "data")
    url = request.getfixturevalue("postgres_url")
    return lambda: ModelRegistry.connect(url)


def test_revisions_go_down_to_the_baseline_and_up_again_keeping_the_rows(reopen) -> None:
    from alembic import command

    from hagil_service.registry import migrations

    reg = reopen()
    reg.commit("m", META[1], {"learner": b"w1"})
    with reg.catalogue._tx() as conn:  # type: ignore[attr-defined]
        command.downgrade(migrations._config(conn), REVISIONS[1])
        assert migrations.schema_of(conn) == (1, REVISIONS[1])
    reg.close()
    reg = reopen()  # upgraded again on opening
    try:
        assert reg.get("m").class_names == ["a", "b"] and reg.catalogue.rewrites() == {}
        assert reg.catalogue.add_job("j", "m", "add", "r").state == "queued"
        with reg.catalogue._read() as conn:  # type: ignore[attr-defined]
            assert migrations.schema_of(conn) == migrations.current()
    finally:
        reg.close()


def test_the_revisions_ship_as_package_data() -> None:
    """Alembic reads the revisions as files (not a package), so they must be package data."""
    import tomllib

    import hagil_service.registry.migrations as pkg

    root = Path(pkg.__file__).parent
    pyproject = Path(__file__).resolve().parents[2] / "pyproject.toml"
    patterns = tomllib.loads(pyproject.read_text())["tool"]["setuptools"]["package-data"][pkg.__name__]
    modules = {"__init__.py", "env.py"}  # the package's own modules ship as code
    files = [
        p.relative_to(root)
        for p in root.rglob("*")
        if p.is_file() and "__pycache__" not in p.parts and str(p.relative_to(root)) not in modules
    ]
    assert any(f.parts[0] == "versions" for f in files)
    assert all(any(f.match(p) for p in patterns) for f in files), (files, patterns)
