"""The suite's own guards (tests/conftest.py): in CI (HAGIL_TEST_STRICT=1) a skip fails the run,
elsewhere it stays a skip; a test stuck past its timeout ends with every thread's stack dumped."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parents[1]  # tests/, where conftest.py is
PROBE = """
import time
import pytest

def test_passes():
    assert True

def test_skips():
    pytest.skip("no such dependency here")

def test_hangs():
    time.sleep(120)
"""


def _pytest(tmp_path: Path, *args: str, strict: bool) -> subprocess.CompletedProcess[str]:
    (tmp_path / "test_probe.py").write_text(PROBE)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")])}
    env.pop("HAGIL_TEST_STRICT", None)
    if strict:
        env["HAGIL_TEST_STRICT"] = "1"
    config = str(HERE.parent / "pyproject.toml")  # the suite's own settings (timeout method, addopts)
    cmd = [sys.executable, "-m", "pytest", "-q", "-c", config, "-p", "conftest", "-p", "no:cacheprovider"]
    return subprocess.run(
        [*cmd, *args, str(tmp_path / "test_probe.py")], capture_output=True, text=True, timeout=120, env=env,
        cwd=tmp_path,
    )  # fmt: skip


@pytest.mark.parametrize("strict", [False, True])
def test_a_skip_fails_the_run_only_in_strict_mode(tmp_path, strict):
    done = _pytest(tmp_path, "-k", "not hangs", strict=strict)
    if strict:
        assert done.returncode == 1, done.stdout
        assert "skipped under HAGIL_TEST_STRICT=1" in done.stdout and "no such dependency here" in done.stdout
        assert "1 failed, 1 passed" in done.stdout
    else:
        assert done.returncode == 0, done.stdout
        assert "1 passed, 1 skipped" in done.stdout


def test_a_stuck_test_is_ended_with_every_threads_stack(tmp_path):
    done = _pytest(tmp_path, "-k", "hangs", "--timeout=3", strict=False)
    out = done.stdout + done.stderr
    assert done.returncode != 0
    assert "Timeout" in out and "Stack of" in out, out[-3000:]  # method=thread: every thread's stack
    assert "test_hangs" in out and "time.sleep(120)" in out, out[-3000:]
