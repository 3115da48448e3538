"""Time plots of the studio drawn as images (numpy + OpenCV lines, Pillow text): fast enough to redraw the
frame marker on every frame of playback.

A plot is drawn once per result (:func:`contact_plot` / :func:`tongs_plot` give a :class:`Plot`: the
static image plus how frames map to x pixels); :meth:`Plot.at` adds the current-frame marker to a copy
(~1 ms at 720 px). Images are RGB uint8, drawn at ~1.5x the panel's width so they stay sharp when scaled.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Sequence

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from app.ui import CONTACT_COLOR, HAND_COLOR, OBJECT_COLOR
from app.ui.draw import TRUTH_COLOR

WIDTH = 720
LEFT, RIGHT = 112, 14
INK = (40, 40, 40)
MUTED = (130, 130, 130)
GRID = (228, 228, 228)
BG = (255, 255, 255)
OVERLAP_COLOR = (35, 75, 140)
SHADE = (255, 216, 216)
FLAG_COLORS = {"no_hand": HAND_COLOR, "no_object": OBJECT_COLOR, "no_3d": (150, 60, 200), "jump": (30, 30, 30)}
FLAG_LABELS = {"no_hand": "no hand", "no_object": "no object", "no_3d": "no 3D point", "jump": "jump"}
ROBOT_COLOR = (40, 180, 60)   # the planned path's green (app/ui/plan_panel.py)
SERIES_COLORS = [(20, 20, 20), (230, 90, 20), (30, 140, 200), (40, 160, 70)]


@lru_cache(maxsize=4)
def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


@dataclass
class Plot:
    """A plot image and its frame axis: frame ``k`` is at x = ``x0 + k * dx``; the marker spans ``y0..y1``."""

    image: np.ndarray
    x0: float
    dx: float
    y0: int
    y1: int
    n_frames: int

    def x(self, frame: float) -> int:
        return int(round(self.x0 + frame * self.dx))

    def at(self, frame: int | None, color=(20, 20, 20)) -> np.ndarray:
        """A copy of the image with a vertical marker at ``frame`` (None: no marker)."""
        out = self.image.copy()
        if frame is None or self.n_frames <= 0:
            return out
        x = self.x(min(max(frame, 0), self.n_frames - 1))
        cv2.line(out, (x, self.y0), (x, self.y1), color, 2, cv2.LINE_8)
        cv2.fillConvexPoly(out, np.array([[x - 7, self.y0 - 9], [x + 7, self.y0 - 9], [x, self.y0]], np.int32), color)
        return out


class _Canvas:
    """Lines and fills with OpenCV, text queued and drawn with Pillow at the end."""

    def __init__(self, width: int, height: int):
        self.img = np.full((height, width, 3), BG, np.uint8)
        self.texts: list[tuple] = []

    def text(self, xy, s, size=22, color=INK, anchor="la"):
        self.texts.append((xy, s, size, color, anchor))

    def finish(self) -> np.ndarray:
        im = Image.fromarray(self.img)
        d = ImageDraw.Draw(im)
        for xy, s, size, color, anchor in self.texts:
            d.text(xy, s, fill=tuple(color), font=_font(size), anchor=anchor)
        return np.asarray(im).copy()


def _frame_axis(n: int, width: int) -> tuple[float, float]:
    span = width - LEFT - RIGHT
    dx = span / max(1, n - 1)
    return float(LEFT), dx


def _time_ticks(c: _Canvas, n: int, fps: float, x0: float, dx: float, y: int) -> None:
    dur = max(1e-9, (n - 1) / max(fps, 1e-9))
    for step in (0.1, 0.2, 0.5, 1, 2, 5, 10, 20, 30, 60, 120, 300):
        if dur / step <= 10:
            break
    t = 0.0
    while t <= dur + 1e-9:
        x = int(round(x0 + t * fps * dx))
        cv2.line(c.img, (x, y), (x, y + 6), MUTED, 1)
        c.text((x, y + 8), f"{t:g} s", 17, MUTED, "ma")
        t += step


def _bars(c: _Canvas, windows, x0, dx, y, h, color, filled=True):
    for s, e in windows or []:
        a, b = int(round(x0 + (s - 0.5) * dx)), int(round(x0 + (e + 0.5) * dx))
        cv2.rectangle(c.img, (a, y), (max(a + 1, b), y + h), color, -1 if filled else 2)


def _runs(mask: np.ndarray) -> list[list[int]]:
    out, start = [], None
    for k, f in enumerate(list(mask) + [False]):
        if f and start is None:
            start = k
        elif not f and start is not None:
            out.append([start, k - 1])
            start = None
    return out


def contact_plot(n_frames: int, fps: float, overlap: Sequence[float | None] | None, threshold: float,
                 overlap_windows: Sequence[Sequence[int]] | None, detected: Sequence[Sequence[int]],
                 used: Sequence[Sequence[int]], user_windows: bool, truth: Sequence[Sequence[int]] | None,
                 flags: dict[str, np.ndarray] | None, width: int = WIDTH,
                 robot: Sequence[Sequence[int]] | None = None) -> Plot:
    """The contact signal over time.

    Top: box ``overlap`` per frame (0..1, NaN gaps) with the ``threshold`` (dashed) and the windows the
    rolling median kept (``overlap_windows``, shaded). Below, one strip each: the windows in use
    (``used``: the user's when ``user_windows``, else the detected), the ``detected`` ones (after the
    hand-shape refinement), the ground truth (``truth``, when known), and ``robot``: the frame spans the
    robot's plan follows the hand on (:func:`app.ui.timebase.follow_spans`; None: no plan yet). At the bottom the quality
    ``flags`` (see :func:`app.ui.draw.quality_flags`) and a time axis in seconds.
    """
    n = max(1, int(n_frames))
    plot_h, strip_h, gap, flag_h = 150, 20, 6, 17
    strips = [("yours" if user_windows else "in use", used, CONTACT_COLOR, True),
              ("detected", detected, CONTACT_COLOR, False)]
    if truth is not None:
        strips.append(("truth", truth, TRUTH_COLOR, True))
    if robot is not None:
        strips.append(("robot", robot, ROBOT_COLOR, True))
    flag_keys = [k for k in FLAG_LABELS if flags is not None and k in flags]
    top = 22
    height = top + plot_h + gap + len(strips) * (strip_h + gap) + len(flag_keys) * (flag_h + 3) + 34
    c = _Canvas(width, height)
    x0, dx = _frame_axis(n, width)
    x1 = width - RIGHT
    y_plot0, y_plot1 = top, top + plot_h

    def y_of(v):
        return int(round(y_plot1 - v * plot_h))

    # shaded windows of the filtered signal, grid, threshold
    for s, e in overlap_windows or []:
        a, b = int(round(x0 + (s - 0.5) * dx)), int(round(x0 + (e + 0.5) * dx))
        cv2.rectangle(c.img, (a, y_plot0), (b, y_plot1), SHADE, -1)
    for v in (0.0, 0.25, 0.5, 0.75, 1.0):
        cv2.line(c.img, (int(x0), y_of(v)), (x1, y_of(v)), GRID, 1)
        c.text((LEFT - 8, y_of(v)), f"{v:g}", 16, MUTED, "rm")
    c.text((6, y_plot0 + 4), "overlap", 20, INK)
    yt = y_of(threshold)
    for xs in range(int(x0), x1, 16):
        cv2.line(c.img, (xs, yt), (min(x1, xs + 9), yt), (200, 40, 40), 2)
    c.text((x1 - 4, yt - 4), f"threshold {threshold:.2f}", 18, (200, 40, 40), "rb")
    if overlap is not None:
        ov = np.array([np.nan if v is None else float(v) for v in overlap], dtype=float)
        pts = [(x0 + k * dx, y_of(min(max(v, 0.0), 1.0)) if np.isfinite(v) else 0) for k, v in enumerate(ov)]
        for k in range(len(ov) - 1):
            if np.isfinite(ov[k]) and np.isfinite(ov[k + 1]):
                cv2.line(c.img, (int(pts[k][0]), pts[k][1]), (int(pts[k + 1][0]), pts[k + 1][1]), OVERLAP_COLOR, 2,
                         cv2.LINE_AA)
            elif np.isfinite(ov[k]):
                cv2.circle(c.img, (int(pts[k][0]), pts[k][1]), 2, OVERLAP_COLOR, -1)
    y = y_plot1 + gap
    for label, wins, color, filled in strips:
        cv2.rectangle(c.img, (int(x0), y), (x1, y + strip_h), (246, 246, 246), -1)
        _bars(c, wins, x0, dx, y, strip_h, color, filled)
        c.text((6, y + strip_h // 2), label, 19, INK, "lm")
        y += strip_h + gap
    for key in flag_keys:
        c.text((6, y + flag_h // 2), FLAG_LABELS[key], 17, (90, 90, 90), "lm")
        _bars(c, _runs(np.asarray(flags[key], dtype=bool)), x0, dx, y, flag_h, FLAG_COLORS[key], True)
        cv2.line(c.img, (int(x0), y + flag_h), (x1, y + flag_h), GRID, 1)
        y += flag_h + 3
    _time_ticks(c, n, fps, x0, dx, y + 2)
    return Plot(c.finish(), x0, dx, y_plot0, y, n)


def tongs_plot(n_frames: int, fps: float, series: dict[str, Sequence[float | None]],
               windows: Sequence[Sequence[int]] | None = None, width: int = WIDTH) -> Plot:
    """Lines over time in millimetres (opening width and d1..d3 of tongs bundles), contact ``windows``
    shaded; NaN / None values leave gaps."""
    n = max(1, int(n_frames))
    plot_h, top = 140, 34
    height = top + plot_h + 40
    c = _Canvas(width, height)
    x0, dx = _frame_axis(n, width)
    x1 = width - RIGHT
    arrays = {k: np.array([np.nan if v is None else 1000.0 * float(v) for v in vals], dtype=float)
              for k, vals in series.items() if vals is not None}
    finite = np.concatenate([a[np.isfinite(a)] for a in arrays.values()]) if arrays else np.zeros(0)
    lo, hi = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if hi - lo < 1e-6:
        lo, hi = lo - 1, hi + 1
    pad = 0.08 * (hi - lo)
    lo, hi = lo - pad, hi + pad

    def y_of(v):
        return int(round(top + plot_h - (v - lo) / (hi - lo) * plot_h))

    for s, e in windows or []:
        a, b = int(round(x0 + (s - 0.5) * dx)), int(round(x0 + (e + 0.5) * dx))
        cv2.rectangle(c.img, (a, top), (b, top + plot_h), SHADE, -1)
    for v in np.linspace(lo, hi, 5)[1:-1]:
        cv2.line(c.img, (int(x0), y_of(v)), (x1, y_of(v)), GRID, 1)
        c.text((LEFT - 8, y_of(v)), f"{v:.0f}", 17, MUTED, "rm")
    c.text((6, top + plot_h // 2), "mm", 20, INK, "lm")
    lx = int(x0)
    for i, (name, a) in enumerate(arrays.items()):
        color = SERIES_COLORS[i % len(SERIES_COLORS)]
        for k in range(len(a) - 1):
            if np.isfinite(a[k]) and np.isfinite(a[k + 1]):
                cv2.line(c.img, (int(x0 + k * dx), y_of(a[k])), (int(x0 + (k + 1) * dx), y_of(a[k + 1])), color, 2,
                         cv2.LINE_AA)
        cv2.line(c.img, (lx, 12), (lx + 18, 12), color, 3)  # legend along the top
        c.text((lx + 24, 12), name, 18, color, "lm")
        lx += 40 + int(_font(18).getlength(name))
    _time_ticks(c, n, fps, x0, dx, top + plot_h + 6)
    return Plot(c.finish(), x0, dx, top, top + plot_h, n)
