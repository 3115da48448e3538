"""The object's point cloud: depth pixels inside its image box, lifted to the world, fused, voxelised.

Frames: pixel boxes are ``[x0, y0, x1, y1]`` in colour pixels (x right, y down, x1/y1 exclusive);
depth is metric (m, NaN = no reading) in the OpenCV optical frame; points are returned in the world
frame (z up, m) through the bundle's fixed ``T_world_camera``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from studio.transforms import apply, invert, project

Box = Sequence[float]


@dataclass
class Crop:
    """Points of one or several frames inside an object box.

    points: (N, 3) world (m). pixels: (N, 2) [u, v] colour pixels of each point. frames: the frames used.
    n_pixels: depth pixels looked at (valid or not), for coverage messages.
    """

    points: np.ndarray
    pixels: np.ndarray
    frames: list[int]
    n_pixels: int


def clip_box(box: Box, width: int, height: int, margin_px: float = 0.0) -> tuple[int, int, int, int] | None:
    """Integer pixel box ``box`` grown by ``margin_px`` and clipped to the image; None if it is empty."""
    x0, y0, x1, y1 = (float(v) for v in box)
    x0, y0 = int(np.floor(max(0.0, min(x0, x1) - margin_px))), int(np.floor(max(0.0, min(y0, y1) - margin_px)))
    x1, y1 = int(np.ceil(min(float(width), max(box[0], box[2]) + margin_px))), \
        int(np.ceil(min(float(height), max(box[1], box[3]) + margin_px)))
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def boxes_overlap(a: Box | None, b: Box | None) -> bool:
    """True if two pixel boxes share any area (a missing box overlaps nothing)."""
    if a is None or b is None:
        return False
    return min(a[2], b[2]) > max(a[0], b[0]) and min(a[3], b[3]) > max(a[1], b[1])


def box_area(box: Box | None) -> float:
    """Area of a pixel box (0 when missing)."""
    if box is None:
        return 0.0
    return float(max(0.0, box[2] - box[0]) * max(0.0, box[3] - box[1]))


def box_overlap_fraction(obj: Box | None, other: Box | None) -> float:
    """Fraction of the area of ``obj`` covered by ``other`` (0 when either is missing)."""
    if obj is None or other is None:
        return 0.0
    w = max(0.0, min(obj[2], other[2]) - max(obj[0], other[0]))
    h = max(0.0, min(obj[3], other[3]) - max(obj[1], other[1]))
    area = max(1e-9, (obj[2] - obj[0]) * (obj[3] - obj[1]))
    return float(w * h / area)


def crop_frame(depth: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, box: Box, margin_px: float = 0.0,
               exclude: Box | None = None, step: int = 1) -> tuple[np.ndarray, np.ndarray, int]:
    """World points (N, 3) and their pixels (N, 2) of the valid depth readings inside ``box``.

    ``depth``: (H, W) metres, NaN = missing. ``box`` is grown by ``margin_px``; pixels inside ``exclude``
    (e.g. the hand's box) are left out. ``step`` subsamples pixels. Returns (points, pixels, pixels looked at).
    """
    h, w = depth.shape
    b = clip_box(box, w, h, margin_px)
    if b is None:
        return np.zeros((0, 3)), np.zeros((0, 2)), 0
    x0, y0, x1, y1 = b
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    z = depth[y0:y1:step, x0:x1:step]
    ok = np.isfinite(z) & (z > 0)
    if exclude is not None:
        ok &= ~((u >= exclude[0]) & (u < exclude[2]) & (v >= exclude[1]) & (v < exclude[3]))
    u, v, z = u[ok].astype(float), v[ok].astype(float), z[ok].astype(float)
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    return apply(T_world_camera, pc), np.stack([u, v], axis=1), int(ok.size)


def fusion_frames(object_boxes: Sequence[Box | None], hand_boxes: Sequence[Box | None], contact_frame: int,
                  n: int, max_overlap: float = 0.0) -> tuple[list[int], list[str]]:
    """Frames to fuse before contact: the object box present and the hand's box not overlapping it.

    The object is at rest until it is touched, so any frame before contact shows it where it is grasped.
    Of those, the frames in which the object box is largest (within 3% of the largest: the object is the
    least hidden, e.g. by a tool the hand holds) are taken, the earliest ``n`` of them (the hand and a tool
    are farthest then). When every earlier frame has the hand
    over the object, the frame with the least overlap is used and a warning says so. ``max_overlap`` is the
    largest fraction of the object box the hand box may cover. Returns (frames ascending, warnings).
    """
    warnings: list[str] = []
    last = min(int(contact_frame), len(object_boxes) - 1)
    cand = [f for f in range(0, last + 1) if object_boxes[f] is not None]
    if not cand:
        return [], [f"no object box in frames 0..{last}: draw the object's box in a frame before contact"]
    clear = [f for f in cand if (f < contact_frame or len(cand) == 1)
             and box_overlap_fraction(object_boxes[f], hand_boxes[f] if f < len(hand_boxes) else None) <= max_overlap]
    if clear:
        area = {f: box_area(object_boxes[f]) for f in clear}
        big = max(area.values())
        return sorted([f for f in clear if area[f] >= 0.97 * big][:n]), warnings
    best = min(cand, key=lambda f: box_overlap_fraction(object_boxes[f], hand_boxes[f] if f < len(hand_boxes) else None))
    frac = box_overlap_fraction(object_boxes[best], hand_boxes[best] if best < len(hand_boxes) else None)
    warnings.append(f"the hand's box overlaps the object's box in every frame before contact; using frame {best} "
                    f"({frac:.0%} covered, hand pixels left out): check the hand boxes or start the video earlier")
    return [best], warnings


def crop_frames(depths: Sequence[np.ndarray], frames: Sequence[int], K: np.ndarray, T_world_camera: np.ndarray,
                object_boxes: Sequence[Box | None], hand_boxes: Sequence[Box | None], margin_px: float = 0.0,
                step: int = 1) -> Crop:
    """Fuse the crops of several frames (``depths[i]`` is the depth of ``frames[i]``) into one cloud."""
    pts, pix, looked = [], [], 0
    for d, f in zip(depths, frames, strict=False):
        hb = hand_boxes[f] if f < len(hand_boxes) else None
        p, uv, n = crop_frame(d, K, T_world_camera, object_boxes[f], margin_px, exclude=hb, step=step)
        pts.append(p)
        pix.append(uv)
        looked += n
    if not pts:
        return Crop(np.zeros((0, 3)), np.zeros((0, 2)), list(frames), 0)
    return Crop(np.concatenate(pts), np.concatenate(pix), list(frames), looked)


def voxel_downsample(points: np.ndarray, voxel_m: float, min_count: int = 1, extra: np.ndarray | None = None
                     ) -> tuple[np.ndarray, np.ndarray] | tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean point per occupied voxel of edge ``voxel_m`` (m). Returns (points (M, 3), counts (M,)), and
    with ``extra`` (N, k) per-point values (e.g. pixels) also their means per voxel (M, k).

    Voxels with fewer than ``min_count`` points are dropped (isolated noise when fusing several frames).
    """
    if len(points) == 0:
        empty = (np.zeros((0, 3)), np.zeros(0, int))
        return empty if extra is None else (*empty, np.zeros((0, np.shape(extra)[1])))
    keys = np.floor(points / voxel_m).astype(np.int64)
    keys -= keys.min(axis=0)
    dims = keys.max(axis=0) + 1
    flat = (keys[:, 0] * dims[1] + keys[:, 1]) * dims[2] + keys[:, 2]
    _, inv, counts = np.unique(flat, return_inverse=True, return_counts=True)
    out = np.stack([np.bincount(inv, weights=points[:, k]) for k in range(3)], axis=1) / counts[:, None]
    keep = counts >= min_count
    if extra is None:
        return out[keep], counts[keep]
    ex = np.asarray(extra, float)
    means = np.stack([np.bincount(inv, weights=ex[:, k]) for k in range(ex.shape[1])], axis=1) / counts[:, None]
    return out[keep], counts[keep], means[keep]


def to_pixels(points_world: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) [u, v] of world points (N, 3); points behind the camera give NaN."""
    pc = apply(invert(T_world_camera), points_world)
    uv = np.full((len(pc), 2), np.nan)
    front = pc[:, 2] > 1e-6
    if front.any():
        uv[front] = project(K, pc[front])
    return uv
