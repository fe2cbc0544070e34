"""`hagil client teach`: teach a gesture by showing it to a camera, or from a video file."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from hagil_client.client import HagilClient
from hagil_client.commands.inputs import UsageError, existing_file, positive_float, positive_int
from hagil_client.commands.output import emit, progress_printer, version_dict, version_line
from hagil_client.commands.train import created_line, require_model
from hagil_client.teaching import (
    DEFAULT_MIN_CHANGE,
    SERVER,
    FrameSourceError,
    FrameStats,
    NoLocalBackendError,
    ServerDetector,
    VideoFrames,
    frame_detector,
)

CAMERA_SECONDS = 5.0
HELP = (
    "teach class NAME from a camera or a video file: keeps the frames with exactly one hand whose pose "
    "differs from the frames kept so far, then AddClass with their landmarks. Landmarks are found here "
    "when the backend plugin the server uses (MediaPipe) is installed here too, and only they are sent: "
    "the frames never leave this machine, and 21 x 3 numbers travel per frame instead of an image. "
    f"Without it (the stand-alone client without its local extra), or with --backend {SERVER}, each frame "
    "goes to the server as a JPEG (DetectHands, with the model's backend) and the landmarks come back. "
    "Both work for a model that does not exist yet."
)


def cmd_teach(client: HagilClient, args: argparse.Namespace) -> int:
    if (args.camera is None) == (args.video is None):
        raise UsageError("give --camera N or --video FILE")
    seconds = (
        args.seconds if args.seconds is not None else (CAMERA_SECONDS if args.camera is not None else None)
    )
    try:
        frames = VideoFrames(
            args.video if args.video is not None else args.camera, seconds=seconds, every=args.every
        )
    except FrameSourceError as exc:
        raise UsageError(str(exc)) from None
    creating = require_model(client, args)
    try:
        detector = frame_detector(client, args.backend, args.model)
    except NoLocalBackendError as exc:
        raise UsageError(str(exc)) from None
    if args.backend is None and isinstance(detector, ServerDetector) and not args.quiet:
        print(
            f"no landmark backend is installed here: the frames go to {client.target} as JPEG "
            f"(DetectHands), which finds the hands (--backend {SERVER} says so and hides this line)",
            file=sys.stderr,
        )
    from tqdm import tqdm

    quiet = args.json or args.quiet
    source = f"camera {args.camera}" if args.camera is not None else args.video.name
    bar = tqdm(
        total=frames.expected(),
        desc=f"{args.name} from {source}",
        unit="frame",
        disable=quiet,
        file=sys.stderr,
    )

    def on_frame(stats: FrameStats) -> None:
        bar.update(1)
        bar.set_postfix(usable=stats.kept, refresh=False)

    show_training, close = progress_printer(args)

    def show(progress: Any) -> None:  # the frames are done once AddClass reports
        bar.close()
        if show_training is not None:
            show_training(progress)

    try:
        version, stats = client.teach_from_frames(
            args.name,
            frames,
            detector=detector,
            min_change=args.min_change,
            max_frames=args.max_frames,
            min_frames=min(args.min_frames, args.max_frames),
            on_frame=on_frame,
            on_progress=show,
            model_id=args.model,
            note=args.note,
            timeout=args.timeout or 0,
        )
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    finally:
        bar.close()
        close()
        detector.close()
    lines = [stats.summary(), version_line(version)]
    if creating:
        lines.insert(1, created_line(client, version))
    data = {
        **version_dict(version),
        "created_model": creating,
        "frames": stats.__dict__,
        "detector": getattr(detector, "name", args.backend),  # "mediapipe" (here) or "server"
    }
    emit(args, data, "\n".join(lines))
    return 0


def register(command: Any) -> None:
    p = command("teach", cmd_teach, HELP)
    p.add_argument("--name", required=True, help="the class to teach")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--camera", type=int, metavar="N", help="camera index (0: the first one)")
    src.add_argument("--video", type=existing_file, metavar="FILE", help="video file (mp4, avi, ...)")
    p.add_argument(
        "--seconds",
        type=positive_float,
        help=f"read this long (camera default {CAMERA_SECONDS:g} s; video: all)",
    )
    p.add_argument("--max-frames", type=positive_int, default=40, help="stop after this many usable frames")
    p.add_argument("--every", type=positive_int, default=1, help="look at every M-th frame only")
    p.add_argument(
        "--min-change",
        type=positive_float,
        default=DEFAULT_MIN_CHANGE,
        help="how different a kept frame's hand pose must be: mean landmark distance, in wrist-to-middle-"
        f"knuckle lengths (default {DEFAULT_MIN_CHANGE})",
    )
    p.add_argument("--min-frames", type=positive_int, default=5, help="fail with fewer usable frames")
    p.add_argument(
        "--backend",
        help="landmark backend plugin to find the hands here, or 'server' to send the frames to the server "
        "(default: mediapipe when it is installed here, else the server)",
    )
    p.add_argument("--create", action="store_true", help="create --model if the server has none of that name")
    p.add_argument("--note", default="")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
