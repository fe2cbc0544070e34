"""Teaching from a camera or a video: pick the frames worth learning from.

A few seconds of video hold dozens of near-identical frames. ``FrameSelector`` keeps a frame only
when exactly one hand is in it and its pose differs enough from every frame kept so far: the 21
landmarks are made translation- and scale-free (wrist at the origin, divided by the wrist to middle
knuckle distance, the length the HAGIL features are also relative to) and a frame is new when its
mean landmark distance to each kept one is at least ``min_change``.

Where the hands are found:

- here, in the client, when a landmark backend plugin (entry point group ``hagil.landmark_backends``,
  MediaPipe by default: ``hagil_landmarks.mediapipe_backend``, the server's own code) can be loaded
  in this environment, as with the service or the client's ``local`` extra: only the
  landmarks are sent with AddClass, the frames never leave the machine that has the camera, and
  21 x 3 floats travel instead of each JPEG;
- otherwise by the server (``ServerDetector``): each frame goes as a JPEG to DetectHands, which runs
  the landmark backend the model uses (the model need not exist yet) and answers the landmarks; the
  selection and AddClass are the same. This is what the stand-alone client (``hagil-client``
  without the service) does without its ``local`` extra, with no detector to install.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from importlib.metadata import entry_points
from pathlib import Path
from typing import Any

import numpy as np

WRIST, MIDDLE_MCP = 0, 9
DEFAULT_MIN_CHANGE = 0.02  # copies of one photo in an mp4 differ by <= 0.009 (MediaPipe + codec)


def normalised_pose(landmarks: np.ndarray) -> np.ndarray:
    """x, y of the 21 landmarks, wrist at the origin, wrist-to-middle-knuckle length 1."""
    xy = np.asarray(landmarks, dtype=np.float64)[:, :2]
    xy = xy - xy[WRIST]
    scale = float(np.linalg.norm(xy[MIDDLE_MCP]))
    return xy / scale if scale > 1e-9 else xy


def pose_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Mean distance between corresponding landmarks of two normalised poses."""
    return float(np.linalg.norm(a - b, axis=1).mean())


@dataclass
class FrameStats:
    """What became of the frames read so far."""

    read: int = 0
    kept: int = 0
    no_hand: int = 0
    several_hands: int = 0
    too_similar: int = 0

    def summary(self) -> str:
        return (
            f"{self.read} frames read: {self.kept} kept, {self.no_hand} without a hand, "
            f"{self.several_hands} with more than one hand, {self.too_similar} too like a kept one"
        )


@dataclass
class FrameSelector:
    """Keeps the landmarks of frames with exactly one hand, each different enough from the others."""

    min_change: float = DEFAULT_MIN_CHANGE
    max_frames: int | None = None
    stats: FrameStats = field(default_factory=FrameStats)
    _kept: list[np.ndarray] = field(default_factory=list)
    _poses: list[np.ndarray] = field(default_factory=list)

    @property
    def full(self) -> bool:
        return self.max_frames is not None and self.stats.kept >= self.max_frames

    def offer(self, hands: list[Any]) -> bool:
        """The detections of one frame (objects with ``landmarks``); True when the frame is kept."""
        self.stats.read += 1
        if not hands:
            self.stats.no_hand += 1
            return False
        if len(hands) > 1:
            self.stats.several_hands += 1
            return False
        landmarks = np.asarray(hands[0].landmarks, dtype=np.float32)
        pose = normalised_pose(landmarks)
        if any(pose_distance(pose, p) < self.min_change for p in self._poses):
            self.stats.too_similar += 1
            return False
        self._kept.append(landmarks)
        self._poses.append(pose)
        self.stats.kept += 1
        return True

    def landmarks(self) -> np.ndarray:
        """The kept frames' landmarks, N x 21 x 3 (or x 2)."""
        return np.stack(self._kept) if self._kept else np.zeros((0, 21, 3), np.float32)


Detector = Callable[[np.ndarray], list[Any]]


BACKEND_GROUP = "hagil.landmark_backends"  # the service's group (hagil_service.landmarks.BACKEND_GROUP)
DEFAULT_BACKEND = "mediapipe"
SERVER = "server"  # --backend server: the server finds the hands (DetectHands)


class NoLocalBackendError(LookupError):
    """The landmark backend plugin is not installed here (or cannot be loaded); the message says which."""


def local_backends() -> list[str]:
    """Names of the landmark backend plugins installed in this environment."""
    return sorted({ep.name for ep in entry_points(group=BACKEND_GROUP)})


def local_detector(backend: str = DEFAULT_BACKEND, params: dict[str, Any] | None = None) -> Any:
    """A landmark backend plugin in this process (``detect(rgb) -> hands``; close() when done).

    Plugins are found by entry point, as the service finds them (the stand-alone client registers
    MediaPipe's, which loads only with its ``local`` extra installed). ``NoLocalBackendError`` when
    ``backend`` is not installed or cannot be imported.
    """
    found = [ep for ep in entry_points(group=BACKEND_GROUP) if ep.name == backend]
    if not found:
        installed = ", ".join(local_backends()) or "none"
        raise NoLocalBackendError(
            f"no landmark backend {backend!r} is installed here (installed: {installed}); "
            f"use --backend {SERVER} to let the server find the hands"
        )
    try:
        cls = found[0].load()
    except (ImportError, AttributeError) as exc:
        raise NoLocalBackendError(
            f"landmark backend {backend!r} cannot be loaded ({found[0].value}): {exc}; install the "
            f"client's local extra (pip install 'hagil-client[local]') or use --backend {SERVER}"
        ) from None
    params_type = getattr(cls, "Params", None)
    return cls(params_type(**(params or {}))) if params_type is not None else cls()


@dataclass
class ServerDetector:
    """Finds hands with the server's DetectHands: each RGB frame travels as a JPEG, the landmarks
    come back (the landmark backend and settings of ``model_id``, which need not exist yet)."""

    client: Any  # HagilClient
    model_id: str = "default"
    jpeg_quality: int = 90
    timeout: float | None = None
    name: str = SERVER

    def detect(self, rgb: np.ndarray) -> list[Any]:
        """The hands of one frame (objects with ``landmarks``, 21 x 3), as the server found them."""
        jpeg = encode_jpeg(rgb, self.jpeg_quality)
        return self.client.detect_hands([jpeg], self.model_id, timeout=self.timeout).hands

    def close(self) -> None:
        """Nothing to release: the channel is the client's."""


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """An RGB uint8 frame as JPEG bytes (OpenCV)."""
    cv2 = _cv2()
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])  # fmt: skip
    if not ok:
        raise ValueError(f"cannot encode a {np.shape(rgb)} frame as JPEG")
    return bytes(buf)


def frame_detector(client: Any, backend: str | None = None, model_id: str = "default") -> Any:
    """The detector teaching uses: ``backend`` None picks the local MediaPipe plugin when it is
    installed and else the server's DetectHands; ``"server"`` always the server; any other name that
    local plugin (``NoLocalBackendError`` when it is missing)."""
    if backend == SERVER:
        return ServerDetector(client, model_id)
    if backend is not None:
        return local_detector(backend)
    try:
        return local_detector(DEFAULT_BACKEND)
    except NoLocalBackendError:
        return ServerDetector(client, model_id)


def select_frames(
    frames: Iterable[np.ndarray],
    detect: Detector,
    *,
    min_change: float = DEFAULT_MIN_CHANGE,
    max_frames: int | None = None,
    on_frame: Callable[[FrameStats], None] | None = None,
) -> FrameSelector:
    """Run ``detect`` over RGB frames until they end or ``max_frames`` are kept."""
    selector = FrameSelector(min_change=min_change, max_frames=max_frames)
    for rgb in frames:
        selector.offer(detect(rgb))
        if on_frame is not None:
            on_frame(selector.stats)
        if selector.full:
            break
    return selector


# ----- frame sources (OpenCV, headless is enough: frames are read, never shown) -------------------
class FrameSourceError(Exception):
    """A camera or video file that cannot be read; the message says which and why."""


def _cv2() -> Any:
    os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")  # no ffmpeg / V4L warnings before our message
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")
    import cv2

    return cv2


@dataclass
class VideoFrames:
    """RGB frames of a camera (int) or video file, every ``every``-th one, for ``seconds`` at most
    (camera: wall time; file: the video's own time), at most ``limit`` frames read."""

    source: int | Path
    seconds: float | None = None
    every: int = 1
    limit: int | None = None
    fps: float = 0.0
    frame_count: int = 0

    def __post_init__(self) -> None:
        cv2 = _cv2()
        if isinstance(self.source, Path) and not self.source.is_file():
            raise FrameSourceError(f"no such video file: {self.source}")
        self._cap = cv2.VideoCapture(self.source if isinstance(self.source, int) else str(self.source))
        ok = self._cap.isOpened()
        if ok and isinstance(self.source, Path):
            ok, first = self._cap.read()
            self._first = first if ok else None
        else:
            self._first = None
        if not ok:
            self._cap.release()
            what = f"camera {self.source}" if isinstance(self.source, int) else f"{self.source} as a video"
            raise FrameSourceError(f"cannot open {what}")
        self.fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.frame_count = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)

    def expected(self) -> int | None:
        """Frames ``__iter__`` will yield, when known (files), for a progress bar's total."""
        n = self.frame_count if isinstance(self.source, Path) and self.frame_count > 0 else None
        if n is not None and self.seconds is not None and self.fps > 0:
            n = min(n, int(self.seconds * self.fps + 0.5))
        if self.limit is not None:
            n = min(n, self.limit * self.every) if n is not None else self.limit * self.every
        return None if n is None else -(-n // self.every)

    def __iter__(self) -> Iterator[np.ndarray]:
        cv2 = _cv2()
        start, index, yielded = time.monotonic(), 0, 0
        try:
            while True:
                if self._first is not None:
                    ok, bgr, self._first = True, self._first, None
                else:
                    ok, bgr = self._cap.read()
                if not ok:
                    return
                if self.seconds is not None:
                    elapsed = (
                        index / self.fps
                        if isinstance(self.source, Path) and self.fps > 0
                        else (time.monotonic() - start)
                    )
                    if elapsed >= self.seconds:
                        return
                index += 1
                if (index - 1) % self.every:
                    continue
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
                yielded += 1
                if self.limit is not None and yielded >= self.limit:
                    return
        finally:
            self._cap.release()
