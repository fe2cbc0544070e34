"""`hagil client update-class | remove-class | rename-class | merge-classes | erase-subject | delete-model`.

Each commits a new version that records its operation (``hagil client versions`` shows it); see
docs/LIFECYCLE.md. ``dry_run`` prints a ``--validate-only`` job's figures (add-class uses it too).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Iterator
from dataclasses import asdict
from typing import Any

from hagil_client import lifecycle as lc
from hagil_client.client import HagilClient, Samples
from hagil_client.commands.inputs import (
    UsageError,
    existing_file,
    existing_folder,
    fraction,
    image_files,
    non_negative_float,
    npz_classes,
    positive_int,
)
from hagil_client.commands.output import emit, progress_printer, skip_reporter, version_dict, version_line
from hagil_client.types import Progress, VersionInfo


def _samples(args: argparse.Namespace) -> Samples:
    if bool(args.images) == bool(args.landmarks):
        raise UsageError("give --images DIR or --landmarks F.npz")
    if args.images:
        files = image_files(args.images, args.limit, args.glob)
        if not files:
            what = f"matching --glob {args.glob!r} " if args.glob else ""
            raise UsageError(f"no image files {what}in {args.images}")
        return Samples(images=files)
    source = args.source or args.name
    rows = npz_classes(args.landmarks, [source], args.limit).get(source)
    if rows is None or not len(rows):
        raise UsageError(f"{args.landmarks} has no rows of class {source!r}")
    return Samples(landmarks=rows)


def _forgetting_rows(p: Progress | None) -> list[dict[str, Any]]:
    if p is None:
        return []
    return [
        {
            "class": c,
            "before": b,
            "after": a,
            "samples": p.taken.get(c, (0, 0))[0],
            "taken": p.taken.get(c, (0, 0))[1],
        }
        for c, b, a in p.forgetting
    ]


def _validated(args: argparse.Namespace, last: Progress | None) -> int:
    message = last.message if last and last.message else "dry run: nothing committed"
    emit(args, {"validated": True, "forgetting": _forgetting_rows(last)}, message)
    return 0


def dry_run(
    args: argparse.Namespace,
    stream: Iterator[Progress],
    show: Callable[[Progress], None] | None,
    close: Callable[[], None],
) -> int:
    """Print a validate_only job's last figures (held-out accuracy, old classes before / after)."""
    last = None
    try:
        for p in stream:
            last = p
            if show is not None:
                show(p)
    finally:
        close()
    return _validated(args, last)


def cmd_update_class(client: HagilClient, args: argparse.Namespace) -> int:
    samples = _samples(args)
    printer, close = progress_printer(args)
    show, _skipped = skip_reporter(args, printer)
    last: list[Progress] = []

    def seen(p: Progress) -> None:
        last[:] = [p]
        show(p)

    try:
        version = lc.update_class(
            client,
            args.name,
            samples,
            validate_only=args.validate_only,
            on_progress=seen,
            **teaching_options(args),
        )
    finally:
        close()
    if version is None:
        return _validated(args, last[0] if last else None)
    emit(args, version_dict(version), version_line(version))
    return 0


def _edited(args: argparse.Namespace, version: VersionInfo, what: str) -> int:
    emit(args, version_dict(version), f"model {version.model_id} version {version.version}: {what}")
    return 0


def cmd_remove_class(client: HagilClient, args: argparse.Namespace) -> int:
    v = lc.remove_class(client, args.name, model_id=args.model, note=args.note, timeout=args.timeout)
    return _edited(args, v, f"removed {args.name}")


def cmd_rename_class(client: HagilClient, args: argparse.Namespace) -> int:
    v = lc.rename_class(
        client, args.name, args.new_name, model_id=args.model, note=args.note, timeout=args.timeout
    )
    return _edited(args, v, f"renamed {args.name} to {args.new_name}")


def cmd_merge_classes(client: HagilClient, args: argparse.Namespace) -> int:
    if len(set(args.names)) < 2:
        raise UsageError("name two or more different classes to merge")
    into = args.into or "/".join(args.names)
    v = lc.merge_classes(client, args.names, into, model_id=args.model, note=args.note, timeout=args.timeout)
    return _edited(args, v, f"merged {', '.join(args.names)} into {into}")


def cmd_erase_subject(client: HagilClient, args: argparse.Namespace) -> int:
    out = lc.erase_subject(client, args.subject, model_id=args.model, timeout=args.timeout)
    data = asdict(out)
    data["version"] = out.version.version if out.version else None
    if out.version is None and not (out.rewritten_versions or out.deleted_versions):
        text = f"nothing of {args.subject!r} was left to erase in model {args.model!r}; nothing changed"
    else:
        current = f"new version {data['version']}" if out.version else "the current version held none"
        text = (
            f"removed {out.exemplars_removed} exemplar(s) and {out.holdout_removed} held-out sample(s); "
            f"{current}; rewrote {out.rewritten_versions or 'none'}, deleted {out.deleted_versions or 'none'}"
        )
    emit(args, data, text)
    return 0


def cmd_delete_model(client: HagilClient, args: argparse.Namespace) -> int:
    if not args.yes:
        if not sys.stdin.isatty():
            raise UsageError(
                f"deleting model {args.model_id!r} removes every version, file and job, with no undo; "
                "add --yes to confirm"
            )
        answer = input(f"delete model {args.model_id!r} with every version, file and job? type its id: ")
        if answer.strip() != args.model_id:
            raise UsageError(f"not confirmed (the answer was not {args.model_id!r}); nothing was deleted")
    out = lc.delete_model(client, args.model_id, timeout=args.timeout)
    emit(
        args,
        asdict(out),
        f"deleted model {out.model_id}: {out.deleted_versions} version(s), {out.deleted_files} stored "
        f"file(s), {out.deleted_jobs} job record(s)",
    )
    return 0


def skip_argument(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--skip-unreadable",
        action="store_true",
        help="skip images the server cannot decode (each is reported, with why) instead of failing",
    )


def teaching_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keywords add-class and update-class both pass from their flags (--holdout, --note,
    --timeout, --skip-unreadable and those of ``gate_arguments`` but --validate-only)."""
    return {
        "model_id": args.model,
        "subject": args.subject,
        "holdout_fraction": args.holdout,
        "max_forgetting_points": args.max_forgetting,
        "forgetting_rule": args.forgetting_rule,
        "note": args.note,
        "timeout": args.timeout or 0,
        "skip_unreadable": args.skip_unreadable,
    }


def gate_arguments(p: argparse.ArgumentParser) -> None:
    """--subject, --max-forgetting, --forgetting-rule, --validate-only (add-class and update-class)."""
    p.add_argument("--subject", default="", help="the person the samples show (for erasure)")
    p.add_argument(
        "--max-forgetting",
        type=non_negative_float,
        help="refuse the version if the old classes lose more held-out accuracy points than this",
    )
    p.add_argument(
        "--forgetting-rule",
        choices=("class", "mean"),
        default="",
        help="how --max-forgetting judges: 'class' (default: the mean, and no old class mostly "
        "taken by the new name) or 'mean' only; unset: the model's config",
    )
    p.add_argument("--validate-only", action="store_true", help="train and measure, commit nothing")


def register(command: Any) -> None:
    p = command("update-class", cmd_update_class, "teach an existing class more samples (e.g. a new person)")
    p.add_argument("name", help="the class to update")
    p.add_argument("--images", type=existing_folder, help="folder of images of the class")
    p.add_argument("--landmarks", type=existing_file, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--source", help="with --landmarks: the npz class to take (default: NAME)")
    p.add_argument("--limit", type=positive_int, help="at most this many images / rows")
    p.add_argument("--glob", help="only image files whose name matches this pattern")
    p.add_argument("--holdout", type=fraction, help="share of samples held out to measure accuracy")
    gate_arguments(p)
    skip_argument(p)
    p.add_argument("--note", default="")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p = command("remove-class", cmd_remove_class, "remove a class (a new version without it)")
    p.add_argument("name")
    p.add_argument("--note", default="")
    p = command("rename-class", cmd_rename_class, "rename a class")
    p.add_argument("name")
    p.add_argument("new_name")
    p.add_argument("--note", default="")
    p = command("merge-classes", cmd_merge_classes, "join classes into one (e.g. 2 and v into 2/v)")
    p.add_argument("names", nargs="+")
    p.add_argument("--into", help="name of the merged class (default: the names joined by '/')")
    p.add_argument("--note", default="")
    p = command("erase-subject", cmd_erase_subject, "erase a person's samples from the model's history")
    p.add_argument("subject")
    p = command("delete-model", cmd_delete_model, "delete a model: every version, file and job (no undo)")
    p.add_argument("model_id", metavar="MODEL", help="the model to delete (no default)")
    p.add_argument("--yes", action="store_true", help="confirm without asking")
