"""Image messages -> RGB arrays: compressed (JPEG/PNG through OpenCV) and raw
(sensor_msgs/Image, foxglove.RawImage) in the common ROS encodings.

| encoding | read as |
|---|---|
| rgb8, bgr8, rgba8, bgra8, 8UC3 (as bgr8), 8UC4 (as bgra8) | colour |
| mono8, 8UC1, mono16, 16UC1 (the high byte: a linear scale to 8 bits) | grey -> RGB |
| bayer_rggb8, bayer_bggr8, bayer_gbrg8, bayer_grbg8 | demosaiced (OpenCV) |
| yuv422 (UYVY), yuv422_yuy2 (YUYV) | colour (OpenCV) |

Anything else, or bytes that do not fill ``step * height``, is an image that does not
decode (None): the reader skips and counts it.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from sequences.log.schema import ImageMsg, RawLayout, image_size

RGB = NDArray[np.uint8]
_CHANNELS = {
    "rgb8": (3, None),
    "bgr8": (3, cv2.COLOR_BGR2RGB),
    "8UC3": (3, cv2.COLOR_BGR2RGB),
    "rgba8": (4, cv2.COLOR_RGBA2RGB),
    "bgra8": (4, cv2.COLOR_BGRA2RGB),
    "8UC4": (4, cv2.COLOR_BGRA2RGB),
    "mono8": (1, cv2.COLOR_GRAY2RGB),
    "8UC1": (1, cv2.COLOR_GRAY2RGB),
    "bayer_rggb8": (1, cv2.COLOR_BayerRG2RGB),
    "bayer_bggr8": (1, cv2.COLOR_BayerBG2RGB),
    "bayer_gbrg8": (1, cv2.COLOR_BayerGB2RGB),
    "bayer_grbg8": (1, cv2.COLOR_BayerGR2RGB),
    "yuv422": (2, cv2.COLOR_YUV2RGB_UYVY),
    "uyvy": (2, cv2.COLOR_YUV2RGB_UYVY),
    "yuv422_yuy2": (2, cv2.COLOR_YUV2RGB_YUYV),
    "yuyv": (2, cv2.COLOR_YUV2RGB_YUYV),
}
_SIXTEEN = ("mono16", "16UC1")
RAW_ENCODINGS = (*_CHANNELS, *_SIXTEEN)


def decode_compressed(data: bytes) -> RGB | None:
    """JPEG/PNG bytes -> RGB ``[H x W x 3]`` uint8, None if they do not decode."""
    if not data:
        return None
    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None or bgr.ndim != 3:
        return None
    return np.ascontiguousarray(bgr[:, :, ::-1])


def decode_raw(data: bytes, layout: RawLayout) -> RGB | None:
    """Uncompressed bytes -> RGB ``[H x W x 3]`` uint8 (see the module docstring)."""
    w, h, step = layout.width, layout.height, layout.step
    if w <= 0 or h <= 0 or step <= 0 or len(data) < step * h:
        return None
    rows = np.frombuffer(data, np.uint8, count=step * h).reshape(h, step)
    if layout.encoding in _SIXTEEN:
        if step < 2 * w:
            return None
        dt = np.dtype(">u2" if layout.big_endian else "<u2")
        grey16 = rows[:, : 2 * w].copy().view(dt).reshape(h, w)
        grey = (grey16 >> 8).astype(np.uint8)
        return np.ascontiguousarray(cv2.cvtColor(grey, cv2.COLOR_GRAY2RGB))
    spec = _CHANNELS.get(layout.encoding)
    if spec is None:
        return None
    c, code = spec
    if step < c * w:
        return None
    px = np.ascontiguousarray(rows[:, : c * w]).reshape((h, w, c) if c > 1 else (h, w))
    rgb = px if code is None else cv2.cvtColor(px, code)
    return np.ascontiguousarray(rgb)


def decode_image(msg: ImageMsg) -> RGB | None:
    """An image message -> RGB ``[H x W x 3]`` uint8, None if it does not decode."""
    if msg.raw is not None:
        return decode_raw(msg.data, msg.raw)
    return decode_compressed(msg.data)


def image_dims(msg: ImageMsg) -> tuple[int, int] | None:
    """(width, height) without decoding: the raw layout, or the JPEG/PNG header; None if
    the image would not decode (a raw image: unknown encoding or too few bytes)."""
    r = msg.raw
    if r is None:
        return image_size(msg.data)
    if r.encoding not in RAW_ENCODINGS or r.width <= 0 or r.height <= 0:
        return None
    if r.step <= 0 or len(msg.data) < r.step * r.height:
        return None
    return r.width, r.height
