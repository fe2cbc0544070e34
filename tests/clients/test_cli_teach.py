"""Teaching from a video: `hagil client teach --video` and `HagilClient.teach_from_frames`, on videos
made from real Massey photos, against an in-process server; the frame selection on its own."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from hardening_helpers import epochs, serving_at
from service_helpers import landmarks, photos, requires_landmarks, requires_photos

from hagil_client import HagilClient
from hagil_client.teaching import FrameSelector, VideoFrames, normalised_pose, pose_distance
from hagil_service.cli.main import main

EXAMPLES = Path(__file__).resolve().parents[2] / "clients" / "examples"
pytestmark = [requires_photos, requires_landmarks]
HOLD = 3  # frames per photo in the test videos: a person holding a pose


def example(name: str):
    spec = importlib.util.spec_from_file_location(name, EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def hand(lm: np.ndarray) -> SimpleNamespace:
    return SimpleNamespace(landmarks=lm)


# ----- frame selection (synthetic landmarks are enough to pin the rule) -------------------------
def test_a_moved_or_scaled_copy_of_a_pose_is_the_same_pose():
    lm = landmarks("a", limit=1)[0]
    moved = lm.copy()
    moved[:, :2] = moved[:, :2] * 0.5 + 0.2  # the same hand, further away and elsewhere in the frame
    assert pose_distance(normalised_pose(lm), normalised_pose(moved)) < 1e-5
    assert pose_distance(normalised_pose(lm), normalised_pose(landmarks("y", limit=1)[0])) > 0.1


def test_selector_keeps_one_hand_frames_that_differ_and_counts_the_rest():
    a, y = landmarks("a", limit=1)[0], landmarks("y", limit=1)[0]
    sel = FrameSelector(min_change=0.02)
    assert sel.offer([hand(a)])
    assert not sel.offer([hand(a + 0.001)])  # jitter of a still hand
    assert not sel.offer([])
    assert not sel.offer([hand(a), hand(y)])
    assert sel.offer([hand(y)])
    s = sel.stats
    assert (s.read, s.kept, s.too_similar, s.no_hand, s.several_hands) == (5, 2, 1, 1, 1)
    assert sel.landmarks().shape == (2, 21, 3)
    assert np.allclose(sel.landmarks()[1], y)


def test_selector_is_full_at_max_frames():
    sel = FrameSelector(min_change=0.0, max_frames=2)
    for lm in landmarks("b", limit=5):
        sel.offer([hand(lm)])
        if sel.full:
            break
    assert sel.stats.kept == 2 and sel.stats.read == 2


# ----- against a server, with real photos -------------------------------------------------------
@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    with serving_at(tmp_path_factory.mktemp("teach"), model_defaults=epochs(30, 15)) as target:
        yield target


@pytest.fixture(scope="module")
def videos(tmp_path_factory: pytest.TempPathFactory) -> dict[str, tuple[Path, int]]:
    root = tmp_path_factory.mktemp("videos")
    make = example("photos_to_video").write_video
    out = {}
    for cls in ("a", "b", "y"):
        shots = photos(cls, (1, 2), 16)
        path = root / f"{cls}.mp4"
        assert make(shots, path, size=256, hold=HOLD) == HOLD * len(shots)
        out[cls] = (path, len(shots))
    return out


def test_video_frames_reads_every_mth_frame_within_seconds(videos):
    path, shots = videos["a"]
    assert sum(1 for _ in VideoFrames(path)) == HOLD * shots
    src = VideoFrames(path, every=HOLD)
    assert src.expected() == shots and sum(1 for _ in src) == shots
    frames = list(VideoFrames(path, seconds=1.0))  # 15 fps
    assert len(frames) == 15 and frames[0].shape == (256, 256, 3)


def test_teach_three_gestures_from_three_videos_then_predict(server, videos, capsys):
    for i, cls in enumerate(("a", "b", "y")):
        path, shots = videos[cls]
        argv = ["client", "--target", server, "teach", "--name", cls, "--video", str(path), "--json",
                "--model", "robot", *(["--create"] if i == 0 else [])]  # fmt: skip
        assert main(argv) == 0
        report = json.loads(capsys.readouterr().out)
        frames = report["frames"]
        assert frames["read"] == HOLD * shots
        # each photo is held for 3 frames: at most one frame per photo is kept, the copies are not
        assert 5 <= frames["kept"] <= shots
        assert frames["too_similar"] >= (HOLD - 1) * frames["kept"]
        assert (
            frames["kept"] + frames["too_similar"] + frames["no_hand"] + frames["several_hands"]
            == frames["read"]
        )
        assert report["version"] == i + 1 and report["new_classes"] == [cls]
        assert report["created_model"] is (i == 0)
    with HagilClient(server) as client:
        result = client.predict(images=[photos(c, (5,), 1)[0] for c in ("a", "b", "y")], model_id="robot")
    assert [h.label for h in result.hands] == ["a", "b", "y"]


def test_teach_prints_progress_with_usable_frames_and_the_version(server, videos, capsys):
    path, _ = videos["b"]
    argv = ["--name", "b", "--video", str(path), "--model", "people", "--create", "--max-frames", "4"]
    code = main(["client", "--target", server, "teach", *argv])
    out, err = capsys.readouterr()
    assert code == 0, err
    assert "usable=4" in err  # the bar counts usable frames
    lines = out.splitlines()
    assert " frames read: 4 kept, 0 without a hand, 0 with more than one hand, " in lines[0]
    assert lines[1] == "created model 'people' (icarl, mediapipe)"
    assert lines[2].startswith("model people version 1: b (+b;")


def test_teach_from_frames_in_the_library(server):
    shots = photos("l", (1,), 8)
    frames = [cv2.cvtColor(cv2.imread(str(p)), cv2.COLOR_BGR2RGB) for p in shots for _ in range(2)]
    with HagilClient(server) as client:
        client.add_class({"a": landmarks("a"), "b": landmarks("b")}, model_id="lib")
        version, stats = client.teach_from_frames("l", frames, model_id="lib", min_frames=3)
    assert stats.read == 16 and stats.kept <= 8 and stats.too_similar >= stats.kept
    assert version.version == 2 and version.new_classes == ["l"] and version.class_names == ["a", "b", "l"]
    with HagilClient(server) as client, pytest.raises(ValueError, match="usable frame"):
        client.teach_from_frames("i", frames[:2], model_id="lib", min_frames=3)


def test_teach_with_the_servers_detector_when_asked_or_when_none_is_installed_here(
    server, videos, capsys, monkeypatch
):
    path, shots = videos["y"]
    argv = ["client", "--target", server, "teach", "--name", "y", "--video", str(path), "--json",
            "--model", "remote", "--create", "--backend", "server"]  # fmt: skip
    assert main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["detector"] == "server" and report["version"] == 1 and report["new_classes"] == ["y"]
    assert report["frames"]["read"] == HOLD * shots and 5 <= report["frames"]["kept"] <= shots
    assert report["frames"]["too_similar"] >= (HOLD - 1) * report["frames"]["kept"]

    import hagil_client.teaching as teaching

    with HagilClient(server) as client:
        assert teaching.frame_detector(client).name == "mediapipe"  # installed here: found here
        monkeypatch.setattr(teaching, "entry_points", lambda group: [])  # as in the stand-alone client
        det = teaching.frame_detector(client, model_id="remote")
        assert isinstance(det, teaching.ServerDetector) and det.model_id == "remote"
        frame = cv2.cvtColor(cv2.imread(str(photos("y", (5,), 1)[0])), cv2.COLOR_BGR2RGB)
        (found,) = det.detect(frame)
        assert found.landmarks.shape == (21, 3) and found.label == ""
        assert client.predict(landmarks=found.landmarks, model_id="remote").hands[0].label == "y"
        with pytest.raises(teaching.NoLocalBackendError, match="use --backend server"):
            teaching.frame_detector(client, "mediapipe")
    code = main(["client", "--target", server, "teach", "--name", "y", "--video", str(path), "--model",
                 "remote", "--backend", "mediapipe"])  # fmt: skip
    assert code == 2 and "no landmark backend 'mediapipe' is installed here" in capsys.readouterr().err
