"""Convert ROS recordings (ROS 1 ``.bag``, ROS 2 bag folders, plain ``.mcap`` files) into bundles.

Reads ``sensor_msgs/msg/Image`` (rgb8, bgr8, rgba8, bgra8, mono8, yuv422, 16UC1/mono16, 32FC1),
``sensor_msgs/msg/CompressedImage`` (JPEG/PNG colour, ``compressedDepth`` PNG depth) and
``sensor_msgs/msg/CameraInfo`` with :class:`rosbags.highlevel.AnyReader`, then writes a bundle
(see :mod:`studio.io.bundle`) with :class:`BundleWriter`:

* colour -> ``color/000000.png`` RGB, lossless;
* depth -> ``depth/000000.png`` uint16. 16UC1 / mono16 are kept as stored (millimetres,
  ``depth_scale`` 0.001 m per unit, or the RealSense ``Depth_Units`` option when the bag has one);
  32FC1 (metres, NaN = no reading) becomes millimetres, 0 = no reading;
* ``K`` from the CameraInfo ``k`` field (3x3, pixels), ``distortion`` from ``d`` for the OpenCV
  models (plumb_bob, rational_polynomial);
* ``fps`` from the median spacing of the colour header timestamps.

Each colour frame is paired with the depth frame whose header timestamp is nearest (one-to-one);
colour frames without a depth frame within ``max_pair_dt`` are dropped and counted. Depth must
already be aligned to the colour camera (same size, same pixels): this module does not register
depth to colour.

Timestamps are integers in nanoseconds internally; ``max_pair_dt`` is in seconds.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from studio.errors import RecordingError, SettingsError
from studio.io.bundle import BundleMeta, BundleWriter
from studio.transforms import is_rigid, look_at

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
FLOAT32 = "std_msgs/msg/Float32"

#: Default ``T_world_camera`` (camera optical frame -> world, z up, metres) when the recording does not
#: say where the camera was: 0.6 m above the table plane (world z = 0) and 0.6 m behind the world
#: origin, pitched 45 degrees down, looking at the origin. A guess so that "up" is roughly right;
#: set the real extrinsics in meta.json or in the studio.
DEFAULT_T_WORLD_CAMERA: np.ndarray = look_at(np.array([0.0, -0.6, 0.6]), np.array([0.0, 0.0, 0.0]))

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
def _repair_hint(src: Path) -> str:
    """How to repair an interrupted recording of ``src``'s kind."""
    if src.suffix.lower() == ".bag":
        return "if the recording was interrupted, reindex it with 'rosbag reindex' (ROS 1)"
    if src.suffix.lower() == ".mcap":
        return "if the recording was interrupted, repair it with 'mcap recover'"
    return "if the recording was interrupted, run 'ros2 bag reindex' on the folder"


@dataclass
class ImportReport:
    """What :func:`import_recording` wrote.

    path: the bundle folder. frames: frames written. messages: human-readable lines saying which topics
    were chosen and why, how frames were paired and dropped, and what was assumed.
    """

    path: Path
    frames: int
    messages: list[str]
    color_topic: str = ""
    depth_topic: str | None = None
    info_topic: str = ""
    fps: float = 0.0
    dropped: int = 0


@dataclass(frozen=True)
class Stream:
    """One image or CameraInfo topic, described by its first message.

    kind: "color", "gray", "depth", "info" or "unsupported". encoding: Image encoding or CompressedImage
    format. width/height: pixels (0 when unknown). count: messages on the topic.
    """

    topic: str
    msgtype: str
    kind: str
    encoding: str
    width: int
    height: int
    frame_id: str
    count: int
    connections: tuple = field(default=(), compare=False, repr=False)
    first: Any = field(default=None, compare=False, repr=False)

    def describe(self) -> str:
        """``/topic (rgb8, 640x480, 300 msgs)``."""
        what = "CameraInfo" if self.kind == "info" else (self.encoding or "?")
        if self.msgtype == COMPRESSED:
            what = f"compressed {what}"
        size = f", {self.width}x{self.height}" if self.width else ""
        return f"{self.topic} ({what}{size}, {self.count} msgs)"


@dataclass(frozen=True)
class TopicChoice:
    """The topics to convert and the reasons, one line each."""

    color: Stream
    depth: Stream | None
    info: Stream
    messages: tuple[str, ...]


# --------------------------------------------------------------------------------------------------
# pure helpers: times, pairing, decoding, intrinsics
# --------------------------------------------------------------------------------------------------

def stamp_ns(header: Any) -> int:
    """A ``std_msgs/Header`` stamp as integer nanoseconds (0 when the driver left it unset)."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def estimate_fps(times_ns: Sequence[int] | np.ndarray) -> float | None:
    """Frames per second (rounded to 0.001) from the median spacing of distinct ``times_ns``; None if fewer than 2."""
    t = np.unique(np.asarray(times_ns, dtype=np.int64))
    if t.size < 2:
        return None
    step = float(np.median(np.diff(t)))
    return round(1e9 / step, 3) if step > 0 else None


def pair_frames(color_ns: np.ndarray, depth_ns: np.ndarray, max_dt_ns: int) -> list[tuple[int, int]]:
    """Pair colour frames with depth frames by nearest timestamp, one-to-one.

    ``color_ns``/``depth_ns``: timestamps (ns) in message order. A depth frame goes to the colour frame
    nearest to it; colour frames whose nearest depth frame is further than ``max_dt_ns`` away, or was
    taken by a nearer colour frame, get none. Returns (colour index, depth index) sorted by colour time.
    """
    c = np.asarray(color_ns, dtype=np.int64)
    d = np.asarray(depth_ns, dtype=np.int64)
    if c.size == 0 or d.size == 0:
        return []
    d_order = np.argsort(d, kind="stable")
    ds = d[d_order]
    pos = np.searchsorted(ds, c)
    lo = np.clip(pos - 1, 0, ds.size - 1)
    hi = np.clip(pos, 0, ds.size - 1)
    nearest = np.where(np.abs(c - ds[lo]) <= np.abs(ds[hi] - c), lo, hi)
    gap = np.abs(c - ds[nearest])
    best: dict[int, int] = {}
    for ci in np.flatnonzero(gap <= max_dt_ns):
        j = int(nearest[ci])
        if j not in best or gap[ci] < gap[best[j]]:
            best[j] = int(ci)
    pairs = [(ci, int(d_order[j])) for j, ci in best.items()]
    pairs.sort(key=lambda p: (c[p[0]], p[0]))
    return pairs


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


def _namespace_score(a: str, b: str) -> int:
    """Number of leading path segments the namespaces (parent paths) of topics ``a`` and ``b`` share."""
    pa = [s for s in a.split("/") if s][:-1]
    pb = [s for s in b.split("/") if s][:-1]
    n = 0
    for x, y in zip(pa, pb):
        if x != y:
            break
        n += 1
    return n


def _narrow(cands: list[Stream], tests: Sequence[tuple[str, Callable[[Stream], bool]]]) -> tuple[list[Stream], str]:
    """Apply tie-breakers in order while several candidates remain; keep a test only if it leaves >= 1."""
    why = ""
    for reason, ok in tests:
        if len(cands) <= 1:
            break
        kept = [s for s in cands if ok(s)]
        if kept and len(kept) < len(cands):
            cands, why = kept, reason
    return cands, why


def _listing(streams: Sequence[Stream]) -> str:
    return ", ".join(s.describe() for s in streams)


def choose_topics(streams: dict[str, Stream], color_topic: str | None = None, depth_topic: str | None = None,
                  info_topic: str | None = None) -> TopicChoice:
    """Choose the colour, depth and CameraInfo topics; explicit topics win, otherwise only unambiguous picks.

    Colour: colour-encoded or compressed topics, else mono8. Depth: 16UC1/mono16/32FC1/compressedDepth,
    narrowed to the colour size, then the colour frame_id, then names containing "aligned".
    CameraInfo: narrowed to the colour namespace, frame_id and size. Raises :class:`RecordingError`
    naming the candidates and the flag when a choice is ambiguous or impossible.
    """
    msgs: list[str] = []
    images = [s for s in streams.values() if s.kind in ("color", "gray", "depth", "unsupported")]
    infos = [s for s in streams.values() if s.kind == "info"]

    def given(topic: str, flag: str, kinds: tuple[str, ...], what: str) -> Stream:
        s = streams.get(topic)
        if s is None:
            have = _listing(images + infos) or "none"
            raise RecordingError(f"{flag} {topic}: no such image or CameraInfo topic in the recording; topics: {have}")
        if s.kind not in kinds:
            raise RecordingError(f"{flag} {topic}: is {s.describe()}, not {what} (supported: {SUPPORTED})")
        return s

    # colour
    if color_topic is not None:
        color = given(color_topic, "--color-topic", ("color", "gray"), "a colour image topic")
        msgs.append(f"colour topic: {color.describe()} (given)")
    else:
        cands = [s for s in images if s.kind == "color"] or [s for s in images if s.kind == "gray"]
        if not cands:
            others = _listing(images) or "none"
            raise RecordingError(
                f"no colour image topic ({COLOR_SUPPORTED}) in the recording; image topics: {others}"
            )
        raw_topics = {s.topic for s in cands if s.msgtype == IMAGE}
        dedup = [s for s in cands if not (s.msgtype == COMPRESSED and s.topic.rsplit("/", 1)[0] in raw_topics)]
        reason = "the only colour image topic"
        if len(dedup) < len(cands):
            cands, reason = dedup, "the raw stream, not its compressed copy"
        if len(cands) > 1:
            raise RecordingError(
                f"several colour image topics: {_listing(cands)}; choose one with --color-topic TOPIC"
            )
        color = cands[0]
        if color.kind == "gray":
            reason = "the only image topic, greyscale (written as grey RGB)"
        msgs.append(f"colour topic: {color.describe()}, chosen automatically ({reason})")

    # depth
    depth: Stream | None
    if depth_topic is not None:
        depth = given(depth_topic, "--depth-topic", ("depth",), "a depth image topic (16UC1 or 32FC1)")
        if depth.topic == color.topic:
            raise RecordingError(f"--depth-topic {depth.topic} is the colour topic too; give a depth topic")
        msgs.append(f"depth topic: {depth.describe()} (given)")
    else:
        cands = [s for s in images if s.kind == "depth"]
        if not cands:
            depth = None
            msgs.append("no depth topic (16UC1/32FC1) in the recording: writing a colour-only bundle "
                        "(the studio will not be able to measure 3D positions from it)")
        else:
            cands, why = _narrow(cands, [
                ("the same size as the colour images", lambda s: (s.width, s.height) == (color.width, color.height)),
                ("the colour frame_id", lambda s: bool(color.frame_id) and s.frame_id == color.frame_id),
                ("aligned to colour", lambda s: "aligned" in s.topic.lower()),
            ])
            if len(cands) > 1:
                raise RecordingError(
                    f"several depth image topics: {_listing(cands)}; choose one with --depth-topic TOPIC"
                )
            depth = cands[0]
            reason = f"the only depth topic with {why}" if why else "the only depth image topic"
            msgs.append(f"depth topic: {depth.describe()}, chosen automatically ({reason})")

    # camera info
    if info_topic is not None:
        info = given(info_topic, "--info-topic", ("info",), "a sensor_msgs/CameraInfo topic")
        msgs.append(f"camera info topic: {info.describe()} (given)")
    else:
        if not infos:
            raise RecordingError(
                "no sensor_msgs/CameraInfo topic in the recording, so the colour intrinsics K are unknown; "
                "record the camera_info topic with the images (e.g. /camera/color/camera_info), or write "
                "the bundle's meta.json by hand with K from the camera's calibration"
            )
        best = max(_namespace_score(s.topic, color.topic) for s in infos)
        cands, why = _narrow(infos, [
            ("in the colour topic's namespace", lambda s: _namespace_score(s.topic, color.topic) == best),
            ("with the colour frame_id", lambda s: bool(color.frame_id) and s.frame_id == color.frame_id),
            ("with the colour image size", lambda s: (s.width, s.height) == (color.width, color.height)),
        ])
        if len(cands) > 1:
            raise RecordingError(
                f"several CameraInfo topics could describe the colour camera {color.topic}: {_listing(cands)}; "
                "choose one with --info-topic TOPIC"
            )
        info = cands[0]
        reason = f"the CameraInfo topic {why}" if why else "the only CameraInfo topic"
        msgs.append(f"camera info topic: {info.describe()}, chosen automatically ({reason})")
    return TopicChoice(color, depth, info, tuple(msgs))


# --------------------------------------------------------------------------------------------------
# reading
# --------------------------------------------------------------------------------------------------

def _source(recording: str | Path) -> Path:
    """Check that ``recording`` looks like a ROS 1 bag, ROS 2 bag folder or MCAP/db3 file; return the path to open."""
    p = Path(recording).expanduser()
    if not p.exists():
        raise RecordingError(f"{p}: no such file or folder; give a .bag file, a ROS 2 bag folder or a .mcap file")
    if p.is_file() and p.name == "metadata.yaml":
        p = p.parent
    if p.is_dir():
        if (p / "metadata.yaml").is_file():
            return p
        inside = sorted(x.name for x in p.iterdir() if x.suffix in (".mcap", ".db3", ".bag"))
        hint = f"; it holds {', '.join(inside)}: pass that file directly" if inside else ""
        raise RecordingError(f"{p}: a folder without metadata.yaml is not a ROS 2 bag{hint} (or run 'ros2 bag reindex')")
    with p.open("rb") as f:
        head = f.read(16)
    suffix = p.suffix.lower()
    if suffix == ".bag" or head.startswith(b"#ROSBAG"):
        if head.startswith(b"#ROSBAG V1.2"):
            raise RecordingError(f"{p}: ROS bag format 1.2 is too old; migrate it with 'rosbag fix' (ROS 1)")
        if not head.startswith(b"#ROSBAG V2.0"):
            raise RecordingError(f"{p}: not a ROS 1 bag (no '#ROSBAG V2.0' header); the file is corrupt or of another kind")
        if suffix != ".bag":
            raise RecordingError(f"{p}: is a ROS 1 bag; rename it to end in .bag")
        return p
    if suffix == ".mcap" or head.startswith(b"\x89MCAP"):
        if not head.startswith(b"\x89MCAP0\r\n"):
            raise RecordingError(f"{p}: not an MCAP file (bad magic bytes); the file is corrupt or of another kind")
        if suffix != ".mcap":
            raise RecordingError(f"{p}: is an MCAP file; rename it to end in .mcap")
        return p
    if suffix == ".db3":
        return p
    raise RecordingError(f"{p}: not a recording; expected a ROS 1 .bag, a ROS 2 bag folder (with metadata.yaml) or a .mcap file")


@contextmanager
def _reading(src: Path) -> Iterator[None]:
    """Turn any failure of the bag reader (corrupt, truncated, unsupported data) into a RecordingError."""
    try:
        yield
    except (RecordingError, SettingsError):
        raise
    except Exception as e:  # the reader's failures on corrupt input are not one family of exceptions
        text = " ".join(str(a) for a in e.args) or type(e).__name__
        raise RecordingError(f"{src}: cannot be read ({text}); the recording is corrupt, truncated or unsupported; "
                             f"{_repair_hint(src)}") from None


def _open_reader(src: Path):
    """An open :class:`AnyReader` on ``src`` (types from the bag, ROS 2 Humble types as fallback)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with _reading(src):
        reader = AnyReader([src], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    return reader


def _messages(reader: Any, src: Path, connections: Sequence[Any]) -> Iterator[tuple[Any, int, Any]]:
    """(connection, log time ns, deserialized message) in log-time order; reader failures become RecordingError."""
    it = reader.messages(connections=list(connections))
    while True:
        with _reading(src):
            try:
                conn, t, raw = next(it)
            except StopIteration:
                return
            msg = reader.deserialize(raw, conn.msgtype)
        yield conn, t, msg


def _describe_first(topic: str, msgtype: str, msg: Any, count: int, connections: tuple) -> Stream:
    """A :class:`Stream` from the first message of an image or CameraInfo topic."""
    frame_id = str(getattr(msg.header, "frame_id", ""))
    if msgtype == CAMERA_INFO:
        return Stream(topic, msgtype, "info", str(getattr(msg, "distortion_model", "")), int(msg.width),
                      int(msg.height), frame_id, count, connections, msg)
    if msgtype == COMPRESSED:
        kind = _compressed_kind(msg.format)
        try:
            img = decode_depth(msg, msgtype)[0] if kind == "depth" else decode_color(msg, msgtype)
            h, w = img.shape[:2]
        except ValueError:
            kind, w, h = "unsupported", 0, 0
        return Stream(topic, msgtype, kind, str(msg.format), w, h, frame_id, count, connections, msg)
    enc = str(msg.encoding)
    kind = _LAYOUT.get(enc.lower(), (None, 0, "unsupported"))[2]
    return Stream(topic, msgtype, kind, enc, int(msg.width), int(msg.height), frame_id, count, connections, msg)


def _probe(reader: Any, src: Path) -> dict[str, Stream]:
    """Every Image / CompressedImage / CameraInfo topic with messages, described by its first message."""
    streams: dict[str, Stream] = {}
    with _reading(src):
        topics = dict(reader.topics)
    for topic, tinfo in sorted(topics.items()):
        if tinfo.msgtype not in (IMAGE, COMPRESSED, CAMERA_INFO) or not tinfo.msgcount:
            continue
        conns = tuple(tinfo.connections)
        first = next(_messages(reader, src, conns), None)
        if first is not None:
            streams[topic] = _describe_first(topic, tinfo.msgtype, first[2], int(tinfo.msgcount), conns)
    return streams


def _other_topics(reader: Any) -> str:
    return ", ".join(f"{t} ({i.msgtype})" for t, i in sorted(reader.topics.items())) or "none"


def _realsense_depth_units(reader: Any, src: Path, depth: Stream) -> float | None:
    """RealSense SDK bags store the depth unit (m per unit) in ``/device_N/sensor_M/option/Depth_Units/value``."""
    m = re.match(r"^(/device_\d+/sensor_\d+)/", depth.topic)
    if not m:
        return None
    topic = f"{m.group(1)}/option/Depth_Units/value"
    tinfo = reader.topics.get(topic)
    if tinfo is None or tinfo.msgtype != FLOAT32:
        return None
    first = next(_messages(reader, src, tinfo.connections), None)
    value = float(first[2].data) if first is not None else 0.0
    return value if 0 < value < 1 else None


def _read_times(reader: Any, src: Path, streams: Sequence[Stream]) -> tuple[dict[str, np.ndarray], str]:
    """Per-topic timestamps (ns) in message order: header stamps, or log times when any header stamp is 0."""
    header: dict[str, list[int]] = {s.topic: [] for s in streams}
    log: dict[str, list[int]] = {s.topic: [] for s in streams}
    conns = [c for s in streams for c in s.connections]
    for conn, t, msg in _messages(reader, src, conns):
        header[conn.topic].append(stamp_ns(msg.header))
        log[conn.topic].append(int(t))
    if all(v and min(v) > 0 for v in header.values()):
        return {k: np.asarray(v, np.int64) for k, v in header.items()}, "header"
    return {k: np.asarray(v, np.int64) for k, v in log.items()}, "log"


# --------------------------------------------------------------------------------------------------
# the import
# --------------------------------------------------------------------------------------------------

def _destination(out: str | Path, src: Path) -> Path:
    """The bundle folder to write; refuses to replace anything that is not a bundle."""
    p = Path(out).expanduser()
    if p.resolve() == src.resolve() or src.resolve() in p.resolve().parents:
        raise RecordingError(f"--out {p}: is the recording itself or inside it; write the bundle elsewhere")
    if p.exists():
        if not p.is_dir():
            raise RecordingError(f"--out {p}: is a file; give a folder for the bundle")
        if any(p.iterdir()) and not (p / "meta.json").exists():
            raise RecordingError(f"--out {p}: is a non-empty folder that is not a bundle; give a new folder")
    return p


def _check_pose(T_world_camera: Any) -> np.ndarray | None:
    if T_world_camera is None:
        return None
    try:
        T = np.asarray(T_world_camera, dtype=float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not is_rigid(T, tol=1e-3):
        raise SettingsError("T_world_camera must be a rigid 4x4 transform (camera optical frame -> world, metres)")
    return T


def _ms(ns: float) -> str:
    return f"{ns / 1e6:.1f} ms"


def import_recording(recording: str | Path, out: str | Path, color_topic: str | None = None,
                     depth_topic: str | None = None, info_topic: str | None = None,
                     on_frame: Callable[[], Any] | None = None, object_prompt: str = "object",
                     T_world_camera: np.ndarray | None = None, max_pair_dt: float | None = None,
                     frame_cache: bool = False) -> ImportReport:
    """Convert a ROS 1 bag, ROS 2 bag folder or MCAP file into a bundle at ``out`` (written atomically).

    Topics left as None are chosen automatically when unambiguous (see :func:`choose_topics`).
    ``T_world_camera``: camera optical frame -> world (z up), metres; default
    :data:`DEFAULT_T_WORLD_CAMERA`. ``max_pair_dt``: seconds a depth frame may be away from its colour
    frame (default half the colour frame period). ``on_frame()`` is called once per written frame.
    ``frame_cache``: also write the bundle's decoded-frame cache from the decoded frames (ingest: the
    first extraction then reads no PNG; :class:`studio.io.bundle.BundleWriter`).
    Raises :class:`RecordingError` with the reason and the fix when the recording cannot be converted.
    """
    src = _source(recording)
    dst = _destination(out, src)
    prompt = str(object_prompt or "").strip()
    if not prompt:
        raise SettingsError("object_prompt must be a non-empty text such as \"green stuffed toy\"")
    pose = _check_pose(T_world_camera)
    if max_pair_dt is not None and not (max_pair_dt > 0 and np.isfinite(max_pair_dt)):
        raise SettingsError(f"max_pair_dt must be > 0 seconds, got {max_pair_dt}")

    reader = _open_reader(src)
    try:
        return _convert(reader, src, dst, color_topic, depth_topic, info_topic, on_frame, prompt, pose, max_pair_dt,
                        frame_cache)
    finally:
        try:
            reader.close()
        except Exception:  # closing a reader of a corrupt file may fail again; nothing is left to report
            pass


def _convert(reader: Any, src: Path, dst: Path, color_topic: str | None, depth_topic: str | None,
             info_topic: str | None, on_frame: Callable[[], Any] | None, prompt: str,
             pose: np.ndarray | None, max_pair_dt: float | None, frame_cache: bool = False) -> ImportReport:
    """The body of :func:`import_recording` on an open reader."""
    streams = _probe(reader, src)
    if not any(s.kind != "info" for s in streams.values()):
        raise RecordingError(f"{src}: no sensor_msgs/Image or CompressedImage messages; topics: {_other_topics(reader)}")
    choice = choose_topics(streams, color_topic, depth_topic, info_topic)
    color, depth, info = choice.color, choice.depth, choice.info
    msgs = list(choice.messages)

    # intrinsics
    K, dist, note = intrinsics(info.first)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise RecordingError(f"camera info {info.topic}: K is not set (fx={K[0, 0]}, fy={K[1, 1]}); the camera was "
                             "not calibrated when recording; write meta.json's K by hand")
    if info.width and info.height and (info.width, info.height) != (color.width, color.height):
        raise RecordingError(
            f"camera info {info.topic} is for {info.width}x{info.height} images but colour {color.topic} is "
            f"{color.width}x{color.height}; pass the colour camera's CameraInfo with --info-topic"
        )
    if note:
        msgs.append(note)
    if info.frame_id and color.frame_id and info.frame_id != color.frame_id:
        msgs.append(f"camera info frame_id {info.frame_id!r} differs from the colour frame_id {color.frame_id!r}")

    # depth geometry and units
    depth_scale = 0.001
    if depth is not None:
        if (depth.width, depth.height) != (color.width, color.height):
            raise RecordingError(
                f"depth {depth.topic} is {depth.width}x{depth.height} but colour {color.topic} is "
                f"{color.width}x{color.height}; depth must be aligned (registered) to the colour camera: record "
                "the aligned stream (RealSense: align_depth.enable:=true -> /camera/aligned_depth_to_color/image_raw) "
                "or resize/align the depth first"
            )
        if depth.frame_id and color.frame_id and depth.frame_id != color.frame_id:
            msgs.append(f"depth frame_id {depth.frame_id!r} differs from colour's {color.frame_id!r}: depth is "
                        "assumed to be aligned to colour pixel for pixel; if it is not, record the aligned stream")
        if depth.encoding.lower().startswith("32fc1"):
            msgs.append("depth 32FC1 (metres) converted to uint16 millimetres (depth_scale 0.001); NaN -> 0 = no reading")
        else:
            units = _realsense_depth_units(reader, src, depth)
            if units is not None:
                depth_scale = units
                msgs.append(f"depth units {units:g} m per unit, from the RealSense Depth_Units option")
            else:
                msgs.append(f"depth {depth.encoding} taken as millimetres (depth_scale 0.001)")

    # timestamps, fps, pairing
    times, clock = _read_times(reader, src, [s for s in (color, depth) if s is not None])
    if clock == "log":
        msgs.append("some header stamps are 0: frames were timed and paired by recording (log) time instead")
    ct = times[color.topic]
    fps = estimate_fps(ct)
    if fps is None:
        fps = 30.0
        msgs.append("fewer than two distinct colour timestamps: fps set to 30; correct it in meta.json")
    else:
        msgs.append(f"fps {fps:.3f} from the median colour timestamp spacing")
    dropped = 0
    if depth is not None:
        dt_ns = times[depth.topic]
        max_dt = int(round((max_pair_dt if max_pair_dt is not None else 0.5 / fps) * 1e9))
        pairs: list[tuple[int, int | None]] = list(pair_frames(ct, dt_ns, max_dt))
        if not pairs:
            raise RecordingError(
                f"no colour frame of {color.topic} has a depth frame of {depth.topic} within {_ms(max_dt)}; the "
                f"streams cover {(ct.min() - ct[0]) / 1e9:.3f}..{(ct.max() - ct[0]) / 1e9:.3f} s and "
                f"{(dt_ns.min() - ct[0]) / 1e9:.3f}..{(dt_ns.max() - ct[0]) / 1e9:.3f} s; check the clocks or "
                "raise max_pair_dt"
            )
        gaps = np.abs(np.array([ct[c] - dt_ns[d] for c, d in pairs], dtype=np.float64))
        dropped = len(ct) - len(pairs)
        msgs.append(f"paired {len(pairs)} colour frames with depth by timestamp (median offset "
                    f"{_ms(float(np.median(gaps)))}, max {_ms(float(gaps.max()))})")
        if dropped:
            msgs.append(f"dropped {dropped} of {len(ct)} colour frames with no depth frame within {_ms(max_dt)}")
        if len(dt_ns) > len(pairs):
            msgs.append(f"{len(dt_ns) - len(pairs)} depth frames were not used")
    else:
        pairs = [(int(i), None) for i in np.argsort(ct, kind="stable")]

    T = pose if pose is not None else DEFAULT_T_WORLD_CAMERA
    if pose is None:
        msgs.append("T_world_camera is unknown: set to a default guess (camera 0.6 m up, looking 45 deg down at the "
                    "origin); set the real camera pose in meta.json or in the studio")
    meta = BundleMeta(
        fps=float(fps), width=color.width, height=color.height, K=K, depth_scale=depth_scale,
        T_world_camera=T, object_prompt=prompt, distortion=dist,
        extra={"source": {"recording": src.name, "color_topic": color.topic,
                          "depth_topic": depth.topic if depth is not None else None,
                          "info_topic": info.topic, "clock": clock}},
    )
    with BundleWriter(dst, meta, frame_cache=frame_cache) as writer:
        written, bad, lost = _write_frames(reader, src, color, depth, pairs, writer, on_frame)
        if written == 0:
            raise RecordingError(f"none of the {len(pairs)} frames could be decoded ({color.describe()}"
                                 + (f", {depth.describe()}" if depth else "") + ")")
        path = writer.close()
    if bad:
        msgs.append(f"dropped {bad} frames that could not be decoded or changed size")
    if lost:
        msgs.append(f"{lost} depth pixels beyond 65.535 m were set to 0 (no reading)")
    return ImportReport(path=path, frames=written, messages=msgs, color_topic=color.topic,
                        depth_topic=depth.topic if depth is not None else None, info_topic=info.topic,
                        fps=float(fps), dropped=dropped + bad)


_FAILED = object()


def _write_frames(reader: Any, src: Path, color: Stream, depth: Stream | None, pairs: list[tuple[int, int | None]],
                  writer: BundleWriter, on_frame: Callable[[], Any] | None) -> tuple[int, int, int]:
    """Decode the paired messages in one pass and write them in colour-time order.

    Returns (frames written, frames dropped as undecodable or of another size, depth pixels lost to range).
    """
    order = {c: k for k, (c, _) in enumerate(pairs)}
    want_depth = {d for _, d in pairs if d is not None}
    cbuf: dict[int, Any] = {}
    dbuf: dict[int, Any] = {}
    counters = {color.topic: 0, **({depth.topic: 0} if depth is not None else {})}
    shape = (color.height, color.width)
    written = bad = lost = 0
    k = 0
    conns = list(color.connections) + (list(depth.connections) if depth is not None else [])
    for conn, _t, msg in _messages(reader, src, conns):
        idx = counters[conn.topic]
        counters[conn.topic] += 1
        if conn.topic == color.topic:
            if idx not in order:
                continue
            try:
                img = decode_color(msg, color.msgtype)
                cbuf[idx] = img if img.shape[:2] == shape else _FAILED
            except ValueError:
                cbuf[idx] = _FAILED
        else:
            if idx not in want_depth:
                continue
            try:
                dimg, n_lost = decode_depth(msg, depth.msgtype)
                dbuf[idx] = dimg if dimg.shape == shape else _FAILED
                lost += n_lost
            except ValueError:
                dbuf[idx] = _FAILED
        while k < len(pairs):
            c, d = pairs[k]
            if c not in cbuf or (d is not None and d not in dbuf):
                break
            img = cbuf.pop(c)
            dimg = dbuf.pop(d) if d is not None else None
            k += 1
            if img is _FAILED or dimg is _FAILED:
                bad += 1
                continue
            writer.add(img, dimg)
            written += 1
            if on_frame is not None:
                on_frame()
    bad += len(pairs) - k
    return written, bad, lost
