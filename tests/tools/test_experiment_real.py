"""The protocol on real landmark datasets from ../shared/datasets (small, quick settings)."""

import json
import subprocess
import sys

import numpy as np
import pytest

from hagil_service.learning.data import load_dataset
from hagil_service.learning.learner import LearnerConfig
from hagil_tools.experiments import ExperimentConfig, SplitConfig, make_split, run_experiment

from helpers_core import SHARED

MASSEY = SHARED / "massey_asl_mediapipe" / "landmarks.npz"
BORIS = SHARED / "borisgraudt_asl_letters" / "landmarks.npz"


def _experiment(*argv: str, timeout: float) -> subprocess.CompletedProcess[str]:
    """``hagil experiment --dataset <Massey> *argv`` in a child process, its output captured."""
    cmd = [sys.executable, "-m", "hagil_service.cli.main", "experiment", "--dataset", str(MASSEY), *argv]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def test_subject_split_holds_out_whole_people():
    data = load_dataset(MASSEY)
    split = make_split(data, SplitConfig(kind="subjects", test_subjects=[3, 4]))
    assert set(split.test.subjects.tolist()) == {3, 4}
    assert not set(split.train.subjects.tolist()) & {3, 4}
    assert len(split.train) + len(split.test) == len(data)


def test_validation_split_comes_out_of_training_only():
    data = load_dataset(MASSEY)
    split = make_split(data, SplitConfig(kind="subjects", test_subjects=[3, 4], val_fraction=0.1), seed=1)
    assert split.val is not None and set(split.val.subjects.tolist()) <= {1, 2, 5}
    assert 0.08 < len(split.val) / (len(split.val) + len(split.train)) < 0.12
    assert len(split.train) + len(split.val) + len(split.test) == len(data)
    files = set(split.train.extra["files"].tolist())
    assert not files & set(split.val.extra["files"].tolist())


def test_frame_block_split_keeps_neighbouring_frames_together():
    data = load_dataset(BORIS)
    split = make_split(data, SplitConfig(kind="frame-blocks", blocks=5))
    for c in range(len(data.class_names)):
        tr = split.train.extra["frame_index"][split.train.labels == c]
        te = split.test.extra["frame_index"][split.test.labels == c]
        assert te.min() > tr.max()  # the last block of each class, after every training frame
        assert 0.15 < len(te) / (len(te) + len(tr)) < 0.25


def test_icarl_stays_close_to_joint_on_massey():
    data = load_dataset(MASSEY)
    results = {}
    for strategy in ("icarl", "joint"):
        cfg = ExperimentConfig(
            learner=LearnerConfig(strategy=strategy, strategy_params={"epochs_first": 30}),
            split=SplitConfig(kind="subjects", test_subjects=[3, 4]),
            runs=2,
            max_classes=12,
            workers=2,
        )
        results[strategy] = run_experiment(data, cfg).summary()
    joint, icarl = results["joint"]["final_accuracy"]["mean"], results["icarl"]["final_accuracy"]["mean"]
    assert joint > 60  # chance is 8.3% on 12 classes
    assert icarl > joint - 15
    assert results["icarl"]["num_tasks"] == 11 and len(results["icarl"]["acc_matrix"]) == 11


@pytest.mark.parametrize("strategy", ["il2m", "lwf"])
def test_cli_experiment_writes_the_documented_json(tmp_path, strategy):
    out = tmp_path / "r.json"
    proc = _experiment(
        "--strategy",
        strategy,
        "--test-subjects",
        "3,4",
        "--runs",
        "2",
        "--max-classes",
        "6",
        "--epochs-first",
        "20",
        "--epochs-incremental",
        "5",
        "--json",
        str(out),
        "--quiet",
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    report = json.loads(out.read_text())
    for key in (
        "strategy",
        "dataset",
        "runs",
        "num_classes",
        "final_accuracy",
        "accuracy_per_task",
        "acc_matrix",
        "incremental_train_seconds",
        "first_task_train_seconds",
    ):
        assert key in report
    assert report["strategy"] == strategy and report["runs"] == 2 and report["num_classes"] == 6
    assert len(report["accuracy_per_task"]["mean"]) == 5
    finals = [np.nanmean(np.array(r["acc_matrix"], dtype=float)[-1]) for r in report["per_run"]]
    assert report["final_accuracy"]["mean"] == pytest.approx(np.mean(finals))  # A_T, mean over runs
    assert np.isfinite(report["incremental_train_seconds"]["median"])
    assert "final accuracy" in proc.stdout


def test_cli_reports_bad_input_without_a_traceback(tmp_path):
    proc = _experiment("--strategy", "nope", "--quiet", timeout=120)
    assert proc.returncode == 2
    assert "unknown strategy 'nope'" in proc.stderr and "Traceback" not in proc.stderr
    proc = _experiment("--param", "bogus=1", "--quiet", timeout=120)
    assert proc.returncode == 2 and "bogus" in proc.stderr
