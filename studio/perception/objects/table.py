"""Scene geometry for the object detector: from the fitted table plane, per-pixel depth thresholds that keep
what stands on the table (up to ``max_height_m``) and drop the table and what lies beyond it. Camera frame
OpenCV optical, metres."""

from __future__ import annotations

import cv2
import numpy as np

from studio.perception.geometry import TablePlane


class _Geometry:
    """Per-pixel raw-depth thresholds for "on the table" and "too high" (see :mod:`studio.perception.objects`).

    ``height = B + A(u, v) z``; the maps are computed on demand for each sampling step (1 = full
    resolution) and table margin, over the whole image, and cropped per region.
    """

    def __init__(self, plane: TablePlane, K: np.ndarray, T_world_camera: np.ndarray, depth_scale: float,
                 width: int, height: int, max_height: float):
        self.plane = plane
        self.K = np.asarray(K, float)
        self.depth_scale = depth_scale
        self.width, self.height = width, height
        self.max_height = max_height
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        n = plane.normal
        self.B = float(n @ t + plane.d)                       # camera height above the table, m
        self.nR = n @ R                                       # height = B + (nR . ray) z
        self._cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def maps(self, step: int, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, A) on the grid u = 0, step, 2 step, ...: raw > lo is on the table (or below), raw < hi
        too high; A the height coefficient."""
        key = (step, round(margin, 6))
        if key not in self._cache:
            K = self.K
            u = np.arange(0, self.width, step, dtype=np.float64)
            v = np.arange(0, self.height, step, dtype=np.float64)
            x = (u - K[0, 2]) / K[0, 0]
            y = (v - K[1, 2]) / K[1, 1]
            A = self.nR[0] * x[None, :] + self.nR[1] * y[:, None] + self.nR[2]
            with np.errstate(divide="ignore", invalid="ignore"):
                z_table = np.where(A < -1e-6, (margin - self.B) / A, np.inf)
                z_high = np.where(A < -1e-6, (self.max_height - self.B) / A, -np.inf)
            lo = np.clip(np.floor(z_table / self.depth_scale), 0, 65535).astype(np.uint16)
            hi = np.clip(np.ceil(z_high / self.depth_scale), 0, 65535).astype(np.uint16)
            self._cache[key] = (lo, hi, A.astype(np.float32))
        return self._cache[key]

    def excluded(self, raw: np.ndarray, step: int, margin: float, r0: int, c0: int):
        """(excluded, valid) uint8 masks (255) for a raw-depth patch sampled every ``step`` pixels whose
        first sample is grid cell (r0, c0): excluded = on the table plane or too high."""
        lo, hi, _ = self.maps(step, margin)
        h, w = raw.shape
        lo, hi = lo[r0:r0 + h, c0:c0 + w], hi[r0:r0 + h, c0:c0 + w]
        valid = cv2.compare(raw, 0, cv2.CMP_GT)
        bad = cv2.bitwise_or(cv2.compare(raw, lo, cv2.CMP_GT), cv2.compare(raw, hi, cv2.CMP_LT))
        return cv2.bitwise_and(bad, valid), valid
