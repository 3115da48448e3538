"""Pure maths of drawing a box in the 3D view: a rectangle dragged on the viewer's canvas -> a pixel box of
the recording camera's image. No viser here.

Frames and conventions
----------------------
* **Screen** (viser's rect-select event): normalized canvas coordinates ``(s, t)`` in [0, 1], OpenCV-style:
  (0, 0) is the canvas' top-left corner, (1, 1) its bottom-right, s to the right, t down. viser computes
  ``s = (x_css + 0.5) / canvas.clientWidth`` from the pointer's canvas-local CSS position ``x_css``.
* **View**: the viewer (three.js) camera in OpenCV axes (x right, y down, z forward), as viser's
  ``client.camera.wxyz`` reports it (``R_world_view``). It is an ideal pinhole centred on the canvas, with
  vertical field of view ``fov_y`` (rad) and ``aspect`` = canvas width / height. The view ray through
  ``(s, t)`` is ``((2s - 1) tan(fov_y/2) aspect, (2t - 1) tan(fov_y/2), 1)``.
* **Camera**: the recording camera's OpenCV optical frame (``T_world_camera`` maps it to the world). When
  the viewer sits at the recording camera, a view ray ``d_view`` is the camera ray
  ``d_cam = R_camera_view d_view`` (``R_camera_view = R_world_camera^T R_world_view``; identity when the
  viewer looks exactly through the recording camera).
* **Pixels**: ``K`` maps a camera ray to pixel coordinates, ``(u, v) = (fx x/z + cx, fy y/z + cy)``; an
  off-centre principal point and fx != fy are handled by going through the ray, never by scaling the
  screen rectangle. Boxes are ``[x0, y0, x1, y1]`` (left top right bottom) clipped to
  ``0 <= u <= width, 0 <= v <= height`` (the range the session store accepts).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

MIN_BOX_PX = 2.0  # a drawn box narrower or lower than this (after clipping) is refused


def _check_view(fov_y: float, aspect: float) -> tuple[float, float]:
    fov_y, aspect = float(fov_y), float(aspect)
    if not (math.isfinite(fov_y) and 0.0 < fov_y < math.pi):
        raise ValueError(f"the view's vertical field of view must be in (0, pi) rad, got {fov_y}")
    if not (math.isfinite(aspect) and aspect > 0.0):
        raise ValueError(f"the canvas aspect (width / height) must be positive, got {aspect}")
    return fov_y, aspect


def _check_K(K) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(f"K must be a finite 3x3 intrinsic matrix with fx, fy > 0, got {K.tolist()}")
    return K


def _rotation(R) -> np.ndarray:
    if R is None:
        return np.eye(3)
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-6):
        raise ValueError("R_camera_view must be a 3x3 rotation matrix")
    return R


def screen_to_view_ray(st: Sequence[float], fov_y: float, aspect: float) -> np.ndarray:
    """The view-frame ray (x right, y down, z forward; z = 1) through normalized screen point ``st``."""
    fov_y, aspect = _check_view(fov_y, aspect)
    s, t = (float(v) for v in st)
    if not (math.isfinite(s) and math.isfinite(t)):
        raise ValueError(f"screen coordinates must be finite, got {tuple(st)}")
    h = math.tan(fov_y / 2.0)
    return np.array([(2.0 * s - 1.0) * h * aspect, (2.0 * t - 1.0) * h, 1.0])


def ray_to_pixel(d_cam: np.ndarray, K) -> tuple[float, float]:
    """Pixel ``(u, v)`` of the camera-frame ray ``d_cam``; ValueError for a ray not in front of the camera."""
    K = _check_K(K)
    d = np.asarray(d_cam, dtype=np.float64)
    if d[2] <= 1e-9:
        raise ValueError("the rectangle reaches behind the recording camera; draw it over the image")
    p = K @ (d / d[2])
    return float(p[0]), float(p[1])


def pixel_to_screen(uv: Sequence[float], fov_y: float, aspect: float, K, R_camera_view=None) -> tuple[float, float]:
    """Inverse of the mapping: normalized screen point where pixel ``uv`` of the recording camera appears."""
    fov_y, aspect = _check_view(fov_y, aspect)
    K, R = _check_K(K), _rotation(R_camera_view)
    d_cam = np.linalg.solve(K, np.array([float(uv[0]), float(uv[1]), 1.0]))
    d_view = R.T @ d_cam
    if d_view[2] <= 1e-9:
        raise ValueError("that pixel is behind the viewer")
    h = math.tan(fov_y / 2.0)
    x, y = d_view[0] / d_view[2], d_view[1] / d_view[2]
    return float((x / (h * aspect) + 1.0) / 2.0), float((y / h + 1.0) / 2.0)


def screen_rect_to_pixel_box(screen_min: Sequence[float], screen_max: Sequence[float], fov_y: float, aspect: float,
                             K, width: int, height: int, R_camera_view=None) -> list[float]:
    """The recording camera's pixel box ``[x0, y0, x1, y1]`` of a screen rectangle (corners ``screen_min``,
    ``screen_max``, normalized canvas coordinates), clipped to the ``width`` x ``height`` image.

    The four corners go screen -> view ray -> camera ray -> pixel; the box is their bounding box (a rectangle
    when ``R_camera_view`` is the identity). ValueError (message for the user) when the rectangle has no
    size, reaches behind the camera, or leaves less than :data:`MIN_BOX_PX` of the image.
    """
    K, R = _check_K(K), _rotation(R_camera_view)
    (s0, t0), (s1, t1) = (tuple(float(v) for v in screen_min), tuple(float(v) for v in screen_max))
    if not all(math.isfinite(v) for v in (s0, t0, s1, t1)):
        raise ValueError("the rectangle's corners are not finite numbers")
    s0, s1 = min(s0, s1), max(s0, s1)
    t0, t1 = min(t0, t1), max(t0, t1)
    if s1 - s0 <= 1e-6 or t1 - t0 <= 1e-6:
        raise ValueError("the rectangle has no size; drag from one corner of the box to the opposite one")
    if int(width) <= 0 or int(height) <= 0:
        raise ValueError(f"the image size must be positive, got {width}x{height}")
    pix = np.array([ray_to_pixel(R @ screen_to_view_ray((s, t), fov_y, aspect), K)
                    for s, t in ((s0, t0), (s1, t0), (s1, t1), (s0, t1))])
    x0, y0 = pix.min(axis=0)
    x1, y1 = pix.max(axis=0)
    if x1 <= 0 or y1 <= 0 or x0 >= width or y0 >= height:
        raise ValueError(f"the rectangle is outside the {width}x{height} image; draw it over the image")
    box = [float(np.clip(x0, 0, width)), float(np.clip(y0, 0, height)),
           float(np.clip(x1, 0, width)), float(np.clip(y1, 0, height))]
    if box[2] - box[0] < MIN_BOX_PX or box[3] - box[1] < MIN_BOX_PX:
        raise ValueError(f"the rectangle covers less than {MIN_BOX_PX:.0f} pixels of the image; drag a bigger box")
    return box


def covering_fov(K, width: int, height: int, aspect: float, margin: float = 1.04) -> float:
    """Vertical fov (rad) of a viewer at the recording camera, with canvas ``aspect``, that shows the whole
    ``width`` x ``height`` image (off-centre principal point included) plus ``margin`` (1.04: 4 % more).

    It is at least the camera's own ``2 atan(H / (2 fy))`` when the principal point is centred and the canvas
    is at least as wide as the image; a narrower canvas widens it so the image's sides stay visible."""
    K = _check_K(K)
    _check_view(1.0, aspect)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    half_y = max(cy, height - cy) / fy           # tan of the half-angles to the image's edges
    half_x = max(cx, width - cx) / fx
    return float(2.0 * math.atan(margin * max(half_y, half_x / float(aspect))))
