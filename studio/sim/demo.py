"""Simulating a plan in MuJoCo and judging it against the demonstration.

The scene comes from the demonstration: the table at the height perception found, the object with the
size and pose estimated from the depth (or, with ``use_truth``, the synthetic ground truth's). World
frame z up, metres; times in seconds on the plan's clock.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from studio.errors import StudioError


def demo_object(bundle, extraction, use_truth: bool = False) -> tuple[np.ndarray, list[float], np.ndarray | None, dict]:
    """(T_world_object at the start, size [x, y, z], place position (3,) or None, extra scene info).

    From the ground truth when ``use_truth`` (synthetic bundles), else from the depth inside the object
    box in the first and last frames where the hand does not cover it. ``extra["object_path"]`` (N, 3)
    world m is the demonstrated path of the object's origin (the truth's, else :func:`demo_object_path`),
    so the verdict knows a slide along the table from a lift (:func:`simulate_plan` takes it out).
    """
    gt = bundle.ground_truth() if use_truth else None
    if gt is not None:
        from studio.sim.scene import scene_args_from_ground_truth
        from studio.sim.verdict import demo_from_ground_truth

        args = scene_args_from_ground_truth(gt)
        demo = demo_from_ground_truth(gt)
        place = np.asarray(demo["place_position"], float)
        return args["T_world_object"], args["object_size"], place, {**args["extra"], "object_path": demo["object_path"]}
    from studio.perception.object3d import estimate_object, object_points

    def free_frames(order):
        for k in order:
            ob, hb = extraction.object_boxes[k], extraction.hand_boxes[k]
            if ob is None:
                continue
            if hb is None or hb[0] > ob[2] or hb[2] < ob[0] or hb[1] > ob[3] or hb[3] < ob[1]:
                yield k

    est0 = est1 = None
    for k in free_frames(range(extraction.n_frames)):
        est0 = estimate_object(object_points(bundle.depth(k), bundle.meta.K, bundle.meta.T_world_camera,
                                             extraction.object_boxes[k], extraction.table_height), extraction.table_height)
        if est0 is not None:
            break
    for k in free_frames(range(extraction.n_frames - 1, -1, -1)):
        est1 = estimate_object(object_points(bundle.depth(k), bundle.meta.K, bundle.meta.T_world_camera,
                                             extraction.object_boxes[k], extraction.table_height), extraction.table_height)
        if est1 is not None:
            break
    if est0 is None:
        raise StudioError("the object is never seen without the hand in front of it, so its size and pose are "
                          "unknown; fix its box on a frame before the grasp, or simulate with the ground truth")
    path = demo_object_path(extraction, est0.T_world_object)
    return (est0.T_world_object, est0.size, None if est1 is None else est1.T_world_object[:3, 3],
            {} if path is None else {"object_path": path.tolist()})


def demo_object_path(extraction, T_world_object: np.ndarray) -> np.ndarray | None:
    """The object's demonstrated path (N, 3) world m from the perceived grasp-point trajectory inside the
    contact windows, moved so it starts at the object's origin ``T_world_object`` (the object moves rigidly
    with the grasp point while held); None without a finite point in a window."""
    traj = np.asarray(extraction.trajectory_world, float)
    idx = [k for s, e in extraction.contact_windows for k in range(int(s), int(e) + 1) if 0 <= k < len(traj)]
    pts = traj[idx] if idx else np.zeros((0, 3))
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if not len(pts):
        return None
    return pts - pts[0] + np.asarray(T_world_object, float)[:3, 3]


def simulate_plan(plan, task: str, table_height: float, T_world_object: np.ndarray, object_size: list[float],
                  place: np.ndarray | None = None, extra: dict | None = None, video: str | Path | None = None,
                  robot=None, keep_run: bool = False) -> dict[str, Any]:
    """Run ``plan`` (a :class:`studio.planning.plan.Plan`) in MuJoCo and judge it; returns the verdict JSON plus
    ``sim`` figures (simulated seconds, wall seconds, real-time factor); ``keep_run`` adds the
    :class:`studio.sim.execute.SimRun` under ``_run`` (not JSON)."""
    from studio.robot.models import load_robot
    from studio.sim.execute import execute
    from studio.sim.scene import build_sim_scene
    from studio.sim.verdict import judge

    extra = dict(extra or {})
    object_path = extra.pop("object_path", None)
    model = robot or load_robot(plan.robot if plan.robot in ("panda", "ur5") else plan.robot,
                                T_world_robot=plan.T_world_robot)
    scene = build_sim_scene(model, task, table_height, T_world_object, object_size, extra)
    run = execute(scene, plan.times, plan.positions, plan.gripper, video_path=video)
    demo: dict[str, Any] = {}
    if place is not None:
        demo["place_position"] = np.asarray(place, float).tolist()
    if object_path is not None and task != "box_open":
        demo["object_path"] = np.asarray(object_path, float).reshape(-1, 3).tolist()
    verdict = judge(run, task, demo).to_json()
    verdict["sim"] = {"sim_seconds": round(run.sim_seconds, 3), "wall_seconds": round(run.wall_seconds, 3),
                      "real_time_factor": round(run.sim_seconds / max(run.wall_seconds, 1e-9), 1),
                      "cpu_real_time_factor": round(run.cpu_real_time_factor, 1)}
    if video is not None:
        verdict["video"] = str(video)
    if keep_run:
        verdict["_run"] = run
    return verdict
