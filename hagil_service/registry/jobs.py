"""The job table: a row per AddClass / lifecycle job, shared by every replica of a registry.

A replica that receives a job records it (``queued``), marks it ``running`` once it holds the
model's training lock and it is the oldest open job of the model (the cluster-wide turn), and
heartbeats it while it is open. The commit's own transaction marks it ``committed`` with its
version (``Catalogue.insert_version(job_id=...)``), so a job row never says "committed" without
its version, nor "running" for a job whose version exists. Whatever the job ends as otherwise
(``failed``, ``cancelled``, ``validated`` for a dry run) is written when it ends.

A replica that dies cannot write its jobs' end. Whichever replica notices first marks them
``failed`` with the reason (``sweep`` / ``orphans``):

- the next job of the model, once it holds the model's lock: any other ``running`` job of that
  model lost its lock, which only happens when its replica's process or database session ended
  (the lock is a PostgreSQL session lock, or an flock beside the SQLite file);
- every replica's journal thread, every few seconds: open jobs whose heartbeat is older than the
  stale limit, and (PostgreSQL) running jobs whose database session holding the lock is gone.

Such a job committed nothing (see above), and its commit, should the replica come back from a
network partition and try, is refused (``VersionConflictError``): the row is authoritative.
Jobs are failed, not taken over: a job's samples live only in the memory of the replica that
received them (they are not stored durably with the job), so the client that sent them is told
and sends them again (docs/DEPLOY.md).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict
from sqlalchemy import Connection, Executable, Integer, delete, func, literal, select, update

from hagil_service.registry.schema import Tables, db_now
from hagil_service.registry.storage import VersionConflictError

JobState = Literal["queued", "running", "committed", "validated", "failed", "cancelled"]
OPEN_STATES: tuple[JobState, ...] = ("queued", "running")
FINAL_STATES: tuple[JobState, ...] = ("committed", "validated", "failed", "cancelled")
MAX_REASON = 2000


class JobRecord(BaseModel):
    """One job as the registry knows it; times are seconds since the epoch (the database's clock)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    job_id: str
    seq: int  # cluster-wide submission order
    model_id: str
    operation: str  # "add", "update", "remove", "rename", "merge", "erase"
    replica: str  # the replica that received it
    state: JobState
    reason: str = ""
    version: int = 0  # the committed version (0: none)
    created_at: float
    started_at: float | None = None
    finished_at: float | None = None
    heartbeat_at: float

    @property
    def open(self) -> bool:
        return self.state in OPEN_STATES


def died_while_running(replica: str, how: str) -> str:
    return f"replica {replica} stopped while training ({how}); nothing was committed, send the job again"


def stopped_heartbeating(replica: str, seconds: float) -> str:
    return (
        f"replica {replica} stopped heartbeating the job for more than {seconds:.0f} s; "
        "nothing was committed, send the job again"
    )


LOST_LOCK = "its training lock was released: the process or its database session ended"
SESSION_GONE = "its database session holding the model's lock is gone"
GONE_BEFORE_START = (
    "replica {} stopped before the job started (its database session ended); nothing was committed"
)


def job_lost(job_id: str, found: JobRecord | None) -> VersionConflictError:
    """The commit of a job that the registry no longer lists as running (another replica failed it)."""
    if found is None:
        return VersionConflictError(f"job {job_id} is not in the registry's job table; nothing was committed")
    return VersionConflictError(
        f"job {job_id} is {found.state} in the registry ({found.reason or 'no reason'}); "
        "nothing was committed"
    )


def _died_suffix(how: str) -> str:
    return died_while_running("", how)[len("replica ") :]


def _stale_suffix(seconds: float) -> str:
    return stopped_heartbeating("", seconds)[len("replica ") :]


class SQLJobTable:
    """The job table's statements (SQLAlchemy Core), one code path for SQLite and PostgreSQL.

    A catalogue supplies ``t`` (its tables) and ``_run_jobs`` (run one statement, in a transaction
    when it writes, and return its rows as mappings); its commit calls ``_commit_job``.
    """

    t: Tables

    def _run_jobs(
        self,
        stmt: Executable,
        *,
        write: bool = False,
        prepare: Callable[[Connection], object] | None = None,
    ) -> list[Mapping[Any, Any]]:
        raise NotImplementedError

    @staticmethod
    def job_of(row: Mapping[Any, Any]) -> JobRecord:
        return JobRecord(**{k: v for k, v in row.items() if k in JobRecord.model_fields})

    def _jobs(self, stmt: Executable, *, write: bool = False, **kw: Any) -> list[JobRecord]:
        return [self.job_of(r) for r in self._run_jobs(stmt, write=write, **kw)]

    def _commit_job(self, conn: Connection, job_id: str, version: int) -> None:
        """Inside the commit's transaction: the job ``running`` -> ``committed`` with its version."""
        j = self.t.jobs
        done = conn.execute(
            update(j)
            .where(j.c.job_id == job_id, j.c.state == "running")
            .values(state="committed", version=version, finished_at=db_now())
        )
        if done.rowcount != 1:
            row = conn.execute(select(j).where(j.c.job_id == job_id)).mappings().first()
            raise job_lost(job_id, self.job_of(row) if row else None)

    def _before_add_job(self, conn: Connection, model_id: str) -> None:
        """In ``add_job``'s transaction, before its insert (PostgreSQL: a per-model lock)."""

    def add_job(
        self, job_id: str, model_id: str, operation: str, replica: str, session: int | None = None
    ) -> JobRecord:
        """Record a job as ``queued``; its ``seq`` orders it after every job of the model recorded
        before. ``session``: the replica's presence session (``presence``), None without one."""
        j = self.t.jobs
        stmt = (
            j.insert()
            .values(
                job_id=job_id,
                model_id=model_id,
                operation=operation,
                replica=replica,
                state="queued",
                created_at=db_now(),
                heartbeat_at=db_now(),
                replica_session=session,
            )
            .returning(*j.c)
        )
        [job] = self._jobs(stmt, write=True, prepare=lambda conn: self._before_add_job(conn, model_id))
        return job

    def presence(self) -> int | None:
        """A database session that lives as long as this process (PostgreSQL), recorded with the
        jobs it queues so their replica's death is seen at once; None where there is none."""
        return None

    def start_job(self, job_id: str, lock_session: int | None = None) -> JobRecord | None:
        """``queued`` -> ``running`` (``lock_session``: the database session holding the model's lock);
        None when the job is no longer queued (another replica failed it meanwhile)."""
        j = self.t.jobs
        rows = self._jobs(
            update(j)
            .where(j.c.job_id == job_id, j.c.state == "queued")
            .values(state="running", started_at=db_now(), heartbeat_at=db_now(), lock_session=lock_session)
            .returning(*j.c),
            write=True,
        )
        return rows[0] if rows else None

    def end_job(self, job_id: str, state: JobState, reason: str = "", version: int = 0) -> bool:
        """Write an open job's end; False when it had already ended (e.g. committed by its commit)."""
        if state not in FINAL_STATES:
            raise ValueError(f"not a final job state: {state!r}")
        j = self.t.jobs
        rows = self._jobs(
            update(j)
            .where(j.c.job_id == job_id, j.c.state.in_(OPEN_STATES))
            .values(state=state, reason=reason[:MAX_REASON], version=version, finished_at=db_now())
            .returning(*j.c),
            write=True,
        )
        return bool(rows)

    def heartbeat_jobs(self, job_ids: list[str], session: int | None = None) -> None:
        """Mark the jobs alive now; ``session``: the replica's presence session, re-stamped on its
        queued jobs (it changes when the connection was replaced)."""
        j = self.t.jobs
        for start in range(0, len(job_ids), 500):  # one statement per 500 open jobs
            chunk = job_ids[start : start + 500]
            self._run_jobs(
                update(j)
                .where(j.c.job_id.in_(chunk), j.c.state.in_(OPEN_STATES))
                .values(
                    heartbeat_at=db_now(),
                    replica_session=func.coalesce(literal(session, Integer), j.c.replica_session),
                ),
                write=True,
            )

    def get_job(self, job_id: str) -> JobRecord | None:
        rows = self._jobs(select(self.t.jobs).where(self.t.jobs.c.job_id == job_id))
        return rows[0] if rows else None

    def list_jobs(self, model_id: str, limit: int = 50) -> list[JobRecord]:
        """The model's jobs, newest first."""
        j = self.t.jobs
        return self._jobs(select(j).where(j.c.model_id == model_id).order_by(j.c.seq.desc()).limit(limit))

    def open_jobs(self) -> list[JobRecord]:
        """Every job still queued or running, oldest first."""
        j = self.t.jobs
        return self._jobs(select(j).where(j.c.state.in_(OPEN_STATES)).order_by(j.c.seq))

    def first_open_job(self, model_id: str) -> JobRecord | None:
        """The model's oldest job still queued or running: the one whose turn it is."""
        j = self.t.jobs
        rows = self._jobs(
            select(j).where(j.c.model_id == model_id, j.c.state.in_(OPEN_STATES)).order_by(j.c.seq).limit(1)
        )
        return rows[0] if rows else None

    def _fail(self, reason: Any, *where: Any) -> list[JobRecord]:
        """Mark the jobs matching ``where`` failed with ``reason`` (an SQL expression)."""
        j = self.t.jobs
        stmt = update(j).where(*where).values(state="failed", finished_at=db_now(), reason=reason)
        return self._jobs(stmt.returning(*j.c), write=True)

    def _replica_reason(self, suffix: str, prefix: str = "replica ") -> Any:
        return literal(prefix) + self.t.jobs.c.replica + literal(suffix)

    def fail_orphans(self, model_id: str, keep: str) -> list[JobRecord]:
        """Called holding the model's training lock: every other ``running`` job of the model lost
        that lock, so its replica stopped; mark them failed."""
        j = self.t.jobs
        return self._fail(
            self._replica_reason(_died_suffix(LOST_LOCK)),
            j.c.model_id == model_id,
            j.c.state == "running",
            j.c.job_id != keep,
        )

    def prune_jobs(self, older_than_seconds: float, dry_run: bool = False) -> int:
        """Delete the rows of jobs that ended more than ``older_than_seconds`` ago; how many (would) go."""
        j = self.t.jobs
        ended = (
            j.c.state.not_in(OPEN_STATES),
            func.coalesce(j.c.finished_at, j.c.created_at) < db_now() - older_than_seconds,
        )
        if dry_run:
            rows = self._run_jobs(select(func.count().label("n")).select_from(j).where(*ended))
            return int(rows[0]["n"])
        return len(self._run_jobs(delete(j).where(*ended).returning(j.c.job_id), write=True))

    def sweep_jobs(self, stale_seconds: float) -> list[JobRecord]:
        """Mark failed the open jobs whose replica stopped heartbeating them for ``stale_seconds``."""
        j = self.t.jobs
        return self._fail(
            self._replica_reason(_stale_suffix(stale_seconds)),
            j.c.state.in_(OPEN_STATES),
            j.c.heartbeat_at < db_now() - stale_seconds,
        )
