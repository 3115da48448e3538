"""Render a scripted synthetic demonstration to a bundle with ``ground_truth.json``.

MuJoCo renders colour, depth and a segmentation pass offscreen (``MUJOCO_GL=egl``; on this machine the
CPU does it through Mesa). The segmentation pass gives the visible hand and object boxes; MuJoCo's signed
geom distance gives physical contact. Depth gets a RealSense-like error model: noise growing with z^2,
missing pixels at depth edges and in random blobs, millimetre quantisation.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable, Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from studio.errors import SettingsError  # noqa: E402
from studio.io.bundle import BundleMeta, BundleWriter  # noqa: E402
from studio.synth.conditions import draw as draw_conditions  # noqa: E402
from studio.synth.mjutil import min_distance  # noqa: E402
from studio.synth.scene import SceneSpec, base_scene  # noqa: E402
from studio.synth.tasks import CONTACT_DISTANCE, TASKS, FrameState, apply_state  # noqa: E402
from studio.synth.wide import build_wide  # noqa: E402
from studio.transforms import apply, invert, make_T, project  # noqa: E402

DEPTH_SCALE = 0.001  # m per unit: depth PNGs hold millimetres


def build(task: str, seed: int, width: int, height: int) -> tuple[SceneSpec, mujoco.MjModel]:
    """The scene for ``task`` and ``seed``, compiled."""
    if task not in TASKS:
        raise SettingsError(f"unknown task {task!r}; choose one of {', '.join(TASKS)}")
    add_objects, _, _ = TASKS[task]
    if task == "tongs":   # closer, centred between the cube and the hand, so that tags are >= 20 px
        sc = base_scene(seed, width, height, cam_distance=(0.42, 0.5), target=(0.07, 0.0))
    else:
        sc = base_scene(seed, width, height, cam_distance=(0.68, 0.85), target=(0.03, 0.0))
    add_objects(sc)
    model = sc.spec.compile()
    return sc, model


def contact_windows(contact: np.ndarray) -> list[list[int]]:
    """Inclusive [start, end] frame ranges where ``contact`` (bool per frame) is true."""
    out, start = [], None
    for k, c in enumerate(list(contact) + [False]):
        if c and start is None:
            start = k
        elif not c and start is not None:
            out.append([start, k - 1])
            start = None
    return out


def _box(mask: np.ndarray, min_pixels: int = 30) -> list[float] | None:
    ys, xs = np.nonzero(mask)
    if len(xs) < min_pixels:
        return None
    return [float(xs.min()), float(ys.min()), float(xs.max() + 1), float(ys.max() + 1)]


def noisy_depth(z: np.ndarray, rng: np.random.Generator, level: float, holes: float = 1.0) -> np.ndarray:
    """uint16 depth (mm, 0 = missing) from metric z (m): z^2 noise, edge dropouts, random holes (``holes``
    multiplies the share of missing blobs)."""
    h, w = z.shape
    sigma = level * (0.0006 + 0.0016 * z**2)
    noisy = z + rng.standard_normal(z.shape).astype(np.float32) * sigma
    missing = (z <= 0.05) | (z > 4.0)
    gx = np.abs(cv2.Sobel(z, cv2.CV_32F, 1, 0, ksize=3))
    gy = np.abs(cv2.Sobel(z, cv2.CV_32F, 0, 1, ksize=3))
    edge = (gx + gy) > 0.08
    missing |= edge & (rng.random(z.shape) < 0.6 * level)
    blobs = cv2.resize(rng.random((h // 12 + 1, w // 12 + 1)).astype(np.float32), (w, h), interpolation=cv2.INTER_LINEAR)
    missing |= blobs > (1.0 - 0.012 * level * holes)
    missing |= rng.random(z.shape) < 0.003 * level
    out = np.round(noisy / DEPTH_SCALE)
    out[missing] = 0
    return out.clip(0, 65535).astype(np.uint16)


def _hand_keypoints(gt: dict, kp_world: np.ndarray, T_camera_world: np.ndarray, K: np.ndarray, z: np.ndarray,
                    seg_idx: np.ndarray, is_hand: np.ndarray) -> None:
    """Append one frame's hand landmarks to ``gt``: the 21 MediaPipe points (sites ``hand_kp*``) in world (m)
    and pixels [u, v]; ``visible`` when the point's pixel is in the image, shows the hand, and the surface
    seen there lies at most 3 cm in front of the point (a joint is 1-2.6 cm under the skin; more means another
    part of the hand covers it); and the true pinch (closing) axis: the unit vector from the thumb tip (4)
    to the index tip (8), world."""
    pc = apply(T_camera_world, kp_world)
    uv = project(K, pc)
    h, w = z.shape
    vis = []
    for (u, v), zc in zip(np.round(uv).astype(int), pc[:, 2], strict=True):
        inside = 0 <= u < w and 0 <= v < h and zc > 0
        vis.append(bool(inside and is_hand[seg_idx[v, u]] and zc - float(z[v, u]) <= 0.03))
    gt["hand_keypoints_world"].append(np.round(kp_world, 6).tolist())
    gt["hand_keypoints_px"].append(np.round(uv, 3).tolist())
    gt["hand_keypoints_visible"].append(vis)
    axis = kp_world[8] - kp_world[4]
    gt["pinch_axis_world"].append(np.round(axis / max(np.linalg.norm(axis), 1e-9), 6).tolist())


def _pose(data: mujoco.MjData, body_id: int) -> np.ndarray:
    return make_T(data.xmat[body_id].reshape(3, 3).copy(), data.xpos[body_id].copy())


def generate(task: str, out: str | os.PathLike, seed: int = 0, frames: int = 150, width: int = 640,
             height: int = 480, fps: float = 30.0, on_frame: Callable[[], None] | None = None,
             frame_cache: bool = False, wide: bool = False, conditions: Sequence[str] = ()) -> Path:
    """Render ``task`` with ``seed`` into the bundle folder ``out``; returns its path.

    ``frame_cache``: also write the bundle's decoded-frame cache from the rendered frames (ingest: the
    first extraction then reads no PNG; :class:`studio.io.bundle.BundleWriter`).

    ``wide`` / ``conditions``: draw the scene from the wide distribution (:mod:`studio.synth.conditions`), with
    the named conditions forced; what was drawn goes to ``ground_truth.json`` (``conditions``) and
    ``meta.json`` (``synth_conditions``). The render time goes to ``render_stats.json``, so that
    ``ground_truth.json`` is byte-identical for the same arguments.

    The bundle's ``ground_truth.json`` holds, per frame, the hand and object boxes (pixels, visible
    extent), the hand's grasp point in world (m), object pose, lid angle, tags (ids, corners, poses),
    the tongs' tool-centre point and opening width, and the contact windows.
    """
    if not 30 <= frames <= 3000:
        raise SettingsError(f"--frames must be between 30 and 3000, got {frames}")
    if not (64 <= width <= 1920 and 48 <= height <= 1080):
        raise SettingsError(f"image size {width}x{height} is outside 64x48 .. 1920x1080")
    cond = draw_conditions(task, seed, conditions) if (wide or conditions) else None
    if cond is None:
        sc, model = build(task, seed, width, height)
        _, script, prompt = TASKS[task]
    else:
        sc, model, script, prompt = build_wide(task, seed, width, height, cond)
    data = mujoco.MjData(model)
    states: list[FrameState] = script(sc, model, data, frames, fps)
    K = sc.K
    T_world_camera = sc.T_world_camera
    T_camera_world = invert(T_world_camera)
    meta = BundleMeta(fps=fps, width=width, height=height, K=K, depth_scale=DEPTH_SCALE,
                      T_world_camera=T_world_camera, object_prompt=prompt, task=task,
                      tag_size=sc.info.get("tongs", {}).get("tag_size"),
                      extra={} if cond is None else {"synth_conditions": cond.names()},
                      tag_sizes={int(t["id"]): float(t["size"]) for t in sc.tags} or None)   # each tag's own size
    renderer = mujoco.Renderer(model, height=height, width=width)
    rng = np.random.default_rng(seed + 7919)
    noise_level = float(rng.uniform(0.7, 1.4)) * (1.0 if cond is None else cond.depth_noise)
    holes = 1.0 if cond is None else cond.depth_holes

    hand_body = model.body(sc.hand.body).id
    hand_geoms = np.array([g for g in range(model.ngeom) if (model.geom(g).name or "").startswith("hand_")
                           and model.geom(g).name != "hand_forearm"])
    geom_names = [model.geom(g).name or "" for g in range(model.ngeom)]
    obj_geoms = np.array([g for g, n in enumerate(geom_names) if n.startswith("object_")])
    is_hand = np.zeros(model.ngeom + 1, bool)
    is_hand[hand_geoms] = True
    is_obj = np.zeros(model.ngeom + 1, bool)
    is_obj[obj_geoms] = True
    tongs = "tongs" in sc.tool_bodies
    contact_geoms = np.array([model.geom("tongs_left_finger").id, model.geom("tongs_right_finger").id]) if tongs \
        else hand_geoms
    obj_body = model.body("object").id
    lid_q = model.jnt_qposadr[model.joint("lid_hinge").id] if task == "box_open" else None
    grasp_site = model.site("hand_grasp").id
    kp_sites = np.array([model.site(f"hand_kp{i}").id for i in range(21)])
    is_hand_any = np.zeros(model.ngeom + 1, bool)     # forearm included: it is what the camera sees at the wrist
    is_hand_any[[g for g, nm in enumerate(geom_names) if nm.startswith("hand_")]] = True
    tag_geoms = {t["id"]: model.geom(f"tag{t['id']}_geom").id for t in sc.tags}

    gt: dict = {"task": task, "seed": seed, "frames": frames, "fps": fps, "width": width, "height": height,
                "K": K.tolist(), "T_world_camera": T_world_camera.tolist(), "table_height": sc.table_height,
                "contact_distance_m": CONTACT_DISTANCE, "scene": {k: v for k, v in sc.info.items()
                                                                   if k not in ("T_tool_hand",)},
                "hand_box": [], "object_box": [], "grasp_point_world": [], "T_world_hand": [], "T_world_object": [],
                "lid_angle": [] if lid_q is not None else None, "tags": [], "phase": [], "contact": [],
                "hand_object_distance": [], "grasp_pixel_sees": [],
                "hand_keypoints_world": [], "hand_keypoints_px": [], "hand_keypoints_visible": [],
                "pinch_axis_world": [],
                "tongs": {"T_world_tcp": [], "opening_width": [], "d1": [], "d2": [], "d3": [],
                          "end_tag_center_world": []} if tongs else None}
    if "T_tool_hand" in sc.info:
        gt["scene"]["T_tool_hand"] = np.asarray(sc.info["T_tool_hand"]).tolist()
    t_render = 0.0
    writer = BundleWriter(out, meta, frame_cache=frame_cache)
    try:
        for st in states:
            apply_state(model, data, st)
            t0 = time.perf_counter()
            renderer.update_scene(data, camera="cam")
            rgb = renderer.render().copy()
            renderer.enable_depth_rendering()
            z = renderer.render().copy()
            renderer.disable_depth_rendering()
            renderer.enable_segmentation_rendering()
            seg = renderer.render()[..., 0].copy()
            renderer.disable_segmentation_rendering()
            t_render += time.perf_counter() - t0
            seg_idx = np.where(seg >= 0, seg, model.ngeom)
            writer.add(rgb, noisy_depth(z, rng, noise_level, holes))
            gt["hand_box"].append(_box(is_hand[seg_idx]))
            gt["object_box"].append(_box(is_obj[seg_idx]))
            gt["T_world_hand"].append(np.round(_pose(data, hand_body), 6).tolist())
            gt["T_world_object"].append(np.round(_pose(data, obj_body), 6).tolist())
            if lid_q is not None:
                gt["lid_angle"].append(round(float(data.qpos[lid_q]), 6))
            gt["phase"].append(st.phase)
            dist = min_distance(model, data, contact_geoms, obj_geoms, distmax=0.05)
            gt["hand_object_distance"].append(round(dist, 5))
            gt["contact"].append(bool(dist <= CONTACT_DISTANCE))
            tags_k = []
            for t in sc.tags:
                b = model.body(t["body"]).id
                T_world_tag = _pose(data, b) @ make_T(t["R"], t["pos"])
                T_camera_tag = T_camera_world @ T_world_tag
                s = t["size"] / 2
                corners_tag = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]])
                pc = apply(T_camera_tag, corners_tag)
                if np.any(pc[:, 2] <= 0.01):
                    continue
                uv = project(K, pc)
                a, c = uv[2] - uv[0], uv[3] - uv[1]
                area = 0.5 * abs(a[0] * c[1] - a[1] * c[0])
                visible = float(np.count_nonzero(seg == tag_geoms[t["id"]])) / max(area * (10 / 8) ** 2, 1.0)
                tags_k.append({"id": t["id"], "size": t["size"], "corners": np.round(uv, 3).tolist(),
                               "T_camera_tag": np.round(T_camera_tag, 6).tolist(),
                               "T_world_tag": np.round(T_world_tag, 6).tolist(),
                               "visible_fraction": round(min(visible, 1.0), 3),
                               "side_px": round(float(np.sqrt(area)), 2)})
            gt["tags"].append(tags_k)
            if tongs:
                pl, pr = data.site("tongs_left_pad").xpos.copy(), data.site("tongs_right_pad").xpos.copy()
                T_tongs = _pose(data, model.body("tongs").id)
                tcp = make_T(T_tongs[:3, :3], 0.5 * (pl + pr))
                gt["tongs"]["T_world_tcp"].append(np.round(tcp, 6).tolist())
                # finger pad surfaces are 2 * half-width apart from the pad sites' separation
                width_m = float(np.linalg.norm(pl - pr))
                gt["tongs"]["opening_width"].append(round(width_m, 6))
                tw = {t["id"]: np.array(t["T_world_tag"])[:3, 3] for t in tags_k}
                if all(i in tw for i in range(6)):
                    gt["tongs"]["d1"].append(round(float(np.linalg.norm(tw[0] - tw[3])), 6))
                    gt["tongs"]["d2"].append(round(float(np.linalg.norm(tw[1] - tw[4])), 6))
                    gt["tongs"]["d3"].append(round(float(np.linalg.norm(tw[2] - tw[5])), 6))
                    gt["tongs"]["end_tag_center_world"].append(np.round(0.5 * (tw[0] + tw[3]), 6).tolist())
                else:
                    for key in ("d1", "d2", "d3", "end_tag_center_world"):
                        gt["tongs"][key].append(None)
            _hand_keypoints(gt, data.site_xpos[kp_sites], T_camera_world, K, z, seg_idx, is_hand_any)
            gp = data.site_xpos[grasp_site].copy()
            gt["grasp_point_world"].append(np.round(gp, 6).tolist())
            u, v = np.round(project(K, apply(T_camera_world, gp))).astype(int)
            seen = seg_idx[v, u] if 0 <= u < width and 0 <= v < height else model.ngeom
            gt["grasp_pixel_sees"].append("hand" if is_hand[seen] else "object" if is_obj[seen] else
                                          "outside" if seen == model.ngeom and not (0 <= u < width and 0 <= v < height)
                                          else "other")
            if on_frame is not None:
                on_frame()
        gt["contact_windows"] = contact_windows(np.array(gt["contact"]))
        gt["interaction"] = "grasp" if cond is None else cond.interaction
        if cond is not None:
            gt["conditions"] = cond.to_json()
        path = writer.close(gt)
        (path / "render_stats.json").write_text(json.dumps({"render_seconds": round(t_render, 3), "frames": frames}))
    except BaseException:
        writer.abort()
        raise
    finally:
        renderer.close()
    return path
