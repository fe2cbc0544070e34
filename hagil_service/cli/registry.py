"""`hagil registry list|show|export|import|gc|erase|migrate`: the model registry, without a server.

Reads the same config as `hagil serve` (the data dir or ``registry.url``, the retention policy). A
running server follows its registry (LISTEN/NOTIFY on PostgreSQL, a re-check every
``registry.recheck_seconds`` on SQLite), so an `import` reaches it within that time.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path
from typing import Any


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("registry", help="list, show, export, import and gc model versions")
    p.add_argument("--config", type=Path, help="YAML or TOML config (default: $HAGIL_CONFIG)")
    p.add_argument("--data-dir", type=Path, help="registry directory (config: storage.data_dir)")
    p.add_argument("--url", help="shared registry, postgresql://USER:PASSWORD@HOST/DB (config: registry.url)")
    sub = p.add_subparsers(dest="registry_command", required=True, metavar="COMMAND")

    s = sub.add_parser("list", help="models, or one model's versions (newest last)")
    s.add_argument("model", nargs="?")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_list)

    s = sub.add_parser("show", help="one version's full record as JSON")
    s.add_argument("model")
    s.add_argument("version", nargs="?", type=int, default=0, help="default: current")
    s.set_defaults(func=cmd_show)

    s = sub.add_parser("export", help="write a version to a self-contained .zip")
    s.add_argument("model")
    s.add_argument("--version", type=int, default=0, help="default: current")
    s.add_argument("-o", "--output", type=Path, required=True)
    s.set_defaults(func=cmd_export)

    s = sub.add_parser("import", help="commit an exported version as a model's new current version")
    s.add_argument("file", type=Path)
    s.add_argument("--model", help="target model id (default: the exported one)")
    s.add_argument("--note", default="")
    s.set_defaults(func=cmd_import)

    s = sub.add_parser("gc", help="apply the retention policy: drop old versions and unused files")
    s.add_argument("--keep-last", type=int, help="newest versions kept per model (config: storage.retention)")
    s.add_argument("--keep-days", type=float, help="also keep versions younger than this")
    s.add_argument("--orphan-grace", type=float, help="seconds before an unreferenced file may go")
    s.add_argument(
        "--keep-jobs-days",
        type=float,
        help="prune rows of jobs that ended longer ago (config: storage.retention.keep_jobs_days)",
    )
    s.add_argument("--dry-run", action="store_true")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_gc)

    s = sub.add_parser("erase", help="erase a person's samples from a model and all its older versions")
    s.add_argument("--model", required=True)
    s.add_argument("--subject", required=True, help="the subject tag the samples were taught with")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_erase)

    s = sub.add_parser(
        "migrate",
        help="copy every model and version into another registry, hashes verified (idempotent)",
        description="Copy a registry (a data directory or a postgresql:// URL) into another, keeping "
        "version numbers, times and hashes. Re-running copies only what is missing. Stop the servers "
        "that write to either registry first.",
    )
    s.add_argument("--from", dest="source", required=True, help="data directory or postgresql:// URL")
    s.add_argument("--to", dest="target", required=True, help="data directory or postgresql:// URL")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=cmd_migrate)


@contextlib.contextmanager
def _opened(args: argparse.Namespace, read_only: bool = False) -> Iterator[Any]:
    """The registry, closed when the command is done; ``read_only`` for commands that write
    nothing, so they work on a full disk."""
    from hagil_service.config import load_settings
    from hagil_service.config.registry import open_registry

    settings = load_settings(args.config, storage={"data_dir": args.data_dir}, registry={"url": args.url})
    args.settings = settings
    with contextlib.closing(open_registry(settings, read_only=read_only)) as reg:
        yield reg


def _answer(args: argparse.Namespace, data: dict[str, Any], text: str) -> None:
    """A command's answer: ``data`` as JSON with --json, else the line ``text``."""
    print(json.dumps(data, indent=2) if args.json else text)


def _when(ts: float) -> str:
    return datetime.fromtimestamp(ts, tz=UTC).strftime("%Y-%m-%d %H:%M:%S")


def cmd_list(args: argparse.Namespace) -> int:
    with _opened(args, read_only=True) as reg:
        if args.model is None:
            models = reg.list_models()
            if args.json:
                print(json.dumps({"models": [m.model_dump() for m in models]}, indent=2))
            for m in [] if args.json else models:
                print(
                    f"{m.model_id}: current {m.current_version}, {m.num_versions} version(s), "
                    f"updated {_when(m.updated_at)}"
                )
            return 0
        current = reg.get_model(args.model).current_version
        versions = reg.list_versions(args.model)
        if args.json:
            print(json.dumps({"versions": [v.model_dump(mode="json") for v in versions]}, indent=2))
            return 0
        for v in versions:
            acc = "" if v.accuracy.overall is None else f", held-out {100 * v.accuracy.overall:.1f}%"
            what = f"+{','.join(v.new_classes)}" if v.kind == "train" else f"{v.kind} of {v.parent_version}"
            if v.extra.get("operation") not in (None, "add"):
                what = f"{v.extra['operation']} {json.dumps(v.extra.get('arguments', {}))}"
            mark = "*" if v.version == current else " "
            print(
                f"{mark} {v.version}: {what}, {len(v.class_names)} classes{acc}, "
                f"{_when(v.created_at)}, {v.content_hash[:19]}"
            )
        return 0


def cmd_show(args: argparse.Namespace) -> int:
    with _opened(args, read_only=True) as reg:
        print(json.dumps(reg.get(args.model, args.version).model_dump(mode="json"), indent=2))
        return 0


def cmd_export(args: argparse.Namespace) -> int:
    with _opened(args, read_only=True) as reg:
        record = reg.export_version(args.model, args.version, args.output)
        print(f"exported {record.model_id} version {record.version} ({record.content_hash}) to {args.output}")
        return 0


def cmd_import(args: argparse.Namespace) -> int:
    with _opened(args) as reg:
        record = reg.import_version(args.file, args.model, args.note)
        print(f"imported as {record.model_id} version {record.version} ({record.content_hash})")
        return 0


def cmd_gc(args: argparse.Namespace) -> int:
    with _opened(args, read_only=args.dry_run) as reg:
        policy = args.settings.storage.retention
        updates = {
            "keep_last": args.keep_last,
            "keep_within_days": args.keep_days,
            "orphan_grace_seconds": args.orphan_grace,
            "keep_jobs_days": args.keep_jobs_days,
        }
        policy = policy.model_validate(
            {**policy.model_dump(), **{k: v for k, v in updates.items() if v is not None}}
        )
        report = reg.gc(policy, dry_run=args.dry_run)
        data = {
            "dry_run": report.dry_run,
            "deleted_versions": [{"model_id": m, "version": v} for m, v in report.deleted_versions],
            "deleted_files": report.deleted_blobs,
            "freed_bytes": report.freed_bytes,
            "pruned_jobs": report.pruned_jobs,
        }
        verb = "would remove" if report.dry_run else "removed"
        _answer(
            args,
            data,
            f"{verb} {len(report.deleted_versions)} version(s) and {report.deleted_blobs} file(s), "
            f"{report.freed_bytes / 1e6:.1f} MB, and {report.pruned_jobs} finished job row(s)",
        )
        return 0


def cmd_erase(args: argparse.Namespace) -> int:
    """A server running on this data dir keeps serving what it loaded: restart it afterwards."""
    from dataclasses import asdict

    from hagil_service.lifecycle.erasure import erase_subject_everywhere

    with _opened(args) as reg:
        open_set = args.settings.model_settings(args.model).open_set
        # the model's job lock too (as the server's erase job holds it): a job of a server on this
        # registry that read an older version before the erasure cannot commit what it trained on it
        with reg.catalogue.model_lock(args.model, reg.write_timeout):
            report = erase_subject_everywhere(reg, args.model, args.subject, open_set)
        new = f"new version {report.new_version}" if report.new_version else "no new version needed"
        _answer(
            args,
            asdict(report),
            f"{args.model}: {new}; removed {report.exemplars_removed} exemplar(s) and "
            f"{report.holdout_removed} held-out sample(s) from it; rewrote versions "
            f"{report.rewritten_versions or 'none'}, deleted versions {report.deleted_versions or 'none'}, "
            f"deleted {report.deleted_blobs} file(s)"
            + (f"; classes removed: {report.removed_classes}" if report.removed_classes else ""),
        )
        return 0


def _open_location(where: str) -> Any:
    from hagil_service.registry import ModelRegistry
    from hagil_service.registry.postgres import is_postgres_url

    return ModelRegistry.connect(where) if is_postgres_url(where) else ModelRegistry.open(where)


def cmd_migrate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from hagil_service.registry.migrate import migrate_registry

    with (
        contextlib.closing(_open_location(args.source)) as src,
        contextlib.closing(_open_location(args.target)) as dst,
    ):
        total = sum(m.num_versions for m in src.list_models())
        with tqdm(total=total, unit="version", disable=args.json or None, file=sys.stderr) as bar:

            def progress(model_id: str, done: int, of: int) -> None:
                bar.set_description(model_id)
                bar.update(1)

            report = migrate_registry(src, dst, progress)
    data = {
        "models": report.models,
        "versions_copied": report.versions_copied,
        "versions_present": report.versions_present,
        "blobs_copied": report.blobs_copied,
        "bytes_copied": report.bytes_copied,
        "conflicts": report.conflicts,
    }
    _answer(
        args,
        data,
        f"{report.models} model(s): copied {report.versions_copied} version(s) "
        f"({report.bytes_copied / 1e6:.2f} MB in {report.blobs_copied} blob(s)), "
        f"{report.versions_present} already there; every hash verified",
    )
    for c in [] if args.json else report.conflicts:  # JSON has them in "conflicts"
        print(f"conflict: {c}", file=sys.stderr)
    return 1 if report.conflicts else 0
