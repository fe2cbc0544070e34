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

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict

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
    """The job table's statements, shared by the SQLite and PostgreSQL catalogues.

    Written with ``?`` placeholders and ``{t}`` / ``{now}`` for the table and the database's clock;
    a catalogue supplies ``_job_rows`` (run one statement, in a transaction when it writes, and
    return its rows as dicts) and, for its commit, ``_commit_job``.
    """

    _JOBS_TABLE = "jobs"
    _NOW = "0"

    def _job_rows(self, sql: str, args: tuple[Any, ...] = (), *, write: bool = False) -> list[dict[str, Any]]:
        raise NotImplementedError

    def _sql(self, sql: str) -> str:
        return sql.format(t=self._JOBS_TABLE, now=self._NOW)

    @staticmethod
    def job_of(row: dict[str, Any]) -> JobRecord:
        return JobRecord(**{k: v for k, v in row.items() if k in JobRecord.model_fields})

    def _jobs(self, sql: str, args: tuple[object, ...] = (), *, write: bool = False) -> list[JobRecord]:
        return [self.job_of(r) for r in self._job_rows(self._sql(sql), args, write=write)]

    def add_job(
        self, job_id: str, model_id: str, operation: str, replica: str, session: int | None = None
    ) -> JobRecord:
        """Record a job as ``queued``; its ``seq`` orders it after every job of the model recorded
        before. ``session``: the replica's presence session (``presence``), None without one."""
        [job] = self._jobs(
            "INSERT INTO {t} (job_id, model_id, operation, replica, state, created_at, heartbeat_at,"
            " replica_session) VALUES (?, ?, ?, ?, 'queued', {now}, {now}, ?) RETURNING *",
            (job_id, model_id, operation, replica, session),
            write=True,
        )
        return job

    def presence(self) -> int | None:
        """A database session that lives as long as this process (PostgreSQL), recorded with the
        jobs it queues so their replica's death is seen at once; None where there is none."""
        return None

    def start_job(self, job_id: str, lock_session: int | None = None) -> JobRecord | None:
        """``queued`` -> ``running`` (``lock_session``: the database session holding the model's lock);
        None when the job is no longer queued (another replica failed it meanwhile)."""
        rows = self._jobs(
            "UPDATE {t} SET state = 'running', started_at = {now}, heartbeat_at = {now}, lock_session = ?"
            " WHERE job_id = ? AND state = 'queued' RETURNING *",
            (lock_session, job_id),
            write=True,
        )
        return rows[0] if rows else None

    def end_job(self, job_id: str, state: JobState, reason: str = "", version: int = 0) -> bool:
        """Write an open job's end; False when it had already ended (e.g. committed by its commit)."""
        if state not in FINAL_STATES:
            raise ValueError(f"not a final job state: {state!r}")
        rows = self._jobs(
            "UPDATE {t} SET state = ?, reason = ?, version = ?, finished_at = {now}"
            " WHERE job_id = ? AND state IN ('queued', 'running') RETURNING *",
            (state, reason[:MAX_REASON], version, job_id),
            write=True,
        )
        return bool(rows)

    def heartbeat_jobs(self, job_ids: list[str], session: int | None = None) -> None:
        """Mark the jobs alive now; ``session``: the replica's presence session, re-stamped on its
        queued jobs (it changes when the connection was replaced)."""
        for start in range(0, len(job_ids), 500):  # one statement per 500 open jobs
            chunk = job_ids[start : start + 500]
            marks = ", ".join("?" * len(chunk))
            self._job_rows(
                self._sql(
                    "UPDATE {t} SET heartbeat_at = {now}, replica_session = coalesce(?, replica_session)"
                    f" WHERE job_id IN ({marks}) AND state IN ('queued', 'running')"
                ),
                (session, *chunk),
                write=True,
            )

    def get_job(self, job_id: str) -> JobRecord | None:
        rows = self._jobs("SELECT * FROM {t} WHERE job_id = ?", (job_id,))
        return rows[0] if rows else None

    def list_jobs(self, model_id: str, limit: int = 50) -> list[JobRecord]:
        """The model's jobs, newest first."""
        return self._jobs("SELECT * FROM {t} WHERE model_id = ? ORDER BY seq DESC LIMIT ?", (model_id, limit))

    def open_jobs(self) -> list[JobRecord]:
        """Every job still queued or running, oldest first."""
        return self._jobs("SELECT * FROM {t} WHERE state IN ('queued', 'running') ORDER BY seq")

    def first_open_job(self, model_id: str) -> JobRecord | None:
        """The model's oldest job still queued or running: the one whose turn it is."""
        rows = self._jobs(
            "SELECT * FROM {t} WHERE model_id = ? AND state IN ('queued', 'running') ORDER BY seq LIMIT 1",
            (model_id,),
        )
        return rows[0] if rows else None

    def fail_orphans(self, model_id: str, keep: str) -> list[JobRecord]:
        """Called holding the model's training lock: every other ``running`` job of the model lost
        that lock, so its replica stopped; mark them failed."""
        return self._jobs(
            "UPDATE {t} SET state = 'failed', finished_at = {now}, reason = 'replica ' || replica || ?"
            " WHERE model_id = ? AND state = 'running' AND job_id <> ? RETURNING *",
            (_died_suffix(LOST_LOCK), model_id, keep),
            write=True,
        )

    def prune_jobs(self, older_than_seconds: float, dry_run: bool = False) -> int:
        """Delete the rows of jobs that ended more than ``older_than_seconds`` ago; how many (would) go."""
        where = " WHERE state NOT IN ('queued', 'running') AND coalesce(finished_at, created_at) < {now} - ?"
        if dry_run:
            rows = self._job_rows(self._sql("SELECT count(*) AS n FROM {t}" + where), (older_than_seconds,))
            return int(rows[0]["n"])
        gone = self._job_rows(
            self._sql("DELETE FROM {t}" + where + " RETURNING job_id"), (older_than_seconds,), write=True
        )
        return len(gone)

    def sweep_jobs(self, stale_seconds: float) -> list[JobRecord]:
        """Mark failed the open jobs whose replica stopped heartbeating them for ``stale_seconds``."""
        return self._jobs(
            "UPDATE {t} SET state = 'failed', finished_at = {now}, reason = 'replica ' || replica || ?"
            " WHERE state IN ('queued', 'running') AND heartbeat_at < {now} - ? RETURNING *",
            (_stale_suffix(stale_seconds), stale_seconds),
            write=True,
        )
