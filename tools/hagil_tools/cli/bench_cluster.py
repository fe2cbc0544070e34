"""Cluster: N replicas on one PostgreSQL registry: propagation, job races, kills, throughput.

    hagil bench cluster --replicas 3 --json cluster.json        # starts its own PostgreSQL
    hagil bench cluster --replicas 2 --postgres postgresql://... --commits 20 --jobs 10 --kills 3

Real `hagil serve` processes (forked from one warm launcher) share a registry in PostgreSQL (a
throw-away cluster unless ``--postgres`` names one; it then writes models named ``bench-*``).

- ``propagation_ms`` {p50, p99}: ``--commits`` Rollbacks on replica A (each one is a commit), from
  the commit's timestamp (``created_at``, stamped inside the transaction; same machine, same clock)
  to the first Predict on replica B answering from the new version (B is asked back to back, no
  sleep between calls). It includes B loading the version completely before the swap; a rollback's
  learner is one B served lately, so B swaps it in without reading it again.
  ``propagation_from_call_ms`` starts the clock before the Rollback call instead (adds A's own work:
  loading the rolled-back learner, the commit). ``propagation_train_ms``: the same for
  ``--train-commits`` AddClass commits on A, whose learners B must read and deserialise.
- ``--jobs`` AddClass jobs, one new class each, on one model, sent from as many threads to replicas
  in turn: ``versions_lost`` (jobs reported committed whose version or class is missing),
  ``versions_duplicated`` (a version number reported by two jobs), and the versions must be contiguous.
- ``--kills`` trials: an AddClass on the training replica, which is SIGKILLed while it trains (the
  job is slowed at the commit so some kills land inside it), then restarted. ``half_versions``:
  versions whose artifacts are missing or fail their hash; ``jobs_committed`` / ``jobs_failed`` count
  the trials whose version landed / whose client saw the failure; a trial neither is an error.
  ``kill_job_rows`` {failed, committed, open}: the killed replica's jobs in the registry's job table
  afterwards (failed: with the reason "replica victim stopped while training ..."; open must be 0).
- ``throughput`` {replicas_1, replicas_n}: Predict calls per second from ``--threads`` client threads,
  one replica vs all of them (round_robin). On 2 cores this shows cost, not scale.
- ``predict_p50_ms`` {sqlite, postgres, sqlite_b}: sequential Predict on fresh replicas (the cluster
  is stopped first) holding the same model, in rotating rounds; ``sqlite_b`` is a second SQLite
  replica, so ``sqlite_b_over_sqlite`` shows the noise between two identical replicas beside
  ``postgres_over_sqlite`` (serving never reads the database on the hot path).
"""

from __future__ import annotations

import argparse
import contextlib
import random
import tempfile
import threading
import time
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import yaml

FAST = {"strategy_params": {"epochs_first": 3, "epochs_incremental": 2}}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--replicas", type=int, default=3, help="hagil serve processes (>= 2)")
    p.add_argument("--postgres", help="postgresql:// URL of an existing database (default: start one)")
    p.add_argument("--commits", type=int, default=50, help="commits (rollbacks) timed for propagation")
    p.add_argument(
        "--train-commits", type=int, default=20, help="AddClass commits timed for propagation (new learners)"
    )
    p.add_argument("--jobs", type=int, default=50, help="racing AddClass jobs on one model")
    p.add_argument("--kills", type=int, default=10, help="SIGKILLs of the training replica mid-job")
    p.add_argument("--threads", type=int, default=4, help="client threads of the throughput runs")
    p.add_argument("--duration", type=float, default=5.0, help="seconds of each throughput run")
    p.add_argument(
        "--latency-calls", type=int, default=200, help="Predict calls per latency round (6 rounds)"
    )
    p.add_argument("--json", type=Path, default=None, help="also write the figures here")


def hands(cls: str, n: int = 10, seed: int = 0) -> np.ndarray:
    """Synthetic hands: one random shape per class name plus noise (no dataset needed)."""
    shape = np.random.default_rng(zlib.crc32(cls.encode())).uniform(0.1, 0.9, (21, 3))
    return (shape[None] + np.random.default_rng(seed).normal(0, 0.01, (n, 21, 3))).astype(np.float32)


def _config(root: Path, name: str, url: str | None) -> Path:
    cfg: dict[str, Any] = {
        "server": {"grace_seconds": 5, "drain_seconds": 0.2},
        "registry": {"url": url, "recheck_seconds": 2.0, "replica_name": name},
        "storage": {"data_dir": str(root / "sqlite-data")},  # only used when url is None
        "training": {"isolation": "thread"},
        "limits": {"max_queue_per_model": 64},
        "model_defaults": FAST,
        "observability": {"metrics_port": None},  # replicas share one machine: no fixed /metrics port
    }
    root.mkdir(parents=True, exist_ok=True)
    path = root / f"{name}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


@contextlib.contextmanager
def _database(url: str | None) -> Iterator[str]:
    if url:
        yield url
        return
    from hagil_tools.bench.pgcluster import throwaway_postgres

    with throwaway_postgres() as cluster:
        yield cluster.create_database()


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def _until_served(cb: Any, version: int, probe: np.ndarray, model_id: str) -> float:
    """Predict on B back to back until one answers from ``version``; the wall time then."""
    t0 = time.perf_counter()
    while cb.predict(landmarks=probe, model_id=model_id).model_version < version:
        if time.perf_counter() - t0 > 30:
            raise RuntimeError(f"version {version} did not reach replica B within 30 s")
    return time.time()


def propagation(a: Any, b: Any, commits: int, train_commits: int) -> dict[str, list[float]]:
    """Rollbacks on A (the commit's time to B's first answer from it, and from before the call),
    then AddClass commits on A (B reads and deserialises a learner it has never seen)."""
    from hagil_client import HagilClient

    out: dict[str, list[float]] = {"commit": [], "call": [], "train": []}
    probe = hands("p0", 1, 9)
    with HagilClient(a.target, timeout=60) as ca, HagilClient(b.target, timeout=60) as cb:
        ca.add_class({"p0": hands("p0"), "p1": hands("p1")}, model_id="bench-prop")
        ca.add_class({"p2": hands("p2")}, model_id="bench-prop")
        for i in range(commits):
            t0 = time.perf_counter()
            info = ca.rollback(1 + i % 2, model_id="bench-prop")
            now = _until_served(cb, info.version, probe, "bench-prop")
            out["call"].append(1000 * (time.perf_counter() - t0))
            assert info.created_at is not None  # stamped by A's registry inside the commit
            out["commit"].append(1000 * (now - info.created_at.timestamp()))
        for i in range(train_commits):
            info = ca.add_class({f"pt{i}": hands(f"pt{i}")}, model_id="bench-prop")
            now = _until_served(cb, info.version, probe, "bench-prop")
            assert info.created_at is not None
            out["train"].append(1000 * (now - info.created_at.timestamp()))
    return out


def race(replicas: list[Any], jobs: int, url: str) -> dict[str, Any]:
    from hagil_client import HagilClient, HagilRpcError

    reported: dict[str, int] = {}
    errors: list[str] = []
    lock = threading.Lock()

    def teach(i: int) -> None:
        target = replicas[i % len(replicas)].target
        with HagilClient(target, timeout=600) as c:
            try:
                v = c.add_class({f"r{i}": hands(f"r{i}", 8, i)}, model_id="bench-race").version
            except HagilRpcError as exc:
                with lock:
                    errors.append(f"r{i}: {exc}")
                return
        with lock:
            reported[f"r{i}"] = v

    threads = [threading.Thread(target=teach, args=(i,)) for i in range(jobs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    from hagil_service.registry import ModelRegistry

    reg = ModelRegistry.connect(url)  # the registry itself: a replica may not have caught up yet
    try:
        versions = [v.version for v in reg.list_versions("bench-race")]
        final = set(reg.get("bench-race").class_names)
    finally:
        reg.close()
    numbers = list(reported.values())
    lost = sorted(f"{cls}@v{v}" for cls, v in reported.items() if v not in versions or cls not in final)
    return {
        "lost": lost,
        "committed": len(reported),
        "errors": errors,
        "contiguous": versions == list(range(1, len(versions) + 1)),
        "versions_duplicated": len(numbers) - len(set(numbers)),
        "versions_lost": len(lost),
    }


def kills(launcher_replica: Any, others: list[Any], trials: int, url: str) -> dict[str, int]:
    from hagil_client import NO_RETRY, HagilClient, HagilRpcError
    from hagil_service.registry import ModelRegistry

    committed = failed = unclear = 0
    rng = random.Random(0)
    victim = launcher_replica
    with HagilClient(others[0].target, timeout=60) as c:
        c.add_class({"k0": hands("k0"), "k1": hands("k1")}, model_id="bench-kill")
    for t in range(trials):
        outcome: list[str] = []

        def teach(t: int = t, outcome: list[str] = outcome) -> None:
            with HagilClient(victim.target, timeout=120, retry=NO_RETRY) as c:
                try:
                    c.add_class({f"kx{t}": hands(f"kx{t}", 30, t)}, model_id="bench-kill")
                    outcome.append("committed")
                except HagilRpcError:
                    outcome.append("failed")

        reg = ModelRegistry.connect(url)
        before = reg.get_model("bench-kill").current_version
        th = threading.Thread(target=teach)
        th.start()
        time.sleep(rng.uniform(0.05, 0.6))
        victim.kill()
        th.join(60)
        after = reg.get_model("bench-kill").current_version
        landed = after == before + 1
        if outcome == ["committed"] and landed:
            committed += 1
        elif outcome == ["failed"] and after == before:
            failed += 1
        elif outcome == ["failed"] and landed:  # committed just before the kill, the answer lost
            committed += 1
        else:
            unclear += 1
        reg.close()
        victim.start()
    reg = ModelRegistry.connect(url)
    half = 0
    versions = reg.list_versions("bench-kill")
    for v in versions:
        try:
            for name in v.artifacts:
                reg.read_artifact(v, name)
        except Exception:
            half += 1
    contiguous = [v.version for v in versions] == list(range(1, len(versions) + 1))
    deadline = time.monotonic() + 60  # the job table: every killed job ends failed, with the reason
    while any(j.open for j in reg.catalogue.list_jobs("bench-kill", 1000)) and time.monotonic() < deadline:
        time.sleep(0.2)
    rows = [j for j in reg.catalogue.list_jobs("bench-kill", 1000) if j.replica == "victim"]
    died = [j for j in rows if j.state == "failed" and "stopped while training" in j.reason]
    reg.close()
    return {"jobs_committed": committed, "jobs_failed": failed, "jobs_unclear": unclear,
            "half_versions": half, "kill_versions_contiguous": int(contiguous),
            "job_rows_failed": len(died),
            "job_rows_committed": sum(j.state == "committed" for j in rows),
            "job_rows_open": sum(j.open for j in rows)}  # fmt: skip


def throughput(targets: list[str], threads: int, duration: float, model_id: str) -> float:
    from hagil_client import HagilClient

    count = [0]
    lock = threading.Lock()
    stop = time.perf_counter() + duration
    client = HagilClient(targets if len(targets) > 1 else targets[0], timeout=30)
    probe = hands("p0", 1, 3)

    def loop() -> None:
        n = 0
        while time.perf_counter() < stop:
            client.predict(landmarks=probe, model_id=model_id)
            n += 1
        with lock:
            count[0] += n

    ts = [threading.Thread(target=loop) for _ in range(threads)]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    client.close()
    return count[0] / duration


def p50_rounds(replicas: dict[str, Any], rounds: int = 6, calls: int = 200) -> dict[str, float]:
    """Sequential Predict p50 (ms) per replica, all holding the same model, in rotating rounds so
    the drift of a shared machine hits each alike."""
    from hagil_client import HagilClient

    probe = hands("p0", 1, 5)
    names = list(replicas)
    times: dict[str, list[float]] = {n: [] for n in names}
    clients = {n: HagilClient(r.target, timeout=30) for n, r in replicas.items()}
    try:
        for c in clients.values():
            c.add_class({"p0": hands("p0"), "p1": hands("p1"), "p2": hands("p2")}, model_id="bench-p50")
            for _ in range(50):
                c.predict(landmarks=probe, model_id="bench-p50")  # warm-up
        for r in range(rounds):
            for name in names[r % len(names) :] + names[: r % len(names)]:
                for _ in range(calls):
                    t0 = time.perf_counter()
                    clients[name].predict(landmarks=probe, model_id="bench-p50")
                    times[name].append(1000 * (time.perf_counter() - t0))
    finally:
        for c in clients.values():
            c.close()
    return {n: _pct(t, 50) for n, t in times.items()}


def run(args: argparse.Namespace) -> int:
    from hagil_tools.bench.replicas import Launcher
    from hagil_tools.cli.bench import emit

    if args.replicas < 2:
        raise SystemExit("--replicas must be at least 2")
    with tempfile.TemporaryDirectory(prefix="hagil-bench-cluster-") as tmp, _database(args.postgres) as url:
        root = Path(tmp)
        with Launcher() as launcher:
            reps = [launcher.replica(f"r{i}", _config(root, f"r{i}", url)) for i in range(args.replicas - 1)]
            slow = {"HAGIL_FAULTS": "commit.after_blobs=sleep:0.2,catalogue.commit=sleep:0.3"}
            victim = launcher.replica(
                "victim", _config(root, "victim", url), env=slow
            )  # kills land mid-commit
            reps.append(victim)
            for r in reps:
                r.start()
            print(f"{args.replicas} replicas up on {url.rsplit('@', 1)[-1]}", flush=True)
            timed = propagation(reps[0], reps[1], args.commits, args.train_commits)
            prop, prop_call, prop_train = timed["commit"], timed["call"], timed["train"]
            print(f"propagation p50 {_pct(prop, 50):.1f} ms, p99 {_pct(prop, 99):.1f} ms", flush=True)
            raced = race(reps, args.jobs, url)
            print(f"race: {raced['committed']} committed, errors {len(raced['errors'])}", flush=True)
            killed = kills(reps[-1], reps[:-1], args.kills, url)
            print(f"kills: {killed}", flush=True)
            one = throughput([reps[0].target], args.threads, args.duration, "bench-prop")
            many = throughput([r.target for r in reps], args.threads, args.duration, "bench-prop")
            for r in reps:  # a quiet machine for the latency pair: only the two replicas it measures
                r.terminate()
            solo = {
                "postgres": launcher.replica("pg-solo", _config(root, "pg-solo", url)),
                "sqlite": launcher.replica("sqlite-solo", _config(root / "sq1", "sqlite-solo", None)),
                "sqlite_b": launcher.replica("sqlite-b", _config(root / "sq2", "sqlite-b", None)),
            }
            for r in solo.values():
                r.start()
            p50 = p50_rounds(solo, rounds=6, calls=args.latency_calls)
    results = {
        "replicas": args.replicas,
        "propagation_ms": {"p50": _pct(prop, 50), "p99": _pct(prop, 99), "max": max(prop), "n": len(prop)},
        "propagation_from_call_ms": {"p50": _pct(prop_call, 50), "p99": _pct(prop_call, 99)},
        "propagation_train_ms": {
            "p50": _pct(prop_train, 50),
            "p99": _pct(prop_train, 99),
            "max": max(prop_train, default=float("nan")),
            "n": len(prop_train),
        },
        "versions_lost": raced["versions_lost"],
        "versions_duplicated": raced["versions_duplicated"],
        "race_versions_contiguous": raced["contiguous"],
        "race_jobs_committed": raced["committed"],
        "race_errors": raced["errors"][:5],
        "race_lost": raced["lost"][:10],
        "half_versions": killed["half_versions"],
        "jobs_committed": killed["jobs_committed"],
        "jobs_failed": killed["jobs_failed"],
        "jobs_unclear": killed["jobs_unclear"],
        "kill_versions_contiguous": bool(killed["kill_versions_contiguous"]),
        "kill_job_rows": {k: killed[f"job_rows_{k}"] for k in ("failed", "committed", "open")},
        "throughput": {"replicas_1": one, "replicas_n": many},
        "predict_p50_ms": {
            **p50,
            "postgres_over_sqlite": p50["postgres"] / p50["sqlite"],
            "sqlite_b_over_sqlite": p50["sqlite_b"] / p50["sqlite"],  # two identical replicas: the noise
        },
        "machine": "shared: figures are side by side in one run",
    }
    flat = {k: v for k, v in results.items() if not isinstance(v, dict | list)}
    nested = (
        "propagation_ms",
        "propagation_from_call_ms",
        "propagation_train_ms",
        "throughput",
        "predict_p50_ms",
    )
    for key in (*nested, "kill_job_rows"):
        flat.update({f"{key}.{k}": v for k, v in results[key].items()})  # type: ignore[attr-defined]
    emit(flat, None)
    if args.json:
        import json

        args.json.write_text(json.dumps(results, indent=2))
    return 0
