"""A registry with a model two people taught, the raw-byte search for one of them, and a forking
launcher that runs registry operations in child processes (which a fault point may SIGKILL).

Alice and Bob each gave 6 samples of every class; rows 4, 5 (Alice) and 10, 11 (Bob) are held out.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path
from typing import Any

import numpy as np

from hagil_service.learning.learner import IncrementalLearner, LearnerConfig
from hagil_service.learning.openset.calibration import HOLDOUT, holdout_subjects_from_bytes, holdout_to_bytes
from hagil_service.registry import ModelRegistry, VersionMeta
from hagil_service.registry.registry import LEARNER

from helpers_core import synthetic_gestures

FAST = {"epochs_first": 6, "epochs_incremental": 3}
MODEL = "m"


def open_registry(where: str) -> ModelRegistry:
    """``where``: a data directory, or a ``postgresql://`` URL."""
    return ModelRegistry.connect(where) if where.startswith("postgresql://") else ModelRegistry.open(where)


def split_by_person(data: dict[str, np.ndarray], names: list[str]) -> tuple[dict, dict, dict, dict]:
    """Per class: rows 0-5 alice, 6-11 bob; the last two of each person are held out. Returns
    (train, train_tags, held, held_tags)."""
    train, train_tags, held, held_tags = {}, {}, {}, {}
    for n in names:
        rows = data[n][:12]
        tags = ["alice"] * 6 + ["bob"] * 6
        keep = [i for i in range(12) if i not in (4, 5, 10, 11)]
        train[n], train_tags[n] = rows[keep], [tags[i] for i in keep]
        held[n], held_tags[n] = rows[[4, 5, 10, 11]], [tags[i] for i in (4, 5, 10, 11)]
    return train, train_tags, held, held_tags


def build_model(where: str, versions: int = 3, seed: int = 5) -> dict[str, np.ndarray]:
    """Commit ``versions`` versions of model ``m`` (classes g0, g1, then one more class each) to the
    registry at ``where``; returns Alice's and Bob's landmark rows (``{"alice": ..., "bob": ...}``)."""
    names = [f"g{i}" for i in range(versions + 1)]
    data = synthetic_gestures(len(names), 12, seed=seed)
    train, tags, held, held_tags = split_by_person(data, names)
    learner = IncrementalLearner(LearnerConfig(strategy="icarl", strategy_params=FAST))
    reg = open_registry(where)
    try:
        for step in range(versions):
            new = names[:2] if step == 0 else [names[step + 1]]
            learner.learn({n: train[n] for n in new}, subjects=tags)
            known = list(learner.class_names)
            meta = VersionMeta(class_names=known, new_classes=new, tasks=learner.tasks)
            kept = {k: held[k] for k in known}
            arts = {LEARNER: learner.to_bytes(), HOLDOUT: holdout_to_bytes(kept, held_tags)}
            reg.commit(MODEL, meta, arts)
    finally:
        reg.close()
    return {
        "alice": np.concatenate([data[n][:6] for n in names]),
        "bob": np.concatenate([data[n][6:12] for n in names]),
    }


def stored_bytes(where: str) -> bytes:
    """Every byte the registry stores: every file under the data directory (WAL, journals and
    temporary files included), or every blob in the database."""
    if not where.startswith("postgresql://"):
        return b"".join(p.read_bytes() for p in sorted(Path(where).rglob("*")) if p.is_file())
    reg = open_registry(where)
    try:
        return b"".join(reg.blobs.get(digest) for digest, *_ in sorted(reg.blobs.list_blobs()))
    finally:
        reg.close()


def rows_found(haystack: bytes, rows: np.ndarray) -> int:
    """How many of ``rows`` (float32 landmarks) occur byte for byte in ``haystack``."""
    return sum(np.ascontiguousarray(r, dtype=np.float32).tobytes() in haystack for r in rows)


def subjects_of_version(reg: ModelRegistry, version: int) -> set[str]:
    """The subject tags a version holds (exemplars and held-out samples); loads it whole."""
    record = reg.get(MODEL, version)
    learner = IncrementalLearner.from_bytes(reg.read_artifact(record, LEARNER))
    tags = {t for c in learner.memory.classes for t in learner.memory.subjects_of(c)}
    if HOLDOUT in record.artifacts:
        held = holdout_subjects_from_bytes(reg.read_artifact(record, HOLDOUT))
        tags |= {t for ts in held.values() for t in ts}
    return tags


# Importing torch takes seconds here: the launcher imports everything once and forks a child per
# operation. A child sets its fault points (``set_faults``), runs one registry operation and exits;
# a ``kill`` fault point SIGKILLs it like any process. Nothing is shared with it but imported code.
LAUNCHER = textwrap.dedent(
    """
    import json, os, sys, traceback
    from hagil_service.registry.faults import set_faults
    import erasure_helpers as eh
    for line in sys.stdin:
        faults, op, args = json.loads(line)
        pid = os.fork()
        if pid == 0:
            code = 0
            try:
                set_faults(faults)
                out = eh.run_operation(op, args)
                print(json.dumps({"ok": out}), flush=True)
            except BaseException as exc:
                print(json.dumps({"error": f"{type(exc).__name__}: {exc}"}), flush=True)
                traceback.print_exc()
                code = 3
            os._exit(code)
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"status": status}), flush=True)
    """
)


def run_operation(op: str, args: dict[str, Any]) -> Any:
    """One registry operation of the crash matrix (in a launcher's child)."""
    from hagil_service.lifecycle.erasure import erase_subject_everywhere
    from hagil_service.lifecycle.operations import (
        merge_classes,
        remove_class,
        rename_class,
        update_class,
    )

    reg = open_registry(args["where"])
    try:
        if op == "erase":
            report = erase_subject_everywhere(reg, MODEL, args["subject"])
            return {"new_version": report.new_version, "rewritten": report.rewritten_versions}
        if op == "rollback":
            return reg.set_current(MODEL, args["version"]).version
        if op == "gc":
            return reg.gc().deleted_blobs
        current = reg.get(MODEL)
        learner = IncrementalLearner.from_bytes(reg.read_artifact(current, LEARNER))
        if op == "remove":
            remove_class(learner, args["class"])
        elif op == "rename":
            rename_class(learner, args["class"], args["new_name"])
        elif op == "merge":
            merge_classes(learner, args["classes"], args["into"])
        elif op == "update":  # Carol's new samples of the class: a short training, then the commit
            carol = synthetic_gestures(1, 8, seed=99)["g0"]
            update_class(learner, args["class"], carol, subjects=["carol"] * len(carol))
        else:
            raise ValueError(f"unknown operation {op!r}")
        names = list(learner.class_names)
        meta = VersionMeta(class_names=names, tasks=learner.tasks, extra={"operation": op})
        arts = {LEARNER: learner.to_bytes(), HOLDOUT: reg.read_artifact(current, HOLDOUT)}
        return reg.commit(MODEL, meta, arts, expect_current=current.version).version
    finally:
        reg.close()


class Launcher:
    """The forking launcher process; ``run`` one operation in a child, get (wait status, answer)."""

    def __init__(self) -> None:
        here = str(Path(__file__).resolve().parent)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([here, os.environ.get("PYTHONPATH", "")])}
        env.pop("HAGIL_FAULTS", None)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", LAUNCHER],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )

    def run(self, op: str, args: dict[str, Any], faults: str = "") -> tuple[int, Any]:
        assert self.proc.stdin is not None and self.proc.stdout is not None
        self.proc.stdin.write(json.dumps([faults, op, args]) + "\n")
        self.proc.stdin.flush()
        answer: Any = None
        for line in self.proc.stdout:
            try:
                msg = json.loads(line)
            except ValueError:  # something the operation printed
                continue
            if "status" in msg:
                return int(msg["status"]), answer
            answer = msg
        raise RuntimeError(f"the launcher exited ({self.proc.wait()})")

    def close(self) -> None:
        if self.proc.stdin is not None:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def spawn(op: str, args: dict[str, Any], faults: str = "") -> subprocess.Popen[str]:
    """One operation in a fresh process (its fault points' lines on stderr)."""
    here = str(Path(__file__).resolve().parent)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([here, os.environ.get("PYTHONPATH", "")])}
    env["HAGIL_FAULTS"] = faults
    code = f"import json, erasure_helpers as eh; print(json.dumps(eh.run_operation({op!r}, {args!r})))"
    return subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )


def wait_for_faults(proc: subprocess.Popen[str], point: str, count: int, timeout: float = 120.0) -> None:
    """Block until ``proc`` reported reaching fault point ``point`` ``count`` times."""
    import time

    assert proc.stderr is not None
    seen, deadline = 0, time.monotonic() + timeout
    while seen < count:
        line = proc.stderr.readline()
        assert line, f"the process exited early ({proc.wait()}): {proc.stdout.read() if proc.stdout else ''}"
        seen += line.startswith(f"hagil-fault: {point}")
        assert time.monotonic() < deadline, f"the process never reached {point} {count} times"
