"""extract()."""


import time
from concurrent.futures import ThreadPoolExecutor
from typing import Any, Callable

import numpy as np

from studio.io.bundle import Bundle
from studio.perception.contact import ContactInputs, contact_windows, contacts_3d, filter_by_proximity
from studio.perception.hands import HandDetection, detect_hands, hand_stream
from studio.perception.hands.detect import NO_DEPTH_WARNING
from studio.perception.objects import detect_objects
from studio.perception.trajectory import build_trajectory
from studio.perception.trajectory import lift as lift_hands
from studio.pipeline.cache import StageCache, _key, bundle_fingerprint
from studio.pipeline.extraction import Extraction, _box_list
from studio.pipeline.stages import (
    _detect_tags,
    _hand_depths,
    _hand_poses,
    _proximity,
    _proximity_settings,
    _table,
    _tag_settings,
    _tags_result,
    _wants_tags,
    hand_object_gaps,
    preload,
)
from studio.pipeline.streams import _TAG_CHUNK, _HandsFailed, _LazyBoxes, _tags_in_worker, _TagsFailed, _TagStream
from studio.pipeline.workers import worker_pool
from studio.settings import PerceptionSettings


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
    cache = cache or StageCache()
    fp = bundle_fingerprint(bundle)
    n = len(bundle)
    timing: dict[str, float] = {}
    warnings: list[str] = []
    t_all, c_all = time.perf_counter(), time.process_time()

    def progress(stage):
        count = [0]

        def tick(*_a, **_k):
            count[0] += 1
            if on_progress:
                on_progress(stage, count[0])
        return tick

    if preload_frames:     # decoding overlaps the detectors (they wait for frames not decoded yet)
        t0 = time.perf_counter()
        preload(bundle, frame_cache=frame_cache, wait=False)
        timing["decode_s"] = round(time.perf_counter() - t0, 4)

    hand_settings = st.hands.model_copy(update={"keep_masks": False})
    # the 3D contact model reads the object's pixels (its mask over the box: box-sized, kept with each detection)
    obj_settings = st.objects.model_copy(update={"keep_masks": True}) if (
        st.contact.model == "3d" and bundle.has_depth) else st.objects
    hands_key = _key(fp, hand_settings.model_dump())

    def timed(name: str, fn: Callable[[], Any]) -> Callable[[], Any]:
        def run():
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn()
            finally:
                timing[f"{name}_s"] = round(time.perf_counter() - t0, 4)
                timing[f"{name}_cpu_s"] = round(time.thread_time() - c0, 4)   # this thread's CPU only
        return run

    # the worker process (when started and the frames are in the decoded-frame cache) takes the tag stage
    # (streaming each frame's tags to the object detector here), or else the hands' per-frame work from the
    # last frame backwards until this process, working forwards, meets it; without it the tag stage runs in
    # a thread. (Not both: a task queued behind the tags could not be taken back, and this process would
    # wait for it.)
    from studio.io.bundle import bundle_spec

    pool = worker_pool() if parallel else None
    spec = bundle_spec(bundle) if pool is not None else None
    pool = pool if spec is not None else None
    wants_tags = _wants_tags(bundle, st)
    tags_key = _key(fp, st.tongs.model_dump(), st.tag_size)
    tag_fut = tag_stream = None
    if wants_tags and pool is not None and not cache.has("tags", tags_key):
        # the worker streams each frame's tags: the object detector reads them as they come, and the
        # worker and this process share their posing
        from studio.perception.tongs import TagPoser

        poser = TagPoser(bundle.meta, _tag_settings(st), bundle.has_depth)
        tag_stream = _TagStream(n, lambda dets, k: poser(dets, bundle.depth_raw(k) if poser.refine else None),
                                progress("tags"))
        try:
            tag_stream.fut = tag_fut = pool.submit(_tags_in_worker, spec, st, tag_stream.dir)
        except Exception:   # noqa: BLE001 - a broken or shut-down pool: the thread below
            tag_stream.close()
            tag_fut = pool = tag_stream = None

    def tags_stage():
        def compute():
            if tag_stream is not None:
                try:
                    frames, warn, (w_s, c_s) = tag_stream.detections()
                    timing["tags_worker_s"], timing["tags_worker_cpu_s"] = round(w_s, 4), round(c_s, 4)
                    timing["tags_posed_here"] = round(tag_stream.posed_here / max(1, -(-n // _TAG_CHUNK)), 3)
                    return _tags_result(bundle, st, (frames, warn, [tag_stream[k] for k in range(n)]))
                except _TagsFailed:      # the worker failed: here instead
                    pass
                finally:
                    tag_stream.close()
            return _detect_tags(bundle, st, progress("tags"))
        return cache.get_or_run("tags", tags_key, compute)

    run_hands = timed("hands", lambda: cache.get_or_run(
        "hands", hands_key, lambda: detect_hands(bundle, hand_settings, on_frame=progress("hands"),
                                                 workers=pool if tag_fut is None else None)))
    run_tags = timed("tags", tags_stage)
    tags = tongs = None
    early_objects = None
    if not wants_tags and pool is not None and not cache.has("hands", hands_key):
        # With the worker preparing hand frames, the object tracker runs here meanwhile: it reads a hand box
        # only now and then, and such a read detects the hands up to that frame (the same boxes either way)
        t0, c0 = time.perf_counter(), time.thread_time()
        stream = hand_stream(bundle, hand_settings, on_frame=progress("hands"), workers=pool)
        try:
            hand_over_early = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("hand", {}).items()}
            obj_over_early = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("object", {}).items()}
            t1 = time.perf_counter()
            early_objects = detect_objects(bundle, obj_settings, hand_boxes=_LazyBoxes(stream, n, hand_over_early),
                                           keyframes=obj_over_early or None, tags=None, on_frame=progress("objects"))
            timing["objects_with_hands_s"] = round(time.perf_counter() - t1, 4)
            hands, hand_warn = stream.finish()
        except _HandsFailed as e:
            raise e.error from None
        finally:
            stream.close()
        cache.misses.append("hands")
        cache.put("hands", hands_key, (hands, hand_warn))
        timing["hands_s"] = round(time.perf_counter() - t0, 4)
        timing["hands_cpu_s"] = round(time.thread_time() - c0, 4)
    elif not wants_tags:
        hands, hand_warn = run_hands()
    elif not parallel:
        hands, hand_warn = run_hands()
        tags, tongs, tag_warn = run_tags()
    elif tag_fut is not None:
        try:
            hands, hand_warn = run_hands()
        except BaseException:
            tag_fut.cancel()
            try:
                tag_fut.result()     # nothing of this extraction is left running in the worker
            except BaseException:   # noqa: BLE001 - the hands' error is the one to report
                pass
            if tag_stream is not None:
                tag_stream.close()
            raise
        if bundle.has_depth and not tag_fut.done():      # while the worker finishes the tags: the table plane
            cache.get_or_run("table", _key(fp), lambda: _table(bundle))
        if tag_stream is None:
            tags, tongs, tag_warn = run_tags()
        # else the object detector reads the streamed tags; the stage is completed after it
    else:       # independent stages: the tag detector drops the GIL while it runs
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="studio-tags") as ex:
            fut = ex.submit(run_tags)
            try:
                hands, hand_warn = run_hands()
            finally:
                tag_result = fut.result()      # waits (and re-raises) even when the hands stage failed
        tags, tongs, tag_warn = tag_result
    warnings += hand_warn
    streamed = tag_stream is not None and tags is None
    tag_warn_at = len(warnings)       # the tags' warnings go here, as in a run without the stream
    if tags is not None:
        warnings += tag_warn

    hand_over = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("hand", {}).items()}
    obj_over = {int(k): v for k, v in (ann.get("box_overrides", {}) or {}).get("object", {}).items()}
    hands = list(hands)
    for k, box in hand_over.items():
        if 0 <= k < n:
            hands[k] = HandDetection(box=np.asarray(box, float), score=1.0)   # re-lifted from the box centre
    hand_boxes = [None if h is None else _box_list(h.box) for h in hands]

    def run_objects(tag_list):
        return cache.get_or_run(
            "objects", _key(fp, obj_settings.model_dump(), hand_boxes, obj_over, tag_list is not None),
            lambda: early_objects if early_objects is not None else detect_objects(
                bundle, obj_settings, hand_boxes=hand_boxes, keyframes=obj_over or None, tags=tag_list,
                on_frame=progress("objects")))

    t0 = time.perf_counter()
    try:
        objects, obj_warn = run_objects(tag_stream if streamed else tags)
    except _TagsFailed:          # the worker's stream broke: the tags from this process, then the objects
        tags, tongs, tag_warn = run_tags()
        objects, obj_warn = run_objects(tags)
    except BaseException:
        if tag_stream is not None:
            tag_stream.close()
        raise
    timing["objects_s"] = round(time.perf_counter() - t0, 4)
    if streamed:
        if tags is None:
            tags, tongs, tag_warn = run_tags()
        tag_stream.close()          # (also when another extraction filled the tags' cache first)
        warnings[tag_warn_at:tag_warn_at] = tag_warn
    warnings += obj_warn
    object_boxes = [None if o is None else _box_list(o.box) for o in objects]

    # what follows the detectors and does not depend on the contact settings is cached by its inputs
    T_world_camera = bundle.meta.T_world_camera
    t0 = time.perf_counter()
    hands_in = _key(hands_key, sorted((k, list(map(float, b))) for k, b in hand_over.items()))
    hand_z = cache.get_or_run("hand_z", hands_in, lambda: _hand_depths(bundle, hands))
    timing["hand_depth_s"] = round(time.perf_counter() - t0, 4)
    t0 = time.perf_counter()
    handpose = cache.get_or_run("handpose", _key(hands_in, st.handpose.model_dump()),
                                lambda: _hand_poses(bundle, hands, st))
    timing["handpose_s"] = round(time.perf_counter() - t0, 4)
    if handpose is not None and not bundle.has_depth and NO_DEPTH_WARNING not in warnings:
        warnings.append("no depth: the hand's keypoints stay 2D (no 3D keypoints and no gripper pose from the "
                        "hand); record with a depth camera for them")     # hands from a detector that did not say so
    t0 = time.perf_counter()
    hand_pts = [None if h is None else h.grasp_point_camera for h in hands]     # camera frame, m
    use_3d = st.contact.model == "3d" and bundle.has_depth and tongs is None
    if use_3d:      # the 3D contact model: the proximity cue from depth, cached by its inputs
        track = cache.get_or_run("proximity", _key(hands_in, hand_boxes, object_boxes, _proximity_settings(st)),
                                 lambda: _proximity(bundle, cache, fp, hand_boxes, object_boxes, objects, hand_z, st))
        timing["proximity_s"] = round(time.perf_counter() - t0, 4)
        detected, signals, c_warn = contacts_3d(ContactInputs(
            hand_boxes, object_boxes, hand_z, bundle.meta.K[0, 0], hand_pts, track,
            depth_at=bundle.depth_view, K=bundle.meta.K), st.contact)
    else:
        detected, signals, c_warn = contact_windows(hand_boxes, object_boxes, st.contact, hand_z,
                                                    bundle.meta.K[0, 0], hand_points_m=hand_pts, K=bundle.meta.K,
                                                    depth_at=bundle.depth_view if bundle.has_depth else None)
        signals["model"] = "boxes"
    timing["contact_s"] = round(time.perf_counter() - t0, 4)
    if st.contact.max_gap_m > 0 and detected and bundle.has_depth and tongs is None and not use_3d:
        t0 = time.perf_counter()
        lift_key = _key(hands_in, st.trajectory.model_dump())
        pts = cache.get_or_run("hand_points", lift_key, lambda: lift_hands(
            hands, bundle.depth_view, bundle.meta.K, T_world_camera, st.trajectory)[0])
        gap_key = _key(lift_key, hand_boxes, object_boxes)
        memo = cache.get_or_run("gaps", gap_key, dict)
        before = len(memo)
        gaps = hand_object_gaps(bundle, pts, hand_boxes, object_boxes, detected, memo=memo)
        if len(memo) != before:
            cache.put("gaps", gap_key, memo)
        detected, p_warn = filter_by_proximity(detected, gaps, st.contact.max_gap_m)
        warnings += p_warn
        signals["hand_object_gap_m"] = [None if not np.isfinite(g) else round(float(g), 4) for g in gaps]
        timing["gaps_s"] = round(time.perf_counter() - t0, 4)
    if tongs is not None:     # the tool, not the hand, touches the object: its closing gives the windows
        signals["overlap_windows_hand"] = detected
        detected = [list(w) for w in tongs["contact_windows"]]
        c_warn = [w for w in c_warn if "never overlap" not in w]
    warnings += c_warn
    user_windows = ann.get("contact_windows")
    windows = [list(map(int, w)) for w in user_windows] if user_windows is not None else detected

    t0 = time.perf_counter()
    # depth views convert only the patches read around the hand (bundle.depth converts whole frames)
    traj = build_trajectory(hands, bundle.depth_view, bundle.meta.K, T_world_camera, windows, st.trajectory,
                            object_boxes=object_boxes)
    if tongs is not None:     # the tongs' tool-centre point is the grasp point
        from studio.perception.trajectory import phases as phase_labels

        tcp = np.array([np.full(3, np.nan) if T is None else np.asarray(T)[:3, 3] for T in tongs["T_world_tcp"]])
        traj.world = tcp
        traj.phase = phase_labels(n, windows)
    timing["trajectory_s"] = round(time.perf_counter() - t0, 4)
    for s, e in windows:
        missing = [k for k in range(s, e + 1) if not np.all(np.isfinite(traj.world[k]))]
        if len(missing) == e - s + 1:
            warnings.append(f"contact window [{s}, {e}]: no 3D grasp point in any frame (no hand or no depth); "
                            "the plan cannot use this window until the hand box or depth is fixed")
        elif missing:
            warnings.append(f"contact window [{s}, {e}]: no 3D grasp point in {len(missing)} frame(s) "
                            f"(first {missing[0]}); they are interpolated for planning")
    if traj.depth_from_neighbour:
        warnings.append(f"depth missing at the grasp point in {len(traj.depth_from_neighbour)} frame(s); "
                        "read from neighbouring frames")

    t0 = time.perf_counter()
    plane = cache.get_or_run("table", _key(fp), lambda: _table(bundle)) if bundle.has_depth else None
    timing["table_s"] = round(time.perf_counter() - t0, 4)
    if preload_frames and frame_cache:      # the stages read every frame: the cache is (nearly) complete
        bundle.write_frame_cache()
    timing["worker"] = 1.0 if pool is not None else 0.0       # the worker process took part
    timing["total_s"] = round(time.perf_counter() - t_all, 4)
    timing["cpu_s"] = round(time.process_time() - c_all, 4)
    timing["fps"] = round(n / max(timing["total_s"], 1e-9), 1)
    return Extraction(n_frames=n, fps=bundle.meta.fps, hand=hands, hand_boxes=hand_boxes, object_boxes=object_boxes,
                      object_sources=[None if o is None else o.source for o in objects], tags=tags,
                      contact_windows=windows, detected_contact_windows=detected, signals=signals,
                      trajectory_world=traj.world, phase=traj.phase,
                      table_height=None if plane is None else round(plane.height, 4),
                      warnings=list(dict.fromkeys(warnings)), timing=timing, tongs=tongs, handpose=handpose)
