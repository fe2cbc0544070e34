"""End to end against a real `hagil serve` process on a free loopback port.

Real Massey photos go through the MediaPipe backend (AddClass from folders of images with the CLI,
Predict on photos of a person the model never saw, Evaluate), training runs in worker processes,
and the server is stopped with SIGTERM and restarted on the same data directory.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from polling import started_in_thread
from service_helpers import e2e_server, landmarks, photo_tree, requires_landmarks, requires_photos

from hagil_client import HagilClient, UnavailableError
from hagil_client.cli import main as client_main

pytestmark = [requires_photos, requires_landmarks, pytest.mark.slow]
TRAIN_SUBJECTS = (1, 2)
TEST_SUBJECT = (5,)


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    models = {  # iCaRL, which trains: these models' jobs must last (the default, ncm, has no epochs)
        "m1": {"strategy": "icarl", "strategy_params": {"epochs_first": 400}},  # long enough to overlap
        "m2": {"strategy": "icarl", "strategy_params": {"epochs_first": 400}},
        "busy": {"strategy": "icarl", "strategy_params": {"epochs_incremental": 1500}},
        "slow": {"strategy": "icarl", "strategy_params": {"epochs_incremental": 20000}},
    }
    yield from e2e_server(tmp_path_factory.mktemp("e2e"), workers=2, models=models)


def cli(capsys, target: str, *args: str) -> dict:
    assert client_main(["--target", target, *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_teach_from_photos_predict_evaluate_rollback(server, capsys):
    root = server.config.parent
    train = photo_tree(root / "train", ["a", "b", "l"], TRAIN_SUBJECTS, 15)
    extra = photo_tree(root / "extra", ["y"], TRAIN_SUBJECTS, 15)
    test = photo_tree(root / "test", ["a", "b", "l", "y"], TEST_SUBJECT, 6)

    v1 = cli(
        capsys,
        server.target,
        "add-class",
        "--images",
        str(train),
        "--name",
        "a",
        "--name",
        "b",
        "--name",
        "l",
        "--create",  # the model does not exist yet: the CLI asks for --create
    )
    assert v1["created_model"]
    assert v1["version"] == 1 and v1["class_names"] == ["a", "b", "l"] and v1["current"]
    assert v1["backend"] == "mediapipe" and v1["backend_version"]
    assert v1["train_seconds"] > 0 and v1["accuracy"]["overall"] is not None
    assert sum(v1["accuracy"]["per_class"].values()) > 0

    held_out = [p for c in ("a", "b", "l") for p in sorted((test / c).iterdir())]
    args = [x for p in held_out for x in ("--image", str(p))]
    pred = cli(capsys, server.target, "predict", *args)
    truth = {i: p.parent.name for i, p in enumerate(held_out)}
    hits = [h["label"] == truth[h["input_index"]] for h in pred["hands"]]
    assert len(pred["hands"]) >= len(held_out) - 1  # at most one photo without a detected hand
    assert np.mean(hits) >= 0.75, pred
    assert all(h["model_version"] == 1 and 0 <= h["score"] <= 1 for h in pred["hands"])

    v2 = cli(capsys, server.target, "add-class", "--name", "y", "--images", str(extra / "y"))
    assert v2["version"] == 2 and v2["new_classes"] == ["y"] and v2["parent_version"] == 1
    assert not v2["created_model"]
    assert set(v2["accuracy"]["per_class"]) == {"a", "b", "l", "y"}

    plot = root / "confusion.png"
    ev = cli(capsys, server.target, "evaluate", "--images", str(test), "--plot", str(plot))
    assert ev["model_version"] == 2 and ev["accuracy"] >= 75.0, ev
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and plot.stat().st_size > 5000
    assert set(ev["per_class"]) == {"a", "b", "l", "y"}
    cm = np.array(ev["confusion_matrix"])
    assert cm.shape == (4, 4) and cm.sum() == ev["samples"] and np.trace(cm) == ev["correct"]
    assert [t["classes"] for t in ev["per_task"]] == [["a", "b", "l"], ["y"]]

    versions = cli(capsys, server.target, "versions")["versions"]
    assert [v["version"] for v in versions] == [1, 2] and versions[-1]["current"]

    rb = cli(capsys, server.target, "rollback", "--version", "1")
    assert rb["version"] == 3 and rb["kind"] == "rollback" and rb["parent_version"] == 1
    assert rb["content_hash"] == v1["content_hash"]
    y_photo = sorted((test / "y").iterdir())[0]
    after = cli(capsys, server.target, "predict", "--image", str(y_photo))
    assert after["model_version"] == 3 and all(h["label"] != "y" for h in after["hands"])
    assert [v["version"] for v in cli(capsys, server.target, "versions")["versions"]] == [1, 2, 3]


def test_two_clients_teach_two_models_at_once(server):
    times: dict[str, dict[str, float]] = {}
    results = {}

    def teach(model: str, classes: tuple[str, ...]) -> None:
        stamps = times.setdefault(model, {})

        def seen(p) -> None:
            if p.stage == "training" and p.epoch:
                stamps.setdefault("training", time.monotonic())
            if p.stage == "committed":
                stamps["committed"] = time.monotonic()

        with HagilClient(server.target, timeout=120) as client:
            results[model] = client.add_class(
                {c: landmarks(c) for c in classes}, model_id=model, on_progress=seen, timeout=120
            )

    threads = [
        threading.Thread(target=teach, args=("m1", ("a", "b", "l"))),
        threading.Thread(target=teach, args=("m2", ("c", "y", "5"))),
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)
    assert results["m1"].class_names == ["a", "b", "l"] and results["m2"].class_names == ["c", "y", "5"]
    assert results["m1"].version == results["m2"].version == 1
    # Both trained at the same time (two training workers), not one after the other.
    assert times["m1"]["training"] < times["m2"]["committed"]
    assert times["m2"]["training"] < times["m1"]["committed"]
    with HagilClient(server.target) as client:
        assert client.predict(landmarks=landmarks("5", TEST_SUBJECT, 3), model_id="m2").hands[0].label == "5"


def _training(
    client: HagilClient, classes: dict[str, np.ndarray], model_id: str
) -> tuple[threading.Thread, dict[str, Any]]:
    """An AddClass in a thread, returned once its training has begun: the thread, and the dict that
    gets the new version (``"result"``) or the call's ``"error"``."""

    def teach(began: Callable[[], None]) -> Any:
        def seen(p) -> None:
            if p.stage == "training" and p.epoch:
                began()

        return client.add_class(classes, model_id=model_id, on_progress=seen)

    return started_in_thread(teach)


def test_predict_is_answered_while_add_class_trains(server):
    with HagilClient(server.target, timeout=120) as client:
        client.add_class({c: landmarks(c) for c in ("a", "b", "l")}, model_id="busy")
        thread, done = _training(client, {"y": landmarks("y")}, "busy")
        probe = landmarks("l", TEST_SUBJECT, 1)
        versions, latencies = [], []
        while thread.is_alive() and len(latencies) < 400:
            t0 = time.perf_counter()
            versions.append(client.predict(landmarks=probe, model_id="busy").model_version)
            latencies.append(time.perf_counter() - t0)
        thread.join(600)  # training runs at idle priority: on a busy machine it only gets spare CPU
        assert not thread.is_alive(), "the AddClass job did not finish"
        assert len(latencies) >= 50, "training ended too soon to observe"
        assert set(versions) <= {1, 2} and versions[0] == 1
        assert sorted(versions) == versions  # never back to the old version after the swap
        assert float(np.median(latencies)) < 0.05
        assert client.predict(landmarks=probe, model_id="busy").model_version == done["result"].version == 2


def test_sigterm_stops_training_cleanly_and_restart_serves_the_same_state(server):
    probe = landmarks("b", TEST_SUBJECT, 4)
    with HagilClient(server.target, timeout=120) as client:
        before = {m.model_id: m.current_version for m in client.list_models()}
        hashes = [v.content_hash for v in client.list_versions("default")]
        scores = [h.top_k for h in client.predict(landmarks=probe).hands]
        client.add_class({c: landmarks(c) for c in ("a", "b")}, model_id="slow")
        thread, outcome = _training(client, {"l": landmarks("l")}, "slow")
        t0 = time.monotonic()
        assert server.stop(timeout=60) == 0
        assert time.monotonic() - t0 < 30  # grace is 3 s: training was stopped, not awaited
        thread.join(30)
        assert isinstance(outcome.get("error"), UnavailableError), outcome

    server.start()
    with HagilClient(server.target, timeout=60) as client:
        after = {m.model_id: m.current_version for m in client.list_models()}
        assert after == {**before, "slow": 1}
        assert [v.content_hash for v in client.list_versions("default")] == hashes
        assert [h.top_k for h in client.predict(landmarks=probe).hands] == scores
        assert client.list_versions("slow")[-1].class_names == ["a", "b"]
