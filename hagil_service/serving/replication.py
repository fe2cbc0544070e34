"""Replicas sharing one registry: follow other replicas' commits, and train one model at a time.

``RegistryFollower`` watches the catalogue (LISTEN/NOTIFY on PostgreSQL, plus a periodic re-check;
a re-check alone on SQLite) and installs each version another replica committed in this replica's
version cache. The learner is read and deserialised completely before the swap, and the swap
replaces ``slot.current`` in one assignment, so a Predict answers from the old version or the new
one, never from a half-loaded one. A notification older than what is loaded is ignored (this
replica's own commits arrive as notifications too). What lies between a commit and the swap is
kept short: one query for the version, then the learner (read and deserialised, tens of ms; none
for a rollback to a version this replica served lately, whose bytes it still holds). When older
versions of a model were rewritten or deleted (an erasure rewrites every version that held the
person; gc deletes), the watcher reports the model's new rewrite count and the replica drops the
older versions it holds in memory and the learners it remembers of that model (``rewritten``),
so none keeps serving, or holding, what was erased.

``cluster_lock`` is held by a job from before it reads the model's current version until after its
commit: the registry's per-model lock (an advisory lock on PostgreSQL), so the jobs of one model run
one at a time across the cluster. Under it the job first catches up with the registry, so it trains
on top of the version another replica may have committed a moment ago instead of failing its
commit's expected-version check.
"""

from __future__ import annotations

import contextlib
import logging
import threading
import time
from collections import OrderedDict
from collections.abc import Iterator

from hagil_service.common.errors import HagilError
from hagil_service.learning.learner import IncrementalLearner
from hagil_service.registry import ModelRegistry
from hagil_service.registry.registry import LEARNER
from hagil_service.registry.watch import CatalogueWatcher
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.models import LoadedVersion

log = logging.getLogger("hagil.service.replication")
RECENT_LEARNERS = 4


class RegistryFollower:
    def __init__(self, cache: VersionCache, registry: ModelRegistry, interval: float) -> None:
        self.cache = cache
        self.registry = registry
        self.interval = interval
        self._watcher: CatalogueWatcher | None = None
        # learners this replica served lately, by (model, content hash): a rollback to one of them
        # (its version shares the bytes) is swapped in without reading or deserialising anything
        self._recent: OrderedDict[tuple[str, str], IncrementalLearner] = OrderedDict()
        self._recent_lock = threading.Lock()  # follow runs on the watcher thread and on job threads

    def _remember(self, loaded: LoadedVersion | None) -> None:
        if loaded is None:
            return
        key = (loaded.model_id, loaded.record.content_hash)
        with self._recent_lock:
            self._recent[key] = loaded.learner
            self._recent.move_to_end(key)
            while len(self._recent) > RECENT_LEARNERS:
                self._recent.popitem(last=False)

    def _recalled(self, model_id: str, content_hash: str) -> IncrementalLearner | None:
        with self._recent_lock:
            return self._recent.get((model_id, content_hash))

    def forget(self, model_id: str) -> None:
        """Drop the model's remembered learners (an erasure: their exemplars must not stay in memory)."""
        with self._recent_lock:
            for key in [k for k in self._recent if k[0] == model_id]:
                del self._recent[key]

    def start(self) -> None:
        self._watcher = self.registry.catalogue.watch(
            self.follow, self.interval, on_rewrite=self.rewritten, on_delete=self.deleted
        )

    def close(self) -> None:
        if self._watcher is not None:
            self._watcher.close()
            self._watcher = None

    def follow(self, model_id: str, version: int) -> bool:
        """Install ``version`` of ``model_id`` unless something as new is loaded; True if installed."""
        t0 = time.perf_counter()
        slot = self.cache.slot(model_id, create=True)
        current = slot.current
        if current is not None and current.version >= version:
            return False
        record = self.registry.catalogue.get_version(model_id, version)  # one query, no model look-up
        if record is None:  # removed by gc meanwhile: whatever is current now
            record = self.registry.get(model_id)
        learner = self._recalled(model_id, record.content_hash)  # a rollback: bytes already loaded
        try:  # read and deserialise completely, outside the model lock (Predict never waits on it)
            if learner is None:
                learner = IncrementalLearner.from_bytes(self.registry.read_artifact(record, LEARNER))
        except HagilError as exc:
            log.error("model %s: version %d of another replica cannot be loaded: %s", model_id, version, exc)
            return False
        with slot.lock:
            current = slot.current
            if current is not None and current.version >= record.version:
                return False
            self._remember(current)
            self.cache.swap_in(record, learner)
        log.info(
            "model %s: now serving version %d (committed by another replica; loaded in %.1f ms)",
            model_id,
            record.version,
            1000 * (time.perf_counter() - t0),
        )
        self.cache.notify(model_id, record)
        return True

    def rewritten(self, model_id: str, rewrites: int) -> None:
        """Older versions of ``model_id`` changed in the registry: drop the ones loaded here."""
        dropped = self.cache.drop_older(model_id)
        self.forget(model_id)  # remembered learners may hold the erased person's exemplars
        log.info(
            "model %s: older versions rewritten in the registry (%d); dropped %d loaded",
            model_id,
            rewrites,
            dropped,
        )

    def deleted(self, model_id: str) -> None:
        """The model was deleted from the registry (DeleteModel on any replica): forget it here."""
        slot = self.cache.slots().get(model_id)
        if slot is None:
            return
        with slot.lock:
            if self.registry.catalogue.get_model(model_id) is not None:
                return  # created again meanwhile: the watcher reports its version next
            self.cache.drop(model_id)
        self.forget(model_id)
        log.info("model %s: deleted in the registry; no longer served here", model_id)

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
