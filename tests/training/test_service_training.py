"""Training worker processes: progress streams back, errors keep their type, a dead worker fails
only its own job and is replaced, and closing stops a job that runs past the grace period."""

from __future__ import annotations

import os
import signal
import threading
from typing import Any

import numpy as np
import pytest
from polling import started_in_thread
from service_helpers import landmarks, requires_landmarks

from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.serving.errors import AbortedError, UnavailableError
from hagil_service.training.workers import ProcessExecutor, TrainRequest

pytestmark = requires_landmarks


def request(epochs: int, classes: tuple[str, ...] = ("a", "b")) -> TrainRequest:
    return TrainRequest(
        None, {"strategy_params": {"epochs_first": epochs}}, {c: landmarks(c, limit=10) for c in classes}
    )


@pytest.fixture(scope="module")
def executor():
    """One pool for the module (spawning a worker costs seconds); the last test closes it."""
    ex = ProcessExecutor(workers=1, torch_threads=1, nice=0)
    ex.start()
    yield ex
    ex.close(0)


def test_trains_in_a_worker_with_progress_and_typed_errors(executor):
    seen = []
    busy = []
    assert executor.available()  # its one worker is idle
    result = executor.train(
        request(3), progress=lambda e, n, loss: (seen.append((e, n)), busy.append(executor.available()))
    )
    assert busy and not any(busy)  # while it trains, a second job would wait
    assert executor.available()
    assert seen[0] == (1, 3) and seen[-1] == (3, 3)  # epochs between are throttled in time
    learner = IncrementalLearner.from_bytes(result.learner)
    assert learner.class_names == ["a", "b"] and result.report["epochs"] == 3
    assert executor._all[0].process.pid != os.getpid()
    bad = TrainRequest(None, {"strategy_params": {"epochs_first": 3}}, {"a": landmarks("a", limit=1)})
    with pytest.raises(InvalidInputError, match="at least two samples"):
        executor.train(bad)


def _endless_job(executor: ProcessExecutor) -> tuple[threading.Thread, dict[str, Any]]:
    """A job that would train for ever, started in a thread and now training; the dict gets the
    error it ends with (``"error"``)."""
    return started_in_thread(lambda began: executor.train(request(100_000), progress=lambda *a: began()))


def test_a_killed_worker_aborts_its_job_and_is_replaced(executor):
    thread, outcome = _endless_job(executor)
    os.kill(executor._all[0].process.pid, signal.SIGKILL)
    thread.join(30)
    assert isinstance(outcome.get("error"), AbortedError)
    assert "died" in str(outcome["error"]) and "nothing was committed" in str(outcome["error"])
    assert executor.train(request(2)).report["epochs"] == 2  # a fresh worker took over


def test_close_stops_a_job_that_runs_past_the_grace(executor):
    thread, outcome = _endless_job(executor)
    executor.close(0.5)
    thread.join(30)
    assert isinstance(outcome.get("error"), UnavailableError)
    with pytest.raises(UnavailableError, match="shutting down"):
        executor.train(request(2))


def test_progress_is_throttled_but_keeps_first_and_last_epoch(monkeypatch):
    from hagil_service.training import workers as training

    clock = iter(np.arange(0, 100, 0.03))  # an epoch every 30 ms
    monkeypatch.setattr(training.time, "monotonic", lambda: float(next(clock)))
    got: list[int] = []
    report = training.throttled(lambda e, n, loss: got.append(e), interval=0.1)
    assert report is not None and training.throttled(None) is None
    for epoch in range(1, 21):
        report(epoch, 20, 0.5)
    assert got[0] == 1 and got[-1] == 20
    assert 5 <= len(got) <= 9  # about one in four of the 20 epochs, 0.6 s at 0.1 s intervals
    assert got == sorted(set(got))


def test_workers_run_at_idle_priority_pinned_to_the_training_cpus():
    from hagil_service.training.workers import training_cpus

    allowed = sorted(os.sched_getaffinity(0))
    auto = training_cpus("auto")
    if len(allowed) > 1:
        assert auto == set(allowed[len(allowed) // 2 :]) and set(allowed) - auto  # serving keeps a CPU
    else:
        assert auto is None
    assert training_cpus("none") is None and training_cpus([allowed[0], 10_000]) == {allowed[0]}
    with pytest.raises(ValueError, match="auto"):
        training_cpus("all")
    ex = ProcessExecutor(workers=1, torch_threads=1, nice=5, idle=True, cpus={allowed[-1]})
    ex.start()
    try:
        assert ex.train(request(1)).report["epochs"] == 1
        pid = ex._all[0].process.pid
        assert os.sched_getscheduler(pid) == os.SCHED_IDLE
        assert os.sched_getaffinity(pid) == {allowed[-1]}
        assert os.getpriority(os.PRIO_PROCESS, pid) >= 5
    finally:
        ex.close(0)
