"""ROS 2 messages for the recording exports, built as ``rosbags`` typestore instances (Humble types): headers,
TF, images with CameraInfo, joint states and markers.

:func:`make` fills every field that is not given with its zero value, so a message is complete for its type
whatever fields a ROS distribution adds (e.g. Humble's ``Marker.texture``). Frames: ``T_parent_child`` 4x4
maps child coordinates to parent coordinates; the camera frame is the optical frame (x right, y down, z
forward); the world has z up. Units SI; images are pixels [u, v].
"""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from studio.exports.ros import typestore

_DTYPES = {"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
           "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32, "int64": np.int64,
           "uint64": np.uint64, "float32": np.float32, "float64": np.float64}

WORLD = "world"
CAMERA_FRAME = "camera_color_optical_frame"


def _zero(ts, node: tuple) -> Any:
    kind, detail = int(node[0]), node[1]
    if kind == 1:                          # BASE: (type name, string bound)
        name = detail[0]
        return "" if name in ("string", "wstring") else (False if name == "bool" else _DTYPES[name](0).item())
    if kind == 2:                          # NAME: a message type
        return make(detail)
    sub, n = detail                        # ARRAY (3) with length n, SEQUENCE (4)
    n = n if kind == 3 else 0
    if int(sub[0]) == 1 and sub[1][0] in _DTYPES:
        return np.zeros(n, _DTYPES[sub[1][0]])
    return [_zero(ts, sub) for _ in range(n)]


def make(typename: str, **fields: Any) -> Any:
    """A ROS 2 message ``typename`` (e.g. ``"sensor_msgs/msg/CameraInfo"``) with ``fields``, every other field
    at its zero value (numbers 0, strings empty, number arrays as numpy arrays of the field's dtype)."""
    ts = typestore(2)
    _consts, defs = ts.fielddefs[typename]
    values = {name: fields[name] if name in fields else _zero(ts, node) for name, node in defs}
    unknown = set(fields) - {name for name, _ in defs}
    if unknown:
        raise TypeError(f"{typename} has no field(s) {', '.join(sorted(unknown))}")
    return ts.types[typename](**values)


def stamp(t_ns: int) -> Any:
    """``builtin_interfaces/Time`` of integer nanoseconds."""
    return make("builtin_interfaces/msg/Time", sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))


def header(t_ns: int, frame_id: str) -> Any:
    """``std_msgs/Header`` (ROS 2: stamp and frame_id)."""
    return make("std_msgs/msg/Header", stamp=stamp(t_ns), frame_id=frame_id)


def transform(t_ns: int, parent: str, child: str, T_parent_child: np.ndarray) -> Any:
    """``geometry_msgs/TransformStamped`` of a 4x4 ``T_parent_child`` (m)."""
    T = np.asarray(T_parent_child, float)
    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return make("geometry_msgs/msg/TransformStamped", header=header(t_ns, parent), child_frame_id=child,
                transform=make("geometry_msgs/msg/Transform",
                               translation=make("geometry_msgs/msg/Vector3", x=T[0, 3], y=T[1, 3], z=T[2, 3]),
                               rotation=make("geometry_msgs/msg/Quaternion", x=x, y=y, z=z, w=w)))


def tf_message(transforms: list) -> Any:
    """``tf2_msgs/TFMessage`` of TransformStamped messages."""
    return make("tf2_msgs/msg/TFMessage", transforms=list(transforms))


def compressed_image(t_ns: int, rgb: np.ndarray, frame_id: str = CAMERA_FRAME, quality: int = 90) -> Any:
    """``sensor_msgs/CompressedImage`` JPEG of an RGB uint8 (H, W, 3) image."""
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    return make("sensor_msgs/msg/CompressedImage", header=header(t_ns, frame_id), format="jpeg",
                data=np.frombuffer(buf.tobytes(), np.uint8))


def depth_image(t_ns: int, depth_m: np.ndarray, frame_id: str = CAMERA_FRAME) -> Any:
    """``sensor_msgs/Image`` 16UC1 millimetres (0 = no reading, as RealSense drivers publish) of depth in metres
    (NaN = no reading)."""
    d = np.asarray(depth_m, float)
    mm = np.where(np.isfinite(d) & (d > 0), np.rint(d * 1000.0), 0).clip(0, 65535).astype("<u2")
    h, w = mm.shape
    return make("sensor_msgs/msg/Image", header=header(t_ns, frame_id), height=h, width=w, encoding="16UC1",
                is_bigendian=0, step=2 * w, data=np.frombuffer(mm.tobytes(), np.uint8))


def camera_info(t_ns: int, K: np.ndarray, width: int, height: int, distortion: list[float] | None = None,
                frame_id: str = CAMERA_FRAME) -> Any:
    """``sensor_msgs/CameraInfo``: ``k`` = K (pixels), ``p`` = [K | 0], ``r`` = I, plumb_bob distortion."""
    K = np.asarray(K, float)
    d = np.asarray(list(distortion or [0.0] * 5) + [0.0] * max(0, 5 - len(distortion or [])), float)
    P = np.concatenate([K, np.zeros((3, 1))], 1)
    return make("sensor_msgs/msg/CameraInfo", header=header(t_ns, frame_id), height=int(height), width=int(width),
                distortion_model="plumb_bob" if len(d) <= 5 else "rational_polynomial", d=d,
                k=K.reshape(-1).copy(), r=np.eye(3).reshape(-1), p=P.reshape(-1))


def joint_state(t_ns: int, names: list[str], positions: np.ndarray, velocities: np.ndarray | None = None) -> Any:
    """``sensor_msgs/JointState`` (rad, m; rad/s, m/s)."""
    return make("sensor_msgs/msg/JointState", header=header(t_ns, ""), name=list(names),
                position=np.asarray(positions, np.float64),
                velocity=np.zeros(0) if velocities is None else np.asarray(velocities, np.float64))


def _point(p) -> Any:
    return make("geometry_msgs/msg/Point", x=float(p[0]), y=float(p[1]), z=float(p[2]))


def marker(t_ns: int, ns: str, marker_id: int, kind: str, points: np.ndarray, rgba: tuple[float, ...],
           scale_m: float, frame_id: str = WORLD) -> Any:
    """``visualization_msgs/Marker`` in ``frame_id``: ``kind`` "line_strip" (points in order, line width
    ``scale_m``) or "sphere" (at ``points[0]``, diameter ``scale_m``)."""
    types = {"line_strip": 4, "sphere": 2}
    pts = np.asarray(points, float).reshape(-1, 3)
    sphere = kind == "sphere"
    pose = make("geometry_msgs/msg/Pose", orientation=make("geometry_msgs/msg/Quaternion", w=1.0),
                position=_point(pts[0]) if sphere else _point((0, 0, 0)))
    s = float(scale_m)
    return make("visualization_msgs/msg/Marker", header=header(t_ns, frame_id), ns=ns, id=int(marker_id),
                type=types[kind], action=0, pose=pose,
                scale=make("geometry_msgs/msg/Vector3", x=s, y=s if sphere else 0.0, z=s if sphere else 0.0),
                color=make("std_msgs/msg/ColorRGBA", r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                frame_locked=False, points=[] if sphere else [_point(p) for p in pts])


def marker_array(markers: list) -> Any:
    """``visualization_msgs/MarkerArray``."""
    return make("visualization_msgs/msg/MarkerArray", markers=list(markers))
