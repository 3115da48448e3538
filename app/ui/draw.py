"""Pure drawing and geometry helpers of the studio's views (numpy / OpenCV in, numpy out; no viser).

Images are RGB uint8 (H, W, 3), pixels with x right and y down. Boxes are ``[x0, y0, x1, y1]`` pixels.
``K`` is (3, 3) pixels; ``T_world_camera`` (4, 4) maps OpenCV optical-frame camera coordinates to the
world (z up), metres.
"""

from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np

from app.ui import FREE_COLOR, draw_box

PHASE_COLORS: dict[str, tuple[int, int, int]] = {
    "approach": (40, 110, 230),
    "contact": (230, 30, 40),
    "transfer": (240, 170, 0),
    "withdraw": (160, 60, 200),
    "none": FREE_COLOR,
}
TAG_COLOR = (250, 220, 0)
TRUTH_COLOR = (20, 170, 60)
GRID_COLOR = (255, 255, 255)


def phase_color(phase: str) -> tuple[int, int, int]:
    return PHASE_COLORS.get(phase, FREE_COLOR)


def draw_dashed_box(img: np.ndarray, box: Sequence[float] | None, color: tuple[int, int, int], dash: int = 6,
                    thickness: int = 1) -> np.ndarray:
    """``img`` (a copy) with ``box`` outlined by a dashed line (ground truth is drawn this way)."""
    out = np.array(img, dtype=np.uint8, copy=True)
    if box is None:
        return out
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    if x1 <= x0 or y1 <= y0:
        return out
    for (a, b) in (((x0, y0), (x1, y0)), ((x1, y0), (x1, y1)), ((x1, y1), (x0, y1)), ((x0, y1), (x0, y0))):
        length = int(np.hypot(b[0] - a[0], b[1] - a[1]))
        for s in range(0, length, 2 * dash):
            e = min(length, s + dash)
            p = (int(a[0] + (b[0] - a[0]) * s / length), int(a[1] + (b[1] - a[1]) * s / length))
            q = (int(a[0] + (b[0] - a[0]) * e / length), int(a[1] + (b[1] - a[1]) * e / length))
            cv2.line(out, p, q, color, thickness, cv2.LINE_AA)
    return out


def draw_tags(img: np.ndarray, tags: Sequence[dict] | None, color=TAG_COLOR) -> np.ndarray:
    """``img`` (a copy) with each tag's corners (TL, TR, BR, BL pixels) as a polygon, TL marked, id written."""
    out = np.array(img, dtype=np.uint8, copy=True)
    for t in tags or []:
        c = np.asarray(t.get("corners"), dtype=float)
        if c.shape != (4, 2) or not np.all(np.isfinite(c)):
            continue
        pts = np.round(c).astype(np.int32)
        cv2.polylines(out, [pts], True, color, 2, cv2.LINE_AA)
        cv2.circle(out, tuple(int(v) for v in pts[0]), 3, (255, 60, 60), -1, cv2.LINE_AA)
        cx, cy = pts.mean(axis=0).astype(int)
        cv2.putText(out, str(t.get("id", "?")), (int(cx) - 6, int(cy) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (0, 0, 0), 3, cv2.LINE_AA)
        cv2.putText(out, str(t.get("id", "?")), (int(cx) - 6, int(cy) + 5), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    color, 1, cv2.LINE_AA)
    return out


def world_to_pixels(points_world: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray,
                    min_z: float = 0.02) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) m through the camera: pixels (N, 2) and a mask of points in front of it."""
    p = np.asarray(points_world, dtype=float).reshape(-1, 3)
    T = np.asarray(T_world_camera, dtype=float)
    pc = (p - T[:3, 3]) @ T[:3, :3]          # R^T (p - t), row-wise
    z = pc[:, 2]
    ok = np.isfinite(pc).all(axis=1) & (z > min_z)
    uv = np.full((len(p), 2), np.nan)
    uv[ok] = (pc[ok, :2] / z[ok, None]) @ np.asarray(K)[:2, :2].T + np.asarray(K)[:2, 2]
    return uv, ok


def polylines_px(uv: np.ndarray, ok: np.ndarray, shape: tuple[int, int], labels: Sequence | None = None
                 ) -> dict[Any, list[np.ndarray]]:
    """Runs of consecutive drawable pixels (M, 1, 2) int32 for ``cv2.polylines``, grouped by ``labels``
    (a label per point, e.g. its colour; a run is cut where the label changes). Points behind the camera
    (``ok`` False) or absurdly far off the image cut the line."""
    h, w = shape
    lim = 4 * max(h, w)
    good = ok & np.all(np.isfinite(uv), axis=1) & np.all(np.abs(np.nan_to_num(uv, nan=1e9)) < lim, axis=1)
    out: dict[Any, list[np.ndarray]] = {}
    start = None
    n = len(uv)
    for k in range(n + 1):
        label_changed = (k < n and start is not None and labels is not None and labels[k] != labels[start])
        if start is not None and (k == n or not good[k] or label_changed):
            end = k + 1 if label_changed else k  # a colour change shares the joint point
            if end - start >= 2:
                key = labels[start] if labels is not None else None
                out.setdefault(key, []).append(np.round(uv[start:end]).astype(np.int32).reshape(-1, 1, 2))
            start = k if (k < n and good[k]) else None
        elif start is None and k < n and good[k]:
            start = k
    return out


def table_grid_lines(center: np.ndarray, height: float, half: float = 0.5, step: float = 0.1,
                     samples: int = 24) -> list[np.ndarray]:
    """Lines of a horizontal grid (world z = ``height`` m) around ``center`` (x, y): a list of (samples, 3)."""
    cx, cy = float(center[0]), float(center[1])
    ticks = np.arange(-half, half + 1e-9, step)
    s = np.linspace(-half, half, samples)
    lines = []
    for t in ticks:
        lines.append(np.stack([np.full_like(s, cx + t), cy + s, np.full_like(s, height)], axis=1))
        lines.append(np.stack([cx + s, np.full_like(s, cy + t), np.full_like(s, height)], axis=1))
    return lines


class ReprojectionLayer:
    """3D things drawn back through a camera, precomputed once per result and camera (cheap per frame).

    The table plane as a 10 cm grid (world z = ``table_height``, around ``center``), the grasp-point
    ``trajectory`` (N, 3) world m coloured by phase, and the ground-truth trajectory ``truth`` (N, 3) thin
    green. With a good calibration the grid lies on the table and the line on the hand's path; a wrong
    pose or focal length shows as a grid sliding off the table.
    """

    def __init__(self, shape: tuple[int, int], K: np.ndarray, T_world_camera: np.ndarray,
                 trajectory: np.ndarray | None, phases: Sequence[str] | None, table_height: float | None,
                 center: np.ndarray | None, truth: np.ndarray | None = None):
        self.grid: list[np.ndarray] = []
        if table_height is not None and center is not None and np.all(np.isfinite(np.asarray(center)[:2])):
            for line in table_grid_lines(center, float(table_height)):
                uv, ok = world_to_pixels(line, K, T_world_camera)
                self.grid += polylines_px(uv, ok, shape).get(None, [])
        self.truth: list[np.ndarray] = []
        if truth is not None:
            uv, ok = world_to_pixels(truth, K, T_world_camera)
            self.truth = polylines_px(uv, ok, shape).get(None, [])
        self.lines: dict[tuple, list[np.ndarray]] = {}
        self.uv = self.ok = None
        self.colors: list[tuple] = []
        if trajectory is not None and len(trajectory):
            self.uv, self.ok = world_to_pixels(trajectory, K, T_world_camera)
            self.colors = [phase_color(p) for p in (phases or ["none"] * len(trajectory))]
            self.lines = polylines_px(self.uv, self.ok, shape, self.colors)

    def draw(self, img: np.ndarray, frame: int | None = None) -> np.ndarray:
        """A copy of ``img`` with the layer drawn, and the trajectory's point at ``frame`` ringed."""
        out = np.array(img, dtype=np.uint8, copy=True)
        if self.grid:
            layer = out.copy()
            cv2.polylines(layer, self.grid, False, GRID_COLOR, 1, cv2.LINE_AA)
            out = cv2.addWeighted(layer, 0.55, out, 0.45, 0)
        if self.truth:
            cv2.polylines(out, self.truth, False, TRUTH_COLOR, 1, cv2.LINE_AA)
        for color, lines in self.lines.items():
            cv2.polylines(out, lines, False, tuple(int(c) for c in color), 2, cv2.LINE_AA)
        if frame is not None and self.uv is not None and 0 <= frame < len(self.uv) and self.ok[frame] \
                and np.all(np.abs(self.uv[frame]) < 1e5):
            u, v = int(self.uv[frame, 0]), int(self.uv[frame, 1])
            cv2.circle(out, (u, v), 6, (255, 255, 255), 2, cv2.LINE_AA)
            cv2.circle(out, (u, v), 4, tuple(int(c) for c in self.colors[frame]), -1, cv2.LINE_AA)
        return out


def draw_reprojection(img: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray, trajectory: np.ndarray | None,
                      phases: Sequence[str] | None, table_height: float | None, center: np.ndarray | None,
                      frame: int | None = None, truth: np.ndarray | None = None) -> np.ndarray:
    """``img`` (a copy) with a :class:`ReprojectionLayer` drawn on it (see there)."""
    return ReprojectionLayer(img.shape[:2], K, T_world_camera, trajectory, phases, table_height, center,
                             truth).draw(img, frame)


def phase_segments(points: np.ndarray, phases: Sequence[str]) -> tuple[np.ndarray, np.ndarray]:
    """Segments (M, 2, 3) joining consecutive finite trajectory points and their colours (M, 2, 3) uint8,
    each coloured by the phase of its first frame."""
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    seg = np.stack([p[:-1], p[1:]], axis=1)
    ok = np.all(np.isfinite(seg), axis=(1, 2))
    cols = np.array([phase_color(ph) for ph in list(phases)[: len(seg)]], dtype=np.uint8).reshape(-1, 3)
    if len(cols) < len(seg):
        cols = np.vstack([cols, np.tile(np.array(FREE_COLOR, np.uint8), (len(seg) - len(cols), 1))])
    cols = np.repeat(cols[:, None, :], 2, axis=1)
    return seg[ok], cols[ok]


def lift_box(box: Sequence[float], z: float, K: np.ndarray, T_world_camera: np.ndarray) -> np.ndarray:
    """The box's 4 corners (TL, TR, BR, BL) as world points (4, 3) m at camera depth ``z`` m."""
    x0, y0, x1, y1 = (float(v) for v in box)
    uv = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    Kinv = np.linalg.inv(np.asarray(K, dtype=float))
    rays = np.c_[uv, np.ones(4)] @ Kinv.T
    pc = rays * (z / rays[:, 2:3])
    T = np.asarray(T_world_camera, dtype=float)
    return pc @ T[:3, :3].T + T[:3, 3]


def box_segments(corners: np.ndarray, camera_position: np.ndarray | None = None) -> np.ndarray:
    """Segments (M, 2, 3): the rectangle through 4 corners, plus rays from ``camera_position`` to them."""
    c = np.asarray(corners, dtype=np.float32)
    seg = [np.stack([c[k], c[(k + 1) % 4]]) for k in range(4)]
    if camera_position is not None:
        cam = np.asarray(camera_position, dtype=np.float32)
        seg += [np.stack([cam, c[k]]) for k in range(4)]
    return np.stack(seg).astype(np.float32)


def box_depth(depth: np.ndarray | None, box: Sequence[float] | None, quantile: float = 0.25,
              stride: int = 3) -> float | None:
    """A depth (m) for what a box holds: the ``quantile`` of its finite depth pixels (the object's near
    surface rather than the table behind it); None without depth."""
    if depth is None or box is None:
        return None
    h, w = depth.shape[:2]
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if x1 <= x0 or y1 <= y0:
        return None
    sub = depth[y0:y1:stride, x0:x1:stride]
    vals = sub[np.isfinite(sub) & (sub > 0)]
    return float(np.quantile(vals, quantile)) if vals.size else None


def box_jumps(boxes: Sequence[Sequence[float] | None], fraction: float = 0.5) -> np.ndarray:
    """(N,) bool: frames whose box centre moved more than ``fraction`` of the box's diagonal (the larger of
    this and the previous box) since the previous frame with a box (a detector jump, or very fast motion)."""
    n = len(boxes)
    out = np.zeros(n, dtype=bool)
    prev = None
    for k, b in enumerate(boxes):
        if b is None:
            continue
        c = np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
        diag = float(np.hypot(b[2] - b[0], b[3] - b[1]))
        if prev is not None and max(diag, prev[1]) > 0 and np.linalg.norm(c - prev[0]) > fraction * max(diag, prev[1]):
            out[k] = True
        prev = (c, diag)
    return out


def quality_flags(hand_boxes: Sequence, object_boxes: Sequence, trajectory: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame problems worth a look, (N,) bool each: ``no_hand``, ``no_object``, ``no_3d`` (a hand but no
    3D grasp point: a depth hole at the grasp point, or a dropped jump) and ``jump`` (box jumps)."""
    n = len(hand_boxes)
    no_hand = np.array([b is None for b in hand_boxes], dtype=bool)
    no_obj = np.array([b is None for b in object_boxes], dtype=bool)
    traj = np.asarray(trajectory, dtype=float).reshape(-1, 3) if trajectory is not None else np.full((n, 3), np.nan)
    no_3d = ~no_hand & ~np.all(np.isfinite(traj[:n]), axis=1)
    jump = box_jumps(hand_boxes) | box_jumps(object_boxes)
    return {"no_hand": no_hand, "no_object": no_obj, "no_3d": no_3d, "jump": jump}


def overlay_boxes(img: np.ndarray, boxes: Sequence[tuple]) -> np.ndarray:
    """``img`` with (box, colour, label, thickness) boxes drawn solid, labels on tabs (a copy)."""
    out = img
    for box, color, label, thick in boxes:
        out = draw_box(out, box, color, label, thickness=thick, label_below=label is not None and "object" in label)
    return out


def centred_view(img: np.ndarray, K: np.ndarray, width: int, height: int) -> np.ndarray:
    """``img`` (a frame of a ``width`` x ``height`` camera with intrinsics ``K``, possibly resized) as a
    centred pinhole with square pixels would see it: the principal point moved to the image centre
    ((W - 1) / 2, (H - 1) / 2) and x scaled by fy / fx. A camera frustum (viser draws its image centred, with
    the vertical field of view from fy) then shows each pixel along its true ray. Unchanged (the same
    array) when ``K`` is centred with square pixels already; uncovered borders are black."""
    h, w = img.shape[:2]
    K = np.asarray(K, dtype=float)
    sx, sy = w / float(width), h / float(height)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    s = fy / fx
    if abs(s - 1.0) < 1e-3 and abs(cx - (width - 1) / 2.0) < 0.25 and abs(cy - (height - 1) / 2.0) < 0.25:
        return img
    # in the image's own pixels: u' = s (u - cx_i) + (w - 1) / 2, v' = v - cy_i + (h - 1) / 2
    cxi, cyi = (cx + 0.5) * sx - 0.5, (cy + 0.5) * sy - 0.5
    M = np.array([[s, 0.0, (w - 1) / 2.0 - s * cxi], [0.0, 1.0, (h - 1) / 2.0 - cyi]])
    return cv2.warpAffine(img, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


# the hand's skeleton in MediaPipe's order: thumb, the four fingers, and the palm's outline
HAND_BONES = ((0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (9, 10), (10, 11), (11, 12),
              (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20), (5, 9), (9, 13), (13, 17))
KEYPOINT_MEASURED = (60, 220, 80)      # its own depth placed it in 3D
KEYPOINT_INFERRED = (255, 210, 0)      # placed from its neighbours, bones, frames or the hand's depth
KEYPOINT_2D = (255, 255, 255)          # pixels only (no depth, or not lifted)


def draw_hand_keypoints(img: np.ndarray, keypoints: Sequence | None, sources: Sequence[int] | None = None
                        ) -> np.ndarray:
    """``img`` (a copy) with a hand's 21 keypoints (pixels [u, v], MediaPipe order) and its skeleton; each
    point coloured by how it was placed in 3D (``sources``: :class:`studio.perception.handpose.lift.KeypointSource`
    codes; measured green, inferred yellow, 2D only white)."""
    if keypoints is None:
        return img
    kp = np.asarray(keypoints, float).reshape(-1, 2)
    if len(kp) != 21 or not np.isfinite(kp).any():
        return img
    out = img.copy()
    scale = max(1, round(max(img.shape[:2]) / 640))
    pts = np.round(kp).astype(int)
    ok = np.all(np.isfinite(kp), axis=1)
    for a, b in HAND_BONES:
        if ok[a] and ok[b]:
            cv2.line(out, tuple(map(int, pts[a])), tuple(map(int, pts[b])), (30, 30, 30), 3 * scale, cv2.LINE_AA)
            cv2.line(out, tuple(map(int, pts[a])), tuple(map(int, pts[b])), (245, 245, 245), scale, cv2.LINE_AA)
    for i in np.flatnonzero(ok):
        s = 0 if sources is None else int(sources[i])
        color = KEYPOINT_MEASURED if s == 1 else KEYPOINT_INFERRED if s >= 2 else KEYPOINT_2D
        cv2.circle(out, tuple(map(int, pts[i])), 4 * scale, (30, 30, 30), -1, cv2.LINE_AA)
        cv2.circle(out, tuple(map(int, pts[i])), 3 * scale, color, -1, cv2.LINE_AA)
    return out
