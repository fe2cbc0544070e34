"""The serving attacks of `hagil bench abuse` (issue 22): each a bounded loop returning its outcome.

- ``lock_order``: AddClass to new models with a missing base model, RenameClass of a missing class
  and AddClass past ``max_models``, side by side (once a deadlock froze every model call);
- ``stream_frames``: StreamPredict frames of 100,000 and 20,000 hands (predict-only token);
- ``near_limit_answers``: 40 concurrent Predicts whose answers come close to the send limit;
- ``silent_connections``: TCP connections that never speak, past the server's descriptor limit,
  while a teach call that writes the registry goes through an open connection;
- ``huge_subject``: an AddClass whose subject tag is 8 MiB (teach token), and the registry's size.
"""

from __future__ import annotations

import contextlib
import resource
import socket
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from hagil_tools.cli.bench_abuse_attacks import ATTACK, TEACH, Attacks, _loop, code_of, hands

STUCK_S = 10.0  # a call of the lock-order load slower than this counts as stuck


class ServingAttacks:
    def __init__(self, attacks: Attacks, pid: int | None, data_dir: Path | None) -> None:
        self.a, self.pb, self.stub = attacks, attacks.pb, attacks.stub
        self.pid, self.data_dir, self.seconds = pid, data_dir, attacks.seconds

    def _frame_stream(self, rows: np.ndarray) -> str:
        frame = self.pb.StreamPredictRequest()
        frame.frame.landmarks.dims = 3
        frame.frame.landmarks.values.extend(rows.ravel().tolist())
        config = self.pb.StreamPredictRequest(
            config=self.pb.StreamConfig(model_id="default", smoothing_window=30)
        )
        return self.a.stream(ATTACK, [config, frame, frame], timeout=30)

    # each returns its outcome entry --------------------------------------------------------------
    def lock_order(self) -> dict[str, Any]:
        md, pb = self.a.md(TEACH), self.pb
        slow: Counter[str] = Counter()

        def one(i: int) -> Any:
            t0 = time.monotonic()
            try:
                kind = i % 3
                if kind == 0:
                    return self.a.add_class(TEACH, f"lock-new-{i}", "x", base_model_id="lock-no-such-base")
                if kind == 1:
                    req = pb.RenameClassRequest(
                        model_id="default", class_name=f"missing-{i}", new_name=f"z{i}"
                    )
                    return self.stub.RenameClass(req, timeout=STUCK_S * 2, metadata=md)
                return self.a.add_class(TEACH, f"lock-over-{i}", "y")
            finally:
                if time.monotonic() - t0 > STUCK_S:
                    slow["stuck"] += 1

        out = _loop(self.seconds, 300, one, 6)
        time.sleep(1.0)  # what the load queued has ended by now, unless it is stuck
        jobs = self.stub.ListJobs(pb.ListJobsRequest(model_id="default", limit=1000), timeout=10, metadata=md)
        open_jobs = sum(j.state in (pb.JobInfo.QUEUED, pb.JobInfo.RUNNING) for j in jobs.jobs)
        return {**out, "stuck_calls": slow["stuck"], "stuck_jobs": int(open_jobs), "expected": "no stall"}

    def stream_frames(self) -> dict[str, Any]:
        huge = hands("a", 100_000)
        codes: Counter[str] = Counter({self._frame_stream(huge): 1})
        mid = hands("a", 20_000)
        threads = [threading.Thread(target=lambda: codes.update([self._frame_stream(mid)])) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        return {"calls": 9, "codes": dict(codes), "expected": "RESOURCE_EXHAUSTED before any work"}

    def near_limit_answers(self) -> dict[str, Any]:
        req = self.pb.PredictRequest(model_id="wide", top_k=100)  # ~13.8 KB of answer per hand
        req.landmarks.dims = 3
        req.landmarks.values.extend(hands("x", 4500).ravel().tolist())  # ~62 MB: under the 64 MiB limit
        md = self.a.md(ATTACK)
        out = _loop(self.seconds + 10, 40, lambda i: self.stub.Predict(req, timeout=30, metadata=md), 40)
        return {**out, "expected": "OK while the answer budget lasts, RESOURCE_EXHAUSTED beyond"}

    def silent_connections(self) -> dict[str, Any]:
        host, port = self.a.target.rsplit(":", 1)
        limit = _fd_limit(self.pid) or 1024
        want = min(limit + 100, 4096)  # past the server's limit (bounded: this process holds them too)
        soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
        if soft < want + 64:
            with contextlib.suppress(ValueError, OSError):
                resource.setrlimit(resource.RLIMIT_NOFILE, (min(hard, want + 256), hard))
        socks: list[socket.socket] = []
        peak = 0
        try:
            for _ in range(want):
                try:
                    socks.append(socket.create_connection((host.strip("[]"), int(port)), timeout=2))
                except OSError:
                    break
            time.sleep(1.0)
            peak = _fds(self.pid)
            # a class for a model that exists (the lock-order load filled max_models with new ones); the
            # registry writes files
            teach = code_of(lambda: self.a.add_class(TEACH, "default", "fd-flood"))
            predict = code_of(lambda: self.a.predict(ATTACK, model_id="default", rows=hands("a", 1)))
        finally:
            for s in socks:
                s.close()
        return {
            "connections": len(socks),
            "server_fd_limit": limit,
            "server_fds_peak": peak,
            "teach_during_flood": teach,
            "predict_during_flood": predict,
            "expected": "OK, OK: the connection cap keeps descriptors for the registry",
        }

    def huge_subject(self) -> dict[str, Any]:
        before = _size(self.data_dir)
        req = self.pb.AddClassRequest(model_id="default")
        c = req.classes.add(name="subject-bomb", subject="s" * (8 * 1024 * 1024))
        c.landmarks.dims = 3
        c.landmarks.values.extend(hands("subject-bomb", 40).ravel().tolist())
        code = code_of(lambda: list(self.stub.AddClass(req, timeout=60, metadata=self.a.md(TEACH))))
        return {
            "code": code,
            "registry_growth_mb": (_size(self.data_dir) - before) / 2**20,
            "expected": "INVALID_ARGUMENT, no growth",
        }


def _fd_limit(pid: int | None) -> int:
    with contextlib.suppress(OSError, ValueError):
        for line in Path(f"/proc/{pid}/limits").read_text().splitlines():
            if line.startswith("Max open files"):
                return int(line.split()[3])
    return 0


def _fds(pid: int | None) -> int:
    with contextlib.suppress(OSError):
        return len(list(Path(f"/proc/{pid}/fd").iterdir()))
    return 0


def _size(root: Path | None) -> int:
    if root is None or not root.exists():
        return 0
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
