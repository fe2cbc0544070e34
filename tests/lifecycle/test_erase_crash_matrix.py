"""SIGKILL at every fault point of erasure, rollback and each lifecycle operation (update, remove,
rename, merge), then resume.

Each case copies one registry (built once for the session: model ``m``, three versions that Alice
and Bob taught), runs the operation in a child process that a ``kill`` fault point SIGKILLs, and
then erases Alice as the documentation says to resume (run the erasure again). With two workers,
another process rolls the model back to version 1 between the crash and the resumed erasure.
Afterwards, no landmark row of Alice's occurs byte for byte in any file under the data directory
(catalogue, WAL, blobs, journals, temporary files), Bob's still do, and every version loads whole.
"""

from __future__ import annotations

import os
import shutil
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from erasure_helpers import (
    MODEL,
    Launcher,
    build_model,
    open_registry,
    rows_found,
    spawn,
    stored_bytes,
    subjects_of_version,
    wait_for_faults,
)

from hagil_service.learning.learner import IncrementalLearner
from hagil_service.learning.openset.calibration import HOLDOUT, holdout_from_bytes
from hagil_service.registry.registry import LEARNER

ERASE_POINTS = [
    "blob.write",
    "erase.planned",
    "erase.journaled",
    "catalogue.commit",
    "erase.catalogue",
    "erase.committed",
    "erase.deleting",
]
COMMIT_POINTS = ["blob.write", "commit.after_blobs", "catalogue.commit"]
OPERATIONS = {
    "remove": {"class": "g1"},
    "rename": {"class": "g1", "new_name": "g1-renamed"},
    "merge": {"classes": ["g0", "g1"], "into": "g01"},
    "update": {"class": "g2"},
    "rollback": {"version": 1},
}
CASES = [("erase", p) for p in ERASE_POINTS] + [
    (op, p) for op in OPERATIONS for p in COMMIT_POINTS if not (op == "rollback" and p != "catalogue.commit")
]

# two workers: where a second process can act between the crash and the resume (the erasure's own)
MATRIX = [(op, p, 1) for op, p in CASES] + [(op, p, 2) for op, p in CASES if op == "erase"]


@pytest.fixture(scope="session")
def base(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, np.ndarray]]:
    """One trained registry for every case (each case works on its own copy)."""
    root = tmp_path_factory.mktemp("erase-matrix") / "data"
    people = build_model(str(root), versions=3)
    found = stored_bytes(str(root))
    assert rows_found(found, people["alice"]) > 0 and rows_found(found, people["bob"]) > 0  # the search sees
    return root, people


@pytest.fixture(scope="module")
def launcher() -> Iterator[Launcher]:
    proc = Launcher()
    yield proc
    proc.close()


@pytest.fixture
def data_dir(base: tuple[Path, dict[str, np.ndarray]], tmp_path: Path) -> str:
    shutil.copytree(base[0], tmp_path / "data")
    return str(tmp_path / "data")


def _killed(status: int) -> bool:
    return os.WIFSIGNALED(status) and os.WTERMSIG(status) == signal.SIGKILL


def _check_clean(where: str, people: dict[str, np.ndarray]) -> None:
    left = stored_bytes(where)
    assert rows_found(left, people["alice"]) == 0, "landmark rows of the erased person remain on disk"
    assert rows_found(left, people["bob"]) > 0
    reg = open_registry(where)
    try:
        for v in reg.list_versions(MODEL):  # whole: every file there, matching its hash, and loadable
            arts = {name: reg.read_artifact(v, name) for name in v.artifacts}
            IncrementalLearner.from_bytes(arts[LEARNER])
            holdout_from_bytes(arts[HOLDOUT])
            assert subjects_of_version(reg, v.version) == {"bob"}, f"version {v.version}"
        assert reg.get(MODEL).version == reg.get_model(MODEL).current_version
    finally:
        reg.close()


@pytest.mark.timeout(600)
@pytest.mark.parametrize(("op", "point", "workers"), MATRIX, ids=[f"{o}-{p}-{w}worker" for o, p, w in MATRIX])
def test_sigkill_at_a_fault_point_then_the_resumed_erasure_leaves_nothing_of_the_person(
    op, point, workers, data_dir, base, launcher
):
    people = base[1]
    args = {"where": data_dir, "subject": "alice", **OPERATIONS.get(op, {})}
    status, answer = launcher.run(op, args, faults=f"{point}=kill")
    assert _killed(status), f"{op} never reached {point}: {answer}"
    if workers == 2:  # another worker rolls back before anyone resumes: allowed or refused, never harmful
        launcher.run("rollback", {"where": data_dir, "version": 1})
    status, answer = launcher.run("erase", {"where": data_dir, "subject": "alice"})
    assert status == 0 and "ok" in answer, answer
    _check_clean(data_dir, people)


@pytest.mark.timeout(300)
def test_sigkill_while_older_versions_are_being_rewritten_then_resume(data_dir, base):
    """An outside SIGKILL after the erasure wrote its fifth file (the code before one transaction
    had by then committed the new version and rewritten version 1, orphaning its old files, which
    the resumed erasure never deleted)."""
    eraser = spawn("erase", {"where": data_dir, "subject": "alice"}, "blob.write=sleep:0.5")
    try:
        wait_for_faults(eraser, "blob.write", 5)
        eraser.send_signal(signal.SIGKILL)
        eraser.wait(30)
    finally:
        if eraser.poll() is None:
            eraser.kill()
            eraser.wait()
    resumed = spawn("erase", {"where": data_dir, "subject": "alice"})
    out, err = resumed.communicate(timeout=240)
    assert resumed.returncode == 0, err
    _check_clean(data_dir, base[1])
