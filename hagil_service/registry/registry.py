"""ModelRegistry: commit, look up, roll back, export/import and garbage-collect model versions.

A commit writes the version's files first (content-addressed, each one atomically) and then, in one
catalogue transaction, inserts the version and makes it current. A crash before the transaction
leaves only unreferenced files (``gc`` removes them); a crash inside it rolls it back. Either way the
previous version stays current and intact, never a half version.

Every write of a model's versions (commit, rollback, import, erasure, gc's removals) holds the
model's cross-process write lock (registry/locking.py), so a rollback never interleaves with an
erasure: it copies a version either before the erasure began or after it rewrote every version.
"""

from __future__ import annotations

import io
import json
import threading
import time
import zipfile
from collections.abc import Callable, Iterable, Iterator, Mapping
from contextlib import AbstractContextManager, contextmanager, nullcontext
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, NotFoundError
from hagil_service.registry.deletion import (
    ModelDeletion,
    delete_unreferenced,
    finish_deletions,
    write_journal,
)
from hagil_service.registry.faults import fault_point, storage_errors
from hagil_service.registry.locking import write_lock
from hagil_service.registry.sqlite import SQLiteCatalogue
from hagil_service.registry.storage import BlobStore, Catalogue, LocalBlobStore, content_hash
from hagil_service.registry.types import (
    ModelRecord,
    RetentionPolicy,
    VersionMeta,
    VersionRecord,
    validate_model_id,
)
from hagil_service.registry.watch import LockTimeoutError

LEARNER = "learner"
"""The artifact every version has: the learner state (weights, exemplar memory, class names)."""
EXPORT_FORMAT = "hagil-version/1"
CATALOGUE_FILE = "registry.sqlite3"
MAX_VERSION = 2**63 - 1
BLOB_DIR = "blobs"
COMMIT_JOURNAL = "@commit"
ERASE_JOURNAL = "@erase"
"""Deletion journal keys (``<model id>@commit``, ``<model id>@erase``): one of each per model at a
time, written under the model's write lock."""
WRITE_LOCK_TIMEOUT = 300.0
"""Seconds a writer waits for the model's write lock (an erasure of many versions holds it longest)."""


@dataclass
class GcReport:
    deleted_versions: list[tuple[str, int]] = field(default_factory=list)
    deleted_blobs: int = 0
    freed_bytes: int = 0
    dry_run: bool = False
    skipped_models: list[str] = field(default_factory=list)  # being written meanwhile: next time
    pruned_jobs: int = 0  # finished job rows older than the retention


class ModelRegistry:
    """The catalogue plus the blob store, and the rules that keep versions immutable."""

    def __init__(
        self, catalogue: Catalogue, blobs: BlobStore, clock: Callable[[], float] = time.time
    ) -> None:
        self.catalogue = catalogue
        self.blobs = blobs
        self._clock = clock
        self._gc_lock = threading.Lock()
        self.write_timeout: float | None = WRITE_LOCK_TIMEOUT

    @classmethod
    def open(cls, data_dir: str | Path, *, read_only: bool = False) -> ModelRegistry:
        """The embedded registry: ``<data_dir>/registry.sqlite3`` and ``<data_dir>/blobs/``.

        ``read_only`` writes nothing (not even the schema check), for commands that only read."""
        root = Path(data_dir)
        if not read_only:
            root.mkdir(parents=True, exist_ok=True)
        catalogue = SQLiteCatalogue(root / CATALOGUE_FILE, read_only=read_only)
        return cls(catalogue, LocalBlobStore(root / BLOB_DIR, create=not read_only))

    @classmethod
    def connect(cls, url: str, *, pool_size: int = 8, connect_timeout: float = 10.0) -> ModelRegistry:
        """The shared registry at a ``postgresql://`` URL: catalogue and blobs in the database."""
        from hagil_service.registry.postgres import PostgresBlobStore, PostgresCatalogue

        catalogue = PostgresCatalogue(url, pool_size=pool_size, connect_timeout=connect_timeout)
        return cls(catalogue, PostgresBlobStore(catalogue))

    def close(self) -> None:
        self.catalogue.close()

    def now(self) -> float:
        """The registry's clock (what dates versions)."""
        return self._clock()

    @contextmanager
    def writing(self, model_id: str, timeout: float | None = -1.0) -> Iterator[None]:
        """Hold ``model_id``'s write lock (re-entrant; ``timeout`` -1: ``write_timeout``)."""
        with write_lock(self.catalogue, model_id, self.write_timeout if timeout == -1.0 else timeout):
            yield

    # ----- deleting files no version references ------------------------------------------------------
    def delete_unreferenced(self, digests: Iterable[str], point: str = "") -> int:
        """Delete those of ``digests`` that no version references (now, no grace); how many.
        ``point``: a fault point reached after the first delete (the crash tests)."""
        deleted = 0
        with self._gc_lock:
            referenced = self.catalogue.referenced_blobs()
            for digest in sorted(set(digests) - referenced):
                self.blobs.delete(digest)
                deleted += 1
                if deleted == 1 and point:
                    fault_point(point)
        return deleted

    def finish_deletions(self, model_id: str | None = None) -> int:
        """Finish the journaled deletions (of ``model_id``'s erasures and commits; None: all models')
        that a crash interrupted: the listed files no version references are deleted, now."""
        deleted = 0
        for name in self.blobs.pending_deletions():
            owner = name.split("@", 1)[0]  # the model whose write lock guards the journal
            if model_id is not None and owner != model_id:
                continue
            try:
                with self.writing(owner, timeout=0.0):  # re-entrant for the erasure that holds it
                    digests = self.blobs.pending_deletions().get(name)
                    if digests is not None:
                        deleted += self.delete_unreferenced(digests)
                        self.blobs.end_deletion(name)
            except LockTimeoutError:  # that model's erasure is under way: it deletes them itself
                continue
        return deleted

    # ----- writes ----------------------------------------------------------------------------------
    def commit(
        self,
        model_id: str,
        meta: VersionMeta,
        artifacts: Mapping[str, bytes],
        *,
        expect_current: int | None = None,
        job_id: str | None = None,
    ) -> VersionRecord:
        """Store a new version and make it current (atomically; see the module docstring).

        ``expect_current`` guards against lost updates: when given, the commit fails with
        FailedPreconditionError if the model's current version is no longer that one. ``job_id``:
        the job table's row, marked committed in the same transaction (registry/jobs.py).
        """
        validate_model_id(model_id)
        if LEARNER not in artifacts:
            raise InvalidInputError(f"a version needs a {LEARNER!r} artifact")
        # blobs in the catalogue's database: files and version in one transaction, no orphan ever
        atomic = self.catalogue.batch() if self.blobs.transactional else nullcontext()
        with self.writing(model_id), storage_errors(f"committing a version of {model_id!r}"), atomic:
            # journaled first: a crash before the catalogue transaction leaves files that may hold a
            # person's samples, which their erasure (or gc) then deletes without waiting for the grace
            key = model_id + COMMIT_JOURNAL
            self.blobs.journal_deletion(key, {content_hash(bytes(d)) for d in artifacts.values()})
            hashes = {name: self.blobs.put(bytes(data)) for name, data in artifacts.items()}
            fault_point("commit.after_blobs")
            with self._gc_lock:
                record = self.catalogue.insert_version(
                    model_id,
                    meta,
                    content_hash=hashes[LEARNER],
                    size_bytes=sum(len(d) for d in artifacts.values()),
                    artifacts=hashes,
                    created_at=self._clock(),
                    expect_current=expect_current,
                    job_id=job_id,
                )
            self.blobs.end_deletion(key)
            return record

    def set_current(self, model_id: str, version: int, note: str = "") -> VersionRecord:
        """Make ``version`` current again by committing a copy of it as a new version (a rollback).

        The copy shares the files of the original (same content hash), so a rollback costs no space.
        It holds the model's write lock: an erasure under way finishes first, and the copy is of the
        version as that erasure left it.
        """
        with self.writing(model_id):
            return self._set_current(model_id, version, note)

    def _set_current(self, model_id: str, version: int, note: str) -> VersionRecord:
        model = self.get_model(model_id)
        target = self.get(model_id, version)
        if target.version == model.current_version:
            raise FailedPreconditionError(f"version {version} of model {model_id!r} is already current")
        meta = VersionMeta(
            **{
                **target.model_dump(include=set(VersionMeta.model_fields)),
                "kind": "rollback",
                "parent_model_id": "",
                "parent_version": target.version,
                "new_classes": [],
                "train_seconds": 0.0,
                "total_seconds": 0.0,
                "note": note,
                "extra": {"rolled_back_from": model.current_version},
            }
        )
        with self._gc_lock, storage_errors(f"rolling back {model_id!r}"):
            return self.catalogue.insert_version(
                model_id,
                meta,
                content_hash=target.content_hash,
                size_bytes=target.size_bytes,
                artifacts=dict(target.artifacts),
                created_at=self._clock(),
                expect_current=model.current_version,
            )

    rollback = set_current

    def delete_model(self, model_id: str) -> ModelDeletion:
        """Remove the model: every version, the files only it used, and its job rows, crash-safe
        (registry/deletion.py), under the model's write lock as every writer (the service also holds
        the model's job lock: no job of it may run meanwhile)."""
        validate_model_id(model_id)
        self.get_model(model_id)  # NOT_FOUND
        self.finish_model_deletions()
        with self.writing(model_id), self._gc_lock, storage_errors(f"deleting model {model_id!r}"):
            used = {d for v in self.catalogue.list_versions(model_id) for d in v.artifacts.values()}
            journal = write_journal(self.blobs, model_id, used)
            fault_point("delete.after_journal")
            removal = self.catalogue.delete_model(model_id)
            fault_point("delete.after_catalogue")
            delete_unreferenced(self.catalogue, self.blobs, used | removal.orphaned_blobs)
            if journal is not None:
                journal.unlink(missing_ok=True)
        return ModelDeletion(model_id, removal.versions, removal.jobs, len(removal.orphaned_blobs))

    def finish_model_deletions(self) -> int:
        """Remove the files of model deletions a crash interrupted; how many."""
        with self._gc_lock, storage_errors("finishing an interrupted model deletion"):
            return finish_deletions(self.catalogue, self.blobs)

    # ----- reads -----------------------------------------------------------------------------------
    def get_model(self, model_id: str) -> ModelRecord:
        model = self.catalogue.get_model(model_id)
        if model is None:
            raise NotFoundError(f"model {model_id!r} does not exist")
        return model

    def get(self, model_id: str, version: int | None = None) -> VersionRecord:
        """A version of a model; ``None`` or 0 means its current version."""
        model = self.get_model(model_id)
        number = model.current_version if not version else int(version)
        if number == 0:
            raise FailedPreconditionError(f"model {model_id!r} has no version yet")
        in_range = number <= MAX_VERSION  # callers pass uint64 from the wire; SQLite stops at 2**63 - 1
        record = self.catalogue.get_version(model_id, number) if in_range else None
        if record is None:
            raise NotFoundError(
                f"model {model_id!r} has no version {number} (current: {model.current_version}; "
                "it may have been removed by gc)"
            )
        return record

    def list_models(self) -> list[ModelRecord]:
        return self.catalogue.list_models()

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        self.get_model(model_id)
        return self.catalogue.list_versions(model_id)

    def read_artifact(self, record: VersionRecord, name: str = LEARNER) -> bytes:
        """The bytes of one artifact of a version, checked against its hash."""
        digest = record.artifacts.get(name)
        if digest is None:
            raise NotFoundError(f"version {record.version} of {record.model_id!r} has no artifact {name!r}")
        return self.blobs.get(digest)

    # ----- retention -------------------------------------------------------------------------------
    def gc(self, policy: RetentionPolicy | None = None, *, dry_run: bool = False) -> GcReport:
        """Remove versions the policy does not keep, then files no version references."""
        policy = policy or RetentionPolicy()
        report = GcReport(dry_run=dry_run)
        now = self._clock()
        if not dry_run:  # an erasure's files that a crash left: no grace for those
            report.deleted_blobs += self.finish_deletions() + self.finish_model_deletions()
        for model in self.catalogue.list_models():
            try:
                lock: AbstractContextManager[None] = (
                    nullcontext() if dry_run else self.writing(model.model_id, timeout=0.0)
                )
                with lock, self._gc_lock:
                    model = self.catalogue.get_model(model.model_id) or model
                    versions = self.catalogue.list_versions(model.model_id)
                    keep = {model.current_version}
                    keep.update(v.version for v in versions[-policy.keep_last :])
                    if policy.keep_within_days is not None:
                        horizon = now - policy.keep_within_days * 86400
                        keep.update(v.version for v in versions if v.created_at >= horizon)
                    doomed = [v.version for v in versions if v.version not in keep]
                    report.deleted_versions.extend((model.model_id, v) for v in doomed)
                    if not dry_run:
                        self.catalogue.delete_versions(model.model_id, doomed)
            except LockTimeoutError:  # a writer (an erasure, a commit) holds it: its versions wait
                report.skipped_models.append(model.model_id)
        with self._gc_lock:
            referenced = self.catalogue.referenced_blobs()
            if dry_run:
                doomed_versions = set(report.deleted_versions)
                still: set[str] = set()
                for model in self.catalogue.list_models():
                    for v in self.catalogue.list_versions(model.model_id):
                        if (model.model_id, v.version) not in doomed_versions:
                            still.update(v.artifacts.values())
                referenced = still
            wall = time.time()  # file times are wall-clock, whatever clock dates the versions
            for digest, mtime, size in list(self.blobs.list_blobs()):
                if digest in referenced or mtime > wall - policy.orphan_grace_seconds:
                    continue
                report.deleted_blobs += 1
                report.freed_bytes += size
                if not dry_run:
                    self.blobs.delete(digest)
            if not dry_run and isinstance(self.blobs, LocalBlobStore):
                self.blobs.clean_tmp(wall - policy.orphan_grace_seconds)
            if policy.keep_jobs_days is not None:
                report.pruned_jobs = self.catalogue.prune_jobs(policy.keep_jobs_days * 86400, dry_run)
        return report

    # ----- exchange --------------------------------------------------------------------------------
    def export_version(
        self, model_id: str, version: int | None, dest: str | Path | BinaryIO
    ) -> VersionRecord:
        """Write one version (metadata and every artifact) to a self-contained zip file."""
        record = self.get(model_id, version)
        manifest = {"format": EXPORT_FORMAT, "record": record.model_dump(mode="json")}
        with zipfile.ZipFile(dest, "w", compression=zipfile.ZIP_STORED) as zf:
            zf.writestr("manifest.json", json.dumps(manifest, indent=2, sort_keys=True))
            for name in sorted(record.artifacts):
                zf.writestr(f"artifacts/{name}", self.read_artifact(record, name))
        return record

    def import_version(
        self, src: str | Path | BinaryIO | bytes, model_id: str | None = None, note: str = ""
    ) -> VersionRecord:
        """Commit an exported version as the new current version of ``model_id`` (default: its own)."""
        if isinstance(src, bytes):
            src = io.BytesIO(src)
        try:
            zf = zipfile.ZipFile(src)
        except (zipfile.BadZipFile, OSError) as exc:
            raise InvalidInputError(f"not an exported hagil version: {exc}") from None
        with zf:
            try:
                manifest = json.loads(zf.read("manifest.json"))
            except (KeyError, ValueError) as exc:
                raise InvalidInputError(f"exported version has no readable manifest.json: {exc}") from None
            if manifest.get("format") != EXPORT_FORMAT:
                raise InvalidInputError(f"unsupported export format {manifest.get('format')!r}")
            source = VersionRecord.model_validate(manifest["record"])
            artifacts = {}
            for name, digest in source.artifacts.items():
                try:
                    data = zf.read(f"artifacts/{name}")
                except KeyError:
                    raise InvalidInputError(f"exported version lacks artifact {name!r}") from None
                if content_hash(data) != digest:
                    raise InvalidInputError(f"artifact {name!r} does not match its hash {digest}")
                artifacts[name] = data
        meta = VersionMeta(
            **{
                **source.model_dump(include=set(VersionMeta.model_fields)),
                "kind": "import",
                "parent_model_id": "",
                "parent_version": 0,
                "note": note or source.note,
                "extra": {
                    **source.extra,
                    "imported_from": {
                        "model_id": source.model_id,
                        "version": source.version,
                        "content_hash": source.content_hash,
                    },
                },
            }
        )
        return self.commit(model_id or source.model_id, meta, artifacts)
