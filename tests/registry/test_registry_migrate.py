"""`hagil registry migrate`: SQLite + files -> a real PostgreSQL (and back), verified and idempotent."""

from __future__ import annotations

import json

import pytest
from postgres_cluster import needs_postgres

from hagil_service.cli.main import main
from hagil_service.registry import ModelRegistry, RetentionPolicy, VersionMeta

pytestmark = needs_postgres


def meta(*classes: str) -> VersionMeta:
    return VersionMeta(class_names=list(classes), new_classes=list(classes[-1:]), strategy="icarl")


@pytest.fixture
def source(tmp_path):
    """Two models: "arm" with a rollback (shared blob) and versions removed by gc (gaps), "leg"."""
    data = tmp_path / "data"
    reg = ModelRegistry.open(data)
    for i in range(4):
        reg.commit("arm", meta(*"abcd"[: i + 1]), {"learner": b"arm%d" % i * 100, "holdout": b"h%d" % i})
    reg.rollback("arm", 2, note="undo d")
    reg.gc(RetentionPolicy(keep_last=3, orphan_grace_seconds=0))  # drops versions 1 and 2
    reg.commit("leg", meta("x"), {"learner": b"leg"})
    reg.close()
    return data


def migrate(capsys, src: str, dst: str) -> tuple[int, dict]:
    rc = main(["registry", "migrate", "--from", src, "--to", dst, "--json"])
    out = capsys.readouterr().out
    return rc, json.loads(out) if out.strip() else {}


def assert_same(a: ModelRegistry, b: ModelRegistry) -> None:
    assert [m.model_dump() for m in a.list_models()] == [m.model_dump() for m in b.list_models()]
    for model in a.list_models():
        va, vb = a.list_versions(model.model_id), b.list_versions(model.model_id)
        assert [v.model_dump() for v in va] == [v.model_dump() for v in vb]
        for v in va:
            for name in v.artifacts:
                assert a.read_artifact(v, name) == b.read_artifact(v, name)


def test_migrate_copies_everything_and_is_idempotent(source, postgres_url, tmp_path, capsys):
    rc, report = migrate(capsys, str(source), postgres_url)
    assert rc == 0 and report["models"] == 2 and report["conflicts"] == []
    assert report["versions_copied"] == 4 and report["versions_present"] == 0  # arm 3, 4, 5; leg 1
    src, dst = ModelRegistry.open(source), ModelRegistry.connect(postgres_url)
    try:
        assert [v.version for v in dst.list_versions("arm")] == [3, 4, 5]
        assert (
            dst.get("arm").kind == "rollback" and dst.get("arm").content_hash == src.get("arm").content_hash
        )
        assert_same(src, dst)

        rc, again = migrate(capsys, str(source), postgres_url)  # a re-run copies nothing
        assert rc == 0 and again["versions_copied"] == 0 and again["blobs_copied"] == 0
        assert again["versions_present"] == 4
        assert_same(src, dst)

        src.commit("arm", meta("a", "b", "e"), {"learner": b"new"})  # the source moved on
        rc, more = migrate(capsys, str(source), postgres_url)
        assert rc == 0 and more["versions_copied"] == 1 and more["versions_present"] == 4
        assert dst.get("arm").version == 6 and dst.read_artifact(dst.get("arm")) == b"new"
        assert dst.commit("arm", meta("f"), {"learner": b"f"}).version == 7  # numbering continues

        # And back again: PostgreSQL -> a new SQLite registry.
        rc, back = migrate(capsys, postgres_url, str(tmp_path / "back"))
        assert rc == 0 and back["versions_copied"] == 6
        restored = ModelRegistry.open(tmp_path / "back")
        assert_same(dst, restored)
        restored.close()
    finally:
        src.close()
        dst.close()


def test_a_target_used_meanwhile_is_a_conflict_and_left_alone(source, postgres_url, capsys):
    assert migrate(capsys, str(source), postgres_url)[0] == 0
    dst = ModelRegistry.connect(postgres_url)
    src = ModelRegistry.open(source)
    try:
        dst.commit("arm", meta("served"), {"learner": b"taught on the new cluster"})  # version 6
        src.commit("arm", meta("local"), {"learner": b"taught on the old server"})  # also 6
        rc, report = migrate(capsys, str(source), postgres_url)
        assert rc == 1 and len(report["conflicts"]) == 1 and "arm" in report["conflicts"][0]
        assert dst.read_artifact(dst.get("arm")) == b"taught on the new cluster"
    finally:
        src.close()
        dst.close()


def test_a_corrupt_source_blob_stops_the_migration(source, postgres_url, capsys):
    src = ModelRegistry.open(source)
    record = src.get("leg")
    src.blobs._path(record.content_hash).write_bytes(b"rot")  # type: ignore[attr-defined]
    src.close()
    rc = main(["registry", "migrate", "--from", str(source), "--to", postgres_url, "--json"])
    assert rc == 2 and "corrupt" in capsys.readouterr().err
    dst = ModelRegistry.connect(postgres_url)
    try:
        assert dst.catalogue.get_model("leg") is None  # nothing points at unverified bytes
        assert dst.get("arm").version == 5  # models before it were copied whole
    finally:
        dst.close()
