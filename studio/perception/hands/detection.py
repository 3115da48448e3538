"""One hand in one frame (:class:`HandDetection`) and the helpers every detector shares.

Pixels are ``[u, v]`` = ``[column, row]``, the centre of the top-left pixel at ``(0, 0)``; boxes are
``[x0, y0, x1, y1]`` with ``x1``/``y1`` exclusive. Camera points are metres in the optical frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studio.errors import StudioError
from studio.perception.geometry import robust_depth

__all__ = ["HandDetection", "HandResultsError", "box_from_keypoints", "lift_box_center"]


class HandResultsError(StudioError):
    """Imported hand results (JSON / NPZ) or a hand model file cannot be used; the message says why and how to fix it."""


@dataclass
class HandDetection:
    """One hand in one frame.

    box: (4,) [x0, y0, x1, y1] pixels (x1, y1 exclusive). score: confidence in [0, 1].
    handedness: "left" / "right" / None. keypoints: (21, 2) [u, v] pixels in MediaPipe order, or None.
    mask: (H, W) bool, the hand's pixels (forearm excluded), or None.
    grasp_point_camera: (3,) metres, camera optical frame: the hand's grasp point (inside the palm at the
    finger roots), or None.
    detector: what made it: "learned", "builtin", "imported", "mediapipe", or "fused" (detector "auto" in
    RGB-D: the learned keypoints with the built-in detector's box and grasp point); None: a user's box.
    keypoint_scores: (21,) confidence per keypoint in [0, 1], or None (MediaPipe's landmark model gives
    one presence score per hand, not per keypoint: None for it).
    keypoints_metric: (21, 3) metres, the learned model's metric hand shape (origin near the hand's
    centre, x right / y down in the image, z towards the camera's depth), or None.
    """

    box: np.ndarray
    score: float
    handedness: str | None = None
    keypoints: np.ndarray | None = None
    mask: np.ndarray | None = None
    grasp_point_camera: np.ndarray | None = None
    detector: str | None = None
    keypoint_scores: np.ndarray | None = None
    keypoints_metric: np.ndarray | None = None


# ------------------------------------------------------------------------------------------------
# helpers shared by all detectors
# ------------------------------------------------------------------------------------------------

def box_from_keypoints(keypoints: np.ndarray, width: int, height: int, pad: float = 0.1) -> np.ndarray | None:
    """[x0, y0, x1, y1] pixels around finite ``keypoints`` (K, 2), widened by ``pad`` x its larger side, clipped."""
    kp = np.asarray(keypoints, dtype=float).reshape(-1, 2)
    kp = kp[np.all(np.isfinite(kp), axis=1)]
    if len(kp) < 2:
        return None
    lo, hi = kp.min(axis=0), kp.max(axis=0)
    m = pad * float(max(hi - lo))
    box = np.array([lo[0] - m, lo[1] - m, hi[0] + m + 1, hi[1] + m + 1])
    return _clip_box(box, width, height)


def _clip_box(box: np.ndarray, width: int, height: int) -> np.ndarray | None:
    b = np.array([np.clip(box[0], 0, width), np.clip(box[1], 0, height),
                  np.clip(box[2], 0, width), np.clip(box[3], 0, height)], dtype=float)
    if b[2] <= b[0] or b[3] <= b[1]:
        return None
    return b


def lift_box_center(depth: np.ndarray | None, K: np.ndarray, box: np.ndarray,
                    uv: np.ndarray | None = None) -> np.ndarray | None:
    """The thesis baseline: camera-frame point (m) at the box centre (or pixel ``uv``) lifted with robust depth."""
    if depth is None:
        return None
    u, v = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])) if uv is None else (float(uv[0]), float(uv[1]))
    z = robust_depth(depth, u, v, radius=4, box=box)
    if z is None:
        return None
    return np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])


def _keypoint_grasp_pixel(kp: np.ndarray) -> np.ndarray | None:
    """Pixel of the grasp point from MediaPipe keypoints: the finger roots (MCPs 5, 9, 13, 17) towards the wrist."""
    pts = kp[[5, 9, 13, 17]]
    ok = np.all(np.isfinite(pts), axis=1)
    if not ok.any():
        return None
    mcp = pts[ok].mean(axis=0)
    wrist = kp[0]
    return mcp if not np.all(np.isfinite(wrist)) else 0.8 * mcp + 0.2 * wrist


# ------------------------------------------------------------------------------------------------
