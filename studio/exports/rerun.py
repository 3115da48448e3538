"""The demonstration and its robot plan as a rerun recording (``.rrd``, ``rerun-sdk``), for users who live in
rerun: everything on one timeline ``time`` (s; the demonstration's frame k at k / fps, the plan's time t at t,
as in the MCAP export) and the demonstration's frames also on ``frame``.

Entities (world frame, z up, m; the camera's image in pixels [u, v]):

* ``world/camera``: ``T_world_camera`` and the pinhole K; ``world/camera/image``: the demonstration as an H.264
  video asset (:mod:`studio.exports.video`) with a frame reference per frame; ``.../hand_box`` and
  ``.../object_box`` (Boxes2D), ``.../hand_keypoints`` (Points2D, 21 MediaPipe landmarks);
* ``world/grasp_path`` the demonstrated grasp-point path and ``world/plan/ee_path`` the planned end-effector path
  (LineStrips3D), ``world/grasp_point`` the grasp point per frame (Points3D);
* ``world/robot``: the robot as a stick figure (its URDF joints' origins, parent to child) at every joint state,
  and ``robot/joints/<name>`` each joint's position (Scalars, rad or m) from MuJoCo's simulation of the plan.
"""

from __future__ import annotations

import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from studio.exports.files import atomic_path
from studio.exports.robot_state import LinkFrames, RobotStates

HAND, OBJECT, PATH, PLAN = (230, 120, 30), (40, 120, 230), (240, 140, 20), (40, 180, 60)


def _demo(rec, bundle, extraction, on_frame: Callable[[], None] | None) -> None:
    import rerun as rr

    from studio.exports.video import H264Writer

    meta = bundle.meta
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    T = np.asarray(meta.T_world_camera, float)
    rec.log("world/camera", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]), static=True)
    rec.log("world/camera/image", rr.Pinhole(image_from_camera=meta.K, width=meta.width, height=meta.height,
                                             camera_xyz=rr.ViewCoordinates.RDF), static=True)
    with tempfile.TemporaryDirectory() as tmp:
        video = Path(tmp) / "demo.mp4"
        with H264Writer(video, meta.fps, meta.width, meta.height) as w:
            for k in range(len(bundle)):
                w.write(bundle.color(k))
        asset = rr.AssetVideo(path=video)
        rec.log("world/camera/image", asset, static=True)
        stamps = asset.read_frame_timestamps_nanos()
    hands = list(getattr(extraction, "hand", None) or [])
    for k in range(len(bundle)):
        rec.set_time("frame", sequence=k)
        rec.set_time("time", duration=k / float(meta.fps))
        if k < len(stamps):
            rec.log("world/camera/image", rr.VideoFrameReference(nanoseconds=int(stamps[k])))
        for name, boxes, color in (("hand_box", extraction.hand_boxes, HAND), ("object_box", extraction.object_boxes,
                                                                                 OBJECT)):
            b = boxes[k] if k < len(boxes) else None
            if b is not None:
                rec.log(f"world/camera/image/{name}", rr.Boxes2D(array=[b], array_format=rr.Box2DFormat.XYXY,
                                                                 colors=[color], labels=[name.split("_")[0]]))
            else:
                rec.log(f"world/camera/image/{name}", rr.Clear(recursive=False))
        kp = getattr(hands[k], "keypoints", None) if k < len(hands) and hands[k] is not None else None
        if kp is not None:
            rec.log("world/camera/image/hand_keypoints", rr.Points2D(np.asarray(kp, float), colors=[HAND], radii=2.0))
        if on_frame is not None:
            on_frame()


def _paths(rec, bundle, extraction, plan: dict) -> None:
    import rerun as rr

    traj = np.asarray(extraction.trajectory_world, float).reshape(-1, 3)
    ok = np.all(np.isfinite(traj), axis=1)
    if ok.sum() >= 2:
        rec.log("world/grasp_path", rr.LineStrips3D([traj[ok]], colors=[PATH], radii=0.003), static=True)
    ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
    if len(ee) >= 2:
        rec.log("world/plan/ee_path", rr.LineStrips3D([ee[:, :3, 3]], colors=[PLAN], radii=0.003), static=True)
    for k in np.flatnonzero(ok):
        rec.set_time("frame", sequence=int(k))
        rec.set_time("time", duration=int(k) / float(bundle.meta.fps))
        rec.log("world/grasp_point", rr.Points3D([traj[k]], colors=[PATH], radii=0.01))


def _robot(rec, plan: dict, states: RobotStates) -> None:
    import rerun as rr

    from studio.robot.models import load_robot

    model = load_robot(str(plan.get("robot") or "panda"))
    frames = LinkFrames(model.urdf_path)
    T_wr = np.asarray(plan.get("T_world_robot") or np.eye(4), float)
    times = rr.TimeColumn("time", duration=states.times)
    for j, name in enumerate(states.names):
        rec.send_columns(f"robot/joints/{name}", indexes=[times], columns=rr.Scalars.columns(scalars=states.positions[:, j]))
    rec.disable_timeline("frame")
    for t, q in zip(states.times, states.positions, strict=True):
        world = {frames.root_link: T_wr}
        segs = []
        for parent, child, T_pc in frames.transforms(states.names, q):   # URDF order: parents come first
            if parent in world:
                world[child] = world[parent] @ T_pc
                segs.append([world[parent][:3, 3], world[child][:3, 3]])
        rec.set_time("time", duration=float(t))
        rec.log("world/robot", rr.LineStrips3D(segs, colors=[(90, 90, 90)], radii=0.012))


def write_rrd(out: Path, plan: dict, bundle, extraction, task: str | None = None,
              on_step: Callable[[], None] | None = None) -> dict[str, Any]:
    """Write the rerun recording to ``out`` (atomically); returns facts (the joint states' source, entities)."""
    import rerun as rr

    from studio.exports.bag import simulated_or_planned_states

    states, facts = simulated_or_planned_states(plan, bundle, extraction, task)
    with atomic_path(Path(out), ".rrd") as tmp:
        rec = rr.RecordingStream("studio", recording_id=f"studio-{Path(out).stem}")
        rec.save(tmp)
        try:
            _demo(rec, bundle, extraction, on_step)
            _paths(rec, bundle, extraction, plan)
            _robot(rec, plan, states)
        finally:
            rec.flush()
            rec.disconnect()
    facts["joint_states"] = states.source
    return facts
