"""The StreamPredict example on a short video made of real photos, against an in-process server."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import pytest
from service_helpers import landmarks, photos, requires_landmarks, requires_photos

from hagil_client import HagilClient
from hagil_service.config import load_settings
from hagil_service.server.server import HagilServer

EXAMPLE = Path(__file__).resolve().parents[2] / "clients" / "examples" / "stream_video.py"
pytestmark = [requires_photos, requires_landmarks]


def load_example():
    spec = importlib.util.spec_from_file_location("stream_video", EXAMPLE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_streams_a_video_and_writes_annotated_frames(tmp_path, capsys):
    settings = load_settings(
        None,
        server={"port": 0},
        storage={"data_dir": tmp_path / "data"},
        training={"isolation": "thread"},
        model_defaults={"strategy_params": {"epochs_first": 20}},
    )
    server = HagilServer(settings)
    port = server.start()
    try:
        with HagilClient(f"127.0.0.1:{port}") as client:
            client.add_class({c: landmarks(c) for c in ("a", "b", "l")})
        video = tmp_path / "in.mp4"
        writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10, (200, 200))
        for f in photos("l", (5,), 8):
            writer.write(cv2.imread(str(f)))
        writer.release()
        out = tmp_path / "out.mp4"
        code = load_example().main(
            ["--target", f"127.0.0.1:{port}", "--video", str(video), "--output", str(out), "--smoothing", "3"]
        )
        assert code == 0
        lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("frame ")]
        assert len(lines) == 8 and lines[0].startswith("frame 0 v1:")
        assert sum(": l " in ln for ln in lines) >= 6, lines
        check = cv2.VideoCapture(str(out))
        assert int(check.get(cv2.CAP_PROP_FRAME_COUNT)) == 8
        ok, frame = check.read()
        assert ok and frame.shape == (200, 200, 3)
        check.release()
    finally:
        server.stop(1)


def test_the_example_parses_its_arguments():
    with pytest.raises(SystemExit):
        load_example().main(["--help"])
