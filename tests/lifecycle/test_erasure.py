"""`hagil registry erase`: no byte of the erased person's landmarks remains in the registry.

On SQLite every file under the data directory is searched; on PostgreSQL (catalogue and blobs in
the database) every stored blob, read back through the registry (the database's own files, WAL
and not-yet-vacuumed pages are outside what erasure can reach: docs/LIFECYCLE.md).
"""

from __future__ import annotations

import time

import numpy as np
import pytest
from erasure_helpers import open_registry, rows_found, split_by_person, stored_bytes
from postgres_cluster import needs_postgres

from hagil_service.cli.main import main
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset.calibration import (
    HOLDOUT,
    holdout_from_bytes,
    holdout_subjects_from_bytes,
    holdout_to_bytes,
)
from hagil_service.lifecycle.erasure import erase_subject_everywhere
from hagil_service.registry import ModelRegistry, VersionMeta
from hagil_service.registry.registry import LEARNER

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 10, "epochs_incremental": 5}


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def where(request, tmp_path) -> list[str]:
    """`hagil registry` flags naming the registry: a data directory, or a fresh PostgreSQL database."""
    if request.param == "sqlite":
        return ["--data-dir", str(tmp_path / "data")]
    return ["--url", request.getfixturevalue("postgres_url")]


def _commit(
    reg: ModelRegistry, learner: IncrementalLearner, held: dict, held_tags: dict, new: list[str]
) -> int:
    meta = VersionMeta(class_names=list(learner.class_names), new_classes=new, tasks=learner.tasks)
    arts = {LEARNER: learner.to_bytes(), HOLDOUT: holdout_to_bytes(held, held_tags)}
    return reg.commit("m", meta, arts).version


def test_erase_leaves_no_byte_of_their_landmarks_in_any_version(where, capsys):
    data = synthetic_gestures(4, 12, seed=5)
    train, tags, held, held_tags = split_by_person(data, ["g0", "g1", "g2", "g3"])
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    reg = open_registry(where[1])
    learner.learn({"g0": train["g0"], "g1": train["g1"]}, subjects=tags)
    v1 = _commit(reg, learner, {k: held[k] for k in ("g0", "g1")}, held_tags, ["g0", "g1"])
    learner.learn({"g2": train["g2"]}, subjects=tags)
    _commit(reg, learner, {k: held[k] for k in ("g0", "g1", "g2")}, held_tags, ["g2"])
    # g3 taught by alice alone: erasing her must remove the class from that version
    learner.learn({"g3": train["g3"][:6]}, subjects={"g3": ["alice"] * 6})
    _commit(reg, learner, {k: held[k] for k in ("g0", "g1", "g2")}, held_tags, ["g3"])
    reg.rollback("m", v1)  # a rollback version shares the files of version 1
    reg.close()

    alice = np.concatenate([data[n][:6] for n in ("g0", "g1", "g2", "g3")])
    bob = np.concatenate([data[n][6:12] for n in ("g0", "g1", "g2")])
    extractor = IncrementalLearner(LearnerConfig()).extractor
    before = stored_bytes(where[1])
    # the search can see them
    assert rows_found(before, alice) > 0 and rows_found(before, extractor(alice)) > 0

    assert main(["registry", *where, "erase", "--model", "m", "--subject", "alice"]) == 0
    out = capsys.readouterr().out
    assert "new version 5" in out and "rewrote versions [1, 2, 3, 4]" in out

    after = stored_bytes(where[1])
    assert rows_found(after, alice) == 0, "landmark rows of the erased subject remain on disk"
    assert rows_found(after, extractor(alice)) == 0, "input features of the erased subject remain on disk"
    assert rows_found(after, bob) > 0  # the others' data is still there

    reg = open_registry(where[1])
    try:
        versions = reg.list_versions("m")
        assert [v.version for v in versions] == [1, 2, 3, 4, 5]
        newest = versions[-1]
        assert newest.extra["operation"] == "erase" and newest.extra["arguments"] == {"subject": "<erased>"}
        v3 = reg.get("m", 3)
        assert v3.class_names == ["g0", "g1", "g2"] and v3.extra["erased"] == ["<erased>"]
        for v in versions:  # every version still loads, holds only bob, and predicts
            lr = IncrementalLearner.from_bytes(reg.read_artifact(v, LEARNER))
            assert {t for c in lr.memory.classes for t in lr.memory.subjects_of(c)} == {"bob"}
            held_v = holdout_from_bytes(reg.read_artifact(v, HOLDOUT))
            assert set(held_v) <= set(lr.class_names) and all(len(a) == 2 for a in held_v.values())
            assert {
                t for ts in holdout_subjects_from_bytes(reg.read_artifact(v, HOLDOUT)).values() for t in ts
            } == {"bob"}
            assert len(lr.predict(bob).names) == len(bob)
            # every version changed: its open-set threshold refitted on what is left, and recorded
            assert lr.open_set is not None and v.extra["open_set"]["threshold"] == lr.open_set.threshold
        reg.rollback("m", 2)  # rollback still works across the rewritten history
        assert reg.get("m").parent_version == 2
    finally:
        reg.close()
    # erasing again finds nothing left
    assert main(["registry", *where, "erase", "--model", "m", "--subject", "alice"]) == 0
    assert "no new version needed" in capsys.readouterr().out


def test_erase_refuses_a_joint_model_and_changes_nothing(tmp_path):
    from hagil_service.common.errors import FailedPreconditionError
    from hagil_service.lifecycle.erasure import erase_subject_everywhere

    data = synthetic_gestures(2, 8, seed=2)
    learner = IncrementalLearner(LearnerConfig(strategy="joint", strategy_params=FAST))
    learner.learn(data, subjects={"g0": ["alice"] * 8, "g1": ["bob"] * 8})
    reg = ModelRegistry.open(tmp_path / "data")
    try:
        _commit(reg, learner, {}, {}, ["g0", "g1"])
        blobs = sorted(p.name for p in (tmp_path / "data" / "blobs").rglob("*") if p.is_file())
        with pytest.raises(FailedPreconditionError, match="joint"):
            erase_subject_everywhere(reg, "m", "alice")
        assert [v.version for v in reg.list_versions("m")] == [1]
        assert sorted(p.name for p in (tmp_path / "data" / "blobs").rglob("*") if p.is_file()) == blobs
    finally:
        reg.close()


def test_erase_reaches_the_samples_of_a_one_class_first_task(where, capsys):
    """A one-class model keeps its samples (a detector) with their tags, and its first trained task
    carries them into the exemplars: erasing alice removes her rows from both versions."""
    data = synthetic_gestures(2, 12, seed=9)
    train, tags, held, held_tags = split_by_person(data, ["g0", "g1"])
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    learner.learn({"g0": train["g0"]}, subjects={"g0": tags["g0"]})
    assert learner.is_one_class and learner.solo_subjects == tags["g0"]
    reg = open_registry(where[1])
    _commit(reg, learner, {"g0": held["g0"]}, held_tags, ["g0"])
    learner.learn({"g1": train["g1"]}, subjects={"g1": tags["g1"]})  # the first trained task
    first = learner.memory.subjects_of(learner.class_names.index("g0"))
    assert set(first) == {"alice", "bob"}  # the detector's samples kept their tags as exemplars
    _commit(reg, learner, held, held_tags, ["g1"])
    reg.close()

    alice = np.concatenate([data[n][:6] for n in ("g0", "g1")])
    bob = np.concatenate([data[n][6:12] for n in ("g0", "g1")])
    assert rows_found(stored_bytes(where[1]), data["g0"][:6]) > 0
    assert main(["registry", *where, "erase", "--model", "m", "--subject", "alice"]) == 0
    assert "rewrote versions [1, 2]" in capsys.readouterr().out
    after = stored_bytes(where[1])
    assert rows_found(after, alice) == 0, "landmark rows of the erased subject remain on disk"
    assert rows_found(after, bob) > 0

    reg = open_registry(where[1])
    try:
        one_class = IncrementalLearner.from_bytes(reg.read_artifact(reg.get("m", 1), LEARNER))
        assert one_class.is_one_class and one_class.solo_subjects == ["bob"] * 4
        assert one_class.solo is not None and len(one_class.solo) == 4
        newest = IncrementalLearner.from_bytes(reg.read_artifact(reg.get("m"), LEARNER))
        assert {t for c in newest.memory.classes for t in newest.memory.subjects_of(c)} == {"bob"}
    finally:
        reg.close()


def test_erase_refuses_a_one_class_model_of_that_subject_only(tmp_path):
    from hagil_service.common.errors import FailedPreconditionError
    from hagil_service.lifecycle.erasure import erase_subject_everywhere

    data = synthetic_gestures(1, 8, seed=3)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    learner.learn(data, subjects={"g0": ["alice"] * 8})
    reg = ModelRegistry.open(tmp_path / "data")
    try:
        _commit(reg, learner, {}, {}, ["g0"])
        with pytest.raises(FailedPreconditionError, match="delete the model"):
            erase_subject_everywhere(reg, "m", "alice")
        kept = IncrementalLearner.from_bytes(reg.read_artifact(reg.get("m"), LEARNER))
        assert kept.solo_subjects == ["alice"] * 8 and [v.version for v in reg.list_versions("m")] == [1]
    finally:
        reg.close()


def test_a_replica_drops_the_older_versions_an_erase_rewrote(where):
    """Replica A serves version 1 pinned (alice's exemplars in memory); replica B erases alice. The
    catalogue's rewrite count reaches A (NOTIFY on PostgreSQL, re-check on SQLite), A drops what it
    held, and version 1 served again is the rewritten one."""
    from hagil_service.config import load_settings
    from hagil_service.serving.cache import VersionCache
    from hagil_service.serving.replication import RegistryFollower

    data = synthetic_gestures(3, 12, seed=4)
    train, tags, held, held_tags = split_by_person(data, ["g0", "g1", "g2"])
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    reg_a, reg_b = open_registry(where[1]), open_registry(where[1])
    learner.learn({"g0": train["g0"], "g1": train["g1"]}, subjects=tags)
    _commit(reg_a, learner, {k: held[k] for k in ("g0", "g1")}, held_tags, ["g0", "g1"])
    learner.learn({"g2": train["g2"]}, subjects=tags)
    _commit(reg_a, learner, held, held_tags, ["g2"])

    cache = VersionCache(load_settings(None), reg_a)
    cache.load_all()
    # PostgreSQL: the notification must do it (re-check every 30 s); SQLite: the re-check is the way
    follower = RegistryFollower(cache, reg_a, 30.0 if where[0] == "--url" else 0.1)
    follower.start()
    try:
        old = cache.serving("m", 1)
        subjects = {t for c in old.learner.memory.classes for t in old.learner.memory.subjects_of(c)}
        assert subjects == {"alice", "bob"} and 1 in cache.slot("m").pinned
        report = erase_subject_everywhere(reg_b, "m", "alice")
        assert report.rewritten_versions == [1, 2] and report.new_version == 3
        deadline = time.monotonic() + 10
        while (cache.slot("m").pinned or cache.current("m").version != 3) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not cache.slot("m").pinned, "the replica still holds a version the erase rewrote"
        assert cache.current("m").version == 3  # and it follows the erase's new version
        again = cache.serving("m", 1)
        assert {t for c in again.learner.memory.classes for t in again.learner.memory.subjects_of(c)} == {
            "bob"
        }
        assert again.record.extra["erased"] == ["<erased>"]
    finally:
        follower.close()
        reg_a.close()
        reg_b.close()
