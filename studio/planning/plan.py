"""Planning a demonstration: retargeted end-effector segments -> IK, free-space OMPL motions, timing,
a per-waypoint validity report, and the plan JSON that ``studio plan`` writes.

Frames: world z up (metres); joint positions in radians; times in seconds from the plan's start. The
gripper command is 0 (open) .. 1 (closed).
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.errors import StudioError
from studio.memo import Memo
from studio.planning.retarget import EEPlan, RetargetSettings, retarget
from studio.robot.placement import BaseSearchSettings

PLAN_VERSION = 1
#: how much wider than the object (m, between the pads) the gripper approaches when it copies a pinch's opening:
#: the fingers must pass round the object, not land on it (pick_place seed 0: a 3.4 cm pinch opening over a
#: 6.4 cm toy pressed it down and the toy turned out of the grip)
APPROACH_CLEARANCE_M = 0.02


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
    grasp: Literal["proposals", "offset"] = Field("proposals", description="where the gripper grasps: 'proposals' = the "
                                                  "best grasp on the object's point cloud near the demonstrated contact "
                                                  "(falls back to the offset when none is found), 'offset' = the hand's "
                                                  "grasp point plus retarget.grasp_offset_m")
    hand: bool = Field(True, description="when the demonstrator's hand keypoints give a gripper pose and no grasp "
                       "is set: grasp as the hand did (its orientation, and its opening while approaching)")
    hand_match_deg: float = Field(30.0, ge=0.0, le=180.0, description="the best-ranked grasp proposal within this "
                                  "angle (deg) of the hand's orientation is used; with none, the hand's own pose")
    hand_power_depth_m: float = Field(0.02, ge=0.0, le=0.2, description="with the hand's own pose for a power grasp, "
                                      "the gripper's centre goes this far past the palm's grasp point along the approach")
    retarget: RetargetSettings = Field(default_factory=RetargetSettings)
    base_search: BaseSearchSettings = Field(default_factory=BaseSearchSettings,
                                            description="where the base stands when base_xy_yaw is None")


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


def plan_demo(trajectory_world: np.ndarray, windows: list[list[int]], fps: float, table_height: float,
              settings: PlanSettings | None = None, object_points: np.ndarray | None = None,
              obstacles: list[dict] | None = None, tcp_poses=None, grasp: dict | None = None,
              grasp_poses: list[np.ndarray | None] | None = None) -> Plan:
    """Plan the robot for a demonstration's contact trajectory (see the module docstring).

    Never raises for an unreachable or colliding plan: the plan comes back with ``validity.valid``
    False and the problems listed. A robot that does not load raises :class:`studio.robot.RobotError`.
    """
    st = settings or PlanSettings()
    t_start = time.perf_counter()
    c_start = time.thread_time()
    model = _robot(st, table_height)
    args = (trajectory_world, windows, fps, table_height, object_points, obstacles, tcp_poses, grasp, grasp_poses,
            t_start)
    if st.base_xy_yaw is not None:      # the user's base: never moved
        plan = _plan_with_retries(model, st, args)
        plan.validity["base"] = {"source": "user", "base_xy_yaw": [float(v) for v in st.base_xy_yaw],
                                 "why": "set by the user (never moved)"}
    elif st.base_search.enabled:
        plan = _plan_searched_base(model, st, args)
    else:
        plan = _plan_nudged_default(model, st, args)
    plan.timing["cpu_ms"] = round((time.thread_time() - c_start) * 1000, 1)
    return plan


def _blocking(plan: Plan) -> int:
    return sum(p["kind"] in ("unreachable", "collision", "segment", "empty", "gripper")
               for p in plan.validity["problems"])


def _plan_searched_base(model, st: PlanSettings, args: tuple) -> Plan:
    """Plan from the base :func:`studio.robot.placement.search_base` ranks first; when that plan has
    blocking problems, from up to ``replan_candidates`` runner-ups too, keeping the fewest problems. The
    validity report's ``base`` says which base was chosen, why, and the runner-ups' scores."""
    from studio.robot.placement import Candidate, base_xy_yaw, search_base

    trajectory_world, windows, fps, table_height, object_points, obstacles, tcp_poses, _, grasp_poses, _ = args
    t0 = time.perf_counter()
    ee_plan = retarget(trajectory_world, windows, fps, table_height, st.retarget, object_points, tcp_poses,
                       grasp_poses)
    T_nudge = model.T_world_robot.copy()
    T_nudge[:3, 3] += BASE_NUDGE_M * T_nudge[:3, 0]
    placement = search_base(model, ee_plan.segments, table_height, model.T_world_robot, st.base_search,
                            object_points, obstacles,
                            extra=[Candidate(base_xy_yaw(T_nudge), f"default, {BASE_NUDGE_M * 100:.0f} cm closer")])
    search_ms = (time.perf_counter() - t0) * 1000
    best, chosen, why = None, None, placement.why
    for k, cand in enumerate(placement.ranked[:1 + st.base_search.replan_candidates]):
        p = _plan_with_retries(model.with_base(cand.T(table_height)), st, args)
        if best is None or _blocking(p) < _blocking(best):
            if best is not None:
                why = (f"the best-scored base ({placement.ranked[0].origin}) planned with {_blocking(best)} "
                       f"problem(s); {cand.origin} (rank {k + 1}) with {_blocking(p)}")
            best, chosen = p, cand
        if _blocking(p) == 0:
            break
    info = placement.to_json()
    info.update({"source": "search", "base_xy_yaw": chosen.to_json()["base_xy_yaw"], "chosen": chosen.to_json(),
                 "why": why, "runner_ups": [c.to_json() for c in placement.ranked if c is not chosen][:3]})
    best.validity["base"] = info
    best.timing["base_search_ms"] = round(search_ms, 1)
    if chosen.origin != "default":
        best.warnings.append(f"the robot base was placed at x {chosen.xy_yaw[0]:.2f} m, y {chosen.xy_yaw[1]:.2f} m, "
                             f"yaw {chosen.xy_yaw[2]:.0f} deg ({chosen.origin}): {why}; set base_xy_yaw to choose it")
    return best


def _plan_nudged_default(model, st: PlanSettings, args: tuple) -> Plan:
    """The fixed default base (search disabled); once more from BASE_NUDGE_M closer when a skill pose is
    out of its reach, kept when it has fewer problems."""
    from studio.robot.placement import base_xy_yaw

    plan = _plan_with_retries(model, st, args)
    source = "default"
    if _unreachable(plan):
        T = model.T_world_robot.copy()
        T[:3, 3] += BASE_NUDGE_M * T[:3, 0]
        retry = _plan_with_retries(model.with_base(T), st, args)
        if len(retry.validity["problems"]) < len(plan.validity["problems"]):
            retry.warnings.append(f"the robot base was moved {BASE_NUDGE_M * 100:.0f} cm closer to the workspace "
                                  "(a skill pose was out of reach from the default); set base_xy_yaw to choose it")
            plan, source = retry, "default, nudged"
    plan.validity["base"] = {"source": source, "base_xy_yaw": [round(v, 3) for v in base_xy_yaw(plan.T_world_robot)],
                             "why": "the base search is off (plan.base_search.enabled)"}
    return plan


#: how far (m) the default robot base moves towards the workspace when a skill pose is out of its reach
BASE_NUDGE_M = 0.05


def _unreachable(plan: Plan) -> bool:
    return any(p["kind"] == "unreachable" for p in plan.validity["problems"])


def _plan_with_retries(model, st: PlanSettings, args: tuple) -> Plan:
    """:func:`_plan_once`, and when a hinge's withdrawal is out of reach or blocked, again with shorter,
    steeper ones (kept when they have fewer problems)."""
    (trajectory_world, windows, fps, table_height, object_points, obstacles, tcp_poses, grasp, grasp_poses,
     t_start) = args
    plan = _plan_once(model, st, trajectory_world, windows, fps, table_height, object_points, obstacles, tcp_poses,
                      grasp, grasp_poses, t_start)
    # a hinge's withdrawal out of reach or into something: once more with a shorter, steeper one
    bad = [p for p in plan.validity["problems"] if p["kind"] in ("unreachable", "collision")
           and "withdraw turning with the hinge" in str(p.get("segment", ""))]
    r0 = st.retarget
    for upd in ({"hinge_release_m": 0.75 * r0.hinge_release_m, "hinge_backout_rise": min(1.0, 2 * r0.hinge_backout_rise)},
                {"hinge_release_m": 0.5 * r0.hinge_release_m, "hinge_backout_rise": min(1.0, 4 * r0.hinge_backout_rise)},
                {"hinge_release_m": 0.5 * r0.hinge_release_m, "hinge_backout_rise": min(1.0, 4 * r0.hinge_backout_rise),
                 "hinge_max_sweep_deg": min(r0.hinge_max_sweep_deg, 105.0), "hinge_tilt": "none"}):
        if not bad:
            break
        rt = r0.model_copy(update=upd)
        retry = _plan_once(model, st.model_copy(update={"retarget": rt}), trajectory_world, windows, fps,
                           table_height, object_points, obstacles, tcp_poses, grasp, grasp_poses, t_start)
        if len(retry.validity["problems"]) < len(plan.validity["problems"]):
            retry.warnings.append("the hinge withdrawal was shortened (the first one was out of reach or blocked)")
            plan = retry
            bad = [p for p in plan.validity["problems"] if p["kind"] in ("unreachable", "collision")
                   and "withdraw turning with the hinge" in str(p.get("segment", ""))]
    return plan


def _plan_once(model, st: PlanSettings, trajectory_world, windows, fps, table_height, object_points, obstacles,
               tcp_poses, grasp, grasp_poses, t_start: float) -> Plan:
    from types import SimpleNamespace

    from studio.robot.collision import make_checker
    from studio.robot.ik import fk_world
    from studio.robot.sequence import plan_sequence

    pre_close = [w.get("pre_close") for w in (grasp or {}).get("windows", [])]
    ee_plan: EEPlan = retarget(trajectory_world, windows, fps, table_height, st.retarget, object_points, tcp_poses,
                               grasp_poses, pre_close=pre_close)
    warnings = list(ee_plan.warnings)
    checker = make_checker(model, obstacles or [], table_height=table_height)
    segments = list(ee_plan.segments)
    if segments:   # and back home at the end
        home = SimpleNamespace(kind="free", poses=fk_world(model, model.q_home)[None], gripper=np.zeros(1), speed=1.0,
                               times=None, frames=[-1], q_goal=np.asarray(model.q_home, float), note="back home",
                               checker=None)
        if ee_plan.keep_out:     # e.g. a lid left open: the way home must not sweep it shut
            home.checker = make_checker(model, list(obstacles or []) + list(ee_plan.keep_out),
                                        table_height=table_height)
        segments.append(home)
    rp = plan_sequence(model, segments, checker, scale=st.speed, dt=st.dt, planner=st.planner, timeout_s=st.timeout_s)
    problems = [dict(p) for p in rp.problems]
    for p in problems:
        k = p.get("segment")
        if isinstance(k, int) and 0 <= k < len(segments):
            p["segment"] = f"skill {getattr(segments[k], 'skill', 0) + 1} {segments[k].kind} ({getattr(segments[k], 'note', '')})"
    for sp, seg in zip(rp.segments, segments, strict=False):
        if not sp.ok and not any(p.get("segment", "").startswith(f"skill {getattr(seg, 'skill', 0) + 1} {seg.kind}")
                                 for p in problems):
            problems.append({"kind": "segment", "frame": None, "index": -1, "segment": seg.kind, "cause": sp.message,
                             "fix": "see the message"})
    skills: list[dict] = []
    for sp, seg in zip(rp.segments, segments, strict=False):
        if seg.kind == "dwell":
            skills.append({"skill": seg.skill + 1, "event": "close" if seg.gripper[-1] > 0.5 else "open",
                           "frame": seg.frames[0] if seg.frames else None, "time": round(sp.t0, 3)})
        elif seg.kind == "follow":
            skills.append({"skill": seg.skill + 1, "event": "follow", "frames": [seg.frames[0], seg.frames[-1]],
                           "articulated": seg.note == "turn with the hinge", "time": [round(sp.t0, 3), round(sp.t1, 3)],
                           "ok": sp.ok})
    blocking = [p for p in problems if p["kind"] in ("unreachable", "collision", "segment")]
    if not ee_plan.segments:
        blocking.append({"kind": "empty", "frame": None, "index": -1, "segment": "retarget",
                         "cause": "no contact window to plan", "fix": "add a contact window"})
    v_max = np.asarray(model.v_max, float)
    speed_ratio = float(np.max(np.abs(np.diff(rp.q, axis=0)) / np.diff(rp.t)[:, None] / v_max)) if len(rp.t) > 1 else 0.0
    validity = {"valid": not blocking, "problems": problems, "speed_ratio": round(speed_ratio, 3),
                "flipped_segments": list(rp.flipped)}
    if problems:
        kinds = sorted({p["kind"] for p in problems})
        warnings.append(f"{len(problems)} waypoint problem(s): {', '.join(kinds)}; see validity.problems")
    ee = fk_world(model, rp.q) if len(rp.q) else np.zeros((0, 4, 4))
    timing = {"total_ms": round((time.perf_counter() - t_start) * 1000, 1),
              **{k: round(float(v), 1) for k, v in rp.timings_ms.items()}, "duration_s": round(rp.duration, 3)}
    return Plan(robot=model.name, joint_names=list(model.arm_joints), times=rp.t, positions=rp.q, gripper=rp.gripper,
                ee_poses=ee, validity=validity, warnings=warnings, skills=skills, timing=timing,
                T_world_robot=model.T_world_robot, grasp=grasp)


def plan_extraction(bundle, extraction, settings: PlanSettings | None = None, user_grasps: dict | None = None) -> Plan:
    """:func:`plan_demo` for an :class:`studio.pipeline.Extraction` of ``bundle`` (object points from the
    first frame that shows the object without the hand)."""
    from studio.perception.object3d import object_points

    if extraction.table_height is None:
        raise StudioError("no table plane was found in the depth: planning needs the table height; check depth")
    pts = None
    for k in _hand_free_frames(extraction):
        pts = object_points(bundle.depth(k), bundle.meta.K, bundle.meta.T_world_camera, extraction.object_boxes[k],
                            extraction.table_height)
        if pts is not None:
            break
    tcp = None
    if extraction.tongs and extraction.tongs.get("T_world_tcp"):
        tcp = [None if T is None else np.asarray(T) for T in extraction.tongs["T_world_tcp"]]
    st = settings or PlanSettings()
    if getattr(bundle.meta, "task", None) == "pick_place" and st.retarget.articulated == "auto":
        # the user declared a pick-and-place: nothing turns about a hinge (a slide's gently curving path fitted
        # a circle and was followed as a lid, the grasp a "handle" at a bottle's neck: tuning slides 1006, 1012)
        st = st.model_copy(update={"retarget": st.retarget.model_copy(update={"articulated": "no"})})
    poses, info, warnings = choose_grasps(bundle, extraction, st, user_grasps, pts)
    _seat(poses, info, pts, extraction.table_height, st)
    plan = plan_demo(extraction.trajectory_world, extraction.contact_windows, extraction.fps, extraction.table_height,
                     st, object_points=pts, tcp_poses=tcp, grasp={"windows": info}, grasp_poses=poses)
    plan.warnings = warnings + plan.warnings
    if not plan.valid and st.hand and any(inf.get("source") == "hand" for inf in info):
        plan = _without_hand_pose(bundle, extraction, st, user_grasps, pts, tcp, plan)
    if getattr(bundle.meta, "task", None) != "box_open":      # a box is opened by its handle, never held whole
        _gripper_fit(plan, st, extraction.trajectory_world)
    return plan


#: a window whose demonstrated path rises less than this (m) above its start slides the object on the table
SLIDE_RISE_M = 0.02


def _gripper_fit(plan: Plan, st: PlanSettings, trajectory_world: np.ndarray | None = None) -> None:
    """An object wider than the gripper opens (its narrowest section, measured on the grasp proposals'
    cluster: :mod:`studio.grasps.fit`) makes the plan invalid with a ``gripper`` problem first in its
    validity report, naming both widths and the fixes (a physical limit: no plan of this robot lifts it);
    one at the opening's limit gets a warning. A slide along the table (the window's path in
    ``trajectory_world`` (N, 3) rises less than :data:`SLIDE_RISE_M`) can be dragged without closing round
    the object (a 12 cm cube slid to its place, tuning demo 1043): a warning, not a problem. Windows the user
    grasped, hinges and tongs are not judged."""
    from studio.grasps import GripperGeometry
    from studio.grasps.fit import gripper_fit_problem, tight_fit_warning

    opening = (GripperGeometry.ur() if st.robot == "ur5" else GripperGeometry.panda()).max_opening_m
    for inf in (plan.grasp or {}).get("windows", []):
        width = inf.get("narrowest_m")
        problem = gripper_fit_problem(width, opening, plan.robot, inf["window"])
        if problem is not None and trajectory_world is not None:
            s, e = inf["window"]
            seg = np.asarray(trajectory_world, float)[s:e + 1]
            seg = seg[np.all(np.isfinite(seg), axis=1)]
            if len(seg) and float(np.max(seg[:, 2]) - seg[0, 2]) < SLIDE_RISE_M:
                plan.warnings.append(f"{problem['cause']}; the demonstration slides it along the table, so the "
                                     f"plan drags it: it cannot be lifted ({problem['fix']})")
                continue
        if problem is not None:
            plan.validity["problems"].insert(0, problem)
            plan.validity["valid"] = False
            plan.warnings.insert(0, f"{problem['cause']}; {problem['fix']}")
        elif (tight := tight_fit_warning(width, opening, inf["window"])) is not None:
            plan.warnings.append(tight)


def _hand_free_frames(extraction):
    """The frames (in order) whose object box the hand's box does not overlap."""
    for k in range(extraction.n_frames):
        ob, hb = extraction.object_boxes[k], extraction.hand_boxes[k]
        if ob is not None and (hb is None or hb[0] > ob[2] or hb[2] < ob[0] or hb[1] > ob[3] or hb[3] < ob[1]):
            yield k


def _narrowest(bundle, extraction, res, contact, gripper) -> float | None:
    """The object's narrowest horizontal section (m, :func:`studio.grasps.fit.narrowest_width`) on the grasp
    proposals' cluster ``res`` (at the window's start, the hand beside it). One wider than the opening is
    measured again on the first frame without the hand over the object, and the smaller kept: a hand merged
    into the cluster widens it, and the plan must not call an object too wide that is not."""
    from studio.grasps.fit import MEASURE_TOLERANCE_M, narrowest_width

    found = None if res is None or res.cluster is None else narrowest_width(res.cluster.points)
    if found is None or found[0] <= gripper.max_opening_m + MEASURE_TOLERANCE_M:
        return None if found is None else found[0]
    width = found[0]
    for k in _hand_free_frames(extraction):
        try:
            free = _proposals(bundle, extraction, k, contact, gripper, 1)
        except Exception:       # a failed proposal: keep the first measurement
            break
        again = None if free.cluster is None else narrowest_width(free.cluster.points)
        if again is not None:
            width = min(width, again[0])
        break
    return width


def _without_hand_pose(bundle, extraction, st: PlanSettings, user_grasps, pts, tcp, plan: Plan) -> Plan:
    """A plan whose grasp copied the demonstrator's hand and has blocking problems, planned again with the
    grasp proposals (``hand`` off); the one with fewer blocking problems is kept, and says so. A human hand
    reaches round an object from any side (a side grasp from the camera's side, away from the robot): the
    arm may not, and the object's own geometry offers other grasps."""
    poses, info, warnings = choose_grasps(bundle, extraction, st.model_copy(update={"hand": False}), user_grasps, pts)
    _seat(poses, info, pts, extraction.table_height, st)
    alt = plan_demo(extraction.trajectory_world, extraction.contact_windows, extraction.fps, extraction.table_height,
                    st, object_points=pts, tcp_poses=tcp, grasp={"windows": info}, grasp_poses=poses)
    if _blocking(alt) >= _blocking(plan):
        return plan
    alt.warnings = warnings + alt.warnings + [
        f"the demonstrator's hand pose gave a plan with {_blocking(plan)} blocking problem(s) (out of the arm's "
        "reach from its side); planned with the grasp proposals instead"]
    return alt


def _seat(poses: list, info: list[dict], object_points, table_height: float, st: PlanSettings) -> None:
    """Proposed top-down grasps (not a hinge's, not the user's) lowered so the pads straddle the object's
    mid-height (:func:`studio.grasps.depth.seat_grasp`); ``info[k]["lowered_m"]`` says by how much."""
    from studio.grasps import GripperGeometry
    from studio.grasps.depth import seat_grasp

    g = GripperGeometry.ur() if st.robot == "ur5" else GripperGeometry.panda()
    for k, (T, inf) in enumerate(zip(poses, info, strict=False)):
        if T is None or inf.get("source") != "proposal" or inf.get("hinge"):
            continue
        poses[k], lowered = seat_grasp(T, object_points, table_height, g)
        if lowered > 0:
            inf["lowered_m"] = round(lowered, 4)


HINGE_CANDIDATES = 10
#: proposals asked for a carry's grasp: the body re-ranking (:func:`studio.grasps.choice.across_body`) needs a
#: grasp through the object's axis among them; the 5 best-ranked of a 5.2 cm mug were all 1.6-4.2 cm off it
#: (a chord: it turned out of the pads), the 20 best held one 1 mm off (tuning demo 1028)
BODY_CANDIDATES = 20
HANDLE_SCORE_RATIO = 0.75


def hinge_window(path: np.ndarray, settings: RetargetSettings, object_points: np.ndarray | None = None) -> bool:
    """Whether a contact window's path (N, 3) world m turns about a hinge (see
    :func:`studio.planning.retarget.is_hinge_motion`), or, with the object's points (world m), is a level-ending turn
    about the object's top edge (:func:`studio.planning.retarget.lid_by_geometry`: a handle near its hinge), as the
    retargeting decides; unknown points are skipped."""
    from studio.planning.retarget import fit_arc, hinge_subwindow, is_hinge_motion, lid_by_geometry

    pts = path[np.all(np.isfinite(path), axis=1)]
    if len(pts) < 5 or settings.articulated == "no":
        return False
    arc = fit_arc(pts)
    return is_hinge_motion(arc, pts, settings) or (settings.articulated == "auto" and (
        hinge_subwindow(pts, settings) is not None or lid_by_geometry(arc, pts, object_points, settings)))


def handle_candidate(candidates: list) -> int:
    """Index of the grasp to turn a hinge with: among the candidates scoring at least
    ``HANDLE_SCORE_RATIO`` of the best, the highest one (a handle stands above the lid; the lid's or the
    box's edge is lower), to the centimetre, then the narrowest (a bar, not the bar and the lid's edge
    together), then the better score."""
    best = max(float(c.score) for c in candidates)
    ok = [k for k, c in enumerate(candidates) if float(c.score) >= HANDLE_SCORE_RATIO * best]

    def key(k: int) -> tuple:
        c = candidates[k]
        return (-round(float(np.asarray(c.T_world_grasp)[2, 3]), 2), round(float(c.width), 3), -float(c.score))

    return min(ok, key=key)


_PROPOSALS = Memo(16)   # newest few proposal results, by their inputs


def _proposals(bundle, extraction, frame: int, contact, gripper, top: int):
    """:func:`studio.grasps.propose_grasps` memoised on exactly its inputs (the bundle's frames and camera,
    the boxes, the contact frame and point, the gripper, ``top``): a re-plan after a grasp, robot base or
    speed edit reuses the proposals instead of recomputing them (~0.1-0.25 s)."""
    from studio.grasps import propose_grasps

    h = hashlib.sha1()
    for part in (str(getattr(bundle, "root", "")), len(bundle), np.asarray(bundle.meta.K, float).tobytes(),
                 np.asarray(bundle.meta.T_world_camera, float).tobytes(), float(bundle.meta.depth_scale), frame,
                 None if contact is None else np.asarray(contact, float).tobytes(), gripper.model_dump_json(), top,
                 json.dumps([None if b is None else [float(v) for v in b] for b in extraction.object_boxes]),
                 json.dumps([None if b is None else [float(v) for v in b] for b in extraction.hand_boxes])):
        h.update(repr(part).encode())
    key = h.hexdigest()
    hit = _PROPOSALS.get(key)
    if hit is not None:
        return hit
    res = propose_grasps(bundle, extraction.object_boxes, extraction.hand_boxes, frame, contact, gripper, top=top)
    _PROPOSALS.put(key, res)
    return res


def _hand_window(extraction, s: int, e: int):
    """The gripper pose the demonstrator's hand shows at the start of window [s, e]
    (:func:`studio.perception.handpose.gripper.window_gripper`), or None."""
    hp = getattr(extraction, "handpose", None)
    if hp is None:
        return None
    from studio.perception.handpose.gripper import window_gripper

    return window_gripper(hp.gripper, s, e)


def _agreeing_with_hand(candidates: list, R_hand: np.ndarray, max_deg: float) -> tuple[int, float] | None:
    """The best-ranked candidate grasp (they come best first) turned at most ``max_deg`` from the hand's
    rotation, with that angle (deg), or None; a parallel gripper turned half a turn about its approach axis
    is the same grasp."""
    from studio.transforms import rotation_angle

    flip = np.diag([-1.0, -1.0, 1.0])
    for k, c in enumerate(candidates):
        R = np.asarray(c.T_world_grasp, float)[:3, :3]
        ang = float(np.degrees(min(rotation_angle(R_hand, R), rotation_angle(R_hand, R @ flip))))
        if ang <= max_deg:
            return k, ang
    return None


def _hand_grasp(hand, res, settings: PlanSettings, gripper, s: int, e: int) -> tuple[np.ndarray, dict]:
    """The grasp of a window from the hand's gripper pose ``hand``: the best-ranked proposal (of ``res``)
    within ``hand_match_deg`` of its orientation (the hand rules out grasps that contradict it; the object's
    geometry ranks those that agree and gives the exact position), else the hand's own pose; with the plan's
    record of it."""
    from studio.transforms import make_T

    # a pinch's tips sit across the object: the gripper approaches opened that wide (+2 cm); in a power grasp
    # the fingers wrap past the thumb (a 2 cm aperture round a 6 cm toy), so the gripper approaches open
    pre_close = float(np.clip(1.0 - (hand.opening_m + APPROACH_CLEARANCE_M) / gripper.max_opening_m, 0.0, 0.8)) \
        if hand.grasp == "pinch" else None
    info: dict[str, Any] = {"window": [s, e], "source": "hand", "hand": {**hand.to_json(), "pre_close": pre_close},
            "pre_close": pre_close}
    if res is not None and res.candidates:
        found = _agreeing_with_hand(res.candidates, hand.R, settings.hand_match_deg)
        if found is not None:
            k, ang = found
            best = res.candidates[k]
            if pre_close is not None:   # the fingers must still pass round the object where the proposal closes
                clear = 1.0 - (float(best.width) + APPROACH_CLEARANCE_M) / gripper.max_opening_m
                pre_close = float(np.clip(min(pre_close, clear), 0.0, 0.8))
                info["pre_close"] = info["hand"]["pre_close"] = pre_close
            info.update(why=f"orientation of the demonstrator's hand ({hand.grasp} grasp); the grasp proposal "
                        f"{ang:.0f} deg from it gives the position", **best.to_json(), rank=k,
                        angle_to_hand_deg=round(ang, 1))
            return np.asarray(best.T_world_grasp, float), info
    depth = settings.hand_power_depth_m if hand.grasp != "pinch" else 0.0
    p = hand.point + depth * hand.R[:, 2]
    info["why"] = (f"pose of the demonstrator's hand ({hand.grasp} grasp; no grasp proposal within "
                   f"{settings.hand_match_deg:.0f} deg of it)")
    T = make_T(hand.R, p)
    info["T_world_grasp"] = np.round(T, 6).tolist()       # the grasp panel shows it as the grasp in use
    return T, info


def choose_grasps(bundle, extraction, settings: PlanSettings, user_grasps: dict | None = None,
                  object_points: np.ndarray | None = None) -> tuple[list[np.ndarray | None], list[dict], list[str]]:
    """Per contact window: the user's grasp (``user_grasps[str(window index)]`` = 4x4), else the grasp the
    demonstrator's hand shows (``settings.hand``, from its keypoints; not for a hinge motion, whose handle
    grasp comes from the object), else the best grasp proposal on the object's cloud near the demonstrated
    contact point, else None (the offset is used). Returns the poses, what was used and why (for the plan
    JSON), and warnings."""
    from studio.grasps import GripperGeometry

    poses: list[np.ndarray | None] = []
    info: list[dict] = []
    warnings: list[str] = []
    gripper = GripperGeometry.ur() if settings.robot == "ur5" else GripperGeometry.panda()
    for i, (s, e) in enumerate(extraction.contact_windows):
        if user_grasps and str(i) in user_grasps:
            poses.append(np.asarray(user_grasps[str(i)], float))
            info.append({"window": [s, e], "source": "user", "why": "set in the studio"})
            continue
        seg = extraction.trajectory_world[s:e + 1]
        hinge = hinge_window(seg, settings.retarget, object_points)
        hand = _hand_window(extraction, s, e) if settings.hand and extraction.tongs is None and not hinge else None
        if hand is not None and settings.grasp != "proposals":
            T, why = _hand_grasp(hand, None, settings, gripper, s, e)
            poses.append(T)
            info.append(why)
            continue
        if settings.grasp != "proposals" or extraction.tongs is not None:
            poses.append(None)
            why = "the tongs' tool-centre point" if extraction.tongs is not None else "grasp = 'offset' setting"
            info.append({"window": [s, e], "source": "offset", "why": why})
            continue
        ok = np.all(np.isfinite(seg), axis=1)
        contact = seg[int(np.argmax(ok))] if ok.any() else None
        try:
            res = _proposals(bundle, extraction, s, contact, gripper, HINGE_CANDIDATES if hinge else BODY_CANDIDATES)
        except Exception as exc:      # a failed proposal must not stop planning
            res = None
            warnings.append(f"window [{s}, {e}]: grasp proposals failed ({exc}); using the grasp offset")
        if hand is not None:
            T, why = _hand_grasp(hand, res, settings, gripper, s, e)
            poses.append(T)
            info.append(why)
        elif res is not None and res.candidates:
            body_why = None
            if hinge:
                k = handle_candidate(res.candidates)
            else:
                from studio.grasps.choice import across_body

                k, body_why = across_body(res.candidates, None if res.cluster is None else res.cluster.points,
                                          gripper.max_opening_m)
            best = res.candidates[k]
            why = ("the highest, narrowest well-ranked grasp (a handle) near the demonstrated contact of a hinge motion"
                   if hinge else body_why or "best-ranked grasp on the object's points near the demonstrated contact")
            poses.append(np.asarray(best.T_world_grasp, float))
            info.append({"window": [s, e], "source": "proposal", "why": why, **best.to_json(), "rank": k,
                         "alternatives": len(res.candidates) - 1, "hinge": bool(hinge)})
        else:
            poses.append(None)
            why = "; ".join(res.warnings) if res is not None and res.warnings else "no grasp found"
            info.append({"window": [s, e], "source": "offset", "why": f"no grasp proposal ({why})"})
            warnings.append(f"window [{s}, {e}]: no grasp proposal ({why}); using the grasp offset")
        width = None if hinge else _narrowest(bundle, extraction, res, contact, gripper)
        if width is not None:
            info[-1]["narrowest_m"] = round(width, 4)
    return poses, info, warnings
