"""The module paths before issue 25's layout still import, as the same objects, with a warning."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from hagil_service.common.moved import MOVED, ROOT, new_name

PACKAGE = Path(__file__).resolve().parents[2] / "hagil_service"


def test_no_old_path_is_a_real_module_any_more():
    """Else the alias would shadow it (the finder runs first)."""
    for old in MOVED:
        rel = PACKAGE.joinpath(*old.split("."))
        assert not rel.with_suffix(".py").exists() and not (rel / "__init__.py").exists(), old


def test_every_new_path_exists():
    for new in MOVED.values():
        assert importlib.util.find_spec(f"{ROOT}.{new}") is not None, new


def test_the_longest_old_prefix_wins():
    assert new_name("hagil_service.service.servicer") == "hagil_service.server.servicer"
    assert new_name("hagil_service.service.cache") == "hagil_service.serving.cache"
    assert new_name("hagil_service.strategies.base") == "hagil_service.learning.strategies.base"
    assert new_name("hagil_service.registry.types") is None
    assert new_name("hagil_servicex.errors") is None


def test_a_plugin_written_against_the_old_paths_runs_and_is_told_where_to_import_from():
    code = (
        "import warnings; warnings.simplefilter('always')\n"
        "from hagil_service.strategies.base import Strategy\n"
        "from hagil_service.learning.strategies.base import Strategy as New\n"
        "from hagil_service.service.servicer import GestureServicer\n"
        "import hagil_service.server.servicer as s\n"
        "assert Strategy is New and GestureServicer is s.GestureServicer\n"
        "class Mine(Strategy):\n    name = 'mine'\n"
        "print('ok')\n"
    )
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    assert run.stdout.strip() == "ok"
    assert "hagil_service.strategies moved to hagil_service.learning.strategies" in run.stderr
    assert "hagil_service.service.servicer moved to hagil_service.server.servicer" in run.stderr


def test_an_unknown_module_is_still_not_found():
    with pytest.raises(ModuleNotFoundError):
        importlib.import_module("hagil_service.service.nope")
