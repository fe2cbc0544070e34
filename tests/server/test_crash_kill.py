"""SIGKILL a real `hagil serve` process while it teaches, at random moments and inside the commit.

Each trial starts an AddClass of one new class and kills the server: either at a random moment
(queued, training, evaluating, committing or just after), or the instant it reports reaching a
fault point of the registry commit (files written, or inside the catalogue transaction; the fault
points only delay there, so the kill lands mid-commit). After each kill the registry is opened
directly, then the server is restarted, and:

- the registry opens and every version in it is whole (all artifacts present, hashes match);
- versions are numbered 1..n and the last one is current and serves Predict;
- n grew by at most one, and by exactly one when the client had seen COMMITTED; a kill inside the
  commit never leaves the new version behind;
- the current version knows exactly the classes of the commits that landed.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
from hardening_helpers import FAST_TRAINING, hands
from service_helpers import write_config

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_service.registry import ModelRegistry
from hagil_service.registry.registry import LEARNER

TRIALS = 24
MODES = ("in-transaction", "random", "after-files", "random")
FAULTS = "commit.after_blobs=sleep:0.2,catalogue.commit=sleep:0.3"
MARKERS = {
    "in-transaction": "hagil-fault: catalogue.commit",
    "after-files": "hagil-fault: commit.after_blobs",
}

# Importing torch takes seconds on this machine, 25 server starts would be minutes: a launcher
# imports everything once and forks each server from it. The children run the real `hagil serve`
# and are killed with SIGKILL like any process; nothing is shared with them but imported code.
LAUNCHER = textwrap.dedent(
    """
    import json, os, sys
    import hagil_service.cli.main as cli
    import hagil_service.server.server  # noqa: F401 - torch, grpc: imported once, before forking
    for line in sys.stdin:
        cmd, arg = line.split(" ", 1)
        if cmd == "start":
            argv, log = json.loads(arg)
            pid = os.fork()
            if pid == 0:
                fd = os.open(log, os.O_WRONLY | os.O_APPEND | os.O_CREAT)
                os.dup2(fd, 1)
                os.dup2(fd, 2)
                os.dup2(os.open(os.devnull, os.O_RDONLY), 0)
                os._exit(cli.main(argv))
            print(pid, flush=True)
        elif cmd == "wait":
            print(os.waitpid(int(arg), 0)[1], flush=True)
    """
)


class ForkedServer:
    """`hagil serve` processes forked from one warm launcher; ``kill`` sends SIGKILL."""

    def __init__(self, config: Path, log: Path) -> None:
        self.config, self.log = config, log
        self.port_file = config.with_suffix(".port")
        self.launcher = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        self.pid = 0
        self.port = 0

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def _ask(self, line: str) -> str:
        assert self.launcher.stdin is not None and self.launcher.stdout is not None
        self.launcher.stdin.write(line + "\n")
        self.launcher.stdin.flush()
        return self.launcher.stdout.readline().strip()

    def alive(self) -> bool:
        try:
            with open(f"/proc/{self.pid}/stat") as f:
                return f.read().rsplit(")", 1)[-1].split()[0] != "Z"
        except FileNotFoundError:
            return False

    def start(self, timeout: float = 120.0) -> ForkedServer:
        self.port_file.unlink(missing_ok=True)
        argv = ["serve", "--config", str(self.config), "--port", "0", "--port-file", str(self.port_file)]
        self.pid = int(self._ask("start " + json.dumps([argv, str(self.log)])))
        deadline = time.monotonic() + timeout
        while not self.port_file.exists():
            assert self.alive(), f"server exited:\n{self.log.read_text()[-3000:]}"
            assert time.monotonic() < deadline, f"server not ready:\n{self.log.read_text()[-3000:]}"
            time.sleep(0.05)
        self.port = json.loads(self.port_file.read_text())["port"]
        return self

    def kill(self) -> None:
        os.kill(self.pid, signal.SIGKILL)
        self._ask(f"wait {self.pid}")
        self.pid = 0

    def close(self) -> None:
        if self.pid:
            os.kill(self.pid, signal.SIGTERM)
            self._ask(f"wait {self.pid}")
            self.pid = 0
        assert self.launcher.stdin is not None
        self.launcher.stdin.close()
        self.launcher.wait(30)


def check_registry(data) -> tuple[int, list[str]]:
    """Open the registry as the restarted server would; every version must be whole."""
    reg = ModelRegistry.open(data)
    try:
        versions = reg.list_versions("default")
        numbers = [v.version for v in versions]
        assert numbers == list(range(1, len(numbers) + 1))
        assert reg.get_model("default").current_version == len(numbers)
        for v in versions:
            assert LEARNER in v.artifacts
            for name in v.artifacts:
                reg.read_artifact(v, name)  # raises IntegrityError on a missing or torn file
        return len(numbers), versions[-1].class_names
    finally:
        reg.close()


def wait_for(log, offset: int, marker: str, server: ForkedServer, timeout: float = 60.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and server.alive():
        with log.open("rb") as f:
            f.seek(offset)
            if marker.encode() in f.read():
                return True
        time.sleep(0.005)
    return False


@pytest.mark.timeout(600)
def test_sigkill_during_add_class(tmp_path, monkeypatch):
    monkeypatch.setenv("HAGIL_FAULTS", FAULTS)
    data = tmp_path / "data"
    config = write_config(
        tmp_path / "server.yaml",
        {
            "server": {"grace_seconds": 1},
            "storage": {"data_dir": str(data)},
            "training": {"isolation": "thread"},
            "model_defaults": FAST_TRAINING,
            "log_level": "WARNING",
        },
    )
    log = tmp_path / "server.log"
    server = ForkedServer(config, log).start()
    rng = random.Random(6)
    try:
        t0 = time.monotonic()
        with HagilClient(server.target, retry=NO_RETRY, timeout=60) as client:
            client.add_class({"a": hands("a"), "b": hands("b")})
        versions, classes = 1, ["a", "b"]
        durations = [time.monotonic() - t0]  # of jobs that committed, to aim the random kills
        landed = {"in-transaction": 0, "after-files": 0, "random": 0}
        random_trials = [t for t in range(TRIALS) if MODES[t % len(MODES)] == "random"]
        for trial in range(TRIALS):
            mode = MODES[trial % len(MODES)]
            name = f"k{trial}"
            acked = threading.Event()
            acked_at = [0.0]
            offset = log.stat().st_size
            client = HagilClient(server.target, retry=NO_RETRY, timeout=60)

            def teach(client=client, name=name, acked=acked, acked_at=acked_at) -> None:
                try:
                    for step in client.add_class_stream({name: hands(name)}):
                        if step.stage == "committed":
                            acked_at[0] = time.monotonic()
                            acked.set()
                except HagilRpcError:
                    pass  # the server died under us

            t0 = time.monotonic()
            caller = threading.Thread(target=teach)
            caller.start()
            if mode == "random":
                # From before the job starts to well after a typical job ends, spread evenly over
                # the random trials (with jitter) so that both outcomes are certain to be covered.
                typical = sorted(durations)[len(durations) // 2]
                j = random_trials.index(trial)
                time.sleep(2.0 * typical * (j + rng.random()) / len(random_trials))
            else:
                assert wait_for(log, offset, MARKERS[mode], server), log.read_text()[-2000:]
            server.kill()
            caller.join(30)
            client.close()
            if acked.is_set():
                durations.append(acked_at[0] - t0)

            now, now_classes = check_registry(data)
            assert now in (versions, versions + 1), (trial, mode, versions, now)
            if acked.is_set():
                assert now == versions + 1, f"trial {trial}: the client saw COMMITTED but no version"
            if mode != "random":
                assert now == versions, f"trial {trial}: killed {mode}, yet the version was committed"
            if now > versions:
                classes = [*classes, name]
                landed[mode] += 1
            assert now_classes == classes
            versions = now

            server.start()
            with HagilClient(server.target, retry=NO_RETRY, timeout=60) as client:
                listed = client.list_versions()
                assert [v.version for v in listed] == list(range(1, versions + 1))
                assert listed[-1].current
                answer = client.predict(landmarks=hands(classes[-1], 2, seed=trial))
                assert answer.model_version == versions
                assert [h.label for h in answer.hands] == [classes[-1]] * 2
        print(f"\n{TRIALS} kills; commits that landed before the kill, by mode: {landed}")
        # The random kills covered both outcomes: some commits landed, some did not.
        assert 0 < landed["random"] < MODES.count("random") * TRIALS // len(MODES)
    finally:
        server.close()
