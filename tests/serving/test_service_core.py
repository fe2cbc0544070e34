"""ModelManager without the transport: queues, atomic swap, conflicts, errors, streams, restarts.

Training runs inline (thread isolation) on real Massey landmarks; a gated executor holds a job in
its "training" state so that the tests can act while it trains, deterministically.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from hardening_helpers import GatedExecutor, epochs
from hardening_helpers import settings as server_settings
from service_helpers import landmarks, requires_landmarks

from hagil_service.api.types import AddClassSpec, SampleSet
from hagil_service.common.errors import (
    AlreadyExistsError,
    FailedPreconditionError,
    InvalidInputError,
    NotFoundError,
    ResourceExhaustedError,
)
from hagil_service.registry import VersionConflictError
from hagil_service.server.manager import ModelManager
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.limits.limits import check_rows
from hagil_service.serving.models import CombiningPredictor
from hagil_service.training.workers import InlineExecutor

pytestmark = requires_landmarks


def settings(tmp_path, **limits):
    return server_settings(tmp_path, model_defaults=epochs(8, 4), limits=limits)


@pytest.fixture
def gated():
    ex = GatedExecutor()
    yield ex
    ex.gate.set()


@pytest.fixture
def manager(tmp_path, gated):
    m = ModelManager(settings(tmp_path, max_queue_per_model=2), executor=gated)
    m.start()
    yield m
    gated.gate.set()
    m.shutdown(5)


def spec(*classes: str, model: str = "default", **kw) -> AddClassSpec:
    return AddClassSpec(model, [SampleSet(c, landmarks=landmarks(c)) for c in classes], **kw)


def teach(m: ModelManager, gated: GatedExecutor, *classes: str, **kw):
    gated.gate.set()
    return m.submit_add_class(spec(*classes, **kw)).wait(60)


def test_jobs_of_one_model_queue_in_order_with_positions(manager, gated):
    first = manager.submit_add_class(spec("a", "b", "l"))
    second = manager.submit_add_class(spec("y"))
    assert gated.entered.wait(10)
    with pytest.raises(ResourceExhaustedError, match="2 AddClass jobs are already queued"):
        manager.submit_add_class(spec("c"))
    gated.gate.set()
    v1, v2 = first.wait(60), second.wait(60)
    assert (v1.version, v2.version) == (1, 2)
    assert v2.class_names == ["a", "b", "l", "y"] and v2.new_classes == ["y"] and v2.parent_version == 1
    assert v2.tasks == [["a", "b", "l"], ["y"]]


def test_progress_stream_reports_queue_place_then_stages(manager, gated):
    first = manager.submit_add_class(spec("a", "b", "l"))
    second = manager.submit_add_class(spec("y"))
    assert gated.entered.wait(10)
    gated.gate.set()
    stages = [(e.stage, e.queue_position) for e in second.events()]
    assert stages[0] == ("queued", 1)  # one job ahead
    assert ("queued", 0) in stages  # moved up when the first one finished
    names = [s for s, _ in stages]
    assert names.index("training") < names.index("evaluating") < names.index("committed") == len(names) - 1
    epochs = [e for e in first.events() if e.stage == "training" and e.epochs]
    seen = [e.epoch for e in epochs]  # epochs_first = 8; reports between are throttled in time
    assert seen[0] == 1 and seen[-1] == 8 and seen == sorted(set(seen))


def test_a_job_says_when_it_waits_for_a_free_training_worker(manager, gated, monkeypatch):
    monkeypatch.setattr(gated, "available", lambda: False)  # every worker busy with other models
    gated.gate.set()
    job = manager.submit_add_class(spec("a", "b"))
    messages = [e.message for e in job.events() if e.stage == "training" and not e.epochs]
    assert messages == ["waiting for a free training worker"]
    assert job.record is not None  # it still trained and committed once a worker was free


def test_class_names_are_checked(manager, gated):
    teach(manager, gated, "a", "b")
    with pytest.raises(AlreadyExistsError, match="already has class 'a'"):
        manager.submit_add_class(spec("a"))
    gated.gate.clear()
    manager.submit_add_class(spec("l"))
    with pytest.raises(AlreadyExistsError, match="already being taught"):
        manager.submit_add_class(spec("l"))
    gated.gate.set()
    with pytest.raises(InvalidInputError, match="appears twice"):
        manager.submit_add_class(AddClassSpec("default", [SampleSet("y", landmarks=landmarks("y"))] * 2))
    with pytest.raises(InvalidInputError, match="has no images and no landmarks"):
        manager.submit_add_class(AddClassSpec("default", [SampleSet("y")]))
    with pytest.raises(InvalidInputError, match="class 'y': landmarks must have shape"):
        manager.submit_add_class(AddClassSpec("default", [SampleSet("y", landmarks=np.zeros((3, 20, 2)))]))
    with pytest.raises(InvalidInputError, match="surrounding spaces"):
        manager.submit_add_class(AddClassSpec("default", [SampleSet(" y", landmarks=landmarks("y"))]))
    with pytest.raises(InvalidInputError, match="bad model id"):
        manager.submit_add_class(spec("y", model="no/slash"))


def test_predict_keeps_the_old_version_while_training_then_swaps(manager, gated):
    v1 = teach(manager, gated, "a", "b", "l")
    gated.gate.clear()
    gated.entered.clear()
    job = manager.submit_add_class(spec("y"))
    assert gated.entered.wait(10)  # the job is training now
    probe = landmarks("y", (5,), 4)
    during = manager.predict_landmarks("default", probe)
    assert during.model_version == v1.version and all(h.label in "abl" for h in during.hands)
    held = manager.serving("default")  # a call that started on version 1 ...
    gated.gate.set()
    v2 = job.wait(60)
    after = manager.predict_landmarks("default", probe)
    assert after.model_version == v2.version == 2
    assert sum(h.label == "y" for h in after.hands) >= 3
    assert held.version == 1 and held.scores(probe).shape == (4, 3)  # ... finishes on version 1


def test_rollback_while_training_aborts_that_commit(manager, gated):
    teach(manager, gated, "a", "b")
    teach(manager, gated, "l")
    gated.gate.clear()
    gated.entered.clear()
    job = manager.submit_add_class(spec("y"))
    assert gated.entered.wait(10)
    rb = manager.rollback("default", 1)
    assert rb.version == 3 and rb.class_names == ["a", "b"]
    gated.gate.set()
    with pytest.raises(VersionConflictError, match="changed meanwhile"):
        job.wait(60)
    assert manager.current_version("default") == 3
    assert [v.version for v in manager.list_versions("default")] == [1, 2, 3]


def test_a_queued_job_can_be_cancelled(manager, gated):
    first = manager.submit_add_class(spec("a", "b"))
    second = manager.submit_add_class(spec("l"))
    assert gated.entered.wait(10)
    assert second.cancel() and not first.cancel()  # the running one cannot be
    gated.gate.set()
    first.wait(60)
    with pytest.raises(UnavailableError, match="cancelled"):
        second.wait(10)
    assert [v.version for v in manager.list_versions("default")] == [1]


def test_errors_name_the_problem(manager, gated):
    lm = landmarks("a", (5,), 2)
    with pytest.raises(NotFoundError, match="model 'robot' does not exist"):
        manager.predict_landmarks("robot", lm)
    with pytest.raises(FailedPreconditionError, match="has not learned any class yet"):
        manager.predict_landmarks("default", lm)
    teach(manager, gated, "a", "b")
    bad = lm.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(InvalidInputError, match="NaN"):
        manager.predict_landmarks("default", bad)
    with pytest.raises(NotFoundError, match="no version 4"):
        manager.predict_landmarks("default", lm, version=4)
    with pytest.raises(InvalidInputError, match="labels not in version 1"):
        manager.evaluate("default", [SampleSet("zz", landmarks=lm)])
    with pytest.raises(ResourceExhaustedError, match="limit is"):
        check_rows(manager.settings.limits, 10**9)


def test_new_model_from_an_existing_one(manager, gated):
    teach(manager, gated, "a", "b", "l")
    child = teach(manager, gated, "y", model="robot", base_model_id="default")
    assert child.model_id == "robot" and child.version == 1
    assert child.class_names == ["a", "b", "l", "y"] and child.parent_model_id == "default"
    assert child.parent_version == 1
    assert manager.current_version("default") == 1  # the base is untouched
    with pytest.raises(InvalidInputError, match="only applies to a new model"):
        manager.submit_add_class(spec("c", model="robot", base_model_id="default"))


def test_held_out_accuracy_covers_old_and_new_classes(manager, gated):
    teach(manager, gated, "a", "b", "l")
    v2 = teach(manager, gated, "y")
    acc = v2.accuracy
    assert set(acc.per_class) == {"a", "b", "l", "y"}
    assert acc.samples == 12  # 3 of 15 held out per class, classes of version 1 kept
    assert acc.new_classes is not None and acc.old_classes is not None and acc.overall is not None
    assert v2.extra["holdout_per_class"] == {"y": 3} and v2.train_samples >= 12


def test_evaluate_reports_classes_confusion_and_tasks(manager, gated):
    teach(manager, gated, "a", "b", "l")
    teach(manager, gated, "y")
    result = manager.evaluate("default", [SampleSet(c, landmarks=landmarks(c, (5,), 10)) for c in "ably"])
    assert result.samples == 40 and result.accuracy >= 0.75
    assert [c.label for c in result.per_class] == ["a", "b", "l", "y"]
    assert result.confusion.shape == (4, 4) and result.confusion.sum() == 40
    assert np.trace(result.confusion) == result.correct
    assert [t.classes for t in result.per_task] == [["a", "b", "l"], ["y"]]


def test_restart_serves_the_same_versions(tmp_path, gated):
    m = ModelManager(settings(tmp_path), executor=gated)
    m.start()
    teach(m, gated, "a", "b", "l")
    teach(m, gated, "y")
    m.rollback("default", 1)
    probe = landmarks("l", (3,), 5)
    before = m.predict_landmarks("default", probe).scores
    m.shutdown(5)
    again = ModelManager(settings(tmp_path), executor=InlineExecutor())
    again.start()
    result = again.predict_landmarks("default", probe)
    assert result.model_version == 3
    np.testing.assert_array_equal(result.scores, before)
    again.shutdown(5)


def test_stream_smooths_over_the_last_frames(manager, gated):
    teach(manager, gated, "a", "b", "l")
    stream = manager.open_stream("default", smoothing_window=3)
    frames = [landmarks("a", (5,), 1)] * 3 + [landmarks("b", (5,), 1)] * 3
    labels = [
        (r.hands[0].raw_label, r.hands[0].label, r.hands[0].smoothed_frames)
        for r in (stream.process(landmarks=f) for f in frames)
    ]
    assert [raw for raw, _, _ in labels] == ["a"] * 3 + ["b"] * 3
    assert [n for _, _, n in labels] == [1, 2, 3, 3, 3, 3]
    assert labels[3][1] == "a" and labels[5][1] == "b"  # the smoothed label lags one switch
    with pytest.raises(InvalidInputError, match="not after the previous frame"):
        stream.process(landmarks=frames[0], timestamp_ms=1)
    stream.close()


def test_combining_predictor_batches_concurrent_calls():
    batches: list[int] = []

    def fn(x: np.ndarray) -> np.ndarray:
        if (x < 0).any():
            raise InvalidInputError("negative")
        batches.append(len(x))
        time.sleep(0.002)
        return x * 2

    pred = CombiningPredictor(fn, max_batch=64)
    errors: list[Exception] = []

    def worker(seed: int) -> None:
        rng = np.random.default_rng(seed)
        for i in range(40):
            x = rng.random((int(rng.integers(1, 4)), 2))
            if seed == 0 and i % 10 == 0:
                with pytest.raises(InvalidInputError):
                    pred(-x)
                continue
            try:
                np.testing.assert_array_equal(pred(x), x * 2)
            except Exception as exc:  # pragma: no cover - reported below
                errors.append(exc)

    threads = [threading.Thread(target=worker, args=(s,)) for s in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors
    assert max(batches) > 3  # calls were combined
    assert max(batches) <= 64


def test_shutdown_drops_queued_jobs_as_unavailable(tmp_path, gated):
    m = ModelManager(settings(tmp_path), executor=gated)
    m.start()
    running = m.submit_add_class(spec("a", "b"))
    queued = m.submit_add_class(spec("l"))
    assert gated.entered.wait(10)
    threading.Timer(0.3, gated.gate.set).start()
    m.shutdown(10)
    assert running.wait(10).version == 1  # finished within the grace
    with pytest.raises(UnavailableError, match="shutting down"):
        queued.wait(1)
    with pytest.raises(UnavailableError, match="shutting down"):
        m.submit_add_class(spec("y"))


def test_top_k_is_the_same_for_few_and_many_rows_and_ties_keep_the_class_order(manager, gated):
    teach(manager, gated, "a", "b", "c")
    loaded = manager.serving("default", 0)
    names = loaded.class_names
    rows = np.array([[0.2, 0.5, 0.3], [0.4, 0.2, 0.4], [1 / 3, 1 / 3, 1 / 3]], np.float32)
    few = loaded.top_k(rows, 2)  # Python's sort
    many = loaded.top_k(np.tile(rows, (20, 1)), 2)[:3]  # NumPy's argsort (over SMALL_BATCH rows)
    assert [t.labels for t in few] == [t.labels for t in many]
    assert [t.scores for t in few] == [t.scores for t in many]
    assert few[0].labels == [names[1], names[2]] and few[0].scores == [
        float(np.float32(0.5)),
        float(np.float32(0.3)),
    ]
    assert few[1].labels == [names[0], names[2]]  # a tie: the earlier class first
    assert few[2].labels == [names[0], names[1]]
    assert all(isinstance(s, float) for t in few + many for s in t.scores)
    assert [len(t.labels) for t in loaded.top_k(rows, 10)] == [3, 3, 3]  # k past the classes


def test_a_model_committed_by_another_process_is_served_before_its_watcher_reports_it(tmp_path):
    """Workers and replicas: a client that taught through one asks the other at once."""
    a = ModelManager(settings(tmp_path), executor=InlineExecutor())
    b = ModelManager(settings(tmp_path), executor=InlineExecutor())
    a.start()
    b.start()
    b.follower.close()  # no watcher: only the registry look-up of a miss can find it
    try:
        first = a.submit_add_class(spec("a", "b", model="fleet")).wait(60)
        hand = landmarks("a", (3,), 1)
        assert b.predict_landmarks("fleet", hand).model_version == first.version  # unseen model
        b.cache.slot("fleet-2", create=True)  # known here, no version yet (the watcher saw the row)
        second = a.submit_add_class(spec("a", "b", model="fleet-2")).wait(60)
        assert b.predict_landmarks("fleet-2", hand).model_version == second.version
        with pytest.raises(NotFoundError):
            b.predict_landmarks("nobody-taught-this", hand)
        assert "nobody-taught-this" not in b.cache.slots()  # the look-up leaves no phantom slot
    finally:
        a.shutdown(5)
        b.shutdown(5)
