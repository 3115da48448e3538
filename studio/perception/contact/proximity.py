"""Proximity cue: how close the hand's 3D points come to the object's surface points, from depth.

Why: box overlap in the image says the hand is *in front of* the object, not touching it; its share of
the hand box depends on the object's size (a toy a third of the hand's width never passes 0.3). The
depth camera measures where both surfaces are, so the gap between them is a distance in metres with a
physical threshold (``touch_m``) whatever the sizes, camera elevation or approach side.

Points are in the camera optical frame (m). The object's surface points are its mask's pixels (the object
detector's colour-and-depth segmentation: no skin, no table) lifted with depth, without the table plane;
a frame without a mask uses its box's pixels when the hand box is apart from it, and is unknown when the
hand box overlaps it (those pixels may be the hand or the forearm). The hand's points come from a
:class:`HandPointSource` (today its depth blob: the hand box's pixels near the hand's depth, in front of
the table, without the object's mask pixels; the learned detector's 3D keypoints plug in the same way).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, Sequence

import numpy as np
from scipy.spatial import cKDTree

Box = Sequence[float]
DepthAt = Callable[[int], "np.ndarray | None"]     # frame -> metric depth (H, W) (array or DepthView), NaN = none

FAR = float("inf")     # the boxes are apart in the image: the hand is nowhere near the object
AROUND = 15            # frames around the hand's visits to the object in which the object is read


@dataclass(frozen=True)
class CameraPlane:
    """The table plane in camera coordinates: ``normal . p + d`` is a point's height above it (m)."""

    normal: np.ndarray
    d: float

    @staticmethod
    def from_world(plane, T_world_camera: np.ndarray) -> "CameraPlane":
        """From a :class:`studio.perception.geometry.TablePlane` (world) and ``T_world_camera``."""
        R, t = np.asarray(T_world_camera)[:3, :3], np.asarray(T_world_camera)[:3, 3]
        n = np.asarray(plane.normal, float)
        return CameraPlane(normal=R.T @ n, d=float(n @ t + plane.d))

    def height(self, p: np.ndarray) -> np.ndarray:
        return np.asarray(p) @ self.normal + self.d


@dataclass(frozen=True)
class ObjectMask:
    """The object's pixels in one frame: ``mask[r, c]`` is pixel ``[u, v] = [x0 + c, y0 + r]``."""

    mask: np.ndarray
    x0: int
    y0: int

    def contains(self, uv: np.ndarray) -> np.ndarray:
        """Whether each [u, v] pixel (N, 2) is an object pixel."""
        c = np.asarray(uv[:, 0], int) - self.x0
        r = np.asarray(uv[:, 1], int) - self.y0
        h, w = self.mask.shape
        ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
        out = np.zeros(len(uv), bool)
        out[ok] = self.mask[r[ok], c[ok]]
        return out


class HandPointSource(Protocol):
    """The hand's 3D points in frame ``k`` (camera frame, m), (N, 3), or None when unknown; ``object_mask``
    (the object's pixels there, when known) lets an image-based source leave them out."""

    def __call__(self, k: int, object_mask: ObjectMask | None = None) -> np.ndarray | None: ...


def lift_box(depth, K: np.ndarray, box: Box, step: int, exclude: Box | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pixels of ``box`` (every ``step``-th, or coarser so that at most ``MAX_SAMPLES`` are read, without those
    inside ``exclude``) with a depth reading, lifted to 3D: ((N, 3) camera points in m, (N, 2) their [u, v])."""
    step = max(int(step), int(np.ceil(np.sqrt(max(0.0, (box[2] - box[0]) * (box[3] - box[1])) / MAX_SAMPLES))))
    h, w = depth.shape[:2]
    x0, y0 = max(0, int(np.floor(box[0]))), max(0, int(np.floor(box[1])))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    z = np.asarray(depth[y0:y1:step, x0:x1:step], dtype=float)
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    ok = np.isfinite(z) & (z > 0)
    if exclude is not None:
        ok &= ~((u >= exclude[0]) & (u < exclude[2]) & (v >= exclude[1]) & (v < exclude[3]))
    z, u, v = z[ok], u[ok].astype(float), v[ok].astype(float)
    pts = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    return pts, np.stack([u, v], axis=1)


def above_table(pts: np.ndarray, plane: CameraPlane | None, clear_m: float) -> np.ndarray:
    """The points more than ``clear_m`` above the table plane (all of them without a plane)."""
    if plane is None or not len(pts):
        return pts
    return pts[plane.height(pts) > clear_m]


class DepthBlobHands:
    """:class:`HandPointSource` from depth: the hand box's pixels within ``band_m`` of the hand's depth
    ``hand_z[k]`` (camera z, m) and more than ``clear_m`` above the table."""

    def __init__(self, depth_at: DepthAt, K: np.ndarray, hand_boxes: Sequence[Box | None],
                 hand_z: Sequence[float | None], plane: CameraPlane | None, band_m: float, clear_m: float,
                 step: int):
        self.depth_at, self.K, self.boxes, self.z = depth_at, np.asarray(K, float), hand_boxes, hand_z
        self.plane, self.band_m, self.clear_m, self.step = plane, band_m, clear_m, step

    def __call__(self, k: int, object_mask: ObjectMask | None = None) -> np.ndarray | None:
        b, z = self.boxes[k], self.z[k]
        if b is None or z is None or not np.isfinite(z):
            return None
        d = self.depth_at(k)
        if d is None:
            return None
        pts, uv = lift_box(d, self.K, b, self.step)
        keep = np.abs(pts[:, 2] - float(z)) <= self.band_m
        if object_mask is not None:
            keep &= ~object_mask.contains(uv)
        pts = pts[keep]
        pts = above_table(pts, self.plane, self.clear_m)
        return pts if len(pts) >= 5 else None


def object_surface(depth, K: np.ndarray, obj_box: Box, hand_box: Box | None, plane: CameraPlane | None,
                   clear_m: float, step: int, mask: ObjectMask | None = None, min_points: int = 8
                   ) -> np.ndarray | None:
    """The object's visible surface points (camera frame, m), above the table: its ``mask``'s pixels, else its
    box's pixels outside ``hand_box``; None when fewer than ``min_points`` remain (the hand covers it)."""
    pts, uv = lift_box(depth, K, obj_box, step, exclude=hand_box if mask is None else None)
    if mask is not None:
        pts = pts[mask.contains(uv)]
    pts = above_table(pts, plane, clear_m)
    return pts if len(pts) >= min_points else None


def _boxes_near(a: Box, b: Box, margin: float) -> bool:
    """The boxes overlap once each is widened by ``margin`` x its larger side (pixels)."""
    ma = margin * max(a[2] - a[0], a[3] - a[1])
    return not (a[2] + ma < b[0] or b[2] + ma < a[0] or a[3] + ma < b[1] or b[3] + ma < a[1])


GAP_MAX_M = 0.1       # gaps are measured up to this (m); farther is reported as this (the search is pruned there)
MAX_SAMPLES = 1200    # pixels read per box at most (a large box is sampled more coarsely)
MAX_POINTS = 500      # points per side kept for the nearest-point search (evenly strided; ~1 cm apart on a hand)


def _thin(pts: np.ndarray, cap: int = MAX_POINTS) -> np.ndarray:
    return pts if len(pts) <= cap else pts[::int(np.ceil(len(pts) / cap))]


def gap(hand_pts: np.ndarray, obj_pts: np.ndarray) -> float:
    """The smallest distance (m) between any hand point and any object point, at most ``GAP_MAX_M``."""
    return enclosure(hand_pts, obj_pts, 0.0)[0]


def enclosure(hand_pts: np.ndarray, obj_pts: np.ndarray, within_m: float) -> tuple[float, float]:
    """(gap, enclosure): the smallest hand-object distance (m, at most ``GAP_MAX_M``) and how far round the
    object the hand touches it: the share of the full turn, around the object's centre as the camera sees it
    (directions x/z, y/z), covered by the hand points within ``within_m`` of an object point (0 = none; a
    hand touching one side ~0.25 or less, fingers and thumb on both sides or a hand over it ~0.5 or more).
    Only points within ``GAP_MAX_M`` of the other side's bounding box take part; each side is then thinned
    to ``MAX_POINTS`` (about a centimetre apart on a hand: finer than ``touch_m``)."""
    c = np.median(obj_pts, axis=0)
    lo, hi = obj_pts.min(axis=0) - GAP_MAX_M, obj_pts.max(axis=0) + GAP_MAX_M
    hand_pts = hand_pts[np.all((hand_pts >= lo) & (hand_pts <= hi), axis=1)]
    if not len(hand_pts):
        return GAP_MAX_M, 0.0
    lo, hi = hand_pts.min(axis=0) - GAP_MAX_M, hand_pts.max(axis=0) + GAP_MAX_M
    obj_pts = obj_pts[np.all((obj_pts >= lo) & (obj_pts <= hi), axis=1)]
    if not len(obj_pts):
        return GAP_MAX_M, 0.0
    obj_pts, hand_pts = _thin(obj_pts), _thin(hand_pts)
    d, _ = cKDTree(obj_pts, balanced_tree=False, compact_nodes=False).query(
        hand_pts, k=1, distance_upper_bound=GAP_MAX_M)
    g = float(min(np.min(d), GAP_MAX_M))
    near = hand_pts[d <= within_m]
    if len(near) < 3:
        return g, 0.0
    ang = np.sort(np.arctan2(near[:, 1] / near[:, 2] - c[1] / c[2], near[:, 0] / near[:, 2] - c[0] / c[2]))
    gaps = np.diff(np.concatenate([ang, ang[:1] + 2 * np.pi]))
    return g, float(1.0 - gaps.max() / (2 * np.pi))


@dataclass
class ProximityTrack:
    """Per frame: ``gap_m`` (hand-object gap, m; NaN = unknown, inf = apart in the image),
    ``object_centre`` (median object surface point, camera frame, m; NaN rows = unknown) and
    ``object_top_m`` (95th percentile of the object points' height above the table, m; NaN = unknown),
    ``enclosure`` (:func:`enclosure`, 0..1; NaN = unknown) and ``up`` (the table's unit normal in the camera
    frame, pointing up; None without a table plane)."""

    gap_m: np.ndarray
    object_centre: np.ndarray
    object_top_m: np.ndarray
    enclosure: np.ndarray | None = None
    up: np.ndarray | None = None


def proximity_track(depth_at: DepthAt, K: np.ndarray, hands: HandPointSource, hand_boxes: Sequence[Box | None],
                    object_boxes: Sequence[Box | None], plane: CameraPlane | None, clear_m: float, step: int,
                    object_masks: Sequence[ObjectMask | None] | None = None,
                    near_margin: float = 0.5, touch_within_m: float = 0.02) -> ProximityTrack:
    """The proximity cue over a demonstration. The gap is measured where the boxes are near in the image
    (within ``near_margin`` x the hand box's larger side); apart boxes are ``inf`` without reading depth, and
    the object is read only within ``AROUND`` frames of a near frame (NaN elsewhere).
    ``object_masks``: the object's pixels per frame (None = unknown: see the module docstring);
    ``touch_within_m``: the hand points this close to the object count for the enclosure."""
    n = len(hand_boxes)
    gaps = np.full(n, np.nan)
    centre = np.full((n, 3), np.nan)
    top = np.full(n, np.nan)
    enc = np.full(n, np.nan)
    K = np.asarray(K, float)
    near = np.array([hand_boxes[k] is not None and object_boxes[k] is not None
                     and _boxes_near(hand_boxes[k], object_boxes[k], near_margin) for k in range(n)])
    # the object is read around the hand's visits only (its motion and height before and after them)
    around = np.zeros(n, bool)
    for k in np.nonzero(near)[0]:
        around[max(0, k - AROUND):k + AROUND + 1] = True
    gaps[[k for k in range(n) if hand_boxes[k] is not None and object_boxes[k] is not None and not near[k]]] = FAR
    for k in np.nonzero(around)[0]:
        hb, ob = hand_boxes[k], object_boxes[k]
        d = depth_at(k) if ob is not None else None
        if d is None:
            continue
        om = object_masks[k] if object_masks is not None else None
        covered = near[k] and om is None and _boxes_near(hb, ob, 0.0)    # box pixels may be the hand's
        obj = None if covered else object_surface(d, K, ob, hb if near[k] else None, plane, clear_m, step, om)
        if obj is not None:
            centre[k] = np.median(obj, axis=0)
            if plane is not None:
                hgt = plane.height(obj)
                top[k] = float(np.partition(hgt, int(0.95 * (len(hgt) - 1)))[int(0.95 * (len(hgt) - 1))])
        if not near[k]:
            continue
        hp = hands(k, om)
        if hp is not None and obj is not None:
            gaps[k], enc[k] = enclosure(hp, obj, touch_within_m)
    up = None if plane is None else np.asarray(plane.normal, float) / float(np.linalg.norm(plane.normal))
    return ProximityTrack(gap_m=gaps, object_centre=centre, object_top_m=top, enclosure=enc, up=up)
