"""Padding / rescaling and the mapping back to the caller's image; HandDetection and mirroring."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import (
    HandDetection,
    apply_transform,
    bbox_of,
    mirror_left_hands,
    plan_transform,
    sort_detections,
    validate_rgb_image,
)


def test_plan_pads_tight_crops_and_upscales_small_images():
    t = plan_transform(200, 200, padding=0.5, min_size=192, max_size=1920)
    assert (t.scaled_width, t.scaled_height, t.pad) == (200, 200, 100)
    assert (t.input_width, t.input_height) == (400, 400)
    small = plan_transform(100, 100, padding=0.5, min_size=192, max_size=1920)
    assert (small.scaled_width, small.scaled_height, small.pad) == (192, 192, 96)
    wide = plan_transform(4000, 3000, padding=0.25, min_size=192, max_size=1920)
    assert (wide.scaled_width, wide.scaled_height, wide.pad) == (1920, 1440, 480)
    assert plan_transform(300, 200, 0.0, 0, 0).is_identity


@settings(max_examples=200, deadline=None)
@given(
    w=st.integers(16, 3000),
    h=st.integers(16, 3000),
    padding=st.floats(0, 1),
    min_size=st.sampled_from([0, 128, 192, 256]),
    x=st.floats(-0.2, 1.2),
    y=st.floats(-0.2, 1.2),
    z=st.floats(-0.3, 0.3),
)
def test_to_original_inverts_to_input(w, h, padding, min_size, x, y, z):
    t = plan_transform(w, h, padding, min_size, 1920)
    lm = np.array([[x, y, z]], np.float32)
    np.testing.assert_allclose(t.to_original(t.to_input(lm)), lm, atol=1e-5)


@pytest.mark.parametrize(
    ("w", "h", "min_size"), [(200, 200, 192), (100, 100, 192), (160, 90, 192), (640, 480, 0)]
)
def test_a_marked_pixel_maps_back_to_where_it_was(w, h, min_size):
    """Draw a dot, transform the image, find the dot in the detector input, map it back."""
    col, row = int(w * 0.3), int(h * 0.8)
    img = np.zeros((h, w, 3), np.uint8)
    img[row, col] = 255
    t = plan_transform(w, h, 0.5, min_size, 1920)
    big = apply_transform(img, t).astype(np.float64)[..., 0]
    assert big.shape == (t.input_height, t.input_width)
    rows, cols = np.nonzero(big > big.max() * 0.5)
    weights = big[rows, cols]
    # pixel centres: normalised coordinate of pixel k's centre is (k + 0.5) / size
    u = (np.average(cols, weights=weights) + 0.5) / t.input_width
    v = (np.average(rows, weights=weights) + 0.5) / t.input_height
    back = t.to_original(np.array([[u, v, 0.0]], np.float32))[0]
    assert back[0] * w == pytest.approx(col + 0.5, abs=0.6)
    assert back[1] * h == pytest.approx(row + 0.5, abs=0.6)


def test_padding_is_a_black_border_around_the_unchanged_image():
    img = np.random.default_rng(0).integers(1, 256, (50, 80, 3), dtype=np.uint8)
    t = plan_transform(80, 50, 0.25, 0, 0)
    out = apply_transform(img, t)
    assert t.pad == 20 and out.shape == (90, 120, 3)
    np.testing.assert_array_equal(out[20:70, 20:100], img)
    assert out[:20].max() == 0 and out[:, :20].max() == 0 and out[70:].max() == 0 and out[:, 100:].max() == 0


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((10, 10, 3), np.float32), "uint8"),
        (np.zeros((10, 10), np.uint8), "H x W x 3"),
        (np.zeros((10, 10, 4), np.uint8), "H x W x 3"),
        (np.zeros((0, 10, 3), np.uint8), "empty"),
        ([[1, 2, 3]], "numpy array"),
    ],
)
def test_bad_arrays_are_named(image, message):
    with pytest.raises(InvalidInputError, match=message):
        validate_rgb_image(image)


def _hand(x0: float, handedness: str = "Right", score: float = 0.9) -> HandDetection:
    rng = np.random.default_rng(int(x0 * 100))
    lm = np.column_stack([rng.uniform(x0, x0 + 0.2, 21), rng.uniform(0.3, 0.6, 21), rng.normal(0, 0.05, 21)])
    world = rng.normal(0, 0.05, (21, 3))
    return HandDetection(lm, world, handedness, 0.95, bbox_of(lm), score)


def test_detection_is_immutable_and_validated():
    d = _hand(0.1)
    assert d.landmarks.dtype == np.float32 and d.landmarks.shape == (21, 3)
    with pytest.raises(ValueError):
        d.landmarks[0, 0] = 5.0
    with pytest.raises(InvalidInputError, match="21 x 3"):
        HandDetection(np.zeros((20, 3)), None, "", 0.0, (0, 0, 1, 1), 1.0)
    with pytest.raises(InvalidInputError, match="handedness"):
        HandDetection(np.zeros((21, 3)), None, "left", 0.0, (0, 0, 1, 1), 1.0)


def test_bbox_is_clipped_but_landmarks_are_not():
    lm = np.zeros((21, 3))
    lm[:, 0] = np.linspace(-0.1, 0.5, 21)
    lm[:, 1] = np.linspace(0.2, 1.05, 21)
    assert bbox_of(lm) == pytest.approx((0.0, 0.2, 0.5, 1.0))
    assert bbox_of(lm, clip=False) == pytest.approx((-0.1, 0.2, 0.5, 1.05))


def test_mirroring_flips_x_of_left_hands_only_and_keeps_handedness():
    left, right = _hand(0.1, "Left"), _hand(0.6, "Right")
    out = mirror_left_hands([left, right])
    assert out[1] is right
    m = out[0]
    assert m.handedness == "Left" and m.mirrored
    np.testing.assert_allclose(m.landmarks[:, 0], 1.0 - left.landmarks[:, 0], atol=1e-6)
    np.testing.assert_allclose(m.landmarks[:, 1:], left.landmarks[:, 1:])
    np.testing.assert_allclose(m.world_landmarks[:, 0], -left.world_landmarks[:, 0])
    assert m.bbox == pytest.approx(bbox_of(m.landmarks))
    assert mirror_left_hands(out)[0] is m  # already mirrored: not flipped back
    np.testing.assert_allclose(m.mirror().landmarks, left.landmarks, atol=1e-6)


def test_several_hands_are_ordered_left_to_right():
    hands = [_hand(0.7), _hand(0.1), _hand(0.4)]
    assert [round(h.bbox[0], 1) for h in sort_detections(hands)] == [0.1, 0.4, 0.7]
