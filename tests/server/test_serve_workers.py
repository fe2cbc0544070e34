"""`hagil serve --workers N`: several serving processes on one port, following one SQLite registry.

Real processes, real sockets: the supervisor, its workers, the kernel's SO_REUSEPORT spread of new
connections, a commit by one worker served by the other, a killed worker restarted, a clean stop.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from polling import alive, until
from service_helpers import ServerProcess, landmarks, requires_landmarks, write_config

from hagil_client import HagilClient

pytestmark = requires_landmarks


def _predicts(metrics_port: int) -> float:
    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    found = re.search(r'^hagil_rpc_requests_total\{code="OK",rpc="Predict"[^}]*\} (\S+)$', text, re.M)
    return float(found.group(1)) if found else 0.0


@pytest.fixture
def two_workers(tmp_path: Path):  # type: ignore[no-untyped-def]
    config = write_config(
        tmp_path / "hagil.yaml",
        {
            "server": {"workers": 2, "grace_seconds": 5, "drain_seconds": 0},
            "storage": {"data_dir": str(tmp_path / "data")},
            "observability": {"metrics_port": 0},
            "model_defaults": {"strategy_params": {"epochs_first": 5, "epochs_incremental": 2}},
        },
    )
    server = ServerProcess(config, tmp_path / "server.log").start()
    yield server
    server.stop()


def test_workers_share_the_port_and_serve_each_others_commits(two_workers: ServerProcess) -> None:
    info = json.loads(two_workers.port_file.read_text())
    workers = info["workers"]
    assert len(workers) == 2 and len({w["pid"] for w in workers}) == 2
    assert all(alive(w["pid"]) for w in workers) and info["pid"] == two_workers.proc.pid  # type: ignore[union-attr]
    assert len({w["metrics_port"] for w in workers}) == 2  # one /metrics per worker
    with HagilClient(two_workers.target) as client:
        client.add_class({"a": landmarks("a"), "b": landmarks("b")}, model_id="fleet")
        newest = client.add_class({"c": landmarks("c")}, model_id="fleet").version
    probe = landmarks("c", (3,), 1)
    for _ in range(30):  # a new connection each time: the kernel picks the worker
        with HagilClient(two_workers.target) as client:

            def served_newest() -> bool:
                return client.predict(landmarks=probe, model_id="fleet").model_version == newest

            until(served_newest, 5.0, f"every worker serves version {newest}")
    served = [_predicts(w["metrics_port"]) for w in workers]
    assert all(n > 0 for n in served), f"Predicts per worker: {served}"  # both took connections


def test_a_second_supervisor_on_a_port_in_use_is_refused(two_workers: ServerProcess, tmp_path: Path) -> None:
    """Refused at once; if it is not (a regression), the test fails as soon as the second supervisor
    opens its registry, and its whole process group (supervisor and workers) is killed: no leak."""
    catalogue = tmp_path / "other" / "registry.sqlite3"
    errors = tmp_path / "second.err"
    with errors.open("w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hagil_service.cli.main", "serve", "--workers", "2",
             "--port", str(two_workers.port), "--data-dir", str(tmp_path / "other")],
            stdout=subprocess.DEVNULL, stderr=err, start_new_session=True,
        )  # fmt: skip
    try:
        deadline = time.monotonic() + 60
        while proc.poll() is None and not catalogue.exists() and time.monotonic() < deadline:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(0.05)
        assert proc.poll() is not None, "the second supervisor was not refused: it started serving"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)
    stderr = errors.read_text()
    assert proc.returncode == 2, stderr[-2000:]
    assert f"cannot listen on 127.0.0.1:{two_workers.port}: something already listens there" in stderr
    assert not catalogue.exists()


def test_a_killed_worker_is_replaced_and_a_sigterm_stops_them_all(two_workers: ServerProcess) -> None:
    workers = json.loads(two_workers.port_file.read_text())["workers"]
    victim = workers[0]["pid"]
    os.kill(victim, signal.SIGKILL)

    def replaced() -> list[int] | None:
        pids = [w["pid"] for w in json.loads(two_workers.port_file.read_text())["workers"]]
        return pids if victim not in pids and all(p and alive(p) for p in pids) else None

    pids = until(replaced, 120.0, "the supervisor starts a new worker and rewrites the port file")
    with HagilClient(two_workers.target) as client:
        client.wait_until_serving(30)
    assert "exited with code -9; restarting it" in two_workers.log.read_text()
    assert two_workers.stop() == 0
    assert not any(alive(p) for p in pids)


def test_workers_out_of_range_is_one_line_and_exit_2(tmp_path: Path) -> None:
    run = subprocess.run(
        [
            sys.executable,
            "-m",
            "hagil_service.cli.main",
            "serve",
            "--workers",
            "0",
            "--data-dir",
            str(tmp_path),
        ],  # fmt: skip
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert "--workers: expected an integer >= 1, got 0" in run.stderr
    assert not (tmp_path / "registry.sqlite3").exists()


def test_bench_service_measures_workers_beside_a_noop_server_of_as_many_processes(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    run = subprocess.run(
        [sys.executable, "-m", "hagil_service.cli.main", "bench", "service", "--server-workers", "2",
         "--requests", "40", "--seconds", "0.5", "--rounds", "2", "--clients", "4", "--processes", "2",
         "--jpeg-images", "0", "--skip-training", "--json", str(out)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    r = json.loads(out.read_text())
    assert r["server_workers"] == 2
    key = "throughput_4clients_batch1_calls_per_s"
    assert r[key] > 0 and r[f"noop_{key}"] > 0 and r[f"noop1_{key}"] > 0
    batched = "throughput_4clients_batch8"  # 8 hands a call, 63 values each (it once counted 12)
    for prefix in ("", "noop_", "noop1_"):
        calls = r[f"{prefix}{batched}_calls_per_s"]
        assert r[f"{prefix}{batched}_predictions_per_s"] == pytest.approx(8 * calls)
    for ceiling in ("noop", "noop1"):  # the median of the rounds' own ratios
        per_round = r[f"ratio_throughput_vs_{ceiling}_rounds"]
        assert len(per_round) == 2 and all(x > 0 for x in per_round)
        assert r[f"ratio_throughput_vs_{ceiling}"] == pytest.approx(sum(per_round) / 2, abs=1e-3)


def test_a_sigterm_while_the_workers_start_stops_them_and_exits_0(tmp_path: Path) -> None:
    proc = subprocess.Popen(
        [sys.executable, "-m", "hagil_service.cli.main", "serve", "--workers", "2", "--port", "0",
         "--data-dir", str(tmp_path / "data"), "--metrics-port", "off"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
    )  # fmt: skip
    children = Path(f"/proc/{proc.pid}/task/{proc.pid}/children")

    def workers_started() -> list[int] | None:
        pids = [int(p) for p in children.read_text().split()] if children.exists() else []
        return pids if len(pids) >= 2 else None

    try:
        pids = until(workers_started, 60.0, "the supervisor starts two workers")
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 0, proc.stderr.read().decode()[-2000:]  # type: ignore[union-attr]
        assert not any(alive(p) for p in pids)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
