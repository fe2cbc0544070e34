"""Stream a webcam or a video file to StreamPredict and draw the landmarks and labels.

    .venv/bin/python clients/examples/stream_video.py --video in.mp4 --output out.mp4
    .venv/bin/python clients/examples/stream_video.py --camera 0 --output cam.mp4 --max-frames 300
    .venv/bin/python clients/examples/stream_video.py --camera 1 --model robot-arm --smoothing 5

The install sets up headless OpenCV (no windows): write the annotated video with --output. --show
opens a window only where a GUI build of OpenCV is installed instead.

Frames are JPEG-encoded and sent on one bidirectional stream; the server runs its landmark backend
in tracking (video) mode and answers one message per frame, in order. At most ``--in-flight``
frames are outstanding: when the server falls behind a live camera, new frames are dropped here
rather than queued, so what you see stays current.
"""

from __future__ import annotations

import argparse
import os
import queue
import sys
import threading
import time
from collections.abc import Iterator

os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")  # a file that is no video: our one line, not ffmpeg's
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
import cv2  # noqa: E402
import numpy as np  # noqa: E402

from hagil_client import FramePrediction, HagilClient, HagilRpcError  # noqa: E402

# The 21-landmark hand skeleton of MediaPipe Hands (wrist = 0; thumb, index, middle, ring, pinky).
HAND_CONNECTIONS = (
    (0, 1), (1, 2), (2, 3), (3, 4),
    (0, 5), (5, 6), (6, 7), (7, 8),
    (5, 9), (9, 10), (10, 11), (11, 12),
    (9, 13), (13, 14), (14, 15), (15, 16),
    (13, 17), (0, 17), (17, 18), (18, 19), (19, 20),
)  # fmt: skip


LABEL_SCALE = 0.6


def label_origin(text: str, x0: int, y0: int, width: int) -> tuple[int, int]:
    """Bottom-left corner for a label above the box, or just inside its top when there is no room
    above (a hand at the top of a small frame), kept inside the frame horizontally."""
    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, LABEL_SCALE, 2)
    y = y0 - 6 if y0 - 6 - th >= 0 else y0 + th + base + 2
    return max(0, min(x0, width - tw)), y


def draw(frame: np.ndarray, result: FramePrediction) -> np.ndarray:
    """Skeleton, box and "label score" of every hand, on a copy of the BGR frame."""
    out = frame.copy()
    h, w = out.shape[:2]
    for hand in result.hands:
        if hand.landmarks is not None:
            pts = [(int(x * w), int(y * h)) for x, y in hand.landmarks[:, :2]]
            for a, b in HAND_CONNECTIONS:
                cv2.line(out, pts[a], pts[b], (255, 255, 255), 2, cv2.LINE_AA)
            for p in pts:
                cv2.circle(out, p, 3, (0, 128, 255), -1, cv2.LINE_AA)
        if hand.bbox is not None:
            x0, y0, x1, y1 = (
                int(v) for v in (hand.bbox[0] * w, hand.bbox[1] * h, hand.bbox[2] * w, hand.bbox[3] * h)
            )
            cv2.rectangle(out, (x0, y0), (x1, y1), (0, 200, 0), 2)
            text = hand.shown + (f" [{hand.handedness}]" if hand.handedness else "")
            cv2.putText(out, text, label_origin(text, x0, y0, w), cv2.FONT_HERSHEY_SIMPLEX, LABEL_SCALE,
                        (0, 200, 0), 2, cv2.LINE_AA)  # fmt: skip
    status = f"skipped: {result.error}" if result.error else f"v{result.model_version}"
    cv2.putText(out, f"{status} #{result.frame_index}", (8, h - 8),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, (200, 200, 200), 1, cv2.LINE_AA)  # fmt: skip
    return out


def frames(capture: cv2.VideoCapture, live: bool, max_frames: int) -> Iterator[tuple[np.ndarray, int]]:
    """(BGR frame, timestamp ms): capture time for a camera, the file's position for a video."""
    t0 = time.monotonic()
    n = 0
    while max_frames <= 0 or n < max_frames:
        ok, frame = capture.read()
        if not ok:
            return
        ts = int((time.monotonic() - t0) * 1000) if live else int(capture.get(cv2.CAP_PROP_POS_MSEC))
        yield frame, max(ts, n) + 1  # > 0 and strictly increasing, even without file timestamps
        n += 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(allow_abbrev=False, description=__doc__.splitlines()[0])
    p.add_argument("--target", default=None, help="HOST:PORT (default $HAGIL_TARGET or 127.0.0.1:50051)")
    p.add_argument("--model", default="default")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--camera", type=int, default=0, help="camera index (default 0)")
    src.add_argument("--video", help="video file instead of a camera")
    p.add_argument("--smoothing", type=int, default=5, help="average labels over the last N frames")
    p.add_argument("--output", help="write the annotated video here (e.g. out.mp4)")
    p.add_argument("--show", action="store_true", help="show a window (needs OpenCV with GUI support)")
    p.add_argument("--max-frames", type=int, default=0, help="stop after this many frames (0: all)")
    p.add_argument("--in-flight", type=int, default=2, help="frames sent but not yet answered, at most")
    p.add_argument("--jpeg-quality", type=int, default=85)
    args = p.parse_args(argv)

    live = args.video is None
    capture = cv2.VideoCapture(args.camera if live else args.video)
    if not capture.isOpened():
        what = f"camera {args.camera}" if live else f"{args.video} as a video"
        print(f"cannot open {what}", file=sys.stderr)
        return 1
    fps = capture.get(cv2.CAP_PROP_FPS) or 30.0
    sent: queue.Queue[np.ndarray] = queue.Queue()
    slots = threading.Semaphore(args.in_flight)
    dropped = 0

    def requests() -> Iterator[tuple[bytes, int]]:
        nonlocal dropped
        for frame, ts in frames(capture, live, args.max_frames):
            if not slots.acquire(blocking=not live):  # live: drop rather than fall behind
                dropped += 1
                continue
            ok, jpeg = cv2.imencode(".jpg", frame, [cv2.IMWRITE_JPEG_QUALITY, args.jpeg_quality])
            if not ok:
                slots.release()
                continue
            sent.put(frame)
            yield jpeg.tobytes(), ts

    writer = None
    answered = 0
    t0 = time.monotonic()
    try:
        with HagilClient(args.target) as client:
            for result in client.stream_predict(
                requests(), model_id=args.model, smoothing_window=args.smoothing, skip_bad_frames=True
            ):
                slots.release()
                shown = draw(sent.get(), result)
                answered += 1
                if args.output:
                    if writer is None:
                        h, w = shown.shape[:2]
                        writer = cv2.VideoWriter(args.output, cv2.VideoWriter.fourcc(*"mp4v"), fps, (w, h))
                    writer.write(shown)
                if args.show:
                    cv2.imshow("hagil", shown)
                    if cv2.waitKey(1) & 0xFF in (27, ord("q")):
                        break
                labels = ", ".join(h.shown for h in result.hands) or "no hand"
                print(f"frame {result.frame_index} v{result.model_version}: {labels}")
    except HagilRpcError as exc:
        print(f"stream failed: {exc}", file=sys.stderr)
        return 1
    except cv2.error as exc:
        print(f"OpenCV: {exc} (headless OpenCV has no window: use --output)", file=sys.stderr)
        return 1
    finally:
        capture.release()
        if writer is not None:
            writer.release()
    elapsed = max(time.monotonic() - t0, 1e-9)
    print(
        f"{answered} frames in {elapsed:.1f} s ({answered / elapsed:.1f} fps), {dropped} dropped",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
