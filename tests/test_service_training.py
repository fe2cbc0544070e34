"""Training worker processes: progress streams back, errors keep their type, a dead worker fails
only its own job and is replaced, and closing stops a job that runs past the grace period."""

from __future__ import annotations

import os
import signal
import threading

import pytest
from service_helpers import landmarks, requires_landmarks

from hagil_service.errors import InvalidInputError
from hagil_service.learner import IncrementalLearner
from hagil_service.service.errors import AbortedError, UnavailableError
from hagil_service.service.training import ProcessExecutor, TrainRequest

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
    result = executor.train(request(3), progress=lambda e, n, loss: seen.append((e, n)))
    assert seen == [(1, 3), (2, 3), (3, 3)]
    learner = IncrementalLearner.from_bytes(result.learner)
    assert learner.class_names == ["a", "b"] and result.report["epochs"] == 3
    assert executor._all[0].process.pid != os.getpid()
    bad = TrainRequest(None, {"strategy_params": {"epochs_first": 3}}, {"a": landmarks("a", limit=1)})
    with pytest.raises(InvalidInputError, match="at least two samples"):
        executor.train(bad)


def test_a_killed_worker_aborts_its_job_and_is_replaced(executor):
    started = threading.Event()
    outcome: dict[str, BaseException] = {}

    def run() -> None:
        try:
            executor.train(request(100_000), progress=lambda *a: started.set())
        except BaseException as exc:
            outcome["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    assert started.wait(60)
    os.kill(executor._all[0].process.pid, signal.SIGKILL)
    thread.join(30)
    assert isinstance(outcome.get("error"), AbortedError)
    assert "died" in str(outcome["error"]) and "nothing was committed" in str(outcome["error"])
    assert executor.train(request(2)).report["epochs"] == 2  # a fresh worker took over


def test_close_stops_a_job_that_runs_past_the_grace(executor):
    started = threading.Event()
    outcome: dict[str, BaseException] = {}

    def run() -> None:
        try:
            executor.train(request(100_000), progress=lambda *a: started.set())
        except BaseException as exc:
            outcome["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    assert started.wait(60)
    executor.close(0.5)
    thread.join(30)
    assert isinstance(outcome.get("error"), UnavailableError)
    with pytest.raises(UnavailableError, match="shutting down"):
        executor.train(request(2))
