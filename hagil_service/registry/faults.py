"""Storage failures of the registry's write path: clear errors, and fault points to test them.

``storage_errors`` turns what the OS or SQLite (also through SQLAlchemy) raise while a commit
writes (disk full, read-only or vanished data directory, I/O errors) into errors with a status
code and a message saying that nothing was committed: RESOURCE_EXHAUSTED when the disk is full,
FAILED_PRECONDITION otherwise. The version that was current stays current and keeps serving.

``fault_point`` marks places on the write path where tests inject failures or delays. It does
nothing unless the ``HAGIL_FAULTS`` environment variable (or ``set_faults``) configures it, as
``point=action[,point=action...]`` with ``action`` one of ``sleep:SECONDS``, ``enospc``, ``erofs``,
``eio``, ``emfile``, ``kill`` (SIGKILL this process: the crash tests). Points: ``blob.write``
(before a file is written), ``commit.after_blobs`` (files written, catalogue not yet touched),
``catalogue.commit`` (inside the catalogue transaction, just before COMMIT; also in a model
deletion's), an erasure's steps (``ERASE_POINTS``, lifecycle/erasure.py), ``delete.after_journal``
and ``delete.after_catalogue`` (a model deletion's journal written; its rows deleted, its files not
yet), ``jobs.turn`` (a job asks for its turn) and ``jobs.end`` (a job's end is written).
``ACTION*N`` fires N times, then the point is quiet (a transient failure). A reached point prints
``hagil-fault: POINT ACTION`` on stderr, so a test driving a server process knows where it is.
Never set ``HAGIL_FAULTS`` in production.
"""

from __future__ import annotations

import errno
import os
import signal
import sqlite3
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager

from sqlalchemy import exc as sa_exc

from hagil_service.common.errors import FailedPreconditionError, InvalidInputError, ResourceExhaustedError

ERASE_POINTS: tuple[str, ...] = (
    "erase.planned",  # the rewritten versions' files written, nothing else touched
    "erase.journaled",  # the files to delete journaled, the catalogue not yet touched
    "erase.catalogue",  # inside the erasure's one catalogue transaction, before COMMIT
    "erase.committed",  # committed, no old file deleted yet
    "erase.deleting",  # committed, the first old file deleted
)
POINTS: tuple[str, ...] = (
    "blob.write",
    "commit.after_blobs",
    "catalogue.commit",
    "delete.after_journal",
    "delete.after_catalogue",
    *ERASE_POINTS,
)
_ERRNO = {"enospc": errno.ENOSPC, "erofs": errno.EROFS, "eio": errno.EIO}
_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EFBIG})
_SQLITE_FULL = 13
# the job table's writes (service/journal.py): a transient EMFILE must not leave a job open forever
POINTS = POINTS + ("jobs.turn", "jobs.end")
_ERRNO["emfile"] = errno.EMFILE


class StorageFullError(ResourceExhaustedError):
    """The registry's disk (or quota) is full; nothing was committed."""


class StorageUnavailableError(FailedPreconditionError):
    """The registry's storage cannot be written (read-only, missing, I/O error); nothing was committed."""


def parse_faults(spec: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        point, sep, action = item.partition("=")
        if not sep or point not in POINTS:
            raise InvalidInputError(f"HAGIL_FAULTS: {item!r} is not POINT=ACTION with POINT in {POINTS}")
        base, star, times = action.partition("*")
        if base not in _ERRNO and base != "kill" and not base.startswith("sleep:"):
            raise InvalidInputError(f"HAGIL_FAULTS: unknown action {action!r}")
        if base.startswith("sleep:"):
            float(base[6:])
        if star and not (times.isdigit() and int(times) > 0):
            raise InvalidInputError(f"HAGIL_FAULTS: {action!r}: after '*' comes how many times (1 or more)")
        out[point] = action
    return out


_faults: dict[str, str] = parse_faults(os.environ.get("HAGIL_FAULTS", ""))
_fired: dict[str, int] = {}  # how often each point fired (for ``ACTION*N``)


def set_faults(spec: str | dict[str, str] | None) -> None:
    """Configure fault points in this process (tests); None or "" turns them all off."""
    global _faults
    _faults = (
        parse_faults(spec)
        if isinstance(spec, str)
        else parse_faults(",".join(f"{k}={v}" for k, v in (spec or {}).items()))
    )
    _fired.clear()


def fault_point(name: str) -> None:
    """Inject the configured fault at ``name`` (a no-op unless configured)."""
    if not _faults:
        return
    action = _faults.get(name)
    if action is None:
        return
    action, star, times = action.partition("*")
    if star:
        if _fired.get(name, 0) >= int(times):
            return
        _fired[name] = _fired.get(name, 0) + 1
    print(f"hagil-fault: {name} {action}", file=sys.stderr, flush=True)
    if action.startswith("sleep:"):
        time.sleep(float(action[6:]))
        return
    if action == "kill":
        os.kill(os.getpid(), signal.SIGKILL)
    code = _ERRNO[action]
    raise OSError(code, f"{os.strerror(code)} (injected at {name})")


def _describe(exc: BaseException) -> tuple[bool, str]:
    """(disk full?, what happened) for an OS or SQLite error."""
    if isinstance(exc, OSError):
        full = exc.errno in _FULL_ERRNOS
        where = f" ({exc.filename})" if exc.filename else ""
        return full, f"{exc.strerror or exc}{where}"
    code = getattr(exc, "sqlite_errorcode", None)
    text = str(exc)
    return code == _SQLITE_FULL or "disk is full" in text, f"catalogue: {text}"


@contextmanager
def storage_errors(action: str) -> Iterator[None]:
    """Re-raise storage failures inside the block as StorageFullError / StorageUnavailableError."""
    try:
        yield
    except (OSError, sqlite3.OperationalError, sa_exc.OperationalError) as exc:
        if isinstance(exc, sa_exc.OperationalError) and not isinstance(exc.orig, sqlite3.OperationalError):
            raise  # not SQLite's (PostgreSQL's connection errors are the catalogue's db_errors)
        full, what = _describe(exc.orig if isinstance(exc, sa_exc.OperationalError) and exc.orig else exc)
        cls = StorageFullError if full else StorageUnavailableError
        kind = "the registry's storage is full" if full else "the registry's storage cannot be written"
        raise cls(f"{action} failed, nothing was committed: {kind}: {what}") from exc
