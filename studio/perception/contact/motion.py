"""Motion cues: the hand slowing (its 3D speed) and the object moving with the hand while held (co-motion).

Why: a grasp is a hand that slows onto the object, then moves it; a hand passing over never slows and
never moves it; a push moves it along the table without lifting it. All in metres of the camera frame
(any fixed frame works: only displacements are used).
"""

from __future__ import annotations

import numpy as np

from studio.perception.contact.boxes import hand_speed, rolling_median

__all__ = ["hand_speed", "slowest_ratio", "comotion_ratio", "object_rise_m", "object_moved_m"]


def slowest_ratio(points: np.ndarray, s: int, e: int) -> float:
    """The hand's slowest speed in [s, e] as a fraction of its fast (90th percentile) speed there: near 0 for
    a hand that rests on the object, near 1 for one that passes over it; NaN when unknown."""
    sp = rolling_median(hand_speed(points), 3)[s:e + 1]
    sp = sp[np.isfinite(sp)]
    if sp.size < 3:
        return float("nan")
    fast = float(np.percentile(sp, 90))
    return float(sp.min() / fast) if fast > 0 else float("nan")


def comotion_ratio(hand: np.ndarray, obj: np.ndarray, s: int, e: int, min_move_m: float) -> float:
    """How much of the hand's displacement the object shares over [s, e]: the median over frames where the
    hand has moved at least ``min_move_m`` from its position at the first known frame of the projection of
    the object centre's displacement on the hand's, divided by the hand's (1 = moves with the hand, 0 = stays).
    NaN when the hand never moves that far or either is unknown."""
    idx = [k for k in range(s, e + 1) if np.all(np.isfinite(hand[k])) and np.all(np.isfinite(obj[k]))]
    if len(idx) < 3:
        return float("nan")
    h0, o0 = hand[idx[0]], obj[idx[0]]
    ratios = []
    for k in idx[1:]:
        dh, do = hand[k] - h0, obj[k] - o0
        n2 = float(dh @ dh)
        if n2 >= min_move_m ** 2:
            ratios.append(float(do @ dh) / n2)
    return float(np.median(ratios)) if ratios else float("nan")


def object_moved_m(obj: np.ndarray, s: int, e: int, pad: int = 10) -> float:
    """How far (m) the object's centre is from where it was before the window (median of the ``pad`` known
    frames before s, else the first in it) at its farthest in [s, e + pad]; NaN when unknown."""
    n = len(obj)
    ok = np.all(np.isfinite(obj), axis=1)
    before = [k for k in range(max(0, s - pad), s + 1) if ok[k]] or [k for k in range(s, min(n, e + 1)) if ok[k]][:3]
    inside = [k for k in range(s, min(n, e + pad + 1)) if ok[k]]
    if not before or not inside:
        return float("nan")
    ref = np.median(obj[before], axis=0)
    return float(np.max(np.linalg.norm(obj[inside] - ref, axis=1)))


def object_rise_m(top: np.ndarray, s: int, e: int, pad: int = 10) -> float:
    """How far (m) the object's top rose over [s, e] above its height before the window (median of the
    ``pad`` known frames before s): a lifted object (or an opened lid) rises, a pushed one does not."""
    before = top[max(0, s - pad):s + 1]
    before = before[np.isfinite(before)]
    inside = top[s:e + 1]
    inside = inside[np.isfinite(inside)]
    if not before.size or not inside.size:
        return float("nan")
    return float(np.percentile(inside, 90) - np.median(before))
