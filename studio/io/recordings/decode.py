"""Decoding ROS image messages: raw ``sensor_msgs/Image`` (rgb8, bgr8, rgba8, bgra8, mono8, yuv422, 16UC1/mono16,
32FC1), ``sensor_msgs/CompressedImage`` (JPEG/PNG colour, ``compressedDepth`` PNG depth) and the intrinsics of
``sensor_msgs/CameraInfo``. Colour comes out as RGB uint8 (H, W, 3); depth as uint16 depth units (H, W), 0 = no
reading (32FC1 metres become millimetres)."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"

#: Raw Image encodings (lower case) -> (dtype, channels, kind). kind: "color", "gray" or "depth".
_LAYOUT: dict[str, tuple[type, int, str]] = {
    "rgb8": (np.uint8, 3, "color"),
    "bgr8": (np.uint8, 3, "color"),
    "8uc3": (np.uint8, 3, "color"),  # OpenCV convention: BGR
    "rgba8": (np.uint8, 4, "color"),
    "bgra8": (np.uint8, 4, "color"),
    "8uc4": (np.uint8, 4, "color"),  # BGRA
    "yuv422": (np.uint8, 2, "color"),  # UYVY
    "uyvy": (np.uint8, 2, "color"),
    "yuv422_yuy2": (np.uint8, 2, "color"),
    "yuyv": (np.uint8, 2, "color"),
    "mono8": (np.uint8, 1, "gray"),
    "8uc1": (np.uint8, 1, "gray"),
    "16uc1": (np.uint16, 1, "depth"),
    "mono16": (np.uint16, 1, "depth"),
    "32fc1": (np.float32, 1, "depth"),
}
_TO_RGB: dict[str, int | None] = {
    "rgb8": None,
    "bgr8": cv2.COLOR_BGR2RGB,
    "8uc3": cv2.COLOR_BGR2RGB,
    "rgba8": cv2.COLOR_RGBA2RGB,
    "bgra8": cv2.COLOR_BGRA2RGB,
    "8uc4": cv2.COLOR_BGRA2RGB,
    "yuv422": cv2.COLOR_YUV2RGB_UYVY,
    "uyvy": cv2.COLOR_YUV2RGB_UYVY,
    "yuv422_yuy2": cv2.COLOR_YUV2RGB_YUY2,
    "yuyv": cv2.COLOR_YUV2RGB_YUY2,
    "mono8": cv2.COLOR_GRAY2RGB,
    "8uc1": cv2.COLOR_GRAY2RGB,
}
COLOR_SUPPORTED = "rgb8, bgr8, rgba8, bgra8, mono8, yuv422 or CompressedImage jpeg/png"
SUPPORTED = "rgb8, bgr8, rgba8, bgra8, mono8, yuv422, 16UC1, mono16, 32FC1, CompressedImage (jpeg/png, compressedDepth png)"
_OPENCV_MODELS = {"plumb_bob", "rational_polynomial"}


def _image_array(msg: Any) -> np.ndarray:
    """Pixels of a raw ``sensor_msgs/Image`` as (H, W, C) in the encoding's dtype, native byte order."""
    enc = msg.encoding.lower()
    if enc not in _LAYOUT:
        raise ValueError(f"encoding {msg.encoding!r} is not supported (supported: {SUPPORTED})")
    dtype, channels, _ = _LAYOUT[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    itemsize = np.dtype(dtype).itemsize
    row = w * channels * itemsize
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    if h <= 0 or w <= 0 or step < row or data.size < h * step - (step - row):
        raise ValueError(f"image data holds {data.size} bytes, {h}x{w} {msg.encoding} with step {step} needs {h * step}")
    if data.size < h * step:  # last row without its padding
        data = np.concatenate([data, np.zeros(h * step - data.size, np.uint8)])
    rows = np.ascontiguousarray(data[: h * step].reshape(h, step)[:, :row])
    dt = np.dtype(dtype).newbyteorder(">" if msg.is_bigendian else "<")
    return rows.view(dt).astype(dtype, copy=False).reshape(h, w, channels)


def image_to_rgb(msg: Any) -> np.ndarray:
    """Colour (or grey) ``sensor_msgs/Image`` -> RGB uint8 (H, W, 3)."""
    enc = msg.encoding.lower()
    if enc not in _TO_RGB:
        raise ValueError(f"encoding {msg.encoding!r} is not a colour encoding (use rgb8, bgr8, mono8, ...)")
    a = _image_array(msg)
    code = _TO_RGB[enc]
    if code is None:
        return np.ascontiguousarray(a)
    src = a[..., 0] if a.shape[2] == 1 else a
    return np.ascontiguousarray(cv2.cvtColor(src, code))


def compressed_to_rgb(msg: Any) -> np.ndarray:
    """JPEG/PNG ``sensor_msgs/CompressedImage`` -> RGB uint8 (H, W, 3)."""
    buf = np.frombuffer(bytes(msg.data), np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_COLOR) if buf.size else None
    if img is None:
        raise ValueError(f"compressed image ({msg.format!r}, {buf.size} bytes) cannot be decoded")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def metres_to_mm(depth_m: np.ndarray) -> tuple[np.ndarray, int]:
    """float depth in metres (NaN/inf/<= 0 = no reading) -> (uint16 millimetres with 0 = no reading,
    number of pixels beyond 65.535 m that were set to 0)."""
    m = np.asarray(depth_m, dtype=np.float64)
    valid = np.isfinite(m) & (m > 0)
    mm = np.zeros(m.shape, np.float64)
    mm[valid] = np.rint(m[valid] * 1000.0)
    over = mm > 65535
    mm[over] = 0
    return mm.astype(np.uint16), int(np.count_nonzero(over))


def image_to_depth(msg: Any) -> tuple[np.ndarray, int]:
    """Depth ``sensor_msgs/Image`` -> (uint16 (H, W) depth units, pixels lost to the uint16 range).

    16UC1 / mono16: units as recorded (normally mm). 32FC1: metres -> mm.
    """
    enc = msg.encoding.lower()
    if enc not in ("16uc1", "mono16", "32fc1"):
        raise ValueError(f"encoding {msg.encoding!r} is not a depth encoding (use 16UC1 or 32FC1)")
    a = _image_array(msg)[..., 0]
    if enc == "32fc1":
        return metres_to_mm(a)
    return np.ascontiguousarray(a, dtype=np.uint16), 0


def compressed_depth_to_depth(msg: Any) -> tuple[np.ndarray, int]:
    """image_transport ``compressedDepth`` (PNG) ``CompressedImage`` -> (uint16 (H, W) mm, pixels lost).

    The payload is a 12-byte header (int32 format, float32 depthQuantA, depthQuantB) and a PNG. 16UC1:
    the PNG holds mm. 32FC1: the PNG holds quantised inverse depth, metres = A / (v - B), v = 0 missing.
    """
    raw = bytes(msg.data)
    start = raw.find(b"\x89PNG")
    if start < 0:
        raise ValueError(f"compressedDepth payload ({msg.format!r}) is not PNG (RVL is not supported)")
    img = cv2.imdecode(np.frombuffer(raw[start:], np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim != 2 or img.dtype != np.uint16:
        raise ValueError(f"compressedDepth PNG ({msg.format!r}) cannot be decoded as 16-bit depth")
    if msg.format.lower().startswith("32fc1"):
        if start < 12:
            raise ValueError("compressedDepth 32FC1 payload has no quantisation header")
        qa, qb = np.frombuffer(raw[start - 8:start], "<f4")
        v = img.astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            m = np.where(img > 0, qa / (v - qb), np.nan)
        return metres_to_mm(m)
    return img, 0


def _compressed_kind(fmt: str) -> str:
    """CompressedImage format string -> "depth" (compressedDepth) or "color"."""
    return "depth" if "compresseddepth" in fmt.lower().replace(" ", "") else "color"


def decode_color(msg: Any, msgtype: str) -> np.ndarray:
    """Any supported colour message -> RGB uint8 (H, W, 3)."""
    return compressed_to_rgb(msg) if msgtype == COMPRESSED else image_to_rgb(msg)


def decode_depth(msg: Any, msgtype: str) -> tuple[np.ndarray, int]:
    """Any supported depth message -> (uint16 (H, W) depth units, pixels lost to the uint16 range)."""
    return compressed_depth_to_depth(msg) if msgtype == COMPRESSED else image_to_depth(msg)


def intrinsics(info: Any) -> tuple[np.ndarray, list[float] | None, str | None]:
    """``sensor_msgs/CameraInfo`` -> (K 3x3 in pixels, OpenCV distortion k1 k2 p1 p2 [k3 ...] or None, note).

    Works with ROS 2 (``k``, ``d``) and ROS 1 (``K``, ``D``) field names. K is all zeros when unset.
    Distortion is copied only for OpenCV's models (plumb_bob, rational_polynomial) and when non-zero;
    ``note`` says when a non-zero distortion of another model was left out.
    """
    k = getattr(info, "k", getattr(info, "K", None))
    d = getattr(info, "d", getattr(info, "D", None))
    K = np.asarray(k, dtype=float).reshape(3, 3) if k is not None and np.size(k) == 9 else np.zeros((3, 3))
    model = str(getattr(info, "distortion_model", "") or "")
    dist = [float(x) for x in np.asarray(d if d is not None else [], dtype=float).ravel()]
    if not any(dist):
        return K, None, None
    if model.lower() not in _OPENCV_MODELS:
        return K, None, f"camera info distortion model {model!r} is not OpenCV's; distortion was not copied"
    return K, dist, None


