"""The pipeline's steps after the detectors, each a pure function of its inputs (cached by
:func:`studio.pipeline.extract`): the hand's camera depth and 3D pose, the table plane, the 3D contact
model's proximity track and the hand-object gaps; and :func:`preload`, which makes every frame a memory read.

Frames: camera coordinates (m) for the hand's depth and grasp point, world (``T_world_camera``) for the
table plane and the gaps; pixels [u, v] for boxes ``[x0, y0, x1, y1]``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np

from studio.io.bundle import Bundle
from studio.perception.contact import CameraPlane, DepthBlobHands, ObjectMask, proximity_track
from studio.perception.geometry import robust_depth, table_plane
from studio.perception.hands import HandDetection
from studio.pipeline.cache import StageCache, _key
from studio.settings import PerceptionSettings


def preload(bundle: Bundle, threads: int = 2, frame_cache: bool = True, wait: bool = True) -> None:
    """Make every frame a memory read for the stages: open the bundle's decoded-frame cache (writing it
    first when missing: each frame is decoded once, in ``threads`` threads, cv2 drops the GIL; with
    ``wait`` False this goes on in the background while the stages read the frames already decoded);
    without it (``frame_cache`` False, ``STUDIO_FRAME_CACHE=off``, over budget or no disk) decode every
    frame into the bundle's in-memory frame cache."""
    if frame_cache and bundle.write_frame_cache(threads=threads, wait=wait):
        return
    n = len(bundle)
    bundle.cache_size = max(bundle.cache_size, n)
    if bundle._video is not None:       # a video decodes sequentially
        for k in range(n):
            bundle.color(k)
        threads = 1
    with ThreadPoolExecutor(max_workers=threads) as ex:
        list(ex.map(lambda k: (bundle.color(k) if bundle._video is None else None, bundle.depth_raw(k)), range(n)))


def _depth_crop(bundle: Bundle, k: int, x0: int, y0: int, x1: int, y1: int, step: int) -> np.ndarray | None:
    """``bundle.depth(k)[y0:y1:step, x0:x1:step]`` (m, NaN = none) converting only the crop."""
    raw = bundle.depth_raw(k)
    if raw is None:
        return None
    r = raw[y0:y1:step, x0:x1:step]
    d = r.astype(np.float32) * np.float32(bundle.meta.depth_scale)
    d[r == 0] = np.nan
    return d


def hand_object_gaps(bundle: Bundle, hand_world: np.ndarray, hand_boxes, object_boxes, windows, step: int = 2,
                     every: int = 1, memo: dict[int, float] | None = None) -> np.ndarray:
    """Per frame (every ``every``-th inside ``windows``; NaN elsewhere): distance (m) from the hand's world
    point to the nearest depth point inside the object box but outside the hand box.

    ``memo`` (frame -> gap) holds frames computed before with the same points, boxes and ``step``; new
    frames are added to it."""
    gaps = np.full(len(hand_boxes), np.nan)
    for s, e in windows:
        for k in range(s, e + 1, every):
            if memo is not None and k in memo:
                gaps[k] = memo[k]
                continue
            gaps[k] = _gap(bundle, k, hand_world[k], hand_boxes[k], object_boxes[k], step)
            if memo is not None:
                memo[k] = float(gaps[k])
    return gaps


def _gap(bundle: Bundle, k: int, p: np.ndarray, hb, ob, step: int) -> float:
    """Frame ``k`` of :func:`hand_object_gaps` (NaN when unknown)."""
    if ob is None or not bundle.has_depth or not np.all(np.isfinite(p)):
        return float("nan")
    x0, y0, x1, y1 = (int(v) for v in ob)
    sub = _depth_crop(bundle, k, x0, y0, x1, y1, step)
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    if hb is not None:
        sub[(u >= hb[0]) & (u < hb[2]) & (v >= hb[1]) & (v < hb[3])] = np.nan
    ok = np.isfinite(sub)
    if not ok.any():
        return float("nan")
    z = sub[ok]
    K = bundle.meta.K
    pc = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * z, (v[ok] - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pw = pc @ bundle.meta.T_world_camera[:3, :3].T + bundle.meta.T_world_camera[:3, 3]
    return float(np.min(np.linalg.norm(pw - p, axis=1)))


def _hand_poses(bundle: Bundle, hands: list[HandDetection | None], st: PerceptionSettings):
    """The hand-pose stage (:mod:`studio.perception.handpose.stage`) when any hand has keypoints, else None:
    the keypoints in 3D (world) and the gripper read from them, per frame."""
    if not st.handpose.enabled or not any(h is not None and h.keypoints is not None for h in hands):
        return None
    from studio.perception.handpose.stage import hand_poses

    return hand_poses([None if h is None else h.keypoints for h in hands],
                      [None if h is None else h.handedness for h in hands],
                      bundle.depth_view if bundle.has_depth else None, bundle.meta.K, bundle.meta.T_world_camera,
                      st.handpose)


def _proximity_settings(st: PerceptionSettings) -> dict:
    c = st.contact
    return {"band": c.hand_band_m, "clear": c.table_clear_m, "step": c.sample_px, "touch": c.touch_m}


def _proximity(bundle: Bundle, cache: StageCache, fp: dict, hand_boxes, object_boxes, objects, hand_z,
               st: PerceptionSettings):
    """The 3D contact model's proximity track (:func:`studio.perception.contact.proximity_track`): the hand's
    depth blob against the object's surface points above the table plane."""
    plane = cache.get_or_run("table", _key(fp), lambda: _table(bundle))
    cam_plane = None if plane is None else CameraPlane.from_world(plane, bundle.meta.T_world_camera)
    c = st.contact
    hands = DepthBlobHands(bundle.depth_view, bundle.meta.K, hand_boxes, hand_z, cam_plane, c.hand_band_m,
                           c.table_clear_m, c.sample_px)
    masks = [None if o is None or o.mask is None else
             ObjectMask(np.asarray(o.mask, bool), int(np.floor(o.box[0])), int(np.floor(o.box[1]))) for o in objects]
    return proximity_track(bundle.depth_view, bundle.meta.K, hands, hand_boxes, object_boxes, cam_plane,
                           c.table_clear_m, c.sample_px, object_masks=masks, touch_within_m=c.touch_m)


def _hand_depths(bundle: Bundle, hands: list[HandDetection | None]) -> list[float | None]:
    """Camera z (m) of the hand per frame: its grasp point's, else the depth at its box centre."""
    out: list[float | None] = []
    for k, h in enumerate(hands):
        if h is None:
            out.append(None)
        elif h.grasp_point_camera is not None:
            out.append(float(h.grasp_point_camera[2]))
        else:
            d = bundle.depth_view(k)
            out.append(None if d is None else robust_depth(d, 0.5 * (h.box[0] + h.box[2]),
                                                           0.5 * (h.box[1] + h.box[3]), 6, h.box))
    return out


def _table(bundle: Bundle):
    """The table plane (world) from four depth frames spread over the bundle."""
    n = len(bundle)
    idx = np.linspace(0, n - 1, min(4, n)).astype(int)
    return table_plane([bundle.depth(int(i)) for i in idx], bundle.meta.K, bundle.meta.T_world_camera)
