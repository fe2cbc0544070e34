"""Storage interfaces of the registry and the local, content-addressed blob store.

The registry needs two things from storage: a catalogue that can insert a version and move the
model's current pointer in one transaction (``Catalogue``), and a place for immutable bytes keyed by
their hash (``BlobStore``). A PostgreSQL catalogue and an object-store blob store can replace the
embedded ones to let several replicas share a registry.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
import uuid
from abc import ABC, abstractmethod
from collections.abc import Iterable, Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

from hagil_service.common.errors import FailedPreconditionError, HagilError, NotFoundError
from hagil_service.registry.faults import fault_point
from hagil_service.registry.types import ModelRecord, VersionMeta, VersionRecord
from hagil_service.registry.watch import CatalogueWatcher, LockTimeoutError, OnChange, OnDelete

if TYPE_CHECKING:
    from hagil_service.registry.deletion import ModelRemoval
    from hagil_service.registry.jobs import JobRecord, JobState

HASH_PREFIX = "sha256:"
JOURNAL_DIR = ".deleting"


class IntegrityError(HagilError):
    """Stored bytes no longer match their content hash (disk corruption, manual edits)."""


class VersionConflictError(FailedPreconditionError):
    """A commit expected another current version: the model changed meanwhile (a lost update)."""


def content_hash(data: bytes) -> str:
    return HASH_PREFIX + hashlib.sha256(data).hexdigest()


class Catalogue(ABC):
    """Metadata of models and versions. Every method is atomic; implementations must be thread-safe."""

    @abstractmethod
    def insert_version(
        self,
        model_id: str,
        meta: VersionMeta,
        *,
        content_hash: str,
        size_bytes: int,
        artifacts: dict[str, str],
        created_at: float,
        expect_current: int | None,
        job_id: str | None = None,
    ) -> VersionRecord:
        """Give the version the model's next number, store it and make it current, in one transaction.

        Creates the model when it does not exist. ``expect_current`` (when not None) must equal the
        current version (0: the model has none), else FailedPreconditionError and nothing changes.
        ``job_id``: the job table's row of the job committing it, marked ``committed`` with the version
        in the same transaction (VersionConflictError, nothing changed, if it is no longer running).
        """

    @abstractmethod
    def get_version(self, model_id: str, version: int) -> VersionRecord | None: ...

    @abstractmethod
    def get_model(self, model_id: str) -> ModelRecord | None: ...

    @abstractmethod
    def list_models(self) -> list[ModelRecord]: ...

    @abstractmethod
    def list_versions(self, model_id: str) -> list[VersionRecord]:
        """Oldest first."""

    def replace_version(
        self,
        model_id: str,
        version: int,
        meta: VersionMeta,
        *,
        content_hash: str,
        size_bytes: int,
        artifacts: dict[str, str],
    ) -> None:
        """Rewrite a committed version in place (erasure only: versions are otherwise immutable).

        Keeps its number and time; replaces its metadata and artifacts in one transaction.
        """
        raise NotImplementedError(f"{type(self).__name__} cannot rewrite versions (needed by erasure)")

    @abstractmethod
    def delete_versions(self, model_id: str, versions: list[int]) -> None:
        """Remove versions (never the current one). Their numbers are not reused."""

    def batch(self) -> AbstractContextManager[None]:
        """One transaction for every write this thread makes inside the block (an erasure: its new
        version, the older versions rewritten and the ones deleted commit together or not at all)."""
        raise NotImplementedError(f"{type(self).__name__} cannot batch writes (needed by erasure)")

    def delete_model(self, model_id: str) -> ModelRemoval:
        """Remove the model, its versions and artifacts and its job rows in one transaction
        (NotFoundError when it does not exist); says which blobs no version references any more
        (a catalogue that holds the blobs deletes those in the same transaction)."""
        raise NotImplementedError(f"{type(self).__name__} cannot delete models")

    @abstractmethod
    def referenced_blobs(self) -> set[str]:
        """Hashes of every blob some version still uses."""

    @abstractmethod
    def copy_version(self, record: VersionRecord) -> None:
        """Insert an existing version under its own number, time and hashes (a migration).

        Creates the model (without a current version) when it does not exist; never moves the
        current pointer. The version number must be free.
        """

    @abstractmethod
    def set_current_pointer(self, model_id: str, version: int, created_at: float, updated_at: float) -> None:
        """Point the model at one of its stored versions and date it (a migration's last step)."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release connections."""

    # ----- the job table (registry/jobs.py: SQLJobTable implements these for both catalogues) ------
    def add_job(
        self, job_id: str, model_id: str, operation: str, replica: str, session: int | None = None
    ) -> JobRecord:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def presence(self) -> int | None:
        return None

    def start_job(self, job_id: str, lock_session: int | None = None) -> JobRecord | None:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def end_job(self, job_id: str, state: JobState, reason: str = "", version: int = 0) -> bool:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def heartbeat_jobs(self, job_ids: list[str], session: int | None = None) -> None:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def get_job(self, job_id: str) -> JobRecord | None:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def list_jobs(self, model_id: str, limit: int = 50) -> list[JobRecord]:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def first_open_job(self, model_id: str) -> JobRecord | None:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def prune_jobs(self, older_than_seconds: float, dry_run: bool = False) -> int:
        """Delete the rows of jobs that ended more than ``older_than_seconds`` ago (none: no table)."""
        return 0

    def open_jobs(self) -> list[JobRecord]:
        """Every job still queued or running, oldest first."""
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def fail_orphans(self, model_id: str, keep: str) -> list[JobRecord]:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def sweep_jobs(self, stale_seconds: float) -> list[JobRecord]:
        raise NotImplementedError(f"{type(self).__name__} has no job table")

    def current_versions(self) -> dict[str, int]:
        """model id -> current version, of every model (what a watcher re-checks)."""
        return {m.model_id: m.current_version for m in self.list_models()}

    def rewrites(self) -> dict[str, int]:
        """model id -> how many times older versions of it were rewritten or deleted (erasure, gc):
        a replica holding an older version in memory drops it when this moves. {}: never."""
        return {}

    def watch(
        self,
        on_change: OnChange,
        interval: float = 5.0,
        on_rewrite: OnChange | None = None,
        on_delete: OnDelete | None = None,
    ) -> CatalogueWatcher:
        """Start calling ``on_change(model_id, version)`` when a model's current version moves, and
        ``on_rewrite(model_id, rewrites)`` when older versions of it were rewritten or deleted, and
        ``on_delete(model_id)`` when the model itself was deleted.

        Which watcher is ``_watcher``'s choice.
        """
        return self._watcher(on_change, interval, on_rewrite, on_delete).start()

    def _watcher(
        self, on_change: OnChange, interval: float, on_rewrite: OnChange | None, on_delete: OnDelete | None
    ) -> CatalogueWatcher:
        """The watcher ``watch`` starts. This default re-checks every ``interval`` seconds (fine for
        one SQLite file shared by processes on one machine); shared catalogues override it with
        something faster."""
        return CatalogueWatcher(
            self.current_versions,
            on_change,
            interval,
            rewrites=self.rewrites,
            on_rewrite=on_rewrite,
            on_delete=on_delete,
        )

    def model_lock(self, model_id: str, timeout: float | None = None) -> AbstractContextManager[int | None]:
        """Held while a version of ``model_id`` is trained and committed: one trainer per model.

        Yields the database session holding it when there is one (PostgreSQL), else None. This
        default is per process; catalogues shared by processes override it.
        """
        return _process_lock(self, model_id, timeout)


_locks_guard = threading.Lock()


@contextmanager
def _process_lock(owner: object, model_id: str, timeout: float | None) -> Iterator[int | None]:
    with _locks_guard:
        table: dict[str, threading.Lock] = owner.__dict__.setdefault("_model_locks", {})
        lock = table.setdefault(model_id, threading.Lock())
    if not lock.acquire(timeout=-1 if timeout is None else timeout):
        raise LockTimeoutError(f"model {model_id!r} is being trained; gave up after {timeout:.0f} s")
    try:
        yield None
    finally:
        lock.release()


class BlobStore(ABC):
    """Immutable bytes addressed by their content hash."""

    transactional = False
    """Whether a ``delete`` made inside a catalogue ``batch`` commits with it (blobs in its database)."""

    def journal_deletion(self, key: str, digests: Iterable[str]) -> None:  # noqa: B027 - optional
        """Record durably, before a catalogue transaction that stops referencing them, that
        ``digests`` are to be deleted (an erasure); a crash after that transaction leaves the journal,
        and ``pending_deletions`` finds it. Nothing to do where deletes are ``transactional``."""

    def pending_deletions(self) -> dict[str, list[str]]:
        """Journaled deletions not yet ended, by key."""
        return {}

    def end_deletion(self, key: str) -> None:  # noqa: B027 - optional
        """The journaled deletion ``key`` is done."""

    @abstractmethod
    def put(self, data: bytes) -> str:
        """Store ``data`` durably and return its hash; storing the same bytes twice is a no-op."""

    @abstractmethod
    def get(self, digest: str) -> bytes:
        """The bytes of ``digest``, checked against it (IntegrityError when they no longer match)."""

    @abstractmethod
    def delete(self, digest: str) -> None: ...

    @abstractmethod
    def list_blobs(self) -> Iterator[tuple[str, float, int]]:
        """(hash, modification time, size) of every stored blob."""


class LocalBlobStore(BlobStore):
    """Files ``<root>/<aa>/<hex>``: written to a temporary file, fsynced, then renamed into place.

    A rename within one file system is atomic, so a reader (or a crash) sees either no file or the
    whole file, never part of one.
    """

    def __init__(self, root: str | Path, create: bool = True) -> None:
        self.root = Path(root)
        self.tmp = self.root / ".tmp"
        if create:
            self.tmp.mkdir(parents=True, exist_ok=True)

    def _path(self, digest: str) -> Path:
        if not digest.startswith(HASH_PREFIX) or len(digest) != len(HASH_PREFIX) + 64:
            raise NotFoundError(f"not a blob hash: {digest!r}")
        hexd = digest[len(HASH_PREFIX) :]
        return self.root / hexd[:2] / hexd

    def put(self, data: bytes) -> str:
        digest = content_hash(data)
        path = self._path(digest)
        if path.exists() and path.stat().st_size == len(data):
            os.utime(path)  # fresh again: gc must not take it for an orphan while a commit reuses it
            return digest
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.tmp / f"{uuid.uuid4().hex}.part"
        fault_point("blob.write")
        try:
            with open(tmp, "wb") as f:
                f.write(data)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, path)
        except BaseException:
            tmp.unlink(missing_ok=True)  # a failed write (ENOSPC) must not keep the disk full until gc
            raise
        fsync_dir(path.parent)
        return digest

    def get(self, digest: str) -> bytes:
        path = self._path(digest)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise IntegrityError(f"blob {digest} is missing from {self.root}") from None
        if content_hash(data) != digest:
            raise IntegrityError(f"blob {digest} is corrupt: its bytes no longer match the hash ({path})")
        return data

    def delete(self, digest: str) -> None:
        self._path(digest).unlink(missing_ok=True)

    def list_blobs(self) -> Iterator[tuple[str, float, int]]:
        if not self.root.is_dir():
            return
        for sub in sorted(self.root.iterdir()):
            if not sub.is_dir() or len(sub.name) != 2:
                continue
            for f in sorted(sub.iterdir()):
                st = f.stat()
                yield HASH_PREFIX + f.name, st.st_mtime, st.st_size

    # ----- the deletion journal (an erasure's old files, deleted even after a crash) ----------------
    def _journal(self, key: str) -> Path:
        return self.root / JOURNAL_DIR / f"{key}.json"

    def journal_deletion(self, key: str, digests: Iterable[str]) -> None:
        path = self._journal(key)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = self.tmp / f"{uuid.uuid4().hex}.journal"
        with open(tmp, "w") as f:
            json.dump(sorted(digests), f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)

    def pending_deletions(self) -> dict[str, list[str]]:
        folder = self.root / JOURNAL_DIR
        if not folder.is_dir():
            return {}
        out: dict[str, list[str]] = {}
        for f in sorted(folder.glob("*.json")):
            try:
                out[f.stem] = [str(d) for d in json.loads(f.read_text())]
            except (OSError, ValueError):  # unreadable: written before a crash cannot be (os.replace)
                continue
        return out

    def end_deletion(self, key: str) -> None:
        path = self._journal(key)
        if path.exists():
            path.unlink()
            fsync_dir(path.parent)

    def clean_tmp(self, older_than: float) -> int:
        """Remove temporary files left by a crash mid-write; returns how many."""
        removed = 0
        for f in self.tmp.iterdir():
            if f.stat().st_mtime < older_than:
                f.unlink(missing_ok=True)
                removed += 1
        return removed


def fsync_dir(path: Path) -> None:
    """Make the entries of folder ``path`` durable (a new, renamed or deleted file in it)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
