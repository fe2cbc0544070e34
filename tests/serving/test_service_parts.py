"""The parts behind ModelManager, each on its own: version cache, job runner, decoding, state.

Real registry and real training (inline) on Massey landmarks; no transport.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest
from hardening_helpers import settings
from service_helpers import landmarks, requires_landmarks

from hagil_service.api.types import AddClassSpec, ImageData, SampleSet
from hagil_service.common.errors import InvalidInputError, ResourceExhaustedError
from hagil_service.registry import ModelRegistry, VersionRecord
from hagil_service.server.manager import ModelManager
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.input.decoding import decode
from hagil_service.serving.state import LOADING, READY, STOPPING, ServiceState
from hagil_service.training.jobs import Job
from hagil_service.training.runner import JobRunner
from hagil_service.training.workers import InlineExecutor


def spec(*classes: str, model: str = "default") -> AddClassSpec:
    return AddClassSpec(model, [SampleSet(c, landmarks=landmarks(c)) for c in classes])


@requires_landmarks
def test_install_swaps_in_a_version_another_writer_committed(tmp_path):
    """What a watcher of a shared registry does: a second cache over the same registry installs
    the record the first one committed, and tells its listeners."""
    s = settings(tmp_path)
    writer = ModelManager(s, executor=InlineExecutor())
    writer.start()
    try:
        writer.submit_add_class(spec("a", "b")).wait(120)
        reader = VersionCache(s, ModelRegistry.open(s.storage.data_dir))
        reader.load_all()
        assert reader.serving("default").version == 1
        seen: list[tuple[str, int]] = []
        reader.add_listener(lambda model_id, record: seen.append((model_id, record.version)))
        v2 = writer.submit_add_class(spec("l")).wait(120)
        assert reader.serving("default").version == 1  # nothing changes until installed
        loaded = reader.install(reader.registry.get("default", v2.version))  # learner read from disk
        assert reader.serving("default") is loaded
        assert loaded.class_names == ["a", "b", "l"]
        assert seen == [("default", 2)]
        lm = landmarks("l", (3,), 5)
        np.testing.assert_allclose(loaded.scores(lm), writer.serving("default").scores(lm), rtol=1e-5)
    finally:
        writer.shutdown(5)


@requires_landmarks
def test_runner_runs_any_kind_of_work_in_order_and_one_failure_fails_only_its_job(tmp_path):
    s = settings(tmp_path)
    registry = ModelRegistry.open(s.storage.data_dir)
    cache = VersionCache(s, registry)
    runner = JobRunner(s, registry, cache, InlineExecutor())
    runner.start()
    gate = threading.Event()
    ran: list[str] = []
    record = VersionRecord(model_id="m", version=7, created_at=0.0, content_hash="", size_bytes=0)

    def work(name: str, fail: bool = False):
        def run(job: Job) -> VersionRecord:
            assert gate.wait(30)
            ran.append(name)
            if fail:
                raise InvalidInputError(f"{name} refused")
            return record

        return run

    jobs = [Job(AddClassSpec("m", [])) for _ in range(3)]
    runner.admit(jobs[0], work("first"))
    runner.admit(jobs[1], work("second", fail=True))
    runner.admit(jobs[2], work("third"))
    assert runner.pending("m") == 3
    assert [j.id for j in runner.queued("m")] == [j.id for j in jobs]
    gate.set()
    assert jobs[0].wait(30) is record
    with pytest.raises(InvalidInputError, match="second refused"):
        jobs[1].wait(30)
    assert jobs[2].wait(30) is record
    assert ran == ["first", "second", "third"]
    first_events = [e.stage for e in jobs[0].events()]
    assert first_events == ["queued", "committed"]
    runner.shutdown(0)


@requires_landmarks
def test_runner_counts_jobs_and_models_across_the_server(tmp_path):
    s = settings(tmp_path, limits={"max_jobs_per_server": 2, "max_models": 2})
    registry = ModelRegistry.open(s.storage.data_dir)
    runner = JobRunner(s, registry, VersionCache(s, registry), InlineExecutor())
    gate = threading.Event()

    def blocked(job: Job) -> VersionRecord:
        assert gate.wait(30)
        return VersionRecord(model_id=job.model_id, version=1, created_at=0.0, content_hash="", size_bytes=0)

    runner.admit(Job(AddClassSpec("m1", [])), blocked)
    runner.admit(Job(AddClassSpec("m2", [])), blocked)
    with pytest.raises(ResourceExhaustedError, match="already holds 2 models"):
        runner.admit(Job(AddClassSpec("m3", [])), blocked)
    with pytest.raises(ResourceExhaustedError, match="2 AddClass jobs are queued or running"):
        runner.admit(Job(AddClassSpec("m1", [])), blocked)
    assert runner.pending("m3") == 0
    gate.set()
    runner.shutdown(5)


def test_decode_names_the_image_that_is_not_one(tmp_path):
    limits = settings(tmp_path).limits
    with pytest.raises(InvalidInputError, match="image 'hand.jpg'"):
        decode(ImageData(b"not an image", "hand.jpg"), 0, limits)
    with pytest.raises(InvalidInputError, match="image #4"):
        decode(ImageData(b"\xff\xd8\xff junk"), 4, limits)


def test_state_refuses_work_outside_the_states_asked_for():
    state = ServiceState()
    state.value = LOADING
    with pytest.raises(UnavailableError, match="models are still loading"):
        state.require(READY)
    state.value = STOPPING
    state.require(READY, STOPPING)
    with pytest.raises(UnavailableError, match="shutting down"):
        state.require(READY)
    state.value = READY
    assert state.ready
