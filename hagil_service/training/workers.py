"""Where AddClass jobs train: in worker processes (the default) or in the calling thread.

Training runs in separate processes so that serving keeps its CPU and, above all, the GIL: a
training loop in the serving process would hold the GIL for milliseconds at a time and push
Predict's tail latency up. Workers are started once (spawn, so no torch state is forked), run at a
lower CPU priority, and stream per-epoch progress back over a pipe. A worker that dies fails only
its job (nothing is committed) and is replaced.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import time
import traceback
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import asdict, dataclass
from multiprocessing.connection import Connection
from typing import Any

import numpy as np

from hagil_service.common.errors import HagilError
from hagil_service.serving.errors import ERROR_BY_NAME, AbortedError, UnavailableError

log = logging.getLogger("hagil.training")

ProgressFn = Callable[[int, int, float], None]
PROGRESS_INTERVAL_S = 0.1
"""At most this often an epoch is reported (the last always is): a 400-epoch job on a small class
would otherwise send 100+ messages a second that the serving process must relay, and Predict's tail
latency pays for them."""


def throttled(progress: ProgressFn | None, interval: float = PROGRESS_INTERVAL_S) -> ProgressFn | None:
    """``progress`` called for the first and last epoch and at most once per ``interval`` between."""
    if progress is None:
        return None
    last = -float("inf")

    def report(epoch: int, epochs: int, loss: float) -> None:
        nonlocal last
        now = time.monotonic()
        if epoch in (1, epochs) or now - last >= interval:
            last = now
            progress(epoch, epochs, loss)

    return report


@dataclass
class TrainRequest:
    """One task to learn. ``base`` is the learner state to continue from (None: a new learner with
    ``learner_config``)."""

    base: bytes | None
    learner_config: dict[str, Any]
    samples: dict[str, np.ndarray]
    subjects: dict[str, list[str]] | None = None  # per class, one tag per sample
    operation: str = "add"  # or what ``run`` does (e.g. "update"): recorded, not dispatched on
    run: Callable[[Any, str, np.ndarray, ProgressFn | None, list[str] | None], Any] | None = None
    """A class operation on the one sample set (``lifecycle.operations.update_class``); it travels to
    the worker by reference (pickled by name), so training needs no import of lifecycle."""


@dataclass
class TrainResult:
    learner: bytes
    report: dict[str, Any]  # TaskReport fields


def train_task(request: TrainRequest, progress: ProgressFn | None = None) -> TrainResult:
    """Learn one task; runs in a worker process or inline."""
    from hagil_service.learning.learner import IncrementalLearner, LearnerConfig

    if request.base is not None:
        learner = IncrementalLearner.from_bytes(request.base)
    else:
        learner = IncrementalLearner(LearnerConfig.model_validate(request.learner_config))
    if request.run is not None:
        [(name, rows)] = request.samples.items()
        tags = (request.subjects or {}).get(name)
        op = request.run(learner, name, rows, throttled(progress), tags)
        assert op.train is not None
        return TrainResult(learner.to_bytes(), asdict(op.train))
    report = learner.learn(request.samples, progress=throttled(progress), subjects=request.subjects)
    return TrainResult(learner.to_bytes(), asdict(report))


class TrainingExecutor(ABC):
    @abstractmethod
    def train(self, request: TrainRequest, progress: ProgressFn | None = None) -> TrainResult:
        """Train (blocking the caller until done); raises what training raised."""

    def start(self) -> None:  # noqa: B027 - optional hook
        """Get ready (e.g. start worker processes) without blocking."""

    def available(self) -> bool:
        """Whether a job handed over now would start at once (else it waits for a free worker)."""
        return True

    def close(self, timeout: float = 0.0) -> None:  # noqa: B027 - optional hook
        """Let running jobs finish for up to ``timeout`` seconds, then stop them."""


class InlineExecutor(TrainingExecutor):
    """Trains in the calling thread: no isolation, no start-up cost (tests, debugging)."""

    def __init__(self, torch_threads: int | None = None) -> None:
        self._lock = threading.Lock()  # torch's training is not re-entrant across threads

    def train(self, request: TrainRequest, progress: ProgressFn | None = None) -> TrainResult:
        with self._lock:
            return train_task(request, progress)


# ----- worker processes -------------------------------------------------------------------------------
def training_cpus(setting: str | list[int]) -> set[int] | None:
    """CPUs the training workers are pinned to: ``"auto"`` = the upper half of this process's CPUs
    (none when it has one), ``"none"`` = no pinning, or an explicit list."""
    if setting == "none" or not hasattr(os, "sched_getaffinity"):
        return None
    allowed = sorted(os.sched_getaffinity(0))
    if isinstance(setting, str):
        if setting != "auto":
            raise ValueError(f"training cpus must be 'auto', 'none' or a list of CPU ids, got {setting!r}")
        return set(allowed[len(allowed) // 2 :]) if len(allowed) > 1 else None
    chosen = {int(c) for c in setting} & set(allowed)
    return chosen or None


@dataclass(frozen=True)
class WorkerPriority:
    """How a worker process yields the CPU to serving.

    ``idle`` (Linux SCHED_IDLE) lets the kernel preempt it as soon as a serving thread wakes;
    ``cpus`` keeps it on its own CPUs: an unpinned training loop follows serving threads from core
    to core, and measured on 2 cores that doubled Predict's p99 during an AddClass (4.5 vs 2.4 ms).
    """

    nice: int = 10
    idle: bool = False
    cpus: frozenset[int] | None = None

    def apply(self) -> None:
        """Lower the calling process's priority; a setting the OS refuses is skipped."""
        if self.cpus and hasattr(os, "sched_setaffinity"):
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self.cpus)
        if self.nice:
            with contextlib.suppress(OSError):
                os.nice(self.nice)
        if self.idle and hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))


def _worker_main(conn: Connection, torch_threads: int, priority: WorkerPriority) -> None:
    """Body of a worker process: receive TrainRequests, answer progress, then a result or an error."""
    priority.apply()
    import torch

    torch.set_num_threads(torch_threads)
    import hagil_service.learning.learner  # noqa: F401 - pay the import before the first job

    conn.send(("ready", os.getpid()))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        request: TrainRequest = msg

        def progress(epoch: int, epochs: int, loss: float) -> None:
            conn.send(("progress", epoch, epochs, float(loss)))

        try:
            result = train_task(request, progress)
        except Exception as exc:
            conn.send(("error", type(exc).__name__, str(exc), traceback.format_exc()))
        else:
            conn.send(("done", result))


class _Worker:
    def __init__(self, index: int, torch_threads: int, priority: WorkerPriority) -> None:
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.process = ctx.Process(
            target=_worker_main,
            args=(child, torch_threads, priority),
            name=f"hagil-train-{index}",
            daemon=True,
        )
        self.process.start()
        child.close()
        self.ready = False

    def _recv(self, closing: threading.Event) -> tuple[Any, ...]:
        while not self.conn.poll(0.2):
            if not self.process.is_alive():
                raise self._lost(closing)
        try:
            return self.conn.recv()
        except (EOFError, OSError):  # the pipe closed: the process is gone or going
            self.process.join(2)
            raise self._lost(closing) from None

    def _lost(self, closing: threading.Event) -> HagilError:
        if closing.is_set():
            return UnavailableError("server shutting down: training stopped, nothing was committed")
        return AbortedError(
            f"the training worker died (exit code {self.process.exitcode}); nothing was committed, "
            "resend the request"
        )

    def run(
        self, request: TrainRequest, progress: ProgressFn | None, closing: threading.Event
    ) -> TrainResult:
        while not self.ready:
            msg = self._recv(closing)
            self.ready = msg[0] == "ready"
        self.conn.send(request)
        while True:
            msg = self._recv(closing)
            if msg[0] == "progress":
                if progress is not None:
                    progress(msg[1], msg[2], msg[3])
            elif msg[0] == "done":
                return msg[1]
            elif msg[0] == "error":
                _, name, text, tb = msg
                cls = ERROR_BY_NAME.get(name)
                if cls is not None:
                    raise cls(text)
                log.error("training failed in worker %s:\n%s", self.process.pid, tb)
                raise RuntimeError(f"training failed: {name}: {text}")

    def stop(self, timeout: float) -> None:
        with contextlib.suppress(OSError, ValueError):
            self.conn.send(None)
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(5)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(5)
        self.conn.close()


class ProcessExecutor(TrainingExecutor):
    """A pool of ``workers`` persistent worker processes; a job waits for a free one."""

    def __init__(
        self,
        workers: int = 1,
        torch_threads: int = 1,
        nice: int = 10,
        idle: bool = False,
        cpus: set[int] | None = None,
    ) -> None:
        self.size = workers
        self.torch_threads = torch_threads
        self.priority = WorkerPriority(nice, idle, frozenset(cpus) if cpus else None)
        self._idle: queue.Queue[_Worker] = queue.Queue()
        self._all: list[_Worker] = []
        self._lock = threading.Lock()
        self._closing = threading.Event()
        self._count = 0

    def _spawn(self) -> _Worker:
        with self._lock:
            self._count += 1
            worker = _Worker(self._count, self.torch_threads, self.priority)
            self._all.append(worker)
            return worker

    def start(self) -> None:
        for _ in range(self.size):
            self._idle.put(self._spawn())

    def available(self) -> bool:
        return not self._all or not self._idle.empty()

    def train(self, request: TrainRequest, progress: ProgressFn | None = None) -> TrainResult:
        if self._closing.is_set():
            raise UnavailableError("server shutting down: not starting new training")
        if not self._all:
            self.start()
        worker = self._idle.get()
        if self._closing.is_set():
            self._idle.put(worker)
            raise UnavailableError("server shutting down: not starting new training")
        try:
            result = worker.run(request, progress, self._closing)
        except HagilError:
            if not worker.process.is_alive():
                worker = self._replace(worker)
            raise
        finally:
            if worker is not None:
                self._idle.put(worker)
        return result

    def _replace(self, dead: _Worker) -> _Worker:
        with self._lock:
            self._all.remove(dead)
        dead.stop(0)
        if self._closing.is_set():
            return dead
        log.warning("training worker %s died; starting a new one", dead.process.pid)
        return self._spawn()

    def close(self, timeout: float = 0.0) -> None:
        """Idle workers stop at once; busy ones get up to ``timeout`` seconds to finish their job."""
        self._closing.set()
        deadline = time.monotonic() + timeout
        with self._lock:
            workers = list(self._all)
        for _ in workers:
            try:
                w = self._idle.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                break
            w.stop(2)
        for w in workers:  # busy past the deadline: stop them (their jobs fail as UNAVAILABLE)
            if w.process.is_alive():
                w.stop(0)


def make_executor(
    isolation: str,
    workers: int,
    torch_threads: int,
    nice: int,
    idle: bool = False,
    cpus: str | list[int] = "none",
) -> TrainingExecutor:
    if isolation == "thread":
        return InlineExecutor(torch_threads)
    return ProcessExecutor(workers, torch_threads, nice, idle, training_cpus(cpus))
