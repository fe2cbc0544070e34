"""The service's wheel ships the service: no benchmark, no reproduction of the paper, no test fixture.

Those are hagil-tools (tools/, its own distribution) and tests/. Both wheels are built for real
(``pip wheel --no-deps --no-build-isolation``: offline, with the environment's setuptools) from a copy
of the checkout, so the build's ``build/`` and ``*.egg-info`` stay out of the repository.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from import_helpers import imported_modules

ROOT = Path(__file__).resolve().parents[2]
MOVED = ("bench", "reproduce", "experiments", "pgcluster", "port_helpers")
"""Names no module of the service's wheel may carry (a package, a module or a path part)."""
IGNORED = shutil.ignore_patterns(
    ".git", ".venv", "__pycache__", "*.egg-info", "build", "dist", ".*_cache", ".hypothesis", "data", "runs"
)


def _wheel(source: Path, out: Path) -> Path:
    proc = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
         str(source)],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout + proc.stderr
    (wheel,) = out.glob("*.whl")
    return wheel


@pytest.fixture(scope="module")
def wheels(tmp_path_factory: pytest.TempPathFactory) -> dict[str, zipfile.ZipFile]:
    tmp = tmp_path_factory.mktemp("wheels")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=IGNORED)
    service = _wheel(src, tmp / "service")
    tools = _wheel(src / "tools", tmp / "tools")
    assert service.name.startswith("hagil_service-") and tools.name.startswith("hagil_tools-")
    return {"service": zipfile.ZipFile(service), "tools": zipfile.ZipFile(tools)}


def _modules(wheel: zipfile.ZipFile) -> list[str]:
    return [n for n in wheel.namelist() if n.endswith(".py")]


def test_the_service_wheel_has_no_benchmark_reproduction_experiment_or_test_fixture(wheels):
    names = wheels["service"].namelist()
    modules = _modules(wheels["service"])
    assert "hagil_service/cli/main.py" in modules  # it is the service
    assert "hagil_client/commands/train.py" in modules  # and its client
    shipped = [n for n in names if set(n.removesuffix(".py").split("/")) & set(MOVED)]
    assert not shipped
    assert not [n for n in names if n.split("/")[0] in ("hagil_tools", "tools", "tests")]
    assert not [n for n in modules if Path(n).name.startswith(("bench", "test_", "conftest"))]
    assert not [n for n in modules if Path(n).name in ("reproduce.py", "experiment.py")]


def test_the_service_wheel_imports_no_hagil_tools_and_registers_no_cli_commands(wheels):
    wheel = wheels["service"]
    offenders = []
    for name in _modules(wheel):
        imported = [m for _, m in imported_modules(wheel.read(name))]
        offenders += [f"{name}: {m}" for m in imported if m.split(".")[0] == "hagil_tools"]
    assert not offenders
    (entry_points,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    assert "hagil.cli_commands" not in wheel.read(entry_points).decode()


def test_the_tools_wheel_holds_what_left_the_service_and_registers_its_commands(wheels):
    wheel = wheels["tools"]
    modules = _modules(wheel)
    for module in (
        "hagil_tools/bench/pgcluster.py", "hagil_tools/bench/replicas.py", "hagil_tools/cli/bench.py",
        "hagil_tools/cli/bench_service.py", "hagil_tools/cli/reproduce.py", "hagil_tools/cli/experiment.py",
        "hagil_tools/experiments/protocol.py", "hagil_tools/reproduce/suite.py", "hagil_tools/plots.py",
    ):  # fmt: skip
        assert module in modules, module
    assert {n.split("/")[0] for n in modules} == {"hagil_tools"}
    (entry_points,) = [n for n in wheel.namelist() if n.endswith(".dist-info/entry_points.txt")]
    text = wheel.read(entry_points).decode()
    assert "[hagil.cli_commands]" in text
    for command in ("bench", "reproduce", "experiment"):
        assert f"{command} = hagil_tools.cli.{command}" in text
    (metadata,) = [n for n in wheel.namelist() if n.endswith(".dist-info/METADATA")]
    assert "Requires-Dist: hagil-service" in wheel.read(metadata).decode()
