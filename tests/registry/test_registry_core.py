"""ModelRegistry on both storages (embedded SQLite + files, and a real PostgreSQL): numbering,
immutability, rollback, gc, export/import. Every test using ``reg`` runs on each."""

from __future__ import annotations

import io
import os
import sqlite3
import zipfile

import psycopg
import pytest
from postgres_cluster import needs_postgres

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, NotFoundError
from hagil_service.registry import (
    IntegrityError,
    ModelRegistry,
    RetentionPolicy,
    VersionConflictError,
    VersionMeta,
    validate_model_id,
)
from hagil_service.registry.sqlite import SQLiteCatalogue
from hagil_service.registry.storage import LocalBlobStore


class Clock:
    def __init__(self) -> None:
        self.now = 1_700_000_000.0

    def __call__(self) -> float:
        self.now += 1.0
        return self.now


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def reg(request, tmp_path):
    clock = Clock()
    if request.param == "sqlite":
        r = ModelRegistry(
            SQLiteCatalogue(tmp_path / "registry.sqlite3"), LocalBlobStore(tmp_path / "blobs"), clock
        )
    else:
        from hagil_service.registry.postgres import PostgresBlobStore, PostgresCatalogue

        catalogue = PostgresCatalogue(request.getfixturevalue("postgres_cluster").create_database())
        r = ModelRegistry(catalogue, PostgresBlobStore(catalogue), clock)
    r.clock = clock  # type: ignore[attr-defined]
    yield r
    r.close()


def meta(*classes: str, new: tuple[str, ...] = (), **kw) -> VersionMeta:
    return VersionMeta(class_names=list(classes), new_classes=list(new or classes), strategy="icarl", **kw)


def test_commits_number_versions_and_move_current(reg):
    v1 = reg.commit("m", meta("a", "b"), {"learner": b"w1", "holdout": b"h1"})
    v2 = reg.commit("m", meta("a", "b", "c", new=("c",), parent_version=1), {"learner": b"w2"})
    assert (v1.version, v2.version) == (1, 2)
    assert reg.get("m").version == 2 and reg.get("m", 1).class_names == ["a", "b"]
    assert [v.version for v in reg.list_versions("m")] == [1, 2]
    assert reg.read_artifact(v1, "holdout") == b"h1"
    assert v1.content_hash.startswith("sha256:") and v1.content_hash != v2.content_hash
    assert v1.size_bytes == 4
    model = reg.get_model("m")
    assert (model.current_version, model.num_versions) == (2, 2)


def test_unknown_model_version_and_bad_ids(reg):
    with pytest.raises(NotFoundError, match="model 'x' does not exist"):
        reg.get("x")
    reg.commit("m", meta("a"), {"learner": b"w"})
    with pytest.raises(NotFoundError, match="no version 7"):
        reg.get("m", 7)
    for bad in ("", "../etc", "a b", "-x", "x" * 65):
        with pytest.raises(InvalidInputError, match="bad model id"):
            validate_model_id(bad)
    with pytest.raises(InvalidInputError, match="'learner' artifact"):
        reg.commit("m", meta("a"), {"other": b"x"})


def test_expect_current_refuses_a_lost_update(reg):
    reg.commit("m", meta("a"), {"learner": b"w1"})
    reg.commit("m", meta("b"), {"learner": b"w2"}, expect_current=1)
    with pytest.raises(VersionConflictError, match="current version is 2, expected 1"):
        reg.commit("m", meta("c"), {"learner": b"w3"}, expect_current=1)
    assert reg.get("m").version == 2
    assert [v.version for v in reg.list_versions("m")] == [1, 2]
    with pytest.raises(VersionConflictError):  # a "new" model that appeared meanwhile
        reg.commit("m", meta("d"), {"learner": b"w4"}, expect_current=0)


def test_rollback_is_a_new_version_sharing_the_files(reg):
    v1 = reg.commit("m", meta("a", "b"), {"learner": b"w1"})
    reg.commit("m", meta("a", "b", "c", new=("c",)), {"learner": b"w2"})
    rb = reg.set_current("m", 1, note="bad class c")
    assert rb.version == 3 and rb.kind == "rollback" and rb.parent_version == 1
    assert rb.class_names == ["a", "b"] and rb.new_classes == []
    assert rb.content_hash == v1.content_hash and rb.artifacts == v1.artifacts
    assert rb.extra["rolled_back_from"] == 2 and rb.note == "bad class c"
    assert reg.get("m").version == 3 and reg.read_artifact(rb) == b"w1"
    with pytest.raises(FailedPreconditionError, match="already current"):
        reg.set_current("m", 3)
    with pytest.raises(NotFoundError):
        reg.set_current("m", 9)


def _sql(reg, sql: str, args: tuple = ()) -> None:
    """Raw SQL behind the registry's back (what a buggy tool or a person with psql might do)."""
    if isinstance(reg.catalogue, SQLiteCatalogue):
        reg.catalogue._db.execute(sql.replace("%s", "?").replace("hagil_", ""), args)
    else:  # the driver's own connection, so its errors arrive as psycopg raises them
        raw = reg.catalogue.engine.raw_connection()
        try:
            raw.driver_connection.execute(sql, args)
            raw.commit()
        finally:
            raw.close()


def _tamper_blob(reg, digest: str, data: bytes | None) -> None:
    """Overwrite (or, with None, remove) a stored blob's bytes."""
    if isinstance(reg.blobs, LocalBlobStore):
        path = reg.blobs._path(digest)
        path.unlink() if data is None else path.write_bytes(data)
    elif data is None:
        _sql(reg, "DELETE FROM hagil_blobs WHERE digest = %s", (digest,))
    else:
        _sql(reg, "UPDATE hagil_blobs SET data = %s WHERE digest = %s", (data, digest))


def _age_blob(reg, digest: str, seconds: float) -> None:
    if isinstance(reg.blobs, LocalBlobStore):
        path = reg.blobs._path(digest)
        os.utime(path, (path.stat().st_mtime - seconds,) * 2)
    else:
        _sql(reg, "UPDATE hagil_blobs SET touched_at = touched_at - %s WHERE digest = %s", (seconds, digest))


def test_versions_are_immutable_in_the_catalogue(reg):
    reg.commit("m", meta("a"), {"learner": b"w"})
    integrity = (sqlite3.IntegrityError, psycopg.errors.IntegrityError)
    with pytest.raises(integrity):  # the primary key stops a second version 1
        _sql(reg, "INSERT INTO hagil_versions VALUES ('m', 1, 0, 'sha256:x', 0, '{}')")
    if not isinstance(reg.catalogue, SQLiteCatalogue):  # PostgreSQL's CHECKs: no pointer moved back
        with pytest.raises(psycopg.errors.CheckViolation):
            _sql(reg, "UPDATE hagil_models SET next_version = 1 WHERE model_id = 'm'")
    assert [v.version for v in reg.list_versions("m")] == [1] and reg.get("m").version == 1


def test_corrupt_or_missing_file_is_reported_not_served(reg, tmp_path):
    v = reg.commit("m", meta("a"), {"learner": b"weights"})
    _tamper_blob(reg, v.content_hash, b"weightz")
    with pytest.raises(IntegrityError, match="corrupt"):
        reg.read_artifact(v)
    _tamper_blob(reg, v.content_hash, None)
    with pytest.raises(IntegrityError, match="missing"):
        reg.read_artifact(v)


def test_gc_keeps_current_and_newest_and_drops_the_rest(reg):
    for i in range(5):
        reg.commit("m", meta(f"c{i}"), {"learner": f"w{i}".encode()})
    reg.set_current("m", 1)  # version 6, shares version 1's file
    reg.commit("other", meta("z"), {"learner": b"z"})
    reg.clock.now += 10_000  # type: ignore[attr-defined]
    report = reg.gc(RetentionPolicy(keep_last=2, orphan_grace_seconds=0), dry_run=True)
    assert sorted(report.deleted_versions) == [("m", 1), ("m", 2), ("m", 3), ("m", 4)]
    assert report.deleted_blobs == 3  # w1 survives: version 6 uses it
    assert len(reg.list_versions("m")) == 6  # dry run changed nothing
    report = reg.gc(RetentionPolicy(keep_last=2, orphan_grace_seconds=0))
    assert [v.version for v in reg.list_versions("m")] == [5, 6]
    assert reg.read_artifact(reg.get("m")) == b"w0"
    assert report.deleted_blobs == 3
    assert len(list(reg.blobs.list_blobs())) == 3  # w0 (via 6), w4 (version 5), z
    assert reg.commit("m", meta("n"), {"learner": b"new"}).version == 7  # numbers are never reused
    with pytest.raises(NotFoundError, match="removed by gc"):
        reg.get("m", 2)


def test_gc_keeps_young_versions_and_young_orphans(reg):
    for i in range(3):
        reg.commit("m", meta(f"c{i}"), {"learner": f"w{i}".encode()})
    orphan = reg.blobs.put(b"a commit in progress")
    report = reg.gc(RetentionPolicy(keep_last=1, keep_within_days=1.0))
    assert report.deleted_versions == [] and report.deleted_blobs == 0
    reg.clock.now += 2 * 86400  # type: ignore[attr-defined]
    _age_blob(reg, orphan, 7200)  # the commit died two hours ago
    report = reg.gc(RetentionPolicy(keep_last=1, keep_within_days=1.0, orphan_grace_seconds=3600))
    assert report.deleted_versions == [("m", 1), ("m", 2)]
    assert orphan not in {h for h, _, _ in reg.blobs.list_blobs()}  # old enough now


def test_export_import_round_trip_and_tampering(reg, tmp_path):
    v = reg.commit(
        "m", meta("a", "b", backend="mediapipe", backend_version="1"), {"learner": b"w", "holdout": b"h"}
    )
    out = tmp_path / "m.zip"
    reg.export_version("m", 0, out)
    imported = reg.import_version(out, "copy")
    assert imported.model_id == "copy" and imported.version == 1 and imported.kind == "import"
    assert imported.content_hash == v.content_hash and imported.class_names == ["a", "b"]
    assert imported.extra["imported_from"] == {"model_id": "m", "version": 1, "content_hash": v.content_hash}
    assert reg.read_artifact(imported, "holdout") == b"h"

    tampered = io.BytesIO()
    with zipfile.ZipFile(out) as src, zipfile.ZipFile(tampered, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, b"evil" if item.filename == "artifacts/learner" else data)
    with pytest.raises(InvalidInputError, match="does not match its hash"):
        reg.import_version(tampered.getvalue())
    with pytest.raises(InvalidInputError, match="not an exported hagil version"):
        reg.import_version(b"not a zip")


def test_open_creates_the_layout_and_reopens(tmp_path):
    r = ModelRegistry.open(tmp_path / "data")
    r.commit("m", meta("a"), {"learner": b"w"})
    r.close()
    assert (tmp_path / "data" / "registry.sqlite3").is_file()
    r = ModelRegistry.open(tmp_path / "data")
    assert r.get("m").class_names == ["a"]
    r.close()
