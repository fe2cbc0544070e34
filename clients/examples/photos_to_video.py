"""Make a short video of a gesture from photos, to try `hagil client teach --video` without a camera.

    .venv/bin/python clients/examples/photos_to_video.py --out a.mp4 \
        ../shared/datasets/massey_asl_photos/a/hand1_*.jpeg

Each photo is padded to a square, scaled to --size and held for --hold frames, as a person holding
a pose in front of a camera would be: the teaching flow keeps one frame of each pose.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from pathlib import Path

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
import cv2  # noqa: E402
import numpy as np  # noqa: E402


def square(image: np.ndarray, size: int) -> np.ndarray:
    """Pad with black to a square, then scale to size x size (the hand keeps its proportions)."""
    h, w = image.shape[:2]
    side = max(h, w)
    top, left = (side - h) // 2, (side - w) // 2
    padded = cv2.copyMakeBorder(image, top, side - h - top, left, side - w - left, cv2.BORDER_CONSTANT)
    return cv2.resize(padded, (size, size), interpolation=cv2.INTER_AREA)


def write_video(photos: Sequence[Path], out: Path, size: int = 256, hold: int = 3, fps: float = 15.0) -> int:
    """Frames written; photos OpenCV cannot read are skipped."""
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter.fourcc(*"mp4v"), fps, (size, size))
    if not writer.isOpened():
        raise OSError(f"cannot write a video to {out}")
    frames = 0
    try:
        for path in photos:
            image = cv2.imread(str(path))
            if image is None:
                continue
            frame = square(image, size)
            for _ in range(hold):
                writer.write(frame)
                frames += 1
    finally:
        writer.release()
    return frames


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(allow_abbrev=False, description=(__doc__ or "").splitlines()[0])
    p.add_argument("photos", nargs="+", type=Path, help="image files, in order")
    p.add_argument("--out", type=Path, required=True, help="video file to write (.mp4)")
    p.add_argument("--size", type=int, default=256, help="frame width and height (default 256)")
    p.add_argument("--hold", type=int, default=3, help="frames per photo (default 3)")
    p.add_argument("--fps", type=float, default=15.0)
    args = p.parse_args(argv)
    n = write_video(args.photos, args.out, args.size, args.hold, args.fps)
    print(f"wrote {args.out}: {n} frames, {n / args.fps:.1f} s", file=sys.stderr)
    return 0 if n else 1


if __name__ == "__main__":
    sys.exit(main())
