"""HagilClient: a typed, synchronous client for GestureService, with retries on UNAVAILABLE.

Retries are gRPC's own (``RetryPolicy``: backoff and jitter while the server is UNAVAILABLE, within
the call's deadline). gRPC commits a call once the server has sent anything back, so AddClass is
retried only until the server accepted the job (its first progress message), never submitted
twice; StreamPredict's frames are not replayed once the server has answered one.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from typing import Any, TypeVar

import grpc
import numpy as np
from grpc_health.v1 import health_pb2, health_pb2_grpc

from hagil_client.errors import HagilRpcError, UnavailableError, from_grpc
from hagil_client.requests import NO_RETRY as NO_RETRY  # re-exported, as RetryPolicy and Samples
from hagil_client.requests import (
    REPLICAS_SERVICE_CONFIG,
    SERVICE_NAME,
    ImageLike,
    RetryPolicy,
    Samples,
    SamplesLike,
    _channel_target,
    _fill,
    _image_input,
    _landmark_array,
    _samples,
    _set_present,
    _several_servers,
)
from hagil_client.teaching import DEFAULT_MIN_CHANGE, FrameStats, frame_detector, select_frames
from hagil_client.types import (
    ClassInfo,
    Detection,
    Evaluation,
    FramePrediction,
    JobInfo,
    ModelInfo,
    Prediction,
    Progress,
    VersionInfo,
)
from hagil_proto.hagil.v1 import gesture_service_pb2 as pb
from hagil_proto.hagil.v1 import gesture_service_pb2_grpc as pb_grpc

DEFAULT_TARGET = "127.0.0.1:50051"
DEFAULT_MODEL = "default"
T = TypeVar("T")


class HagilClient:
    """One channel to a server; thread-safe (gRPC channels are). Use as a context manager or close()."""

    def __init__(
        self,
        target: str | Sequence[str] | None = None,
        *,
        timeout: float | None = 30.0,
        retry: RetryPolicy = RetryPolicy(),  # noqa: B008 - frozen, shared safely
        credentials: grpc.ChannelCredentials | None = None,
        metadata: Sequence[tuple[str, str]] = (),
        max_message_bytes: int = 64 * 1024 * 1024,
    ) -> None:
        self.target = _channel_target(target or os.environ.get("HAGIL_TARGET") or DEFAULT_TARGET)
        self.timeout = timeout
        self.retry = retry
        self.metadata = tuple(metadata)
        options: list[tuple[str, Any]] = [
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
            ("grpc.enable_retries", 1),
            ("grpc.service_config", retry.service_config()),
            # gRPC retries only what it has buffered: room for a whole request (AddClass with images)
            ("grpc.per_rpc_retry_buffer_size", max_message_bytes),
            ("grpc.retry_buffer_size", max(max_message_bytes, 256 * 1024 * 1024)),
        ]
        if _several_servers(self.target):
            options.append(("grpc.service_config", REPLICAS_SERVICE_CONFIG))
        if credentials is not None:
            self.channel = grpc.secure_channel(self.target, credentials, options=options)
        else:
            self.channel = grpc.insecure_channel(self.target, options=options)
        self.stub = pb_grpc.GestureServiceStub(self.channel)
        self._health = health_pb2_grpc.HealthStub(self.channel)

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> HagilClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- plumbing --------------------------------------------------------------------------------
    def _deadline(self, timeout: float | None) -> float | None:
        t = self.timeout if timeout is None else timeout
        return None if t is None or t <= 0 else time.monotonic() + t

    @staticmethod
    def _remaining(deadline: float | None) -> float | None:
        return None if deadline is None else max(0.001, deadline - time.monotonic())

    def _unary(self, method: Callable[..., T], request: Any, timeout: float | None) -> T:
        try:
            return method(request, timeout=self._remaining(self._deadline(timeout)), metadata=self.metadata)
        except grpc.RpcError as exc:
            raise from_grpc(exc) from None

    def _server_stream(
        self, method: Callable[..., Any], request: Any, timeout: float | None
    ) -> Iterator[Any]:
        call = method(request, timeout=self._remaining(self._deadline(timeout)), metadata=self.metadata)
        try:
            yield from call
        except grpc.RpcError as exc:
            raise from_grpc(exc) from None
        finally:
            call.cancel()

    def _progress(
        self, method: Callable[..., Any], request: Any, timeout: float | None
    ) -> Iterator[Progress]:
        """A teaching job's progress (AddClass, UpdateClass), as the server streams it."""
        for msg in self._server_stream(method, request, timeout):
            yield Progress.from_proto(msg)

    # ----- health ----------------------------------------------------------------------------------
    def health(self, service: str = SERVICE_NAME, timeout: float | None = 5.0) -> str:
        """ "SERVING", "NOT_SERVING", ... of the service (grpc.health.v1)."""
        resp = self._unary(self._health.Check, health_pb2.HealthCheckRequest(service=service), timeout)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(resp.status)

    def wait_until_serving(self, timeout: float = 60.0) -> None:
        """Block until the server reports SERVING (it is NOT_SERVING while its models load)."""
        deadline = time.monotonic() + timeout
        last: Exception | None = None
        while time.monotonic() < deadline:
            try:
                if self.health(timeout=min(5.0, max(0.1, deadline - time.monotonic()))) == "SERVING":
                    return
            except HagilRpcError as exc:
                last = exc
            time.sleep(0.1)
        raise UnavailableError(f"{self.target} not SERVING after {timeout:.0f} s ({last or 'NOT_SERVING'})")

    # ----- prediction ------------------------------------------------------------------------------
    def predict(
        self,
        images: Sequence[ImageLike] | ImageLike | None = None,
        landmarks: np.ndarray | None = None,
        *,
        model_id: str = DEFAULT_MODEL,
        version: int = 0,
        top_k: int = 0,
        strict: bool = False,
        timeout: float | None = None,
        unknown_threshold: float | None = None,
    ) -> Prediction:
        """Classify the hands in images (files or encoded bytes), or landmark rows, not both.

        An image the server cannot decode is listed in ``images_unreadable`` with the reason, unless
        ``strict``, where it fails the whole call (INVALID_ARGUMENT). ``unknown_threshold``: call a
        hand unknown below this known-ness (default: the version's).
        """
        req = pb.PredictRequest(model_id=model_id, version=version, top_k=top_k, strict=strict)
        _set_present(req, unknown_threshold=unknown_threshold)
        if images is not None:
            if isinstance(images, bytes | str | os.PathLike):
                images = [images]
            req.images.extend(_image_input(img, i) for i, img in enumerate(images))
        if landmarks is not None:
            req.landmarks.CopyFrom(_landmark_array(landmarks))
        return Prediction.from_proto(self._unary(self.stub.Predict, req, timeout))

    def detect_hands(
        self,
        images: Sequence[ImageLike] | ImageLike,
        model_id: str = DEFAULT_MODEL,
        *,
        timeout: float | None = None,
    ) -> Detection:
        """The hands in images (files or encoded bytes) and their landmarks, found by the server with
        the landmark backend of ``model_id`` (which need not exist yet), without classifying them."""
        if isinstance(images, bytes | str | os.PathLike):
            images = [images]
        req = pb.DetectHandsRequest(model_id=model_id)
        req.images.extend(_image_input(img, i) for i, img in enumerate(images))
        return Detection.from_proto(self._unary(self.stub.DetectHands, req, timeout))

    def predict_raw(self, request: pb.PredictRequest, timeout: float | None = None) -> pb.PredictResponse:
        """Predict with a prepared request (benchmarks: no conversion on the hot path)."""
        return self._unary(self.stub.Predict, request, timeout)

    def stream_predict(
        self,
        frames: Iterable[bytes | np.ndarray | tuple[bytes | np.ndarray, int]],
        *,
        model_id: str = DEFAULT_MODEL,
        version: int = 0,
        smoothing_window: int = 0,
        top_k: int = 0,
        skip_bad_frames: bool = False,
        timeout: float | None = None,
        hold_frames: int = 0,
        unknown_threshold: float | None = None,
    ) -> Iterator[FramePrediction]:
        """One FramePrediction per frame: encoded images or landmark arrays, optionally
        ``(frame, timestamp_ms)``; frames are sent as the iterator yields them. With
        ``skip_bad_frames`` an unusable frame comes back with ``error`` set instead of ending the stream.
        ``hold_frames`` N: a new label (or unknown) shows only after N frames in a row."""

        def requests() -> Iterator[pb.StreamPredictRequest]:
            cfg = pb.StreamConfig(
                model_id=model_id,
                version=version,
                smoothing_window=smoothing_window,
                top_k=top_k,
                skip_bad_frames=skip_bad_frames,
                hold_frames=hold_frames,
            )
            _set_present(cfg, unknown_threshold=unknown_threshold)
            yield pb.StreamPredictRequest(config=cfg)
            for item in frames:
                frame, ts = item if isinstance(item, tuple) else (item, 0)
                vf = pb.VideoFrame(timestamp_ms=ts)
                if isinstance(frame, np.ndarray):
                    vf.landmarks.CopyFrom(_landmark_array(frame))
                else:
                    vf.image = bytes(frame)
                yield pb.StreamPredictRequest(frame=vf)

        call = self.stub.StreamPredict(requests(), timeout=timeout, metadata=self.metadata)
        try:
            for resp in call:
                yield FramePrediction.from_proto(resp)
        except grpc.RpcError as exc:
            raise from_grpc(exc) from None
        finally:
            call.cancel()

    # ----- teaching --------------------------------------------------------------------------------
    def add_class_stream(
        self,
        classes: Mapping[str, SamplesLike],
        *,
        model_id: str = DEFAULT_MODEL,
        base_model_id: str = "",
        base_version: int = 0,
        holdout_fraction: float | None = None,
        note: str = "",
        timeout: float | None = 0,
        subject: str = "",
        max_forgetting_points: float | None = None,
        validate_only: bool = False,
        forgetting_rule: str = "",
        skip_unreadable: bool = False,
    ) -> Iterator[Progress]:
        """Teach new classes; yields progress, the last item (stage "committed") has ``version``.

        ``timeout`` 0 (the default) waits as long as training takes. ``subject`` tags the samples
        with the person they show (for erasure); ``max_forgetting_points`` gates the commit, as
        ``forgetting_rule`` says ("class" or "mean"; "" the model's config); ``validate_only``
        trains and measures without committing (last stage "validated"); ``skip_unreadable`` skips
        images the server cannot decode (reported in ``Progress.skipped``) instead of failing.
        """
        req = pb.AddClassRequest(
            model_id=model_id,
            base_model_id=base_model_id,
            base_version=base_version,
            note=note,
            validate_only=validate_only,
            forgetting_rule=forgetting_rule,
            skip_unreadable=skip_unreadable,
        )
        _set_present(req, holdout_fraction=holdout_fraction, max_forgetting_points=max_forgetting_points)
        for name, value in classes.items():
            c = req.classes.add(name=name, subject=subject)
            _fill(c, _samples(value))
        yield from self._progress(self.stub.AddClass, req, timeout)

    def add_class(
        self,
        classes: Mapping[str, SamplesLike],
        *,
        on_progress: Callable[[Progress], None] | None = None,
        **kwargs: Any,
    ) -> VersionInfo:
        """Teach new classes and wait for the new version (``on_progress`` sees every step)."""
        version = None
        for progress in self.add_class_stream(classes, **kwargs):
            if on_progress is not None:
                on_progress(progress)
            if progress.version is not None:
                version = progress.version
        if version is None:
            raise HagilRpcError("AddClass ended without committing a version", grpc.StatusCode.INTERNAL)
        return version

    def teach_from_frames(
        self,
        name: str,
        frames: Iterable[np.ndarray],
        *,
        detector: Any = None,
        min_change: float = DEFAULT_MIN_CHANGE,
        max_frames: int | None = None,
        min_frames: int = 1,
        on_frame: Callable[[FrameStats], None] | None = None,
        on_progress: Callable[[Progress], None] | None = None,
        **add_class_kwargs: Any,
    ) -> tuple[VersionInfo, FrameStats]:
        """Teach class ``name`` from RGB frames (a camera, a video): landmarks are found with
        ``detector`` (default: the MediaPipe backend here when it is installed, else the server's
        DetectHands, see ``hagil_client.teaching.frame_detector``), frames with exactly one hand and
        a pose different enough from the ones kept (``min_change``, see ``hagil_client.teaching``)
        are sent with AddClass. Returns the new version and what became of the frames."""
        own = detector is None
        det = frame_detector(self, None, add_class_kwargs.get("model_id", DEFAULT_MODEL)) if own else detector
        try:
            detect = det.detect if hasattr(det, "detect") else det
            chosen = select_frames(
                frames, detect, min_change=min_change, max_frames=max_frames, on_frame=on_frame
            )
        finally:
            if own:
                det.close()
        if chosen.stats.kept < min_frames:
            raise ValueError(
                f"only {chosen.stats.kept} usable frame(s), {min_frames} needed: {chosen.stats.summary()}"
            )
        version = self.add_class(
            {name: Samples(landmarks=chosen.landmarks())}, on_progress=on_progress, **add_class_kwargs
        )
        return version, chosen.stats

    def evaluate(
        self,
        samples: Mapping[str, SamplesLike],
        *,
        model_id: str = DEFAULT_MODEL,
        version: int = 0,
        timeout: float | None = None,
    ) -> Evaluation:
        """Accuracy of a version on labelled samples: {true label: images or landmarks}."""
        req = pb.EvaluateRequest(model_id=model_id, version=version)
        for label, value in samples.items():
            s = req.samples.add(label=label)
            _fill(s, _samples(value))
        return Evaluation.from_proto(self._unary(self.stub.Evaluate, req, timeout))

    # ----- catalogue -------------------------------------------------------------------------------
    def list_models(self, timeout: float | None = None) -> list[ModelInfo]:
        resp = self._unary(self.stub.ListModels, pb.ListModelsRequest(), timeout)
        return [ModelInfo.from_proto(m) for m in resp.models]

    def list_versions(self, model_id: str = DEFAULT_MODEL, timeout: float | None = None) -> list[VersionInfo]:
        """Oldest first."""
        resp = self._unary(self.stub.ListVersions, pb.ListVersionsRequest(model_id=model_id), timeout)
        return [VersionInfo.from_proto(v) for v in resp.versions]

    def get_version(
        self, model_id: str = DEFAULT_MODEL, version: int = 0, timeout: float | None = None
    ) -> VersionInfo:
        resp = self._unary(
            self.stub.GetVersion, pb.GetVersionRequest(model_id=model_id, version=version), timeout
        )
        return VersionInfo.from_proto(resp)

    def rollback(
        self, version: int, model_id: str = DEFAULT_MODEL, note: str = "", timeout: float | None = None
    ) -> VersionInfo:
        """Make ``version`` current again (committed as a new version)."""
        req = pb.RollbackRequest(model_id=model_id, version=version, note=note)
        return VersionInfo.from_proto(self._unary(self.stub.Rollback, req, timeout))

    def get_job(self, job_id: str, model_id: str = DEFAULT_MODEL, timeout: float | None = None) -> JobInfo:
        """A job by its id (``Progress.job_id``): committed (which version) or failed (and why)."""
        req = pb.GetJobRequest(model_id=model_id, job_id=job_id)
        return JobInfo.from_proto(self._unary(self.stub.GetJob, req, timeout))

    def list_jobs(
        self, model_id: str = DEFAULT_MODEL, limit: int = 0, timeout: float | None = None
    ) -> list[JobInfo]:
        """The model's newest jobs (0: 50), newest first."""
        resp = self._unary(self.stub.ListJobs, pb.ListJobsRequest(model_id=model_id, limit=limit), timeout)
        return [JobInfo.from_proto(j) for j in resp.jobs]

    def list_classes(
        self, model_id: str = DEFAULT_MODEL, version: int = 0, timeout: float | None = None
    ) -> tuple[int, list[ClassInfo]]:
        """(version, classes) of a model version."""
        req = pb.ListClassesRequest(model_id=model_id, version=version)
        resp = self._unary(self.stub.ListClasses, req, timeout)
        return resp.model_version, [ClassInfo(c.name, c.task_index, c.exemplars) for c in resp.classes]
