"""DeleteModel: a lifecycle operation like erasure, under the same cross-process model lock.

A model is deleted only when no job of it is queued or running anywhere (this replica's queue and
the registry's job table, which every replica shares): deleting under a training job would either
lose the job's work or resurrect the model at its commit. The deletion takes the model's training
lock (an flock beside the SQLite file, an advisory lock on PostgreSQL) for a short while, then
``ModelRegistry.delete_model`` removes rows and files crash-safely (registry/deletion.py). This
replica forgets the model at once; the others when their registry watcher reports it gone.
"""

from __future__ import annotations

import logging

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError
from hagil_service.config import HagilSettings
from hagil_service.registry import ModelRegistry, validate_model_id
from hagil_service.registry.deletion import ModelDeletion
from hagil_service.serving.cache import VersionCache
from hagil_service.serving.errors import UnavailableError
from hagil_service.serving.replication import RegistryFollower
from hagil_service.serving.state import READY, ServiceState
from hagil_service.training.runner import JobRunner

log = logging.getLogger("hagil.service")
LOCK_SECONDS = 5.0  # a job of the model holding the lock elsewhere: refuse soon rather than wait for it


class ModelDeleter:
    def __init__(
        self,
        settings: HagilSettings,
        registry: ModelRegistry,
        cache: VersionCache,
        runner: JobRunner,
        state: ServiceState,
        follower: RegistryFollower,
    ) -> None:
        self.settings, self.registry, self.cache = settings, registry, cache
        self.runner, self.state, self.follower = runner, state, follower

    def delete(self, model_id: str, confirm: str) -> ModelDeletion:
        """Delete ``model_id`` with every version, file and job row (NOT_FOUND if it has none);
        ``confirm`` must repeat the id, so no stray or mistyped request deletes a model."""
        self.state.require(READY)
        if self.state.draining:
            raise UnavailableError("server is draining: send DeleteModel to another replica")
        if not model_id:
            raise InvalidInputError("DeleteModelRequest.model_id must name the model to delete (no default)")
        validate_model_id(model_id)
        if confirm != model_id:
            raise InvalidInputError(
                f"DeleteModelRequest.confirm must repeat the model id ({model_id!r}) to delete the model"
            )
        self.registry.get_model(model_id)  # NOT_FOUND before any lock
        timeout = min(LOCK_SECONDS, self.settings.registry.lock_timeout or LOCK_SECONDS)
        # lock order as a job's: the model's training lock, then the slot's (runner.commit)
        with self.registry.catalogue.model_lock(model_id, timeout):
            slot = self.cache.slot(model_id, create=True)
            with slot.lock:  # no job is admitted, committed or rolled back here meanwhile
                self._check_no_jobs(model_id)
                report = self.registry.delete_model(model_id)
                self.cache.drop(model_id)
                self.runner.forget_queue(model_id)
        self.follower.forget(model_id)
        log.info(
            "model %s: deleted (%d versions, %d files, %d job rows)",
            model_id,
            report.deleted_versions,
            report.deleted_blobs,
            report.deleted_jobs,
        )
        return report

    def _check_no_jobs(self, model_id: str) -> None:
        queued = self.runner.queued(model_id)
        if queued:
            raise FailedPreconditionError(
                f"model {model_id!r} has {len(queued)} job(s) queued or running here "
                f"({', '.join(j.id for j in queued)}); wait for them (`hagil client jobs`), then delete it"
            )
        catalogue = self.registry.catalogue
        catalogue.fail_orphans(model_id, keep="")  # running jobs of replicas that lost this lock: dead
        first = catalogue.first_open_job(model_id)
        if first is not None:
            raise FailedPreconditionError(
                f"model {model_id!r} has job {first.job_id} ({first.operation}) {first.state} on "
                f"{first.replica}; wait for it (`hagil client jobs`), then delete the model"
            )
