"""DeleteModel: the teach role and model scopes over gRPC, nothing of the model left on disk (byte by
byte), crash-safe (SIGKILL at each step, then the next start finishes), followed by replicas, and a
new model whose first job fails leaves no model behind."""

from __future__ import annotations

import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import grpc
import numpy as np
import pytest
from hardening_helpers import hands, running, settings
from postgres_cluster import needs_postgres

from hagil_client import (
    NO_RETRY,
    HagilClient,
    InvalidArgumentError,
    NotFoundError,
    PermissionDeniedError,
    bearer,
)
from hagil_client.lifecycle import delete_model
from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.cli.main import main
from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.registry import ModelRegistry, VersionMeta
from hagil_service.registry.registry import LEARNER

from helpers_core import synthetic_gestures

READ = "read-token-0123456789abcdef"
TEACH = "teach-token-0123456789abcdef"
ROBOT = "robot-token-0123456789abcdef"
TOKENS = [
    {"name": "reader", "token": READ, "roles": ["predict"]},
    {"name": "teacher", "token": TEACH, "roles": ["teach"]},
    {"name": "robot", "token": ROBOT, "roles": ["teach"], "models": ["robot-*"]},
]
FAST = {"epochs_first": 6, "epochs_incremental": 3}


def client_for(port: int, token: str) -> HagilClient:
    return HagilClient(f"127.0.0.1:{port}", retry=NO_RETRY, timeout=60, metadata=bearer(token))


def files_bytes(root: Path) -> bytes:
    return b"".join(p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file())


def found(haystack: bytes, rows: np.ndarray) -> int:
    """How many of the hands (float32 rows, as the learner keeps them) occur in ``haystack``."""
    flat = np.ascontiguousarray(rows, dtype=np.float32).reshape(len(rows), -1)
    return sum(r.tobytes() in haystack for r in flat)


def catalogue_rows(data: Path, model_id: str) -> dict[str, int]:
    db = sqlite3.connect(data / "registry.sqlite3")
    try:
        return {
            t: db.execute(f"SELECT COUNT(*) FROM {t} WHERE model_id = ?", (model_id,)).fetchone()[0]
            for t in ("models", "versions", "artifacts", "jobs")
        }
    finally:
        db.close()


def test_delete_model_over_grpc_needs_the_teach_role_and_scope_and_leaves_no_byte(tmp_path, capsys):
    config = settings(tmp_path, security={"tokens": TOKENS})
    data = tmp_path / "data"
    doomed = {c: hands(c, 12, seed=i) for i, c in enumerate(("p", "q", "r"))}
    kept = {"k": hands("k", 12, seed=9), "m": hands("m", 12, seed=10)}
    with running(config) as srv:
        with client_for(srv.port, TEACH) as teacher:
            teacher.add_class({"p": doomed["p"], "q": doomed["q"]}, model_id="doomed")
            teacher.add_class({"r": doomed["r"]}, model_id="doomed")
            teacher.rollback(1, model_id="doomed")  # a version sharing the files of version 1
            teacher.add_class(kept, model_id="robot-1")
        every = np.concatenate(list(doomed.values()))
        before = files_bytes(data)
        assert found(before, every) > 0 and found(before, kept["k"]) > 0  # the search sees them
        assert catalogue_rows(data, "doomed")["versions"] == 3

        request = pb.DeleteModelRequest(model_id="doomed", confirm="doomed")
        with client_for(srv.port, READ) as reader, pytest.raises(PermissionDeniedError, match="'teach' role"):
            reader._unary(reader.stub.DeleteModel, request, 10)
        with client_for(srv.port, TEACH) as teacher, pytest.raises(InvalidArgumentError, match="repeat"):
            teacher._unary(teacher.stub.DeleteModel, pb.DeleteModelRequest(model_id="doomed"), 10)
        with client_for(srv.port, ROBOT) as robot, pytest.raises(PermissionDeniedError, match="'doomed'"):
            delete_model(robot, "doomed")
        assert catalogue_rows(data, "doomed")["versions"] == 3  # refused calls changed nothing

        token_file = tmp_path / "token"
        token_file.write_text(TEACH)
        target = ["--target", f"127.0.0.1:{srv.port}", "--token-file", str(token_file)]
        assert main(["client", "delete-model", "doomed", *target]) == 2  # no --yes, no terminal
        err = capsys.readouterr().err
        assert "--yes" in err and len(err.strip().splitlines()) == 1, err
        assert main(["client", "delete-model", "doomed", "--yes", *target]) == 0
        out = capsys.readouterr().out
        assert out.startswith("deleted model doomed: 3 version(s), ") and "job record(s)" in out

        after = files_bytes(data)
        assert found(after, every) == 0, "landmarks of the deleted model remain under the data dir"
        assert found(after, kept["k"]) > 0  # the other model's are still there
        assert catalogue_rows(data, "doomed") == {"models": 0, "versions": 0, "artifacts": 0, "jobs": 0}
        assert not list((data / "blobs" / ".deleting").glob("*"))  # the journal is gone too
        with client_for(srv.port, TEACH) as teacher:
            assert "doomed" not in {m.model_id for m in teacher.list_models()}
            with pytest.raises(NotFoundError, match="'doomed'"):
                teacher.predict(landmarks=doomed["p"][:1], model_id="doomed")
            with pytest.raises(NotFoundError, match="'doomed'"):
                delete_model(teacher, "doomed")
            # the id can be taught again from scratch
            assert teacher.add_class({"p": doomed["p"]}, model_id="doomed").version == 1
        with client_for(srv.port, ROBOT) as robot:  # in its scope
            assert delete_model(robot, "robot-1").deleted_versions == 1
        code = srv_call_empty_id(srv.port)
        assert code == grpc.StatusCode.INVALID_ARGUMENT


def srv_call_empty_id(port: int) -> grpc.StatusCode:
    with client_for(port, TEACH) as teacher:
        try:
            teacher.stub.DeleteModel(pb.DeleteModelRequest(confirm=""), timeout=10, metadata=bearer(TEACH))
        except grpc.RpcError as exc:
            return exc.code()
    return grpc.StatusCode.OK


def test_delete_model_is_refused_while_a_job_of_it_is_open(tmp_path):
    with running(settings(tmp_path)) as srv:
        manager = srv.manager
        with HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY) as client:
            client.add_class({"a": hands("a"), "b": hands("b")}, model_id="busy")
        job = manager.registry.catalogue.add_job("0123456789ab", "busy", "add", "elsewhere/1")
        from hagil_service.common.errors import FailedPreconditionError

        with pytest.raises(FailedPreconditionError, match=f"job {job.job_id}"):
            manager.delete_model("busy", "busy")
        assert manager.registry.get_model("busy").current_version == 1
        manager.registry.catalogue.end_job(job.job_id, "failed", "test")
        assert manager.delete_model("busy", "busy").deleted_versions == 1


def test_a_new_model_whose_first_job_fails_leaves_no_model(tmp_path):
    config = settings(tmp_path, limits={"max_models": 2})
    with running(config) as srv, HagilClient(f"127.0.0.1:{srv.port}", retry=NO_RETRY) as client:
        client.add_class({"a": hands("a"), "b": hands("b")}, model_id="one")
        for attempt in range(3):  # each would count against max_models if it stayed
            junk = pb.AddClassRequest(model_id=f"broken{attempt}")
            junk.classes.add(name="x").images.add(data=b"not an image at all", name="x.jpg")
            with pytest.raises(grpc.RpcError):
                list(client.stub.AddClass(junk, timeout=60))
            deadline = time.monotonic() + 10
            while f"broken{attempt}" in srv.manager.cache.slots() and time.monotonic() < deadline:
                time.sleep(0.02)
            assert f"broken{attempt}" not in {m.model_id for m in client.list_models()}
        assert client.add_class({"c": hands("c")}, model_id="two").version == 1  # a place was left


def _learner_versions(reg: ModelRegistry, model_id: str, seed: int) -> np.ndarray:
    """Commit two versions of ``model_id`` learnt from synthetic hands; returns those hands."""
    data = synthetic_gestures(3, 10, seed=seed)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    learner.learn({"g0": data["g0"], "g1": data["g1"]})
    reg.commit(model_id, VersionMeta(class_names=list(learner.class_names)), {LEARNER: learner.to_bytes()})
    learner.learn({"g2": data["g2"]})
    reg.commit(model_id, VersionMeta(class_names=list(learner.class_names)), {LEARNER: learner.to_bytes()})
    return np.concatenate([data[c] for c in ("g0", "g1", "g2")])


_KILLED = """
import sys
from hagil_service.registry import ModelRegistry
ModelRegistry.open(sys.argv[1]).delete_model("m")
"""


@pytest.mark.parametrize(
    ("point", "model_gone"), [("delete.after_journal", False), ("delete.after_catalogue", True)]
)
def test_a_deletion_killed_midway_is_consistent_and_finished_by_the_next_start(tmp_path, point, model_gone):
    data = tmp_path / "data"
    reg = ModelRegistry.open(data)
    rows = _learner_versions(reg, "m", seed=1)
    other = _learner_versions(reg, "other", seed=2)
    reg.close()
    assert found(files_bytes(data), rows) > 0
    env = {**os.environ, "HAGIL_FAULTS": f"{point}=sleep:120"}
    proc = subprocess.Popen([sys.executable, "-c", _KILLED, str(data)], stderr=subprocess.PIPE, env=env)
    assert proc.stderr is not None
    line = proc.stderr.readline().decode()  # blocks until the fault point is reached
    assert f"hagil-fault: {point}" in line, line
    proc.send_signal(signal.SIGKILL)
    proc.wait(30)
    proc.stderr.close()

    reg = ModelRegistry.open(data)
    try:
        assert (reg.catalogue.get_model("m") is None) == model_gone  # one transaction: all or nothing
        if not model_gone:  # intact: every version still loads
            for v in reg.list_versions("m"):
                IncrementalLearner.from_bytes(reg.read_artifact(v, LEARNER))
        assert list((data / "blobs" / ".deleting").glob("*.json"))  # the journal says what to finish
        reg.finish_model_deletions()  # what the next start (ModelManager.start) does
        assert not list((data / "blobs" / ".deleting").glob("*"))
        left = files_bytes(data)
        assert (found(left, rows) == 0) == model_gone
        assert found(left, other) > 0
        for v in reg.list_versions("other"):
            IncrementalLearner.from_bytes(reg.read_artifact(v, LEARNER))
        if not model_gone:  # asking again deletes it
            assert reg.delete_model("m").deleted_versions == 2
            assert found(files_bytes(data), rows) == 0
    finally:
        reg.close()


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def two_registries(request, tmp_path):
    if request.param == "sqlite":
        regs = [ModelRegistry.open(tmp_path / "data") for _ in range(2)]
    else:
        url = request.getfixturevalue("postgres_url")
        regs = [ModelRegistry.connect(url) for _ in range(2)]
    yield request.param, regs
    for reg in regs:
        reg.close()


def test_a_replica_stops_serving_a_model_another_deleted(two_registries):
    from hagil_service.config import load_settings
    from hagil_service.serving.cache import VersionCache
    from hagil_service.serving.replication import RegistryFollower

    kind, (reg_a, reg_b) = two_registries
    _learner_versions(reg_a, "m", seed=3)
    cache = VersionCache(load_settings(None), reg_a)
    cache.load_all()
    # PostgreSQL: the notification must do it (re-check every 30 s); SQLite: the re-check
    follower = RegistryFollower(cache, reg_a, 30.0 if kind == "postgres" else 0.1)
    follower.start()
    try:
        assert cache.serving("m").version == 2 and cache.serving("m", 1).version == 1
        report = reg_b.delete_model("m")
        assert report.deleted_versions == 2
        if kind == "postgres":
            assert report.deleted_blobs >= 2 and not reg_b.catalogue.referenced_blobs()
        deadline = time.monotonic() + 10
        while "m" in cache.slots() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert "m" not in cache.slots(), "the replica still serves a model deleted elsewhere"
        from hagil_service.common.errors import NotFoundError as CoreNotFound

        with pytest.raises(CoreNotFound):
            cache.serving("m")
    finally:
        follower.close()
