"""Bounding a Predict response before it is built: hands x top_k x label bytes against the send limit.

A 2.5 MB request of 10,000 hands with ``top_k`` 100 on a model with 128-character class names asks
for a 140 MB response; building it costs CPU and memory that gRPC then throws away ("Sent message
larger than max"). The size is estimated from what the request asks for, and a request whose
answer cannot be sent is refused first, with a message that says how to ask for less.
"""

from __future__ import annotations

from collections.abc import Sequence

from hagil_service.common.errors import ResourceExhaustedError

MiB = 1024 * 1024
HAND_BYTES = 48  # input_index, label score, handedness, smoothing fields, framing
IMAGE_HAND_BYTES = 2 * 21 * 3 * 5 + 64  # landmarks and world landmarks (packed floats), bbox, scores
PER_LABEL_BYTES = 3 + 5  # a repeated string's tag and length, and its score (tag + float)


def longest_label_bytes(class_names: Sequence[str]) -> int:
    """The longest class name in UTF-8 bytes (a loaded version computes it once)."""
    return max((len(n.encode("utf-8")) for n in class_names), default=0)


def predict_response_bytes(
    hands: int, top_k: int, class_names: Sequence[str], from_images: bool, label_bytes: int | None = None
) -> int:
    """An upper estimate of the serialized PredictResponse for ``hands`` hands."""
    label = longest_label_bytes(class_names) if label_bytes is None else label_bytes
    k = min(top_k, len(class_names))
    per_hand = HAND_BYTES + (IMAGE_HAND_BYTES if from_images else 0) + (k + 1) * (label + PER_LABEL_BYTES)
    return hands * per_hand


def check_predict_response(
    hands: int,
    top_k: int,
    class_names: Sequence[str],
    send_limit: int,
    from_images: bool = False,
    label_bytes: int | None = None,
) -> None:
    """RESOURCE_EXHAUSTED, before any work, when the answer could exceed ``send_limit`` bytes
    (``label_bytes``: ``longest_label_bytes(class_names)`` when the caller has it)."""
    size = predict_response_bytes(hands, top_k, class_names, from_images, label_bytes)
    if size <= send_limit:
        return
    k = min(top_k, len(class_names))
    per_hand = max(1, size // max(1, hands))
    fits = max(0, send_limit // per_hand)
    what = f"{hands} hands" if not from_images else f"up to {hands} hands"
    raise ResourceExhaustedError(
        f"the response would be about {size / MiB:.1f} MiB ({what} x top_k {k} x class names up to "
        f"{longest_label_bytes(class_names)} bytes), over the "
        f"{send_limit / MiB:.1f} MiB send limit (limits.max_message_bytes): send at most {fits} hands "
        "per request, or ask for a smaller top_k"
    )
