"""The grasp-point trajectory: 2D hand points lifted to 3D, cleaned and smoothed, cut into phases.

Lifting is the thesis' ``P_c = Z K^-1 [u v 1]`` and ``P_w = R P_c + t`` with ``T_world_camera = [R t]``;
the depth Z is read robustly (a quantile of the valid readings in a patch, growing when the patch is a
hole, then neighbouring frames). Smoothing is zero-phase (Savitzky-Golay fitted per segment, so the
ends are fitted, not lagged). World frame, metres.

A hand holding a hinged part of a larger object (a lid's handle: :func:`studio.perception.contact.grasp_kind`
says "part") moves rigidly with it, while the hand detector's grasp point drifts as the hand turns with
the lid (the visible side of the hand changes). With ``follow_part`` (and the object boxes given), the
lid is tracked in depth and its hinge fitted (:mod:`studio.perception.object3d`); the grasp point found
while the lid is still nearly closed (the detector's points back-turned to angle 0 over the frames below
``part_rest_deg``, their median) is carried along the lid's measured angle. The detector's own points
stay where the lid is not found, does not turn by ``part_min_turn_deg``, or the carried point disagrees
with the detector by more than ``part_max_disagreement_m`` (median) *and* falls outside the hand's box in
more than 1 - ``part_min_in_box`` of the frames (the detector's 3D point can drift 4-5 cm in depth as
the hand turns while its box stays on the hand: box_open seed 115, 31.1 -> 9.3 mm); lid planes seen on
few points (edge-on) are replaced by interpolating the angle in time. Frames where the hand is hidden
by the lid (a window the contact stage holds through, :func:`studio.perception.contact.hidden_hold`)
get the carried point too: seeds 107 / 112 / 119 16.7 / 29.5 / 24.9 -> 9.2 / 21.5 / 16.9 mm (the rest is
the detector's point at rest, 16-22 mm off there, carried as it is).

Measured (synthetic box_open, 150 frames, built-in hand detector, ``studio evaluate`` per bundle): grasp
RMS inside the true contact windows, RMS over seeds 0-4 19.5 -> 8.1 mm (per seed 9.9 / 10.9 / 5.8 /
6.5 / 5.7), fresh seeds 10-14 15.8 -> 9.1 mm (7.8 / 10.2 / 7.5 / 10.7 / 9.1); seed 5 18.3 -> 8.1 mm, a
90-frame demo 11.9 -> 6.6 mm. pick_place (enclosing grasps, never followed) unchanged at 5.5 mm. What is
left: the detector's grasp point at rest (5-10 mm off, mostly along the handle) is carried as it is,
and true-window frames the contact stage leaves out (the window's end is often found 1-2 frames early)
keep the detector's drifted points (25-40 mm). 0.25-0.4 s CPU per followed window, memoised per
bundle and inputs (a contact-threshold edit on box_open: 667 -> ~25 ms).
Limits: one hinge (a lid, a door), seen as a plate of ``part_thickness_m``; a drawer (sliding), a
part too small to give a plane (a knob), or a lid hidden by the hand keeps the detector's points.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.signal import savgol_filter

from studio.perception.contact import grasp_kind
from studio.perception.geometry import robust_depth
from studio.memo import Memo
from studio.perception.object3d import fit_hinge, part_angles, track_part_planes
from studio.transforms import apply, unproject


class TrajectorySettings(BaseModel):
    """How the grasp point is chosen, lifted and smoothed."""

    model_config = ConfigDict(extra="forbid")
    point: Literal["detector", "box_center", "keypoints"] = Field(
        "detector", description="'detector' = the hand detector's own 3D grasp point when it gives one, "
        "'box_center' = the hand box centre (the thesis), 'keypoints' = between thumb and index tips")
    depth_patch_px: int = Field(4, ge=0, le=50, description="half-size of the depth patch read around the point")
    depth_quantile: float = Field(0.5, ge=0.0, le=1.0, description="quantile of the patch's depths (0.5 = median)")
    neighbour_frames: int = Field(5, ge=0, le=60, description="frames searched either side when depth is missing")
    outlier_m: float = Field(0.05, ge=0.001, le=1.0, description="a point this far from its neighbours' median is a jump and dropped")
    smoothing_window: int = Field(7, ge=1, le=61, description="Savitzky-Golay window in frames (1 = no smoothing)")
    smoothing_order: int = Field(2, ge=1, le=5, description="Savitzky-Golay polynomial order")
    follow_part: bool = Field(True, description="a hand holding a hinged part (a lid) moves with it: carry the "
                              "grasp point found at the start of contact along the lid's motion measured in depth")
    part_thickness_m: float = Field(0.008, ge=0.0, le=0.05, description="the lid's assumed thickness (m): its two "
                                    "faces' distance, a weak prior of the hinge fit")
    part_min_turn_deg: float = Field(15.0, ge=1.0, le=180.0, description="the lid must turn this much (deg) to be "
                                     "followed")
    part_rest_deg: float = Field(15.0, ge=1.0, le=90.0, description="the grasp point is read from the frames "
                                 "where the lid has turned less than this (deg)")
    part_min_support: float = Field(0.3, ge=0.0, le=1.0, description="lid planes on fewer points than this "
                                    "fraction of the median (seen nearly edge-on) are replaced by interpolation")
    part_max_disagreement_m: float = Field(0.03, ge=0.001, le=0.5, description="the carried grasp point is used "
                                           "when its median distance to the detector's is below this (m) ...")
    part_min_in_box: float = Field(0.9, ge=0.0, le=1.0, description="... or when it projects into the hand's box "
                                   "(widened by 10 %) in at least this fraction of the frames the hand is seen (the "
                                   "detector's 3D point drifts as the hand turns, its box stays on the hand; "
                                   "1 = only the distance)")


@dataclass
class Trajectory:
    """Per-frame world points (N, 3) with NaN rows where unknown, the phase of each frame, and the
    frames whose depth came from a neighbour or was missing."""

    world: np.ndarray
    phase: list[str]
    depth_from_neighbour: list[int]
    jumps: list[int]
    followed_part: list[list[int]] | None = None     # windows whose grasp point was carried with a hinged part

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


def _robust_angles(angles: dict[int, float], max_dev: float, half: int = 3) -> dict[int, float]:
    """Angles (rad) per frame without the ones farther than ``max_dev`` from their neighbours' median."""
    ks = sorted(angles)
    out = {}
    for i, k in enumerate(ks):
        near = [angles[j] for j in ks[max(0, i - half):i + half + 1]]
        if len(near) < 3 or abs(angles[k] - float(np.median(near))) <= max_dev:
            out[k] = angles[k]
    return out


def follow_part(hand_dets: Sequence, depth_at, K: np.ndarray, window: Sequence[int], object_boxes: Sequence,
                settings: TrajectorySettings) -> tuple[dict[int, np.ndarray], str]:
    """Camera-frame grasp points (m) per frame of ``window`` carried with the hinged part the hand holds,
    and why none are given ("" when some are). Pure apart from reading depth through ``depth_at``."""
    s, e = int(window[0]), int(window[1])
    hand_boxes = [None if d is None else d.box for d in hand_dets]
    if grasp_kind(hand_boxes, object_boxes, s) != "part":
        return {}, "not a part grasp"
    det = {k: np.asarray(hand_dets[k].grasp_point_camera, float) for k in range(s, e + 1)
           if hand_dets[k] is not None and getattr(hand_dets[k], "grasp_point_camera", None) is not None}
    starts = [k for k in range(s, e + 1) if k in det and object_boxes[k] is not None]
    if not starts:
        return {}, "no grasp point or object box"
    s0 = starts[0]
    early = [det[k] for k in range(s0, min(e, s0 + 4) + 1) if k in det]
    grasp0 = np.median(early, axis=0)
    planes = track_part_planes(depth_at, K, list(range(s0, e + 1)), grasp0, hand_boxes, object_boxes,
                               thickness_m=settings.part_thickness_m)
    hinge = fit_hinge(planes, grasp0, settings.part_thickness_m, min_span_deg=settings.part_min_turn_deg)
    if hinge is None:
        return {}, "no part turning about a hinge"
    if hinge.residual_m > 0.006 or hinge.planarity > 0.1:
        return {}, f"the part's planes fit no hinge (residual {hinge.residual_m * 1000:.1f} mm)"
    # planes seen on few points (the lid nearly edge-on) are the least sure: their angles are interpolated
    ang = _robust_angles(part_angles(planes, hinge, settings.part_min_support), np.radians(6.0))
    ks = np.array(sorted(ang))
    # the lid does not move before the hand holds it: the window's first frames take the first angle found
    frames = np.arange(s0, ks[-1] + 1)
    a_all = dict(zip(frames.tolist(), np.interp(frames, ks, [ang[k] for k in ks]).tolist()))
    rest = np.radians(settings.part_rest_deg)
    back = [hinge.carry(det[k], -a) for k, a in a_all.items() if k in det and abs(a) < rest]
    if not back:
        return {}, "the part never rests"
    p_ref = np.median(back, axis=0)
    out = {k: hinge.carry(p_ref, a) for k, a in a_all.items()}
    dis = [np.linalg.norm(out[k] - det[k]) for k in out if k in det]
    if not dis:
        return {}, "the carried grasp point disagrees with the hand's"
    if (float(np.median(dis)) > settings.part_max_disagreement_m
            and (settings.part_min_in_box >= 1.0 or in_box_fraction(out, hand_boxes, K) < settings.part_min_in_box)):
        return {}, "the carried grasp point disagrees with the hand's"
    return out, ""


def in_box_fraction(points: dict[int, np.ndarray], hand_boxes: Sequence, K: np.ndarray, margin: float = 0.1) -> float:
    """The fraction of frames with a hand box in which the camera-frame point (m) of that frame projects
    into the box widened by ``margin`` of its size on each side (0 without such frames)."""
    inside = []
    for k, p in points.items():
        b = hand_boxes[k] if 0 <= k < len(hand_boxes) else None
        if b is None or not p[2] > 0:
            continue
        u, v = (np.asarray(K, float) @ p)[:2] / p[2]
        mw, mh = margin * (b[2] - b[0]), margin * (b[3] - b[1])
        inside.append(b[0] - mw <= u <= b[2] + mw and b[1] - mh <= v <= b[3] + mh)
    return float(np.mean(inside)) if inside else 0.0


_PART_MEMO = Memo(16)   # follow_part's (carried points, why) by _part_key


def _part_key(hand_dets: Sequence, depth_at, K: np.ndarray, window: Sequence[int], object_boxes: Sequence,
              settings: TrajectorySettings) -> str | None:
    """What :func:`follow_part` depends on, hashed: the depth source (a bundle's folder), the window, the
    boxes and grasp points from 10 frames before it to its end, K and the settings. None when the depth
    source is not a bundle's bound method (then nothing is memoised)."""
    owner = getattr(depth_at, "__self__", None)
    root = getattr(owner, "root", None)
    if root is None:
        return None
    s, e = int(window[0]), int(window[1])
    h = hashlib.sha256()
    h.update(f"{root}|{id(owner)}|{getattr(depth_at, '__name__', '')}|{s}|{e}|{settings.model_dump_json()}".encode())
    h.update(np.asarray(K, float).tobytes())
    for k in range(max(0, s - 10), min(len(hand_dets), e + 1)):
        d = hand_dets[k]
        for a in (None if d is None else d.box, None if d is None else getattr(d, "grasp_point_camera", None),
                  object_boxes[k]):
            h.update(b"-" if a is None else np.asarray(a, float).tobytes())
    return h.hexdigest()


def _follow_part_memo(hand_dets, depth_at, K, window, object_boxes, settings):
    """:func:`follow_part`, memoised (16 windows) so that an edit that leaves a window alone re-runs in ms."""
    key = _part_key(hand_dets, depth_at, K, window, object_boxes, settings)
    hit = _PART_MEMO.get(key) if key is not None else None
    if hit is not None:
        return {k: p.copy() for k, p in hit[0].items()}, hit[1]
    carried, why = follow_part(hand_dets, depth_at, K, window, object_boxes, settings)
    if key is not None:
        _PART_MEMO.put(key, ({k: p.copy() for k, p in carried.items()}, why))
    return carried, why


def build_trajectory(hand_dets: Sequence, depth_at, K: np.ndarray, T_world_camera: np.ndarray,
                     windows: Sequence[Sequence[int]], settings: TrajectorySettings,
                     object_boxes: Sequence | None = None) -> Trajectory:
    """Lift, carry grasp points with a held hinged part (``follow_part``, needs ``object_boxes``), drop
    jumps, smooth (segments split at the window ends), and label phases."""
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
    pts = smooth(pts, settings.smoothing_window, settings.smoothing_order, cuts)
    return Trajectory(world=pts, phase=phases(len(hand_dets), windows), depth_from_neighbour=borrowed, jumps=jumps,
                      followed_part=followed)
