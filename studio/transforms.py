"""Pure functions on rigid transforms and pinhole cameras.

Conventions: ``T_a_b`` is a 4x4 homogeneous matrix mapping coordinates in frame b to frame a
(``T_world_camera @ p_camera = p_world``). Metres and radians. The camera frame is OpenCV's optical
frame: x right, y down, z forward.
"""

from __future__ import annotations

import numpy as np


def is_rigid(T: np.ndarray, tol: float = 1e-4) -> bool:
    """True if ``T`` (4x4) is a proper rigid transform: orthonormal rotation, det +1, last row 0 0 0 1."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    return bool(
        np.allclose(R.T @ R, np.eye(3), atol=tol)
        and abs(np.linalg.det(R) - 1.0) < tol
        and np.allclose(T[3], [0.0, 0.0, 0.0, 1.0], atol=tol)
    )


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform from a 3x3 rotation ``R`` and a translation ``t`` (3,) in metres."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid transform: ``T_b_a`` from ``T_a_b``."""
    R = T[:3, :3]
    return make_T(R.T, -R.T @ T[:3, 3])


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Transform points ``p`` (..., 3) from frame b to frame a with ``T_a_b``."""
    p = np.asarray(p, dtype=float)
    return p @ T[:3, :3].T + T[:3, 3]


def project(K: np.ndarray, p_camera: np.ndarray) -> np.ndarray:
    """Pixel coordinates (..., 2) [u, v] of camera-frame points (..., 3) in metres (z > 0)."""
    p = np.asarray(p_camera, dtype=float)
    uvw = p @ np.asarray(K, dtype=float).T
    return uvw[..., :2] / uvw[..., 2:3]


def unproject(K: np.ndarray, uv: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera-frame points (..., 3): ``P_c = Z K^-1 [u v 1]`` for pixels ``uv`` (..., 2) and depth ``z`` (m)."""
    uv = np.asarray(uv, dtype=float)
    z = np.asarray(z, dtype=float)
    x = (uv[..., 0] - K[0, 2]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * z, y * z, z], axis=-1)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """``T_world_camera`` of an OpenCV camera at ``eye`` looking at ``target`` (world, m), image-up near ``up``
    (default world +z)."""
    up = np.array([0.0, 0.0, 1.0]) if up is None else up
    eye = np.asarray(eye, dtype=float)
    z = np.asarray(target, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        x = np.cross(z, [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], axis=1), eye)


def rot_x(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about x."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], dtype=float)


def rot_y(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about y."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], dtype=float)


def rot_z(a: float) -> np.ndarray:
    """Rotation by ``a`` rad about z."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=float)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle (rad) between two rotation matrices."""
    c = (np.trace(R_a.T @ R_b) - 1.0) / 2.0
    return float(np.arccos(np.clip(c, -1.0, 1.0)))
