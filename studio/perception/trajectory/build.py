"""The grasp-point trajectory: 2D hand points lifted to 3D, cleaned and smoothed, cut into phases.

Lifting is the thesis' ``P_c = Z K^-1 [u v 1]`` and ``P_w = R P_c + t`` with ``T_world_camera = [R t]``;
the depth Z is read robustly (a quantile of the valid readings in a patch, growing when the patch is a
hole, then neighbouring frames). With the hand-pose stage's output (``handpose``) the detector's
points are first replaced by the hand's keypoint grasp point where it is trusted
(:mod:`studio.perception.trajectory.hand_point`). Smoothing is zero-phase: outside contact windows a
Savitzky-Golay fit per segment (the ends are fitted, not lagged); inside them a running median
(``contact_median_frames``), robust to a few wrong frames and keeping a step (the hand closing, the
object lifted off) sharp, where a polynomial fit would spread it over its window. World frame, metres.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from scipy.ndimage import median_filter
from scipy.signal import savgol_filter

from studio.perception.geometry import robust_depth
from studio.perception.trajectory.hand_point import HandPoints, hand_points
from studio.perception.trajectory.part import _follow_part_memo
from studio.perception.trajectory.settings import TrajectorySettings
from studio.transforms import apply, unproject


@dataclass
class Trajectory:
    """Per-frame world points (N, 3) with NaN rows where unknown, the phase of each frame, and the
    frames whose depth came from a neighbour or was missing."""

    world: np.ndarray
    phase: list[str]
    depth_from_neighbour: list[int]
    jumps: list[int]
    followed_part: list[list[int]] | None = None     # windows whose grasp point was carried with a hinged part
    hand_points: HandPoints | None = None            # where each frame's point came from (keypoints or detector)

    def frames(self) -> list[int]:
        return [int(k) for k in np.nonzero(np.all(np.isfinite(self.world), axis=1))[0]]


def image_point(det, mode: str) -> tuple[float, float] | None:
    """The pixel (u, v) that stands for the hand in a detection (an object with ``box``, ``keypoints``)."""
    if det is None:
        return None
    if mode == "keypoints" and getattr(det, "keypoints", None) is not None:
        kp = np.asarray(det.keypoints, dtype=float)
        if kp.shape == (21, 2) and np.all(np.isfinite(kp[[4, 8]])):
            u, v = 0.5 * (kp[4] + kp[8])
            return float(u), float(v)
    b = det.box
    return float(0.5 * (b[0] + b[2])), float(0.5 * (b[1] + b[3]))


def lift(hand_dets: Sequence, depth_at, K: np.ndarray, T_world_camera: np.ndarray,
         settings: TrajectorySettings) -> tuple[np.ndarray, list[int]]:
    """World points (N, 3) of the hand per frame (NaN where no hand or no depth).

    ``depth_at(k)`` returns frame k's metric depth (H, W) or None. Returns the points and the frames
    whose depth was borrowed from a neighbouring frame.
    """
    n = len(hand_dets)
    out = np.full((n, 3), np.nan)
    borrowed: list[int] = []
    uvs: list[tuple[float, float] | None] = []
    for k, det in enumerate(hand_dets):
        if det is not None and settings.point == "detector" and getattr(det, "grasp_point_camera", None) is not None:
            out[k] = apply(T_world_camera, np.asarray(det.grasp_point_camera, dtype=float))
            uvs.append(None)
        else:
            uvs.append(image_point(det, "keypoints" if settings.point == "keypoints" else "box_center"))
    cache: dict[int, np.ndarray | None] = {}

    def depth(k: int):
        if k not in cache:
            cache[k] = depth_at(k)
        return cache[k]

    for k, uv in enumerate(uvs):
        if uv is None:
            continue
        box = hand_dets[k].box
        z = None
        d = depth(k)
        if d is not None:
            z = robust_depth(d, uv[0], uv[1], settings.depth_patch_px, box, quantile=settings.depth_quantile)
        if z is None:
            for off in range(1, settings.neighbour_frames + 1):
                for j in (k - off, k + off):
                    if 0 <= j < n and (dj := depth(j)) is not None:
                        z = robust_depth(dj, uv[0], uv[1], settings.depth_patch_px, box, quantile=settings.depth_quantile)
                        if z is not None:
                            break
                if z is not None:
                    borrowed.append(k)
                    break
        if z is not None:
            out[k] = apply(T_world_camera, unproject(K, np.array(uv), np.array(z)))
    return out, borrowed


def drop_jumps(points: np.ndarray, max_dev: float, half: int = 3) -> tuple[np.ndarray, list[int]]:
    """Hampel-style: a point farther than ``max_dev`` (m) from the median of its neighbours becomes NaN."""
    out = points.copy()
    jumps = []
    n = len(points)
    for k in range(n):
        if not np.all(np.isfinite(points[k])):
            continue
        seg = points[max(0, k - half):k + half + 1]
        seg = seg[np.all(np.isfinite(seg), axis=1)]
        if len(seg) >= 3 and np.linalg.norm(points[k] - np.median(seg, axis=0)) > max_dev:
            out[k] = np.nan
            jumps.append(k)
    return out, jumps


def segments(valid: np.ndarray, cuts: Sequence[int] = ()) -> list[tuple[int, int]]:
    """Runs [a, b) of consecutive valid frames, also split at the frames in ``cuts``."""
    cutset = set(int(c) for c in cuts)
    out = []
    start = None
    for k in range(len(valid) + 1):
        end_here = k == len(valid) or not valid[k] or (k in cutset and start is not None)
        if start is not None and end_here:
            out.append((start, k))
            start = None
        if k < len(valid) and valid[k] and start is None:
            start = k
    return out


def smooth(points: np.ndarray, window: int, order: int, cuts: Sequence[int] = ()) -> np.ndarray:
    """Zero-phase Savitzky-Golay smoothing of each valid segment (split at ``cuts``); gaps of a few frames
    inside a segment stay NaN. Segments shorter than the window are smoothed with a shorter window."""
    out = points.copy()
    valid = np.all(np.isfinite(points), axis=1)
    if window <= 1:
        return out
    for a, b in segments(valid, cuts):
        m = b - a
        w = min(window | 1, m if m % 2 else m - 1)
        if w <= order:
            continue
        out[a:b] = savgol_filter(points[a:b], w, order, axis=0, mode="interp")
    return out


def phases(n: int, windows: Sequence[Sequence[int]]) -> list[str]:
    """'approach' before the first contact window, 'contact' inside windows, 'transfer' between them,
    'withdraw' after the last; 'none' everywhere without windows."""
    if not windows:
        return ["none"] * n
    out = []
    first, last = windows[0][0], windows[-1][1]
    for k in range(n):
        if any(s <= k <= e for s, e in windows):
            out.append("contact")
        elif k < first:
            out.append("approach")
        elif k > last:
            out.append("withdraw")
        else:
            out.append("transfer")
    return out


def smooth_windows(points: np.ndarray, windows: Sequence[Sequence[int]], frames: int) -> np.ndarray:
    """``points`` (N, 3) with each valid run inside a contact window [s, e] replaced by its running median
    over ``frames`` (odd; edges repeat the end value); 1 leaves them as they are. Per axis: a step in
    the input stays a step, within one frame."""
    out = points.copy()
    if frames <= 1:
        return out
    valid = np.all(np.isfinite(points), axis=1)
    for s, e in windows:
        s, e = max(0, int(s)), min(len(points), int(e) + 1)
        for a, b in segments(valid[s:e]):
            out[s + a:s + b] = median_filter(points[s + a:s + b], size=(frames | 1, 1), mode="nearest")
    return out


def with_hand_points(hand_dets: Sequence, handpose, T_world_camera: np.ndarray, settings: TrajectorySettings,
                     windows: Sequence[Sequence[int]] = ()) -> tuple[list, HandPoints | None]:
    """``hand_dets`` with each grasp point replaced by :func:`hand_points`' (copies; the inputs are not
    changed) and those points; the detections as they are without keypoints or when switched off."""
    if handpose is None or not settings.hand_keypoints or settings.point != "detector":
        return list(hand_dets), None
    hp = hand_points(hand_dets, handpose, T_world_camera, settings.keypoint_min_palm_measured,
                     settings.keypoint_bridge_frames, windows, settings.keypoint_min_measured,
                     settings.keypoint_agree_m)
    out = list(hand_dets)
    for k, d in enumerate(hand_dets):
        if d is not None and hp.source[k] != "none":
            out[k] = copy.copy(d)          # shallow: the box, mask and keypoints are shared, not changed
            out[k].grasp_point_camera = hp.camera[k].copy()
    return out, hp


def build_trajectory(hand_dets: Sequence, depth_at, K: np.ndarray, T_world_camera: np.ndarray,
                     windows: Sequence[Sequence[int]], settings: TrajectorySettings,
                     object_boxes: Sequence | None = None, handpose=None) -> Trajectory:
    """Take the keypoints' grasp point where trusted (``handpose``:
    :class:`~studio.perception.handpose.stage.HandPoses` or None), lift, carry grasp points with a held
    hinged part (``follow_part``, needs ``object_boxes``), drop jumps, smooth (segments split at the window
    ends; a running median inside windows), and label phases."""
    hand_dets, hp = with_hand_points(hand_dets, handpose, T_world_camera, settings, windows)
    pts, borrowed = lift(hand_dets, depth_at, K, T_world_camera, settings)
    followed: list[list[int]] = []
    if settings.follow_part and object_boxes is not None and settings.point == "detector":
        for w in windows:
            carried, _why = _follow_part_memo(hand_dets, depth_at, K, w, object_boxes, settings)
            if not carried:
                continue
            for k, p in carried.items():
                pts[k] = apply(T_world_camera, p)
            followed.append([int(w[0]), int(w[1])])
    pts, jumps = drop_jumps(pts, settings.outlier_m)
    cuts = [w[0] for w in windows] + [w[1] + 1 for w in windows]
    raw = pts
    pts = smooth(pts, settings.smoothing_window, settings.smoothing_order, cuts)
    if settings.contact_median_frames > 1:
        inside = smooth_windows(raw, windows, settings.contact_median_frames)
        for s, e in windows:
            pts[max(0, s):e + 1] = inside[max(0, s):e + 1]
    return Trajectory(world=pts, phase=phases(len(hand_dets), windows), depth_from_neighbour=borrowed, jumps=jumps,
                      followed_part=followed, hand_points=hp)
