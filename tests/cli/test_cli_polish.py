"""What a new user reads: the metrics default said the same way everywhere, no native log noise,
`hagil experiment` / `hagil strategies` in words, and the video example usable with headless OpenCV."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from service_helpers import landmarks, photo_tree, requires_landmarks, requires_photos

from hagil_service.cli.main import main
from hagil_service.cli.strategies import type_words
from hagil_service.config import load_settings
from hagil_tools.cli.experiment import forgetting_words
from hagil_tools.experiments.protocol import _blocks_in_words

ROOT = Path(__file__).resolve().parents[2]
NATIVE = re.compile(r"^(INFO: \[|W0000 |WARNING: Logging before)", re.M)


def hagil_child(
    *argv: str, env: dict[str, str] | None = None, timeout: float = 240
) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "hagil_service.cli.main", *argv],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, **(env or {})},
        cwd=ROOT,
    )


# ----- 1. metrics: on by default, on loopback, said the same way -------------------------------
def test_metrics_are_on_by_default_on_port_9464_of_the_server_address(monkeypatch, tmp_path):
    monkeypatch.delenv("HAGIL_OBSERVABILITY__METRICS_PORT", raising=False)
    settings = load_settings(None)
    assert settings.observability.metrics_port == 9464
    assert settings.observability.metrics_host is None and settings.server.host == "127.0.0.1"
    monkeypatch.setenv("HAGIL_OBSERVABILITY__METRICS_PORT", "off")
    assert load_settings(None).observability.metrics_port is None
    monkeypatch.delenv("HAGIL_OBSERVABILITY__METRICS_PORT")
    cfg = tmp_path / "c.yaml"
    cfg.write_text("observability:\n  metrics_port: off\n")  # YAML reads `off` as false
    assert load_settings(cfg).observability.metrics_port is None
    assert load_settings(None, observability={"metrics_port": "off"}).observability.metrics_port is None


def test_readme_serve_help_config_and_docs_say_the_metrics_default_alike(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "300")  # argparse would wrap inside "--metrics-port"
    with pytest.raises(SystemExit):
        main(["serve", "--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "/metrics on 127.0.0.1:9464" in help_text and "--metrics-port off" in help_text
    for doc in ("README.md", "docs/OBSERVABILITY.md"):
        text = " ".join((ROOT / doc).read_text().split())
        assert "/metrics on 127.0.0.1:9464" in text or "on by default, on 127.0.0.1:9464" in text, doc
        assert "--metrics-port off" in text, doc
        assert "metrics are off" not in text.lower()
    from hagil_service.config import ObservabilitySettings

    assert "on by default" in ObservabilitySettings.model_fields["metrics_port"].description


def test_serve_rejects_a_metrics_port_that_is_neither_a_number_nor_off(capsys):
    with pytest.raises(SystemExit) as info:
        main(["serve", "--metrics-port", "nine"])
    assert info.value.code == 2
    assert "expected a port number or 'off'" in capsys.readouterr().err


# ----- 6. native log lines --------------------------------------------------------------------
@requires_photos
def test_extract_hides_native_log_lines_unless_verbose(tmp_path):
    photo_tree(tmp_path / "img", ["a"], (1,), 2)
    args = ["--images", str(tmp_path / "img"), "--workers", "1", "--no-progress"]
    env = {"HAGIL_NATIVE_LOGS": ""}
    quiet = hagil_child("extract", *args, "--out", str(tmp_path / "q.npz"), env=env)
    assert quiet.returncode == 0, quiet.stderr
    assert not NATIVE.search(quiet.stderr), quiet.stderr
    assert "2 with a hand" in quiet.stdout
    loud = hagil_child("--verbose", "extract", *args, "--out", str(tmp_path / "v.npz"), env=env)
    assert loud.returncode == 0 and NATIVE.search(loud.stderr), loud.stderr


_NATIVE_BIND_FAILURE = """
import socket, sys
import hagil_service.common.ports as ports
ports.port_in_use = lambda host, port: False  # let gRPC's own bind fail (grpc not imported yet)
holder = socket.socket(); holder.bind(("127.0.0.1", 0)); holder.listen()
port = holder.getsockname()[1]
from hagil_service.cli.main import main
args = ["--port", str(port), "--data-dir", sys.argv[1], "--metrics-port", "off", *sys.argv[2:]]
sys.exit(main(["serve", *args]))
"""


def test_native_grpc_lines_stay_hidden_unless_log_level_debug(tmp_path):
    def serve(*extra: str) -> subprocess.CompletedProcess:
        env = {k: v for k, v in os.environ.items() if not k.startswith("GRPC_")}
        env["HAGIL_NATIVE_LOGS"] = ""  # conftest turns native logs on for the suite
        return subprocess.run(
            [sys.executable, "-c", _NATIVE_BIND_FAILURE, str(tmp_path / "data"), *extra],
            capture_output=True, text=True, timeout=120, env=env, cwd=ROOT,
        )  # fmt: skip

    quiet = serve()
    assert quiet.returncode == 2 and "cannot listen on" in quiet.stderr, quiet.stderr  # held by itself
    assert "add_port.cc" not in quiet.stderr and not re.search(r"^E\d{4} ", quiet.stderr, re.M), quiet.stderr
    loud = serve("--log-level", "DEBUG")
    assert loud.returncode == 2 and "add_port.cc" in loud.stderr, loud.stderr  # the switch still works


def test_the_filter_drops_info_and_warning_lines_and_keeps_errors():
    from hagil_service.landmarks.native_logs import NOISE

    assert NOISE.match(b"INFO: Created TensorFlow Lite XNNPACK delegate for CPU.")
    assert NOISE.match(b"W0000 00:00:1797432775.000855   23998 inference_runner_litert.cc:1433] Input tensor")
    assert NOISE.match(b"I0000 00:00:1797432775.000855   23998 gl_context.cc:369] GL version")
    assert not NOISE.match(b"E0000 00:00:1797432775.000855   23998 graph.cc:12] cannot open the model")
    assert not NOISE.match(b"ERROR: failed to allocate tensors")
    assert not NOISE.match(b"hagil extract: error: no images")


# ----- 7, 8. experiment and strategies in words ---------------------------------------------
def test_strategy_parameter_types_list_their_allowed_values(capsys):
    assert main(["strategies"]) == 0
    out = capsys.readouterr().out
    assert "Literal" not in out
    assert "distillation_loss (one of 'bce', 'kd', default 'bce')" in out


def test_types_and_forgetting_and_frame_blocks_in_words():
    from typing import Literal

    assert type_words(Literal["a", "b"]) == "one of 'a', 'b'"
    assert type_words(int | None) == "int or None"
    assert forgetting_words(-13.33).startswith("negative: old classes ended more accurate")
    assert _blocks_in_words([-1], 5) == "the last of 5 frame blocks (runs of consecutive frames)"
    assert (
        _blocks_in_words([0, 2], 5) == "the first and block 3 of 5 frame blocks (runs of consecutive frames)"
    )


@requires_landmarks
def test_experiment_says_runs_samples_and_what_forgetting_means(tmp_path, capsys):
    lm = np.concatenate([landmarks(c, limit=20) for c in ("a", "b", "l")])
    np.savez(
        tmp_path / "tiny.npz",
        landmarks=lm,
        labels=np.repeat([0, 1, 2], 20),
        class_names=np.array(["a", "b", "l"]),
    )
    code = main(["experiment", "--dataset", str(tmp_path / "tiny.npz"), "--runs", "2", "--workers", "1",
                 "--epochs-first", "2", "--epochs-incremental", "1", "--quiet"])  # fmt: skip
    out, err = capsys.readouterr()
    assert code == 0
    assert "2 run(s), each with its own shuffled class order, on 60 samples of 3 classes (20 per class" in err
    assert re.search(r"forgetting -?\d+\.\d\d points \((negative: |mean drop)", out), out


# ----- 9. the video example ------------------------------------------------------------------
def _example():
    spec = importlib.util.spec_from_file_location("stream_video", ROOT / "clients/examples/stream_video.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_example_usage_works_with_headless_opencv_and_the_venv():
    doc = (ROOT / "clients/examples/stream_video.py").read_text().split('"""')[1]
    usage = [ln.strip() for ln in doc.splitlines() if "stream_video.py" in ln]
    assert usage and all(ln.startswith(".venv/bin/python ") for ln in usage)
    assert "--output" in usage[0] and "--show" not in usage[0]


def test_example_label_stays_inside_a_small_frame():
    ex = _example()
    x, y = ex.label_origin("thumbs_up 0.97 (Right)", 150, 0, 240)  # a box at the very top right
    (tw, th), _ = ex.cv2.getTextSize("thumbs_up 0.97 (Right)", ex.cv2.FONT_HERSHEY_SIMPLEX, ex.LABEL_SCALE, 2)
    assert y - th >= 0 and 0 <= x <= 240 - tw
    assert ex.label_origin("a", 40, 100, 320) == (40, 94)  # room above: just above the box


def test_example_says_one_line_for_a_file_that_is_no_video(tmp_path):
    fake = tmp_path / "notes.mp4"
    fake.write_text("not a video\n")
    r = subprocess.run([sys.executable, str(ROOT / "clients/examples/stream_video.py"), "--video", str(fake)],
                       capture_output=True, text=True, timeout=120)  # fmt: skip
    assert r.returncode == 1
    assert r.stderr.strip() == f"cannot open {fake} as a video"


def test_version_line_names_what_new_samples_looked_like_before_and_after_training() -> None:
    from hagil_client.commands.output import version_line
    from hagil_client.types import VersionInfo
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb

    m = pb.VersionInfo(model_id="m", version=3, class_names=["2", "a", "v"], new_classes=["v"])
    m.open_set.enabled, m.open_set.score, m.open_set.threshold = True, "mahalanobis", -12.5
    m.open_set.accepted, m.open_set.samples, m.open_set.source = 0.9, 40, "held-out"
    m.confusable.add(new_class="v", existing="2", share=0.64, when="before")
    m.confusable.add(new_class="v", existing="2", share=0.25, when="after")
    line = version_line(VersionInfo.from_proto(m))
    assert "v looks like 2 (64% of its samples)" in line
    assert "after training, held out: v taken for 2 (25%)" in line
    assert "unknown below -12.5 (mahalanobis; accepts 90% of 40 held-out hands)" in line
