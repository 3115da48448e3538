"""Timestamps of recordings (integer nanoseconds), the frame rate they imply, and colour/depth pairing."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

def stamp_ns(header: Any) -> int:
    """A ``std_msgs/Header`` stamp as integer nanoseconds (0 when the driver left it unset)."""
    st = header.stamp
    return int(st.sec) * 1_000_000_000 + int(st.nanosec)


def estimate_fps(times_ns: Sequence[int] | np.ndarray) -> float | None:
    """Frames per second (rounded to 0.001) from the median spacing of distinct ``times_ns``; None if fewer than 2."""
    t = np.unique(np.asarray(times_ns, dtype=np.int64))
    if t.size < 2:
        return None
    step = float(np.median(np.diff(t)))
    return round(1e9 / step, 3) if step > 0 else None


def pair_frames(color_ns: np.ndarray, depth_ns: np.ndarray, max_dt_ns: int) -> list[tuple[int, int]]:
    """Pair colour frames with depth frames by nearest timestamp, one-to-one.

    ``color_ns``/``depth_ns``: timestamps (ns) in message order. A depth frame goes to the colour frame
    nearest to it; colour frames whose nearest depth frame is further than ``max_dt_ns`` away, or was
    taken by a nearer colour frame, get none. Returns (colour index, depth index) sorted by colour time.
    """
    c = np.asarray(color_ns, dtype=np.int64)
    d = np.asarray(depth_ns, dtype=np.int64)
    if c.size == 0 or d.size == 0:
        return []
    d_order = np.argsort(d, kind="stable")
    ds = d[d_order]
    pos = np.searchsorted(ds, c)
    lo = np.clip(pos - 1, 0, ds.size - 1)
    hi = np.clip(pos, 0, ds.size - 1)
    nearest = np.where(np.abs(c - ds[lo]) <= np.abs(ds[hi] - c), lo, hi)
    gap = np.abs(c - ds[nearest])
    best: dict[int, int] = {}
    for ci in np.flatnonzero(gap <= max_dt_ns):
        j = int(nearest[ci])
        if j not in best or gap[ci] < gap[best[j]]:
            best[j] = int(ci)
    pairs = [(ci, int(d_order[j])) for j, ci in best.items()]
    pairs.sort(key=lambda p: (c[p[0]], p[0]))
    return pairs


