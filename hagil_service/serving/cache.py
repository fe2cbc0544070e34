"""The version cache: which version of each model answers calls, and a few pinned older ones.

It owns the per-model slots (current version, why it is broken, pinned versions, the model lock)
and the only ways a current version changes: ``load_all`` at start-up, ``install`` after a commit
or a rollback, and, later, a watcher that follows a shared registry (it calls ``install`` with the
record another replica committed; ``install`` loads the learner itself when not given one).

Concurrency: ``slot.current`` is replaced, never mutated; a call reads it once and keeps that
version to its end. ``slot.lock`` (re-entrant) is the model lock: commit + swap, rollback and the
job queue's changes hold it, so a rollback cannot fall between a commit and its swap. The slot
table's own lock comes after the model lock and the job runner's (service/locks.py has the order).
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable

from hagil_service.common.errors import FailedPreconditionError, HagilError, NotFoundError
from hagil_service.config import HagilSettings
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.observability.hooks import ServiceObserver
from hagil_service.registry import ModelRegistry, VersionRecord, validate_model_id
from hagil_service.registry.registry import LEARNER
from hagil_service.serving.locks import CACHE, MODEL, RankedLock
from hagil_service.serving.models import LoadedVersion

log = logging.getLogger("hagil.service")

DEFAULT_MODEL = "default"
VersionListener = Callable[[str, VersionRecord], None]
MAX_MISSES = 10_000  # remembered misses (unknown ids are the caller's choice: bounded)


class ModelSlot:
    """A model's serving state: its current version, why it is broken, and a few pinned versions."""

    def __init__(self, model_id: str) -> None:
        self.model_id = model_id
        # the model lock: commit + swap, rollback, queue changes (first in service/locks.py's order)
        self.lock = RankedLock(MODEL, f"model {model_id}", reentrant=True)
        self.current: LoadedVersion | None = None
        self.broken: str = ""  # why the current version could not be loaded at start-up
        self.pinned: OrderedDict[int, LoadedVersion] = OrderedDict()
        self.rewrites = 0  # older versions dropped (``drop_older``): a load begun before is not pinned


class VersionCache:
    def __init__(self, settings: HagilSettings, registry: ModelRegistry) -> None:
        self.settings = settings
        self.registry = registry
        self._slots: dict[str, ModelSlot] = {}
        self._lock = RankedLock(CACHE, "slot table")  # a leaf: nothing is called while it is held
        self._listeners: list[VersionListener] = []
        self.observer: ServiceObserver = ServiceObserver()  # set by the manager's ``observer``
        # Loads the registry's current version of a model now (the manager sets the follower's):
        # another process may have committed it a moment before its watcher tells this one.
        self.catch_up: Callable[[str], object] | None = None
        # Models the registry did not have (or had no version of) a moment ago, until when: a
        # flood of Predicts for an unknown id makes one registry query per ``negative_cache_seconds``,
        # not one per call. A version installed here (a commit, the watcher) forgets the miss.
        self._misses: OrderedDict[str, float] = OrderedDict()
        self.miss_seconds = settings.registry.negative_cache_seconds

    # ----- slots -----------------------------------------------------------------------------------
    def declared(self, model_id: str) -> bool:
        """A model the config names (it exists before it has learned anything)."""
        return model_id == DEFAULT_MODEL or model_id in self.settings.models

    def slot(self, model_id: str, create: bool = False) -> ModelSlot:
        """The model's slot; NOT_FOUND unless it exists, is declared, or ``create``."""
        validate_model_id(model_id)
        with self._lock:
            slot = self._slots.get(model_id)
            if slot is None:
                if not (create or self.declared(model_id)):
                    # No list of ids: the caller's token may not see them (ListModels filters by scope).
                    raise NotFoundError(
                        f"model {model_id!r} does not exist (ListModels names the models you may use)"
                    )
                slot = self._slots[model_id] = ModelSlot(model_id)
            return slot

    def forget_if_empty(self, slot: ModelSlot, has_jobs: Callable[[], bool]) -> None:
        """Drop ``slot`` when a refused AddClass created it and nothing uses it, so no phantom
        model stays listed (and slows every lookup) after a refusal. ``has_jobs`` (it takes the
        runner's lock) is asked before the slot table's lock, never under it."""
        with slot.lock:
            if slot.current is not None or slot.broken or has_jobs() or self.declared(slot.model_id):
                return
            with self._lock:
                if self._slots.get(slot.model_id) is slot:
                    del self._slots[slot.model_id]

    def drop(self, model_id: str) -> bool:
        """Forget the model entirely (it was deleted from the registry); True if it was held."""
        with self._lock:
            return self._slots.pop(model_id, None) is not None

    def slots(self) -> dict[str, ModelSlot]:
        """A snapshot of the slot table."""
        with self._lock:
            return dict(self._slots)

    def current(self, model_id: str) -> LoadedVersion | None:
        return self.slot(model_id).current

    def _caught_up(self, model_id: str) -> bool:
        if self.catch_up is None:
            return False
        now = time.monotonic()
        with self._lock:
            if self._misses.get(model_id, 0.0) > now:  # asked a moment ago: the registry had none
                return model_id in self._slots
        try:
            self.catch_up(model_id)
        except HagilError as exc:  # the registry is unreachable: answer as before the look-up
            log.warning("model %s: registry look-up failed: %s", model_id, exc)
            return False
        with self._lock:
            slot = self._slots.get(model_id)
            if (slot is None or slot.current is None) and self.miss_seconds > 0:
                self._misses[model_id] = now + self.miss_seconds
                self._misses.move_to_end(model_id)
                while len(self._misses) > MAX_MISSES:
                    self._misses.popitem(last=False)
            return slot is not None

    # ----- loading ---------------------------------------------------------------------------------
    def load(self, record: VersionRecord) -> LoadedVersion:
        learner = IncrementalLearner.from_bytes(self.registry.read_artifact(record, LEARNER))
        return self.wrap(record, learner)

    def wrap(self, record: VersionRecord, learner: IncrementalLearner) -> LoadedVersion:
        return LoadedVersion(record, learner, self.settings.prediction.max_batch, self._scored)

    def _scored(self, feature_seconds: float, inference_seconds: float) -> None:
        self.observer.scored(feature_seconds, inference_seconds)  # the observer of now, not of load

    def load_all(self) -> None:
        """Start-up: every model in the registry, its current version loaded (or marked broken)."""
        for model in self.registry.list_models():
            slot = self.slot(model.model_id, create=True)
            if not model.current_version:
                continue
            try:
                slot.current = self.load(self.registry.get(model.model_id, model.current_version))
            except HagilError as exc:
                slot.broken = (
                    f"version {model.current_version} of model {model.model_id!r} cannot be loaded: {exc}"
                )
                log.error("%s", slot.broken)

    def serving(self, model_id: str, version: int = 0) -> LoadedVersion:
        """The loaded version that answers a call: the current one (0), or a pinned older one.

        A model this process has not seen, or has no version of, is looked up in the registry once
        before the call is refused: a worker or replica beside this one may have just committed it
        (its client then asks here before the watcher has reported the commit)."""
        try:
            slot = self.slot(model_id)
        except NotFoundError:
            if not self._caught_up(model_id):
                raise
            slot = self.slot(model_id)
        current = slot.current
        if not version:
            if current is None and not slot.broken and self._caught_up(model_id):
                current = slot.current
            if current is None:
                if slot.broken:
                    raise FailedPreconditionError(slot.broken)
                raise FailedPreconditionError(
                    f"model {model_id!r} has not learned any class yet; teach it with AddClass"
                )
            return current
        if current is not None and current.version == version:
            return current
        with slot.lock:
            loaded = slot.pinned.get(version)
            if loaded is not None:
                slot.pinned.move_to_end(version)
                return loaded
            rewrites = slot.rewrites
        loaded = self.load(self.registry.get(model_id, version))
        with slot.lock:
            if slot.rewrites == rewrites:  # else it may have been read before a rewrite: answer, not keep
                slot.pinned[version] = loaded
            while len(slot.pinned) > self.settings.prediction.version_cache:
                slot.pinned.popitem(last=False)
        return loaded

    def drop_older(self, model_id: str) -> int:
        """Forget the older versions of ``model_id`` held in memory (they were rewritten or deleted in
        the registry: an erasure, gc); the next call of one loads it again. How many were dropped."""
        slot = self.slots().get(model_id)
        if slot is None:
            return 0
        with slot.lock:
            slot.rewrites += 1
            dropped = len(slot.pinned)
            slot.pinned.clear()
        return dropped

    # ----- swapping --------------------------------------------------------------------------------
    def swap_in(self, record: VersionRecord, learner: IncrementalLearner | None = None) -> LoadedVersion:
        """Make ``record`` current without telling listeners (callers that hold the model lock
        across a registry write use this, then ``notify`` once the lock is released)."""
        slot = self.slot(record.model_id, create=True)
        loaded = self.wrap(record, learner) if learner is not None else self.load(record)
        with slot.lock:
            slot.current = loaded
            slot.broken = ""
            with self._lock:
                self._misses.pop(record.model_id, None)
        return loaded

    def install(self, record: VersionRecord, learner: IncrementalLearner | None = None) -> LoadedVersion:
        """Make a newly committed ``record`` current and tell the listeners: used by commits,
        rollbacks and (later) a watcher of a shared registry. Loads the learner when not given."""
        loaded = self.swap_in(record, learner)
        self.notify(record.model_id, record)
        return loaded

    def rollback(self, model_id: str, version: int, note: str = "") -> VersionRecord:
        """Make ``version`` current again (as a new version); loaded before anything is committed.

        Read and committed under the model's write lock (registry/locking.py; after ``slot.lock``):
        an erasure in this process or another finishes first, so the copy is of the rewritten version."""
        slot = self.slot(model_id)
        with slot.lock, self.registry.writing(model_id):
            target = self.registry.get(model_id, version)
            learner = IncrementalLearner.from_bytes(self.registry.read_artifact(target, LEARNER))
            record = self.registry.set_current(model_id, version, note)
            self.swap_in(record, learner)
        log.info("model %s: rolled back to version %d as version %d", model_id, version, record.version)
        self.notify(model_id, record)
        return record

    # ----- listeners -------------------------------------------------------------------------------
    def add_listener(self, fn: VersionListener) -> None:
        """Call ``fn(model_id, record)`` whenever a model's current version changes (metrics, logs)."""
        self._listeners.append(fn)

    def notify(self, model_id: str, record: VersionRecord) -> None:
        for fn in self._listeners:
            try:
                fn(model_id, record)
            except Exception:
                log.exception("version listener failed")
