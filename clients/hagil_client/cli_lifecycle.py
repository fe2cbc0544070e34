"""`hagil client update-class | remove-class | rename-class | merge-classes | erase-subject`.

Registered from cli.py's ``add_arguments`` (``add_commands(command)``); the shared helpers (sample
loading, progress bars, output) are cli.py's, imported when a command runs.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Iterator
from dataclasses import asdict
from pathlib import Path
from typing import Any

from hagil_client import lifecycle as lc
from hagil_client.client import HagilClient, Samples
from hagil_client.types import Progress


def _samples(args: argparse.Namespace) -> Samples:
    from hagil_client.cli import image_files, npz_classes

    if bool(args.images) == bool(args.landmarks):
        raise SystemExit("update-class: give --images DIR or --landmarks F.npz")
    if args.images:
        files = image_files(args.images, args.limit, args.glob)
        if not files:
            raise SystemExit(f"update-class: no images in {args.images}")
        return Samples(images=files)
    source = args.source or args.name
    rows = npz_classes(args.landmarks, [source], args.limit).get(source)
    if rows is None or not len(rows):
        raise SystemExit(f"update-class: {args.landmarks} has no rows of class {source!r}")
    return Samples(landmarks=rows)


def cmd_update_class(client: HagilClient, args: argparse.Namespace) -> int:
    from hagil_client.cli import _emit, _progress_printer, version_dict

    show, close = _progress_printer(args)
    last: list[Any] = []

    def seen(p: Any) -> None:
        last[:] = [p]
        if show is not None:
            show(p)

    try:
        version = lc.update_class(
            client,
            args.name,
            _samples(args),
            model_id=args.model,
            subject=args.subject,
            holdout_fraction=args.holdout,
            max_forgetting_points=args.max_forgetting,
            validate_only=args.validate_only,
            note=args.note,
            on_progress=seen,
            timeout=args.timeout or 0,
        )
    finally:
        close()
    if version is None:
        p = last[0] if last else None
        rows = [{"class": c, "before": b, "after": a} for c, b, a in (p.forgetting if p else [])]
        _emit(args, {"validated": True, "forgetting": rows}, p.message if p else "dry run: nothing committed")
        return 0
    acc = version.accuracy.overall
    held = "" if acc is None else f", held-out accuracy {100 * acc:.1f}%"
    _emit(
        args,
        version_dict(version),
        f"model {version.model_id} version {version.version}: updated {args.name}{held}",
    )
    return 0


def dry_run(args: argparse.Namespace, stream: Iterator[Progress], show: Any, close: Any) -> int:
    """Print a validate_only job's last figures (old classes before / after)."""
    from hagil_client.cli import _emit

    last = None
    try:
        for p in stream:
            last = p
            if show is not None:
                show(p)
    finally:
        close()
    rows = [{"class": c, "before": b, "after": a} for c, b, a in (last.forgetting if last else [])]
    _emit(
        args, {"validated": True, "forgetting": rows}, last.message if last else "dry run: nothing committed"
    )
    return 0


def _edited(args: argparse.Namespace, version: Any, what: str) -> int:
    from hagil_client.cli import _emit, version_dict

    _emit(args, version_dict(version), f"model {version.model_id} version {version.version}: {what}")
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
    into = args.into or "/".join(args.names)
    v = lc.merge_classes(client, args.names, into, model_id=args.model, note=args.note, timeout=args.timeout)
    return _edited(args, v, f"merged {', '.join(args.names)} into {into}")


def cmd_erase_subject(client: HagilClient, args: argparse.Namespace) -> int:
    from hagil_client.cli import _emit

    out = lc.erase_subject(client, args.subject, model_id=args.model, timeout=args.timeout)
    data = asdict(out)
    data["version"] = out.version.version if out.version else None
    _emit(
        args,
        data,
        f"removed {out.exemplars_removed} exemplar(s) and {out.holdout_removed} held-out sample(s); "
        f"new version {data['version']}; rewrote {out.rewritten_versions or 'none'}, "
        f"deleted {out.deleted_versions or 'none'}",
    )
    return 0


def add_commands(command: Callable[[str, Any, str], argparse.ArgumentParser]) -> None:
    p = command("update-class", cmd_update_class, "teach an existing class more samples (e.g. a new person)")
    p.add_argument("name", help="the class to update")
    p.add_argument("--images", type=Path, help="folder of images of the class")
    p.add_argument("--landmarks", type=Path, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--source", help="with --landmarks: the npz class to take (default: NAME)")
    p.add_argument("--limit", type=int, help="at most this many images / rows")
    p.add_argument("--glob", help="only image files whose name matches this pattern")
    p.add_argument("--subject", default="", help="the person the samples show (for erasure)")
    p.add_argument("--holdout", type=float, help="share of samples held out to measure accuracy")
    p.add_argument("--max-forgetting", type=float, help="refuse if old classes lose more points than this")
    p.add_argument("--validate-only", action="store_true", help="train and measure, commit nothing")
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
