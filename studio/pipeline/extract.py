""":func:`extract`: the whole pipeline on one bundle, from the detectors to the grasp-point trajectory.

The detector stages and their schedule are :mod:`studio.pipeline.scheduler`'s; what follows them (the
hand's depth and pose, contact windows, hand-object gaps, the trajectory, the table plane) is here, each
step cached by its inputs so that an edit re-runs only contact and trajectory.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np

from studio.annotations import box_override_frames
from studio.io.bundle import Bundle
from studio.perception.contact import ContactInputs, contact_windows, contacts_3d, filter_by_proximity
from studio.perception.hands.detect import NO_DEPTH_WARNING
from studio.perception.trajectory import build_trajectory
from studio.perception.trajectory import lift as lift_hands
from studio.pipeline.cache import StageCache, _key
from studio.pipeline.extraction import Extraction
from studio.pipeline.scheduler import Detections, Run, detect
from studio.pipeline.stages import (_hand_depths, _hand_poses, _proximity, _proximity_settings, _table,
                                    hand_object_gaps, preload)
from studio.pipeline.timing import timed
from studio.settings import PerceptionSettings

NO_DEPTH_KEYPOINTS = ("no depth: the hand's keypoints stay 2D (no 3D keypoints and no gripper pose from the hand); "
                      "record with a depth camera for them")


def extract(bundle: Bundle, settings: PerceptionSettings | None = None, annotations: dict | None = None,
            cache: StageCache | None = None, on_progress: Callable[[str, int], None] | None = None,
            preload_frames: bool = True, frame_cache: bool = True, parallel: bool = True) -> Extraction:
    """Run perception on ``bundle``. Deterministic for the same bundle, settings and annotations.

    ``annotations``: ``{"contact_windows": [[s, e], ...] | None, "box_overrides": {"hand": {frame: box},
    "object": {frame: box}}}``. ``on_progress(stage, frames_done)`` reports long stages (from two threads
    when the hands and tags stages run together). ``preload_frames``: :func:`preload` first (with the
    decoded-frame cache unless ``frame_cache`` is False). ``parallel``: run the hands and tags stages at
    the same time (the result is the same either way).
    """
    st = settings or PerceptionSettings()
    if hasattr(st, "perception") and not hasattr(st, "hands"):   # the whole studio Settings: its perception part
        st = st.perception
    ann = annotations or {}
    t_all, c_all = time.perf_counter(), time.process_time()
    run = Run(bundle, st, cache or StageCache(), on_progress)
    timing = run.timing
    if preload_frames:     # decoding overlaps the detectors (they wait for frames not decoded yet)
        with timed(timing, "decode"):
            preload(bundle, frame_cache=frame_cache, wait=False)
    hand_over, obj_over = box_override_frames(ann)
    det = detect(run, hand_over, obj_over, parallel)
    warnings = det.warnings

    # what follows the detectors and does not depend on the contact settings is cached by its inputs
    hands_in = _key(det.hands_key, sorted((k, list(map(float, b))) for k, b in hand_over.items()))
    with timed(timing, "hand_depth"):
        hand_z = run.cache.get_or_run("hand_z", hands_in, lambda: _hand_depths(bundle, det.hands))
    with timed(timing, "handpose"):
        handpose = run.cache.get_or_run("handpose", _key(hands_in, st.handpose.model_dump()),
                                        lambda: _hand_poses(bundle, det.hands, st))
    if handpose is not None and not bundle.has_depth and NO_DEPTH_WARNING not in warnings:
        warnings.append(NO_DEPTH_KEYPOINTS)     # hands from a detector that did not say so
    detected, signals = _contacts(run, det, hands_in, hand_z)
    user_windows = ann.get("contact_windows")
    windows = [list(map(int, w)) for w in user_windows] if user_windows is not None else detected
    with timed(timing, "trajectory"):
        traj = _trajectory(run, det, windows)
    warnings += _trajectory_warnings(windows, traj)
    with timed(timing, "table"):
        plane = run.cache.get_or_run("table", _key(run.fp), lambda: _table(bundle)) if bundle.has_depth else None
    if preload_frames and frame_cache:      # the stages read every frame: the cache is (nearly) complete
        bundle.write_frame_cache()
    timing["worker"] = 1.0 if det.worker else 0.0       # the worker process took part
    timing["total_s"] = round(time.perf_counter() - t_all, 4)
    timing["cpu_s"] = round(time.process_time() - c_all, 4)
    timing["fps"] = round(run.n / max(timing["total_s"], 1e-9), 1)
    return Extraction(n_frames=run.n, fps=bundle.meta.fps, hand=det.hands, hand_boxes=det.hand_boxes,
                      object_boxes=det.object_boxes,
                      object_sources=[None if o is None else o.source for o in det.objects], tags=det.tags,
                      contact_windows=windows, detected_contact_windows=detected, signals=signals,
                      trajectory_world=traj.world, phase=traj.phase,
                      table_height=None if plane is None else round(plane.height, 4),
                      warnings=list(dict.fromkeys(warnings)), timing=timing, tongs=det.tongs, handpose=handpose)


def _contacts(run: Run, det: Detections, hands_in: str, hand_z: list) -> tuple[list[list[int]], dict]:
    """The detected contact windows and their signals (warnings go to ``det.warnings``): the 3D contact
    model on depth, else the box model filtered by the hand-object gap; a tongs bundle's windows are the
    tool's closing (the tool, not the hand, touches the object)."""
    b, st, cache, timing = run.bundle, run.st, run.cache, run.timing
    hand_pts = [None if h is None else h.grasp_point_camera for h in det.hands]     # camera frame, m
    use_3d = st.contact.model == "3d" and b.has_depth and det.tongs is None
    with timed(timing, "contact"):
        if use_3d:      # the 3D contact model: the proximity cue from depth, cached by its inputs
            with timed(timing, "proximity"):
                track = cache.get_or_run(
                    "proximity", _key(hands_in, det.hand_boxes, det.object_boxes, _proximity_settings(st)),
                    lambda: _proximity(b, cache, run.fp, det.hand_boxes, det.object_boxes, det.objects, hand_z, st))
            detected, signals, c_warn = contacts_3d(ContactInputs(
                det.hand_boxes, det.object_boxes, hand_z, b.meta.K[0, 0], hand_pts, track,
                depth_at=b.depth_view, K=b.meta.K), st.contact)
        else:
            detected, signals, c_warn = contact_windows(det.hand_boxes, det.object_boxes, st.contact, hand_z,
                                                        b.meta.K[0, 0], hand_points_m=hand_pts, K=b.meta.K,
                                                        depth_at=b.depth_view if b.has_depth else None)
            signals["model"] = "boxes"
    if st.contact.max_gap_m > 0 and detected and b.has_depth and det.tongs is None and not use_3d:
        with timed(timing, "gaps"):
            detected = _filter_by_gaps(run, det, hands_in, detected, signals)
    if det.tongs is not None:
        signals["overlap_windows_hand"] = detected
        detected = [list(w) for w in det.tongs["contact_windows"]]
        c_warn = [w for w in c_warn if "never overlap" not in w]
    det.warnings += c_warn
    return detected, signals


def _filter_by_gaps(run: Run, det: Detections, hands_in: str, detected: list, signals: dict) -> list:
    """``detected`` without the windows where the hand stays farther than ``max_gap_m`` from the object's
    depth points (world, m); the gaps go to ``signals["hand_object_gap_m"]``, memoised per frame."""
    b, st, cache = run.bundle, run.st, run.cache
    lift_key = _key(hands_in, st.trajectory.model_dump())
    pts = cache.get_or_run("hand_points", lift_key, lambda: lift_hands(
        det.hands, b.depth_view, b.meta.K, b.meta.T_world_camera, st.trajectory)[0])
    gap_key = _key(lift_key, det.hand_boxes, det.object_boxes)
    memo = cache.get_or_run("gaps", gap_key, dict)
    before = len(memo)
    gaps = hand_object_gaps(b, pts, det.hand_boxes, det.object_boxes, detected, memo=memo)
    if len(memo) != before:
        cache.put("gaps", gap_key, memo)
    detected, p_warn = filter_by_proximity(detected, gaps, st.contact.max_gap_m)
    det.warnings += p_warn
    signals["hand_object_gap_m"] = [None if not np.isfinite(g) else round(float(g), 4) for g in gaps]
    return detected


def _trajectory(run: Run, det: Detections, windows: list[list[int]]) -> Any:
    """The grasp-point trajectory (world, m) and its phases; a tongs bundle's is the tool-centre point."""
    b = run.bundle
    # depth views convert only the patches read around the hand (bundle.depth converts whole frames)
    traj = build_trajectory(det.hands, b.depth_view, b.meta.K, b.meta.T_world_camera, windows, run.st.trajectory,
                            object_boxes=det.object_boxes)
    if det.tongs is not None:     # the tongs' tool-centre point is the grasp point
        from studio.perception.trajectory import phases as phase_labels

        traj.world = np.array([np.full(3, np.nan) if T is None else np.asarray(T)[:3, 3]
                               for T in det.tongs["T_world_tcp"]])
        traj.phase = phase_labels(run.n, windows)
    return traj


def _trajectory_warnings(windows: list[list[int]], traj: Any) -> list[str]:
    """What the plan cannot use, or uses interpolated: contact-window frames without a 3D grasp point."""
    out = []
    for s, e in windows:
        missing = [k for k in range(s, e + 1) if not np.all(np.isfinite(traj.world[k]))]
        if len(missing) == e - s + 1:
            out.append(f"contact window [{s}, {e}]: no 3D grasp point in any frame (no hand or no depth); "
                       "the plan cannot use this window until the hand box or depth is fixed")
        elif missing:
            out.append(f"contact window [{s}, {e}]: no 3D grasp point in {len(missing)} frame(s) "
                       f"(first {missing[0]}); they are interpolated for planning")
    if traj.depth_from_neighbour:
        out.append(f"depth missing at the grasp point in {len(traj.depth_from_neighbour)} frame(s); "
                   "read from neighbouring frames")
    return out
