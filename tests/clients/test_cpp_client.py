"""The C++ client (clients/cpp) built with CMake and run against a live `hagil serve` on real data.

The build directory (clients/cpp/build, gitignored) is kept between runs, so only the first run
compiles (about a minute of CPU); later runs only check that nothing changed.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from service_helpers import landmarks, photos, requires_landmarks, requires_photos, serve

from hagil_client import HagilClient
from hagil_service.cli.main import main
from hagil_service.learning.export.runtime import OnnxScorer

ROOT = Path(__file__).resolve().parents[2]
CPP = ROOT / "clients" / "cpp"
BUILD = CPP / "build"
TEACH_TOKEN = "cpp-teach-token-123"
TOOLS = ("cmake", "make", "g++", "protoc", "grpc_cpp_plugin", "pkg-config")
missing = [t for t in TOOLS if shutil.which(t) is None]
pytestmark = [
    requires_landmarks,
    requires_photos,
    pytest.mark.slow,
    pytest.mark.skipif(
        bool(missing) or not Path("/usr/include/grpcpp/grpcpp.h").is_file(),
        reason=f"C++ toolchain or gRPC C++ missing ({', '.join(missing) or 'grpcpp headers'}): "
        "scripts/install.sh --test-tools installs them",
    ),
]


def build_example() -> Path:
    """Configure once, then `make` (a no-op when sources and the proto are unchanged)."""
    BUILD.mkdir(exist_ok=True)
    nice = ["nice", "-n", "10"]
    if not (BUILD / "Makefile").is_file():
        subprocess.run(
            [*nice, "cmake", "-S", str(CPP), "-B", str(BUILD), "-DCMAKE_BUILD_TYPE=Release"],
            check=True,
            capture_output=True,
            timeout=300,
        )
    jobs = str(min(2, os.cpu_count() or 1))
    done = subprocess.run(
        [*nice, "make", "-C", str(BUILD), "-j", jobs], capture_output=True, text=True, timeout=900
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return BUILD / "hagil_example"


@pytest.fixture(scope="module")
def example() -> Path:
    return build_example()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cpp")
    proc = serve(
        tmp,
        training={"isolation": "thread"},
        model_defaults={"strategy": "icarl", "strategy_params": {"epochs_first": 20}},  # epochs to show
        security={"tokens": [{"name": "robot", "token": TEACH_TOKEN, "roles": ["teach"]}]},
    )
    proc.data_dir = tmp / "data"
    try:
        yield proc
    finally:
        proc.stop()


def write_landmarks(path: Path, hands: np.ndarray) -> Path:
    np.savetxt(path, hands.reshape(len(hands), -1), fmt="%.9g")
    return path


def run(example: Path, *args: str, token: str = TEACH_TOKEN, target: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [str(example), "--target", target, "--token", token, "--model", "cpp", *args],
        capture_output=True,
        text=True,
        timeout=600,
    )


def parse_hands(stdout: str, prefix: str) -> list[tuple[str, float, dict[str, float]]]:
    out = []
    for line in stdout.splitlines():
        if not line.startswith(prefix):
            continue
        fields = dict(f.split("=", 1) for f in line.split()[2:])
        top = {k: float(v) for k, v in (p.rsplit(":", 1) for p in fields["top"].split(","))}
        out.append((fields["label"], float(fields["score"]), top))
    return out


def test_cpp_example_teaches_predicts_streams_and_is_refused_a_wrong_token(example, server, tmp_path):
    target = server.target
    files = {c: write_landmarks(tmp_path / f"{c}.txt", landmarks(c, (1, 2), 30)) for c in ("b", "l")}
    taught = run(example, "add-class", *(f"{c}={f}" for c, f in files.items()), target=target)
    assert taught.returncode == 0, taught.stderr
    lines = taught.stdout.splitlines()
    stages = [ln.split()[1] for ln in lines if ln.startswith("progress ")]
    assert stages[-1] == "COMMITTED" and "TRAINING" in stages, lines
    epochs = [ln for ln in lines if ln.startswith("progress TRAINING")]
    assert epochs[-1].split()[2] == "epoch=20/20"
    assert lines[-1] == "committed model=cpp version=1 classes=b,l"

    # Predict from landmarks of a signer the model never saw; the C++ scores are the Python client's.
    held_out = np.concatenate([landmarks("b", (5,), 10), landmarks("l", (5,), 10)])
    predicted = run(example, "predict", str(write_landmarks(tmp_path / "q.txt", held_out)), target=target)
    assert predicted.returncode == 0, predicted.stderr
    assert predicted.stdout.splitlines()[0] == "model=cpp version=1 hands=20"
    hands = parse_hands(predicted.stdout, "hand ")
    labels = [h[0] for h in hands]
    assert sum(lab == "b" for lab in labels[:10]) >= 8 and sum(lab == "l" for lab in labels[10:]) >= 8
    with HagilClient(target, metadata=[("authorization", f"Bearer {TEACH_TOKEN}")]) as client:
        reference = client.predict(landmarks=held_out, model_id="cpp")
    for (label, score, top), ref in zip(hands, reference.hands, strict=True):
        assert label == ref.label and abs(score - ref.score) < 1e-6
        assert top == pytest.approx(dict(ref.top_k), abs=1e-6)
    # and says "unknown" exactly as the Python client does
    shown = [ln[len("  shown: ") :] for ln in predicted.stdout.splitlines() if ln.startswith("  shown: ")]
    assert shown == [h.shown for h in reference.hands]

    # An encoded image, and StreamPredict over real photos as video frames.
    image = photos("l", (5,), 1)[0]
    from_image = run(example, "predict-image", str(image), target=target)
    assert from_image.returncode == 0, from_image.stderr
    assert parse_hands(from_image.stdout, "image 0")[0][0] == "l"
    frames = photos("l", (5,), 6)
    streamed = run(example, "stream", *map(str, frames), target=target)
    assert streamed.returncode == 0, streamed.stderr
    frame_lines = [ln for ln in streamed.stdout.splitlines() if ln.startswith("frame ")]
    assert [ln.split()[1] for ln in frame_lines] == [str(i) for i in range(6)]
    assert sum(h[0] == "l" for h in parse_hands(streamed.stdout, "frame ")) >= 5, frame_lines

    # ExportVersion from C++: the CLI's bytes, and offline scores equal to the server's.
    onnx_file = tmp_path / "cpp.onnx"
    exported = run(example, "export", str(onnx_file), target=target)
    assert exported.returncode == 0, exported.stderr
    assert exported.stdout.startswith("exported model=cpp version=1 target=onnxruntime bytes=")
    cli_file = tmp_path / "cli.onnx"
    assert main(["export", "--data-dir", str(server.data_dir), "--model", "cpp", "--out", str(cli_file)]) == 0
    assert onnx_file.read_bytes() == cli_file.read_bytes()
    offline = OnnxScorer(onnx_file)
    assert offline.class_names == ["b", "l"]
    expected = np.array([[dict(h.top_k)[c] for c in ("b", "l")] for h in reference.hands])
    assert np.abs(offline.scores(held_out) - expected).max() <= 1e-5

    refused = run(example, "predict", str(files["b"]), token="not-the-token", target=target)
    assert refused.returncode == 3
    assert refused.stderr.startswith("error UNAUTHENTICATED: "), refused.stderr
    assert "predict" not in refused.stdout and refused.stdout == ""


def test_cpp_example_says_what_is_wrong_with_a_landmark_file(example, tmp_path):
    bad = tmp_path / "bad.txt"
    bad.write_text("0.1 0.2 0.3\n")
    done = subprocess.run([str(example), "predict", str(bad)], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    assert "a line must hold 63 or 42 numbers, got 3" in done.stderr
