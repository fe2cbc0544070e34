"""scripts/install.sh as a user meets it: numbered steps, pip's own output kept, the pip config's
missing-location warnings counted into one line, and --test-tools without root says what it skips
and how to run the rest (instead of failing in apt-get). pip and apt-get are stubs here: the real
install runs in CI (.ci/run)."""

from __future__ import annotations

import os
import shutil
import stat
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
STUB_PYTHON = """#!/bin/bash
echo "$*" >> "$STUB_LOG"
case "$*" in
  *"pip install"*)
    for i in 1 2 3; do
      echo "WARNING: Location 'file:///opt/none/simple/p$i/' is ignored: it is neither a file nor a dir." >&2
    done
    echo "Collecting something"
    printf '  x/editable_wheel.py:354: BuildBackendWarning: Editable installation.\n  !!\n\n    ****\n' >&2
    printf '    Please be careful with folders\n    ****\n\n  !!\n    with strategy, WheelFile(w) as w:\n' >&2
    echo "ERROR-LIKE line pip meant for the user" >&2 ;;
  *importlib.metadata*) echo "4.10.0.84" ;;
  *"import cv2, torch, mediapipe"*) echo "hagil-service env ok: stub" ;;
esac
"""


def _executable(path: Path, text: str) -> None:
    path.write_text(text)
    path.chmod(path.stat().st_mode | stat.S_IXUSR | stat.S_IXGRP | stat.S_IXOTH)


def test_install_shows_steps_hides_config_warnings_and_skips_apt_without_root(tmp_path):
    venv = tmp_path / "venv"
    (venv / "bin").mkdir(parents=True)
    _executable(venv / "bin" / "python", STUB_PYTHON)
    tools = tmp_path / "bin"  # a PATH with the shell's tools only: no promtool, kubectl, sudo ...
    tools.mkdir()
    for tool in ("bash", "awk", "mktemp", "rm", "ls", "dirname", "cat"):
        found = shutil.which(tool)
        assert found, tool
        (tools / tool).symlink_to(found)
    _executable(tools / "id", "#!/bin/bash\necho 1000\n")  # not root
    _executable(tools / "apt-get", '#!/bin/bash\necho "apt-get called: $*" >> "$STUB_LOG"; exit 100\n')
    log = tmp_path / "calls.log"
    env = {"PATH": str(tools), "HAGIL_VENV": str(venv), "STUB_LOG": str(log), "HOME": str(tmp_path)}
    proc = subprocess.run(
        ["bash", "scripts/install.sh", "--test-tools"], cwd=ROOT, env=env, capture_output=True, text=True,
        timeout=60,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    steps = [ln for ln in out.splitlines() if ln.startswith("[")]
    assert [s.split("]")[0] for s in steps] == [f"[{i}/6" for i in range(1, 7)], out
    assert steps[0].startswith("[1/6] test tools: SKIPPED, apt-get needs root (missing: ")
    assert "kubernetes-client" in steps[0] and "sudo bash scripts/install.sh --test-tools" in out
    assert "Collecting something" in out  # pip's own progress reaches the user
    assert "is ignored" not in proc.stderr and "ERROR-LIKE line" in proc.stderr  # only the noise is dropped
    assert "Editable installation" not in proc.stderr and "WheelFile" not in proc.stderr, proc.stderr
    assert "(hid 9 pip warnings about index locations" in out  # 3 pip installs x 3 warnings
    calls = log.read_text()
    assert "apt-get called" not in calls
    assert "-m pip install -c constraints.txt -e .[dev] -e tools/" in calls  # hagil-tools too, editable
    if (
        os.geteuid() == 0
    ):  # .ci/run's case: as root, apt-get is used (here the stub fails, so the script stops)
        _executable(tools / "id", "#!/bin/bash\necho 0\n")
        proc = subprocess.run(["bash", "scripts/install.sh", "--test-tools"], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=60)  # fmt: skip
        assert proc.returncode != 0 and "apt-get called: update -qq" in log.read_text()
