"""`hagil extract` on real photos: folder scan, subjects.csv, the .npz format, parallel workers, summary,
and the output going through `hagil experiment`."""

from __future__ import annotations

import json

import numpy as np
import pytest
from landmark_helpers import PHOTOS, make_image_dir, max_xy_error, reference, requires_massey, sample_files

from hagil_service.cli.main import main
from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks.extract import extract_images, read_subjects, scan_image_dir
from hagil_service.learning.data import load_dataset

SHARED_KEYS = {"landmarks", "labels", "class_names", "subjects", "files", "handedness", "handedness_score"}


@pytest.fixture(scope="module")
def extracted(tmp_path_factory):
    """The 144-photo sample, plus one unreadable file and one image without a hand, via the CLI."""
    root = make_image_dir(tmp_path_factory.mktemp("photos") / "massey", sample_files())
    (root / "a" / "zz_broken.jpg").write_bytes(b"\xff\xd8\xff\xe0 this is not a real jpeg")
    import cv2

    cv2.imwrite(str(root / "b" / "zz_black.png"), np.zeros((120, 160, 3), np.uint8))
    out = root.parent / "out.npz"
    summary = root.parent / "summary.json"
    code = main(
        [
            "extract",
            "--images",
            str(root),
            "--out",
            str(out),
            "--workers",
            "2",
            "--json",
            str(summary),
            "--no-progress",
        ]
    )
    return root, out, json.loads(summary.read_text()), code


@requires_massey
def test_output_has_the_shared_dataset_format(extracted):
    root, out, summary, code = extracted
    assert code == 0
    with np.load(out, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    assert set(arrays) == SHARED_KEYS
    n = len(arrays["labels"])
    assert arrays["landmarks"].dtype == np.float32 and arrays["landmarks"].shape == (n, 21, 3)
    assert arrays["labels"].dtype == np.int64 and arrays["subjects"].dtype == np.int64
    assert arrays["handedness_score"].dtype == np.float32
    assert arrays["class_names"].tolist() == sorted(p.name for p in root.iterdir() if p.is_dir())
    assert arrays["files"].tolist() == sorted(arrays["files"].tolist())  # file order, whatever the workers
    # labels and subjects match the folder and subjects.csv for every row
    import csv

    subjects = {r["file"]: int(r["subject"]) for r in csv.DictReader((PHOTOS / "subjects.csv").open())}
    for f, label, subject in zip(arrays["files"], arrays["labels"], arrays["subjects"], strict=True):
        assert arrays["class_names"][label] == f.split("/")[0]
        assert subject == subjects[f]
    data = load_dataset(out)  # the experiment code's loader
    assert len(data) == n and data.has_subjects and len(data.class_names) == 36


@requires_massey
def test_detection_rate_and_agreement_with_the_legacy_extraction(extracted):
    _, out, summary, _ = extracted
    with np.load(out) as z:
        files, lm = z["files"].tolist(), z["landmarks"]
    photos = [f for f in files if not f.split("/")[1].startswith("zz_")]
    assert len(photos) / 144 >= 0.98
    ref = reference()
    errs = [max_xy_error(lm[i], ref[f]) for i, f in enumerate(files) if f in ref]
    assert np.median(errs) < 0.05


@requires_massey
def test_summary_counts_and_lists_the_problems(extracted):
    _, _, s, _ = extracted
    assert s["images_found"] == 146 and s["images_read"] == 145 and s["images_unreadable"] == 1
    assert s["unreadable"][0]["file"] == "a/zz_broken.jpg" and "corrupt JPEG" in s["unreadable"][0]["error"]
    assert "b/zz_black.png" in s["no_hand_files"]
    assert (
        s["images_without_hand"] == len(s["no_hand_files"])
        and s["hands_found"] + len(s["no_hand_files"]) == 145
    )
    assert s["median_ms_per_image"] > 0 and s["workers"] == 2
    assert s["backend"] == "mediapipe" and s["backend_version"].startswith("mediapipe-")
    assert s["subjects_known"] == 144


@requires_massey
def test_one_worker_gives_the_same_rows_as_two(extracted):
    root, out, _, _ = extracted
    images = scan_image_dir(root)
    part = images.subset(np.arange(0, len(images), 6))
    single = extract_images(part, workers=1)
    with np.load(out) as z:
        where = {f: i for i, f in enumerate(z["files"].tolist())}
        for i, f in enumerate(single.arrays["files"].tolist()):
            np.testing.assert_allclose(single.arrays["landmarks"][i], z["landmarks"][where[f]], atol=1e-5)


@requires_massey
def test_extracted_npz_goes_through_hagil_experiment(extracted, tmp_path):
    _, out, _, _ = extracted
    report = tmp_path / "r.json"
    argv = ["experiment", "--dataset", str(out), "--strategy", "icarl", "--split", "random"]
    argv += ["--max-classes", "6", "--runs", "1", "--workers", "1", "--epochs-first", "10"]
    argv += ["--epochs-incremental", "3", "--json", str(report), "--quiet"]
    assert main(argv) == 0
    r = json.loads(report.read_text())
    assert r["num_classes"] == 6 and len(r["accuracy_per_task"]["mean"]) == 5
    assert 0 <= r["final_accuracy"]["mean"] <= 100


def test_scan_reads_model_maker_folders_and_subjects(tmp_path):
    for rel in ("b/2.png", "b/1.jpg", "a/x.JPEG", "a/notes.txt", "c/.hidden.png", "empty/readme.md"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_bytes(b"")
    (tmp_path / "subjects.csv").write_text("file,subject,illumination\nb/1.jpg,7,dif\n2.png,3,bot\n")
    images = scan_image_dir(tmp_path)
    assert images.class_names == ["a", "b"]  # sorted; folders without images are not classes
    assert images.files == ["a/x.JPEG", "b/1.jpg", "b/2.png"]
    assert images.labels.tolist() == [0, 1, 1]
    assert images.subjects.tolist() == [-1, 7, 3]  # a bare file name matches too


def test_scan_errors_are_named(tmp_path):
    with pytest.raises(InvalidInputError, match="not found"):
        scan_image_dir(tmp_path / "missing")
    with pytest.raises(InvalidInputError, match="no images"):
        scan_image_dir(tmp_path)
    (tmp_path / "subjects.csv").write_text("file,subject\na/x.jpg,alice\n")
    with pytest.raises(InvalidInputError, match=r"subjects.csv:2: subject must be an integer"):
        read_subjects(tmp_path / "subjects.csv", ["a/x.jpg"])
    (tmp_path / "subjects.csv").write_text("name,person\n")
    with pytest.raises(InvalidInputError, match="needs columns"):
        read_subjects(tmp_path / "subjects.csv", [])


def test_cli_bad_backend_and_params_fail_cleanly(tmp_path, capsys):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "x.png").write_bytes(b"")
    assert (
        main(["extract", "--images", str(tmp_path), "--out", str(tmp_path / "o.npz"), "--backend", "nope"])
        == 2
    )
    assert "unknown landmark backend 'nope'" in capsys.readouterr().err
    args = [
        "extract",
        "--images",
        str(tmp_path),
        "--out",
        str(tmp_path / "o.npz"),
        "--param",
        "num_hands=zero",
    ]
    assert main(args) == 2
    assert "num_hands" in capsys.readouterr().err
    assert not (tmp_path / "o.npz").exists()
