"""`hagil bench cluster` end to end on a tiny budget: the JSON has the issue's keys, and the race and
kill trials (real replicas, a real PostgreSQL, real SIGKILLs) lost, duplicated and half-wrote nothing.
The timings themselves are not asserted (they belong to the benchmark, not to a unit test)."""

from __future__ import annotations

import json

from postgres_cluster import needs_postgres

from hagil_service.cli.main import main

pytestmark = needs_postgres


def test_bench_cluster_reports_every_key_and_no_loss(tmp_path, postgres_url, capsys):
    out = tmp_path / "cluster.json"
    small = ["--commits", "3", "--train-commits", "2", "--jobs", "4", "--kills", "2", "--threads", "2",
             "--duration", "0.5"]  # fmt: skip
    argv = ["bench", "cluster", "--replicas", "2", "--postgres", postgres_url, *small,
            "--latency-calls", "20", "--json", str(out)]  # fmt: skip
    assert main(argv) == 0
    r = json.loads(out.read_text())
    for key in ("propagation_ms", "versions_lost", "versions_duplicated", "half_versions", "jobs_committed",
                "jobs_failed", "throughput"):  # fmt: skip
        assert key in r, key
    assert set(r["propagation_ms"]) >= {"p50", "p99"} and r["propagation_ms"]["n"] == 3
    assert set(r["throughput"]) == {"replicas_1", "replicas_n"}
    assert r["throughput"]["replicas_1"] > 0 and r["throughput"]["replicas_n"] > 0
    assert r["versions_lost"] == 0 and r["versions_duplicated"] == 0 and r["race_versions_contiguous"]
    assert r["race_jobs_committed"] == 4 and r["race_errors"] == []
    assert r["half_versions"] == 0 and r["kill_versions_contiguous"]
    assert r["jobs_committed"] + r["jobs_failed"] == 2 and r["jobs_unclear"] == 0
    rows = r["kill_job_rows"]  # the job table agrees: each killed job failed with the reason, none open
    assert rows["open"] == 0 and rows["failed"] == r["jobs_failed"]
    assert rows["committed"] == r["jobs_committed"]
    assert r["propagation_train_ms"]["n"] == 2
    assert set(r["predict_p50_ms"]) >= {"sqlite", "postgres", "sqlite_b", "postgres_over_sqlite"}
    assert "propagation_ms.p50" in capsys.readouterr().out


def test_a_picked_port_is_free_and_below_the_ephemeral_range() -> None:
    """A client socket can never take it between the pick and the server's bind."""
    import socket

    from hagil_tools.bench.ports import RANGE_FILE, free_port

    low = int(RANGE_FILE.read_text().split()[0])
    ports = {free_port() for _ in range(20)}
    assert all(1024 <= p < low for p in ports) and len(ports) > 1
    with socket.socket() as s:  # and it really is free
        s.bind(("127.0.0.1", ports.pop()))
