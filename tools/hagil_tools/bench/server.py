"""`hagil serve` in a child process for the benchmarks: a free loopback port, a temporary registry.

Every server-side benchmark (service, load, abuse, export) measures a real `hagil serve`, started the
same way: its config written to a temporary directory, port 0 reported through a port file, its log
kept beside it for the error message when it does not start. Its /metrics takes a free port (or the
one the config names, or none: ``off``), never the default 9464 that the quick start's `hagil serve`
holds on this machine.
"""

from __future__ import annotations

import json
import os
import resource
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

START_TIMEOUT_S = 180.0


def _limit_open_files(n: int) -> None:
    """In the server's process: at most ``n`` descriptors (the abuse bench's fd-exhaustion attack)."""
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    resource.setrlimit(resource.RLIMIT_NOFILE, (min(n, hard), hard))


class BenchServer:
    """One `hagil serve` process; ``config`` is the YAML config as a dict (``storage.data_dir`` is set
    to a temporary folder unless given)."""

    def __init__(
        self,
        config: dict[str, Any],
        prefix: str = "hagil-bench-",
        stop_timeout: float = 60,
        max_open_files: int | None = None,
    ) -> None:
        self.tmp = tempfile.TemporaryDirectory(prefix=prefix)
        root = Path(self.tmp.name)
        self.data_dir = root / "data"
        storage = {"data_dir": str(self.data_dir), **config.get("storage", {})}
        self.config_path = root / "hagil.yaml"
        observability = {"metrics_port": 0, **config.get("observability", {})}  # a free port, not 9464
        full = {**config, "storage": storage, "observability": observability}
        self.config_path.write_text(json.dumps(full))  # JSON is YAML
        metrics = observability["metrics_port"]  # the environment's setting must not win over it
        env = {**os.environ, "HAGIL_OBSERVABILITY__METRICS_PORT": "off" if metrics is None else str(metrics)}
        port_file = root / "port.json"
        self.log_path = root / "server.log"
        self.log = self.log_path.open("wb")
        self.stop_timeout = stop_timeout
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "hagil_service.cli.main", "serve", "--config", str(self.config_path)]
            + ["--port", "0", "--port-file", str(port_file), "--log-level", "WARNING"],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env=env,
            preexec_fn=None if max_open_files is None else lambda: _limit_open_files(max_open_files),
        )
        end = time.monotonic() + START_TIMEOUT_S
        while not port_file.exists():
            if self.proc.poll() is not None or time.monotonic() > end:
                tail = self.log_tail()
                self.close()
                raise RuntimeError(f"bench server did not start; its log ends:\n{tail}")
            time.sleep(0.1)
        self.pid = self.proc.pid
        ports = json.loads(port_file.read_text())
        self.target = f"127.0.0.1:{ports['port']}"
        self.metrics_port: int | None = ports.get("metrics_port")

    def log_tail(self, chars: int = 2000) -> str:
        self.log.flush()
        return self.log_path.read_text(errors="replace")[-chars:]

    def errors_logged(self) -> int:
        """Lines the server logged at ERROR."""
        self.log.flush()
        return sum(" ERROR " in line for line in self.log_path.read_text(errors="replace").splitlines())

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(self.stop_timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self.log.close()
        self.tmp.cleanup()
