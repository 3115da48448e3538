"""Where the robot's base stands when the user has not placed it: a search over the table's edges.

Candidates are base poses on the table top, ``inset_m`` inside the edges the robot can stand at
(``edges``; the synthetic scenes' camera is at -y, so +y, -x and +x, where the demonstrator stood), spaced
``step_m`` along each edge, facing the demonstrated path (yaw turned to its centroid) and facing
square to the edge. Each is scored on the end-effector poses of the WHOLE retargeted plan (pre-grasps,
approaches, the followed path including a hinge turn, withdrawals; at most ``max_poses`` of them), each
skill solved as one IK path (seeded along it, as the planner does) and its pi-flipped twin (the same
grasp for a parallel gripper), the better kept:

- ``failures``: poses not reached or in collision (self, table, obstacles);
- ``manipulability``: the smallest Yoshikawa index along the path (far from singularities);
- ``limit_margin_rad``: the smallest distance of any joint to its limit along the path.

The best candidate has the fewest failures, then the highest ``quality`` (the two margins, each
normalised by a reference value and capped at 1, averaged). The default base (measured good on the
common scenes, see :func:`studio.robot.models.default_T_world_robot`) is kept unless a candidate has fewer
failures or is better by more than ``keep_default_margin`` in quality. A user's base is never searched.

Frames: world z up, metres; yaw in degrees about world z (as ``PlanSettings.base_xy_yaw``).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.memo import Memo
from studio.robot.models import RobotModel
from studio.transforms import make_T, rot_z

#: height (m) of the Panda's shoulder (joint 2) above its base; reach is measured from there
SHOULDER_HEIGHT_M = 0.333

#: IK convergence while scoring (m, rad): well inside the reach thresholds (2 mm, 0.02 rad)
SCORE_TOL_POS_M, SCORE_TOL_ROT_RAD = 5e-4, 5e-3

Edge = Literal["+x", "-x", "+y", "-y"]


class BaseSearchSettings(BaseModel):
    """The base placement search (used only when ``PlanSettings.base_xy_yaw`` is None)."""

    model_config = ConfigDict(extra="forbid")
    enabled: bool = Field(True, description="search the base over the table's edges; False = the fixed default")
    edges: list[Edge] = Field(["+y", "-x", "+x"], min_length=1, description="table edges the robot can stand "
                              "at (world axes; the synthetic camera stands at -y; the demonstrator's side, +x, is "
                              "free once the demonstration is recorded)")
    table_center_xy: list[float] = Field([0.0, 0.0], min_length=2, max_length=2, description="table centre (m)")
    table_size_xy: list[float] = Field([1.4, 0.9], min_length=2, max_length=2, description="table size (m)")
    inset_m: float = Field(0.05, ge=0.0, le=0.5, description="base centre this far inside the table's edge")
    step_m: float = Field(0.15, gt=0.02, le=1.0, description="spacing of candidates along an edge")
    reach_m: float = Field(0.75, gt=0.1, le=3.0, description="candidates only within this distance (m, in the "
                           "table plane) of the path's centroid")
    min_clearance_m: float = Field(0.15, ge=0.0, le=1.0, description="a base at least this far (m, in the table "
                                   "plane) from every object point and path pose")
    arm_reach_m: float = Field(0.855, gt=0.1, le=3.0, description="a pose farther than this from the shoulder "
                               "(Panda: 0.855 m) counts as unreachable without IK")
    coarse_poses: int = Field(10, ge=4, le=100, description="poses per candidate in the first, coarse round")
    finalists: int = Field(4, ge=1, le=50, description="candidates scored again on max_poses poses")
    max_poses: int = Field(28, ge=4, le=400, description="end-effector poses scored per candidate")
    manipulability_ref: float = Field(0.06, gt=0.0, description="Yoshikawa index counted as fully manipulable")
    margin_ref_rad: float = Field(0.35, gt=0.0, description="joint-limit margin (rad) counted as fully safe")
    keep_default_margin: float = Field(0.15, ge=0.0, le=1.0, description="the default base is kept when no "
                                       "candidate has fewer failures or a quality better by more than this")
    replan_candidates: int = Field(2, ge=0, le=10, description="when the chosen base's plan has problems, plan "
                                   "from this many runner-ups too (the one with the fewest problems is kept)")


@dataclass
class Candidate:
    """A scored base: ``xy_yaw`` [x m, y m, yaw deg], where it came from, and its scores."""

    xy_yaw: list[float]
    origin: str
    failures: int = 0
    poses: int = 0
    manipulability: float = 0.0
    limit_margin_rad: float = 0.0
    quality: float = 0.0

    def T(self, table_height: float) -> np.ndarray:
        """``T_world_robot`` (4x4) of this base on the table top."""
        x, y, yaw = self.xy_yaw
        return make_T(rot_z(math.radians(yaw)), [x, y, table_height])

    def to_json(self) -> dict:
        return {"base_xy_yaw": [round(v, 3) for v in self.xy_yaw], "origin": self.origin,
                "failures": self.failures, "poses": self.poses, "manipulability": round(self.manipulability, 4),
                "limit_margin_rad": round(self.limit_margin_rad, 3), "quality": round(self.quality, 3)}


def base_xy_yaw(T_world_robot: np.ndarray) -> list[float]:
    """[x m, y m, yaw deg] of a base pose (4x4)."""
    T = np.asarray(T_world_robot, float)
    return [float(T[0, 3]), float(T[1, 3]), math.degrees(math.atan2(T[1, 0], T[0, 0]))]


_NORMALS = {"+x": (1.0, 0.0), "-x": (-1.0, 0.0), "+y": (0.0, 1.0), "-y": (0.0, -1.0)}


def candidate_bases(centroid_xy: np.ndarray, keep_out_xy: np.ndarray, st: BaseSearchSettings) -> list[Candidate]:
    """Base candidates along ``st.edges`` within ``st.reach_m`` of ``centroid_xy`` (2,) and at least
    ``st.min_clearance_m`` from every point of ``keep_out_xy`` (K, 2) (world, m)."""
    c = np.asarray(st.table_center_xy, float)
    half = np.asarray(st.table_size_xy, float) / 2
    out: list[Candidate] = []
    for edge in st.edges:
        n = np.array(_NORMALS[edge])
        axis = 0 if n[0] else 1          # the coordinate fixed along this edge
        along = 1 - axis
        fixed = c[axis] + n[axis] * (half[axis] - st.inset_m)
        lo, hi = c[along] - half[along] + st.inset_m, c[along] + half[along] - st.inset_m
        for v in np.arange(lo, hi + 1e-9, st.step_m):
            p = np.zeros(2)
            p[axis], p[along] = fixed, v
            d = np.asarray(centroid_xy, float) - p
            if np.linalg.norm(d) > st.reach_m or np.linalg.norm(d) < 1e-6:
                continue
            if len(keep_out_xy) and np.min(np.linalg.norm(keep_out_xy - p, axis=1)) < st.min_clearance_m:
                continue
            square = math.degrees(math.atan2(-n[1], -n[0]))
            aimed = math.degrees(math.atan2(d[1], d[0]))
            out.append(Candidate([float(p[0]), float(p[1]), square], f"edge {edge}, square"))
            if abs((aimed - square + 180) % 360 - 180) > 5:
                out.append(Candidate([float(p[0]), float(p[1]), aimed], f"edge {edge}, aimed at the path"))
    return out


def segments_of(skills: list[np.ndarray]) -> list:
    """:func:`_skill_poses`' input made of its output (to subsample the poses again)."""
    from types import SimpleNamespace

    return [SimpleNamespace(kind="follow", poses=P, skill=k) for k, P in enumerate(skills)]


def _skill_poses(segments, max_poses: int) -> list[np.ndarray]:
    """Per skill, its IK poses (K, 4, 4) in order (pre-grasp, approach, follow, withdrawal), subsampled so
    that all skills together hold at most ``max_poses``."""
    by_skill: dict[int, list[np.ndarray]] = {}
    for sg in segments:
        if sg.kind == "dwell":
            continue
        by_skill.setdefault(int(getattr(sg, "skill", 0)), []).append(np.asarray(sg.poses, float).reshape(-1, 4, 4))
    skills = [np.concatenate(v) for _, v in sorted(by_skill.items())]
    total = sum(len(p) for p in skills)
    out = []
    for P in skills:
        k = max(4, int(round(max_poses * len(P) / max(total, 1))))
        idx = np.unique(np.linspace(0, len(P) - 1, min(k, len(P))).round().astype(int))
        out.append(P[idx])
    return out


def score_base(model: RobotModel, cand: Candidate, skills: list[np.ndarray], table_height: float,
               obstacles: list | None, st: BaseSearchSettings) -> Candidate:
    """Fill ``cand``'s scores (see the module docstring) for ``model`` placed at it."""
    from studio.robot.collision import make_checker
    from studio.robot.ik import FLIP_Z, manipulability, solve_path, solve_pose

    m = model.with_base(cand.T(table_height))
    checker = None
    fails, n, manip, margin = 0, 0, np.inf, np.inf
    shoulder = m.T_world_robot[:3, :3] @ np.array([0.0, 0.0, SHOULDER_HEIGHT_M]) + m.T_world_robot[:3, 3]
    for P in skills:
        n += len(P)
        far = np.linalg.norm(P[:, :3, 3] - shoulder, axis=1) > st.arm_reach_m
        if far.any():               # out of the arm's reach: no IK needed to know it fails
            fails += int(far.sum())
            margin = min(margin, -1.0)
            continue
        checker = checker or make_checker(m, obstacles or [], table_height=table_height)
        best = None
        for flip in (False, True):
            Q = P @ FLIP_Z if flip else P
            first = solve_pose(m, Q[0], m.q_home, restarts=2)
            ik = solve_path(m, Q, first.q, restart_first=False)
            bad = ~ik.reached
            ok_idx = np.flatnonzero(~bad)
            bad[ok_idx] = [not checker.is_valid(ik.q[i]) for i in ok_idx]
            f = int(bad.sum())
            mg = float(ik.limit_margin_rad[~bad].min()) if (~bad).any() else -1.0
            if best is None or (f, -mg) < (best[0], -best[1]):
                best = (f, mg, ik.q[~bad])
            if f == 0 and mg >= st.margin_ref_rad:
                break               # good enough: the flipped twin cannot score better on failures or margin
        f, mg, q_ok = best
        fails += f
        margin = min(margin, mg)
        for q in q_ok[:: max(1, len(q_ok) // 6)]:
            manip = min(manip, manipulability(m, q))
    cand.failures, cand.poses = fails, n
    cand.manipulability = 0.0 if not np.isfinite(manip) else manip
    cand.limit_margin_rad = -1.0 if not np.isfinite(margin) else margin
    cand.quality = 0.5 * min(1.0, cand.manipulability / st.manipulability_ref) + \
        0.5 * float(np.clip(cand.limit_margin_rad / st.margin_ref_rad, 0.0, 1.0))
    return cand


@dataclass
class Placement:
    """The search's outcome: candidates best first (``ranked[0]`` is the chosen one) and why."""

    ranked: list[Candidate]
    why: str

    @property
    def chosen(self) -> Candidate:
        return self.ranked[0]

    def to_json(self, runner_ups: int = 3) -> dict:
        return {"chosen": self.chosen.to_json(), "why": self.why, "searched": len(self.ranked),
                "runner_ups": [c.to_json() for c in self.ranked[1:1 + runner_ups]]}


def search_base(model: RobotModel, segments, table_height: float, default_T: np.ndarray,
                settings: BaseSearchSettings | None = None, object_points: np.ndarray | None = None,
                obstacles: list | None = None, extra: list[Candidate] | None = None) -> Placement:
    """Score the default base ``default_T`` (4x4), the ``extra`` candidates and every
    :func:`candidate_bases` candidate on the retargeted ``segments`` (``studio.planning.retarget.Segment``-like)
    and rank them (see the module docstring)."""
    st = settings or BaseSearchSettings()
    skills = _skill_poses(segments, st.max_poses)
    key = _key(model, skills, table_height, default_T, st, object_points, obstacles, extra)
    hit = _MEMO.get(key)
    if hit is not None:
        return hit
    out = _search(model, skills, table_height, default_T, st, object_points, obstacles, extra)
    _MEMO.put(key, out)
    return out


_MEMO = Memo(16)


def _key(model, skills, table_height, default_T, st, object_points, obstacles, extra) -> str:
    h = hashlib.sha1()
    for part in (model.name, str(model.urdf_path), model.ee_frame, float(table_height), st.model_dump_json(),
                 json.dumps(obstacles or [], default=str), [c.xy_yaw for c in extra or []]):
        h.update(repr(part).encode())
    for a in (*skills, np.asarray(default_T, float),
              np.zeros(0) if object_points is None else np.asarray(object_points, float)):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    return h.hexdigest()


def _search(model, skills, table_height, default_T, st, object_points, obstacles, extra) -> Placement:
    default = Candidate(base_xy_yaw(default_T), "default")
    if not skills:
        return Placement([default], "nothing to reach: the default base")
    pts = np.concatenate([P[:, :3, 3] for P in skills])
    keep = pts[:, :2]
    if object_points is not None and len(object_points):
        op = np.asarray(object_points, float).reshape(-1, 3)
        keep = np.vstack([keep, op[:: max(1, len(op) // 200), :2]])
    cands = [default] + list(extra or []) + candidate_bases(pts[:, :2].mean(axis=0), keep, st)
    from studio.robot.ik import ik_solver

    solver = ik_solver(model)
    tol = solver.tol_pos_m, solver.tol_rot_rad
    # scoring needs "reached" (2 mm / 0.02 rad), not the planner's 20 um: 4x looser stops the loop earlier
    solver.tol_pos_m, solver.tol_rot_rad = SCORE_TOL_POS_M, SCORE_TOL_ROT_RAD
    try:        # coarse on a few poses, then the finalists (and the default) on all of them
        coarse = _skill_poses(segments_of(skills), st.coarse_poses)
        for c in cands:
            score_base(model, c, coarse, table_height, obstacles, st)
        finalists = sorted(cands, key=lambda c: (c.failures, -c.quality))[:st.finalists]
        for c in {id(c): c for c in [default, *finalists]}.values():
            score_base(model, c, skills, table_height, obstacles, st)
        rest = [c for c in cands if c is not default and c not in finalists]
        for c in rest:                  # only scored coarsely: ranked after the finalists
            c.origin += " (coarse)"
    finally:
        solver.tol_pos_m, solver.tol_rot_rad = tol
    full = [c for c in cands if not c.origin.endswith("(coarse)")]
    ranked = sorted(full, key=lambda c: (c.failures, -c.quality)) + \
        sorted([c for c in cands if c.origin.endswith("(coarse)")], key=lambda c: (c.failures, -c.quality))
    best = ranked[0]
    if best is not default and default.failures <= best.failures \
            and default.quality >= best.quality - st.keep_default_margin:
        ranked.remove(default)
        ranked.insert(0, default)
        why = (f"the default base reaches all it must as well as the best candidate ({best.origin}: "
               f"{best.failures} failures, quality {best.quality:.2f} vs {default.quality:.2f})"
               if default.failures == 0 else f"no candidate does better than the default ({default.failures} "
               f"of {default.poses} poses unreachable or colliding)")
    elif best is default:
        why = f"the default base scores best ({default.failures} of {default.poses} poses failing, quality {default.quality:.2f})"
    else:
        why = (f"{best.origin}: {best.failures} of {best.poses} poses failing (the default: {default.failures}), "
               f"manipulability {best.manipulability:.3f} (default {default.manipulability:.3f}), joint-limit "
               f"margin {best.limit_margin_rad:.2f} rad (default {default.limit_margin_rad:.2f})")
    return Placement(ranked, why)
