"""Depth recorded in its own camera (RealSense bags: the depth imager has its own intrinsics and sits a few cm
from the colour imager): the depth units option, the extrinsics between the two cameras, and the registration
of depth to the colour camera.

Registration: every depth pixel [u, v] with a reading is back-projected with the depth intrinsics (pixels ->
metres in the depth optical frame), moved into the colour optical frame by ``T_color_depth`` (maps depth-camera
coordinates to colour-camera coordinates, m) and projected with the colour intrinsics (and distortion). As
librealsense's ``rs2::align`` does, the pixel's footprint (its corners u +- 0.5, v +- 0.5) is splatted so a
coarser depth leaves no holes, and the nearest surface wins where several land on one colour pixel. The depth
written is the point's z in the colour camera (in the recording's depth units).

Extrinsics come from the RealSense SDK's own topics (``/device_N/sensor_M/<Stream>_<i>/tf/<ref>``,
``geometry_msgs/Transform`` from the stream to the reference stream, as librealsense writes them) or from
``/tf_static`` / ``/tf`` between the two images' ``frame_id`` (the ROS driver ``realsense2_camera``).
"""

from __future__ import annotations

import re
from collections import deque
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from studio.io.recordings.reader import _messages

FLOAT32 = "std_msgs/msg/Float32"
TRANSFORM = "geometry_msgs/msg/Transform"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
#: librealsense writes the depth unit option as ``Depth_Units``; recordings made before mid-2019 as ``Depth Units``
DEPTH_UNITS_NAMES = ("Depth_Units", "Depth Units")
Z_STEP_M, Z_BITS = 1e-5, 24   # z-buffer keys: 0.01 mm steps up to 167 m (finer than any depth unit)
MAX_FOOTPRINT_PX = 4   # a depth pixel covers at most this many colour pixels across (grazing surfaces are clipped)


def sdk_prefix(topic: str) -> str | None:
    """``/device_0/sensor_0/Depth_0`` of a RealSense SDK image topic ``/device_0/sensor_0/Depth_0/image/data``."""
    m = re.match(r"^(/device_\d+/sensor_\d+/[^/]+)/image/data$", topic)
    return m.group(1) if m else None


def depth_units_topics(depth_topic: str) -> list[str]:
    """The topics where the RealSense SDK stores the depth unit (m per unit) for ``depth_topic``, both spellings."""
    m = re.match(r"^(/device_\d+/sensor_\d+)/", depth_topic)
    if not m:
        return []
    return [f"{m.group(1)}/option/{name}/value" for name in DEPTH_UNITS_NAMES]


def rigid(translation: Any, rotation: Any) -> np.ndarray:
    """4x4 from a ``geometry_msgs`` Vector3 translation (m) and Quaternion (x, y, z, w)."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat([rotation.x, rotation.y, rotation.z, rotation.w]).as_matrix()
    T[:3, 3] = [translation.x, translation.y, translation.z]
    return T


def tf_lookup(edges: dict[tuple[str, str], np.ndarray], target: str, source: str) -> np.ndarray | None:
    """``T_target_source`` (maps ``source``-frame coordinates to ``target``) through a tree of ``T_parent_child``
    edges keyed (parent, child); None when the frames are not connected."""
    adj: dict[str, list[tuple[str, np.ndarray]]] = {}
    for (p, c), T in edges.items():
        adj.setdefault(p, []).append((c, T))                 # p <- c: T_p_c
        adj.setdefault(c, []).append((p, np.linalg.inv(T)))  # c <- p: T_c_p
    best = {target: np.eye(4)}                               # T_target_frame
    todo = deque([target])
    while todo:
        f = todo.popleft()
        for g, T_f_g in adj.get(f, []):
            if g not in best:
                best[g] = best[f] @ T_f_g
                todo.append(g)
    return best.get(source)


@dataclass(frozen=True)
class Registration:
    """How to move depth into the colour camera. K 3x3 pixels, sizes (width, height) pixels, distortion OpenCV
    (k1 k2 p1 p2 [k3]) or None, ``T_color_depth`` 4x4 m, ``depth_scale`` m per depth unit; ``source`` says
    where the extrinsics came from."""

    K_depth: np.ndarray
    depth_size: tuple[int, int]
    dist_depth: list[float] | None
    K_color: np.ndarray
    color_size: tuple[int, int]
    dist_color: list[float] | None
    T_color_depth: np.ndarray
    depth_scale: float
    source: str

    def describe(self, depth_topic: str, depth_info_topic: str) -> str:
        """One line for the import report."""
        t = self.T_color_depth[:3, 3]
        ang = np.degrees(np.linalg.norm(Rotation.from_matrix(self.T_color_depth[:3, :3]).as_rotvec()))
        return (f"depth {depth_topic} is in its own camera ({depth_info_topic}: {self.depth_size[0]}x"
                f"{self.depth_size[1]}, fx {self.K_depth[0, 0]:.1f}; colour {self.color_size[0]}x{self.color_size[1]}, "
                f"fx {self.K_color[0, 0]:.1f}): registered to the colour camera with the extrinsics from {self.source} "
                f"(depth->colour translation [{t[0]:.4f}, {t[1]:.4f}, {t[2]:.4f}] m, rotation {ang:.2f} deg)")


def _normalised(u: np.ndarray, v: np.ndarray, K: np.ndarray, dist: list[float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Pixel [u, v] -> normalised camera coordinates (x/z, y/z), undistorted when ``dist`` is given."""
    if dist and any(dist):
        pts = np.stack([u, v], -1).reshape(-1, 1, 2).astype(np.float64)
        n = cv2.undistortPoints(pts, K, np.asarray(dist, float)).reshape(-1, 2)
        return n[:, 0], n[:, 1]
    return (u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1]


def _project(P: np.ndarray, K: np.ndarray, dist: list[float] | None) -> tuple[np.ndarray, np.ndarray]:
    """Camera points (N, 3) m -> pixels [u, v] with OpenCV's distortion model when given."""
    x, y = P[:, 0] / P[:, 2], P[:, 1] / P[:, 2]
    if dist and any(dist):
        d = list(dist) + [0.0] * (5 - len(dist))
        k1, k2, p1, p2, k3 = d[:5]
        r2 = x * x + y * y
        radial = 1 + k1 * r2 + k2 * r2 * r2 + k3 * r2 ** 3
        x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
    return K[0, 0] * x + K[0, 2], K[1, 1] * y + K[1, 2]


def register_depth(depth: np.ndarray, reg: Registration) -> np.ndarray:
    """uint16 depth (H_d, W_d) in depth units in the depth camera -> uint16 (H_c, W_c) depth units in the colour
    camera (0 = no reading); see the module docstring."""
    v, u = np.nonzero(depth > 0)
    wc, hc = reg.color_size
    out = np.full(hc * wc, np.inf)
    if len(u):
        z = depth[v, u].astype(np.float64) * reg.depth_scale
        R, t = reg.T_color_depth[:3, :3], reg.T_color_depth[:3, 3]
        corners = []
        for du in (-0.5, 0.5):
            xn, yn = _normalised(u + du, v + du, reg.K_depth, reg.dist_depth)
            P = np.stack([xn * z, yn * z, z], 1) @ R.T + t
            corners.append(_project(P, reg.K_color, reg.dist_color))
        xn, yn = _normalised(u + 0.0, v + 0.0, reg.K_depth, reg.dist_depth)
        zc = (np.stack([xn * z, yn * z, z], 1) @ R.T + t)[:, 2]
        (ua, va), (ub, vb) = corners
        x0 = np.floor(np.minimum(ua, ub) + 0.5).astype(np.int64)
        x1 = np.floor(np.maximum(ua, ub) + 0.5).astype(np.int64)
        y0 = np.floor(np.minimum(va, vb) + 0.5).astype(np.int64)
        y1 = np.floor(np.maximum(va, vb) + 0.5).astype(np.int64)
        x1 = np.minimum(x1, x0 + MAX_FOOTPRINT_PX - 1)
        y1 = np.minimum(y1, y0 + MAX_FOOTPRINT_PX - 1)
        good = zc > 0
        idx, zs = [], []
        for dy in range(MAX_FOOTPRINT_PX):
            for dx in range(MAX_FOOTPRINT_PX):
                xs, ys = x0 + dx, y0 + dy
                sel = good & (xs <= x1) & (ys <= y1) & (xs >= 0) & (ys >= 0) & (xs < wc) & (ys < hc)
                idx.append(ys[sel] * wc + xs[sel])
                zs.append(zc[sel])
        # one int64 sort of (pixel, z in 0.01 mm) keys, nearest first per pixel: the nearest surface wins
        zq = np.clip(np.rint(np.concatenate(zs) / Z_STEP_M), 0, (1 << Z_BITS) - 1).astype(np.int64)
        key = np.sort((np.concatenate(idx).astype(np.int64) << Z_BITS) | zq)
        pix = key >> Z_BITS
        first = np.r_[True, pix[1:] != pix[:-1]]
        out[pix[first]] = (key[first] & ((1 << Z_BITS) - 1)) * Z_STEP_M
    out = out.reshape(hc, wc)
    units = np.where(np.isfinite(out), np.rint(out / reg.depth_scale), 0)
    return np.clip(units, 0, 65535).astype(np.uint16)


def _first(reader: Any, src: Any, topic: str, msgtype: str) -> Any:
    info = reader.topics.get(topic)
    if info is None or info.msgtype != msgtype:
        return None
    m = next(_messages(reader, src, info.connections), None)
    return None if m is None else m[2]


def read_depth_units(reader: Any, src: Any, depth_topic: str) -> tuple[float, str] | None:
    """(metres per depth unit, the option topic) from a RealSense SDK bag, either spelling; None without one."""
    for topic in depth_units_topics(depth_topic):
        msg = _first(reader, src, topic, FLOAT32)
        if msg is not None and 0 < float(msg.data) < 1:
            return float(msg.data), topic
    return None


def _sdk_extrinsics(reader: Any, src: Any, color_topic: str, depth_topic: str) -> tuple[np.ndarray, str] | None:
    pc, pd = sdk_prefix(color_topic), sdk_prefix(depth_topic)
    if pc is None or pd is None:
        return None
    refs: dict[str, dict[str, np.ndarray]] = {pc: {}, pd: {}}
    for topic, info in reader.topics.items():
        for prefix in (pc, pd):
            if topic.startswith(prefix + "/tf/") and info.msgtype == TRANSFORM:
                msg = _first(reader, src, topic, TRANSFORM)
                if msg is not None:
                    refs[prefix][topic.rsplit("/", 1)[1]] = rigid(msg.translation, msg.rotation)
    common = sorted(set(refs[pc]) & set(refs[pd]))
    if not common:
        return None
    ref = common[0]
    T_ref_color, T_ref_depth = refs[pc][ref], refs[pd][ref]      # stream -> reference stream
    return np.linalg.solve(T_ref_color, T_ref_depth), f"{pd}/tf/{ref} and {pc}/tf/{ref}"


def _tf_extrinsics(reader: Any, src: Any, color_frame: str, depth_frame: str) -> tuple[np.ndarray, str] | None:
    if not color_frame or not depth_frame or color_frame == depth_frame:
        return None
    for topic in ("/tf_static", "/tf"):
        info = reader.topics.get(topic)
        if info is None or info.msgtype != TF_MESSAGE:
            continue
        edges: dict[tuple[str, str], np.ndarray] = {}
        for _c, _t, msg in _messages(reader, src, info.connections):
            for tr in msg.transforms:
                key = (tr.header.frame_id.lstrip("/"), tr.child_frame_id.lstrip("/"))
                edges.setdefault(key, rigid(tr.transform.translation, tr.transform.rotation))
            if topic == "/tf" and len(edges) > 200:
                break
        T = tf_lookup(edges, color_frame.lstrip("/"), depth_frame.lstrip("/"))
        if T is not None:
            return T, f"{topic} ({depth_frame} -> {color_frame})"
    return None


def read_extrinsics(reader: Any, src: Any, color_topic: str, color_frame: str, depth_topic: str,
                    depth_frame: str) -> tuple[np.ndarray, str] | None:
    """(``T_color_depth`` 4x4 m, where it came from): the RealSense SDK's stream extrinsics, else TF between the
    two images' frame ids; None when the recording holds neither."""
    return (_sdk_extrinsics(reader, src, color_topic, depth_topic)
            or _tf_extrinsics(reader, src, color_frame, depth_frame))
