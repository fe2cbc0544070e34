"""The points where the ModelManager tells observers what happened (metrics, Rerun, logs).

The manager holds one ``ServiceObserver`` (a no-op by default) and calls it after the work is done,
on the calling thread: implementations must return quickly and never raise into the request (the
group below logs and swallows their errors). Version changes go through
``ModelManager.add_listener``, which already exists for this purpose.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import numpy as np

    from hagil_service.api.evaluation import EvaluationResult
    from hagil_service.api.types import ImageData, PredictResult

log = logging.getLogger("hagil.observability")


class ServiceObserver:
    """Does nothing; subclasses override what they need."""

    def predicted(
        self,
        result: PredictResult,
        images: Sequence[ImageData] = (),
        landmarks: np.ndarray | None = None,
    ) -> None:
        """A Predict (or one StreamPredict frame) was answered; ``images`` or ``landmarks`` were its input."""

    def scored(self, feature_seconds: float, inference_seconds: float) -> None:
        """One batch of hands went through the learner (rows of concurrent calls together):
        how long its feature computation and its inference took."""

    def evaluated(self, result: EvaluationResult, tasks: Sequence[Sequence[str]]) -> None:
        """An Evaluate finished; ``tasks`` are the class names of each task of the evaluated version."""

    def job_started(self, model_id: str) -> None:
        """An AddClass job left the queue and started (extraction, training, evaluation, commit)."""

    def job_finished(self, model_id: str, outcome: str, seconds: float) -> None:
        """A started job ended: ``outcome`` is "succeeded" or "failed"; ``seconds`` since it started."""

    def class_operation(self, model_id: str, operation: str, outcome: str, seconds: float) -> None:
        """A lifecycle job (update, remove, rename, merge, erase) ended: "committed", "validated",
        "refused" (the forgetting gate) or "failed"."""


def _fan_out(hook: str) -> Any:
    """The ``ObserverGroup`` method of ``hook``: its arguments passed on, as they came, to each observer
    (so the signature, its defaults and docstring stay ``ServiceObserver``'s alone)."""

    def call(self: ObserverGroup, *args: Any, **kwargs: Any) -> None:
        self._each(hook, *args, **kwargs)

    call.__name__ = hook
    call.__qualname__ = f"ObserverGroup.{hook}"
    call.__doc__ = getattr(ServiceObserver, hook).__doc__
    return call


class ObserverGroup(ServiceObserver):
    """Fans each call out to several observers; one that raises is logged and the rest still run."""

    def __init__(self, observers: Sequence[ServiceObserver] = ()) -> None:
        self.observers = list(observers)

    def add(self, observer: ServiceObserver) -> None:
        self.observers.append(observer)

    def _each(self, hook: str, *args: Any, **kwargs: Any) -> None:
        """``hook(*args, **kwargs)`` of every observer; one that raises is logged and the rest still run."""
        for o in self.observers:
            try:
                getattr(o, hook)(*args, **kwargs)
            except Exception:
                log.exception("observer %s failed in %s()", type(o).__name__, hook)

    predicted = _fan_out("predicted")
    scored = _fan_out("scored")
    evaluated = _fan_out("evaluated")
    job_started = _fan_out("job_started")
    job_finished = _fan_out("job_finished")
    class_operation = _fan_out("class_operation")
