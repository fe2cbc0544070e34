"""The MediaPipe backend's retries: a real photo lost at the first attempt is found, a photo found at
once costs no second detector run, and the attempts are bounded and parsed from text."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from landmark_helpers import load_rgb, requires_massey

from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import load_backend

pytest.importorskip("mediapipe")

# Massey photos that the first attempt (50 % padding, upscale to 192) misses once downscaled to 64 x 64
MISSED_AT_64 = ["n/hand4_n_bot_seg_2_cropped.jpeg", "n/hand4_n_bot_seg_3_cropped.jpeg"]


def crop(rel: str, size: int):
    return cv2.resize(load_rgb(rel), (size, size), interpolation=cv2.INTER_AREA)


class CountingBackend:
    """Counts detector runs through the backend's own per-attempt method (no landmarker replaced)."""

    def __init__(self, params: dict) -> None:
        self.backend = load_backend("mediapipe", {"max_instances": 1, **params})
        self.runs = 0
        inner = self.backend._detect_once

        def counted(image, t):
            self.runs += 1
            return inner(image, t)

        self.backend._detect_once = counted

    def detect(self, image):
        self.runs = 0
        return self.backend.detect(image), self.runs


@requires_massey
def test_a_small_photo_missed_at_once_is_found_by_a_retry():
    without = CountingBackend({"retries": ""})
    with_retry = CountingBackend({})
    for rel in MISSED_AT_64:
        image = crop(rel, 64)
        hands, runs = without.detect(image)
        assert hands == [] and runs == 1
        hands, runs = with_retry.detect(image)
        assert len(hands) >= 1 and 2 <= runs <= 1 + len(with_retry.backend.params.retries)


@requires_massey
def test_a_photo_found_at_once_costs_one_detector_run_and_no_hand_costs_the_bound():
    b = CountingBackend({"retries": "0.25:192,1.0:128,1.5:256"})
    hands, runs = b.detect(crop("a/hand1_a_bot_seg_1_cropped.jpeg", 100))
    assert len(hands) >= 1 and runs == 1
    hands, runs = b.detect(load_rgb("a/hand1_a_bot_seg_1_cropped.jpeg") * 0)  # black: no hand anywhere
    assert hands == [] and runs == 4  # the first attempt and each of the three retries, no more


def test_a_large_image_without_a_hand_is_not_retried():
    b = CountingBackend({"retries": "1.5:192,1.0:192", "retry_max_side": 256})
    hands, runs = b.detect(np.zeros((256, 256, 3), np.uint8))  # small enough: every retry runs
    assert hands == [] and runs == 3
    hands, runs = b.detect(np.zeros((257, 300, 3), np.uint8))  # larger: one attempt, answered at once
    assert hands == [] and runs == 1


def test_retries_parse_from_text_and_are_bounded():
    from hagil_backends.mediapipe_backend import MAX_RETRIES, MediaPipeParams

    p = MediaPipeParams.model_validate({"retries": "0.25:192, 1:0"})
    assert [(a.padding, a.min_size) for a in p.retries] == [(0.25, 192), (1.0, 0)]
    assert MediaPipeParams.model_validate({"retries": ""}).retries == []
    with pytest.raises(ValueError, match="padding:min_size"):
        MediaPipeParams.model_validate({"retries": "0.25"})
    with pytest.raises(ValueError, match="at most 6"):
        MediaPipeParams.model_validate({"retries": ",".join(["0.5:192"] * (MAX_RETRIES + 1))})
    with pytest.raises(InvalidInputError, match="retries"):
        load_backend("mediapipe", {"retries": "3:192"})  # padding above 2
