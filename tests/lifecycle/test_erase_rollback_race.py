"""A rollback in one process while another erases a person (``serve --workers``, replicas): the
rollback waits for the erasure's write lock and copies the rewritten version, so the person never
comes back, neither in the registry nor in the rolling-back process's memory.

The eraser is a real second process; a fault point delays each file it writes, so the rollback
arrives while the erasure is under way (on the code before the write lock: after the erasure had
committed its new version and before it rewrote version 1, which the rollback then copied).
"""

from __future__ import annotations

import json

import pytest
from erasure_helpers import MODEL, build_model, open_registry, spawn, subjects_of_version, wait_for_faults
from postgres_cluster import needs_postgres

from hagil_service.config import load_settings
from hagil_service.serving.cache import VersionCache


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def where(request, tmp_path) -> str:
    if request.param == "sqlite":
        return str(tmp_path / "data")
    return str(request.getfixturevalue("postgres_url"))


@pytest.mark.timeout(240)
def test_a_rollback_during_an_erasure_in_another_process_never_brings_the_person_back(where):
    build_model(where, versions=3)
    reg = open_registry(where)
    try:
        assert "alice" in subjects_of_version(reg, 1)
        cache = VersionCache(load_settings(None), reg)
        cache.load_all()
        eraser = spawn("erase", {"where": where, "subject": "alice"}, "blob.write=sleep:1")
        try:
            # two files are the new version's; the third is the first older version rewritten
            wait_for_faults(eraser, "blob.write", 3)
            rolled = cache.rollback(MODEL, 1, note="during the erasure")
            out, err = eraser.communicate(timeout=120)
        finally:
            if eraser.poll() is None:
                eraser.kill()
                eraser.wait()
        assert eraser.returncode == 0, err
        report = json.loads(out.strip().splitlines()[-1])
        assert report["new_version"] == 4 and report["rewritten"] == [1, 2, 3]
        # the rollback came after the whole erasure: a copy of version 1 as rewritten
        assert rolled.version == 5 and rolled.parent_version == 1
        current = reg.get(MODEL)
        assert current.version == 5
        for v in reg.list_versions(MODEL):
            assert subjects_of_version(reg, v.version) == {"bob"}, f"version {v.version} holds alice"
        served = cache.current(MODEL)
        assert served is not None and served.version == 5
        memory = served.learner.memory
        assert {t for c in memory.classes for t in memory.subjects_of(c)} == {"bob"}
    finally:
        reg.close()


def test_gc_skips_a_model_whose_write_lock_is_held_and_removes_its_versions_later(tmp_path):
    where = str(tmp_path / "data")
    build_model(where, versions=3)
    reg, other = open_registry(where), open_registry(where)
    try:
        from hagil_service.registry.types import RetentionPolicy

        policy = RetentionPolicy(keep_last=1, keep_within_days=None, orphan_grace_seconds=0)
        with other.writing(MODEL):  # another writer (an erasure) holds the model
            report = reg.gc(policy)
        assert report.skipped_models == [MODEL] and not report.deleted_versions
        assert [v.version for v in reg.list_versions(MODEL)] == [1, 2, 3]
        report = reg.gc(policy)
        assert report.deleted_versions == [(MODEL, 1), (MODEL, 2)] and not report.skipped_models
    finally:
        reg.close()
        other.close()
