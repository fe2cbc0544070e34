"""StreamPredict over HTTP: one gRPC stream per console session, a frame per POST.

A browser cannot hold a bidirectional gRPC stream, but live prediction needs the stream's state (the
tracking-mode landmark backend, smoothing, the hysteresis of ``hold_frames``). A session opens the
real StreamPredict call with the page's StreamConfig; each frame POST writes one VideoFrame into it
and waits for its response. Sessions are bounded in number, end after ``idle_s`` without a frame, and
belong to the Authorization header that opened them (another caller's frame is NOT_FOUND); the server's
own stream limits (caps per caller, idle timeouts) apply to the call as to any gRPC client.
"""

from __future__ import annotations

import contextlib
import hashlib
import queue
import secrets
import threading
import time
from collections.abc import Iterator
from typing import Any

import grpc

from hagil_service._proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_service.server.console.gateway import Gateway, GatewayError

_END = object()
ENDED_KEPT_S = 5.0


def _owner(authorization: str | None) -> str:
    return hashlib.sha256((authorization or "").encode("utf-8")).hexdigest()


class StreamSession:
    def __init__(self, gateway: Gateway, config: pb.StreamConfig, authorization: str | None, max_s: float):
        self.owner = _owner(authorization)
        self.last_used = time.monotonic()
        self._requests: queue.Queue[Any] = queue.Queue(maxsize=2)
        self._responses: queue.Queue[Any] = queue.Queue()
        self._lock = threading.Lock()
        self._closed = False
        self._call = gateway.bidi("StreamPredict", self._messages(config), authorization, max_s)
        self._reader = threading.Thread(target=self._read, name="hagil-console-stream", daemon=True)
        self._reader.start()

    def _messages(self, config: pb.StreamConfig) -> Iterator[pb.StreamPredictRequest]:
        yield pb.StreamPredictRequest(config=config)
        while True:
            item = self._requests.get()
            if item is _END:
                return
            yield pb.StreamPredictRequest(frame=item)

    def _read(self) -> None:
        try:
            for response in self._call:
                self._responses.put(response)
        except grpc.RpcError as exc:
            self._responses.put(GatewayError.of(exc))
        except Exception as exc:  # the channel closed under it
            self._responses.put(GatewayError(grpc.StatusCode.UNAVAILABLE, f"stream ended: {exc}"))
        finally:
            self._closed = True
            self._responses.put(_END)

    @property
    def alive(self) -> bool:
        return not self._closed

    def frame(self, frame: pb.VideoFrame, timeout_s: float) -> pb.StreamPredictResponse:
        """Send one frame, return its response (or raise the stream's status)."""
        with self._lock:
            self.last_used = time.monotonic()
            if self._closed and self._responses.empty():
                raise GatewayError(grpc.StatusCode.NOT_FOUND, "the stream has ended: open a new one")
            if not self._closed:
                try:
                    self._requests.put(frame, timeout=timeout_s)
                except queue.Full:
                    raise GatewayError(grpc.StatusCode.DEADLINE_EXCEEDED, "the stream is stuck") from None
            try:
                out = self._responses.get(timeout=timeout_s)
            except queue.Empty:
                self.close()
                raise GatewayError(
                    grpc.StatusCode.DEADLINE_EXCEEDED, f"no answer to the frame within {timeout_s:.0f} s"
                ) from None
            if out is _END:
                raise GatewayError(grpc.StatusCode.NOT_FOUND, "the stream has ended: open a new one")
            if isinstance(out, GatewayError):
                raise out
            return out

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            with contextlib.suppress(queue.Full):
                self._requests.put_nowait(_END)
            self._call.cancel()


class StreamSessions:
    """The open sessions: at most ``max_sessions``, each gone after ``idle_s`` without a frame."""

    def __init__(self, gateway: Gateway, max_sessions: int = 16, idle_s: float = 60.0, max_s: float = 3600.0):
        self.gateway, self.max_sessions, self.idle_s, self.max_s = gateway, max_sessions, idle_s, max_s
        self._sessions: dict[str, StreamSession] = {}
        self._lock = threading.Lock()

    def _sweep(self) -> None:
        now = time.monotonic()
        for sid, s in list(self._sessions.items()):
            ended = not s.alive and now - s.last_used > ENDED_KEPT_S  # its owner may still read why
            if ended or now - s.last_used > self.idle_s:
                s.close()
                del self._sessions[sid]

    def open(self, config: pb.StreamConfig, authorization: str | None) -> str:
        with self._lock:
            self._sweep()
            if len(self._sessions) >= self.max_sessions:
                raise GatewayError(
                    grpc.StatusCode.RESOURCE_EXHAUSTED,
                    f"{self.max_sessions} console streams are open; close one or wait {self.idle_s:.0f} s",
                )
            sid = secrets.token_urlsafe(16)
            self._sessions[sid] = StreamSession(self.gateway, config, authorization, self.max_s)
            return sid

    def get(self, sid: str, authorization: str | None) -> StreamSession:
        with self._lock:
            self._sweep()
            session = self._sessions.get(sid)
        if session is None or not secrets.compare_digest(session.owner, _owner(authorization)):
            raise GatewayError(grpc.StatusCode.NOT_FOUND, "no such stream (it ended, or is not yours)")
        return session

    def close(self, sid: str, authorization: str | None) -> None:
        session = self.get(sid, authorization)
        with self._lock:
            self._sessions.pop(sid, None)
        session.close()

    def close_all(self) -> None:
        with self._lock:
            for s in self._sessions.values():
                s.close()
            self._sessions.clear()
