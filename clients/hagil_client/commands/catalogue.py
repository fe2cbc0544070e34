"""`hagil client models | versions | show | classes | rollback | jobs | job ID`: what a server holds."""

from __future__ import annotations

import argparse
import json
from typing import Any

from hagil_client.client import HagilClient
from hagil_client.commands.inputs import non_negative_int, positive_int
from hagil_client.commands.output import emit, open_set_words, version_dict
from hagil_client.types import JobInfo


def cmd_models(client: HagilClient, args: argparse.Namespace) -> int:
    models = client.list_models()
    lines = [
        f"{m.model_id}: version {m.current_version or '-'} of {m.num_versions}, "
        f"{len(m.class_names)} classes, "
        f"{m.strategy}, {m.backend}" + (f", {m.pending_jobs} job(s) pending" if m.pending_jobs else "")
        for m in models
    ]
    emit(args, {"models": [m.to_dict() for m in models]}, "\n".join(lines) or "no models")
    return 0


def cmd_versions(client: HagilClient, args: argparse.Namespace) -> int:
    versions = client.list_versions(args.model)
    lines = []
    for v in versions:
        acc = "" if v.accuracy.overall is None else f", held-out {100 * v.accuracy.overall:.1f}%"
        acc += open_set_words(v)
        what = f"+{','.join(v.new_classes)}" if v.kind == "train" else f"{v.kind} of {v.parent_version}"
        if v.operation not in ("", "add", "rollback", "import"):  # lineage (docs/LIFECYCLE.md)
            what = f"{v.operation} {json.dumps(v.arguments, sort_keys=True, ensure_ascii=False)}"
        created = f"{v.created_at:%Y-%m-%d %H:%M:%S}" if v.created_at else "-"
        lines.append(
            f"{'*' if v.current else ' '} {v.version}: {what}, {len(v.class_names)} classes{acc} "
            f"({created}, {v.content_hash[:19]})"
        )
    emit(
        args,
        {"model_id": args.model, "versions": [version_dict(v) for v in versions]},
        "\n".join(lines) or "no versions",
    )
    return 0


def cmd_show(client: HagilClient, args: argparse.Namespace) -> int:
    v = client.get_version(args.model, args.version)
    emit(args, version_dict(v), json.dumps(version_dict(v), indent=2, ensure_ascii=False))
    return 0


def cmd_rollback(client: HagilClient, args: argparse.Namespace) -> int:
    v = client.rollback(args.version, model_id=args.model, note=args.note)
    emit(
        args,
        version_dict(v),
        f"model {v.model_id}: version {v.parent_version} is current again as version {v.version}",
    )
    return 0


def cmd_classes(client: HagilClient, args: argparse.Namespace) -> int:
    version, classes = client.list_classes(args.model, args.version)
    data = {"model_id": args.model, "model_version": version, "classes": [c.__dict__ for c in classes]}
    text = "\n".join(f"{c.name} (task {c.task_index}, {c.exemplars} exemplars)" for c in classes)
    emit(args, data, text or "no classes")
    return 0


def _job_line(j: JobInfo) -> str:
    when = f"{j.created_at:%Y-%m-%d %H:%M:%S}" if j.created_at else "-"
    result = f" -> version {j.version}" if j.version else ""
    reason = f": {j.reason}" if j.reason else ""
    return f"{j.job_id} {j.operation} on {j.replica}, {j.state}{result} ({when}){reason}"


def _job_dict(j: JobInfo) -> dict[str, Any]:
    return {k: (v.isoformat() if hasattr(v, "isoformat") else v) for k, v in j.__dict__.items()}


def cmd_jobs(client: HagilClient, args: argparse.Namespace) -> int:
    jobs = client.list_jobs(args.model, args.limit)
    data = {"model_id": args.model, "jobs": [_job_dict(j) for j in jobs]}
    emit(args, data, "\n".join(_job_line(j) for j in jobs) or "no jobs")
    return 0


def cmd_job(client: HagilClient, args: argparse.Namespace) -> int:
    job = client.get_job(args.job_id, args.model)
    emit(args, _job_dict(job), _job_line(job))
    return 0


def register(command: Any) -> None:
    command("models", cmd_models, "list the models")
    command("versions", cmd_versions, "list a model's versions, newest last")
    p = command("show", cmd_show, "one version in full")
    p.add_argument("--version", type=non_negative_int, default=0, help="default: current")
    p = command("classes", cmd_classes, "a version's classes")
    p.add_argument("--version", type=non_negative_int, default=0, help="default: current")
    p = command("rollback", cmd_rollback, "make an older version current again")
    p.add_argument("--version", type=positive_int, required=True, help="the version to bring back")
    p.add_argument("--note", default="")
    p = command("jobs", cmd_jobs, "a model's recent jobs on any replica, newest first (teach role)")
    p.add_argument("--limit", type=non_negative_int, default=0, help="how many (default 50)")
    p = command("job", cmd_job, "one job by its id: committed (which version) or failed, and why")
    p.add_argument("job_id", help="the job id its progress showed")
