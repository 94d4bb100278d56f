"""JPEG helpers: header parsing without decoding, and decoding at full, resized or reduced size.

OpenCV decodes to BGR. ``decode_reduced`` uses libjpeg's DCT scaling (``IMREAD_REDUCED_COLOR_2/4/8``),
which is several times faster than a full decode followed by a resize.
"""

from __future__ import annotations

import struct
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:  # OpenCV itself is imported on first use
    from cv2.typing import MatLike

JPEG_SOI = b"\xff\xd8"
JPEG_EOI = b"\xff\xd9"
_SOF_MARKERS = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}
_REDUCED_FLAGS = {2: "IMREAD_REDUCED_COLOR_2", 4: "IMREAD_REDUCED_COLOR_4", 8: "IMREAD_REDUCED_COLOR_8"}
_INTERPOLATION_FLAGS = {
    "area": "INTER_AREA",
    "linear": "INTER_LINEAR",
    "nearest": "INTER_NEAREST",
    "cubic": "INTER_CUBIC",
}


def __getattr__(name: str) -> Any:
    # OpenCV is imported on first use: reading JPEG headers (bag conversion) does not need its memory
    if name == "INTERPOLATIONS":
        import cv2

        return {key: getattr(cv2, flag) for key, flag in _INTERPOLATION_FLAGS.items()}
    raise AttributeError(name)


def is_jpeg(data: bytes) -> bool:
    return len(data) > 4 and data[:2] == JPEG_SOI


def jpeg_size(data: bytes) -> tuple[int, int] | None:
    """(width, height) read from the SOF segment, or None when ``data`` is not a readable JPEG."""
    if not is_jpeg(data):
        return None
    i = 2
    n = len(data)
    while i + 4 <= n:
        if data[i] != 0xFF:
            return None
        marker = data[i + 1]
        if marker == 0xFF:
            i += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        (length,) = struct.unpack(">H", data[i + 2 : i + 4])
        if marker in _SOF_MARKERS:
            if i + 9 > n:
                return None
            height, width = struct.unpack(">HH", data[i + 5 : i + 9])
            return int(width), int(height)
        if marker == 0xDA:
            return None
        i += 2 + length
    return None


def as_bgr8(img: MatLike) -> NDArray[np.uint8]:
    """An OpenCV result typed as the 8-bit image it is; the same array when it is one (no copy).

    OpenCV's stubs type every result as an array of any integer or float dtype; decodes with
    ``IMREAD_COLOR`` and resizes of 8-bit images are 8-bit.
    """
    return np.asarray(img, dtype=np.uint8)


def decode(data: bytes) -> NDArray[np.uint8]:
    """Full-size BGR uint8 image. Raises ValueError when the bytes do not decode."""
    import cv2

    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError("image bytes do not decode")
    return as_bgr8(img)


def decode_reduced(data: bytes, factor: int) -> NDArray[np.uint8]:
    """BGR image decoded at 1/``factor`` of its size (``factor`` in 1, 2, 4, 8) by libjpeg's scaling."""
    if factor == 1:
        return decode(data)
    import cv2

    flag = _REDUCED_FLAGS.get(factor)
    if flag is None:
        raise ValueError(f"reduced decode factor must be 1, 2, 4 or 8, not {factor}")
    img = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), getattr(cv2, flag))
    if img is None:
        raise ValueError("image bytes do not decode")
    return as_bgr8(img)


def best_reduction(src_size: tuple[int, int], dst_size: tuple[int, int]) -> int:
    """Largest libjpeg reduction factor that keeps the decoded image at least ``dst_size`` (w, h)."""
    sw, sh = src_size
    dw, dh = dst_size
    for factor in (8, 4, 2):
        if sw // factor >= dw and sh // factor >= dh:
            return factor
    return 1


def decode_resized(
    data: bytes,
    size: tuple[int, int],
    interpolation: str = "area",
    reduced: bool = False,
    src_size: tuple[int, int] | None = None,
) -> NDArray[np.uint8]:
    """BGR image resized to ``size`` (width, height) with the named interpolation.

    With ``reduced`` the JPEG is first decoded at the largest libjpeg reduction that still covers ``size``
    (faster; results differ slightly from a full decode, so callers that must match a reference check it).
    """
    import cv2

    flag = getattr(cv2, _INTERPOLATION_FLAGS[interpolation])
    if reduced:
        src = src_size or jpeg_size(data)
        factor = best_reduction(src, size) if src else 1
        img = decode_reduced(data, factor)
    else:
        img = decode(data)
    if (img.shape[1], img.shape[0]) != tuple(size):
        img = as_bgr8(cv2.resize(img, tuple(size), interpolation=flag))
    return img


def encode_jpeg(image_bgr: NDArray[np.uint8], quality: int = 90) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", image_bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()
