"""The DeepClaw-style marker comparison (:func:`marker_comparison`): ArUco, AprilTag with and without depth
refinement, with and without ROI tracking, on synthetic tongs bundles (errors against the ground truth and
CPU cost)."""

from __future__ import annotations

import os
import time
from typing import Any, Sequence

import cv2
import numpy as np

from studio.perception.tags import (
    TagDetection,
    TagDetector,
    ippe_solutions,
)
from studio.perception.tongs.evaluation import _tag_errors
from studio.perception.tongs.poses import _dist_of, _pose_detection, _tag_sizes
from studio.perception.tongs.search import DetectionStats, detect_tag_sequence
from studio.perception.tongs.settings import TongsSettings


# Over 80 lines: one loop over methods x bundles x frames whose timing must wrap exactly the detection and
# pose calls of each method (a helper per method would put calls inside the timed region).
def marker_comparison(bundles: Sequence[Any], max_frames: int | None = None,
                      settings: TongsSettings | None = None) -> list[dict[str, Any]]:
    """DeepClaw-style marker comparison on synthetic tongs bundles (paths or :class:`studio.io.Bundle`).

    Every method runs on whole frames (``max_frames`` first frames of each bundle, all when None) with
    per-id tag sizes (:mod:`studio.perception.tag_sizes`), against the
    ground truth's ``T_camera_tag``:

    - ArUco: OpenCV ``cv2.aruco`` on ``DICT_APRILTAG_36h11``, no corner refinement, image-only IPPE pose;
    - ArUco + SUBPIX: the same with ``cv2.cornerSubPix`` corners (tags.py's OpenCV default);
    - AprilTag: the AprilTag 3 library, image-only pose;
    - AprilTag + depth: tags.py's ``refine_pose_with_depth`` (RANSAC plane, up to 1000 depth pixels);
    - AprilTag + fast depth: this module's refinement (10 x 10 depth pixels);
    - AprilTag + fast depth, ROI tracking: :func:`detect_tag_sequence` as the tongs pipeline runs it;
    - checkerboard: skipped (``studio synth`` renders no checkerboard), a row says so.

    Returns rows ``{"method", "frames", "gt_tags", "detected_pct", "detected_pct_inside", "ms_per_frame"
    (wall, detection + pose, decoding excluded), "cpu_ms_per_frame", "rot_err_rad", "rot_err_rad_p95",
    "pos_err_mm", "pos_err_mm_p95"}`` (medians and 95th percentiles over all detected tags).
    """
    from studio.io import open_bundle
    from studio.perception.tags import refine_pose_with_depth

    st = settings or TongsSettings()
    bs = [open_bundle(b) if isinstance(b, (str, os.PathLike)) else b for b in bundles]
    methods = [
        ("ArUco (OpenCV DICT_APRILTAG_36h11, no refinement)", "opencv", "none", "none"),
        ("ArUco + SUBPIX corners", "opencv", "subpix", "none"),
        ("AprilTag (image only)", "apriltag", "subpix", "none"),
        ("AprilTag + depth (tags.py refinement)", "apriltag", "subpix", "tags"),
        ("AprilTag + fast depth (tongs.py)", "apriltag", "subpix", "fast"),
    ]
    frames = [(b, k) for b in bs for k in range(len(b) if max_frames is None else min(len(b), max_frames))]
    decoded = {}
    for b, k in frames:   # decode once, outside the timings
        decoded[(id(b), k)] = (cv2.cvtColor(b.color(k), cv2.COLOR_RGB2GRAY), b.depth_raw(k) if b.has_depth else None)
    rows = []
    for name, back, refine, depth_mode in methods:
        det = TagDetector(back, nthreads=1, corner_refine=refine, refine_edges=True)
        per_bundle: dict[int, list[list[TagDetection]]] = {id(b): [] for b in bs}
        wall = cpu = 0.0
        for b, k in frames:
            gray, raw = decoded[(id(b), k)]
            meta = b.meta
            K = np.asarray(meta.K, dtype=float)
            dist = _dist_of(meta)
            sizes = _tag_sizes(st, meta)
            t0, c0 = time.perf_counter(), time.thread_time()
            dets = det.detect_corners(gray)
            depth_m = None
            if depth_mode == "tags" and raw is not None:
                depth_m = raw.astype(np.float32) * np.float32(meta.depth_scale)
                depth_m[raw == 0] = np.nan
            for d in dets:
                s_i = sizes.of(d.id) or 0.024      # a size-less id: the synthetic tongs' (this compares methods)
                if depth_mode == "tags":
                    sols = ippe_solutions(d.corners, K, s_i, dist)
                    if not sols:
                        continue
                    d.T_camera_tag = d.T_camera_tag_image = sols[0][0]
                    if depth_m is not None:
                        fit = refine_pose_with_depth([S for S, _ in sols], d.corners, K, depth_m, dist)
                        d.depth_status = fit.status
                        if fit.T_camera_tag is not None:
                            d.T_camera_tag, d.refined_with_depth = fit.T_camera_tag, True
                else:
                    _pose_detection(d, K, dist, s_i, raw, meta.depth_scale, depth_mode == "fast", 0.25)
            wall += time.perf_counter() - t0
            cpu += time.thread_time() - c0
            per_bundle[id(b)].append(dets)
        rows.append(_comparison_row(name, bs, per_bundle, len(frames), wall, cpu))
    # the tongs pipeline: ROI tracking over the same frames
    per_bundle, wall, cpu = {}, 0.0, 0.0
    for b in bs:
        sub = b if max_frames is None or max_frames >= len(b) else _FirstFrames(b, max_frames)
        stats = DetectionStats()
        tags, _ = detect_tag_sequence(sub, st, stats=stats)
        per_bundle[id(b)] = tags
        wall += stats.detect_s + stats.pose_s
        cpu += stats.cpu_s
    rows.append(_comparison_row("AprilTag + fast depth, ROI tracking (tongs pipeline)", bs, per_bundle, len(frames),
                                wall, cpu))
    rows.append({"method": "checkerboard", "skipped": True,
                 "note": "not measured: studio synth renders no checkerboard target"})
    return rows


class _FirstFrames:
    """The first ``n`` frames of a bundle (the attributes detect_tag_sequence uses)."""

    def __init__(self, b, n: int):
        self._b, self._n = b, n
        self.meta, self.has_depth = b.meta, b.has_depth

    def __len__(self) -> int:
        return self._n

    def color(self, k: int) -> np.ndarray:
        return self._b.color(k)

    def depth_raw(self, k: int) -> np.ndarray | None:
        return self._b.depth_raw(k)


def _comparison_row(name: str, bs, per_bundle: dict, n_frames: int, wall: float, cpu: float) -> dict[str, Any]:
    tags_all: list[list[TagDetection]] = []
    gt_tags: list = []
    for b in bs:
        gt = b.ground_truth()
        tags = per_bundle[id(b)]
        tags_all.extend(tags)
        gt_tags.extend(gt["tags"][:len(tags)])
    gt0 = bs[0].ground_truth()
    e = _tag_errors(tags_all, {"tags": gt_tags, "width": gt0["width"], "height": gt0["height"]})
    return {"method": name, "frames": n_frames, "gt_tags": e["gt_tags"],
            "detected_pct": round(e["detected_pct"], 2), "detected_pct_inside": round(e["detected_pct_inside"], 2),
            "ms_per_frame": round(1000 * wall / max(n_frames, 1), 2),
            "cpu_ms_per_frame": round(1000 * cpu / max(n_frames, 1), 2),
            "rot_err_rad": round(e["rot_err_rad"], 5), "rot_err_rad_p95": round(e["rot_err_rad_p95"], 5),
            "pos_err_mm": round(e["pos_err_mm"], 3), "pos_err_mm_p95": round(e["pos_err_mm_p95"], 3)}
