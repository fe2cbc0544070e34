"""Helpers of the console tests: a server with the console in this process, a plain HTTP client of
the JSON API, fake-webcam videos (y4m) made from Massey photos, and headless Chromium (Selenium)."""

from __future__ import annotations

import contextlib
import http.client
import json
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]
PHOTOS = REPO.parent / "shared" / "datasets" / "massey_asl_photos"
WIDTH, HEIGHT = 320, 240
CSRF = {"X-Hagil-CSRF": "1"}


@contextlib.contextmanager
def console_server(config: Any) -> Iterator[tuple[Any, int]]:
    """A started HagilServer with its console; yields (server, console port)."""
    from hagil_service.server.console.service import ConsoleService
    from hagil_service.server.server import HagilServer

    server = HagilServer(config)
    console = ConsoleService(server)
    server.start()
    port = console.start()
    try:
        yield server, port
    finally:
        console.stop()
        server.stop(1)


def http_call(
    port: int,
    path: str,
    body: Any = None,
    headers: dict[str, str] | None = None,
    method: str = "POST",
    raw: bytes | None = None,
) -> tuple[int, Any, http.client.HTTPResponse]:
    """(status, JSON body or text lines, response) of one request to the console."""
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=60)
    data = raw if raw is not None else (b"" if body is None else json.dumps(body).encode())
    h = {"Content-Type": "application/json", **CSRF} if method != "GET" else {}
    h.update(headers or {})
    conn.request(method, path, body=data if method != "GET" else None, headers=h)
    resp = conn.getresponse()
    text = resp.read()
    conn.close()
    ctype = resp.getheader("Content-Type", "")
    if "ndjson" in ctype:
        return resp.status, [json.loads(line) for line in text.splitlines() if line.strip()], resp
    try:
        return resp.status, json.loads(text) if text else None, resp
    except ValueError:
        return resp.status, text.decode("utf-8", "replace"), resp


def bearer(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


# ----- fake webcam ------------------------------------------------------------------------------------
def photos(cls: str, people: Sequence[int], limit: int) -> list[Path]:
    out: list[Path] = []
    for person in people:
        out += sorted((PHOTOS / cls).glob(f"hand{person}_*"))[:limit]
    return out


def frame_of(path: Path) -> np.ndarray:
    """The photo in the middle of a black WIDTH x HEIGHT frame (BGR)."""
    import cv2

    bgr = cv2.imread(str(path))
    if bgr is None:
        raise FileNotFoundError(path)
    h, w = bgr.shape[:2]
    scale = min(1.0, (HEIGHT - 10) / h, (WIDTH - 10) / w)
    if scale < 1.0:
        bgr = cv2.resize(bgr, (int(w * scale), int(h * scale)))
        h, w = bgr.shape[:2]
    frame = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    y, x = (HEIGHT - h) // 2, (WIDTH - w) // 2
    frame[y : y + h, x : x + w] = bgr
    return frame


def write_y4m(path: Path, files: Sequence[Path], hold: int = 3, fps: int = 15) -> Path:
    """A 4:2:0 YUV4MPEG2 video showing each photo for ``hold`` frames (Chromium's fake webcam loops it)."""
    import cv2

    with open(path, "wb") as out:
        out.write(f"YUV4MPEG2 W{WIDTH} H{HEIGHT} F{fps}:1 Ip A1:1 C420jpeg\n".encode())
        for f in files:
            yuv = cv2.cvtColor(frame_of(f), cv2.COLOR_BGR2YUV_I420)  # Y plane, then U, then V
            data = np.ascontiguousarray(yuv).tobytes()
            for _ in range(hold):
                out.write(b"FRAME\n")
                out.write(data)
    return path


# ----- the browser --------------------------------------------------------------------------------------
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"


def require_browser() -> None:
    """Skip (CI's strict mode turns a skip into a failure) without Chromium, chromedriver, Selenium."""
    missing = [p for p in (CHROMIUM, CHROMEDRIVER) if not os.access(p, os.X_OK)]
    if missing:
        pytest.skip(
            f"browser tests need Debian's chromium and chromium-driver ({', '.join(missing)} missing): "
            "bash scripts/install.sh --test-tools",
            allow_module_level=True,
        )
    try:
        import selenium  # noqa: F401
    except ImportError:
        pytest.skip(
            "browser tests need selenium (the dev extra: pip install -e '.[dev]')", allow_module_level=True
        )


def browser(video: Path | None, service: Any = None) -> Any:
    """Headless Chromium with ``video`` as its webcam; Selenium's driver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = CHROMIUM
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-dev-shm-usage",
        "--use-fake-ui-for-media-stream",
        "--use-fake-device-for-media-stream",
        "--window-size=1100,900",
        "--disable-extensions",
        "--no-first-run",
    ):
        options.add_argument(arg)
    if video is not None:
        options.add_argument(f"--use-file-for-fake-video-capture={video}")
    return webdriver.Chrome(options=options, service=service or Service(CHROMEDRIVER))
