"""Axis-aligned pixel boxes ``[x0, y0, x1, y1]`` (x right, y down, x0 < x1, y0 < y1): overlap and clipping.

One behaviour everywhere: a missing box (None) overlaps nothing, so :func:`box_iou` is 0.0 for it (a
caller that wants to leave missing boxes out of a statistic, such as :mod:`studio.evaluate`, skips them
itself), and :func:`clip_box` returns None for a malformed box or one left empty by the image's edges.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np


def box_iou(a: Sequence[float] | None, b: Sequence[float] | None) -> float:
    """Intersection over union of two boxes; 0.0 when either is None or the union is empty."""
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def clip_box(box: Sequence[float] | np.ndarray | None, width: int, height: int,
             min_size_px: float = 0.0) -> np.ndarray | None:
    """``box`` clipped to a ``width`` x ``height`` image as a float (4,) array; None when it is None,
    malformed (not 4 finite numbers) or, once clipped, not wider and taller than 0 px and at least
    ``min_size_px``."""
    if box is None:
        return None
    try:
        b = np.asarray(box, float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if b.size != 4 or not np.all(np.isfinite(b)):
        return None
    b = np.array([np.clip(b[0], 0, width), np.clip(b[1], 0, height), np.clip(b[2], 0, width), np.clip(b[3], 0, height)])
    bw, bh = b[2] - b[0], b[3] - b[1]
    if bw <= 0 or bh <= 0 or bw < min_size_px or bh < min_size_px:
        return None
    return b
