"""`hagil registry gc` prunes the rows of jobs that ended longer ago than the retention (issue 22,
item 14), on SQLite and on PostgreSQL; open jobs and recent ones stay."""

from __future__ import annotations

import json

import pytest
from postgres_cluster import needs_postgres
from sqlalchemy import update

from hagil_service.cli.main import main
from hagil_service.registry import ModelRegistry

DAY = 86400.0


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=needs_postgres)])
def registry_at(request, tmp_path):
    if request.param == "sqlite":
        return ModelRegistry.open(tmp_path / "data"), ("--data-dir", str(tmp_path / "data"))
    url = request.getfixturevalue("postgres_url")
    return ModelRegistry.connect(url), ("--url", url)


def _age(reg: ModelRegistry, job_id: str, days: float) -> None:
    """Move a job's times ``days`` into the past (as if it had ended then)."""
    cat = reg.catalogue
    j, back = cat.t.jobs, days * DAY  # type: ignore[attr-defined]
    cat._run_jobs(  # type: ignore[attr-defined]
        update(j)
        .where(j.c.job_id == job_id)
        .values(
            created_at=j.c.created_at - back,
            finished_at=j.c.finished_at - back,
            heartbeat_at=j.c.heartbeat_at - back,
        ),
        write=True,
    )


def test_gc_prunes_finished_job_rows_older_than_the_retention(registry_at, capsys):
    reg, where = registry_at
    cat = reg.catalogue
    for job_id, state in (("old-done", "committed"), ("old-failed", "failed"), ("new-done", "cancelled")):
        cat.add_job(job_id, "m", "add", "r1")
        cat.end_job(job_id, state, "")
    cat.add_job("old-open", "m", "add", "r1")  # still queued: never pruned, however old
    for job_id in ("old-done", "old-failed", "old-open"):
        _age(reg, job_id, 40)
    reg.close()

    assert main(["registry", *where, "gc", "--dry-run", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pruned_jobs"] == 2
    assert main(["registry", *where, "gc", "--keep-jobs-days", "50", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["pruned_jobs"] == 0  # the flag overrides the default (30)
    assert main(["registry", *where, "gc"]) == 0
    assert "and 2 finished job row(s)" in capsys.readouterr().out

    again = ModelRegistry.connect(where[1]) if where[0] == "--url" else ModelRegistry.open(where[1])
    try:
        left = sorted(j.job_id for j in again.catalogue.list_jobs("m", 50))
        assert left == ["new-done", "old-open"]
    finally:
        again.close()
