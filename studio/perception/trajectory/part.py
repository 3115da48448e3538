"""A hand holding a hinged part carries the grasp point with the part.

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
from typing import Sequence

import numpy as np

from studio.memo import Memo
from studio.perception.contact import grasp_kind
from studio.perception.object3d import fit_hinge, part_angles, track_part_planes
from studio.perception.trajectory.settings import TrajectorySettings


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
    a_all = dict(zip(frames.tolist(), np.interp(frames, ks, [ang[k] for k in ks]).tolist(), strict=True))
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
