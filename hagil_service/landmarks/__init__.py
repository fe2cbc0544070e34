"""Images -> hand landmarks: the backend interface, plugins by entry point, decoding and geometry.

The backend interface, its result type, the geometry and the instance pool (``backend``, ``types``,
``geometry``, ``pool``) live in the small ``hagil_landmarks`` package, shared with the stand-alone
client; the modules of those names here are the very same modules. Decoding, extraction and the
plugin registry are the service's own.
"""

from hagil_service.landmarks.backend import BackendParams, LandmarkBackend
from hagil_service.landmarks.decode import (
    DEFAULT_MAX_BYTES,
    DEFAULT_MAX_PIXELS,
    decode_image,
    read_image_file,
)
from hagil_service.landmarks.geometry import (
    InputTransform,
    apply_transform,
    plan_transform,
    validate_rgb_image,
)
from hagil_service.landmarks.pool import InstancePool
from hagil_service.landmarks.registry import (
    BACKEND_GROUP,
    available_backends,
    backend_class,
    backend_params,
    load_backend,
)
from hagil_service.landmarks.types import HandDetection, bbox_of, mirror_left_hands, sort_detections

__all__ = [
    "BACKEND_GROUP",
    "DEFAULT_MAX_BYTES",
    "DEFAULT_MAX_PIXELS",
    "BackendParams",
    "HandDetection",
    "InputTransform",
    "InstancePool",
    "LandmarkBackend",
    "apply_transform",
    "available_backends",
    "backend_class",
    "backend_params",
    "bbox_of",
    "decode_image",
    "load_backend",
    "mirror_left_hands",
    "plan_transform",
    "read_image_file",
    "sort_detections",
    "validate_rgb_image",
]
