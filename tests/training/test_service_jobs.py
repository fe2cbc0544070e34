"""The job table through the service on the embedded SQLite registry: every job's row ends as what
happened to it (committed with its version, validated, failed with the reason, cancelled), any
ModelManager on the same registry reads it, and a job of a process that died is failed by the next
job of the model.
"""

from __future__ import annotations

import pytest
from service_helpers import requires_landmarks
from test_service_core import GatedExecutor, settings, spec

from hagil_service.common.errors import InvalidInputError, NotFoundError
from hagil_service.registry import ModelRegistry
from hagil_service.server.manager import ModelManager

pytestmark = requires_landmarks


@pytest.fixture
def manager(tmp_path):
    gated = GatedExecutor()
    m = ModelManager(settings(tmp_path), executor=gated)
    m.start()
    m.gated = gated  # type: ignore[attr-defined]
    yield m
    gated.gate.set()
    m.shutdown(5)


def test_each_jobs_row_ends_as_the_job_did(manager, tmp_path) -> None:
    manager.gated.gate.set()
    first = manager.submit_add_class(spec("a", "b"))
    record = first.wait(60)
    dry = manager.submit_add_class(spec("c", validate_only=True))
    assert [e.stage for e in dry.events()][-1] == "validated"  # a dry run ends without a version
    refused = manager.submit_lifecycle(spec(operation="rename", arguments={"class": "zz", "new_name": "y"}))
    with pytest.raises(NotFoundError):
        refused.wait(60)
    rows = {j.job_id: j for j in manager.list_jobs("default")}
    assert (rows[first.id].state, rows[first.id].version, rows[first.id].operation) == ("committed", 1, "add")
    assert rows[dry.id].state == "validated" and rows[dry.id].version == 0
    assert rows[refused.id].state == "failed" and rows[refused.id].operation == "rename"
    assert rows[refused.id].reason.startswith("NOT_FOUND: ") and "'zz'" in rows[refused.id].reason
    assert manager.get_job("default", first.id).version == record.version
    with pytest.raises(NotFoundError, match="has no job"):
        manager.get_job("other", first.id)  # a job is looked up under its own model
    with pytest.raises(InvalidInputError):
        manager.list_jobs("bad id!")
    assert [j.seq for j in manager.list_jobs("default")] == sorted(
        (j.seq for j in manager.list_jobs("default")), reverse=True
    )


def test_a_job_cancelled_while_queued_is_recorded_cancelled(manager) -> None:
    running = manager.submit_add_class(spec("a", "b"))
    assert manager.gated.entered.wait(30)  # the first job holds the model (training)
    waiting = manager.submit_add_class(spec("c"))
    assert waiting.cancel("the caller cancelled the request before it started")
    manager.gated.gate.set()
    running.wait(60)
    manager.submit_add_class(spec("d")).wait(60)  # after the cancelled one left the queue
    row = manager.get_job("default", waiting.id)
    assert row.state == "cancelled" and "cancelled the request" in row.reason


def test_the_next_job_fails_the_running_job_of_a_process_that_died(manager, tmp_path) -> None:
    manager.gated.gate.set()
    manager.submit_add_class(spec("a", "b")).wait(60)
    other = ModelRegistry.open(tmp_path / "data")  # a second process on the same file ...
    try:
        other.catalogue.add_job("ghost", "default", "add", "dead-replica")
        other.catalogue.start_job("ghost")  # ... that started a job and died (its flock went with it)
    finally:
        other.close()
    job = manager.submit_add_class(spec("c"))
    assert job.wait(60).version == 2
    ghost = manager.get_job("default", "ghost")
    assert ghost.state == "failed"
    assert ghost.reason.startswith("replica dead-replica stopped while training")
    assert manager.get_job("default", job.id).state == "committed"
