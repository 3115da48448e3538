"""Contact windows from hand and object boxes: overlap per frame, threshold, rolling median, refinement.

The thesis' rule: a frame is in contact when the hand box and the object box overlap by more than a
threshold (0.3); a rolling median keeps only sustained contact. Box overlap starts before the fingers
touch (the hand's box covers the object while it descends) and lasts after they let go, so the studio
refines each window's ends with the hand's shape: fingers close onto the object (the hand's metric size
shrinks to its holding size) and open again at release. Pixels for boxes; metres for sizes.
"""

from __future__ import annotations

from typing import Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

Box = Sequence[float]

OverlapMode = Literal["hand", "iou", "min"]


class ContactSettings(BaseModel):
    """How contact windows are found. Frames are indices of the bundle's frames."""

    model_config = ConfigDict(extra="forbid")
    overlap: OverlapMode = Field("hand", description="overlap measure: 'hand' = intersection over the hand box's "
                                 "area (default), 'iou' = intersection over union, 'min' = over the smaller box")
    threshold: float = Field(0.3, ge=0.01, le=1.0, description="overlap above which a frame is in contact")
    median_window: int = Field(5, ge=1, le=61, description="rolling-median window in frames (odd; even is rounded up)")
    min_window: int = Field(8, ge=1, le=300, description="windows shorter than this many frames are dropped "
                            "(a grasp lasts longer than a quarter of a second)")
    refine: Literal["none", "hand_shape"] = Field("hand_shape", description="refine window ends with the hand's "
                                                  "closing and opening ('none' = the thesis' rule alone)")
    merge_gap: int = Field(10, ge=0, le=120, description="overlap windows separated by at most this many frames are "
                           "one contact (the overlap dips while the hand turns a lid)")
    max_missing: float = Field(0.3, ge=0.0, le=1.0, description="windows in which the hand is missing in more than "
                               "this fraction of frames are dropped (the boxes overlap by chance)")
    shape_level: float = Field(0.3, ge=0.0, le=1.0, description="fraction of the way from the holding size to "
                               "the open-hand size at which the fingers count as touching")
    search: int = Field(20, ge=0, le=120, description="frames around each end searched by the refinement")
    max_gap_m: float = Field(0.08, ge=0.0, le=2.0, description="a window is kept only if, in some frame, the hand's "
                             "3D point comes this close to the object's visible 3D points (0 = no check)")
    gap_fill: int = Field(8, ge=0, le=120, description="frames without an object box (hidden by the hand) "
                          "bridged when the overlap before and after is above threshold")


def box_area(b: Box) -> float:
    return max(0.0, b[2] - b[0]) * max(0.0, b[3] - b[1])


def overlap(hand: Box | None, obj: Box | None, mode: OverlapMode = "hand") -> float:
    """Overlap of two [x0, y0, x1, y1] boxes in [0, 1]; NaN when either is missing."""
    if hand is None or obj is None:
        return float("nan")
    iw = min(hand[2], obj[2]) - max(hand[0], obj[0])
    ih = min(hand[3], obj[3]) - max(hand[1], obj[1])
    inter = max(0.0, iw) * max(0.0, ih)
    a_h, a_o = box_area(hand), box_area(obj)
    if mode == "hand":
        den = a_h
    elif mode == "iou":
        den = a_h + a_o - inter
    elif mode == "min":
        den = min(a_h, a_o)
    else:
        raise ValueError(f"unknown overlap mode {mode!r}")
    return inter / den if den > 0 else 0.0


def overlap_signal(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None],
                   mode: OverlapMode = "hand", gap_fill: int = 8) -> np.ndarray:
    """Overlap per frame (NaN where the hand is missing). A run of at most ``gap_fill`` frames where only
    the object box is missing (the hand hides it) takes the smaller of the overlaps on either side."""
    o = np.array([overlap(h, b, mode) for h, b in zip(hand_boxes, object_boxes)], dtype=float)
    hand_ok = np.array([h is not None for h in hand_boxes])
    missing = np.isnan(o) & hand_ok
    k = 0
    n = len(o)
    while k < n:
        if missing[k]:
            j = k
            while j < n and missing[j]:
                j += 1
            if j - k <= gap_fill and k > 0 and j < n and np.isfinite(o[k - 1]) and np.isfinite(o[j]):
                o[k:j] = min(o[k - 1], o[j])
            k = j
        else:
            k += 1
    return o


def rolling_median(x: np.ndarray, window: int) -> np.ndarray:
    """Centred rolling median of a 1-D array; the window shrinks at the ends; NaN entries are skipped."""
    window = max(1, int(window) | 1)
    h = window // 2
    n = len(x)
    out = np.empty(n, dtype=float)
    for k in range(n):
        seg = x[max(0, k - h):min(n, k + h + 1)]
        seg = seg[np.isfinite(seg)]
        out[k] = np.median(seg) if seg.size else np.nan
    return out


def windows_from_flags(flags: np.ndarray, min_length: int = 1) -> list[list[int]]:
    """Inclusive [start, end] runs of True at least ``min_length`` long."""
    out: list[list[int]] = []
    start = None
    for k, f in enumerate(list(flags) + [False]):
        if f and start is None:
            start = k
        elif not f and start is not None:
            if k - start >= min_length:
                out.append([start, k - 1])
            start = None
    return out


def metric_hand_size(hand_boxes: Sequence[Box | None], depths_m: Sequence[float | None], focal_px: float) -> np.ndarray:
    """Hand box size in metres (geometric mean of width and height, scaled by depth / focal); NaN if unknown."""
    out = np.full(len(hand_boxes), np.nan)
    for k, (b, z) in enumerate(zip(hand_boxes, depths_m)):
        if b is not None and z is not None and np.isfinite(z):
            out[k] = np.sqrt(max(box_area(b), 0.0)) * z / focal_px
    return out


def _refine_end(size: np.ndarray, lo: int, hi: int, level: float, closing: bool, min_change: float = 0.006,
                span: int = 5) -> int | None:
    """The frame where the hand finishes closing (``closing``) or starts opening, searched in [lo, hi].

    The event is the first clear shrink (closing) or the last clear growth (opening) of the size over
    ``span`` frames, at least ``min_change`` metres. Returns the first frame at or below ``level`` of the
    way from the closed size to the open size after a closing, or the last such frame before an
    opening; None when the hand does not visibly close or open there.
    """
    n = len(size)
    lo, hi = max(0, lo), min(n - 1, hi)
    if hi - lo < 4:
        return None
    seg = size[lo:hi + 1]
    diff = seg[span:] - seg[:-span]            # change from frame j to j + span
    diff = np.where(np.isfinite(diff), diff, 0.0)
    # the closing is the first clear shrink after the hand arrives, the opening the last clear growth
    # before it leaves (a hand turning with a lid changes its apparent size in between)
    if closing:                                # the strongest shrink
        j = int(np.argmin(diff))
        if -diff[j] < 1.6 * min_change:
            return None
    else:                                      # the last clear growth, at its steepest
        big = np.nonzero(diff >= min_change)[0]
        if not big.size:
            return None
        j0 = big[-1]
        while j0 - 1 >= 0 and diff[j0 - 1] >= min_change:
            j0 -= 1
        j = int(j0 + np.argmax(diff[j0:big[-1] + 1]))
    before = seg[max(0, j - 3):j + 1]
    after = seg[j + span:j + span + 5]
    before, after = before[np.isfinite(before)], after[np.isfinite(after)]
    if not before.size or not after.size:
        return None
    if closing:
        s_open, s_closed = float(np.max(before)), float(np.median(after))
        thr = s_closed + level * (s_open - s_closed)
        for k in range(j, len(seg)):
            if np.isfinite(seg[k]) and seg[k] <= thr:
                return lo + k
        return None
    s_closed, s_open = float(np.median(before)), float(np.max(after))
    thr = s_closed + level * (s_open - s_closed)
    for k in range(j + span, -1, -1):
        if np.isfinite(seg[k]) and seg[k] <= thr:
            return lo + k
    return None


def filter_by_proximity(windows: list[list[int]], gap_m: np.ndarray, max_gap_m: float) -> tuple[list[list[int]], list[str]]:
    """Drop windows in which the hand never comes within ``max_gap_m`` of the object in 3D.

    ``gap_m``: per frame, the distance (m) from the hand's 3D point to the nearest visible object point
    (NaN = unknown). Windows with no known distance are kept.
    """
    kept, warnings = [], []
    for s, e in windows:
        seg = gap_m[s:e + 1]
        seg = seg[np.isfinite(seg)]
        if seg.size and max_gap_m > 0 and seg.min() > max_gap_m:
            warnings.append(f"overlap window [{s}, {e}] dropped: the hand stays {seg.min():.2f} m or more from the "
                            f"object in 3D (boxes overlap in the image only); add it by hand if it is a contact")
        else:
            kept.append([s, e])
    return kept, warnings


def contact_windows(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None],
                    settings: ContactSettings, hand_depths_m: Sequence[float | None] | None = None,
                    focal_px: float | None = None) -> tuple[list[list[int]], dict, list[str]]:
    """Contact windows ``[[start, end], ...]`` (inclusive frames), the per-frame signals, and warnings.

    ``hand_depths_m`` (camera z of the hand per frame, m) and ``focal_px`` enable the hand-shape refinement.
    """
    warnings: list[str] = []
    sig = overlap_signal(hand_boxes, object_boxes, settings.overlap, settings.gap_fill)
    raw = np.where(np.isfinite(sig), sig > settings.threshold, False).astype(float)
    filt = rolling_median(raw, settings.median_window) > 0.5
    wins = []
    for w in windows_from_flags(filt, 1):
        if wins and w[0] - wins[-1][1] - 1 <= settings.merge_gap:
            wins[-1][1] = w[1]
        else:
            wins.append(w)
    wins = [w for w in wins if w[1] - w[0] + 1 >= settings.min_window]
    kept = []
    for s, e in wins:
        missing = sum(hand_boxes[k] is None for k in range(s, e + 1)) / (e - s + 1)
        if missing > settings.max_missing:
            warnings.append(f"overlap window [{s}, {e}] dropped: the hand is missing in {missing:.0%} of its frames")
        else:
            kept.append([s, e])
    wins = kept
    n_raw = len(windows_from_flags(raw > 0.5))
    if n_raw and not wins:
        warnings.append(f"overlap passed {settings.threshold} only briefly (shorter than the median window "
                        f"{settings.median_window} / min window {settings.min_window}); no contact window kept: "
                        "lower median_window or the threshold, or add the window by hand")
    elif not n_raw:
        warnings.append(f"hand and object boxes never overlap by more than {settings.threshold}: no contact found; "
                        "check the boxes, lower the threshold, or add the window by hand")
    size = None
    refined = [list(w) for w in wins]
    if settings.refine == "hand_shape" and hand_depths_m is not None and focal_px:
        size = metric_hand_size(hand_boxes, hand_depths_m, focal_px)
        smooth = rolling_median(size, 3)
        refined = []
        for s, e in wins:
            third = max(3, (e - s) // 3)
            s2 = _refine_end(smooth, s - settings.search, s + max(third, 2 * settings.search), settings.shape_level, True)
            e2 = _refine_end(smooth, e - max(third, settings.search), e + 5, settings.shape_level, False)
            if s2 is None and e2 is None:
                warnings.append(f"overlap window [{s}, {e}] dropped: the hand neither closes nor opens there (its "
                                "boxes only pass over the object); add it by hand if it is a contact")
                continue
            s2 = s if s2 is None else s2
            e2 = e if e2 is None else e2
            refined.append([int(s2), int(e2)] if e2 - s2 + 1 >= settings.min_window else [s, e])
        # refinement may make neighbours touch: merge
        merged: list[list[int]] = []
        for w in sorted(refined):
            if merged and w[0] <= merged[-1][1] + 1:
                merged[-1][1] = max(merged[-1][1], w[1])
            else:
                merged.append(w)
        refined = merged
    signals = {"overlap": sig.tolist(), "raw": raw.astype(bool).tolist(), "filtered": filt.tolist(),
               "overlap_windows": wins, "hand_size_m": None if size is None else size.tolist()}
    return refined, signals, warnings
