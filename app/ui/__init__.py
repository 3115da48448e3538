"""The studio's viser page: panels around one controller, and the pure drawing helpers they use.

Layout::

    controller.py      edit -> session store -> pipeline worker (newest edit wins) -> views; stage/view hooks
    worker.py          LatestWorker: the UI thread's job queue (per key only the newest job runs)
    studio_page.py     StudioPage: composes the panels, session choice, undo/redo, status, playback
    tabs.py            TabPages: one StudioPage per browser tab (viser client), found by the tab's token
    client_page.py     /studio: viser's built client plus the page's script; the tab token's element
    context.py         PageContext: what panels may use of the page (panels never import the page)
    panel.py           the panel base (on_session / on_annotations / on_result / on_frame)
    timebase.py        the one time axis: frames, seconds, the robot plan's time at each frame
    batching.py        the one adapter over viser internals: an update's GUI part sent before its scene part
    video_panel.py     the frame with boxes, ground truth, tags, reprojection; playback controls
    boxes_panel.py     typed box fixes (annotations.box_overrides)
    timeline_panel.py  contact plot, tongs plot, quality flags, warnings
    windows_panel.py   contact windows: sliders, add, delete, reset to detected
    settings_panel.py  detection settings
    camera_panel.py    camera pose and intrinsics override, table tilt
    scene_panel.py     the 3D scene: cloud, frustum, trajectory by phase, lifted boxes, tag frames
    draw.py, plots.py  pure numpy / OpenCV drawing (testable without viser)

The helpers here take and return numpy arrays and never touch viser, so they are unit-testable:
boxes on video frames, depth to a coloured world point cloud, contact-coloured trajectory segments,
camera pose to viser's (wxyz, position).
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

# RGB colours
HAND_COLOR = (255, 140, 0)
OBJECT_COLOR = (0, 170, 255)
CONTACT_COLOR = (230, 30, 40)
FREE_COLOR = (95, 95, 95)

Box = Sequence[float]  # [x0, y0, x1, y1] pixels, x right, y down


def draw_box(img: np.ndarray, box: Box | None, color: tuple[int, int, int], label: str | None = None,
             thickness: int | None = None, label_below: bool = False) -> np.ndarray:
    """Return a copy of ``img`` (H, W, 3) uint8 RGB with ``box`` [x0, y0, x1, y1] (pixels) outlined.

    ``None`` or a degenerate box draws nothing. The label sits on a filled tab above the box, or below it
    with ``label_below`` (or when there is no room above), so two nearby boxes keep readable labels.
    """
    out = np.array(img, dtype=np.uint8, copy=True)
    if box is None:
        return out
    x0, y0, x1, y1 = (int(round(float(v))) for v in box)
    if x1 <= x0 or y1 <= y0:
        return out
    h, w = out.shape[:2]
    t = thickness or max(1, round(min(h, w) / 240))
    cv2.rectangle(out, (x0, y0), (x1, y1), color, t, cv2.LINE_8)
    if label:
        scale = max(0.35, min(h, w) / 900)
        (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        above = not label_below and y0 - th - base - 2 >= 0
        if not above and y1 + th + base + 2 > h - 1:  # no room below either: inside the top edge
            ty = max(th + base, y0 + th + base + 2)
        else:
            ty = y0 - 2 if above else y1 + th + base + 2
        tx = min(max(0, x0), max(0, w - tw - 2))
        cv2.rectangle(out, (tx, ty - th - base), (tx + tw + 2, ty + 1), color, -1)
        cv2.putText(out, label, (tx + 1, ty - base + 1), cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 1, cv2.LINE_AA)
    return out


def draw_boxes(img: np.ndarray, boxes: Sequence[tuple]) -> np.ndarray:
    """``img`` with every (box, colour, label[, label_below]) drawn, in order (a copy)."""
    out = np.array(img, dtype=np.uint8, copy=True)
    for box, color, label, *below in boxes:
        out = draw_box(out, box, color, label, label_below=bool(below and below[0]))
    return out


def draw_contact_bar(img: np.ndarray, in_contact: bool, frame: int, n_frames: int) -> np.ndarray:
    """A copy of ``img`` with a thin progress bar at the bottom: red while in contact, grey otherwise."""
    out = np.array(img, dtype=np.uint8, copy=True)
    h, w = out.shape[:2]
    bh = max(3, h // 80)
    out[h - bh:, :] = (40, 40, 40)
    x = int(round(w * (frame + 1) / max(1, n_frames)))
    out[h - bh:, :x] = CONTACT_COLOR if in_contact else FREE_COLOR
    return out


def in_windows(frames: np.ndarray | int, windows: Sequence[Sequence[int]]) -> np.ndarray:
    """Boolean mask: is each frame index inside one of the inclusive ``[start, end]`` windows?"""
    f = np.asarray(frames)
    mask = np.zeros(f.shape, dtype=bool)
    for s, e in windows:
        mask |= (f >= s) & (f <= e)
    return mask


def trajectory_segments(points: np.ndarray, windows: Sequence[Sequence[int]],
                        contact_color=CONTACT_COLOR, free_color=FREE_COLOR) -> tuple[np.ndarray, np.ndarray]:
    """Line segments joining consecutive trajectory points (N, 3) and their colours.

    Returns ``segments`` (M, 2, 3) and ``colors`` (M, 2, 3) uint8, where segment k joins points k and k+1
    and is ``contact_color`` when both frames are inside a contact window. Rows with a non-finite point
    are dropped. N < 2 gives empty arrays.
    """
    p = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    if len(p) < 2:
        return np.zeros((0, 2, 3), np.float32), np.zeros((0, 2, 3), np.uint8)
    seg = np.stack([p[:-1], p[1:]], axis=1)
    idx = np.arange(len(p))
    c = in_windows(idx, windows)
    contact = c[:-1] & c[1:]
    ok = np.all(np.isfinite(seg), axis=(1, 2))
    colors = np.where(contact[:, None, None], np.array(contact_color, np.uint8), np.array(free_color, np.uint8))
    colors = np.broadcast_to(colors, seg.shape).astype(np.uint8)
    return seg[ok], colors[ok]


def depth_to_world_points(depth: np.ndarray, rgb: np.ndarray, K: np.ndarray, T_world_camera: np.ndarray,
                          stride: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Coloured point cloud in the world frame from one RGB-D frame.

    ``depth`` (H, W) float metres with NaN/0 = missing; ``rgb`` (H, W, 3) uint8; ``K`` (3, 3) pixels;
    ``T_world_camera`` (4, 4) OpenCV camera frame -> world. Every ``stride``-th pixel in x and y is used.
    Returns ``points`` (N, 3) float32 metres (world) and ``colors`` (N, 3) uint8.
    """
    d = np.asarray(depth, dtype=np.float32)[::stride, ::stride]
    c = np.asarray(rgb)[::stride, ::stride]
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    ok = np.isfinite(d) & (d > 0)
    z = d[ok]
    x = (u[ok] - K[0, 2]) / K[0, 0] * z
    y = (v[ok] - K[1, 2]) / K[1, 1] * z
    p_c = np.stack([x, y, z], axis=-1)
    T = np.asarray(T_world_camera, dtype=np.float64)
    p_w = p_c @ T[:3, :3].T + T[:3, 3]
    return p_w.astype(np.float32), c[ok].astype(np.uint8)


def camera_fov_aspect(K: np.ndarray, width: int, height: int) -> tuple[float, float]:
    """Vertical field of view (rad) and aspect ratio (width / height) of a pinhole camera."""
    return float(2.0 * np.arctan2(height / 2.0, K[1, 1])), float(width / height)


def pose_wxyz_position(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """viser's (wxyz quaternion, position) of a 4x4 rigid transform (e.g. ``T_world_camera``)."""
    import viser.transforms as vtf

    T = np.asarray(T, dtype=np.float64)
    return vtf.SO3.from_matrix(T[:3, :3]).wxyz, T[:3, 3].copy()


def fit_image(img: np.ndarray, max_width: int) -> np.ndarray:
    """``img`` shrunk (area interpolation) so its width is at most ``max_width`` pixels."""
    h, w = img.shape[:2]
    if w <= max_width:
        return img
    return cv2.resize(img, (max_width, max(1, round(h * max_width / w))), interpolation=cv2.INTER_AREA)
