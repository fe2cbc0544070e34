"""The client stands alone: ``hagil-client`` (clients/pyproject.toml) in a fresh virtual environment
without the service, against a real server of this environment.

The fresh environment gets the client's wheel and its declared dependencies only (pinned to the
versions installed here, so pip takes them from its cache): no hagil_service, no torch, no MediaPipe.
There it predicts photos, teaches a gesture from a video (no landmark backend is installed there, so
the frames go to the server's DetectHands) and one from a folder of photos, and the answers are real:
the versions created, the frames kept, the labels of photos it was not taught on.
"""

from __future__ import annotations

import importlib.metadata
import importlib.util
import json
import os
import re
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import pytest
from hardening_helpers import epochs, serving_at
from import_helpers import imported_modules
from service_helpers import photo_tree, photos, requires_photos

ROOT = Path(__file__).resolve().parents[2]
CLIENTS = ROOT / "clients"
HOLD = 3  # frames per photo in the test video
# the distribution's files
SOURCES = ("pyproject.toml", "README.md", "hagil_client", "hagil_proto", "hagil_landmarks")


def _requirements(dist: str) -> list[str]:
    """The names of ``dist``'s declared dependencies (no extras)."""
    reqs = importlib.metadata.requires(dist) or []
    return [re.split(r"[\s;<>=!~\[]", r, maxsplit=1)[0] for r in reqs if "extra ==" not in r]


def _pins(names: list[str]) -> str:
    """name==version of each, as installed here, and of what they pull in (pip's cache has them)."""
    seen: dict[str, str] = {}
    todo = list(names)
    while todo:
        name = todo.pop()
        key = name.lower().replace("_", "-")
        if key in seen:
            continue
        try:
            seen[key] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            continue
        todo += _requirements(name)
    return "".join(f"{k}=={v}\n" for k, v in sorted(seen.items()))


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTHONHOME", "VIRTUAL_ENV")}
    env["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def client_venv(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh venv with the hagil-client wheel and its dependencies, nothing else."""
    root = tmp_path_factory.mktemp("client-venv")
    wheels = root / "wheels"
    # the wheel, built with this environment's setuptools (no isolated build to fetch), from a copy of
    # the distribution's files, so that no build/ or egg-info is left in the work tree
    source = root / "source"
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "build", "*.egg-info")
    for name in SOURCES:
        if (CLIENTS / name).is_dir():
            shutil.copytree(CLIENTS / name, source / name, ignore=ignore)
        else:
            source.mkdir(exist_ok=True)
            shutil.copy2(CLIENTS / name, source / name)
    built = _run(
        [sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation",
         "-w", str(wheels), str(source)],
        cwd=root,
    )  # fmt: skip
    assert built.returncode == 0, built.stderr
    (wheel,) = wheels.glob("hagil_client-*.whl")
    venv = root / "venv"
    made = _run([sys.executable, "-m", "venv", "--without-pip", str(venv)], cwd=root)
    assert made.returncode == 0, made.stderr
    python = venv / "bin" / "python"
    pins = root / "pins.txt"
    pins.write_text(_pins(_requirements_of_wheel(wheel)))
    # this environment's pip installs into the new one (--python): no ensurepip, no second pip
    installed = _run(
        [sys.executable, "-m", "pip", "--python", str(python), "install", "-q", "-c", str(pins), str(wheel)],
        cwd=root,
    )
    assert installed.returncode == 0, installed.stderr
    return venv


def _requirements_of_wheel(wheel: Path) -> list[str]:
    with zipfile.ZipFile(wheel) as z:
        meta = next(n for n in z.namelist() if n.endswith(".dist-info/METADATA"))
        lines = z.read(meta).decode().splitlines()
    reqs = [line.split(":", 1)[1].strip() for line in lines if line.startswith("Requires-Dist:")]
    return [re.split(r"[\s;<>=!~\[(]", r, maxsplit=1)[0] for r in reqs if "extra ==" not in r]


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory):
    with serving_at(tmp_path_factory.mktemp("standalone"), model_defaults=epochs(30, 15)) as target:
        yield target


def _client(venv: Path, cwd: Path, target: str, *argv: str) -> tuple[dict, str]:
    """``hagil-client --json ...`` there: its answer, and what it said on stderr."""
    done = _run([str(venv / "bin" / "hagil-client"), "--target", target, "--json", *argv], cwd=cwd)
    assert done.returncode == 0, f"hagil-client {' '.join(argv)}: {done.stderr}"
    return json.loads(done.stdout), done.stderr


@requires_photos
@pytest.mark.timeout(600)
def test_the_client_alone_predicts_and_teaches_from_a_video_and_photos(client_venv, server, tmp_path):
    started = time.monotonic()
    python = str(client_venv / "bin" / "python")
    # only the client is there: not the service, nor torch, nor the local extra's MediaPipe
    probe = _run(
        [python, "-c", "import importlib.metadata as m, hagil_client, hagil_proto; "
         "print(hagil_client.__file__); print(sorted(e.name for e in m.entry_points("
         "group='hagil.landmark_backends')))\n"
         "from hagil_client.teaching import NoLocalBackendError, local_detector\n"
         "try:\n    local_detector()\nexcept NoLocalBackendError as exc:\n    print(exc)"],
        cwd=tmp_path,
    )  # fmt: skip
    assert probe.returncode == 0, probe.stderr
    where, backends, why = probe.stdout.splitlines()
    assert Path(where).is_relative_to(client_venv)
    assert backends == "['mediapipe']"  # hagil_landmarks' entry point, which needs the local extra
    assert why.startswith("landmark backend 'mediapipe' cannot be loaded") and "use --backend server" in why
    for absent in ("hagil_service", "torch", "mediapipe", "pydantic", "hagil_backends", "matplotlib"):
        gone = _run([python, "-c", f"import {absent}"], cwd=tmp_path)
        assert gone.returncode != 0 and "ModuleNotFoundError" in gone.stderr, absent

    # teach "a" from a short video: each photo held for HOLD frames, as a person holding a pose
    example = CLIENTS / "examples" / "photos_to_video.py"
    spec = importlib.util.spec_from_file_location("photos_to_video", example)
    assert spec is not None and spec.loader is not None
    make = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(make)
    shots = photos("a", (1, 2), 12)
    video = tmp_path / "a.mp4"
    assert make.write_video(shots, video, size=256, hold=HOLD) == HOLD * len(shots)
    taught, said = _client(client_venv, tmp_path, server, "--model", "alone",
                     "teach", "--name", "a", "--video", str(video), "--create")  # fmt: skip
    assert taught["detector"] == "server"  # no local backend: the server found the hands
    assert "no landmark backend is installed here: the frames go to" in said
    assert taught["created_model"] is True and taught["version"] == 1 and taught["new_classes"] == ["a"]
    frames = taught["frames"]
    assert frames["read"] == HOLD * len(shots) and 5 <= frames["kept"] <= len(shots)
    assert frames["too_similar"] >= (HOLD - 1) * frames["kept"]

    # teach "y" and "b" from folders of photos (the server reads them)
    tree = photo_tree(tmp_path / "photos", ["y", "b"], (1, 2), 12)
    added, _ = _client(client_venv, tmp_path, server, "--model", "alone", "add-class", "--images", str(tree))
    assert added["version"] == 2 and sorted(added["new_classes"]) == ["b", "y"]
    assert added["class_names"] == ["a", "b", "y"]

    # predict photos of another person: the labels come back
    unseen = [photos(c, (5,), 1)[0] for c in ("a", "b", "y")]
    argv = [arg for p in unseen for arg in ("--image", str(p))]
    answer, _ = _client(client_venv, tmp_path, server, "--model", "alone", "predict", *argv)
    assert answer["model_version"] == 2
    assert [h["label"] for h in answer["hands"]] == ["a", "b", "y"]

    # the figures of evaluate need the plot extra: a one-line reason, not a traceback
    cli = str(client_venv / "bin" / "hagil-client")
    argv = ["--target", server, "--model", "alone", "evaluate", "--images", str(tree), "--plot", "cm.png"]
    plot = _run([cli, *argv], cwd=tmp_path)
    assert plot.returncode == 2 and "hagil-client[plot]" in plot.stderr and "Traceback" not in plot.stderr
    print(f"client alone: {time.monotonic() - started:.1f} s after the venv")


# ----- fast checks, in this environment ----------------------------------------------------------
def test_no_module_of_the_client_distribution_imports_the_service():
    """Also imports inside functions and under TYPE_CHECKING: the fresh venv above would only find
    the ones its test happens to run."""
    offending = []
    for package in ("hagil_client", "hagil_proto", "hagil_landmarks"):
        for path in sorted((CLIENTS / package).rglob("*.py")):
            for line, name in imported_modules(path.read_text()):
                if name.split(".")[0] in {"hagil_service", "hagil_backends", "hagil_strategies", "torch"}:
                    offending.append(f"{path.relative_to(ROOT)}:{line}")
    assert offending == []


def test_one_generated_copy_serves_both_names():
    from hagil_proto.hagil.v1 import gesture_service_pb2, gesture_service_pb2_grpc
    from hagil_service._proto.hagil.v1 import gesture_service_pb2 as service_pb2
    from hagil_service._proto.hagil.v1 import gesture_service_pb2_grpc as service_pb2_grpc

    assert service_pb2 is gesture_service_pb2 and service_pb2_grpc is gesture_service_pb2_grpc
    assert service_pb2.PredictRequest is gesture_service_pb2.PredictRequest


@requires_photos
def test_the_local_extra_finds_hands_without_the_service(tmp_path):
    """What ``hagil-client[local]`` runs (hagil_landmarks' MediaPipe backend, found by entry point)
    needs no part of the service: here, with hagil_service and torch made unimportable."""
    script = f"""
import importlib.abc, sys
class Block(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in ("hagil_service", "torch"):
            raise ImportError(f"{{name}} is blocked")
sys.meta_path.insert(0, Block())
import cv2
from hagil_client.teaching import local_detector
with local_detector("mediapipe") as backend:
    rgb = cv2.cvtColor(cv2.imread({str(photos("y", (5,), 1)[0])!r}), cv2.COLOR_BGR2RGB)
    hands = backend.detect(rgb)
print(type(backend).__module__, len(hands), hands[0].landmarks.shape)
print(sorted(m for m in sys.modules if m.split(".")[0] in ("hagil_service", "torch")))
"""
    done = _run([sys.executable, "-c", script], cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    found, loaded = done.stdout.splitlines()[-2:]
    assert found == "hagil_landmarks.mediapipe_backend 1 (21, 3)" and loaded == "[]"


def test_the_plot_says_how_to_get_matplotlib_when_it_is_missing(monkeypatch):
    from hagil_client import plots

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    with pytest.raises(plots.PlotUnavailableError, match=r"pip install 'hagil-client\[plot\]'"):
        plots.require_matplotlib()


def _declared(extra: str | None) -> set[str]:
    """Distribution names clients/pyproject.toml declares: the base dependencies, or one extra's."""
    import tomllib

    project = tomllib.loads((CLIENTS / "pyproject.toml").read_text())["project"]
    reqs = project["dependencies"] if extra is None else project["optional-dependencies"][extra]
    return {re.split(r"[\s;<>=!~\[(]", r, maxsplit=1)[0].lower() for r in reqs}


def _undeclared(package: str, declared: set[str]) -> set[str]:
    """Modules that ``package`` imports (anywhere in it) or reads resources of, and that no declared
    distribution provides (a module several installed distributions provide, like cv2, needs one)."""
    own = {"hagil_client", "hagil_proto", "hagil_landmarks"}
    names: set[str] = set()
    for path in sorted((CLIENTS / package).rglob("*.py")):
        text = path.read_text()
        names.update(n.split(".")[0] for _, n in imported_modules(text, absolute_only=True))
        names.update(re.findall(r"importlib\.resources\.files\(\"(\w+)\"\)", text))
    names -= own | set(sys.stdlib_module_names)
    dists = importlib.metadata.packages_distributions()
    return {n for n in names if not {d.lower() for d in dists.get(n, [])} & declared}


def test_the_client_distribution_declares_what_its_packages_import():
    base = _declared(None)
    assert _undeclared("hagil_proto", base) == set()
    assert _undeclared("hagil_client", base | _declared("plot")) == set()  # matplotlib: the figures only
    assert _undeclared("hagil_landmarks", base | _declared("local")) == set()
    assert _undeclared("hagil_landmarks", base) == {"mediapipe", "hand_tracking", "pydantic"}
