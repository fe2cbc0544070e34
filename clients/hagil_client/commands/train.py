"""`hagil client add-class` and `evaluate`: teach classes from images or landmarks, and score them."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from hagil_client.client import HagilClient, Samples
from hagil_client.commands.inputs import (
    UsageError,
    class_folders,
    existing_file,
    existing_folder,
    fraction,
    has_class_folders,
    image_files,
    non_negative_int,
    npz_classes,
    positive_int,
)
from hagil_client.commands.lifecycle import dry_run, gate_arguments, skip_argument, teaching_options
from hagil_client.commands.output import (
    emit,
    evaluation_dict,
    progress_printer,
    skip_reporter,
    version_dict,
    version_line,
)
from hagil_client.types import VersionInfo


def require_model(client: HagilClient, args: argparse.Namespace) -> bool:
    """True when AddClass will create the model: allowed only with --create (or --base-model)."""
    known = [m.model_id for m in client.list_models()]
    if args.model in known:
        return False
    if not (args.create or getattr(args, "base_model", None)):
        have = f" (it has {', '.join(known)})" if known else " (it has none yet)"
        raise UsageError(f"no model {args.model!r} on {client.target}{have}; add --create to create it")
    return True


def created_line(client: HagilClient, version: VersionInfo) -> str:
    """The model's strategy and landmark backend (a version trained from landmarks names no backend)."""
    model = next((m for m in client.list_models() if m.model_id == version.model_id), None)
    strategy, backend = (model.strategy, model.backend) if model else (version.strategy, version.backend)
    return f"created model {version.model_id!r} ({strategy}, {backend or 'no backend'})"


def _classes(args: argparse.Namespace) -> dict[str, Samples]:
    names = args.name or []
    if args.landmarks:
        if args.images:
            raise UsageError("give --images or --landmarks, not both")
        return {n: Samples(landmarks=a) for n, a in npz_classes(args.landmarks, names, args.limit).items()}
    if not args.images:
        raise UsageError("give --name N --images DIR, --images ROOT, or --landmarks F.npz")
    if len(args.images) == 1 and has_class_folders(args.images[0]):  # ROOT/<class>/<images>
        folders = class_folders(args.images[0], names, args.glob)
        return {n: Samples(images=image_files(d, args.limit, args.glob)) for n, d in folders.items()}
    if len(args.images) != len(names):
        raise UsageError("pair each --name with one --images DIR, or give one --images ROOT")
    classes = {
        n: Samples(images=image_files(d, args.limit, args.glob))
        for n, d in zip(names, args.images, strict=True)
    }
    empty = [str(d) for n, d in zip(names, args.images, strict=True) if not classes[n].images]
    if empty:
        what = f"matching --glob {args.glob!r} " if args.glob else ""
        raise UsageError(f"no image files {what}in {', '.join(empty)}")
    return classes


def cmd_add_class(client: HagilClient, args: argparse.Namespace) -> int:
    classes = _classes(args)
    creating = require_model(client, args)
    printer, close = progress_printer(args)
    show, skipped = skip_reporter(args, printer)
    options = {
        "base_model_id": args.base_model or "",
        "base_version": args.base_version,
        **teaching_options(args),
    }
    if args.validate_only:  # a dry run: figures, no version
        return dry_run(args, client.add_class_stream(classes, validate_only=True, **options), show, close)
    try:
        version = client.add_class(classes, on_progress=show, **options)
    finally:
        close()
    text = version_line(version)
    if creating:
        text = f"{created_line(client, version)}\n{text}"
    emit(args, {**version_dict(version), "created_model": creating, "skipped_images": skipped}, text)
    return 0


def cmd_evaluate(client: HagilClient, args: argparse.Namespace) -> int:
    if bool(args.images) == bool(args.landmarks):
        raise UsageError("give --images ROOT or --landmarks F.npz")
    if args.plot or args.histogram:  # before the call: no figure after a long Evaluate for nothing
        from hagil_client.plots import PlotUnavailableError, require_matplotlib

        try:
            require_matplotlib()
        except PlotUnavailableError as exc:
            raise UsageError(str(exc)) from None
    if args.images:
        folders = class_folders(args.images, args.name or None, args.glob)
        samples: dict[str, Any] = {n: image_files(d, args.limit, args.glob) for n, d in folders.items()}
    else:
        samples = dict(npz_classes(args.landmarks, args.name or None, args.limit))
    result = client.evaluate(samples, model_id=args.model, version=args.version)
    lines = [
        f"model {result.model_id} version {result.model_version}: accuracy {100 * result.accuracy:.1f}% "
        f"({result.correct}/{result.samples}); {result.unknown} answered unknown; closest class right for "
        f"{result.closed_set_correct}/{result.samples} ({100 * result.closed_set_accuracy:.1f}%)"
    ]
    lines += [
        f"  {c.label}: {100 * c.accuracy:.1f}% of {c.samples} (precision {100 * c.precision:.1f}%)"
        + (f", {c.unknown} answered unknown" if c.unknown else "")
        for c in result.per_class
    ]
    lines += [
        f"  task {t.task_index} ({', '.join(t.classes)}): {100 * t.accuracy:.1f}%" for t in result.per_task
    ]
    if result.images_without_hand:
        lines.append(f"  {result.images_without_hand} image(s) without a hand were not scored")
    if args.plot or args.histogram:
        from hagil_client.plots import confusion_matrix_plot, knownness_histogram_plot

        title = f"{result.model_id} v{result.model_version}: {100 * result.accuracy:.1f}% on {result.samples}"
        if args.plot:
            unknown = result.confusion_unknown or None
            confusion_matrix_plot(
                result.confusion_matrix, result.labels, args.plot, title=title, unknown=unknown
            )
            lines.append(f"  confusion matrix drawn to {args.plot}")
        if args.histogram:
            knownness_histogram_plot(
                result.sample_knownness, result.sample_labels, result.labels, args.histogram,
                result.unknown_threshold,
            )  # fmt: skip
            lines.append(f"  known-ness per class drawn to {args.histogram}")
    emit(args, evaluation_dict(result), "\n".join(lines) if not args.quiet else lines[0])
    return 0


def register(command: Any) -> None:
    p = command("add-class", cmd_add_class, "teach new classes from images or landmarks (one task)")
    p.add_argument("--name", action="append", help="class name (repeatable; pairs with --images DIR)")
    p.add_argument(
        "--images",
        type=existing_folder,
        action="append",
        help="folder of images of the class, or a ROOT of class folders",
    )
    p.add_argument("--landmarks", type=existing_file, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--limit", type=positive_int, help="at most this many images / rows per class")
    p.add_argument("--glob", help="only image files whose name matches this pattern, e.g. 'hand[12]_*'")
    p.add_argument("--holdout", type=fraction, help="share of samples held out to measure accuracy")
    p.add_argument(
        "--create", action="store_true", help="create --model if the server has no model of that name"
    )
    p.add_argument("--base-model", help="create the model from this existing model")
    p.add_argument("--base-version", type=non_negative_int, default=0)
    p.add_argument("--note", default="")
    gate_arguments(p)
    skip_argument(p)
    p.add_argument("--quiet", action="store_true", help="no progress bars")

    p = command("evaluate", cmd_evaluate, "accuracy on labelled images or landmarks")
    p.add_argument("--images", type=existing_folder, help="ROOT with one folder of images per class")
    p.add_argument("--landmarks", type=existing_file, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--name", action="append", help="only these classes")
    p.add_argument("--limit", type=positive_int, help="at most this many images / rows per class")
    p.add_argument("--glob", help="only image files whose name matches this pattern, e.g. 'hand5_*'")
    p.add_argument("--version", type=non_negative_int, default=0)
    p.add_argument("--plot", type=Path, help="draw the confusion matrix (with an unknown column) to this PNG")
    p.add_argument(
        "--histogram",
        type=Path,
        help="draw each class's known-ness against the unknown threshold to this PNG",
    )
    p.add_argument("--quiet", action="store_true", help="only the overall accuracy line")
