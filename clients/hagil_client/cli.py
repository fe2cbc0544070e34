"""`hagil client ...`: teach, query and manage a hagil server from the command line.

    hagil client [--target HOST:PORT] predict --image F [--image F2] | --landmarks F.npz
    hagil client add-class --name N --images DIR [--name N2 --images DIR2] | --images ROOT | --landmarks F.npz
    hagil client evaluate --images ROOT | --landmarks F.npz
    hagil client models | versions | classes | rollback --version V

Every command takes --model ID (default "default") and --json. With --json, accuracy figures are
percentages. ``ROOT`` folders hold one sub-folder of images per class (named after the class).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from hagil_client.auth import bearer, tls_credentials, token_from
from hagil_client.client import DEFAULT_MODEL, HagilClient, Samples
from hagil_client.errors import HagilRpcError
from hagil_client.types import Evaluation, Prediction, Progress, VersionInfo

IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp")


# ----- inputs ---------------------------------------------------------------------------------------
def image_files(folder: Path, limit: int | None = None, pattern: str | None = None) -> list[Path]:
    """Image files of ``folder`` in name order, only those matching ``pattern`` (a glob) when given."""
    if not folder.is_dir():
        raise SystemExit(f"not a folder: {folder}")
    files = sorted(
        p
        for p in folder.iterdir()
        if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES and (pattern is None or p.match(pattern))
    )
    return files[:limit] if limit else files


def has_class_folders(root: Path) -> bool:
    """Whether ``root`` is a ROOT of class folders (a sub-folder holds images) rather than one class."""
    return root.is_dir() and any(p.is_dir() and image_files(p) for p in root.iterdir())


def class_folders(
    root: Path, names: Sequence[str] | None = None, pattern: str | None = None
) -> dict[str, Path]:
    """Sub-folders of ``root`` that hold images, by class name (only ``names`` when given)."""
    if not root.is_dir():
        raise SystemExit(f"not a folder: {root}")
    found = {p.name: p for p in sorted(root.iterdir()) if p.is_dir() and image_files(p, pattern=pattern)}
    if names:
        missing = [n for n in names if n not in found]
        if missing:
            raise SystemExit(f"{root} has no image folder for: {', '.join(missing)}")
        return {n: found[n] for n in names}
    if not found:
        raise SystemExit(f"{root} has no sub-folders of images (one per class)")
    return found


def npz_classes(
    path: Path, names: Sequence[str] | None = None, limit: int | None = None
) -> dict[str, np.ndarray]:
    """{class: landmarks} from a dataset .npz (landmarks, labels, class_names) or a one-class .npz."""
    with np.load(path, allow_pickle=False) as z:
        if "landmarks" not in z.files:
            raise SystemExit(f"{path}: no 'landmarks' array")
        lm = z["landmarks"]
        if "labels" in z.files and "class_names" in z.files:
            labels, class_names = z["labels"], [str(c) for c in z["class_names"]]
            wanted = list(names) if names else [c for i, c in enumerate(class_names) if (labels == i).any()]
            missing = [n for n in wanted if n not in class_names]
            if missing:
                raise SystemExit(f"{path} has no class {', '.join(missing)}")
            out = {n: lm[labels == class_names.index(n)] for n in wanted}
        else:
            if not names or len(names) != 1:
                raise SystemExit(f"{path} has no labels: name its one class with --name")
            out = {names[0]: lm}
    return {n: a[:limit] if limit else a for n, a in out.items()}


def _pct(x: float | None) -> float | None:
    return None if x is None else round(100.0 * x, 2)


def version_dict(v: VersionInfo) -> dict[str, Any]:
    d = v.to_dict()
    acc = d.pop("accuracy")
    d["accuracy"] = {
        "overall": _pct(acc["overall"]),
        "new_classes": _pct(acc["new_classes"]),
        "old_classes": _pct(acc["old_classes"]),
        "per_class": {k: _pct(x) for k, x in acc["per_class"].items()},
        "samples": acc["samples"],
    }
    return d


def prediction_dict(p: Prediction, names: Sequence[str] | None = None) -> dict[str, Any]:
    hands = []
    for h in p.hands:
        hand = {
            "input_index": h.input_index,
            "label": h.label,
            "score": round(h.score, 6),
            "unknown": h.unknown,
            "knownness": round(h.knownness, 6),
            "model_version": p.model_version,
            "top_k": [{"label": lab, "score": round(s, 6)} for lab, s in h.top_k],
            "handedness": h.handedness,
        }
        if names is not None:
            hand["input"] = names[h.input_index]
        hands.append(hand)
    return {
        "model_id": p.model_id,
        "model_version": p.model_version,
        "hands": hands,
        "images_without_hand": p.images_without_hand,
    }


def evaluation_dict(e: Evaluation) -> dict[str, Any]:
    return {
        "model_id": e.model_id,
        "model_version": e.model_version,
        "accuracy": _pct(e.accuracy),
        "samples": e.samples,
        "correct": e.correct,
        "per_class": {
            c.label: {
                "accuracy": _pct(c.accuracy),
                "precision": _pct(c.precision),
                "recall": _pct(c.recall),
                "samples": c.samples,
                "correct": c.correct,
            }
            for c in e.per_class
        },
        "labels": e.labels,
        "confusion_matrix": e.confusion_matrix,
        "per_task": [
            {"task": t.task_index, "classes": t.classes, "samples": t.samples, "accuracy": _pct(t.accuracy)}
            for t in e.per_task
        ],
        "images_without_hand": e.images_without_hand,
    }


# ----- commands -------------------------------------------------------------------------------------
def _emit(args: argparse.Namespace, data: dict[str, Any], text: str) -> None:
    print(json.dumps(data, indent=2, ensure_ascii=False) if args.json else text)


def cmd_predict(client: HagilClient, args: argparse.Namespace) -> int:
    if bool(args.image) == bool(args.landmarks):
        raise SystemExit("predict: give --image F (repeatable) or --landmarks F.npz")
    if args.image:
        names = [str(p) for p in args.image]
        result = client.predict(
            images=args.image,
            model_id=args.model,
            top_k=args.top_k,
            version=args.version,
            unknown_threshold=args.unknown_threshold,
        )
    else:
        lm = np.concatenate(list(npz_classes(args.landmarks, args.name or None, args.limit).values()))
        names = [f"row {i}" for i in range(len(lm))]
        result = client.predict(
            landmarks=lm,
            model_id=args.model,
            top_k=args.top_k,
            version=args.version,
            unknown_threshold=args.unknown_threshold,
        )
    lines = [f"model {result.model_id} version {result.model_version}"]
    for h in result.hands:
        alts = ", ".join(f"{lab} {s:.2f}" for lab, s in h.top_k[1:])
        lines.append(f"  {names[h.input_index]}: {h.shown}{'  [' + alts + ']' if alts else ''}")
    lines.extend(f"  {names[i]}: no hand found" for i in result.images_without_hand)
    _emit(args, prediction_dict(result, names), "\n".join(lines))
    return 0


def _progress_printer(args: argparse.Namespace) -> Any:
    if args.json or args.quiet:
        return None, lambda: None
    from tqdm import tqdm

    bar: dict[str, Any] = {}

    def show(p: Progress) -> None:
        if p.stage == "queued":
            tqdm.write(f"queued (job {p.job_id}, {p.queue_position} ahead)")
        elif p.stage == "extracting":
            b = bar.get("extract") or bar.setdefault(
                "extract", tqdm(total=p.images_total, desc="landmarks", unit="img")
            )
            b.update(p.images_done - b.n)
        elif p.stage == "training" and p.epochs:
            if "extract" in bar:
                bar.pop("extract").close()
            b = bar.get("train") or bar.setdefault(
                "train", tqdm(total=p.epochs, desc="training", unit="epoch")
            )
            b.update(p.epoch - b.n)
            b.set_postfix(loss=f"{p.loss:.3f}")
        elif p.stage == "evaluating":
            for b in bar.values():
                b.close()
        if p.message:
            tqdm.write(p.message)

    return show, lambda: [b.close() for b in bar.values()]


def cmd_add_class(client: HagilClient, args: argparse.Namespace) -> int:
    classes: dict[str, Samples] = {}
    names = args.name or []
    if args.landmarks:
        if args.images:
            raise SystemExit("add-class: give --images or --landmarks, not both")
        classes = {n: Samples(landmarks=a) for n, a in npz_classes(args.landmarks, names, args.limit).items()}
    elif args.images:
        if len(args.images) == 1 and has_class_folders(args.images[0]):  # ROOT/<class>/<images>
            folders = class_folders(args.images[0], names, args.glob)
            classes = {n: Samples(images=image_files(d, args.limit, args.glob)) for n, d in folders.items()}
        elif len(args.images) == len(names):  # --name N --images DIR pairs
            classes = {
                n: Samples(images=image_files(d, args.limit, args.glob))
                for n, d in zip(names, args.images, strict=True)
            }
        else:
            raise SystemExit("add-class: pair each --name with one --images DIR, or give one --images ROOT")
        empty = [n for n, s in classes.items() if not s.images]
        if empty:
            raise SystemExit(f"add-class: no images for {', '.join(empty)}")
    else:
        raise SystemExit("add-class: give --name N --images DIR, --images ROOT, or --landmarks F.npz")
    show, close = _progress_printer(args)
    try:
        version = client.add_class(
            classes,
            model_id=args.model,
            base_model_id=args.base_model or "",
            base_version=args.base_version,
            holdout_fraction=args.holdout,
            note=args.note,
            on_progress=show,
            timeout=args.timeout or 0,
        )
    finally:
        close()
    acc = version.accuracy
    text = (
        f"model {version.model_id} version {version.version}: {', '.join(version.class_names)} "
        f"(+{', '.join(version.new_classes)}; trained {version.train_seconds:.1f} s"
        + (
            f", held-out accuracy {100 * acc.overall:.1f}% on {acc.samples}"
            if acc.overall is not None
            else ""
        )
        + ")"
    )
    _emit(args, version_dict(version), text)
    return 0


def cmd_evaluate(client: HagilClient, args: argparse.Namespace) -> int:
    if bool(args.images) == bool(args.landmarks):
        raise SystemExit("evaluate: give --images ROOT or --landmarks F.npz")
    if args.images:
        folders = class_folders(args.images, args.name or None, args.glob)
        samples: dict[str, Any] = {n: image_files(d, args.limit, args.glob) for n, d in folders.items()}
    else:
        samples = dict(npz_classes(args.landmarks, args.name or None, args.limit))
    result = client.evaluate(samples, model_id=args.model, version=args.version)
    lines = [
        f"model {result.model_id} version {result.model_version}: accuracy {100 * result.accuracy:.1f}% "
        f"({result.correct}/{result.samples})"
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
    if args.plot:
        from hagil_service.plots import confusion_matrix_plot  # matplotlib only when asked for

        title = f"{result.model_id} v{result.model_version}: {100 * result.accuracy:.1f}% on {result.samples}"
        confusion_matrix_plot(result.confusion_matrix, result.labels, args.plot, title=title)
        lines.append(f"  confusion matrix drawn to {args.plot}")
    _emit(args, evaluation_dict(result), "\n".join(lines))
    return 0


def cmd_models(client: HagilClient, args: argparse.Namespace) -> int:
    models = client.list_models()
    lines = [
        f"{m.model_id}: version {m.current_version or '-'} of {m.num_versions}, "
        f"{len(m.class_names)} classes, "
        f"{m.strategy}, {m.backend}" + (f", {m.pending_jobs} job(s) pending" if m.pending_jobs else "")
        for m in models
    ]
    _emit(args, {"models": [m.to_dict() for m in models]}, "\n".join(lines) or "no models")
    return 0


def cmd_versions(client: HagilClient, args: argparse.Namespace) -> int:
    versions = client.list_versions(args.model)
    lines = []
    for v in versions:
        acc = "" if v.accuracy.overall is None else f", held-out {100 * v.accuracy.overall:.1f}%"
        os_ = v.open_set
        if os_:
            acc += (
                f", unknown below {os_.get('threshold', 0.0):.3g} ({os_.get('score', '')}; accepts "
                f"{100 * os_.get('accepted', 0.0):.0f}% of {os_.get('samples', 0)} "
                f"{os_.get('source', '')} hands" + ("" if os_.get("enabled", False) else ", off") + ")"
            )
        looks = [c for c in v.confusable if c.get("when") == "before"]
        if looks:
            acc += "; " + ", ".join(
                f"{c['new_class']} looks like {c['existing']} ({100 * c['share']:.0f}% of its samples)"
                for c in looks
            )
        what = f"+{','.join(v.new_classes)}" if v.kind == "train" else f"{v.kind} of {v.parent_version}"
        lines.append(
            f"{'*' if v.current else ' '} {v.version}: {what}, {len(v.class_names)} classes{acc} "
            f"({v.created_at:%Y-%m-%d %H:%M:%S}, {v.content_hash[:19]})"
        )
    _emit(
        args,
        {"model_id": args.model, "versions": [version_dict(v) for v in versions]},
        "\n".join(lines) or "no versions",
    )
    return 0


def cmd_show(client: HagilClient, args: argparse.Namespace) -> int:
    v = client.get_version(args.model, args.version)
    _emit(args, version_dict(v), json.dumps(version_dict(v), indent=2))
    return 0


def cmd_rollback(client: HagilClient, args: argparse.Namespace) -> int:
    v = client.rollback(args.version, model_id=args.model, note=args.note)
    _emit(
        args,
        version_dict(v),
        f"model {v.model_id}: version {v.parent_version} is current again as version {v.version}",
    )
    return 0


def cmd_classes(client: HagilClient, args: argparse.Namespace) -> int:
    version, classes = client.list_classes(args.model, args.version)
    data = {"model_id": args.model, "model_version": version, "classes": [c.__dict__ for c in classes]}
    text = "\n".join(f"{c.name} (task {c.task_index}, {c.exemplars} exemplars)" for c in classes)
    _emit(args, data, text)
    return 0


# ----- parser ---------------------------------------------------------------------------------------
def _common(p: argparse.ArgumentParser, suppress: bool) -> None:
    d = argparse.SUPPRESS
    p.add_argument(
        "--target",
        default=d if suppress else None,
        help="HOST:PORT (default $HAGIL_TARGET or 127.0.0.1:50051)",
    )
    p.add_argument("--model", default=d if suppress else DEFAULT_MODEL, help="model id (default 'default')")
    p.add_argument(
        "--json", action="store_true", default=d if suppress else False, help="machine-readable output"
    )
    p.add_argument("--timeout", type=float, default=d if suppress else None, help="seconds per call")
    p.add_argument(
        "--token-file",
        type=Path,
        default=d if suppress else None,
        help="file holding the bearer token (default: $HAGIL_TOKEN; never pass a token as an argument)",
    )
    p.add_argument(
        "--tls-ca", type=Path, default=d if suppress else None, help="use TLS, trusting this CA (PEM)"
    )
    p.add_argument("--tls-cert", type=Path, default=d if suppress else None, help="client cert (mTLS)")
    p.add_argument("--tls-key", type=Path, default=d if suppress else None, help="client key (mTLS)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    _common(parser, suppress=False)
    sub = parser.add_subparsers(dest="client_command", required=True, metavar="COMMAND")

    def command(name: str, fn: Any, help: str) -> argparse.ArgumentParser:
        p = sub.add_parser(name, help=help, description=help)
        _common(p, suppress=True)
        p.set_defaults(client_func=fn)
        return p

    p = command("predict", cmd_predict, "classify the hands in images or landmark rows")
    p.add_argument("--image", type=Path, action="append", help="image file (repeatable)")
    p.add_argument("--landmarks", type=Path, help=".npz with a 'landmarks' array")
    p.add_argument("--name", action="append", help="with --landmarks: only rows of this class")
    p.add_argument("--limit", type=int, help="at most this many rows per class")
    p.add_argument("--top-k", type=int, default=0)
    p.add_argument("--version", type=int, default=0, help="version to ask (default: current)")
    p.add_argument(
        "--unknown-threshold",
        type=float,
        default=None,
        help="known-ness below this is unknown (default: the version's)",
    )

    p = command("add-class", cmd_add_class, "teach new classes from images or landmarks (one task)")
    p.add_argument("--name", action="append", help="class name (repeatable; pairs with --images DIR)")
    p.add_argument(
        "--images",
        type=Path,
        action="append",
        help="folder of images of the class, or a ROOT of class folders",
    )
    p.add_argument("--landmarks", type=Path, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--limit", type=int, help="at most this many images / rows per class")
    p.add_argument("--glob", help="only image files whose name matches this pattern, e.g. 'hand[12]_*'")
    p.add_argument("--holdout", type=float, help="share of samples held out to measure accuracy")
    p.add_argument("--base-model", help="create the model from this existing model")
    p.add_argument("--base-version", type=int, default=0)
    p.add_argument("--note", default="")
    p.add_argument("--quiet", action="store_true", help="no progress bars")

    p = command("evaluate", cmd_evaluate, "accuracy on labelled images or landmarks")
    p.add_argument("--images", type=Path, help="ROOT with one folder of images per class")
    p.add_argument("--landmarks", type=Path, help=".npz dataset (landmarks, labels, class_names)")
    p.add_argument("--name", action="append", help="only these classes")
    p.add_argument("--limit", type=int, help="at most this many images / rows per class")
    p.add_argument("--glob", help="only image files whose name matches this pattern, e.g. 'hand5_*'")
    p.add_argument("--version", type=int, default=0)
    p.add_argument("--plot", type=Path, help="draw the confusion matrix to this PNG")

    command("models", cmd_models, "list the models")
    command("versions", cmd_versions, "list a model's versions, newest last")
    p = command("show", cmd_show, "one version in full")
    p.add_argument("--version", type=int, default=0)
    p = command("classes", cmd_classes, "a version's classes")
    p.add_argument("--version", type=int, default=0)
    p = command("rollback", cmd_rollback, "make an older version current again")
    p.add_argument("--version", type=int, required=True)
    p.add_argument("--note", default="")
    parser.set_defaults(func=run)


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "client", help="call a running hagil server", description=__doc__.split("\n\n")[0]
    )
    add_arguments(p)


def run(args: argparse.Namespace) -> int:
    token = token_from(args.token_file)
    tls = args.tls_ca or args.tls_cert
    try:
        credentials = tls_credentials(args.tls_ca, args.tls_cert, args.tls_key) if tls else None
    except (OSError, ValueError) as exc:
        raise SystemExit(f"hagil client: TLS: {exc}") from None
    try:
        with HagilClient(
            args.target,
            timeout=args.timeout or 30.0,
            credentials=credentials,
            metadata=bearer(token) if token else (),
        ) as client:
            return int(args.client_func(client, args))
    except HagilRpcError as exc:
        print(f"hagil client {args.client_command}: {exc}", file=sys.stderr)
        return 1


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="hagil-client", description=__doc__.split("\n\n")[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    return run(args)


if __name__ == "__main__":
    sys.exit(main())
