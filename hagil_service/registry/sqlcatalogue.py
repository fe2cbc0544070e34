"""The catalogue's SQL, written once (SQLAlchemy Core) for SQLite and PostgreSQL.

``SQLCatalogue`` holds every statement of the registry's models, versions and artifacts (and, via
``SQLJobTable``, its jobs). A dialect module supplies only what differs between the databases:

- how it connects and runs a transaction (``_read``, ``_tx``, ``batch``, ``_errors``): one SQLite
  connection under a lock with ``BEGIN IMMEDIATE`` (registry/sqlite.py), a connection pool with
  savepoints inside a batch (registry/postgres.py);
- what a commit tells other replicas (``_notify``: PostgreSQL's NOTIFY, nothing on SQLite);
- where the blobs of a deleted model go (``_release_blobs``: PostgreSQL keeps them in its database).

``SELECT ... FOR UPDATE`` locks the model's row on PostgreSQL; SQLite has no row locks (its
``BEGIN IMMEDIATE`` holds the whole file) and SQLAlchemy renders it without the clause there.
"""

from __future__ import annotations

from collections.abc import Mapping
from contextlib import AbstractContextManager, nullcontext
from functools import cache
from typing import Any

from sqlalchemy import Connection, Executable, Insert, bindparam, case, delete, func, select, update

from hagil_service.common.errors import FailedPreconditionError, NotFoundError
from hagil_service.registry.deletion import ModelRemoval
from hagil_service.registry.faults import fault_point, storage_errors
from hagil_service.registry.jobs import SQLJobTable
from hagil_service.registry.schema import Tables
from hagil_service.registry.storage import Catalogue, VersionConflictError
from hagil_service.registry.types import ModelRecord, VersionMeta, VersionRecord

CHANNEL = "hagil_versions"
REWRITES_CHANNEL = "hagil_rewrites"


class SQLCatalogue(SQLJobTable, Catalogue):
    """Models, versions and artifacts in SQL tables ``t``; see the module docstring."""

    t: Tables
    dialect_name = ""

    # ----- what a dialect module supplies ----------------------------------------------------------
    def _read(self) -> AbstractContextManager[Connection]:
        """A connection for reads (this thread's batch connection inside a ``batch``)."""
        raise NotImplementedError

    def _tx(self) -> AbstractContextManager[Connection]:
        """A write transaction, committed at the end of the block, rolled back on an exception;
        inside this thread's ``batch`` it joins the batch's transaction."""
        raise NotImplementedError

    def _errors(self, action: str) -> AbstractContextManager[None]:
        """Turns the database's connection failures into the registry's errors."""
        return nullcontext()

    def _notify(self, conn: Connection, channel: str, payload: str) -> None:
        """Tell other replicas, when the transaction commits (PostgreSQL: NOTIFY)."""

    def _release_blobs(self, conn: Connection, orphaned: set[str]) -> set[str]:
        """In a model deletion's transaction: blobs no version references any more. A catalogue
        keeping blobs in its database deletes them here; returns the ones (to be) deleted."""
        return orphaned

    # ----- the job table (registry/jobs.py) --------------------------------------------------------
    def _run_jobs(
        self, stmt: Executable, *, write: bool = False, prepare: Any = None
    ) -> list[Mapping[Any, Any]]:
        action = "writing the job table" if write else "reading the job table"
        with storage_errors(action), self._errors(action), self._tx() if write else self._read() as conn:
            if prepare is not None:
                prepare(conn)
            result = conn.execute(stmt)
            return result.mappings().all() if result.returns_rows else []  # type: ignore[return-value]

    # ----- statements ------------------------------------------------------------------------------
    def _insert(self, table: Any) -> Insert:
        """INSERT with the dialect's ``ON CONFLICT`` clause available."""
        if self.dialect_name == "postgresql":  # imported here: SQLite-only processes never need it
            from sqlalchemy.dialects import postgresql

            return postgresql.insert(table)
        from sqlalchemy.dialects import sqlite

        return sqlite.insert(table)

    def _new_model(self, conn: Connection, model_id: str, created_at: float) -> None:
        """Create the model's row unless it exists (no current version yet)."""
        conn.execute(self._q["new_model"], {"m": model_id, "at": created_at})

    def _add_version(self, conn: Connection, record: VersionRecord, meta: VersionMeta) -> None:
        conn.execute(
            self._q["add_version"],
            {
                "model_id": record.model_id,
                "version": record.version,
                "created_at": record.created_at,
                "content_hash": record.content_hash,
                "size_bytes": record.size_bytes,
                "meta": meta,
            },
        )
        self._add_artifacts(conn, record.model_id, record.version, record.artifacts)

    def _add_artifacts(
        self, conn: Connection, model_id: str, version: int, artifacts: dict[str, str]
    ) -> None:
        rows = [
            {"model_id": model_id, "version": version, "name": n, "blob": b}
            for n, b in sorted(artifacts.items())
        ]
        if rows:
            conn.execute(self._q["add_artifacts"], rows)

    def _count_rewrite(self, conn: Connection, model_id: str) -> None:
        """Older versions of the model changed (same transaction): count it, tell the replicas."""
        m = self.t.models
        count = conn.execute(
            update(m)
            .where(m.c.model_id == model_id)
            .values(rewrites=m.c.rewrites + 1)
            .returning(m.c.rewrites)
        ).scalar()
        if count is not None:
            self._notify(conn, REWRITES_CHANNEL, f"{model_id} {int(count)}")

    # ----- writes ----------------------------------------------------------------------------------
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
        with self._errors(f"committing a version of {model_id!r}"), self._tx() as conn:
            self._new_model(conn, model_id, created_at)
            row = conn.execute(self._q["lock_model"], {"m": model_id}).one()
            current, number = int(row[0]), int(row[1])
            if expect_current is not None and current != expect_current:
                raise VersionConflictError(
                    f"model {model_id!r} changed meanwhile: its current version is {current}, "
                    f"expected {expect_current}"
                )
            record = VersionRecord(
                **meta.model_dump(),
                model_id=model_id,
                version=number,
                created_at=created_at,
                content_hash=content_hash,
                size_bytes=size_bytes,
                artifacts=dict(artifacts),
            )
            self._add_version(conn, record, meta)
            conn.execute(
                self._q["move_current"], {"m": model_id, "cur": number, "next": number + 1, "at": created_at}
            )
            if job_id:
                self._commit_job(conn, job_id, number)
            self._notify(conn, CHANNEL, f"{model_id} {number}")
            fault_point("catalogue.commit")
            return record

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
        v, a = self.t.versions, self.t.artifacts
        with self._errors(f"rewriting version {version} of {model_id!r}"), self._tx() as conn:
            done = conn.execute(
                update(v)
                .where(v.c.model_id == model_id, v.c.version == version)
                .values(content_hash=content_hash, size_bytes=size_bytes, meta=meta)
            )
            if done.rowcount != 1:
                raise NotFoundError(f"model {model_id!r} has no version {version}")
            self._count_rewrite(conn, model_id)
            conn.execute(delete(a).where(a.c.model_id == model_id, a.c.version == version))
            self._add_artifacts(conn, model_id, version, artifacts)

    def delete_versions(self, model_id: str, versions: list[int]) -> None:
        if not versions:
            return
        m, v = self.t.models, self.t.versions
        with self._errors(f"removing versions of {model_id!r}"), self._tx() as conn:
            current = conn.execute(
                select(m.c.current_version).where(m.c.model_id == model_id).with_for_update()
            ).scalar()
            if current is not None and int(current) in versions:
                raise FailedPreconditionError(f"version {current} of {model_id!r} is current")
            conn.execute(delete(v).where(v.c.model_id == model_id, v.c.version.in_(list(versions))))
            self._count_rewrite(conn, model_id)

    def delete_model(self, model_id: str) -> ModelRemoval:
        m, v, a, j = self.t.models, self.t.versions, self.t.artifacts, self.t.jobs
        with self._errors(f"deleting model {model_id!r}"), self._tx() as conn:
            found = conn.execute(
                select(m.c.model_id).where(m.c.model_id == model_id).with_for_update()
            ).first()
            if found is None:
                raise NotFoundError(f"model {model_id!r} does not exist")
            used = set(conn.execute(select(a.c.blob).where(a.c.model_id == model_id)).scalars())
            conn.execute(delete(a).where(a.c.model_id == model_id))
            versions = conn.execute(delete(v).where(v.c.model_id == model_id)).rowcount
            jobs = conn.execute(delete(j).where(j.c.model_id == model_id)).rowcount
            conn.execute(delete(m).where(m.c.model_id == model_id))
            still = set(conn.execute(select(a.c.blob).where(a.c.blob.in_(sorted(used))).distinct()).scalars())
            orphaned = self._release_blobs(conn, used - still)
            self._notify(conn, CHANNEL, f"{model_id} 0")  # 0: deleted (watchers forget it)
            fault_point("catalogue.commit")
            return ModelRemoval(versions, jobs, orphaned)

    def copy_version(self, record: VersionRecord) -> None:
        meta = VersionMeta(**record.model_dump(include=set(VersionMeta.model_fields)))
        m = self.t.models
        with self._errors(f"copying version {record.version} of {record.model_id!r}"), self._tx() as conn:
            self._new_model(conn, record.model_id, record.created_at)
            self._add_version(conn, record, meta)
            after = record.version + 1
            conn.execute(
                update(m)
                .where(m.c.model_id == record.model_id)
                .values(next_version=case((m.c.next_version < after, after), else_=m.c.next_version))
            )

    def set_current_pointer(self, model_id: str, version: int, created_at: float, updated_at: float) -> None:
        m, v = self.t.models, self.t.versions
        with self._errors(f"moving the current version of {model_id!r}"), self._tx() as conn:
            found = conn.execute(
                select(v.c.version).where(v.c.model_id == model_id, v.c.version == version)
            ).first()
            if found is None:
                raise FailedPreconditionError(f"model {model_id!r} has no version {version} to make current")
            conn.execute(
                update(m)
                .where(m.c.model_id == model_id)
                .values(current_version=version, created_at=created_at, updated_at=updated_at)
            )
            self._notify(conn, CHANNEL, f"{model_id} {version}")

    # ----- reads -----------------------------------------------------------------------------------
    def _rows(self, stmt: Executable, params: dict[str, Any] | None = None) -> list[Any]:
        with self._errors("reading the registry"), self._read() as conn:
            return list(conn.execute(stmt, params or {}).all())  # fetchall: one call into the driver

    @staticmethod
    def _record(row: Any, artifacts: dict[str, str]) -> VersionRecord:
        return VersionRecord(
            **row.meta,
            model_id=row.model_id,
            version=int(row.version),
            created_at=float(row.created_at),
            content_hash=row.content_hash,
            size_bytes=int(row.size_bytes),
            artifacts=artifacts,
        )

    def get_version(self, model_id: str, version: int) -> VersionRecord | None:
        """One round trip (a replica following a commit waits on it): the row and its artifacts."""
        rows = self._rows(self._q["version"], {"m": model_id, "v": version})
        if not rows:
            return None
        return self._record(rows[0], {r.name: r.blob for r in rows if r.name is not None})

    @staticmethod
    def _model(row: Any) -> ModelRecord:
        return ModelRecord(
            model_id=row.model_id,
            current_version=int(row.current_version),
            num_versions=int(row.num_versions),
            created_at=float(row.created_at),
            updated_at=float(row.updated_at),
        )

    def get_model(self, model_id: str) -> ModelRecord | None:
        rows = self._rows(self._q["model"], {"m": model_id})
        return self._model(rows[0]) if rows else None

    def list_models(self) -> list[ModelRecord]:
        return [self._model(r) for r in self._rows(self._q["models"])]

    def list_versions(self, model_id: str) -> list[VersionRecord]:
        arts: dict[int, dict[str, str]] = {}
        with self._errors("reading the registry"), self._read() as conn:
            for r in conn.execute(self._q["artifacts"], {"m": model_id}).all():
                arts.setdefault(int(r.version), {})[r.name] = r.blob
            rows = conn.execute(self._q["versions"], {"m": model_id}).all()
        return [self._record(r, arts.get(int(r.version), {})) for r in rows]

    def referenced_blobs(self) -> set[str]:
        return {r.blob for r in self._rows(select(self.t.artifacts.c.blob).distinct())}

    def current_versions(self) -> dict[str, int]:
        m = self.t.models
        return {
            r.model_id: int(r.current_version) for r in self._rows(select(m.c.model_id, m.c.current_version))
        }

    def rewrites(self) -> dict[str, int]:
        m = self.t.models
        rows = self._rows(select(m.c.model_id, m.c.rewrites).where(m.c.rewrites > 0))
        return {r.model_id: int(r.rewrites) for r in rows}

    # ----- prepared statements (built once per table set; SQLAlchemy caches their compiled SQL) -----
    def _prepare(self) -> None:
        self._q: dict[str, Executable] = _statements(self.t, self.dialect_name)


@cache
def _statements(t: Tables, dialect_name: str) -> dict[str, Executable]:
    """The statements every commit and read runs, built once: bind parameters ``m`` (model), ``v``
    (version), ``at`` (a time), ``cur`` / ``next`` (version numbers)."""
    if dialect_name == "postgresql":  # imported here: SQLite-only processes never need it
        from sqlalchemy.dialects.postgresql import insert as upsert
    else:
        from sqlalchemy.dialects.sqlite import insert as upsert  # type: ignore[assignment]
    m, v, a = t.models, t.versions, t.artifacts
    new_model = upsert(m).values(
        model_id=bindparam("m"),
        current_version=0,
        next_version=1,
        created_at=bindparam("at"),
        updated_at=bindparam("at"),
        rewrites=0,
    )
    writes: dict[str, Executable] = {
        "new_model": new_model.on_conflict_do_nothing(index_elements=[m.c.model_id]),
        "lock_model": select(m.c.current_version, m.c.next_version)
        .where(m.c.model_id == bindparam("m"))
        .with_for_update(),
        "move_current": update(m)
        .where(m.c.model_id == bindparam("m"))
        .values(current_version=bindparam("cur"), next_version=bindparam("next"), updated_at=bindparam("at")),
        "add_version": v.insert(),
        "add_artifacts": a.insert(),
    }
    count = select(func.count()).select_from(v).where(v.c.model_id == m.c.model_id).scalar_subquery()
    # not m.rewrites: a schema-1 file opened read-only has no such column
    models = select(
        m.c.model_id, m.c.current_version, m.c.created_at, m.c.updated_at, count.label("num_versions")
    )
    return writes | {
        "version": select(v, a.c.name, a.c.blob)
        .outerjoin(a, (a.c.model_id == v.c.model_id) & (a.c.version == v.c.version))
        .where(v.c.model_id == bindparam("m"), v.c.version == bindparam("v")),
        "model": models.where(m.c.model_id == bindparam("m")),
        "models": models.order_by(m.c.model_id),
        "artifacts": select(a.c.version, a.c.name, a.c.blob).where(a.c.model_id == bindparam("m")),
        "versions": select(v).where(v.c.model_id == bindparam("m")).order_by(v.c.version),
    }
