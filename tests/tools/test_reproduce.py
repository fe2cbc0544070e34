"""`hagil reproduce --quick` on the real datasets: every experiment writes its JSON, table and figures,
with sane numbers (shapes and ranges, not the paper's values: quick runs are far too small)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from hagil_service.learning.data import LandmarkDataset
from hagil_service.learning.strategies.base import SCHEDULE_DEFAULT
from hagil_tools.reproduce import EXPERIMENTS, Settings, run_suite
from hagil_tools.reproduce.base import MASSEY, Variant, incremental, learner
from hagil_tools.reproduce.report import pm, table
from hagil_tools.reproduce.runner import (
    compact_summary,
    estimated_cost,
    result_from_json,
    result_to_json,
    run_variants,
)

from helpers_core import SHARED, synthetic_gestures

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def quick(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("reproduce")
    cmd = [
        sys.executable,
        "-m",
        "hagil_service.cli.main",
        "reproduce",
        "--quick",
        "--out",
        str(out),
        "--quiet",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "wrote" in proc.stdout
    return out


def rows(out: Path, name: str) -> dict[str, dict]:
    data = json.loads((out / f"{name}.json").read_text())
    assert data["experiment"] == name and data["quick"] is True
    return {r["label"]: r["result"] for r in data["rows"]}


def test_every_experiment_writes_json_markdown_and_figures(quick):
    for name in EXPERIMENTS:
        md = (quick / f"{name}.md").read_text()
        assert md.startswith("### ") and "| " in md and "smoke test" in md
        json.loads((quick / f"{name}.json").read_text())
        for link in [line[line.index("(") + 1 : -1] for line in md.splitlines() if line.startswith("![")]:
            assert (quick / link).read_bytes()[:8] == PNG
    suite = json.loads((quick / "suite.json").read_text())
    assert set(suite["experiments"]) == set(EXPERIMENTS) and suite["wall_seconds"] > 0
    assert (quick / "tables.md").read_text().count("### ") == len(EXPERIMENTS)


def test_ablation_has_every_row_with_joint_well_above_chance_and_icarl_near_it(quick):
    r = rows(quick, "ablation")
    other = "plateau" if SCHEDULE_DEFAULT == "facil" else "facil"
    assert list(r) == [
        "Joint",
        "Joint (from scratch)",
        "HAGIL",
        f"HAGIL ({other} schedule)",
        "iCaRL -kdl",
        "iCaRL -kdl-NEM",
        "iCaRL -NEM",
        "iCaRL Raw",
        "IL2M (logits)",
        "IL2M (softmax)",
        "LwF",
        "LwF (FACIL)",
    ]
    for res in r.values():
        assert res["num_classes"] == 6 and res["num_tasks"] == 5 and res["runs"] == 2
        assert len(res["accuracy_per_task"]["mean"]) == 5 and len(res["per_run_final_accuracy"]) == 2
        # the headline is the mean of the runs it summarises
        # (the JSON keeps 3 decimals)
        assert res["final_accuracy"]["mean"] == pytest.approx(
            np.mean(res["per_run_final_accuracy"]), abs=0.01
        )
        assert res["accuracy_per_task"]["mean"][-1] == pytest.approx(res["final_accuracy"]["mean"], abs=0.01)
        assert "subjects" in res["split"]
    params = {k: r[k]["config"]["learner"]["strategy_params"] for k in r}
    assert params["LwF (FACIL)"]["mode"] == "facil" and params["IL2M (logits)"]["scores"] == "logits"
    assert params["Joint (from scratch)"]["from_scratch"] is True
    assert params[f"HAGIL ({other} schedule)"]["schedule"] == other
    joint = r["Joint"]["final_accuracy"]["mean"]
    assert joint > 50  # chance is 16.7 % on 6 classes
    assert r["HAGIL"]["final_accuracy"]["mean"] > joint - 15
    assert r["LwF (FACIL)"]["final_accuracy"]["mean"] < joint - 20  # no exemplars: it forgets


def test_static_tables_cover_each_row_and_beat_chance(quick):
    expected = {"features": 6, "regularisation": 4, "architecture": 12}
    for name, count in expected.items():
        r = rows(quick, name)
        assert len(r) == count
        for label, res in r.items():
            incremental = label.startswith("HAGIL ")  # the architecture sweep's incremental half
            assert res["num_tasks"] == (5 if incremental else 1), label  # else all classes in one task
            assert res["final_accuracy"]["mean"] > 30, label
    md = (quick / "features.md").read_text()
    for label, res in rows(quick, "features").items():  # each row shows what this run measured
        line = next(row for row in md.splitlines() if row.startswith(f"| {label} "))
        assert pm(res["final_accuracy"]) in line, label


def test_figure_experiments_have_one_curve_per_setting(quick):
    ex = rows(quick, "exemplars")
    assert len(ex) == 9 and "Joint" in ex
    assert ex["iCaRL 1 exemplar"]["config"]["learner"]["memory"]["per_class"] == 1
    ep = rows(quick, "epochs")
    assert len(ep) == 8
    epochs = [r["config"]["learner"]["strategy_params"]["epochs_incremental"] for r in ep.values()]
    assert epochs[:4] == sorted(epochs[:4]) and len(set(epochs[:4])) == 4  # scaled, still distinct
    asl = rows(quick, "asl")
    assert len(asl) == 5
    for res in asl.values():
        assert res["dataset"] == "borisgraudt_asl_letters" and "frame blocks" in res["split"]
        assert res["num_classes"] == 4 and res["final_accuracy"]["mean"] > 40


def test_timing_measures_every_step(quick):
    m = json.loads((quick / "timing.json").read_text())["measured"]
    lr, inf = m["learning"], m["inference"]
    assert lr["joint_samples"] > lr["hagil_samples"] > 0
    assert lr["joint_s"] > 0 and lr["hagil_s"] > 0
    # how fast is a benchmark's question (`hagil bench core`); here: each step was measured
    assert inf["features_us"] > 0 and inf["inference_us"] == inf[f"inference_{inf['inference_path']}_us"]
    assert inf["feature_size"] == 670
    mp = m["mediapipe"]
    if "error" not in mp:  # the backend is optional: the row then says why it is missing
        assert mp["detect_ms"] > 0 and mp["detection_rate"] > 0.5


def test_resume_reuses_finished_configurations(quick):
    before = json.loads((quick / "features.json").read_text())
    res = run_suite(Settings.make(quick=True), only=["features"], out=quick, resume=True, show_progress=False)
    # a partial run keeps the full run's summary and logs its own figures in partial_runs
    assert res.summary["partial_runs"][-1]["runs_made"] == 0  # nothing trained again
    after = json.loads((quick / "features.json").read_text())
    assert [r["result"]["final_accuracy"] for r in after["rows"]] == [
        r["result"]["final_accuracy"] for r in before["rows"]
    ]
    assert res.outputs[0].name == "features"
    # a partial run keeps the other experiments in the suite's summary and tables
    suite = json.loads((quick / "suite.json").read_text())
    assert set(suite["experiments"]) == set(EXPERIMENTS) and len(suite["partial_runs"]) >= 1
    assert (quick / "tables.md").read_text().count("### ") == len(EXPERIMENTS)


def test_confusion_analysis_counts_every_test_hand_and_merging_only_helps(quick):
    m = json.loads((quick / "confusion.json").read_text())["measured"]
    cm = np.array(m["confusion_matrix"])
    assert cm.shape == (len(m["classes"]),) * 2 and {"0", "o", "2", "v"} <= set(m["classes"])
    assert cm.sum() == m["test_samples"] * len(m["runs"])
    for r in m["runs"]:
        assert r["accuracy"] <= r["identical_merged"] <= r["all_pairs_merged"] <= 100
        assert r["accuracy"] > 100 / len(m["classes"])
    assert np.isclose(np.trace(cm) / cm.sum() * 100, np.mean([r["accuracy"] for r in m["runs"]]))
    assert 0 <= m["errors_within_pairs_share"] <= 100


def test_merged_accuracy_counts_a_pair_as_one_class():
    from hagil_tools.reproduce.confusion import IDENTICAL, confusion_counts, merged_accuracy

    true = np.array(["0", "o", "v", "a"])
    pred = np.array(["o", "o", "2", "b"])
    assert merged_accuracy(true, pred, ()) == 25.0
    assert merged_accuracy(true, pred, IDENTICAL) == 75.0  # only a -> b stays wrong
    cm, top = confusion_counts(true, pred, ["0", "2", "a", "b", "o", "v"])
    assert cm.sum() == 4 and cm[4, 4] == 1 and ("a", "b", 1) in top


def test_same_configuration_is_one_key_whatever_its_label():
    s = Settings.make(quick=True)
    a = Variant("HAGIL", MASSEY, incremental(s, MASSEY, learner("icarl")))
    b = Variant(
        "iCaRL 15 epochs", MASSEY, incremental(s, MASSEY, learner("icarl", params={"epochs_incremental": 15}))
    )
    c = Variant(
        "iCaRL 5 epochs", MASSEY, incremental(s, MASSEY, learner("icarl", params={"epochs_incremental": 5}))
    )
    assert a.key == b.key != c.key
    assert a.config.learner.strategy_params["epochs_incremental"] == 4  # 15 x 0.25, rounded


def test_runner_trains_a_shared_configuration_once_and_orders_joint_first():
    g = synthetic_gestures(4, 30, seed=1)
    lms = np.concatenate(list(g.values()))
    labels = np.repeat(np.arange(4), 30)
    data = LandmarkDataset(lms, labels, list(g), np.full(len(labels), -1), {}, "synthetic")
    s = Settings(runs=2, quick=True)
    v1 = Variant("a", MASSEY, incremental(s, MASSEY, learner("icarl")))
    v2 = Variant("b", MASSEY, incremental(s, MASSEY, learner("icarl")))
    vj = Variant("j", MASSEY, incremental(s, MASSEY, learner("joint")))
    ticks: list[int] = []
    out = run_variants([v1, v2, vj], {MASSEY: data}, workers=1, progress=ticks.append)
    assert set(out) == {v1.key, vj.key}
    assert sum(ticks) == 2 * 2 * 3  # 2 configurations x 2 runs x 3 tasks
    assert [r.run for r in out[v1.key].runs] == [0, 1]
    summary = compact_summary(out[v1.key])
    assert summary["runs"] == 2 and len(summary["class_orders"]) == 2
    # a 3-run variant of the same configuration makes only the missing run
    v3 = Variant("c", MASSEY, incremental(s, MASSEY, learner("icarl"), runs=3))
    assert v3.key == v1.key
    ticks.clear()
    more = run_variants([v3], {MASSEY: data}, workers=1, progress=ticks.append, done=out)
    assert sum(ticks) == 3 and [r.run for r in more[v1.key].runs] == [0, 1, 2]
    assert compact_summary(more[v1.key], 2)["per_run_final_accuracy"] == summary["per_run_final_accuracy"]
    back = result_from_json(json.loads(json.dumps(result_to_json(more[v1.key]))))
    assert compact_summary(back) == compact_summary(more[v1.key])
    from hagil_tools.experiments import SplitConfig, make_split

    split = make_split(data, SplitConfig())
    assert estimated_cost(vj, split) > estimated_cost(v1, split)


def test_markdown_helpers():
    assert pm({"mean": 93.041, "std": 5.249}) == "93.04 ± 5.25"
    assert pm(None) == "n/a"
    md = table(["method", "accuracy"], [["Joint", "94.29 ± 4.48"]])
    assert md.splitlines()[1] == "|:---|---:|"


def test_cli_rejects_an_unknown_experiment():
    cmd = [sys.executable, "-m", "hagil_service.cli.main", "reproduce", "--only", "nope", "--quick"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2 and "nope" in proc.stderr


def test_default_datasets_are_the_shared_ones():
    from hagil_tools.reproduce import DEFAULT_DATASETS_DIR

    assert DEFAULT_DATASETS_DIR.resolve() == SHARED.resolve()


def test_resume_never_reuses_runs_of_other_learning_code(quick, monkeypatch):
    import hagil_tools.reproduce.suite as suite

    monkeypatch.setattr(suite, "learning_code_fingerprint", lambda: "other-code")
    res = run_suite(Settings.make(quick=True), only=["features"], out=quick, resume=True, show_progress=False)
    assert res.summary["partial_runs"][-1]["runs_made"] > 0  # trained again: the cache is another code's
    assert (quick / ".cache" / "other-code").is_dir()


def test_the_fingerprint_follows_the_learning_code(tmp_path, monkeypatch):
    from hagil_tools.reproduce import fingerprint

    src = tmp_path / "loop.py"
    src.write_text("LR = 1e-3\n")
    monkeypatch.setattr(fingerprint, "_sources", lambda: [src])
    fingerprint.learning_code_fingerprint.cache_clear()
    first = fingerprint.learning_code_fingerprint()
    src.write_text("LR = 3e-4\n")
    fingerprint.learning_code_fingerprint.cache_clear()
    assert fingerprint.learning_code_fingerprint() != first
    fingerprint.learning_code_fingerprint.cache_clear()
