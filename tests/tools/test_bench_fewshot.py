"""``hagil bench fewshot``: its splits on synthetic labels, the transforms, and a quick real run."""

from __future__ import annotations

import json

import numpy as np
import pytest
from cli_helpers import refused
from service_helpers import LANDMARKS, SHARED, requires_landmarks

from hagil_service.cli.main import main
from hagil_service.common.errors import InvalidInputError
from hagil_service.learning.data import LandmarkDataset
from hagil_service.learning.embedding import load_embedding
from hagil_service.learning.embedding.corpus import DATASETS as PRETRAINING
from hagil_service.learning.embedding.shipped import hand_v1
from hagil_service.training.add_class import learner_config
from hagil_tools.bench.fewshot import FIGURES, parse_variant, service_settings
from hagil_tools.bench.fewshot_methods import ServiceMethod
from hagil_tools.bench.fewshot_splits import Cell, Split, prepare, transformed

NAMES = ["0", "o", "a", "b", "c", "d"]


@pytest.fixture(autouse=True)
def one_torch_thread():
    """As the bench and the service's training workers run (two threads on a loaded machine crawl)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def synthetic(per: dict[int, int], frames: bool = False) -> LandmarkDataset:
    """``per[subject]`` hands of every class per subject (random landmarks: the split logic only)."""
    rng = np.random.default_rng(1)
    labels, subjects = [], []
    for s, n in per.items():
        for c in range(len(NAMES)):
            labels += [c] * n
            subjects += [s] * n
    lm = rng.uniform(0.2, 0.8, (len(labels), 21, 2)).astype(np.float32)
    extra = {"frame_index": rng.permutation(len(labels))} if frames else {}
    return LandmarkDataset(lm, np.array(labels), list(NAMES), np.array(subjects), extra, "synthetic")


def draw(fd, cell: Cell, seed: int) -> Split:
    split = fd.split(cell, np.random.default_rng(seed))
    assert isinstance(split, Split), split
    return split


@pytest.mark.parametrize(
    "cell", [Cell(1, 2, 1), Cell(1, 3, 5), Cell(2, 4, 3), Cell(2, None, 6), Cell(3, 2, 4)]
)
def test_people_split_teachers_never_tested_and_shots_respected(cell):
    data = synthetic({1: 8, 2: 6, 3: 5, 4: 5, 5: 3})
    fd = prepare(data)
    assert fd.by_people and fd.cannot(cell) is None
    for seed in range(20):
        split = draw(fd, cell, seed)
        assert len(split.teachers) == cell.people == len(set(split.teachers))
        assert not set(data.subjects[split.test_rows]) & set(split.teachers)  # test people never teach
        assert set(data.subjects[split.test_rows]) | set(split.teachers) == {1, 2, 3, 4, 5}  # every other
        assert len(split.vocab) == (cell.vocab or len(NAMES))
        for c in split.vocab:
            rows = split.shots[c]
            assert len(rows) == cell.shots == len(set(rows.tolist()))
            assert (data.labels[rows] == c).all()
            assert set(data.subjects[rows]) == set(split.teachers)  # each teacher gives photos
            assert (data.subjects[rows] == split.shot_people[c]).all()
            counts = np.unique(data.subjects[rows], return_counts=True)[1]
            assert counts.max() - counts.min() <= 1  # shared between the teachers


def test_same_shape_twins_are_known_as_the_taught_one_never_unknown():
    data = synthetic({1: 4, 2: 4, 3: 4})
    fd = prepare(data)
    assert fd.twins == {0: 1, 1: 0}
    seen_twin = 0
    for seed in range(60):
        split = draw(fd, Cell(1, 2, 2), seed)
        labels = data.labels[split.test_rows]
        for c in range(len(NAMES)):
            mine = split.truth[labels == c]
            if c in split.vocab:
                assert (mine == split.vocab.index(c)).all()
            elif fd.twins.get(c) in split.vocab:
                assert (mine == split.vocab.index(fd.twins[c])).all()  # an 'o' when '0' is taught
                seen_twin += 1
            else:
                assert (mine == -1).all()
    assert seen_twin  # the draws did teach one of a pair without the other


def test_cells_a_data_set_cannot_give_say_why():
    fd = prepare(synthetic({1: 8, 2: 6, 3: 2}))
    assert "cannot come from 2 people" in fd.cannot(Cell(2, 2, 1))
    assert "no other person to test on" in fd.cannot(Cell(3, 2, 3))
    assert "only 6 classes" in fd.cannot(Cell(1, 10, 3))
    assert fd.cannot(Cell(1, 6, 3)) == "the same as vocabulary 'all'"
    # Only subjects 1 and 2 have 5 photos of each class: 1 person can be drawn, never subject 3.
    assert {draw(fd, Cell(1, 3, 5), s).teachers[0] for s in range(20)} == {1, 2}
    assert "fewer than 2 people have 7 photos" in fd.split(Cell(2, 3, 14), np.random.default_rng(0))


def test_one_recorder_teaches_from_early_frames_and_tests_on_a_later_disjoint_block():
    data = synthetic({-1: 40}, frames=True)
    fd = prepare(data)
    assert not fd.by_people and "no other person" in fd.describe()["test"]
    assert fd.cannot(Cell(2, 2, 3)) == "one recorder: no second person to teach"
    frame = data.extra["frame_index"]
    for seed in range(10):
        split = draw(fd, Cell(1, 3, 10), seed)
        for c in split.vocab:
            test_c = split.test_rows[data.labels[split.test_rows] == c]
            assert frame[split.shots[c]].max() < frame[test_c].min()  # teaching frames come first
            assert len(test_c) == 12  # the last 30 % of 40
    assert "fewer than 21 teaching frames" in fd.split(Cell(1, 2, 21), np.random.default_rng(0))


def test_transforms_mirror_rotate_and_scale_about_the_wrist_within_their_ranges():
    lm = np.random.default_rng(2).uniform(0.2, 0.8, (500, 21, 3)).astype(np.float32)
    t = transformed(lm, np.random.default_rng(3))
    np.testing.assert_allclose(t["mirrored"][..., 0], 1 - lm[..., 0], atol=1e-6)
    np.testing.assert_array_equal(t["mirrored"][..., 1:], lm[..., 1:])
    for name in ("rotated", "scaled"):
        np.testing.assert_allclose(t[name][:, 0], lm[:, 0], atol=1e-6)  # the wrist stays
        np.testing.assert_array_equal(t[name][..., 2], lm[..., 2])
    v, r, s = (a[:, 9, :2] - a[:, 0, :2] for a in (lm, t["rotated"], t["scaled"]))
    np.testing.assert_allclose(np.linalg.norm(r, axis=1), np.linalg.norm(v, axis=1), rtol=1e-4)
    angle = np.degrees(np.arctan2(v[:, 0] * r[:, 1] - v[:, 1] * r[:, 0], (v * r).sum(axis=1)))
    assert np.abs(angle).max() <= 45.01 and np.abs(angle).max() > 40  # the whole +-45 range is used
    ratio = np.linalg.norm(s, axis=1) / np.linalg.norm(v, axis=1)
    assert ratio.min() >= 0.5 - 1e-4 and ratio.max() <= 2 + 1e-4
    assert (ratio < 0.6).any() and (ratio > 1.8).any() and 0.4 < (ratio < 1).mean() < 0.6  # log-uniform


def test_variants_override_model_and_training_settings_through_the_service_config():
    v = parse_variant("wide:net.hidden=[512,256],feature_invariance=mirror+rotation,holdout_fraction=0.5")
    assert v.overrides == {
        "net": {"hidden": [512, 256]},
        "feature_invariance": "mirror+rotation",
        "holdout_fraction": 0.5,
    }
    settings = service_settings(v.overrides)
    cfg = learner_config(settings, "bench")
    assert cfg["net"]["hidden"] == [512, 256] and cfg["feature_invariance"] == "mirror+rotation"
    assert settings.training.holdout_fraction == 0.5
    assert learner_config(service_settings(), "bench") == learner_config(service_settings({}), "x")
    for bad in ("nocolon", ":a=1", "x:novalue"):
        with pytest.raises(ValueError):
            parse_variant(bad)
    with pytest.raises(InvalidInputError, match="feature_invariance"):
        service_settings({"feature_invariance": "sideways"})


def test_hagil_method_holds_out_and_calibrates_as_add_class_does():
    data = synthetic({1: 30})
    samples = {n: data.landmarks[data.labels == i][:30] for i, n in enumerate(NAMES[:3])}
    subjects = {n: np.full(30, 1) for n in samples}
    default = ServiceMethod("hagil", service_settings()).teach(samples, subjects).calibration
    # round(30 * 0.2) per class held out, and the calibration saw them (whatever else it also uses)
    assert "held-out" in default["source"] and default["samples"] == 3 * 6
    half = ServiceMethod("half", service_settings({"holdout_fraction": 0.5})).teach(samples, subjects)
    assert half.calibration["samples"] == 3 * 15
    labels, score = half.predict(data.landmarks[:7])
    assert labels.shape == score.shape == (7,) and np.isfinite(half.threshold)


@requires_landmarks
def test_quick_run_on_massey_writes_every_figure_in_plausible_ranges(tmp_path, capsys):
    out, png = tmp_path / "f.json", tmp_path / "f.png"
    argv = ["bench", "fewshot", "--quick", "--datasets", str(LANDMARKS), "--runs", "1", "--people", "1,5"]
    argv += ["--mlp-epochs", "200"]  # the baseline, not the service: a shorter test
    argv += ["--variant", "inv:feature_invariance=all", "--variant", "paper:feature_invariance=none"]
    argv += ["--json", str(out), "--plot", str(png), "--embedding-cache", str(tmp_path / "cache")]
    assert main(argv) == 0
    assert load_embedding("hand-v1").weights_hash == hand_v1().weights_hash  # the shipped one is back
    printed = capsys.readouterr().out
    assert "cannot give: 5 people: no other person to test on" in printed
    assert "hagil / inv / paper / ncm-raw / kazuhito-mlp" in printed
    assert "hand-v1 (known-ness space): pretrained without massey_asl_mediapipe" in printed
    for name in ("hagil", "inv", "paper"):  # the issue's targets, checked for the learner and each variant
        assert f"targets for {name}, 1 person teaching" in printed
    assert "targets for ncm-raw" not in printed and "known accepted, 3+ shots >= 90: worst" in printed
    res = json.loads(out.read_text())
    assert res["methods"] == ["hagil", "inv", "paper", "ncm-raw", "kazuhito-mlp"]
    assert png.read_bytes()[:4] == b"\x89PNG"
    [ds] = res["datasets"]
    # Massey's people are in the shipped hand-v1: measured with its recipe pretrained without them.
    assert ds["embedding"]["hand-v1"] == "pretrained without massey_asl_mediapipe: " + ", ".join(
        d for d in PRETRAINING if d != "massey_asl_mediapipe"
    )
    assert ds["embedding"]["weights_sha256"] != hand_v1().weights_hash[:16]
    assert list((tmp_path / "cache").glob("hand-v1-*.npz"))
    cells = [c for c in ds["cells"] if "methods" in c]
    assert len(cells) == 4 and {c["shots"] for c in cells} == {1, 5}
    for c in cells:
        assert c["runs"] == 1 and c["test_hands"][0] > 1000  # four other people
        for m in res["methods"]:
            figs = c["methods"][m]
            assert set(FIGURES) <= set(figs)
            for f in FIGURES:
                v = figs[f]["mean"]
                if f in ("auroc", "unknown_rejected") and c["vocab"] == "all":
                    assert v is None  # nothing untaught to reject
                elif f == "auroc":
                    assert 0 <= v <= 1
                elif f.startswith("drop_"):
                    assert -100 <= v <= 100
                else:
                    assert 0 <= v <= 100, (m, f, v)
        chance = 100 / (3 if c["vocab"] == 3 else 36)
        if c["shots"] == 5:
            assert c["methods"]["ncm-raw"]["top1"]["mean"] > 2 * chance
            assert c["methods"]["hagil"]["top1"]["mean"] > 2 * chance
            assert c["methods"]["hagil"]["calibration"]["epochs"] == [0]  # the default, ncm, trains nothing
            assert c["methods"]["paper"]["calibration"]["epochs"] == [50]  # iCaRL's epochs, unshrunk
    # Mirror-invariant features lose (almost) nothing on mirrored hands; the paper's features do.
    big = next(c for c in cells if c["vocab"] == "all" and c["shots"] == 5)["methods"]
    assert big["inv"]["drop_mirrored"]["mean"] < big["paper"]["drop_mirrored"]["mean"]
    # The saved run prints again as markdown without running anything.
    assert main(["bench", "fewshot", "--from-json", str(out), "--markdown"]) == 0
    replay = capsys.readouterr().out
    assert "| people | vocab | shots | runs | top-1 |" in replay and replay.count("\n| 1 |") == 4


@pytest.mark.skipif(not (SHARED / "kazuhito00_keypoints").is_dir(), reason="needs kazuhito00_keypoints")
def test_a_one_recorder_data_set_says_which_splits_it_cannot_give(tmp_path, capsys):
    out = tmp_path / "k.json"
    argv = ["bench", "fewshot", "--datasets", "kazuhito00_keypoints", "--shots", "3", "--vocab", "2,5,all"]
    assert main([*argv, "--people", "1,2", "--runs", "1", "--mlp-epochs", "50", "--json", str(out)]) == 0
    [ds] = json.loads(out.read_text())["datasets"]
    assert "no other person to test on" in ds["test"]
    why = "\n".join(ds["cannot"])
    assert "one recorder: no second person to teach" in why and "only 3 classes" in why
    assert [(c["vocab"], c["runs"]) for c in ds["cells"] if "methods" in c] == [(2, 1), ("all", 1)]


def test_bad_grid_options_are_refused_with_the_option_named(capsys):
    for argv, words in (
        (["--shots", "0"], "--shots: expected comma-separated integers >= 1"),
        (["--vocab", "1"], "--vocab: expected sizes >= 2 or 'all'"),
        (["--variant", "x:feature_invariance=sideways"], "--variant: invalid variant settings"),
    ):
        assert words in refused(capsys, ["bench", "fewshot", *argv])
