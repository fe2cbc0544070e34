"""The registry's cold path, side by side for several source trees: open, commit a version, list versions.

    python scripts/registry_cold_path.py --tree /tmp/main --tree . [--rounds 3] [-n 30]

Each tree's ``hagil_service`` is imported in a child process of its own (``PYTHONPATH=<tree>``), so
two versions of the registry code run on the same machine, interpreter, disk and database, in
alternating rounds (the trees take turns, so a neighbour's load hits both). Per backend (SQLite in a
temporary directory, PostgreSQL in a throw-away cluster started once for every tree):

- ``import``: ``import hagil_service.registry`` (+ its PostgreSQL module), once per child;
- ``first open``: the first ``ModelRegistry.open`` / ``.connect`` in the process (cold caches);
- ``open``: opening (and closing) an existing registry again, median of N;
- ``commit``: ``commit`` of a new version (a 64 KiB learner, a 16 KiB holdout), median of N;
- ``list``: ``list_versions`` of a model with 20 versions, median of N.

Prints one table per backend, milliseconds, median over every round's samples (and the spread of
the round medians). Needs PostgreSQL's binaries for the PostgreSQL rows (skipped otherwise).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, os, sys, tempfile, time, uuid
t0 = time.perf_counter()
import hagil_service.registry as registry_pkg
from hagil_service.registry import ModelRegistry, VersionMeta
if sys.argv[1] == "postgres":
    import hagil_service.registry.postgres  # noqa: F401
imported = time.perf_counter() - t0
backend, n, url = sys.argv[1], int(sys.argv[2]), sys.argv[3]
meta = VersionMeta(class_names=["a", "b", "c"], new_classes=["c"], strategy="icarl", epochs=5,
                   strategy_params={"memory": 200}, accuracy={"overall": 0.9, "per_class": {"a": 0.9}})
def artifacts():
    return {"learner": os.urandom(64 * 1024), "holdout": os.urandom(16 * 1024)}
if backend == "sqlite":
    where = tempfile.mkdtemp(prefix="hagil-cold-")
    opener = lambda: ModelRegistry.open(where)
else:
    import psycopg
    name = "cold_" + uuid.uuid4().hex[:10]
    with psycopg.connect(url, autocommit=True) as c:
        c.execute(f'CREATE DATABASE "{name}"')
    where = url.rsplit("/", 1)[0] + "/" + name
    opener = lambda: ModelRegistry.connect(where)
t0 = time.perf_counter()
reg = opener()
first_open = time.perf_counter() - t0
for _ in range(20):
    reg.commit("listed", meta, artifacts())
reg.close()
out = {"file": registry_pkg.__file__, "import": imported, "first_open": first_open,
       "open": [], "commit": [], "list": []}
for _ in range(n):
    t0 = time.perf_counter(); r = opener(); out["open"].append(time.perf_counter() - t0); r.close()
reg = opener()
reg.list_versions("listed")  # warm
for _ in range(n):
    data = artifacts()
    t0 = time.perf_counter(); reg.commit("m", meta, data); out["commit"].append(time.perf_counter() - t0)
for _ in range(n):
    t0 = time.perf_counter(); reg.list_versions("listed"); out["list"].append(time.perf_counter() - t0)
reg.close()
print(json.dumps(out))
"""
METRICS = ("import", "first_open", "open", "commit", "list")


def run_child(tree: Path, backend: str, n: int, url: str) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree), "HAGIL_FAULTS": ""}
    proc = subprocess.run(
        [sys.executable, "-c", CHILD, backend, str(n), url],
        capture_output=True,
        text=True,
        env=env,
        cwd=tempfile.gettempdir(),
        check=False,
    )
    if proc.returncode:
        raise SystemExit(f"{tree} ({backend}) failed:\n{proc.stderr[-3000:]}")
    result = json.loads(proc.stdout.strip().splitlines()[-1])
    if not Path(result["file"]).resolve().is_relative_to(tree.resolve()):
        raise SystemExit(f"{tree}: imported {result['file']} instead (is PYTHONPATH honoured?)")
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tree", action="append", type=Path, required=True, help="a source tree (repeatable)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds per tree and backend")
    ap.add_argument("-n", type=int, default=30, help="samples per metric per round")
    ap.add_argument("--backend", choices=["sqlite", "postgres"], action="append")
    args = ap.parse_args(argv)
    backends = args.backend or ["sqlite", "postgres"]
    sys.path.insert(0, str(args.tree[-1] / "tools"))  # the throw-away PostgreSQL of hagil-tools
    sys.path.insert(0, str(args.tree[-1]))
    from hagil_tools.bench.pgcluster import PG_BIN, throwaway_postgres

    samples: dict[tuple[str, str], dict[str, list[list[float]]]] = {}
    cluster_cm = throwaway_postgres() if "postgres" in backends and PG_BIN is not None else None
    cluster = cluster_cm.__enter__() if cluster_cm else None
    try:
        for backend in backends:
            if backend == "postgres" and cluster is None:
                print("postgres: skipped (no PostgreSQL binaries)")
                continue
            url = cluster.url() if cluster else ""
            for _ in range(args.rounds):
                for tree in args.tree:
                    got = run_child(tree, backend, args.n, url)
                    slot = samples.setdefault((backend, str(tree)), {m: [] for m in METRICS})
                    for m in METRICS:
                        slot[m].append(got[m] if isinstance(got[m], list) else [got[m]])
    finally:
        if cluster_cm:
            cluster_cm.__exit__(None, None, None)
    print(f"ms; median over {args.rounds} round(s) x {args.n} samples (import, first open: one per round);")
    print("[min-max of the round medians]")
    for backend in backends:
        rows = [(tree, samples.get((backend, str(tree)))) for tree in args.tree]
        if not all(r for _, r in rows):
            continue
        print(f"\n{backend}")
        print(f"{'tree':<34}" + "".join(f"{m:>22}" for m in METRICS))
        for tree, slot in rows:
            assert slot is not None
            cells = []
            for m in METRICS:
                flat = [x for r in slot[m] for x in r]
                per_round = [statistics.median(r) * 1e3 for r in slot[m]]
                cells.append(
                    f"{statistics.median(flat) * 1e3:8.3f} [{min(per_round):.2f}-{max(per_round):.2f}]"
                )
            print(f"{str(tree)[-34:]:<34}" + "".join(f"{c:>22}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
