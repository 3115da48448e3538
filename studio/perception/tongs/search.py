"""The tag search over a sequence (:func:`detect_tag_sequence`): frames read ahead in threads, ROI tracking
(crops around tags seen, predicted by their motion and the tongs' layout), whole-frame and scouting
searches, the OpenCV rescue, then the final poses (:class:`TagPoser`).

Pixels [u, v]; the search never needs depth (poses are made afterwards, anywhere).
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import cv2
import numpy as np

from studio.perception.tags import (
    TagDetection,
    TagDetector,
)
from studio.perception.tongs.layout import _LayoutPredictor
from studio.perception.tongs.poses import _dist_of, _pose_detections, _side_px, _tag_sizes
from studio.perception.tongs.settings import TongsSettings


class _RoiTracker:
    """Predicts where each tag will be and which crops to search (:mod:`studio.perception.tongs`).

    A tag seen in the previous frame is predicted at its last corners moved by its image velocity. A lost
    tag (hidden, or off its crop) keeps two crops for ``lost_frames`` frames: at its last place (a tag on
    an object at rest) and where the tags it was last seen with put it (their image offsets then; a tag
    on the moving tongs, or on an object they carry), each widened as it ages.
    """

    def __init__(self, shape: tuple[int, int], margin_px: float, lost_frames: int, side_frac: float = 0.5):
        self.h, self.w = shape
        self.margin = margin_px
        self.side_frac = side_frac
        self.lost_frames = lost_frames
        self.tracks: dict[int, dict] = {}   # id -> corners, center, vel (2,), last (frame), side, rel
        self.virtual: dict[int, tuple[np.ndarray, float]] = {}   # id -> (points, side px) from the tongs' layout
        self.virtual_frame = -1
        self.group: set[int] = set()               # ids on one rigid body (the tongs)

    def update(self, k: int, dets: list[TagDetection]) -> None:
        vels: dict[int, np.ndarray] = {}
        for d in dets:
            tr = self.tracks.get(d.id)
            if tr is not None and k - tr["last"] == 1:
                v = d.center - tr["center"]
                vels[d.id] = 0.7 * v + 0.3 * tr["vel"] if np.any(tr["vel"]) else v
        centres = {d.id: d.center for d in dets}
        with_v = [i for i in vels if i in self.group]
        for d in dets:
            vel = vels.get(d.id)
            if vel is None:   # a tag found again moves as its nearest companion on the tongs does
                if d.id in self.group and with_v:
                    j = min(with_v, key=lambda i: float(np.sum((centres[i] - d.center) ** 2)))
                    vel = vels[j]
                else:
                    vel = np.zeros(2)
            in_group = d.id in self.group
            self.tracks[d.id] = {"corners": d.corners.copy(), "center": d.center.copy(), "vel": vel, "last": k,
                                 "side": _side_px(d.corners),
                                 "rel": {o.id: d.center - o.center for o in dets
                                         if o.id != d.id and (not in_group or o.id in self.group)}}
        for i in [i for i, tr in self.tracks.items() if k - tr["last"] > self.lost_frames]:
            del self.tracks[i]

    def expected(self, k: int) -> set[int]:
        """Tags seen in the previous frame: each should be found again."""
        return {i for i, tr in self.tracks.items() if tr["last"] == k - 1}

    def _box(self, corners: np.ndarray, m: float) -> list[int] | None:
        x0, y0 = corners.min(axis=0) - m
        x1, y1 = corners.max(axis=0) + m
        b = [max(0, int(x0)), max(0, int(y0)), min(self.w, int(np.ceil(x1))), min(self.h, int(np.ceil(y1)))]
        return b if b[2] - b[0] >= 8 and b[3] - b[1] >= 8 else None

    def predicted_box(self, i: int, k: int) -> list[int] | None:
        """Box where tag i is expected in frame k (fresh tracks only), or None."""
        tr = self.tracks.get(i)
        if tr is None:
            return None
        speed = float(np.linalg.norm(tr["vel"]))
        m = max(self.margin, self.side_frac * tr["side"]) + 0.5 * speed
        return self._box(tr["corners"] + tr["vel"] * (k - tr["last"]), m)

    def crops(self, k: int) -> list[tuple[int, int, int, int]]:
        boxes = []
        fresh = {i: tr for i, tr in self.tracks.items() if tr["last"] == k - 1}
        for i, tr in self.tracks.items():
            side = tr["side"]
            base = max(self.margin, self.side_frac * side)
            if i in fresh:
                speed = float(np.linalg.norm(tr["vel"]))
                boxes.append(self._box(tr["corners"] + tr["vel"], base + 0.5 * speed))
                continue
            age = k - tr["last"]
            m = base + min(2.0 * side, 2.0 * age)
            if i in self.virtual and self.virtual_frame == k - 1:
                continue   # the layout's prediction below is better
            boxes.append(self._box(tr["corners"], m))           # at rest
            if age <= 10 and np.any(tr["vel"]):                   # still moving as it was
                grow = 0.5 * age * float(np.linalg.norm(tr["vel"]))
                boxes.append(self._box(tr["corners"] + tr["vel"] * age, m + grow))
            js = [j for j in tr["rel"] if j in fresh]
            if js:                                                # where its companions put it
                c = np.mean([fresh[j]["center"] + fresh[j]["vel"] + tr["rel"][j] for j in js], axis=0)
                boxes.append(self._box(tr["corners"] + (c - tr["center"]), m))
        if self.virtual_frame == k - 1 and self.virtual:
            vs = [fresh[j]["vel"] for j in fresh if j in self.group]
            v = np.mean(vs, axis=0) if vs else np.zeros(2)
            for _tag_id, (c, side) in self.virtual.items():
                m = max(self.margin, self.side_frac * side) + 0.5 * float(np.linalg.norm(v)) + 0.15 * side
                boxes.append(self._box(c + v, m))
        return _merge_boxes([b for b in boxes if b is not None])


def _merge_boxes(boxes: list[list[int]]) -> list[tuple[int, int, int, int]]:
    """Merge two overlapping boxes into their union whenever it is no larger than the two boxes' areas
    together (a detector call costs about its area), repeatedly."""
    def area(b):
        return (b[2] - b[0]) * (b[3] - b[1])

    boxes = [list(b) for b in boxes]
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    u = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    if area(u) <= area(a) + area(b) or (u == a or u == b):
                        boxes[i] = u
                        del boxes[j]
                        merged = True
                        break
            if merged:
                break
    return [tuple(b) for b in boxes]


def _dedupe(dets: list[TagDetection]) -> list[TagDetection]:
    best: dict[int, TagDetection] = {}
    for d in dets:
        o = best.get(d.id)
        if o is None or (np.nan_to_num(d.decision_margin) > np.nan_to_num(o.decision_margin)):
            best[d.id] = d
    return sorted(best.values(), key=lambda t: t.id)


@dataclass
class DetectionStats:
    """What :func:`detect_tag_sequence` did: frames searched whole, crops searched, seconds spent."""

    frames: int = 0
    full_frames: int = 0
    crops: int = 0
    crop_pixels: float = 0.0
    rescue_crops: int = 0     # OpenCV searches for lost tags
    rescued: int = 0          # tags found by them
    scouts: int = 0           # half-resolution whole-frame searches
    sweeps: int = 0           # periodic half-resolution searches (every ``full_frame_every`` frames)
    scout_found: int = 0      # tags the scouting found
    layout_crops: int = 0     # searches where the layout put a lost tongs tag
    read_s: float = 0.0       # waiting for decoded frames (main thread)
    detect_s: float = 0.0     # detector (corners)
    pose_s: float = 0.0       # IPPE + depth refinement
    wall_s: float = 0.0
    cpu_s: float = 0.0        # CPU time of the detecting thread (detector + poses), without decoding

    def ms_per_frame(self) -> float:
        return 1000.0 * self.wall_s / max(self.frames, 1)


class _Reader:
    """Decodes grey frames (and raw depth) ahead of use in a small thread pool; reads them in place when
    the bundle's decoded-frame cache is open (a frame then costs ~0.1 ms: threads would cost more)."""

    def __init__(self, bundle, want_depth: bool, threads: int, ahead: int = 8):
        self.b = bundle
        self.want_depth = want_depth and bundle.has_depth
        video = getattr(bundle, "_video", None) is not None
        self.pool = None if getattr(bundle, "frame_cache_open", False) else \
            ThreadPoolExecutor(max_workers=1 if video else threads)
        self.ahead = ahead
        self.futs: dict[int, Any] = {}
        self.next = 0
        self.n = len(bundle)

    def _read(self, k: int):
        rgb = self.b.color(k)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        depth = self.b.depth_raw(k) if self.want_depth else None
        return gray, depth

    def get(self, k: int):
        if self.pool is None:
            return self._read(k)
        while self.next < self.n and self.next <= k + self.ahead:
            self.futs[self.next] = self.pool.submit(self._read, self.next)
            self.next += 1
        return self.futs.pop(k).result()

    def close(self) -> None:
        for f in self.futs.values():
            f.cancel()
        if self.pool is not None:
            self.pool.shutdown(wait=True)


def crop_detect(det: TagDetector, gray: np.ndarray, box: Sequence[int]) -> list[TagDetection]:
    """Tags found by ``det`` in ``gray[y0:y1, x0:x1]`` (box = x0, y0, x1, y1), in full-image pixels."""
    x0, y0, x1, y1 = box
    out = det.detect_corners(np.ascontiguousarray(gray[y0:y1, x0:x1]))
    for d in out:
        d.corners = d.corners + [x0, y0]
        d.center = d.center + [x0, y0]
    return out


class TagPoser:
    """The final poses of one frame's tags (IPPE, then the batched depth refinement; package docstring):
    ``poser(dets, depth_raw)`` fills their pose fields in place. Each tag is posed with its id's size
    (:mod:`studio.perception.tag_sizes`: the settings', else ``meta.json``'s); a tag of an id without a size
    keeps its corners only. ``depth_raw`` is the frame's raw depth (depth units, 0 = missing) or None."""

    def __init__(self, meta, settings: TongsSettings, has_depth: bool):
        self.st = settings
        self.sizes = _tag_sizes(settings, meta)
        self.K = np.asarray(meta.K, dtype=float)
        self.dist = _dist_of(meta)
        self.depth_scale = meta.depth_scale
        self.obj_ids = set(settings.object_tags)
        self.corner_sigma = 0.25 if settings.detector == "apriltag" else 0.7  # px (tags.py)
        self.refine = settings.refine_depth and has_depth

    def __call__(self, dets: Sequence[TagDetection], depth_raw: np.ndarray | None, image_only: bool = False) -> None:
        """Pose ``dets`` (``image_only``: IPPE alone, as the layout predictor needs it)."""
        sized = [d for d in dets if self.sizes.of(d.id) is not None]
        if not sized:
            return
        _pose_detections(sized, self.K, self.dist, [self.sizes.of(d.id) for d in sized],
                         None if image_only else depth_raw, self.depth_scale, self.refine and not image_only,
                         [0.7 if d.detector == "opencv" else self.corner_sigma for d in sized])


# Over 80 lines: the per-frame search loop and its closures share the tracker, the reader and the
# statistics (issue 15: split into a search-state class with one method per search kind, next step).
def detect_tag_sequence(bundle, settings: TongsSettings | None = None,
                        on_frame: Callable[[], None] | None = None,
                        stats: DetectionStats | None = None,
                        on_tags: Callable[[int, list[TagDetection]], None] | None = None,
                        poses: bool = True) -> tuple[list[list[TagDetection]], list[str]]:
    """Tags (with poses) in every frame of ``bundle`` (a :class:`studio.io.Bundle`).

    Poses use each id's size (:mod:`studio.perception.tag_sizes`); with depth and ``refine_depth`` they are
    depth-refined (:mod:`studio.perception.tongs`).
    ``T_camera_tag`` is in the bundle's camera frame (m). Without any tag size the tags are returned with
    corners only (``T_camera_tag`` None) and a warning.

    Args:
        bundle: the demonstration; settings: :class:`TongsSettings` (defaults when None).
        on_frame: called after each frame (progress).
        on_tags: called with each frame's index and final tags as soon as they are known (streaming).
        stats: filled with counts and timings when given.
        poses: give the tags their final poses here; when False the caller does, with :class:`TagPoser`
            (the tags are the same: the search only ever uses image-only poses, for the layout predictor).
    Returns:
        ``(tags per frame (lists sorted by id), warnings)``.
    """
    st = settings or TongsSettings()
    stats = stats if stats is not None else DetectionStats()
    meta = bundle.meta
    n = len(bundle)
    warnings: list[str] = []
    sizes = _tag_sizes(st, meta)
    size = sizes.of(st.left_end)        # the tongs' tags (one size: the layout predictor's)
    if not sizes.any:
        warnings.append("no tag size: set meta.json's tag_size or TongsSettings.tag_size (m); tags have corners "
                        "but no poses")
    K = np.asarray(meta.K, dtype=float)
    dist = _dist_of(meta)
    obj_ids = set(st.object_tags)
    det = TagDetector(st.detector, nthreads=1)
    tongs_ids = {st.left_end, st.right_end, *st.left_fingers, *st.right_fingers}
    known_ids = tongs_ids | obj_ids
    if st.refine_depth and not bundle.has_depth:
        warnings.append("the bundle has no depth: tag poses are image-only")
    poser = TagPoser(meta, st, bundle.has_depth)
    reader = _Reader(bundle, st.refine_depth and poses, st.read_threads)
    tracker = _RoiTracker((meta.height, meta.width), st.roi_margin_px, lost_frames=st.lost_track_frames,
                          side_frac=st.roi_margin_side)
    tracker.group = set(tongs_ids)
    predictor = _LayoutPredictor(st, K, dist, size or 0.024, (meta.width, meta.height))
    out: list[list[TagDetection]] = []
    last_full = last_scout = -10 ** 9
    scout_det = TagDetector(st.detector, nthreads=1, quad_decimate=2.0) \
        if st.roi_tracking and st.scout_every > 0 and st.detector == "apriltag" else None
    rescued_last: set[int] = set()
    scout_gap = st.scout_every
    cv_det = TagDetector("opencv", corner_refine="subpix") if st.rescue_opencv else None

    def rescue(gray: np.ndarray, ids: set[int], k: int) -> list[TagDetection]:
        """OpenCV's detector on the predicted boxes of tags the AprilTag library lost."""
        found = []
        for i in sorted(ids):
            b = tracker.predicted_box(i, k)
            if b is None:
                continue
            stats.rescue_crops += 1
            found += [d for d in crop_detect(cv_det, gray, b) if d.id == i]
        stats.rescued += len(found)
        return found

    def _confirm(d: TagDetection) -> list[TagDetection]:
        """A tag found at half resolution, found again on a full-resolution crop around it (or nothing)."""
        box = tracker._box(d.corners, max(st.roi_margin_px, 0.5 * _side_px(d.corners)))
        return [] if box is None else [e for e in crop_detect(det, gray_now[0], box) if e.id == d.id]

    gray_now: list[np.ndarray] = [np.zeros((1, 1), np.uint8)]
    t_start = time.perf_counter()
    try:
        for k in range(n):
            t0 = time.perf_counter()
            gray, depth_raw = reader.get(k)
            gray_now[0] = gray
            c1 = time.thread_time()
            t1 = time.perf_counter()
            stats.read_s += t1 - t0
            full = (not st.roi_tracking) or not tracker.tracks
            # the periodic whole-frame search: at half resolution (new finds confirmed on full-resolution
            # crops) when the scout detector exists, else at full resolution
            periodic = not full and k - last_full >= st.full_frame_every
            if periodic and scout_det is None:
                full = True
            dets: list[TagDetection] = []
            posed: set[int] = set()
            inner_pose = 0.0
            scouted_cv: set[int] = set()

            def pose_all(ds: list[TagDetection]) -> None:
                """Image-only poses, for the layout predictor (the final ones come at the frame's end)."""
                new = [d for d in ds if id(d) not in posed]   # noqa: B023 - called in this iteration only
                posed.update(id(d) for d in new)               # noqa: B023
                poser(new, None, image_only=True)

            if not full:
                for box in tracker.crops(k):
                    stats.crops += 1
                    stats.crop_pixels += (box[2] - box[0]) * (box[3] - box[1])
                    dets += crop_detect(det, gray, box)
                dets = _dedupe(dets)
                missing = tracker.expected(k) - {d.id for d in dets}
                if missing & rescued_last:   # lost by the library last frame too: OpenCV first
                    dets = _dedupe(dets + rescue(gray, missing & rescued_last, k))
                    missing = tracker.expected(k) - {d.id for d in dets}
                if missing & tongs_ids and {d.id for d in dets} & tongs_ids and size is not None:
                    # tongs tags off their crops (the arms open or close fast): where the layout puts them now
                    t_p = time.perf_counter()
                    pose_all(dets)
                    inner_pose += time.perf_counter() - t_p
                    for i, (pts, side) in predictor.missing_tags(dets, k, only=missing & tongs_ids).items():
                        box = tracker._box(pts, max(st.roi_margin_px, 0.5 * side))
                        if box is not None:
                            stats.layout_crops += 1
                            dets += [d for d in crop_detect(det, gray, box) if d.id == i]
                    dets = _dedupe(dets)
                    missing = tracker.expected(k) - {d.id for d in dets}
                found = {d.id for d in dets}
                if (missing & obj_ids) or (missing & tongs_ids and not found & tongs_ids) or not found:
                    # a tag seen last frame is not in its crop and nothing says it is hidden: look everywhere
                    # (a tongs tag lost while others of the tongs are found is hidden: its crops stay)
                    full = True
            if full:
                dets = det.detect_corners(gray)
                last_full = k
                stats.full_frames += 1
            elif periodic:
                last_full = k
                stats.sweeps += 1
                dets = _dedupe(dets + [e for d in scout_det.detect_corners(gray) if d.id not in {t.id for t in dets}
                                       for e in _confirm(d)])
            untracked = bool((obj_ids - {d.id for d in dets}) or not (tongs_ids & {d.id for d in dets}))
            if not untracked:
                scout_gap = st.scout_every
            if untracked and scout_det is not None and (k - last_scout >= scout_gap
                                                        or ((full or periodic) and cv_det)):
                # an object tag (or every tongs tag) is not tracked: a quick look around with the AprilTag
                # library at half resolution (skipped right after a whole-frame search), then, every other
                # time and with rescue_opencv, OpenCV's detector, which finds tags whose white margin is partly
                # hidden (the library misses them)
                if not (full or periodic):
                    last_scout = k
                stats.scouts += 1
                found_before = stats.scout_found
                scouts = (([] if full or periodic else [scout_det])
                          + ([cv_det] if cv_det and (full or periodic or stats.scouts % 2) else []))
                for scout in scouts:
                    have = {d.id for d in dets}
                    if not ((obj_ids - have) or not (tongs_ids & have)):
                        break
                    is_cv = scout is cv_det
                    for d in scout.detect_corners(gray):
                        box = tracker._box(d.corners, max(st.roi_margin_px, 0.5 * _side_px(d.corners)))
                        if d.id in have or box is None or (is_cv and d.id not in known_ids):
                            continue
                        again = [e for e in crop_detect(det, gray, box) if e.id == d.id]   # full-resolution corners
                        if again:
                            dets += again
                            stats.scout_found += 1
                        elif is_cv:
                            dets.append(d)
                            scouted_cv.add(d.id)
                            stats.scout_found += 1
                    dets = _dedupe(dets)
                # nothing found, and every lost tag still has crops at its last place (it is likely hidden
                # there): look less often; a tag never seen yet has no crops, so keep looking as often
                have = {d.id for d in dets}
                crops_look = tongs_ids & have and all(i in tracker.tracks for i in obj_ids - have)
                scout_gap = (min(2 * scout_gap, max(st.scout_every, st.scout_max_every))
                             if crops_look and stats.scout_found == found_before else st.scout_every)
            missing = tracker.expected(k) - {d.id for d in dets}
            rescued_last = set(scouted_cv)
            if missing and st.rescue_opencv:
                extra = rescue(gray, missing, k)
                rescued_last |= {d.id for d in extra}
                dets = _dedupe(dets + extra)
            t2 = time.perf_counter()
            stats.detect_s += t2 - t1 - inner_pose
            stats.pose_s += inner_pose
            tracker.update(k, dets)
            if size is not None and st.roi_tracking:
                found = {d.id for d in dets}
                if found & tongs_ids and tongs_ids - found:      # else the predictor has nothing to place
                    pose_all(dets)
                tracker.virtual = predictor.missing_tags(dets, k)
                tracker.virtual_frame = k
            if poses:
                poser(dets, depth_raw)
            stats.pose_s += time.perf_counter() - t2
            stats.cpu_s += time.thread_time() - c1
            out.append(dets)
            stats.frames += 1
            if on_tags is not None:
                on_tags(k, dets)
            if on_frame is not None:
                on_frame()
    finally:
        reader.close()
    stats.wall_s += time.perf_counter() - t_start
    if n and not any(d.id in tongs_ids for ds in out for d in ds):
        warnings.append(f"no tongs tag ({sorted(tongs_ids)}) was found in any of the {n} frames: is this a tongs "
                        "demonstration, and are the tag ids right?")
    return out, warnings
