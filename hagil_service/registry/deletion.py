"""Deleting a whole model: every version, every file only it used, and its jobs; crash-safe.

Order, so that a SIGKILL at any point leaves a consistent registry that the next start finishes:

1. a journal file (``<blobs>/.deleting/<model>.<id>.json``, fsynced) lists the files the model's
   versions use: the hashes only, never their bytes;
2. one catalogue transaction deletes the model's rows (model, versions, artifacts, jobs); on
   PostgreSQL the blobs live in the database and go in the same transaction;
3. the files no other model references are deleted, then the journal.

Killed before 2: the model is intact (the caller got no answer; deleting it again works), and the
journal only names files the model still references, which ``finish_deletions`` leaves alone.
Killed after 2: the model is gone and ``finish_deletions`` (called by the next ``delete_model``
and by ``ModelManager.start``) removes the files the journal names that nothing references.
A file another model shares (an imported version keeps its hash) is kept.
"""

from __future__ import annotations

import json
import logging
import os
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from hagil_service.registry.storage import BlobStore, Catalogue, LocalBlobStore, fsync_dir

log = logging.getLogger("hagil.registry")
JOURNAL_DIR = ".deleting"


@dataclass
class ModelRemoval:
    """What the catalogue's transaction removed."""

    versions: int = 0
    jobs: int = 0
    orphaned_blobs: set[str] = field(default_factory=set)  # files no remaining version references


@dataclass
class ModelDeletion:
    """What ``ModelRegistry.delete_model`` removed, for the caller's report."""

    model_id: str
    deleted_versions: int
    deleted_jobs: int
    deleted_blobs: int


def _journal_dir(blobs: BlobStore) -> Path | None:
    return blobs.root / JOURNAL_DIR if isinstance(blobs, LocalBlobStore) else None


def write_journal(blobs: BlobStore, model_id: str, digests: set[str]) -> Path | None:
    """Record the files a deletion is about to orphan (None: the blob store is transactional)."""
    folder = _journal_dir(blobs)
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{model_id}.{uuid.uuid4().hex[:12]}.json"
    tmp = path.with_suffix(".part")
    with open(tmp, "w") as f:
        json.dump({"model_id": model_id, "blobs": sorted(digests)}, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(folder)
    return path


def delete_unreferenced(catalogue: Catalogue, blobs: BlobStore, digests: set[str]) -> int:
    """Delete the files among ``digests`` that no version references; how many."""
    doomed = sorted(digests - catalogue.referenced_blobs())
    for digest in doomed:
        blobs.delete(digest)
    return len(doomed)


def finish_deletions(catalogue: Catalogue, blobs: BlobStore) -> int:
    """Finish the deletions a crash interrupted (see the module docstring); files removed."""
    folder = _journal_dir(blobs)
    if folder is None or not folder.is_dir():
        return 0
    removed = 0
    for path in sorted(folder.iterdir()):
        if path.suffix == ".part":  # killed while writing the journal: nothing was deleted yet
            path.unlink(missing_ok=True)
            continue
        try:
            entry = json.loads(path.read_text())
            digests = {str(d) for d in entry["blobs"]}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            log.error("deletion journal %s is unreadable (%s); left for an operator", path, exc)
            continue
        n = delete_unreferenced(catalogue, blobs, digests)
        if n:
            log.info("model %s: finished an interrupted deletion (%d files)", entry.get("model_id"), n)
        removed += n
        path.unlink(missing_ok=True)
    return removed
