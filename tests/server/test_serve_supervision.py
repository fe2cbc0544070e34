"""`hagil serve --workers` supervision (issue 22, item 10): a SIGKILLed supervisor's workers exit
and a restart on the same port works; one crash-looping worker is restarted with a growing pause
while the other keeps serving; a worker that already holds an older version serves the version the
other worker committed within a second (through the registry watcher: no miss, so no catch-up)."""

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
from collections.abc import Iterator
from pathlib import Path

from hardening_helpers import hands
from polling import alive, until
from service_helpers import write_config

from hagil_client import HagilClient

START_S = 240.0


@contextlib.contextmanager
def supervisor(
    tmp_path: Path, port: int = 0, name: str = "a"
) -> Iterator[tuple[subprocess.Popen, dict, Path]]:
    config = write_config(
        tmp_path / f"hagil-{name}.yaml",
        {
            "server": {"workers": 2, "grace_seconds": 2, "drain_seconds": 0},
            "storage": {"data_dir": str(tmp_path / "data")},
            "training": {"isolation": "thread"},
            "observability": {"metrics_port": 0},
            "model_defaults": {
                "backend": {"name": "precomputed"},
                "strategy_params": {"epochs_first": 5, "epochs_incremental": 2},
            },
        },
    )
    port_file, log_path = tmp_path / f"port-{name}.json", tmp_path / f"server-{name}.log"
    env = {k: v for k, v in os.environ.items() if k != "HAGIL_OBSERVABILITY__METRICS_PORT"}
    with log_path.open("wb") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "hagil_service.cli.main", "serve", "--config", str(config),
             "--port", str(port), "--port-file", str(port_file)],
            stdout=log, stderr=subprocess.STDOUT, env={**env, "PYTHONUNBUFFERED": "1"},
        )  # fmt: skip
    try:
        until(lambda: port_file.exists() or proc.poll() is not None, START_S, "the workers serve")
        assert proc.poll() is None, log_path.read_text()[-3000:]
        yield proc, json.loads(port_file.read_text()), log_path
    finally:
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(60)
            except subprocess.TimeoutExpired:
                proc.kill()
        for w in json.loads(port_file.read_text()).get("workers", []) if port_file.exists() else []:
            with contextlib.suppress(ProcessLookupError, TypeError):
                os.kill(w["pid"], signal.SIGKILL)  # never leak a worker, whatever failed


def _children(pid: int) -> set[int]:
    found: set[int] = set()
    for task in Path(f"/proc/{pid}/task").iterdir():
        with contextlib.suppress(OSError):
            found |= {int(p) for p in (task / "children").read_text().split()}
    return found


def test_a_sigkilled_supervisors_workers_exit_and_a_restart_on_the_port_works(tmp_path: Path) -> None:
    with supervisor(tmp_path) as (proc, info, _):
        pids = [w["pid"] for w in info["workers"]]
        port = info["port"]
        proc.kill()  # SIGKILL: the supervisor cannot pass anything on
        proc.wait(10)
        until(lambda: not any(alive(p) for p in pids), 60, "the orphaned workers exit")
    with supervisor(tmp_path, port=port, name="b") as (_, again, _):
        assert again["port"] == port
        with HagilClient(f"127.0.0.1:{port}") as client:
            client.wait_until_serving(30)


def test_a_crash_looping_worker_backs_off_while_the_other_keeps_serving(tmp_path: Path) -> None:
    with supervisor(tmp_path) as (proc, info, log_path):
        target = f"127.0.0.1:{info['port']}"
        with HagilClient(target) as client:
            client.add_class({"a": hands("a"), "b": hands("b")})
        keep = info["workers"][0]["pid"]
        killed: set[int] = set()
        while len(killed) < 5:  # each new worker 1 is killed as soon as it appears: quick deaths

            def restarted() -> set[int]:
                return {p for p in _children(proc.pid) - {keep} - killed if alive(p)}

            for v in until(restarted, 90, "worker 1 restarted"):
                os.kill(v, signal.SIGKILL)
                killed.add(v)
            assert proc.poll() is None, log_path.read_text()[-2000:]
            with HagilClient(target) as client:  # a new connection lands on a live worker
                assert client.predict(landmarks=hands("a", 1)).hands[0].label == "a"
        assert alive(keep) and proc.poll() is None
        assert "the other workers keep serving" in log_path.read_text()


def _classes(metrics_port: int, model_id: str) -> float:
    text = urllib.request.urlopen(f"http://127.0.0.1:{metrics_port}/metrics", timeout=10).read().decode()
    found = re.search(rf'^hagil_model_classes\{{model_id="{model_id}"\}} (\S+)$', text, re.M)
    return float(found.group(1)) if found else 0.0


def test_a_worker_holding_an_older_version_serves_the_new_one_within_a_second(tmp_path: Path) -> None:
    with supervisor(tmp_path) as (_, info, _):
        ports = [w["metrics_port"] for w in info["workers"]]
        target = f"127.0.0.1:{info['port']}"
        with HagilClient(target) as client:
            client.add_class({"a": hands("a"), "b": hands("b")}, model_id="fleet")
            # both workers hold version 1 (the classes of the version each has loaded)
            until(lambda: all(_classes(p, "fleet") == 2 for p in ports), 30, "both workers load version 1")
            client.add_class({"c": hands("c")}, model_id="fleet")
            t0 = time.monotonic()
        until(lambda: all(_classes(p, "fleet") == 3 for p in ports), 1.0, "both workers serve version 2")
        assert time.monotonic() - t0 < 1.0
