"""Aperture cue: the hand closing onto the object and opening to let go.

Why: fingers close around what they grasp; a push or a pass-over keeps the hand's shape. Without
keypoints the aperture is the hand's metric size (box side x depth / focal, m: closing shrinks it);
with 3D keypoints (MediaPipe order, 21 x 3, m) it is the thumb tip to index tip distance.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from studio.perception.contact.boxes import metric_hand_size

__all__ = ["metric_hand_size", "keypoint_aperture", "closing_fraction"]

THUMB_TIP, INDEX_TIP = 4, 8


def keypoint_aperture(keypoints_3d: Sequence[np.ndarray | None]) -> np.ndarray:
    """Thumb tip to index tip distance (m) per frame from (21, 3) keypoints; NaN when unknown."""
    out = np.full(len(keypoints_3d), np.nan)
    for k, kp in enumerate(keypoints_3d):
        if kp is not None:
            kp = np.asarray(kp, float)
            d = kp[THUMB_TIP] - kp[INDEX_TIP]
            if np.all(np.isfinite(d)):
                out[k] = float(np.linalg.norm(d))
    return out


def closing_fraction(aperture: np.ndarray, s: int, e: int, before: int = 15) -> float:
    """How much the hand closed at contact: 1 - (median aperture in the first half of [s, e]) / (largest
    aperture in the ``before`` frames before s). ~0 for a hand that keeps its shape; NaN when unknown."""
    pre = aperture[max(0, s - before):s + 1]
    pre = pre[np.isfinite(pre)]
    mid = aperture[s:s + max(2, (e - s + 1) // 2)]
    mid = mid[np.isfinite(mid)]
    if not pre.size or not mid.size or not float(pre.max()) > 0:
        return float("nan")
    return float(1.0 - np.median(mid) / pre.max())
