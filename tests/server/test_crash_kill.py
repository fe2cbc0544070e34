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

import random
import threading
import time

import pytest
from hardening_helpers import FAST_TRAINING, hands
from service_helpers import write_config

from hagil_client import NO_RETRY, HagilClient, HagilRpcError
from hagil_service.registry import ModelRegistry
from hagil_service.registry.registry import LEARNER
from hagil_tools.bench.replicas import Launcher, Replica

TRIALS = 24
MODES = ("in-transaction", "random", "after-files", "random")
FAULTS = "commit.after_blobs=sleep:0.2,catalogue.commit=sleep:0.3"
MARKERS = {
    "in-transaction": "hagil-fault: catalogue.commit",
    "after-files": "hagil-fault: commit.after_blobs",
}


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


def wait_for(log, offset: int, marker: str, server: Replica, timeout: float = 60.0) -> bool:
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
    # Importing torch takes seconds, 25 server starts would be minutes: a warm launcher imports
    # everything once and forks each server from it (replicas.py). The children run the real
    # `hagil serve` and are killed with SIGKILL like any process.
    launcher = Launcher()
    server = launcher.replica("server", config).start()
    log = server.log  # tmp_path / "server.log"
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
        launcher.close()
