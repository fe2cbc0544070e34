"""Class lifecycle over a real gRPC server in this process: lineage, rollback, gate, dry run, erasure.

Real Massey landmarks (inline training, short schedules); the accuracy targets are measured by
``hagil bench lifecycle``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hardening_helpers import epochs, running, settings
from service_helpers import landmarks, requires_landmarks

from hagil_client import (
    AlreadyExistsError,
    FailedPreconditionError,
    HagilClient,
    InvalidArgumentError,
    NotFoundError,
)
from hagil_client import lifecycle as lc
from hagil_client.client import NO_RETRY
from hagil_service.observability.hooks import ServiceObserver

pytestmark = requires_landmarks


@pytest.fixture()
def served(tmp_path):
    with running(
        settings(tmp_path, model_defaults=epochs(10, 5)),
        grace=2,
    ) as server:
        client = HagilClient(f"127.0.0.1:{server.port}", retry=NO_RETRY, timeout=120)
        yield server, client, tmp_path / "data"
        client.close()


class _Recorder(ServiceObserver):
    def __init__(self) -> None:
        self.calls: list[tuple[str, str]] = []

    def class_operation(self, model_id: str, operation: str, outcome: str, seconds: float) -> None:
        self.calls.append((operation, outcome))


def test_each_operation_is_a_version_with_its_lineage_and_rollback_crosses_them(served):
    server, client, _ = served
    recorder = _Recorder()
    server.observability.group.add(recorder)  # the observer hooks metrics and Rerun use
    client.add_class({c: landmarks(c) for c in ("a", "b", "l", "v", "2")})
    seen: list[str] = []
    updated = lc.update_class(
        client, "b", landmarks("b", (3,), 8), subject="carol", on_progress=lambda p: seen.append(p.stage)
    )
    assert updated is not None and updated.operation == "update" and updated.arguments["class"] == "b"
    assert seen[0] == "queued" and "training" in seen and seen[-1] == "committed"
    removed = lc.remove_class(client, "l")
    assert removed.operation == "remove" and "l" not in removed.class_names
    assert "l" not in {h.label for h in client.predict(landmarks=landmarks("l", (1, 2), 10)).hands}
    renamed = lc.rename_class(client, "a", "stop")
    assert renamed.class_names[0] == "stop" and renamed.arguments == {"class": "a", "new_name": "stop"}
    merged = lc.merge_classes(client, ["2", "v"], "2/v")
    assert "2/v" in merged.class_names and "2" not in merged.class_names and merged.operation == "merge"
    both = np.concatenate([landmarks("2", (1,), 6), landmarks("v", (1,), 6)])
    labels = [h.label for h in client.predict(landmarks=both).hands]
    assert labels.count("2/v") >= 9 and set(labels) <= {"2/v", "stop", "b"}

    versions = client.list_versions()
    assert [v.operation for v in versions] == ["add", "update", "remove", "rename", "merge"]
    # each operation refits the open-set threshold on its version's held-out samples, as AddClass does
    # (the service default: the shipped prior's threshold, never above it, lowered where the version's
    # own held-out hands would be rejected; openset.calibration.calibrate_prior)
    assert all(v.open_set["source"] == "prior+held-out" and v.open_set["samples"] > 0 for v in versions)
    assert all(v.open_set["threshold"] <= v.open_set["prior_threshold"] + 1e-6 for v in versions)
    assert all(0.0 <= v.open_set.get("own_rejected", 0.0) <= 1.0 for v in versions)
    assert recorder.calls == [(op, "committed") for op in ("update", "remove", "rename", "merge")]
    back = client.rollback(2)  # to before remove / rename / merge
    assert back.operation == "rollback" and "l" in back.class_names and "a" in back.class_names
    assert client.list_versions()[-1].current


def test_lifecycle_errors_have_the_right_status(served):
    _, client, _ = served
    with pytest.raises(NotFoundError):
        lc.remove_class(client, "a", model_id="ghost")
    client.add_class({c: landmarks(c) for c in ("a", "b")})
    with pytest.raises(NotFoundError, match="no class 'zz'"):
        lc.remove_class(client, "zz")
    with pytest.raises(NotFoundError, match="no class 'zz'"):
        lc.update_class(client, "zz", landmarks("a", (3,), 4))
    with pytest.raises(InvalidArgumentError, match="two or more"):
        lc.merge_classes(client, ["a", "a"], "x")
    with pytest.raises(InvalidArgumentError):
        lc.rename_class(client, "a", "bad\nname")
    with pytest.raises(InvalidArgumentError, match="invisible"):  # hagil_service.common.naming, as AddClass
        lc.rename_class(client, "a", "a\u200db")
    with pytest.raises(AlreadyExistsError, match="looks the same"):
        lc.rename_class(client, "a", "B")  # b stays: a look-alike of it
    assert len(client.list_versions()) == 1  # nothing committed by any of them


def test_gate_refuses_a_harmful_increment_and_dry_run_commits_nothing(served):
    _, client, _ = served
    client.add_class({c: landmarks(c, (1, 2), 20) for c in ("a", "b", "c")}, holdout_fraction=0.3)
    # b's own samples under a new name: b's held-out accuracy collapses
    events = []
    with pytest.raises(FailedPreconditionError, match=r"more than the gate's 5.0 points.*b \d+->\d+"):
        for p in client.add_class_stream({"b-again": landmarks("b", (1, 2), 20)}, max_forgetting_points=5):
            events.append(p)
    rows = {label: (before, after) for label, before, after in events[-1].forgetting}
    assert set(rows) == {"a", "b", "c"} and rows["b"][0] - rows["b"][1] > 0.3
    assert len(client.list_versions()) == 1
    # an ordinary increment passes the same gate, a dry run reports and commits nothing
    stages = [p.stage for p in client.add_class_stream({"l": landmarks("l", (1, 2), 20)}, validate_only=True)]
    assert stages[-1] == "validated" and len(client.list_versions()) == 1
    version = client.add_class({"l": landmarks("l", (1, 2), 20)}, max_forgetting_points=5)
    assert version.version == 2


def test_erase_subject_over_grpc_leaves_no_row_of_theirs_on_disk(served):
    _, client, data_dir = served
    alice = {c: landmarks(c, (1,), 10) for c in ("a", "b")}
    bob = {c: landmarks(c, (2,), 10) for c in ("a", "b")}
    client.add_class(alice, subject="alice")
    client.add_class({"c": landmarks("c", (2,), 10)}, subject="bob")
    lc.update_class(client, "a", bob["a"], subject="bob")
    lc.update_class(client, "b", bob["b"], subject="bob")
    blob = b"".join(p.read_bytes() for p in data_dir.rglob("*") if p.is_file())
    rows = np.concatenate(list(alice.values())).astype(np.float32)
    assert any(r.tobytes() in blob for r in rows)
    out = lc.erase_subject(client, "alice")
    assert out.version is not None and out.version.operation == "erase" and out.rewritten_versions
    blob = b"".join(p.read_bytes() for p in data_dir.rglob("*") if p.is_file())
    assert not any(r.tobytes() in blob for r in rows)
    assert {h.label for h in client.predict(landmarks=landmarks("a", (3,), 5)).hands} <= {"a", "b", "c"}


def test_erase_reaches_a_one_class_first_task_over_grpc(served):
    """alice teaches a one-class model, bob the second class: the first version keeps her samples
    (a detector), the second their exemplars; the erase removes both from disk."""
    _, client, data_dir = served
    alice = landmarks("a", (1,), 10)
    client.add_class({"a": alice}, subject="alice")
    client.add_class({"b": landmarks("b", (2,), 10)}, subject="bob")
    client.add_class({"c": landmarks("c", (2,), 10)}, subject="bob")
    lc.update_class(client, "a", landmarks("a", (2,), 10), subject="bob")
    rows = alice.astype(np.float32)
    blob = b"".join(p.read_bytes() for p in data_dir.rglob("*") if p.is_file())
    assert any(r.tobytes() in blob for r in rows)
    out = lc.erase_subject(client, "alice")
    assert out.version is not None and out.deleted_versions == [1]  # the detector held alice only
    blob = b"".join(p.read_bytes() for p in data_dir.rglob("*") if p.is_file())
    assert not any(r.tobytes() in blob for r in rows), "alice's rows remain on disk"
    assert any(r.astype(np.float32).tobytes() in blob for r in landmarks("b", (2,), 10))
    assert {c.name for c in client.list_classes()[1]} == {"a", "b", "c"}  # a kept: bob's exemplars


def test_client_cli_commands_and_versions_show_lineage(served, tmp_path, capsys):
    from hagil_client.cli import main as client_main

    server, client, _ = served
    client.add_class({c: landmarks(c) for c in ("a", "b", "l")})
    npz = tmp_path / "new.npz"
    rows = landmarks("b", (3,), 6)
    np.savez(npz, landmarks=rows, labels=np.zeros(len(rows), np.int64), class_names=np.array(["b"]))
    base = ["--target", f"127.0.0.1:{server.port}"]
    assert (
        client_main([*base, "update-class", "b", "--landmarks", str(npz), "--subject", "dan", "--quiet"]) == 0
    )
    assert client_main([*base, "rename-class", "l", "ell"]) == 0
    assert client_main([*base, "merge-classes", "a", "ell", "--into", "a+ell"]) == 0
    assert client_main([*base, "remove-class", "b"]) == 0
    capsys.readouterr()
    assert client_main([*base, "versions"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[1].startswith("  2: update") and '"class": "b"' in out[1]
    assert "rename" in out[2] and "merge" in out[3] and out[4].startswith("* 5: remove")


OLD = ("a", "b", "c", "d", "f", "g", "h", "i", "k", "l", "w", "y")


def test_gate_class_rule_refuses_one_ruined_class_the_mean_hides(served):
    """12 old classes, 10 held-out samples each; an old class's samples taught under a new name.
    The "class" rule (default) refuses: most of b's held-out samples now get the new name, in the
    structured figures. The mean barely moves: the "mean" rule at a gate just above that drop
    passes the same increment (dry run), and an ordinary new class passes the class rule."""
    _, client, _ = served
    client.add_class({c: landmarks(c, (1, 2), 20) for c in OLD}, holdout_fraction=0.5)
    events = []
    with pytest.raises(FailedPreconditionError, match=r"held-out samples of b are now called b-again"):
        for p in client.add_class_stream({"b-again": landmarks("b", (1, 2), 20)}, max_forgetting_points=5):
            events.append(p)
    last = events[-1]
    rows = {label: (before, after) for label, before, after in last.forgetting}
    assert set(rows) == set(OLD) and set(last.taken) == set(OLD)
    samples, taken = last.taken["b"]
    assert samples == 10 and taken >= 3  # 3 of 10 is the least the bound refuses at 5 points, 12 classes
    assert rows["b"][0] - rows["b"][1] >= taken / samples - 1e-6  # b lost at least what was taken
    others = [c for c in OLD if c != "b"]
    assert all(last.taken[c][1] <= 2 for c in others)  # nothing else went to the new name
    mean_drop = 100 * float(np.mean([b - a for b, a in rows.values()]))
    assert mean_drop < 100 * (rows["b"][0] - rows["b"][1]) / 4  # one class among 12: the mean hides it
    assert len(client.list_versions()) == 1

    gate = mean_drop + 2  # the mean rule at a gate the mean stays under passes the harmful increment
    dry = list(
        client.add_class_stream(
            {"b-again": landmarks("b", (1, 2), 20)},
            max_forgetting_points=gate,
            forgetting_rule="mean",
            validate_only=True,
        )
    )
    assert dry[-1].stage == "validated" and dry[-1].taken["b"][1] >= 3  # the figures come with it
    # an ordinary increment passes the default rule at 5 points and is committed
    seen: list = []
    version = client.add_class(
        {"5": landmarks("5", (1, 2), 20)},
        max_forgetting_points=5,
        holdout_fraction=0.5,
        on_progress=seen.append,
    )
    assert version.version == 2 and len(client.list_versions()) == 2
    figures = [p for p in seen if p.taken][-1]
    assert set(figures.taken) == set(OLD) and all(t <= 2 for _, t in figures.taken.values())


def test_forgetting_rule_is_checked(served):
    _, client, _ = served
    client.add_class({c: landmarks(c) for c in ("a", "b")})
    with pytest.raises(InvalidArgumentError, match="forgetting_rule must be one of class, mean"):
        client.add_class({"c": landmarks("c")}, max_forgetting_points=5, forgetting_rule="worst")
    with pytest.raises(InvalidArgumentError, match="forgetting_rule"):
        lc.update_class(client, "a", landmarks("a", (3,), 4), forgetting_rule="median")
    assert len(client.list_versions()) == 1
