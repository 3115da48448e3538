"""The trajectory's grasp point from the hand's 3D keypoints where they are trusted, else the detector's.

The hand-pose stage (:mod:`studio.perception.handpose`) gives per frame 21 keypoints in 3D, each flagged
by how it was placed (:class:`~studio.perception.handpose.lift.KeypointSource`), and the gripper read
from them (:func:`~studio.perception.handpose.gripper.hand_to_gripper`): for a pinch the point between the
thumb and index tips, for a power grasp (or an open hand) the palm grasp point, built from the wrist and
the four MCPs. The hand detector gives its own point (the built-in detector's depth-blob point, or a box
or finger-root pixel lifted with depth), which does not know where the hand's grasp point lies in it.

Trust (:func:`keypoint_trust`), for reasons of geometry, not thresholds fitted to a scene:

- a palm point is built from the wrist (its "back" direction), the index and little MCPs (the palm's
  normal, which sets "into the palm") and the MCP centroid. An inferred wrist or MCP is placed by bone
  lengths along its pixel's ray (11-34 mm off, docs/handpose.md) and moves the point by a fraction of
  the palm's length or flips its inward offset, so the wrist, index MCP and little MCP must be measured
  and ``keypoint_min_palm_measured`` of the five.
- most of the hand's keypoints must agree with their own depth (``keypoint_min_measured`` of the 21). A
  surface in front of the palm (a lid opening towards the camera, the object held in front of it) gives
  readings that agree with each other and with the palm's bone lengths, so the lifting takes them for
  the hand; the fingers seen beside it then cannot reach the palm with their bone lengths and are
  inferred. When most keypoints disagree with the palm, either the palm or the fingers read something
  that is not the hand, and depth alone does not say which: the frame's point is not trusted.
- a pinch point is the tips' midpoint: both tips placed, at least one by its own depth, the other at
  most from its bones (a tip inferred from the hand's depth alone is only a guess along its ray).

Where the keypoints are trusted and the detector's point lies within ``agree_m`` of theirs (default
20 mm: the palm's thickness, about twice a knuckle's depth under the skin), both are points inside the
palm and the detector's stands (source ``detector (agrees)``): the built-in detector's point is made
for the studio's grasp-point convention, while a learned model's MCPs sit at the knuckles, a few mm
from that convention's joints (docs/handpose.md). Farther apart, the detector's point is not in the palm
(its blob reached the forearm, a sleeve or the object, or its depth read something else) and the
keypoints' point is taken. ``agree_m`` 0 always takes the keypoints'.

Frames without a trusted point but with the detector's point get the detector's point moved by the
offset (keypoint point - detector point) seen in the nearest trusted frames (median of up to
:data:`OFFSET_FRAMES` on each side, interpolated in time between the two sides) within
``keypoint_bridge_frames``: the detector's bias relative to the hand is set by the hand's pose and the
view, which change slowly, but not across a contact window's start or end (the hand closes on or lets
go of the object there, and what the camera sees of it changes), so offsets are carried only within
the stretch between two such cuts. Farther from a trusted frame the detector's own point stands. Every frame
records its source and, when the keypoints were not used, why. Camera optical frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from studio.perception.handpose.lift import KeypointSource

PALM_POINTS = (0, 5, 9, 13, 17)        # wrist and the four MCPs: what the palm grasp point is built from
PALM_REQUIRED = (0, 5, 17)             # the palm's normal and its back direction
OFFSET_FRAMES = 3                      # trusted frames per side whose offsets are medianed

SOURCES = ("keypoints", "detector (agrees)", "detector+offset", "detector", "none")


@dataclass
class HandPoints:
    """Per frame: ``camera`` (N, 3) m (NaN = none), ``source`` (one of :data:`SOURCES`), ``why`` (None when
    the keypoints gave the point, else why they did not)."""

    camera: np.ndarray
    source: list[str]
    why: list[str | None]

    def summary(self) -> dict[str, Any]:
        """Counts per source and per reason (for the extraction's signals)."""
        reasons: dict[str, int] = {}
        for w in self.why:
            if w is not None:
                reasons[w] = reasons.get(w, 0) + 1
        return {"source": list(self.source), "counts": {s: self.source.count(s) for s in SOURCES},
                "reasons": reasons}


def keypoint_trust(source: np.ndarray | None, grasp: str | None, min_palm_measured: int = 4,
                   min_measured: int = 11) -> str | None:
    """None when a frame's keypoint grasp point is trusted (module docstring), else the reason (one line).
    ``source``: the frame's (21,) :class:`KeypointSource` codes (None: no 3D keypoints); ``grasp``: the
    gripper's grasp type (None: no gripper pose)."""
    if source is None:
        return "no 3D keypoints"
    if grasp is None:
        return "no gripper pose from the keypoints"
    src = np.asarray(source)
    if (n_measured := int((src == KeypointSource.MEASURED).sum())) < min_measured:
        return f"most keypoints disagree with the palm's depth ({n_measured} of 21 measured: covered or off the hand)"
    if grasp == "pinch":
        tips = src[[4, 8]]
        if (tips == KeypointSource.MEASURED).any() and np.isin(tips, (KeypointSource.MEASURED,
                                                                        KeypointSource.BONES)).all():
            return None
        return "thumb or index tip not placed by depth or bones"
    measured = src[list(PALM_POINTS)] == KeypointSource.MEASURED
    if not (src[list(PALM_REQUIRED)] == KeypointSource.MEASURED).all() or measured.sum() < min_palm_measured:
        return f"palm keypoints inferred ({int(measured.sum())} of 5 measured: covered or off the hand)"
    return None


def _side_offset(offsets: dict[int, np.ndarray], frames: list[int]) -> tuple[np.ndarray, int] | None:
    """The median offset of ``frames`` (nearest first) and the nearest one's index, or None."""
    if not frames:
        return None
    return np.median([offsets[j] for j in frames[:OFFSET_FRAMES]], axis=0), frames[0]


def bridged_offset(offsets: dict[int, np.ndarray], k: int, bridge: int, lo: int = 0,
                   hi: int | None = None) -> np.ndarray | None:
    """The detector-to-keypoints offset (3,) carried to frame ``k`` from the trusted frames within ``bridge``
    frames and within [``lo``, ``hi``) (module docstring), or None."""
    hi = k + bridge + 1 if hi is None else min(hi, k + bridge + 1)
    before = _side_offset(offsets, [j for j in range(k - 1, max(lo, k - bridge) - 1, -1) if j in offsets])
    after = _side_offset(offsets, [j for j in range(k + 1, hi) if j in offsets])
    if before is None and after is None:
        return None
    if before is None or after is None:
        return (before or after)[0]          # type: ignore[index]
    w = (k - before[1]) / (after[1] - before[1])
    return (1.0 - w) * before[0] + w * after[0]


def _stretch(k: int, cuts: list[int], n: int) -> tuple[int, int]:
    """[lo, hi): the frames between the cuts around frame ``k``."""
    lo = max([c for c in cuts if c <= k], default=0)
    hi = min([c for c in cuts if c > k], default=n)
    return lo, hi


def _one_grasp_type_per_window(handpose, windows: Sequence[Sequence[int]], why: list[str | None]) -> None:
    """Inside a contact window the hand holds the object one way: frames whose grasp type is not the
    window's commonest among its trusted frames are not trusted (``why`` set in place). A pinch point (between
    the tips) and a palm point lie centimetres apart on the same hand, so a type read differently for a
    frame or two would move the held object's path by that much (pick_place seed 0 with the lite landmark
    model: power for the window's first two frames, then pinch: a 5.9 cm step the robot followed after it
    had closed, and the toy turned out of the gripper); those frames get the detector's point moved by the
    offset of the window's other frames instead."""
    if handpose is None:
        return
    for w in windows:
        s, e = int(w[0]), int(w[1])
        types = [handpose.gripper[k].grasp for k in range(max(s, 0), min(e + 1, len(why)))
                 if why[k] is None and handpose.gripper[k] is not None]
        if not types:
            continue
        common = max(set(types), key=types.count)
        for k in range(max(s, 0), min(e + 1, len(why))):
            g = handpose.gripper[k]
            if why[k] is None and g is not None and g.grasp != common:
                why[k] = f"grasp type {g.grasp} in a window held as {common}"


def hand_points(hand_dets: Sequence, handpose, T_world_camera: np.ndarray, min_palm_measured: int = 4,
                bridge_frames: int = 15, windows: Sequence[Sequence[int]] = (), min_measured: int = 11,
                agree_m: float = 0.02) -> HandPoints:
    """Per frame the grasp point in the camera frame and where it came from (module docstring).
    ``hand_dets``: detections (``grasp_point_camera`` (3,) m or None) or None; ``handpose``:
    :class:`~studio.perception.handpose.stage.HandPoses` of the same frames, or None (then every frame
    takes the detector's point); ``T_world_camera``: 4x4, camera optical frame -> world; ``windows``:
    the contact windows [start, end] (inclusive frames), whose ends no offset is carried across."""
    n = len(hand_dets)
    T_cw = np.linalg.inv(np.asarray(T_world_camera, float))
    det = np.full((n, 3), np.nan)
    kp = np.full((n, 3), np.nan)
    why: list[str | None] = []
    for k, d in enumerate(hand_dets):
        if d is not None and getattr(d, "grasp_point_camera", None) is not None:
            det[k] = np.asarray(d.grasp_point_camera, float)
        pose = None if handpose is None else handpose.pose3d[k]
        g = None if handpose is None else handpose.gripper[k]
        reason = keypoint_trust(None if pose is None else pose.source, None if g is None else g.grasp,
                                min_palm_measured, min_measured)
        if reason is None and not np.all(np.isfinite(g.point)):
            reason = "no gripper pose from the keypoints"
        if reason is None:
            kp[k] = T_cw[:3, :3] @ np.asarray(g.point, dtype=np.float64) + T_cw[:3, 3]
        why.append(reason)
    _one_grasp_type_per_window(handpose, windows, why)
    has_det = np.all(np.isfinite(det), axis=1)
    offsets = {k: kp[k] - det[k] for k in range(n) if why[k] is None and has_det[k]}
    agrees = {k for k, off in offsets.items() if float(np.linalg.norm(off)) <= agree_m}
    offsets.update({k: np.zeros(3) for k in agrees})
    cuts = sorted({int(w[0]) for w in windows} | {int(w[1]) + 1 for w in windows})
    out = np.full((n, 3), np.nan)
    source: list[str] = []
    for k in range(n):
        if k in agrees:
            out[k] = det[k]
            source.append("detector (agrees)")
        elif why[k] is None:
            out[k] = kp[k]
            source.append("keypoints")
        elif not has_det[k]:
            source.append("none")
        elif (off := bridged_offset(offsets, k, bridge_frames, *_stretch(k, cuts, n))) is not None:
            out[k] = det[k] + off
            source.append("detector+offset")
        else:
            out[k] = det[k]
            source.append("detector")
    return HandPoints(camera=out, source=source, why=why)
