"""`hagil client predict`: classify the hands in images or landmark rows."""

from __future__ import annotations

import argparse
from typing import Any

import numpy as np

from hagil_client.client import HagilClient
from hagil_client.commands.inputs import (
    UsageError,
    existing_file,
    non_negative_int,
    npz_classes,
    positive_int,
)
from hagil_client.commands.output import emit, prediction_dict


def cmd_predict(client: HagilClient, args: argparse.Namespace) -> int:
    if bool(args.image) == bool(args.landmarks):
        raise UsageError("give --image F (repeatable) or --landmarks F.npz")
    options: dict[str, Any] = {
        "model_id": args.model,
        "top_k": args.top_k,
        "version": args.version,
        "unknown_threshold": args.unknown_threshold,
    }
    if args.image:
        names = [str(p) for p in args.image]
        result = client.predict(images=args.image, strict=args.strict, **options)
    else:
        lm = np.concatenate(list(npz_classes(args.landmarks, args.name or None, args.limit).values()))
        names = [f"row {i}" for i in range(len(lm))]
        result = client.predict(landmarks=lm, **options)
    lines = [f"model {result.model_id} version {result.model_version}"]
    for h in result.hands:
        alts = ", ".join(f"{lab} {s:.2f}" for lab, s in h.top_k[1:])
        lines.append(f"  {names[h.input_index]}: {h.shown}{'  [' + alts + ']' if alts else ''}")
    lines.extend(f"  {names[i]}: no hand found" for i in result.images_without_hand)
    lines.extend(f"  {names[i]}: unreadable: {reason}" for i, reason in result.images_unreadable)
    emit(args, prediction_dict(result, names), "\n".join(lines))
    return 0


def register(command: Any) -> None:
    p = command("predict", cmd_predict, "classify the hands in images or landmark rows")
    p.add_argument("--image", type=existing_file, action="append", help="image file (repeatable)")
    p.add_argument("--landmarks", type=existing_file, help=".npz with a 'landmarks' array")
    p.add_argument("--name", action="append", help="with --landmarks: only rows of this class")
    p.add_argument("--limit", type=positive_int, help="at most this many rows per class")
    p.add_argument("--top-k", type=non_negative_int, default=0, help="also show the next K labels")
    p.add_argument("--version", type=non_negative_int, default=0, help="version to ask (default: current)")
    p.add_argument(
        "--unknown-threshold",
        type=float,
        default=None,
        help="known-ness below this is unknown (default: the version's)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="fail the whole call on one unreadable image (default: report it)",
    )
