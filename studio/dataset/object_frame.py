"""Object-relative paths for generalising demos whose objects stand at different places.

A demo's grasp-point path is expressed relative to a moving origin (world frame, z up, metres, translation
only): the object's position at the grasp (its footprint centre on the table, from depth) up to the start
of the first contact window, the target's position (where the object rests after the last contact window
ends) from then on, and a linear blend between the two during contact. So the reach is learned relative to
the object, the placing relative to the target, and a motion model fitted on such paths transfers to a
scene with the object and target elsewhere by adding that scene's origin curve back
(:func:`origin_curve`). The object's yaw is not used: the grasp point's offset is learned in world axes
(the robot's grasp orientation comes from the retargeting, not from this path).

The object's position comes from the depth inside its box (:func:`studio.perception.object3d.object_points`
and ``estimate_object``, the same estimate the simulation uses) in the frame nearest to the grasp, before it,
where the hand's box does not cover the object's box; the target's in the frame nearest after the release.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from studio.errors import StudioError


def origin_curve(n: int, windows: Sequence[Sequence[int]], object_xyz: np.ndarray, target_xyz: np.ndarray,
                 first: int = 0) -> np.ndarray:
    """(n, 3) origin of frames ``first .. first+n-1``: the object up to the first window's start, the target
    from the last window's end, linear in between (the object alone when there is no window)."""
    o, p = np.asarray(object_xyz, float), np.asarray(target_xyz, float)
    k = np.arange(first, first + n, dtype=float)
    if not windows:
        return np.repeat(o[None], n, axis=0)
    s, e = float(windows[0][0]), float(windows[-1][1])
    w = np.clip((k - s) / max(e - s, 1.0), 0.0, 1.0)[:, None]
    return (1.0 - w) * o + w * p


def _free(extraction, k: int) -> bool:
    ob, hb = extraction.object_boxes[k], extraction.hand_boxes[k]
    return ob is not None and (hb is None or hb[0] > ob[2] or hb[2] < ob[0] or hb[1] > ob[3] or hb[3] < ob[1])


def _position(bundle, extraction, frames) -> tuple[np.ndarray, int] | None:
    from studio.perception.object3d import estimate_object, object_points

    for k in frames:
        if not _free(extraction, k):
            continue
        pts = object_points(bundle.depth(k), bundle.meta.K, bundle.meta.T_world_camera, extraction.object_boxes[k],
                            extraction.table_height)
        est = estimate_object(pts, extraction.table_height)
        if est is not None:
            return est.T_world_object[:3, 3].copy(), k
    return None


def object_anchors(bundle, extraction, demo_id: str = "") -> tuple[np.ndarray, np.ndarray]:
    """(object position at the grasp, target position after the release), world metres, of one demo.

    Raises :class:`StudioError` (naming the demo and the fix) when the object is never seen free of the
    hand before the grasp or there is no table plane."""
    if extraction.table_height is None:
        raise StudioError(f"demo {demo_id}: no table plane in the depth, so the object's position is unknown; "
                          "check its depth or generalise with --frame world")
    windows = extraction.contact_windows
    if not windows:
        raise StudioError(f"demo {demo_id}: no contact window; draw one in the studio to include it")
    s, e, n = int(windows[0][0]), int(windows[-1][1]), extraction.n_frames
    before = _position(bundle, extraction, range(min(s, n - 1), -1, -1))
    if before is None:
        raise StudioError(f"demo {demo_id}: the object is never seen without the hand in front of it before the "
                          "grasp; fix its box on a frame before the grasp, or generalise with --frame world")
    after = _position(bundle, extraction, range(min(e + 1, n - 1), n))
    target = before[0] if after is None else after[0]      # not seen after the release: it stayed (e.g. a lid)
    return before[0], target
