"""Copy a whole registry into another (SQLite + files -> PostgreSQL, or back): `hagil registry migrate`.

Every version keeps its number, time, metadata and hashes; every artifact is read from the source
checked against its hash (IntegrityError when it no longer matches), written to the target and
read back from it checked again. The current pointer is set last, per model. Running it again
copies only what is missing: a version already in the target with the same hashes is skipped, one
with other hashes (the target was used meanwhile) is a conflict and stops that model unchanged.
Run it while no server writes to either registry.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from hagil_service.common.errors import FailedPreconditionError
from hagil_service.registry.registry import ModelRegistry
from hagil_service.registry.storage import IntegrityError
from hagil_service.registry.types import VersionRecord


@dataclass
class MigrationReport:
    models: int = 0
    versions_copied: int = 0
    versions_present: int = 0  # already in the target with the same hashes (a re-run)
    blobs_copied: int = 0
    bytes_copied: int = 0
    conflicts: list[str] = field(default_factory=list)


def _same(a: VersionRecord, b: VersionRecord) -> bool:
    return a.content_hash == b.content_hash and a.artifacts == b.artifacts and a.created_at == b.created_at


def migrate_registry(
    src: ModelRegistry,
    dst: ModelRegistry,
    progress: Callable[[str, int, int], None] | None = None,
) -> MigrationReport:
    """Copy every model and version of ``src`` into ``dst``; ``progress(model, done, total)``."""
    report = MigrationReport()
    copied_blobs: set[str] = set()
    for model in src.list_models():
        report.models += 1
        versions = src.list_versions(model.model_id)
        have = {v.version: v for v in dst.catalogue.list_versions(model.model_id)}
        diverged = sorted(set(have) - {v.version for v in versions})
        clashing = [v.version for v in versions if v.version in have and not _same(have[v.version], v)]
        if diverged or clashing:
            report.conflicts.append(
                f"{model.model_id}: the target has other versions {diverged + clashing} "
                "(it was used since the last migration); model left as it is"
            )
            continue
        for done, record in enumerate(versions, 1):
            if record.version in have:
                report.versions_present += 1  # its artifacts are checked by _verify below
            else:
                for digest in sorted(set(record.artifacts.values()) - copied_blobs):
                    data = src.blobs.get(digest)  # checked against its hash
                    if dst.blobs.put(data) != digest or dst.blobs.get(digest) != data:
                        raise IntegrityError(f"blob {digest} changed on its way into the target")
                    copied_blobs.add(digest)
                    report.blobs_copied += 1
                    report.bytes_copied += len(data)
                dst.catalogue.copy_version(record)  # after its blobs: a crash leaves only orphans
                report.versions_copied += 1
            if progress is not None:
                progress(model.model_id, done, len(versions))
        target = dst.catalogue.get_model(model.model_id)
        moved = target is None or (target.current_version, target.created_at, target.updated_at) != (
            model.current_version,
            model.created_at,
            model.updated_at,
        )
        if model.current_version and moved:
            dst.catalogue.set_current_pointer(
                model.model_id, model.current_version, model.created_at, model.updated_at
            )
        _verify(src, dst, model.model_id)
    return report


def _verify(src: ModelRegistry, dst: ModelRegistry, model_id: str) -> None:
    """The target's model now equals the source's: same versions, records and readable artifacts."""
    a, b = src.list_versions(model_id), dst.list_versions(model_id)
    if [r.model_dump() for r in a] != [r.model_dump() for r in b]:
        raise FailedPreconditionError(f"model {model_id!r} differs in the target after migrating it")
    if src.get_model(model_id).current_version != dst.get_model(model_id).current_version:
        raise FailedPreconditionError(f"model {model_id!r} has another current version in the target")
    for record in b:
        for name in record.artifacts:
            dst.read_artifact(record, name)  # raises IntegrityError on a hash mismatch
