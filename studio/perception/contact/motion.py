"""Motion cues: the hand slowing (its 3D speed) and the object moving with the hand while held (co-motion).

Why: a grasp is a hand that slows onto the object, then moves it; a hand passing over never slows and
never moves it; a push moves it along the table without lifting it. All in metres of the camera frame
(any fixed frame works: only displacements are used).
"""

from __future__ import annotations

import numpy as np

from studio.perception.contact.boxes import hand_speed, rolling_median

__all__ = ["hand_speed", "slowest_ratio", "comotion_ratio", "object_rise_m", "object_moved_m", "push_alignment"]


def slowest_ratio(points: np.ndarray, s: int, e: int) -> float:
    """The hand's slowest speed in [s, e] as a fraction of its fast (90th percentile) speed there: near 0 for
    a hand that rests on the object, near 1 for one that passes over it; NaN when unknown."""
    sp = rolling_median(hand_speed(points), 3)[s:e + 1]
    sp = sp[np.isfinite(sp)]
    if sp.size < 3:
        return float("nan")
    fast = float(np.percentile(sp, 90))
    return float(sp.min() / fast) if fast > 0 else float("nan")


def _median_near(x: np.ndarray, lo: int, hi: int) -> np.ndarray | None:
    """Median of the known rows of x[lo:hi + 1] (clipped), None without any."""
    seg = x[max(0, lo):min(len(x), hi + 1)]
    seg = seg[np.all(np.isfinite(seg), axis=1)]
    return np.median(seg, axis=0) if len(seg) else None


def comotion_ratio(hand: np.ndarray, obj: np.ndarray, s: int, e: int, min_move_m: float, pad: int = 5) -> float:
    """How much of the hand's displacement over [s, e] the object shares: the object centre's net
    displacement (from around s to around e, ``pad`` frames) projected on the hand's, over the hand's
    (1 = it moved with the hand, 0 = it stayed). NaN when the hand moved less than ``min_move_m`` or either
    is unknown there. Net displacements: the descent onto the object and the lift off it do not count
    against it, only where the hand took it."""
    h0, h1 = _median_near(hand, s, s + 2), _median_near(hand, e - 2, e)
    o0, o1 = _median_near(obj, s - pad, s), _median_near(obj, e, e + pad)
    if h0 is None or h1 is None or o0 is None or o1 is None:
        return float("nan")
    dh, do = h1 - h0, o1 - o0
    n2 = float(dh @ dh)
    return float(do @ dh) / n2 if n2 >= min_move_m ** 2 else float("nan")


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


HAND_OFFSET_FLOOR_M = 0.02   # a hand closer than this to the object's centre, along the table, is over it


def push_alignment(hand: np.ndarray, obj: np.ndarray, up: np.ndarray | None, s: int, e: int, min_move_m: float,
                   pad: int = 5) -> float:
    """Whether the object moved away from the hand, as a push moves it: the cosine, in the table plane (``up``:
    its unit normal, same frame as the points), between the object centre's net displacement over [s, e]
    (from around s to around e, ``pad`` frames) and the direction from the hand (median of its first frames
    in the window) to the object there. An open hand pushes an object only away from itself (within the
    friction cone of its contact, about 45 degrees): a push reads near 1; an object taken sideways or towards
    the hand, or a hand over the object (closer than ``HAND_OFFSET_FLOOR_M`` along the table: the offset is
    divided by at least that), was held. NaN when unknown or when the object moved less than ``min_move_m``."""
    if up is None:
        return float("nan")
    h0 = _median_near(hand, s, s + 2)
    o0, oin, o1 = _median_near(obj, s - pad, s), _median_near(obj, s, s + 2), _median_near(obj, e, e + pad)
    if h0 is None or o0 is None or o1 is None:
        return float("nan")
    n = np.asarray(up, float)
    d = o1 - o0
    d = d - (d @ n) * n
    r = (o0 if oin is None else oin) - h0
    r = r - (r @ n) * n
    dn = float(np.linalg.norm(d))
    if dn < min_move_m:
        return float("nan")
    return float(r @ d) / (max(float(np.linalg.norm(r)), HAND_OFFSET_FLOOR_M) * dn)


def moving_together(hand: np.ndarray, obj: np.ndarray, ratio: float, min_move_m: float, half: int = 3) -> np.ndarray:
    """Per frame: the object moves with the hand there -- over frames k - ``half`` .. k + ``half`` the hand
    moved at least ``min_move_m`` and the object's centre moved at least ``ratio`` of the hand's displacement
    along it. False where either is unknown."""
    n = len(hand)
    out = np.zeros(n, bool)
    for k in range(half, n - half):
        dh, do = hand[k + half] - hand[k - half], obj[k + half] - obj[k - half]
        if not (np.all(np.isfinite(dh)) and np.all(np.isfinite(do))):
            continue
        n2 = float(dh @ dh)
        out[k] = n2 >= min_move_m ** 2 and float(do @ dh) / n2 >= ratio
    return out
