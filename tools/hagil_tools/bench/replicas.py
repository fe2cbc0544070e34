"""Several real `hagil serve` replicas on one machine (tests of a rolling restart, `hagil bench cluster`).

Importing torch takes seconds here and a rolling restart starts servers again and again, so one
warm launcher process imports everything once and forks each replica from it. Each child runs the
real ``hagil serve`` main (its own gRPC server, registry connections, signal handlers) and is
stopped with SIGTERM (a drain) or SIGKILL like any process.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

from hagil_tools.bench.ports import free_port

LAUNCHER = textwrap.dedent(
    """
    import json, os, sys
    import hagil_service.cli.main as cli
    import hagil_service.server.server  # noqa: F401 - torch, grpc: imported once, before forking
    for line in sys.stdin:
        cmd, arg = line.split(" ", 1)
        if cmd == "start":
            argv, log, env = json.loads(arg)
            pid = os.fork()
            if pid == 0:
                os.environ.update(env)
                from hagil_service.registry import faults
                faults.set_faults(os.environ.get("HAGIL_FAULTS", ""))
                fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
                os._exit(cli.main(argv))
            print(pid, flush=True)
        elif cmd == "wait":
            status = os.waitpid(int(arg), 0)[1]
            print(os.waitstatus_to_exitcode(status), flush=True)
    """
)


class Replica:
    """One `hagil serve` child on a fixed loopback port (so a restarted replica keeps its address)."""

    def __init__(
        self, launcher: Launcher, name: str, config: Path, port: int, env: dict[str, str] | None = None
    ) -> None:
        self.launcher, self.name, self.config, self.port = launcher, name, config, port
        self.env = dict(env or {})  # e.g. HAGIL_FAULTS for this replica only
        self.log = config.with_name(f"{name}.log")
        self.port_file = config.with_name(f"{name}.port")
        self.pid = 0

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def alive(self) -> bool:
        try:
            with open(f"/proc/{self.pid}/stat") as f:
                return f.read().rsplit(")", 1)[-1].split()[0] != "Z"
        except FileNotFoundError:
            return False

    def start(self, timeout: float = 120.0) -> Replica:
        self.port_file.unlink(missing_ok=True)
        argv = [
            "serve",
            "--config",
            str(self.config),
            "--port",
            str(self.port),
            "--port-file",
            str(self.port_file),
        ]
        self.pid = int(self.launcher.ask("start " + json.dumps([argv, str(self.log), self.env])))
        deadline = time.monotonic() + timeout
        while not self.port_file.exists():
            if not self.alive():
                raise RuntimeError(f"replica {self.name} exited:\n{self.log.read_text()[-3000:]}")
            if time.monotonic() > deadline:
                raise RuntimeError(f"replica {self.name} not ready:\n{self.log.read_text()[-3000:]}")
            time.sleep(0.05)
        return self

    def terminate(self) -> int:
        """SIGTERM (a drain), then the exit code."""
        return self._signal(signal.SIGTERM)

    def kill(self) -> int:
        return self._signal(signal.SIGKILL)

    def _signal(self, sig: signal.Signals) -> int:
        if not self.pid:
            return 0
        os.kill(self.pid, sig)
        code = int(self.launcher.ask(f"wait {self.pid}"))
        self.pid = 0
        return code


class Launcher:
    """The warm parent of the replicas; ``close`` stops every replica still running."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.replicas: list[Replica] = []

    def ask(self, line: str) -> str:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(line + "\n")
        self.proc.stdin.flush()
        return self.proc.stdout.readline().strip()

    def replica(
        self, name: str, config: Path, port: int | None = None, env: dict[str, str] | None = None
    ) -> Replica:
        r = Replica(self, name, config, port or free_port(), env)
        self.replicas.append(r)
        return r

    def close(self) -> None:
        for r in self.replicas:
            if r.pid:
                with contextlib.suppress(OSError, ValueError):  # already gone
                    r.kill()
        assert self.proc.stdin is not None
        self.proc.stdin.close()
        self.proc.wait(30)

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
