"""The thesis' box-overlap contact model (``contact.model = "boxes"``) and its refinement of window ends
with the hand's size and its 3D point; also the first stage of the 3D model (:mod:`.decide`).

The thesis' rule: a frame is in contact when the hand box and the object box overlap by more than a
threshold (0.3); a rolling median keeps only sustained contact. Box overlap starts before the fingers
touch (the hand's box covers the object while it descends, and a large object's box long before) and
lasts after they let go, so the studio refines each overlap window with physical cues:

* anchors (:func:`hold_anchors`): the hand comes to rest on the object (A), moves it (the object box
  changes most over that motion) and rests again (D) before leaving; "still" is relative to the hand's
  own fast speed, so the frame rate and the person's speed do not matter;
* an object whose box is smaller than the hand's is *enclosed*: contact starts when the fingers have
  closed onto it (the hand's metric size, box side x depth / focal, has come down to within
  ``shape_level`` of its closed size at A) and ends once they have opened ``open_level`` of the way
  back after D *and* the hand has moved ``enclosing_leave_m`` from its rest (a squeezed object is
  still touched while the fingers relax, a hooked one while the hand starts to lift);
* a *part* of a larger object (a handle on a lid) is touched as the hand arrives and while it leaves:
  contact starts where the hand is within ``arrive_m`` (3D) of its rest point A and ends once it is
  ``leave_m`` from its rest point D (the fingers' shape changes little, and turns with the lid);
* a hand *hidden by the part it moves* (a lid opened past vertical towards the camera covers the hand
  on its handle; :func:`hidden_hold`): the hand is lost for ``hidden_frames`` while moving, its box on the
  object's. It holds the part until the part comes to rest (R: the lid tracked in depth about its fitted
  hinge, :mod:`studio.perception.object3d`, its angle within ``part_rest_deg`` of its final angle; else
  the object box stopping), so the motion runs from its rest before to R (without this the only "motion"
  seen is the descent onto the handle and the window ends as the lid starts to turn). The release is not
  seen: it is put ``hidden_release`` x (R - start) after R (the person lets go after a pause in
  proportion to the demonstration's pace; 0.29 is the median on seeds 0-4, measured with the hand in view);
* without 3D points, or when the object never moves with the hand, the hand's size alone is searched
  around the window ends (the strongest shrink, the last growth); a window in which the hand never slows
  below ``pass_ratio`` of its fast speed is the hand passing over the object, and is dropped.

Overlap windows with the refinement use hysteresis (``release_ratio``): a hand box larger than the toy it
carries overlaps it only ~0.3. Pixels for boxes; metres for sizes and points.

Measured (``studio bench perception``, 640x480, 150 frames; parameters chosen on seeds 0-4, checked on
fresh seeds 10-14 and 5): window start/end error |frames| median / worst on seeds 0-4: pick_place 0 / 1,
box_open 0.5 / 2 (before: 1.5 / 38 and 8 / 27); on seeds 10-14: 1 / 3 and 1 / 2. The thresholds
(``still_ratio`` 0.12-0.25, ``arrive_m`` 14-22 mm, ``leave_m`` 25-30 mm, ``enclosing_leave_m`` 6-12 mm)
keep the worst error over those 21 demonstrations at 3 frames (pick_place) and 2 (box_open) anywhere
in those ranges (``still_ratio`` 0.10 is too low: a noisy rest is missed and a window ends 36 frames late).
A hand hidden by the lid (box_open seeds 100-119, 4 of 20 hide it; ``hidden_release`` chosen on seeds
0-4 with the hand in view): start/end error on seeds 104 / 107 / 112 / 119 from +3/-19, -17/-44, -16/-50,
-34/-19 to -1/0, 0/-1, +1/-4, -1/+2 frames; a 300-frame demonstration (seed 31) from -39/-85 and a
hand flying over the box taken for a second window to 0/-3, one window; all other seeds (and pick_place
0-4, 100-119) unchanged. The hidden end is an estimate (the release is not seen): applied to 19 seeds
with the hand in view (0-4, 10-14, 100-110 but 104/107) it is within median 1 / worst 3 frames of the
true end (0.25 / 0.33 instead of 0.29: median 2, worst 5 / 4); 4 frames early on seed 112 (the longest
release).

Limits: the enclosing / part decision is the object box against the hand box (a toy under the hand vs a
lid around a handle), so a small object grasped by a part, or a large one held in the whole hand, gets
the other rule; the anchors need the object box to move while the hand moves it (pressing a button
or touching without moving falls back to the hand's size); a hand that never rests on the object
(grabbing on the fly) gives no anchors either, and one that never slows down is dropped as passing over
it. A hidden hand's release is timed, not seen; one that lets go while hidden and comes back to the
part is not told from one that held on.
"""

from __future__ import annotations

import hashlib
from typing import Sequence

import numpy as np
from studio.memo import Memo
from studio.perception.contact.settings import ContactSettings, OverlapMode

Box = Sequence[float]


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


def hysteresis_flags(sig: np.ndarray, enter: float, stay: float) -> np.ndarray:
    """True from a frame above ``enter`` while the signal stays above ``stay`` (NaN = a missing hand: ends it)."""
    out = np.zeros(len(sig), bool)
    on = False
    for k, x in enumerate(sig):
        on = bool(np.isfinite(x) and (x > enter or (on and x > stay)))
        out[k] = on
    return out


def hand_speed(points: np.ndarray) -> np.ndarray:
    """Speed of the hand's 3D point per frame (m per frame): central differences, one-sided next to a missing
    point, across a single missing point; NaN without two valid points."""
    n = len(points)
    out = np.full(n, np.nan)
    ok = np.all(np.isfinite(points), axis=1)
    for k in range(n):
        a = k - 1 if k > 0 and ok[k - 1] else k
        b = k + 1 if k + 1 < n and ok[k + 1] else k
        if b > a and ok[a] and ok[b]:
            out[k] = float(np.linalg.norm(points[b] - points[a])) / (b - a)
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Inclusive [a, b] runs of True."""
    return [(a, b) for a, b in windows_from_flags(mask, 1)]


def _box_change(boxes: Sequence[Box | None], a: int, b: int) -> float:
    """How much the object box changed from frame a to frame b (pixels: largest corner move); 0 if unknown."""
    ba = next((boxes[k] for k in range(a, -1, -1) if boxes[k] is not None), None)
    bb = next((boxes[k] for k in range(b, len(boxes)) if boxes[k] is not None), None)
    if ba is None or bb is None:
        return 0.0
    return float(np.max(np.abs(np.asarray(bb, float) - np.asarray(ba, float))))


def hold_anchors(speed: np.ndarray, object_boxes: Sequence[Box | None], lo: int, hi: int,
                 still_ratio: float, min_rest: int = 2, core: tuple[int, int] | None = None,
                 tail_rest: int | None = None) -> tuple[int, int] | None:
    """Where the hand comes to rest on the object before moving it, and rests again after: (A, D) frames.

    In [lo, hi], the hand is still below ``still_ratio`` x its 90th-percentile speed inside ``core``
    (the overlap window, default [lo, hi]: not the hand leaving the view, where detections jump) for at least
    ``min_rest`` frames (a single slow frame is noise, not a rest), and the rest touches ``core`` (a hand
    still before it reaches the object is not holding it). The manipulation is
    the run of motion between two still runs over which the object box changes most (the object moves
    with the hand); A is the first frame of the still run before it, D the last of the still run after.
    None when no such motion is seen (the object never moves with the hand).

    ``tail_rest``: the frame where the part a hidden hand holds comes to rest (:func:`hidden_hold`); it
    counts as a one-frame rest after the last one seen (the hand, holding the part, rests with it).
    """
    n = len(speed)
    lo, hi = max(0, lo), min(n - 1, hi)
    seg = speed[lo:hi + 1]
    if np.sum(np.isfinite(seg)) < 8:
        return None
    c_lo, c_hi = core if core is not None else (lo, hi)
    core_seg = speed[max(lo, c_lo):min(hi, c_hi) + 1]
    if not np.isfinite(core_seg).any():
        return None
    fast = float(np.nanpercentile(core_seg, 90))
    if not fast > 0:
        return None
    still = np.where(np.isfinite(seg), seg < still_ratio * fast, False)
    # A rest on the object touches the overlap window: the hand resting before it reaches (or after it
    # left) the object, with no box overlap, is not a hold.
    runs = [(a + lo, b + lo) for a, b in _runs(still)
            if b - a + 1 >= min_rest and b + lo >= c_lo and a + lo <= c_hi]
    if tail_rest is not None and (not runs or tail_rest > runs[-1][1]):
        runs.append((int(tail_rest), int(tail_rest)))
    best, best_change = None, 0.0
    for (a0, b0), (a1, b1) in zip(runs, runs[1:]):
        change = _box_change(object_boxes, b0, a1)
        if change > best_change:
            best, best_change = (a0, b1, b0, a1), change
    if best is None or best_change < 4.0:
        return None
    a0, b1, b0, a1 = best
    return a0, b1


def _plateau_start(size: np.ndarray, A: int, level: float, min_change: float) -> int | None:
    """Closing onto an object: the first frame the hand's size has come down to within ``level`` of the
    way from its closed size (around A, where it rests) to its open size before; None if it does not shrink."""
    n = len(size)
    closed_seg = size[A:min(n, A + 5)]
    pre = size[max(0, A - 16):max(0, A - 1)]
    if np.sum(np.isfinite(closed_seg)) < 2 or np.sum(np.isfinite(pre)) < 3:
        return None
    closed = float(np.nanmedian(closed_seg))
    j_open = max(0, A - 16) + int(np.nanargmax(pre))
    s_open = float(size[j_open])
    if s_open - closed < min_change:
        return None
    thr = closed + level * (s_open - closed)
    for k in range(j_open, min(n, A + 3)):
        if np.isfinite(size[k]) and size[k] <= thr:
            return k
    return None


def _plateau_end(size: np.ndarray, D: int, level: float, min_change: float) -> int | None:
    """Opening after a hold ending at D: the last frame before the hand's size has moved ``level`` of the
    way from its holding size to its open size (the extreme within 15 frames after D); None when it
    changes by less than ``min_change`` (m)."""
    n = len(size)
    hold_seg = size[max(0, D - 4):D + 1]
    after = size[D:min(n, D + 16)]
    if np.sum(np.isfinite(hold_seg)) < 2 or np.sum(np.isfinite(after)) < 3:
        return None
    hold = float(np.nanmedian(hold_seg))
    dev = np.where(np.isfinite(after), after - hold, 0.0)
    j_open = int(np.argmax(np.abs(dev)))
    change = float(abs(dev[j_open]))
    if change < min_change:
        return None
    for j in range(max(0, D - 2), D + j_open + 1):
        if np.isfinite(size[j]) and abs(size[j] - hold) > level * change:
            return j - 1
    return None


def _arrive(points: np.ndarray, A: int, radius: float, lo: int) -> int:
    """The first frame from which the hand stays within ``radius`` (m) of its rest point at A (searched back to lo)."""
    k = A
    while k - 1 >= max(0, lo) and (not np.all(np.isfinite(points[k - 1]))
                                   or np.linalg.norm(points[k - 1] - points[A]) <= radius):
        k -= 1
    return k


def _leave(points: np.ndarray, D: int, radius: float, hi: int) -> int:
    """The last frame up to which the hand stays within ``radius`` (m) of its rest point at D (searched up to hi)."""
    n = len(points)
    k = D
    while k + 1 <= min(n - 1, hi) and (not np.all(np.isfinite(points[k + 1]))
                                       or np.linalg.norm(points[k + 1] - points[D]) <= radius):
        k += 1
    return k


def hand_lost_on_object(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None], speed: np.ndarray,
                        moving: float, lo: int, hi: int, min_frames: int, threshold: float,
                        mode: OverlapMode = "hand") -> int | None:
    """The last frame L in [lo, hi] where the hand is seen before it is lost for ``min_frames`` frames (or
    until the video ends, at least 2) while moving (3D speed at least ``moving``, m per frame, in one of its
    last 3 frames) with its box on the object's (overlap above ``threshold``): a hand hidden by the part it
    moves, not one that let go (it rests first) or left the object (its box leaves the object's). None if none."""
    n = len(hand_boxes)
    lo, hi = max(1, lo), min(n - 1, hi)
    for k in range(lo, hi + 1):
        if hand_boxes[k] is not None or hand_boxes[k - 1] is None:
            continue
        j = k
        while j < n and hand_boxes[j] is None:
            j += 1
        if j - k < min_frames and not (j == n and j - k >= 2):
            continue
        L = k - 1
        recent = speed[max(0, L - 2):L + 1]
        recent = recent[np.isfinite(recent)]
        if (recent.size and float(recent.max()) >= moving
                and overlap(hand_boxes[L], object_boxes[L], mode) > threshold):
            return L
    return None


def _box_rest(boxes: Sequence[Box | None], L: int, hi: int, tol_px: float = 2.0) -> int:
    """The first frame from which the object box stays within ``tol_px`` of the box before (searched in (L, hi])."""
    rest = L
    prev = boxes[L]
    for k in range(L + 1, min(len(boxes) - 1, hi) + 1):
        b = boxes[k]
        if b is None:
            continue
        if prev is not None and float(np.max(np.abs(np.asarray(b, float) - np.asarray(prev, float)))) > tol_px:
            rest = k
        prev = b
    return rest


def part_rest_frame(depth_at, K: np.ndarray, grasp_point: np.ndarray, first: int, L: int, hi: int,
                    hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None],
                    rest_deg: float) -> tuple[int | None, dict[int, float]]:
    """Where the hinged part held at ``grasp_point`` (camera frame, m, the hand at rest in frame ``first``)
    comes to rest: the lid tracked in depth from ``first`` to ``hi`` (:func:`studio.perception.object3d.
    track_part_planes`), its hinge fitted, the first frame from which its angle stays within ``rest_deg``
    (deg) of its final angle (the median of the last 5 tracked), at least ``L``. Also the angles (rad) per
    tracked frame. (None, {}) when no part turning about a hinge is found."""
    from studio.perception.object3d import fit_hinge, part_angles, track_part_planes

    planes = track_part_planes(depth_at, K, list(range(first, hi + 1)), np.asarray(grasp_point, float),
                               hand_boxes, object_boxes)
    hinge = fit_hinge(planes, np.asarray(grasp_point, float))
    if hinge is None or hinge.residual_m > 0.006 or hinge.planarity > 0.1:
        return None, {}
    ang = part_angles(planes, hinge)
    ks = sorted(ang)
    if len(ks) < 8 or ks[-1] <= L:
        return None, {}
    final = float(np.median([ang[k] for k in ks[-5:]]))
    tol = np.radians(rest_deg)
    rest = ks[0]
    for i, k in enumerate(ks):
        if abs(ang[k] - final) > tol:
            rest = ks[i + 1] if i + 1 < len(ks) else k
    return max(int(rest), L), ang


_REST_MEMO = Memo(16)   # part_rest_frame's (rest frame, angles) by its inputs


def _part_rest_memo(depth_at, K, grasp_point, first, L, hi, hand_boxes, object_boxes, rest_deg):
    """:func:`part_rest_frame`, memoised (16 calls) on a bundle's depth source and exactly its other inputs,
    so that an edit re-running the contact stage does not track the lid again; not memoised for other
    depth sources."""
    owner = getattr(depth_at, "__self__", None)
    root = getattr(owner, "root", None)
    key = None
    if root is not None:
        h = hashlib.sha256(f"{root}|{id(owner)}|{getattr(depth_at, '__name__', '')}|{first}|{L}|{hi}|{rest_deg}".encode())
        h.update(np.asarray(K, float).tobytes())
        h.update(np.asarray(grasp_point, float).tobytes())
        for k in range(first, hi + 1):
            for b in (hand_boxes[k], object_boxes[k]):
                h.update(b"-" if b is None else np.asarray(b, float).tobytes())
        key = h.hexdigest()
        hit = _REST_MEMO.get(key)
        if hit is not None:
            return hit[0], dict(hit[1])
    R, ang = part_rest_frame(depth_at, K, grasp_point, first, L, hi, hand_boxes, object_boxes, rest_deg)
    if key is not None:
        _REST_MEMO.put(key, (R, dict(ang)))
    return R, ang


def hidden_hold(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None], points: np.ndarray,
                speed: np.ndarray, s: int, e: int, lo: int, hi: int, settings: ContactSettings,
                depth_at=None, K: np.ndarray | None = None) -> tuple[int, int] | None:
    """A hand hidden by the part it moves: (L, R), the last frame it is seen (moving on the object,
    :func:`hand_lost_on_object`) and the frame the part comes to rest after it (a hinged part tracked in
    depth when ``depth_at`` (frame -> depth, m) and ``K`` are given, :func:`part_rest_frame`; else the
    object box stops changing). None when the hand is not lost on the object in [s, hi]."""
    if settings.hidden_frames <= 0:
        return None
    core = speed[max(lo, s):min(hi, e) + 1]
    if not np.isfinite(core).any():
        return None
    fast = float(np.nanpercentile(core, 90))
    L = hand_lost_on_object(hand_boxes, object_boxes, speed, settings.still_ratio * fast, s, min(hi, e + 2),
                            settings.hidden_frames, settings.threshold, settings.overlap)
    if L is None:
        return None
    n = len(hand_boxes)
    far = min(n - 1, hi + settings.search, L + 2 * settings.search)
    R = None
    if depth_at is not None and K is not None:
        still = np.where(np.isfinite(speed[lo:L + 1]), speed[lo:L + 1] < settings.still_ratio * fast, False)
        runs = [(a + lo, b + lo) for a, b in _runs(still) if b - a + 1 >= 2]
        if runs:                                      # the hand's last rest before it moved the part
            a0, b0 = runs[-1]
            ok = [k for k in range(a0, b0 + 1) if np.all(np.isfinite(points[k]))]
            if ok:
                R, _ = _part_rest_memo(depth_at, K, np.median(points[ok], axis=0), a0, L, far, hand_boxes,
                                       object_boxes, settings.part_rest_deg)
    if R is None:
        R = _box_rest(object_boxes, L, far)
    return L, int(R)


def grasp_kind(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None], frame: int,
               before: int = 10) -> str | None:
    """``"enclosing"`` when the object's box is smaller than the hand's (median area ratio over ``frame``
    and the ``before`` frames before it: a toy in the hand), ``"part"`` when larger (a handle on a lid),
    None when neither box is known there."""
    ratio = []
    for k in range(max(0, frame - before), min(len(hand_boxes), frame + 1)):
        if hand_boxes[k] is not None and object_boxes[k] is not None and box_area(hand_boxes[k]) > 0:
            ratio.append(box_area(object_boxes[k]) / box_area(hand_boxes[k]))
    if not ratio:
        return None
    return "enclosing" if float(np.median(ratio)) < 1.0 else "part"


def refine_window(s: int, e: int, size: np.ndarray | None, points: np.ndarray | None,
                  hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None],
                  settings: ContactSettings, min_change: float = 0.006,
                  bounds: tuple[int, int] | None = None, depth_at=None,
                  K: np.ndarray | None = None) -> tuple[int | None, int | None, str]:
    """Start and end of the contact inside overlap window [s, e] (None = not found), and how they were found.

    ``bounds`` (first, last frame) keeps the search off neighbouring windows; ``min_change`` (m) is the
    smallest change of the hand's size that counts as closing or opening.

    The hand comes to rest on the object (A), moves it, and rests again (D) before leaving
    (:func:`hold_anchors`, from the hand's 3D speed and the object box moving). An object smaller than
    the hand is enclosed: contact starts when the fingers have closed onto it (the hand's metric size
    reaches its closed size) and ends once they have opened and the hand has moved ``enclosing_leave_m``
    off its rest point. A part of a larger
    object (a handle) is touched as the hand arrives: contact starts within ``arrive_m`` of the rest point
    and ends ``leave_m`` after it (3D). Without 3D points the size alone is used around the window ends.

    A hand lost while it moves the object with it (:func:`hidden_hold`: hidden by the lid it opens) still
    holds it until the part comes to rest (R, tracked in depth with ``depth_at`` / ``K``, else the object
    box); when that makes the motion with the largest object change, D is R and the end, not seen, is
    ``hidden_release`` x (R - start) frames after it ("hidden").
    """
    level = settings.shape_level
    b_lo, b_hi = bounds if bounds is not None else (0, len(hand_boxes) - 1)
    lo, hi = max(b_lo, s - settings.search), min(b_hi, e + settings.search)
    anchors = None
    hidden = None
    if points is not None:
        speed = rolling_median(hand_speed(points), 3)
        anchors = hold_anchors(speed, object_boxes, lo, hi, settings.still_ratio, core=(s, e))
        hid = hidden_hold(hand_boxes, object_boxes, points, speed, s, e, lo, hi, settings, depth_at, K)
        if hid is not None:
            with_tail = hold_anchors(speed, object_boxes, lo, hi, settings.still_ratio, core=(s, e),
                                     tail_rest=hid[1])
            if with_tail is not None and with_tail[1] == hid[1]:
                anchors, hidden = with_tail, hid
    if anchors is None:
        if points is not None and settings.pass_ratio > 0:
            seg = speed[s:e + 1]
            seg = seg[np.isfinite(seg)]
            if seg.size >= 3 and float(seg.min()) >= settings.pass_ratio * float(np.percentile(seg, 90)):
                return None, None, "pass"       # the hand never slows down: it passes over the object
        if size is None:
            return None, None, "none"
        third = max(3, (e - s) // 3)
        s2 = _refine_end(size, s - settings.search, s + max(third, 2 * settings.search), level, True)
        e2 = _refine_end(size, e - max(third, settings.search), e + 5, level, False)
        return s2, e2, "size"
    A, D = anchors
    enclosing = grasp_kind(hand_boxes, object_boxes, A) == "enclosing"
    s2 = e2 = None
    how = "enclosing" if enclosing else "part"
    if hidden is not None:
        if enclosing and size is not None:
            s2 = _plateau_start(size, A, level, min_change)
        if s2 is None:
            s2 = _arrive(points, A, settings.arrive_m, max(lo, A - settings.search))
        e2 = D + int(np.floor(settings.hidden_release * (D - s2) + 0.5))
        return s2, min(max(e2, D), b_hi), "hidden"
    if enclosing and size is not None:
        s2 = _plateau_start(size, A, level, min_change)
        e2 = _plateau_end(size, D, settings.open_level, min_change)
    if s2 is None:
        s2 = _arrive(points, A, settings.arrive_m, max(lo, A - settings.search))
    if e2 is None:
        e2 = _leave(points, D, settings.leave_m, min(hi, D + settings.search))
    elif settings.enclosing_leave_m > 0:     # released once the fingers have opened and the hand has moved off
        e2 = max(e2, _leave(points, D, settings.enclosing_leave_m, min(hi, D + settings.search)))
    return s2, e2, how


def contact_windows(hand_boxes: Sequence[Box | None], object_boxes: Sequence[Box | None],
                    settings: ContactSettings, hand_depths_m: Sequence[float | None] | None = None,
                    focal_px: float | None = None,
                    hand_points_m: Sequence[Sequence[float] | None] | None = None,
                    depth_at=None, K: np.ndarray | None = None
                    ) -> tuple[list[list[int]], dict, list[str]]:
    """Contact windows ``[[start, end], ...]`` (inclusive frames), the per-frame signals, and warnings.

    ``hand_depths_m`` (camera z of the hand per frame, m) and ``focal_px`` enable the hand-shape
    refinement; ``hand_points_m`` (the hand's 3D point per frame in any fixed frame, e.g. the camera's, m;
    None = unknown) enables the rest / motion anchors of :func:`refine_window`; with them, ``depth_at``
    (frame -> metric depth (H, W) or None) and ``K`` (3x3 intrinsics; hand points then in the camera frame)
    let a hand hidden by the lid it opens hold it until the lid, tracked in depth, comes to rest.
    """
    warnings: list[str] = []
    sig = overlap_signal(hand_boxes, object_boxes, settings.overlap, settings.gap_fill)
    raw = np.where(np.isfinite(sig), sig > settings.threshold, False).astype(float)
    refine = settings.refine == "hand_shape" and hand_depths_m is not None and bool(focal_px)
    if refine:
        raw = hysteresis_flags(sig, settings.threshold, settings.release_ratio * settings.threshold).astype(float)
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
    how_list: list[str] = []
    refined_how: list[list] = []    # [start, end, how] per refined window, before merging
    if refine:
        size = metric_hand_size(hand_boxes, hand_depths_m, focal_px)
        smooth = rolling_median(size, 3)
        points = None
        if hand_points_m is not None:
            points = np.array([np.full(3, np.nan) if p is None else np.asarray(p, float) for p in hand_points_m])
        refined = []
        for i, (s, e) in enumerate(wins):
            bounds = (wins[i - 1][1] + 1 if i else 0, wins[i + 1][0] - 1 if i + 1 < len(wins) else len(hand_boxes) - 1)
            s2, e2, how = refine_window(s, e, smooth, points, hand_boxes, object_boxes, settings, bounds=bounds,
                                        depth_at=depth_at, K=K)
            if how == "pass":
                warnings.append(f"overlap window [{s}, {e}] dropped: the hand passes over the object without "
                                "slowing down; add it by hand if it is a contact")
                continue
            if s2 is None and e2 is None:
                warnings.append(f"overlap window [{s}, {e}] dropped: the hand neither closes nor opens there (its "
                                "boxes only pass over the object); add it by hand if it is a contact")
                continue
            s2 = s if s2 is None else s2
            e2 = e if e2 is None else e2
            how_list.append(how)
            refined.append([int(s2), int(e2)] if e2 - s2 + 1 >= settings.min_window else [s, e])
            refined_how.append([*refined[-1], how])
        # refinement may make neighbours touch: merge
        merged: list[list[int]] = []
        for w in sorted(refined):
            if merged and w[0] <= merged[-1][1] + 1:
                merged[-1][1] = max(merged[-1][1], w[1])
            else:
                merged.append(w)
        refined = merged
    signals = {"overlap": sig.tolist(), "raw": raw.astype(bool).tolist(), "filtered": filt.tolist(),
               "overlap_windows": wins, "hand_size_m": None if size is None else size.tolist(),
               "refined_by": how_list, "refined": refined_how}
    return refined, signals, warnings
