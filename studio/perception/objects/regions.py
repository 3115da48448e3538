"""Regions of an image for the object detector: a view (a region of a frame at a scale, with its colour and
depth masks), connected components and their boxes (full-resolution pixels [x0, y0, x1, y1]), and small box
helpers."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import cv2
import numpy as np

from studio.geometry.boxes import clip_box


def _clip_box(box: Sequence[float], w: int, h: int) -> np.ndarray | None:
    """``box`` clipped to a w x h image (:func:`studio.geometry.boxes.clip_box`), None when malformed or
    under 1 px wide or tall."""
    return clip_box(box, w, h, min_size_px=1.0)


def _union(boxes: Sequence[np.ndarray]) -> np.ndarray:
    a = np.asarray(boxes, float).reshape(-1, 4)
    return np.array([a[:, 0].min(), a[:, 1].min(), a[:, 2].max(), a[:, 3].max()])


def _inside_fraction(box: Sequence[float], other: Sequence[float] | None) -> float:
    """Fraction of ``box``'s area inside ``other``."""
    if other is None:
        return 0.0
    ix = max(0.0, min(box[2], other[2]) - max(box[0], other[0]))
    iy = max(0.0, min(box[3], other[3]) - max(box[1], other[1]))
    a = max(1e-9, (box[2] - box[0]) * (box[3] - box[1]))
    return ix * iy / a


def _tag_corners(tags_k: Any, tag_id: int) -> np.ndarray | None:
    """(4, 2) corners of tag ``tag_id`` in one frame's tags (dicts or TagDetection objects), or None."""
    if not tags_k:
        return None
    for t in tags_k:
        tid = t.get("id") if isinstance(t, dict) else getattr(t, "id", None)
        try:
            if tid is None or int(tid) != int(tag_id):
                continue
        except (TypeError, ValueError):
            continue
        c = t.get("corners") if isinstance(t, dict) else getattr(t, "corners", None)
        try:
            c = np.asarray(c, float).reshape(4, 2)
        except (TypeError, ValueError):
            return None
        if np.all(np.isfinite(c)):
            return c
    return None


@dataclass
class _View:
    """One frame analysed over a region: ``roi`` (x0, y0, x1, y1) full-res pixels, sampled every ``s``
    pixels (colour averaged over s x s blocks, depth the block's first pixel)."""

    roi: tuple[int, int, int, int]
    s: int
    hsv: np.ndarray
    raw: np.ndarray | None = None
    excl: np.ndarray | None = None
    valid: np.ndarray | None = None
    mask: np.ndarray | None = None

    def to_full(self, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        s, (ox, oy) = self.s, self.roi[:2]
        return np.array([ox + s * x0, oy + s * y0, ox + s * x1, oy + s * y1], float)

    def to_local(self, box: np.ndarray) -> tuple[int, int, int, int]:
        s, (ox, oy) = self.s, self.roi[:2]
        h, w = self.hsv.shape[:2]
        x0 = int(np.clip(np.floor((box[0] - ox) / s), 0, w))
        y0 = int(np.clip(np.floor((box[1] - oy) / s), 0, h))
        x1 = int(np.clip(np.ceil((box[2] - ox) / s), x0, w))
        y1 = int(np.clip(np.ceil((box[3] - oy) / s), y0, h))
        return x0, y0, x1, y1


@dataclass
class _Component:
    """A connected blob of a view's mask: local box and pixel count, and the view it lives in."""

    x: int
    y: int
    w: int
    h: int
    area: int
    contour: np.ndarray
    view: _View

    @property
    def box(self) -> tuple[int, int, int, int]:
        return self.x, self.y, self.x + self.w, self.y + self.h

    @property
    def fbox(self) -> np.ndarray:
        return self.view.to_full(*self.box)

    @property
    def farea(self) -> float:
        return float(self.area * self.view.s ** 2)

    @property
    def fcentre(self) -> tuple[float, float]:
        b = self.fbox
        return 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])


def _components(view: _View, min_area: int, mask: np.ndarray | None = None) -> list[_Component]:
    """Outer contours of the view's mask (uint8) with their pixel counts, largest first."""
    mask = view.mask if mask is None else mask
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area:
            continue
        area = cv2.countNonZero(mask[y:y + h, x:x + w]) if w * h > 1 else 1
        if area >= min_area:
            out.append(_Component(x, y, w, h, area, c, view))
    out.sort(key=lambda c: -c.area)
    return out


_KERNEL3 = np.ones((3, 3), np.uint8)
