"""From Python values to request messages (images, landmarks, samples), the channel's target and
its retry policy: what every call of ``HagilClient`` shares."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import grpc
import numpy as np

from hagil_proto.hagil.v1 import gesture_service_pb2 as pb

SERVICE_NAME = "hagil.v1.GestureService"

ImageLike = bytes | str | os.PathLike[str]


RETRIED_SERVICES = (SERVICE_NAME, "grpc.health.v1.Health")


@dataclass(frozen=True)
class RetryPolicy:
    """Retry while the server says UNAVAILABLE: up to ``max_attempts`` tries in all (gRPC caps
    it at 5)."""

    max_attempts: int = 5
    initial_backoff: float = 0.2
    max_backoff: float = 3.0
    multiplier: float = 2.0
    retry_on: frozenset[grpc.StatusCode] = frozenset({grpc.StatusCode.UNAVAILABLE})

    def service_config(self) -> str:
        """The channel's ``grpc.service_config``: this policy for every method of the services."""
        method: dict[str, Any] = {"name": [{"service": s} for s in RETRIED_SERVICES]}
        if self.max_attempts > 1:
            method["retryPolicy"] = {
                "maxAttempts": self.max_attempts,
                "initialBackoff": f"{self.initial_backoff:.6f}s",
                "maxBackoff": f"{self.max_backoff:.6f}s",
                "backoffMultiplier": self.multiplier,
                "retryableStatusCodes": sorted(c.name for c in self.retry_on),
            }
        return json.dumps({"methodConfig": [method]})


NO_RETRY = RetryPolicy(max_attempts=1)


@dataclass
class Samples:
    """Samples of one class: image files or bytes, and/or landmarks (N x 21 x 2|3)."""

    images: Sequence[ImageLike] = field(default_factory=list)
    landmarks: np.ndarray | None = None


SamplesLike = Samples | np.ndarray | Sequence[ImageLike]


def _image_input(image: ImageLike, index: int) -> pb.ImageInput:
    if isinstance(image, bytes | bytearray | memoryview):
        return pb.ImageInput(data=bytes(image), name=f"#{index}")
    path = Path(image)
    return pb.ImageInput(data=path.read_bytes(), name=path.name)


def _landmark_array(landmarks: np.ndarray) -> pb.LandmarkArray:
    arr = np.asarray(landmarks, dtype=np.float32)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3 or arr.shape[1] != 21 or arr.shape[2] not in (2, 3):
        raise ValueError(f"landmarks must have shape (N, 21, 2|3) or (21, 2|3), got {np.shape(landmarks)}")
    return pb.LandmarkArray(dims=arr.shape[2], values=arr.ravel().tolist())


def _samples(value: SamplesLike) -> Samples:
    if isinstance(value, Samples):
        return value
    if isinstance(value, np.ndarray):
        return Samples(landmarks=value)
    return Samples(images=list(value))


def _set_present(message: Any, **values: Any) -> None:
    """Set the optional fields that were given (None: left unset, so the server's default applies)."""
    for name, value in values.items():
        if value is not None:
            setattr(message, name, value)


def _fill(msg: Any, samples: Samples) -> None:
    msg.images.extend(_image_input(img, i) for i, img in enumerate(samples.images))
    if samples.landmarks is not None:
        msg.landmarks.CopyFrom(_landmark_array(samples.landmarks))


REPLICAS_SERVICE_CONFIG = json.dumps(
    {"loadBalancingConfig": [{"round_robin": {}}], "healthCheckConfig": {"serviceName": SERVICE_NAME}}
)
"""For several replicas: spread calls round-robin, skipping any whose health is not SERVING (one
that is draining on SIGTERM), so a rolling restart fails no call."""


def _channel_target(target: str | Sequence[str]) -> str:
    """A list of "host:port" (or "a:1,b:2") becomes gRPC's ``ipv4:``/``ipv6:`` list; names need dns:///."""
    if isinstance(target, str):
        if "," not in target or target.startswith(("ipv4:", "ipv6:", "dns:", "unix:")):
            return target  # one address, or already a gRPC URI (dns:///, ipv4:, unix:)
        target = target.split(",")
    addresses = [a.strip() for a in target if a.strip()]
    if len(addresses) == 1:
        return addresses[0]
    if all(a.startswith("[") for a in addresses):
        return "ipv6:" + ",".join(addresses)
    hosts = [a.rsplit(":", 1)[0] for a in addresses]
    if not all(h.replace(".", "").isdigit() and h.count(".") == 3 for h in hosts):
        raise ValueError(
            f"several addresses must be IP literals ({', '.join(addresses)}); for host names use "
            "dns:///NAME:PORT (a headless Service resolves to every replica)"
        )
    return "ipv4:" + ",".join(addresses)


def _several_servers(target: str) -> bool:
    return target.startswith("dns:") or (target.startswith(("ipv4:", "ipv6:")) and "," in target)
