"""Shared pieces of the service tests: real data samples and a real `hagil serve` process."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "datasets"
PHOTOS = SHARED / "massey_asl_photos"
LANDMARKS = SHARED / "massey_asl_mediapipe" / "landmarks.npz"

requires_photos = pytest.mark.skipif(
    not (PHOTOS / "subjects.csv").is_file(), reason="needs ../shared/datasets/massey_asl_photos"
)
requires_landmarks = pytest.mark.skipif(
    not LANDMARKS.is_file(), reason="needs ../shared/datasets/massey_asl_mediapipe"
)


@lru_cache(maxsize=1)
def _photo_rows() -> tuple[tuple[str, int], ...]:
    with (PHOTOS / "subjects.csv").open(newline="") as fh:
        return tuple(sorted((r["file"], int(r["subject"])) for r in csv.DictReader(fh)))


def photos(cls: str, subjects: tuple[int, ...], limit: int) -> list[Path]:
    """The first ``limit`` photos of ``cls`` by the given subjects (sorted: the same every run)."""
    files = [PHOTOS / f for f, s in _photo_rows() if f.split("/")[0] == cls and s in subjects]
    return files[:limit]


def photo_tree(root: Path, classes: list[str], subjects: tuple[int, ...], limit: int) -> Path:
    """``root/<class>/`` of symlinks to real photos (the data stays in shared/, never copied)."""
    for cls in classes:
        d = root / cls
        d.mkdir(parents=True, exist_ok=True)
        for f in photos(cls, subjects, limit):
            (d / f.name).symlink_to(f)
    return root


@lru_cache(maxsize=1)
def _landmark_set() -> dict[str, Any]:
    with np.load(LANDMARKS, allow_pickle=False) as z:
        return {k: z[k] for k in ("landmarks", "labels", "class_names", "subjects")}


def landmarks(cls: str, subjects: tuple[int, ...] = (1, 2), limit: int = 15) -> np.ndarray:
    d = _landmark_set()
    idx = list(d["class_names"]).index(cls)
    mask = (d["labels"] == idx) & np.isin(d["subjects"], subjects)
    return d["landmarks"][mask][:limit]


def write_config(path: Path, config: dict[str, Any]) -> Path:
    path.write_text(yaml.safe_dump(config))
    return path


def serve(root: Path, **sections: Any) -> ServerProcess:
    """A started `hagil serve` of ``root/hagil.yaml``: the config ``sections`` with the data in
    ``root/data``, the log in ``root/server.log``."""
    config = write_config(root / "hagil.yaml", {"storage": {"data_dir": str(root / "data")}, **sections})
    return ServerProcess(config, root / "server.log").start()


def e2e_server(root: Path, workers: int, models: dict[str, Any]) -> Iterator[ServerProcess]:
    """For a module fixture to ``yield from``: the `hagil serve` the end-to-end tests teach from
    real photos (a short drain, few epochs, ``workers`` training processes, the per-model settings
    ``models``), which must then stop cleanly."""
    proc = serve(
        root,
        server={"grace_seconds": 3},
        training={"workers": workers},
        model_defaults={"strategy_params": {"epochs_first": 20, "epochs_incremental": 10}},
        models=models,
    )
    yield proc
    assert proc.stop() == 0


class ServerProcess:
    """`hagil serve` in a child process on a free loopback port, stopped with SIGTERM."""

    def __init__(self, config: Path, log: Path) -> None:
        self.config = config
        self.log = log
        self.port_file = config.with_suffix(".port")
        self.proc: subprocess.Popen[bytes] | None = None
        self.port = 0

    @property
    def target(self) -> str:
        return f"127.0.0.1:{self.port}"

    def start(self, timeout: float = 180.0) -> ServerProcess:
        self.port_file.unlink(missing_ok=True)
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        if "metrics_port" in (yaml.safe_load(self.config.read_text()) or {}).get("observability", {}):
            env.pop("HAGIL_OBSERVABILITY__METRICS_PORT", None)  # the config's port, not conftest's "off"
        with self.log.open("ab") as log:
            self.proc = subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "hagil_service.cli.main",
                    "serve",
                    "--config",
                    str(self.config),
                    "--port",
                    "0",
                    "--port-file",
                    str(self.port_file),
                ],
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
            )
        deadline = time.monotonic() + timeout
        while not self.port_file.exists():
            if self.proc.poll() is not None:
                raise RuntimeError(
                    f"server exited with {self.proc.returncode}:\n{self.log.read_text()[-3000:]}"
                )
            if time.monotonic() > deadline:
                self.stop()
                raise RuntimeError(f"server not ready after {timeout} s:\n{self.log.read_text()[-3000:]}")
            time.sleep(0.1)
        self.port = json.loads(self.port_file.read_text())["port"]
        return self

    def stop(self, timeout: float = 60.0) -> int:
        """SIGTERM, then wait; returns the exit code."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self.proc = None
        return code
