"""Planning a demonstration: retargeted end-effector segments -> IK, free-space OMPL motions, timing,
a per-waypoint validity report, and the plan JSON that ``studio plan`` writes.

Frames: world z up (metres); joint positions in radians; times in seconds from the plan's start. The
gripper command is 0 (open) .. 1 (closed).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.errors import StudioError
from studio.retarget import EEPlan, RetargetSettings, Segment, retarget

PLAN_VERSION = 1


class PlanSettings(BaseModel):
    """Robot, base pose, speed and planner."""

    model_config = ConfigDict(extra="forbid")
    robot: str = Field("panda", description="'panda', 'ur5' or a URDF path")
    ee_frame: str | None = Field(None, description="end-effector frame (required for a URDF path)")
    base_xy_yaw: list[float] | None = Field(None, min_length=3, max_length=3, description="robot base on the table "
                                            "top: x, y (m) and yaw (deg); None = the default at the table's edge")
    speed: float = Field(0.6, gt=0.0, le=1.0, description="speed scaling of the robot's velocity and acceleration limits")
    planner: str = Field("RRTConnect", description="OMPL planner for free-space motions")
    timeout_s: float = Field(1.0, gt=0.0, le=30.0, description="time limit of each free-space search")
    dt: float = Field(0.02, gt=0.001, le=0.2, description="sampling step of the written plan (s)")
    retarget: RetargetSettings = Field(default_factory=RetargetSettings)


@dataclass
class Plan:
    """A timed joint plan with its validity report (see :meth:`to_json`)."""

    robot: str
    joint_names: list[str]
    times: np.ndarray
    positions: np.ndarray
    gripper: np.ndarray
    ee_poses: np.ndarray
    validity: dict
    warnings: list[str]
    skills: list[dict]
    timing: dict = field(default_factory=dict)
    T_world_robot: np.ndarray | None = None
    grasp: dict | None = None

    @property
    def valid(self) -> bool:
        return bool(self.validity.get("valid", False))

    def to_json(self) -> dict[str, Any]:
        return {
            "version": PLAN_VERSION,
            "robot": self.robot,
            "joint_names": self.joint_names,
            "times": np.round(self.times, 5).tolist(),
            "positions": np.round(self.positions, 6).tolist(),
            "gripper": np.round(self.gripper, 4).tolist(),
            "ee_poses": np.round(self.ee_poses, 5).tolist(),
            "T_world_robot": None if self.T_world_robot is None else np.round(self.T_world_robot, 6).tolist(),
            "validity": self.validity,
            "skills": self.skills,
            "grasp": self.grasp,
            "warnings": self.warnings,
            "timing": self.timing,
        }


def _robot(settings: PlanSettings, table_height: float):
    from studio.robot.models import default_T_world_robot, load_robot
    from studio.transforms import make_T, rot_z

    if settings.base_xy_yaw is None:
        T = default_T_world_robot(table_height)
    else:
        x, y, yaw = settings.base_xy_yaw
        T = make_T(rot_z(np.radians(yaw)), [x, y, table_height])
    return load_robot(settings.robot, ee_frame=settings.ee_frame, T_world_robot=T)


def _straight(T0: np.ndarray, T1: np.ndarray, step_m: float = 0.01) -> np.ndarray:
    from studio.synth.motion import interp_pose

    n = max(2, int(np.ceil(np.linalg.norm(T1[:3, 3] - T0[:3, 3]) / step_m)) + 1)
    return np.array([interp_pose(T0, T1, s) for s in np.linspace(0, 1, n)])


def _problem(kind: str, cause: str, fix: str, frame: int | None, index: int, segment: str) -> dict:
    return {"kind": kind, "frame": frame, "index": index, "segment": segment, "cause": cause, "fix": fix}


def _reach_fix(model, T_world_ee: np.ndarray) -> str:
    base = model.T_world_robot[:3, 3]
    d = float(np.linalg.norm(T_world_ee[:3, 3] - base))
    if d > 0.8:
        return (f"the target is {d:.2f} m from the robot base, beyond its comfortable reach (~0.8 m): move the base "
                "(base_xy_yaw) towards the object")
    if T_world_ee[2, 3] < base[2] + 0.02:
        return "the target is at or below the table top: raise the grasp offset's z"
    return "the wrist cannot take this orientation here: change the grasp yaw or use the 'side' orientation"


def plan_demo(trajectory_world: np.ndarray, windows: list[list[int]], fps: float, table_height: float,
              settings: PlanSettings | None = None, object_points: np.ndarray | None = None,
              obstacles: list[dict] | None = None, tcp_poses=None, grasp: dict | None = None) -> Plan:
    """Plan the robot for a demonstration's contact trajectory (see the module docstring).

    Never raises for an unreachable or colliding plan: the plan comes back with ``validity.valid``
    False and the problems listed. A robot that does not load raises :class:`studio.robot.RobotError`.
    """
    from studio.robot.collision import make_checker
    from studio.robot.ik import fk_world, solve_path, solve_pose
    from studio.robot.planning import plan_free
    from studio.robot.timing import time_parameterize_full

    st = settings or PlanSettings()
    t_start = time.perf_counter()
    model = _robot(st, table_height)
    ee_plan: EEPlan = retarget(trajectory_world, windows, fps, table_height, st.retarget, object_points, tcp_poses)
    warnings = list(ee_plan.warnings)
    checker = make_checker(model, obstacles or [], table_height=table_height)
    v_max, a_max = np.asarray(model.v_max, float), np.asarray(model.a_max, float)
    problems: list[dict] = []
    waypoints = 0
    q = np.asarray(model.q_home, float)
    pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []     # (times, q, gripper), each from t = 0
    grip = 0.0
    t_ik = t_free = t_time = 0.0
    skills: list[dict] = []

    def add_timed(path: np.ndarray, scale: float, g0: float, g1: float, min_duration: float = 0.0) -> None:
        nonlocal t_time
        t0 = time.perf_counter()
        if len(path) < 2 or np.max(np.abs(np.diff(path, axis=0))) < 1e-9:
            times = np.array([0.0, max(min_duration, 1e-3)])
            qs = np.repeat(path[:1], 2, axis=0)
        else:
            tr = time_parameterize_full(path, v_max, a_max, scale=scale)
            times, qs = tr.t, tr.q
            if times[-1] < min_duration:         # follow the demonstration's pace when it is slower
                times = times * (min_duration / times[-1])
        g = np.interp(times, [times[0], times[-1]], [g0, g1])
        pieces.append((times, qs, g))
        t_time += time.perf_counter() - t0

    def free_to(q_goal: np.ndarray, label: str, frame: int | None) -> None:
        nonlocal q, t_free
        t0 = time.perf_counter()
        res = plan_free(model, q, q_goal, checker=checker, planner=st.planner, timeout_s=st.timeout_s)
        t_free += time.perf_counter() - t0
        if not res.ok:
            problems.append(_problem("collision", f"no collision-free motion {label}: {res.message}",
                                     "raise the pre-grasp, move the robot base, or remove the obstacle", frame, waypoints, label))
            path = np.stack([q, q_goal])
        else:
            path = res.path
        add_timed(path, st.speed, grip, grip)
        q = q_goal.copy()

    for seg in ee_plan.segments:
        label = f"skill {seg.skill + 1} {seg.kind}"
        if seg.kind == "free":
            t0 = time.perf_counter()
            ik = solve_pose(model, seg.poses[-1], q)
            t_ik += time.perf_counter() - t0
            waypoints += 1
            if not ik.reached:
                problems.append(_problem("unreachable", f"{seg.note}: pose not reached ({ik.pos_err_m * 1000:.0f} mm, "
                                         f"{np.degrees(ik.rot_err_rad):.0f} deg off)", _reach_fix(model, seg.poses[-1]),
                                         None, waypoints, label))
            free_to(np.asarray(ik.q, float), seg.note, None)
            continue
        if seg.kind == "dwell":
            g1 = float(seg.gripper[-1])
            add_timed(q[None], 1.0, grip, g1, float(seg.times[0]) if seg.times is not None else 0.4)
            grip = g1
            skills.append({"skill": seg.skill + 1, "event": "close" if g1 > 0.5 else "open",
                           "frame": seg.frames[0] if seg.frames else None})
            continue
        poses = seg.poses if seg.kind == "follow" else _straight(seg.poses[0], seg.poses[-1])
        t0 = time.perf_counter()
        ik = solve_path(model, poses, q)
        t_ik += time.perf_counter() - t0
        frames = seg.frames if seg.kind == "follow" else [None] * len(poses)
        for j in range(len(poses)):
            waypoints += 1
            frame = frames[j] if j < len(frames) else None
            if not ik.reached[j]:
                problems.append(_problem("unreachable", f"{seg.note}: waypoint {j} not reached "
                                         f"({ik.pos_err_m[j] * 1000:.0f} mm off)", _reach_fix(model, poses[j]),
                                         frame, waypoints, label))
            elif ik.limit_margin_rad[j] < 0.02:
                problems.append(_problem("joint_limit", f"{seg.note}: a joint is {np.degrees(ik.limit_margin_rad[j]):.1f}"
                                         " deg from its limit", "rotate the grasp yaw or move the robot base", frame,
                                         waypoints, label))
            if not checker.is_valid(ik.q[j]):
                what = ", ".join(str(c) for c in checker.contacts(ik.q[j])[:2])
                problems.append(_problem("collision", f"{seg.note}: the robot collides ({what})",
                                         "raise the grasp offset or the pre-grasp, or move the robot base", frame,
                                         waypoints, label))
        if np.max(np.abs(ik.q[0] - q)) > 1e-3:      # bridge to the segment's first configuration
            free_to(ik.q[0], f"to the start of {seg.note}", frames[0] if frames else None)
        scale = st.speed * (seg.speed if seg.kind in ("approach", "retreat") else 1.0)
        min_d = float(seg.times[-1] - seg.times[0]) if seg.kind == "follow" and seg.times is not None else 0.0
        add_timed(ik.q, scale, grip, grip, min_d)
        q = ik.q[-1].copy()
        if seg.kind == "follow":
            skills.append({"skill": seg.skill + 1, "event": "follow", "frames": [seg.frames[0], seg.frames[-1]],
                           "articulated": seg.note == "turn with the hinge",
                           "ik_max_error_mm": round(float(np.max(ik.pos_err_m)) * 1000, 2)})
    if ee_plan.segments:
        free_to(np.asarray(model.q_home, float), "back home", None)
    # concatenate the pieces on one clock, then resample at dt
    T, Q, G = [np.zeros(1)], [model.q_home[None].astype(float)], [np.zeros(1)]
    t_end = 0.0
    for times, qs, g in pieces:
        T.append(t_end + times[1:])
        Q.append(qs[1:])
        G.append(g[1:])
        t_end += float(times[-1])
    times = np.concatenate(T)
    qs = np.concatenate(Q)
    gs = np.concatenate(G)
    grid = np.arange(0.0, times[-1] + 1e-9, st.dt) if times[-1] > 0 else np.zeros(1)
    if grid[-1] < times[-1] - 1e-9:
        grid = np.append(grid, times[-1])
    pos = np.stack([np.interp(grid, times, qs[:, j]) for j in range(qs.shape[1])], axis=1)
    grip_out = np.interp(grid, times, gs)
    ee = np.array([fk_world(model, p) for p in pos])
    speed_ratio = float(np.max(np.abs(np.diff(pos, axis=0)) / st.dt / v_max)) if len(pos) > 1 else 0.0
    if speed_ratio > 1.05:
        problems.append(_problem("speed", f"joint speed reaches {speed_ratio:.2f} x the limit",
                                 "lower the speed scaling", None, -1, "timing"))
    blocking = [p for p in problems if p["kind"] in ("unreachable", "collision")]
    if not ee_plan.segments:
        blocking.append(_problem("empty", "no contact window to plan", "add a contact window", None, -1, "retarget"))
    validity = {"valid": not blocking, "waypoints": waypoints, "problems": problems,
                "speed_ratio": round(speed_ratio, 3)}
    if problems:
        kinds = sorted({p["kind"] for p in problems})
        warnings.append(f"{len(problems)} waypoint problem(s): {', '.join(kinds)}; see validity.problems")
    timing = {"total_ms": round((time.perf_counter() - t_start) * 1000, 1), "ik_ms": round(t_ik * 1000, 1),
              "free_ms": round(t_free * 1000, 1), "timing_ms": round(t_time * 1000, 1),
              "duration_s": round(float(grid[-1]), 3)}
    return Plan(robot=model.name, joint_names=list(model.arm_joints), times=grid, positions=pos, gripper=grip_out,
                ee_poses=ee, validity=validity, warnings=warnings, skills=skills, timing=timing,
                T_world_robot=model.T_world_robot, grasp=grasp)


def plan_extraction(bundle, extraction, settings: PlanSettings | None = None) -> Plan:
    """:func:`plan_demo` for an :class:`studio.pipeline.Extraction` of ``bundle`` (object points from the
    first frame that shows the object without the hand)."""
    from studio.perception.object3d import object_points

    if extraction.table_height is None:
        raise StudioError("no table plane was found in the depth: planning needs the table height; check depth")
    pts = None
    for k in range(extraction.n_frames):
        ob, hb = extraction.object_boxes[k], extraction.hand_boxes[k]
        if ob is not None and (hb is None or hb[0] > ob[2] or hb[2] < ob[0] or hb[1] > ob[3] or hb[3] < ob[1]):
            pts = object_points(bundle.depth(k), bundle.meta.K, bundle.meta.T_world_camera, ob, extraction.table_height)
            if pts is not None:
                break
    tcp = None
    if extraction.tongs and extraction.tongs.get("T_world_tcp"):
        tcp = [None if T is None else np.asarray(T) for T in extraction.tongs["T_world_tcp"]]
    return plan_demo(extraction.trajectory_world, extraction.contact_windows, extraction.fps, extraction.table_height,
                     settings, object_points=pts, tcp_poses=tcp)


def _segment_kinds(segs: list[Segment]) -> list[str]:
    return [s.kind for s in segs]
