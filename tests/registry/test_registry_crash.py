"""A crash at any point of a commit leaves the previous version current and intact.

Each case runs a real commit in a child process that dies (os._exit: no cleanup, no flush of
Python state) at a chosen point, then reopens the registry in this process and checks it.
"""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest
from postgres_cluster import needs_postgres

from hagil_service.registry import ModelRegistry, RetentionPolicy, VersionMeta

CHILD = textwrap.dedent(
    """
    import os, sys
    from hagil_service.registry import ModelRegistry, VersionMeta
    from hagil_service.registry import storage

    point = sys.argv[2]
    reg = ModelRegistry.open(sys.argv[1])
    if point == "mid-file":  # the file is half written when the process dies
        def die_on_replace(src, dst):
            os._exit(17)
        storage.os.replace = die_on_replace
    elif point == "after-files":  # every file is in place, the catalogue not yet touched
        def die(*a, **k):
            os._exit(17)
        reg.catalogue.insert_version = die
    elif point == "mid-transaction":  # the version row is written, the commit not yet done
        from sqlalchemy import event
        def dying(conn, cursor, sql, *args):
            if sql.startswith("UPDATE models"):
                os._exit(17)
        event.listen(reg.catalogue.engine, "before_cursor_execute", dying)
    reg.commit("m", VersionMeta(class_names=["a", "b", "c"], new_classes=["c"]), {"learner": b"v2" * 1000})
    os._exit(0)
    """
)


@pytest.mark.parametrize("point", ["mid-file", "after-files", "mid-transaction"])
def test_crash_during_commit_keeps_previous_version(tmp_path, point):
    data = tmp_path / "data"
    reg = ModelRegistry.open(data)
    v1 = reg.commit("m", VersionMeta(class_names=["a", "b"], new_classes=["a", "b"]), {"learner": b"v1"})
    reg.close()

    child = subprocess.run([sys.executable, "-c", CHILD, str(data), point], capture_output=True, text=True)
    assert child.returncode == 17, child.stderr

    reg = ModelRegistry.open(data)
    current = reg.get("m")
    assert current.version == 1 and current.class_names == ["a", "b"]
    assert reg.read_artifact(current) == b"v1"  # intact: the hash still matches
    assert [v.version for v in reg.list_versions("m")] == [v1.version]
    # The dead commit left at most an unreferenced file (or temp file); gc removes it.
    reg.gc(RetentionPolicy(orphan_grace_seconds=0))
    assert {h for h, _, _ in reg.blobs.list_blobs()} == {v1.content_hash}
    assert not list((data / "blobs" / ".tmp").iterdir())
    # And the registry works on: the next commit gets the next number.
    assert reg.commit("m", VersionMeta(class_names=["a", "b", "c"]), {"learner": b"v2"}).version == 2
    reg.close()


PG_CHILD = textwrap.dedent(
    """
    import os, sys
    from hagil_service.registry import ModelRegistry, VersionMeta
    from hagil_service.registry import postgres, registry, sqlcatalogue

    point = sys.argv[2]
    def die_at(name):
        if name == point:
            os._exit(17)
    registry.fault_point = die_at  # commit.after_blobs: blobs stored, catalogue not yet touched
    postgres.fault_point = die_at  # blob.write: the blob's row not yet inserted
    sqlcatalogue.fault_point = die_at  # catalogue.commit: rows written and NOTIFY sent, COMMIT not yet
    reg = ModelRegistry.connect(sys.argv[1])
    reg.commit("m", VersionMeta(class_names=["a", "b", "c"], new_classes=["c"]), {"learner": b"v2" * 1000})
    os._exit(0)
    """
)


@needs_postgres
@pytest.mark.parametrize("point", ["blob.write", "commit.after_blobs", "catalogue.commit"])
def test_crash_during_a_postgres_commit_keeps_previous_version(postgres_url, point):
    """The process dies with its transaction open: PostgreSQL rolls it back when the session ends,
    and a watcher never hears of the dead version (NOTIFY is delivered on COMMIT only)."""
    import queue

    reg = ModelRegistry.connect(postgres_url)
    v1 = reg.commit("m", VersionMeta(class_names=["a", "b"], new_classes=["a", "b"]), {"learner": b"v1"})
    heard: queue.Queue[tuple[str, int]] = queue.Queue()
    watcher = reg.catalogue.watch(lambda m, v: heard.put((m, v)), interval=0.2)
    try:
        child = subprocess.run(
            [sys.executable, "-c", PG_CHILD, postgres_url, point], capture_output=True, text=True
        )
        assert child.returncode == 17, child.stderr
        current = reg.get("m")
        assert current.version == 1 and reg.read_artifact(current) == b"v1"
        assert [v.version for v in reg.list_versions("m")] == [v1.version]
        with pytest.raises(queue.Empty):
            heard.get(timeout=1.0)  # five re-checks and any notification: nothing changed
        reg.gc(RetentionPolicy(orphan_grace_seconds=0))
        assert {h for h, _, _ in reg.blobs.list_blobs()} == {v1.content_hash}
        assert reg.commit("m", VersionMeta(class_names=["a", "b", "c"]), {"learner": b"v2"}).version == 2
    finally:
        watcher.close()
        reg.close()
