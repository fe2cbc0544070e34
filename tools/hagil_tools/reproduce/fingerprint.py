"""A fingerprint of the code a run's figures depend on, so ``--resume`` never mixes code versions.

A cached run is keyed by its configuration (``Variant.key``); the same configuration trained by
changed code gives other figures (a schedule fix moved every table by up to 1.6 points), so the
resume cache is kept per fingerprint of the learning code and torch's version.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

import torch

import hagil_service
import hagil_strategies
import hagil_tools

LEARNING_PACKAGES = ("data", "features", "learner", "memory", "nn", "openset", "strategies")
"""Subpackages of hagil_service whose code shapes a run's numbers (the service, CLI and docs do not)."""
TOOLS_LEARNING_PACKAGES = ("experiments",)
"""Subpackages of hagil_tools whose code shapes a run's numbers: the protocol and its metrics."""


def _sources() -> list[Path]:
    core = Path(hagil_service.__file__).parent
    tools = Path(hagil_tools.__file__).parent
    files = [p for name in LEARNING_PACKAGES for p in (core / name).rglob("*.py")]
    files += [p for name in TOOLS_LEARNING_PACKAGES for p in (tools / name).rglob("*.py")]
    files += list(Path(hagil_strategies.__file__).parent.rglob("*.py"))
    return sorted(files)


@functools.lru_cache(maxsize=1)
def learning_code_fingerprint() -> str:
    """12 hex digits over the learning code's sources and torch's version."""
    digest = hashlib.sha256(torch.__version__.encode())
    for path in _sources():
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]
