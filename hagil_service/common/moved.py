"""Module paths of the layout before issue 25, kept importable for plugins written against them.

A strategy or backend plugin that imports ``hagil_service.learning.strategies`` (now
``hagil_service.learning.strategies``) keeps working: the old name is an alias of the new module
(the same object), and the import warns (DeprecationWarning) naming the new path to use.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType

ROOT = "hagil_service"
MOVED: dict[str, str] = {
    "errors": "common.errors",
    "naming": "common.naming",
    "entrypoints": "common.plugins",
    "confusion": "common.confusion",
    "port_owner": "common.ports",
    "rpc.status": "common.status",
    "rpc.wrapping": "common.wrapping",
    "security.settings": "config.security",
    "registry.open": "config.registry",
    "security": "server.security",
    "console": "server.console",
    "features": "learning.features",
    "nn": "learning.nn",
    "memory": "learning.memory",
    "strategies": "learning.strategies",
    "data": "learning.data",
    "embedding": "learning.embedding",
    "openset.prior": "learning.openset.scores",
    "openset.temperature": "learning.openset.scores",
    "openset.metrics": "learning.openset.scores",
    "export.openset": "learning.openset.scoring",
    "export": "learning.export",
    "learner.open_scoring": "learning.openset.scoring",
    "learner.lifecycle": "lifecycle.operations",
    "learner.forgetting": "training.gate",
    "learner": "learning.learner",
    "heldout.samples": "learning.openset.calibration",
    "heldout.calibration": "learning.openset.calibration",
    "openset": "learning.openset",
    "lifecycle.deletion": "lifecycle.erasure",
    "service.lifecycle": "lifecycle.jobs",
    "service.deletion": "lifecycle.erasure",
    "service.add_class": "training.add_class",
    "service.jobs": "training.jobs",
    "service.journal": "training.journal",
    "service.runner": "training.runner",
    "service.training": "training.workers",
    "service.teaching": "training.teaching",
    "service.confusability": "training.confusability",
    "service.gate": "training.gate",
    "service.limits": "serving.limits.limits",
    "service.admission": "serving.limits.admission",
    "service.answer_budget": "serving.limits.answer_budget",
    "service.connections": "serving.limits.connections",
    "service.response_size": "serving.limits.response_size",
    "service.deadline": "serving.limits.deadline",
    "service.decoding": "serving.input.decoding",
    "service.decode_pool": "serving.input.decode_pool",
    "service.detection": "serving.input.detection",
    "service.backends": "serving.input.backends",
    "service.server": "server.server",
    "service.servicer": "server.servicer",
    "service.handlers": "server.handlers",
    "service.interceptors": "server.interceptors",
    "service.convert": "server.convert",
    "service.manager": "server.manager",
    "service.export": "server.export",
    "service": "serving",
}
"""Old path -> new path, both under ``hagil_service``; the longest old prefix wins."""
_LONGEST_FIRST = sorted(MOVED, key=len, reverse=True)


def new_name(fullname: str) -> str | None:
    """Where module ``fullname`` of the old layout lives now (None: it did not move)."""
    if not fullname.startswith(ROOT + "."):
        return None
    rest = fullname[len(ROOT) + 1 :]
    for old in _LONGEST_FIRST:
        if rest == old or rest.startswith(old + "."):
            return f"{ROOT}.{MOVED[old]}{rest[len(old) :]}"
    return None


class _Alias(importlib.abc.Loader):
    def __init__(self, old: str, new: str) -> None:
        self.old, self.new = old, new

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        warnings.warn(
            f"{self.old} moved to {self.new} (docs/ARCHITECTURE.md): import it from there",
            DeprecationWarning,
            stacklevel=4,
        )
        return importlib.import_module(self.new)

    def exec_module(self, module: ModuleType) -> None:
        """The module ran when its new name was imported."""


class MovedFinder(importlib.abc.MetaPathFinder):
    """First on ``sys.meta_path``, so that an old package's submodules alias too (the path finder
    would load a second copy through the package's ``__path__``); no old name is a real module."""

    def find_spec(
        self, fullname: str, path: object = None, target: object = None
    ) -> importlib.machinery.ModuleSpec | None:
        new = new_name(fullname)
        if new is None or importlib.util.find_spec(new) is None:
            return None
        return importlib.util.spec_from_loader(fullname, _Alias(fullname, new))


def install() -> None:
    if not any(isinstance(f, MovedFinder) for f in sys.meta_path):
        sys.meta_path.insert(0, MovedFinder())
