"""`hagil extract`: a `<class>/<image>` folder -> landmark `.npz` usable by `hagil experiment`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

from hagil_service.cli.argtypes import positive_int
from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import backend_params
from hagil_service.landmarks.extract import extract_images, save_dataset, scan_image_dir


def parse_backend_params(items: list[str]) -> dict[str, Any]:
    """``key=value`` pairs; values stay strings and the backend's typed Params converts them."""
    out: dict[str, Any] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise InvalidInputError(f"--param expects key=value, got {item!r}")
        out[key.strip().replace("-", "_")] = value.strip()
    return out


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "extract",
        help="detect hand landmarks in a <class>/<image> folder and write a dataset .npz",
        description=(
            "Runs a landmark backend over DIR/<class>/<image files> (MediaPipe Model Maker layout). "
            "A subjects.csv (file,subject) in DIR fills 'subjects'. The .npz has landmarks, labels, "
            "class_names, subjects, files, handedness, handedness_score, one row per image with a hand."
        ),
    )
    p.add_argument("--images", type=Path, required=True, metavar="DIR", help="folder of class folders")
    p.add_argument("--out", type=Path, required=True, metavar="OUT.npz", help="dataset file to write")
    p.add_argument("--backend", default="mediapipe", help="landmark backend plugin (default: mediapipe)")
    p.add_argument("--param", action="append", default=[], metavar="KEY=VALUE", help="backend parameter")
    p.add_argument(
        "--workers", type=positive_int, default=min(2, os.cpu_count() or 1), help="processes (default: 2)"
    )
    p.add_argument("--mirror-left", action="store_true", help="flip left hands into the right-hand frame")
    p.add_argument("--json", type=Path, default=None, metavar="SUMMARY.json", help="write the summary here")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    params = parse_backend_params(args.param)
    if args.mirror_left:
        params["mirror_left"] = True
    backend_params(args.backend, params)  # bad name or parameter: fail before any work starts
    images = scan_image_dir(args.images)
    bar = tqdm(total=len(images), unit="img", desc="extract", disable=args.no_progress, file=sys.stderr)
    with bar:
        result = extract_images(images, args.backend, params, workers=args.workers, progress=bar.update)
    save_dataset(args.out, result.arrays)
    summary = {"out": str(args.out), **result.summary}
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2))
    _print_summary(summary)
    return 0 if summary["hands_found"] > 0 else 1


def _print_summary(s: dict[str, Any]) -> None:
    median = s["median_ms_per_image"]
    print(
        f"{s['images_read']} images read ({s['images_unreadable']} unreadable), "
        f"{s['hands_found']} with a hand ({100 * s['detection_rate']:.1f}%), "
        f"{s['images_without_hand']} without; median {median:.1f} ms/image"
        if median is not None
        else f"{s['images_read']} images read, none decodable",
    )
    for f in s["no_hand_files"][:20]:
        print(f"  no hand: {f}")
    if len(s["no_hand_files"]) > 20:
        print(f"  ... and {len(s['no_hand_files']) - 20} more (see --json)")
    for u in s["unreadable"][:20]:
        print(f"  unreadable: {u['error']}")
    if s["classes_without_rows"]:
        print(f"  warning: no rows for classes {', '.join(s['classes_without_rows'])}")
    print(f"wrote {s['out']} ({s['hands_found']} rows, {s['wall_s']:.1f} s with {s['workers']} worker(s))")
