"""Replicas sharing one registry: follow other replicas' commits, and train one model at a time.

``RegistryFollower`` watches the catalogue (LISTEN/NOTIFY on PostgreSQL, plus a periodic re-check;
a re-check alone on SQLite) and installs each version another replica committed in this replica's
version cache. The learner is read and deserialised completely before the swap, and the swap
replaces ``slot.current`` in one assignment, so a Predict answers from the old version or the new
one, never from a half-loaded one. A notification older than what is loaded is ignored (this
replica's own commits arrive as notifications too).

``cluster_lock`` is held by a job from before it reads the model's current version until after its
commit: the registry's per-model lock (an advisory lock on PostgreSQL), so the jobs of one model run
one at a time across the cluster. Under it the job first catches up with the registry, so it trains
on top of the version another replica may have committed a moment ago instead of failing its
commit's expected-version check.
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator

from hagil_service.errors import HagilError, NotFoundError
from hagil_service.learner import IncrementalLearner
from hagil_service.registry import ModelRegistry
from hagil_service.registry.registry import LEARNER
from hagil_service.registry.watch import CatalogueWatcher
from hagil_service.service.cache import VersionCache

log = logging.getLogger("hagil.service.replication")


class RegistryFollower:
    def __init__(self, cache: VersionCache, registry: ModelRegistry, interval: float) -> None:
        self.cache = cache
        self.registry = registry
        self.interval = interval
        self._watcher: CatalogueWatcher | None = None

    def start(self) -> None:
        self._watcher = self.registry.catalogue.watch(self.follow, self.interval)

    def close(self) -> None:
        if self._watcher is not None:
            self._watcher.close()
            self._watcher = None

    def follow(self, model_id: str, version: int) -> bool:
        """Install ``version`` of ``model_id`` unless something as new is loaded; True if installed."""
        slot = self.cache.slot(model_id, create=True)
        current = slot.current
        if current is not None and current.version >= version:
            return False
        try:
            record = self.registry.get(model_id, version)
        except NotFoundError:  # removed by gc meanwhile: whatever is current now
            record = self.registry.get(model_id)
        try:  # read and deserialise completely, outside the model lock (Predict never waits on it)
            learner = IncrementalLearner.from_bytes(self.registry.read_artifact(record, LEARNER))
        except HagilError as exc:
            log.error("model %s: version %d of another replica cannot be loaded: %s", model_id, version, exc)
            return False
        with slot.lock:
            current = slot.current
            if current is not None and current.version >= record.version:
                return False
            self.cache.swap_in(record, learner)
        log.info("model %s: now serving version %d (committed by another replica)", model_id, record.version)
        self.cache.notify(model_id, record)
        return True

    def catch_up(self, model_id: str) -> None:
        """Load the registry's current version of ``model_id`` if it is newer than the loaded one."""
        model = self.registry.catalogue.get_model(model_id)
        if model is not None and model.current_version:
            self.follow(model_id, model.current_version)

    @contextlib.contextmanager
    def cluster_lock(self, model_id: str, timeout: float | None = None) -> Iterator[int | None]:
        """The model's cluster-wide training lock, then a catch-up with the registry; yields the
        lock's database session (journal.JobJournal records it with the job)."""
        with self.registry.catalogue.model_lock(model_id, timeout) as session:
            self.catch_up(model_id)
            yield session
