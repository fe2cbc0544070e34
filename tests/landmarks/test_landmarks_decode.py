"""decode_image: formats, colour order, EXIF orientation, limits, and clear errors on bad bytes."""

from __future__ import annotations

import struct
import zlib

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from landmark_helpers import PHOTOS, encode, requires_massey

from hagil_service.common.errors import InvalidInputError
from hagil_service.landmarks import decode_image, read_image_file
from hagil_service.landmarks.decode import probe_image

RED, GREEN, BLUE = (255, 0, 0), (0, 255, 0), (0, 0, 255)


def quadrants(h: int = 40, w: int = 60) -> np.ndarray:
    """Top-left red, top-right green, bottom-left blue, bottom-right white: order and rotation visible."""
    img = np.zeros((h, w, 3), np.uint8)
    img[: h // 2, : w // 2] = RED
    img[: h // 2, w // 2 :] = GREEN
    img[h // 2 :, : w // 2] = BLUE
    img[h // 2 :, w // 2 :] = 255
    return img


def corner_colours(img: np.ndarray) -> list[tuple[int, ...]]:
    h, w = img.shape[:2]
    pts = [
        (h // 8, w // 8),
        (h // 8, w - 1 - w // 8),
        (h - 1 - h // 8, w // 8),
        (h - 1 - h // 8, w - 1 - w // 8),
    ]
    return [tuple(int(round(v / 255.0)) * 255 for v in img[r, c]) for r, c in pts]


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP", "BMP"])
def test_formats_decode_to_rgb_in_the_right_colour_order(fmt):
    img = quadrants()
    out = decode_image(encode(img, fmt, **({"quality": 95} if fmt in ("JPEG", "WEBP") else {})))
    assert out.dtype == np.uint8 and out.shape == img.shape
    assert corner_colours(out) == [RED, GREEN, BLUE, (255, 255, 255)]
    if fmt in ("PNG", "BMP"):
        np.testing.assert_array_equal(out, img)  # lossless: exact


@pytest.mark.parametrize(
    ("orientation", "shape", "corners"),
    [
        (1, (40, 60, 3), [RED, GREEN, BLUE, (255, 255, 255)]),
        (3, (40, 60, 3), [(255, 255, 255), BLUE, GREEN, RED]),  # 180 degrees
        (6, (60, 40, 3), [BLUE, RED, (255, 255, 255), GREEN]),  # 90 clockwise
        (8, (60, 40, 3), [GREEN, (255, 255, 255), RED, BLUE]),  # 90 counter-clockwise
    ],
)
def test_exif_orientation_is_applied(orientation, shape, corners):
    out = decode_image(encode(quadrants(), "JPEG", exif_orientation=orientation, quality=95))
    assert out.shape == shape
    assert corner_colours(out) == corners


def test_grey_alpha_and_16_bit_pngs_become_8_bit_rgb():
    from PIL import Image

    grey = decode_image(encode(np.full((10, 12), 77, np.uint8), "PNG"))
    assert grey.shape == (10, 12, 3) and (grey == 77).all()
    rgba = np.zeros((10, 12, 4), np.uint8)
    rgba[..., 0], rgba[..., 3] = 200, 128
    out = decode_image(encode(rgba, "PNG"))
    assert out.shape == (10, 12, 3) and (out[..., 0] == 200).all() and (out[..., 1:] == 0).all()
    import io

    buf = io.BytesIO()
    Image.fromarray(np.full((8, 8), 40000, np.uint16)).save(buf, "PNG")
    deep = decode_image(buf.getvalue())
    assert deep.dtype == np.uint8 and deep.shape == (8, 8, 3)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    w=st.integers(1, 300),
    h=st.integers(1, 300),
    fmt=st.sampled_from(["JPEG", "PNG", "WEBP", "BMP"]),
    lossless=st.booleans(),
)
def test_header_probe_agrees_with_the_decoder(w, h, fmt, lossless):
    rng = np.random.default_rng(w * 1000 + h)
    img = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    extra = {"lossless": True} if fmt == "WEBP" and lossless else {}
    if fmt == "JPEG" and lossless:
        extra = {"progressive": True}
    data = encode(img, fmt, **extra)
    _, pw, ph = probe_image(data)
    assert (pw, ph) == (w, h)
    assert decode_image(data).shape == (h, w, 3)


def test_empty_input_is_named():
    with pytest.raises(InvalidInputError, match="empty"):
        decode_image(b"")


def test_too_many_bytes_is_refused():
    data = encode(quadrants(), "PNG")
    with pytest.raises(InvalidInputError, match="too big"):
        decode_image(data, max_bytes=len(data) - 1)
    assert decode_image(data, max_bytes=len(data)).shape == (40, 60, 3)


def _png_claiming(width: int, height: int) -> bytes:
    """A tiny, valid-looking PNG whose header claims width x height (a decompression bomb's shape)."""

    def chunk(kind: bytes, body: bytes) -> bytes:
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b"")
    )


def test_too_many_pixels_is_refused_from_the_header_before_decoding():
    bomb = _png_claiming(100_000, 100_000)  # 10^10 pixels in ~60 bytes
    assert len(bomb) < 100
    with pytest.raises(InvalidInputError, match="too many pixels: 100000 x 100000"):
        decode_image(bomb)
    with pytest.raises(InvalidInputError, match="too many pixels"):
        decode_image(encode(quadrants(), "JPEG"), max_pixels=40 * 60 - 1)


@pytest.mark.parametrize(
    "data",
    [b"hello, this is text", b"GIF89a" + bytes(40), b"II*\x00" + bytes(40), b"%PDF-1.4 ...", bytes(100)],
    ids=["text", "gif", "tiff", "pdf", "zeros"],
)
def test_non_images_are_named(data):
    with pytest.raises(InvalidInputError, match="not an image in a supported format"):
        decode_image(data)


@pytest.mark.parametrize("fmt", ["JPEG", "PNG", "WEBP"])
def test_truncated_images_are_corrupt(fmt):
    data = encode(np.random.default_rng(0).integers(0, 256, (64, 64, 3), dtype=np.uint8), fmt)
    with pytest.raises(InvalidInputError, match=f"corrupt {fmt.replace('WEBP', 'WebP')} image"):
        decode_image(data[: len(data) // 2])


def test_header_only_png_is_corrupt():
    with pytest.raises(InvalidInputError, match="corrupt PNG"):
        decode_image(_png_claiming(10, 10))


@settings(max_examples=60, deadline=None)
@given(st.binary(min_size=0, max_size=400))
def test_random_bytes_only_ever_raise_invalid_input(data):
    try:
        out = decode_image(data)
    except InvalidInputError:
        return
    assert out.dtype == np.uint8 and out.ndim == 3


@requires_massey
@settings(max_examples=40, deadline=None)
@given(st.data())
def test_damaged_real_jpeg_never_crashes(data):
    jpeg = (PHOTOS / "a" / "hand1_a_bot_seg_1_cropped.jpeg").read_bytes()
    buf = bytearray(jpeg)
    for _ in range(data.draw(st.integers(1, 20))):
        buf[data.draw(st.integers(0, len(buf) - 1))] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(1, len(buf)))
    try:
        out = decode_image(bytes(buf[:cut]))
    except InvalidInputError:
        return
    assert out.shape[2] == 3


@requires_massey
def test_read_image_file_names_the_file(tmp_path):
    img = read_image_file(PHOTOS / "a" / "hand1_a_bot_seg_1_cropped.jpeg")
    assert img.shape == (200, 200, 3)
    bad = tmp_path / "x.jpg"
    bad.write_bytes(b"not really")
    with pytest.raises(InvalidInputError, match=r"x\.jpg: not an image"):
        read_image_file(bad)
    with pytest.raises(InvalidInputError, match="missing.png: cannot read"):
        read_image_file(tmp_path / "missing.png")
