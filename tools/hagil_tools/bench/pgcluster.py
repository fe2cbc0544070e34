"""A real, throw-away PostgreSQL (`hagil bench cluster`): initdb + pg_ctl in a temp dir.

The tests use it too (tests/postgres_cluster.py): one fixture, in the tools, not in the service.

``initdb`` + ``pg_ctl start`` in a temporary directory, listening on a free loopback port only.
PostgreSQL refuses to run as root, so as root the directory is handed to the ``postgres`` user and
the binaries run through ``runuser -u postgres --``. Durability is off (fsync, synchronous_commit)
because the cluster is deleted at the end; the registry's transactions and locks are unchanged.
``create_database`` gives each user (each test) a database of its own.

Binaries: ``scripts/install.sh --test-tools`` installs Debian's postgresql (under
/usr/lib/postgresql/<major>/bin).
"""

from __future__ import annotations

import glob
import os
import pwd
import shutil
import subprocess
import tempfile
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from hagil_tools.bench.ports import free_port as _free_port


def pg_bin_dir() -> Path | None:
    for candidate in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if Path(candidate, "initdb").is_file() and Path(candidate, "pg_ctl").is_file():
            return Path(candidate)
    found = shutil.which("pg_ctl")
    return Path(found).parent if found else None


PG_BIN = pg_bin_dir()


class Cluster:
    """A running PostgreSQL server; ``url(db)`` names one of its databases."""

    def __init__(self, root: Path | None = None, external: str | None = None) -> None:
        self.external = external
        self.root = root
        self.port = 0
        self.log = root / "postgres.log" if root else None

    def _run(self, *argv: str) -> subprocess.CompletedProcess[str]:
        assert PG_BIN is not None
        cmd = [str(PG_BIN / argv[0]), *argv[1:]]
        if os.geteuid() == 0:
            cmd = ["runuser", "-u", "postgres", "--", *cmd]
        return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=False)

    def start(self) -> Cluster:
        assert self.root is not None
        data = self.root / "data"
        if os.geteuid() == 0:
            pw = pwd.getpwnam("postgres")
            os.chown(self.root, pw.pw_uid, pw.pw_gid)
        r = self._run("initdb", "-D", str(data), "-A", "trust", "-U", "postgres", "-E", "UTF8", "--no-sync")
        if r.returncode:
            raise RuntimeError(f"initdb failed: {r.stderr or r.stdout}")
        for _attempt in range(3):  # another process may take the free port before we bind it
            self.port = _free_port()
            opts = (
                f"-p {self.port} -c listen_addresses=127.0.0.1 -k {self.root} -c fsync=off "
                "-c synchronous_commit=off -c full_page_writes=off -c max_connections=300"
            )
            r = self._run(
                "pg_ctl", "-D", str(data), "-l", str(self.log), "-o", opts, "-w", "-t", "60", "start"
            )
            if r.returncode == 0:
                return self
        raise RuntimeError(f"pg_ctl start failed: {r.stderr or r.stdout}\n{self.log_text()}")

    def log_text(self) -> str:
        return self.log.read_text(errors="replace") if self.log and self.log.exists() else ""

    def stop(self) -> None:
        if self.external or self.root is None:
            return
        self._run("pg_ctl", "-D", str(self.root / "data"), "-m", "immediate", "-w", "stop")

    def url(self, db: str = "postgres") -> str:
        if self.external:
            base, _, _ = self.external.rpartition("/")
            return f"{base}/{db}"
        return f"postgresql://postgres@127.0.0.1:{self.port}/{db}"

    def create_database(self) -> str:
        import psycopg

        name = "t_" + uuid.uuid4().hex[:12]
        with psycopg.connect(self.url(), autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)


@contextmanager
def throwaway_postgres() -> Iterator[Cluster]:
    """A started cluster, stopped and deleted afterwards."""
    if PG_BIN is None:
        raise RuntimeError("PostgreSQL is not installed (scripts/install.sh --test-tools installs it)")
    root = Path(tempfile.mkdtemp(prefix="hagil-pg-"))
    cluster = Cluster(root)
    try:
        cluster.start()
        yield cluster
    finally:
        cluster.stop()
        shutil.rmtree(root, ignore_errors=True)
