"""`hagil` finds command groups of other distributions through the ``hagil.cli_commands`` entry points:
hagil-tools' `bench`, `reproduce` and `experiment`, or any other plugin's. Without hagil-tools, its
commands say how to install it (exit code 2) instead of "invalid choice"."""

from __future__ import annotations

import importlib.metadata
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from hagil_service.cli import main as cli_main
from hagil_service.cli.main import main

TOOLS = ("bench", "reproduce", "experiment")


@pytest.fixture
def without_tools(monkeypatch):
    """As if hagil-tools were not installed: its entry points are not there."""
    real = importlib.metadata.entry_points

    def entry_points(**selection):
        found = real(**selection)
        if selection.get("group") == cli_main.ENTRY_POINTS:
            found = importlib.metadata.EntryPoints(e for e in found if not e.value.startswith("hagil_tools"))
        return found

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)


def test_the_tools_commands_come_from_hagil_tools_entry_points():
    found = cli_main.plugin_commands()
    assert {name: found[name].value for name in TOOLS} == {name: f"hagil_tools.cli.{name}" for name in TOOLS}
    assert not set(found) & set(cli_main.COMMANDS)  # the service's own commands are not plugins


@pytest.mark.parametrize("argv", [["bench", "service", "--quick"], ["reproduce", "--quick"], ["experiment"]])
def test_without_hagil_tools_its_commands_say_how_to_install_it(without_tools, argv, capsys):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"hagil {argv[0]}: " in err and "hagil-tools" in err and "pip install -e tools/" in err


def test_without_hagil_tools_the_service_commands_work_and_help_names_what_is_missing(without_tools, capsys):
    assert main(["strategies"]) == 0
    assert "icarl" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "serve" in out and "strategies" in out and "    bench" not in out
    out = " ".join(out.split())  # argparse wraps the epilog to the terminal's width
    assert "experiment, bench, reproduce: in hagil-tools, which is not installed" in out
    assert "pip install -e tools/" in out


def test_a_third_party_distribution_adds_a_command_through_the_entry_point_group(tmp_path):
    (tmp_path / "hello_cmd.py").write_text(
        '"""`hagil hello`"""\n\n'
        "def register(sub):\n"
        '    p = sub.add_parser("hello", help="say hello")\n'
        '    p.add_argument("--name", default="world")\n'
        '    p.set_defaults(func=lambda args: print(f"hello {args.name}"))\n'
    )
    info = tmp_path / "hello_cmd-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: hello-cmd\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[hagil.cli_commands]\nhello = hello_cmd\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), os.environ.get("PYTHONPATH", "")])}

    def hagil(*argv: str) -> subprocess.CompletedProcess[str]:
        cmd = [sys.executable, "-m", "hagil_service.cli.main", *argv]
        return subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=120)

    proc = hagil("hello", "--name", "plugin")
    assert proc.returncode == 0 and proc.stdout == "hello plugin\n", proc.stderr
    listing = hagil("--help").stdout
    assert "say hello" in listing and "bench" in listing  # after the tools' commands, which stay
    assert listing.index("as an ONNX model") < listing.index("say hello")  # export: the last of ORDER


def test_the_service_package_imports_no_hagil_tools():
    root = Path(cli_main.__file__).resolve().parents[1]
    imports = re.compile(r"^\s*(import|from)\s+hagil_tools\b", re.M)
    offenders = [str(p.relative_to(root)) for p in root.rglob("*.py") if imports.search(p.read_text())]
    assert not offenders
