"""The object in 3D: its points, footprint, size and pose on the table, from a box and the depth image.

World frame z up, metres. The object frame is at the centre of its footprint on the table top, z up, x
along the footprint's long side (yaw from PCA of the points seen from above).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studio.transforms import apply, make_T, rot_z


def object_points(depth: np.ndarray | None, K: np.ndarray, T_world_camera: np.ndarray, box, table_height: float | None,
                  exclude_box=None, step: int = 2, min_height_m: float = 0.008) -> np.ndarray | None:
    """World points (P, 3) inside pixel ``box`` [x0, y0, x1, y1], above the table by ``min_height_m``,
    outside ``exclude_box`` (e.g. the hand). None when nothing is found."""
    if depth is None or box is None:
        return None
    h, w = depth.shape
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return None
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    z = depth[y0:y1:step, x0:x1:step]
    ok = np.isfinite(z)
    if exclude_box is not None:
        ok &= ~((u >= exclude_box[0]) & (u < exclude_box[2]) & (v >= exclude_box[1]) & (v < exclude_box[3]))
    if not ok.any():
        return None
    zz = z[ok]
    pc = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * zz, (v[ok] - K[1, 2]) / K[1, 1] * zz, zz], axis=1)
    pw = apply(T_world_camera, pc)
    if table_height is not None:
        pw = pw[pw[:, 2] > table_height + min_height_m]
    return pw if len(pw) >= 10 else None


@dataclass
class ObjectEstimate:
    """T_world_object (4x4, footprint centre on the table, z up), size [x, y, z] (m), points used."""

    T_world_object: np.ndarray
    size: list[float]
    n_points: int


def estimate_object(points: np.ndarray | None, table_height: float) -> ObjectEstimate | None:
    """Footprint and height of an object from its world points (robust percentiles, yaw from PCA)."""
    if points is None or len(points) < 10:
        return None
    xy = points[:, :2]
    c = np.median(xy, axis=0)
    _, _, vt = np.linalg.svd(xy - xy.mean(axis=0), full_matrices=False)
    major = vt[0]
    yaw = float(np.arctan2(major[1], major[0]))
    R = rot_z(yaw)
    local = (xy - c) @ R[:2, :2]
    lo, hi = np.percentile(local, [2, 98], axis=0)
    centre_local = 0.5 * (lo + hi)
    centre = c + R[:2, :2] @ centre_local
    height = float(np.percentile(points[:, 2], 98) - table_height)
    size = [float(hi[0] - lo[0]), float(hi[1] - lo[1]), max(height, 0.01)]
    return ObjectEstimate(make_T(R, [centre[0], centre[1], table_height]), size, int(len(points)))
