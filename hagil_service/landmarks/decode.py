"""Image bytes -> RGB uint8 array, with limits checked before any pixel is decoded.

The width and height are read from the file header first, so a small file that would decode to a
huge bitmap (a "decompression bomb") is refused without allocating it. Decoding itself is OpenCV's
(``IMREAD_COLOR_RGB``: colour order RGB, EXIF orientation applied, grey and 16-bit images brought
to 8-bit RGB, alpha dropped).
"""

from __future__ import annotations

import struct
from pathlib import Path

import cv2
import numpy as np

from hagil_service.common.errors import InvalidInputError

DEFAULT_MAX_BYTES = 32 * 1024 * 1024
DEFAULT_MAX_PIXELS = 50_000_000  # a 48-megapixel phone photo still fits
SUPPORTED_FORMATS = ("JPEG", "PNG", "WebP", "BMP")
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".webp", ".bmp")

# JPEG start-of-frame markers (baseline, progressive, lossless, arithmetic); C4, C8, CC are not SOFs.
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_JPEG_STANDALONE = {0x01, *range(0xD0, 0xD9)}


def sniff_format(data: bytes) -> str | None:
    """The image format named by the magic bytes, or None when it is none we accept."""
    if data[:3] == b"\xff\xd8\xff":
        return "JPEG"
    if data[:8] == b"\x89PNG\r\n\x1a\n":
        return "PNG"
    if data[:4] == b"RIFF" and data[8:12] == b"WEBP":
        return "WebP"
    if data[:2] == b"BM":
        return "BMP"
    return None


def _jpeg_size(data: bytes) -> tuple[int, int]:
    i, n = 2, len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            raise InvalidInputError("corrupt JPEG image: bad marker in header")
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in _JPEG_STANDALONE:
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image / start of scan before any frame header
            break
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > n:
                break
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return width, height
        i += 2 + length
    raise InvalidInputError("corrupt JPEG image: no frame header (truncated?)")


def _png_size(data: bytes) -> tuple[int, int]:
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise InvalidInputError("corrupt PNG image: missing IHDR header")
    width, height = struct.unpack(">II", data[16:24])
    return width, height


def _webp_size(data: bytes) -> tuple[int, int]:
    chunk = data[12:16]
    if chunk == b"VP8 " and len(data) >= 30 and data[23:26] == b"\x9d\x01\x2a":
        w, h = struct.unpack("<HH", data[26:30])
        return w & 0x3FFF, h & 0x3FFF
    if chunk == b"VP8L" and len(data) >= 25 and data[20] == 0x2F:
        bits = int.from_bytes(data[21:25], "little")
        return (bits & 0x3FFF) + 1, ((bits >> 14) & 0x3FFF) + 1
    if chunk == b"VP8X" and len(data) >= 30:
        return int.from_bytes(data[24:27], "little") + 1, int.from_bytes(data[27:30], "little") + 1
    raise InvalidInputError("corrupt WebP image: unknown or truncated header")


def _bmp_size(data: bytes) -> tuple[int, int]:
    if len(data) < 26:
        raise InvalidInputError("corrupt BMP image: truncated header")
    (header_size,) = struct.unpack("<I", data[14:18])
    if header_size == 12:  # OS/2 BITMAPCOREHEADER
        w, h = struct.unpack("<HH", data[18:22])
        return w, h
    w, h = struct.unpack("<ii", data[18:26])
    return abs(w), abs(h)  # negative height = top-down rows


_SIZE_READERS = {"JPEG": _jpeg_size, "PNG": _png_size, "WebP": _webp_size, "BMP": _bmp_size}


def probe_image(data: bytes) -> tuple[str, int, int]:
    """(format, width, height) from the header alone, as stored (before EXIF rotation)."""
    fmt = sniff_format(data)
    if fmt is None:
        raise InvalidInputError(f"not an image in a supported format ({', '.join(SUPPORTED_FORMATS)})")
    width, height = _SIZE_READERS[fmt](data)
    if width <= 0 or height <= 0:
        raise InvalidInputError(f"corrupt {fmt} image: header says {width} x {height} pixels")
    return fmt, width, height


def decode_image(
    data: bytes | bytearray | memoryview,
    max_bytes: int = DEFAULT_MAX_BYTES,
    max_pixels: int = DEFAULT_MAX_PIXELS,
) -> np.ndarray:
    """Decode JPEG / PNG / WebP / BMP bytes to an RGB uint8 H x W x 3 array (EXIF orientation applied).

    Raises InvalidInputError naming the problem: empty input, more than ``max_bytes``, not an image,
    more than ``max_pixels``, or bytes that do not decode.
    """
    buf = bytes(data)
    if not buf:
        raise InvalidInputError("image is empty (0 bytes)")
    if len(buf) > max_bytes:
        raise InvalidInputError(f"image is too big: {len(buf)} bytes, the limit is {max_bytes}")
    fmt, width, height = probe_image(buf)
    if width * height > max_pixels:
        raise InvalidInputError(
            f"image has too many pixels: {width} x {height} = {width * height}, the limit is {max_pixels}"
        )
    try:
        image = cv2.imdecode(np.frombuffer(buf, dtype=np.uint8), cv2.IMREAD_COLOR_RGB)
    except cv2.error as exc:  # OpenCV raises for some malformed headers instead of returning None
        raise InvalidInputError(f"corrupt {fmt} image: {exc.msg.strip() or 'cannot be decoded'}") from None
    if image is None or image.ndim != 3 or image.shape[2] != 3 or image.size == 0:
        raise InvalidInputError(f"corrupt {fmt} image: cannot be decoded (truncated or damaged data)")
    return image


def read_image_file(
    path: str | Path, max_bytes: int = DEFAULT_MAX_BYTES, max_pixels: int = DEFAULT_MAX_PIXELS
) -> np.ndarray:
    """decode_image on a file's bytes; the file name is put in front of any error."""
    p = Path(path)
    try:
        size = p.stat().st_size
        if size > max_bytes:
            raise InvalidInputError(f"image is too big: {size} bytes, the limit is {max_bytes}")
        return decode_image(p.read_bytes(), max_bytes=max_bytes, max_pixels=max_pixels)
    except InvalidInputError as exc:
        raise InvalidInputError(f"{p}: {exc}") from None
    except OSError as exc:
        raise InvalidInputError(f"{p}: cannot read: {exc.strerror or exc}") from None
