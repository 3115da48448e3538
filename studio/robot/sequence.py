"""A whole robot plan from a sequence of end-effector segments: IK, free-space planning, timing, checks.

Segments are duck-typed like :class:`studio.planning.retarget.Segment`: ``kind`` ('free', 'approach', 'retreat',
'follow', 'dwell'), ``poses`` (K, 4, 4) ``T_world_ee`` (world, m), ``gripper`` (K,) 0 open .. 1 closed,
``speed`` (scaling in (0, 1]), optional ``times`` (K,) s (the demonstration's timing of a 'follow'),
``frames`` (K,) demonstration frames (-1 = none).

- 'free': the arm moves to the segment's last pose along a collision-free joint path
  (:func:`studio.robot.planning.plan_free`; the goal configuration is a collision-free IK solution, or
  the segment's ``q_goal`` (n,) rad when it has one, e.g. going home).
- 'approach', 'retreat', 'follow': IK along the poses (each seeded with the previous solution).
- 'dwell': the arm holds still while the gripper moves (duration: ``times[-1]`` or 0.4 s).

Each segment is timed from rest to rest (:mod:`studio.robot.timing`) with ``scale * segment.speed``; a
'follow' is never faster than the demonstration. Then the whole timed trajectory is checked for
collisions at the planner's resolution, and every waypoint for reachability, joint limits and speed
(:mod:`studio.robot.validity`). Times in s, joints in rad.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from types import SimpleNamespace

import numpy as np

from studio.robot.collision import CollisionChecker
from studio.robot.ik import FLIP_Z, _exp_R, _log_R, solve_path, solve_pose
from studio.robot.models import RobotError, RobotModel
from studio.robot.planning import DEFAULT_RESOLUTION, motion_step, plan_free
from studio.robot.timing import Trajectory, time_parameterize_full
from studio.robot.validity import LIMIT_MARGIN_RAD, check_path

DEFAULT_DWELL_S = 0.4
#: while turning with a hinge (a segment whose note names the hinge), joints closer than this (rad) to a
#: limit are moved away from it in the arm's null space (:func:`studio.robot.ik.away_from_limits`)
TURN_LIMIT_BAND_RAD = 0.35
#: the longest a whole plan may last (s): demonstrations last seconds to minutes and a follow segment lasts as
#: long as its demonstration; beyond this a time law has failed (and sampling it would take gigabytes)
MAX_PLAN_S = 3600.0
KINDS = ("free", "approach", "retreat", "follow", "dwell")


@dataclass
class SegmentPlan:
    """One planned segment: joint waypoints ``q`` (K, n) rad, its time span [t0, t1] s in the plan,
    ``waypoint_t`` (K,) s (absolute), whether it is ``ok`` and what happened."""

    kind: str
    q: np.ndarray
    t0: float
    t1: float
    waypoint_t: np.ndarray
    ok: bool
    message: str
    frames: list[int] = field(default_factory=list)


@dataclass
class RobotPlan:
    """The timed plan: ``t`` (L,) s at the step ``dt``, ``q`` (L, n) rad, ``gripper`` (L,) 0 open .. 1 closed;
    ``segments``; ``problems`` (validity dicts with an extra ``segment`` index); ``timings_ms`` per stage;
    ``flipped``: segments planned turned by pi about the approach axis."""

    t: np.ndarray
    q: np.ndarray
    gripper: np.ndarray
    segments: list[SegmentPlan]
    problems: list[dict]
    timings_ms: dict[str, float]
    flipped: list[int] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """Every segment planned and no problem found."""
        return all(s.ok for s in self.segments) and not self.problems

    @property
    def duration(self) -> float:
        """Total time (s)."""
        return float(self.t[-1]) if len(self.t) else 0.0


def _goal_configuration(model: RobotModel, checker: CollisionChecker, T: np.ndarray, q_seed: np.ndarray,
                        tries: int = 6) -> tuple[np.ndarray | None, str]:
    """A reached, collision-free IK solution for ``T`` (first from ``q_seed``, then from other starts)."""
    rng = np.random.default_rng(0)
    seeds = [q_seed, model.q_home] + [rng.uniform(model.q_min, model.q_max) for _ in range(tries)]
    last = "unreachable"
    for s in seeds:
        r = solve_pose(model, T, s, restarts=0)
        if not r.reached:
            continue
        if checker.is_valid(r.q):
            return r.q, ""
        last = "in collision: " + ", ".join(str(c) for c in checker.contacts(r.q)[:2])
    return None, last


def densify_poses(poses: np.ndarray, max_step_m: float = 0.01, max_step_rad: float = 0.05
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Poses (K', 4, 4) with straight-line poses inserted between consecutive ``poses`` (K, 4, 4) so that
    no step exceeds ``max_step_m`` (m) / ``max_step_rad`` (rad), and for each the index of the input pose
    at or before it (K',). Every input pose is kept."""
    P = np.asarray(poses, float).reshape(-1, 4, 4)
    out, src = [P[0]], [0]
    for i in range(len(P) - 1):
        a, b = P[i], P[i + 1]
        w = _log_R(a[:3, :3].T @ b[:3, :3])
        d = float(np.linalg.norm(b[:3, 3] - a[:3, 3]))
        n = max(1, int(np.ceil(max(d / max_step_m, float(np.linalg.norm(w)) / max_step_rad) - 1e-9)))
        for k in range(1, n):
            f = k / n
            T = np.eye(4)
            T[:3, :3] = a[:3, :3] @ _exp_R(f * w)
            T[:3, 3] = a[:3, 3] + f * (b[:3, 3] - a[:3, 3])
            out.append(T)
            src.append(i)
        out.append(b)
        src.append(i + 1)
    return np.stack(out), np.array(src)


def _copy(seg: object, **changes: object) -> SimpleNamespace:
    d = {k: getattr(seg, k, None) for k in ("kind", "poses", "gripper", "speed", "times", "frames", "q_goal",
                                             "checker", "note")}
    d.update(changes)
    return SimpleNamespace(**d)


def _choose_flips(model: RobotModel, segments: list[SimpleNamespace], q_start: np.ndarray) -> list[int]:
    """Turn every skill (the segments between free motions, and the free motion leading to it) by pi about
    the gripper's approach axis when that reaches more waypoints or keeps the arm farther from its limits
    (judged on at most 40 of its poses). Returns the indices of the flipped segments."""
    groups: list[list[int]] = []
    cur: list[int] = []
    for i, sg in enumerate(segments):
        if sg.kind == "free":
            if cur:
                groups.append(cur)
            cur = [i] if sg.q_goal is None else []
        else:
            cur.append(i)
    if cur:
        groups.append(cur)
    flipped: list[int] = []
    for g in groups:
        ik_idx = [i for i in g if segments[i].kind in ("approach", "retreat", "follow")]
        if not ik_idx:
            continue
        poses = np.concatenate([np.asarray(segments[i].poses, float).reshape(-1, 4, 4) for i in ik_idx])
        poses = poses[np.unique(np.linspace(0, len(poses) - 1, min(len(poses), 40)).round().astype(int))]

        def score(P: np.ndarray) -> tuple[int, float]:
            first = solve_pose(model, P[0], q_start)
            ik = solve_path(model, P, first.q)
            return int((~ik.reached).sum()), float(ik.limit_margin_rad.min())

        s0 = score(poses)
        if s0[0] == 0 and s0[1] >= LIMIT_MARGIN_RAD:
            continue
        s1 = score(poses @ FLIP_Z)
        if (s1[0], -s1[1]) < (s0[0], -s0[1]):
            for i in g:
                segments[i].poses = np.asarray(segments[i].poses, float) @ FLIP_Z
                flipped.append(i)
    return flipped


def plan_sequence(model: RobotModel, segments: Sequence[object], checker: CollisionChecker,
                  q_start: np.ndarray | None = None, scale: float = 1.0, dt: float = 0.01,
                  planner: str = "RRTConnect", timeout_s: float = 1.0,
                  resolution: float = DEFAULT_RESOLUTION, symmetric_gripper: bool = True,
                  max_step_m: float = 0.01, max_step_rad: float = 0.05) -> RobotPlan:
    """Plan ``segments`` (see the module docstring) for ``model`` among the checker's obstacles.

    ``q_start`` (n,) rad defaults to ``model.q_home``; ``scale`` in (0, 1] scales every speed limit;
    ``dt`` (s): the step of the returned trajectory. Consecutive poses of IK segments further apart than
    ``max_step_m`` / ``max_step_rad`` are joined by straight lines (linear position, geodesic rotation)
    before the IK. ``symmetric_gripper`` (models with a gripper): a
    skill whose IK misses waypoints or runs within 0.05 rad of a joint limit is retried turned by pi about
    the approach axis (the same grasp for a parallel gripper), and the better one is kept
    (``RobotPlan.flipped`` lists those segments). Planning never raises for an unreachable or blocked
    segment: it is marked not ok, reported in ``problems``, and the next segment starts where it should
    have ended.
    """
    if not 0 < scale <= 1:
        raise RobotError(f"the speed scaling must be in (0, 1], got {scale}")
    segments = [_copy(sg) for sg in segments]
    t_flip = time.perf_counter()
    flipped = _choose_flips(model, segments, np.asarray(model.q_home if q_start is None else q_start, float)) \
        if symmetric_gripper and model.gripper.joints else []
    t_flip = (time.perf_counter() - t_flip) * 1e3
    tm: dict[str, float] = {"flip": t_flip, "ik": 0.0, "free": 0.0, "timing": 0.0, "check": 0.0}
    q_cur = np.asarray(model.q_home if q_start is None else q_start, float)
    plans: list[SegmentPlan] = []
    trajs: list[Trajectory | float] = []  # a Trajectory, or a dwell duration
    grips: list[np.ndarray] = []
    problems: list[dict] = []
    targets: list[np.ndarray | None] = []
    srcs: dict[int, np.ndarray] = {}  # plan index -> input pose of each densified waypoint
    given_frames: dict[int, list[int]] = {}
    t_now = 0.0
    for si, seg in enumerate(segments):
        kind = str(getattr(seg, "kind"))
        if kind not in KINDS:
            raise RobotError(f"segment {si}: unknown kind {kind!r}; use one of {', '.join(KINDS)}")
        poses = np.asarray(getattr(seg, "poses"), float).reshape(-1, 4, 4)
        if not len(poses):
            raise RobotError(f"segment {si} ({kind}) has no pose")
        grip = np.asarray(getattr(seg, "gripper", np.zeros(len(poses))), float).reshape(-1)
        speed = float(getattr(seg, "speed", 1.0) or 1.0)
        frames = [int(f) for f in (getattr(seg, "frames", None) or [-1] * len(poses))]
        seg_times = getattr(seg, "times", None)
        s_scale = min(1.0, max(1e-3, scale * speed))
        ok, msg = True, ""
        t0 = time.perf_counter()
        if kind == "dwell":
            dur = float(seg_times[-1]) if seg_times is not None and len(seg_times) else DEFAULT_DWELL_S
            path = q_cur[None]
            trajs.append(max(dur, 0.0))
            # the gripper moves from where the previous segment left it to the dwell's value
            g_end = float(grip[-1]) if len(grip) else 0.0
            g_start = float(grips[-1][-1]) if grips else g_end
            grips.append(np.array([g_start, g_end]))
            targets.append(None)
            plans.append(SegmentPlan(kind, path, t_now, t_now + dur, np.array([t_now]), True, "dwell", frames[:1]))
            t_now += dur
            continue
        if kind == "free":
            own = getattr(seg, "checker", None) or checker     # a segment may bring its own obstacles
            if own is not checker and not own.is_valid(q_cur):   # ... unless it starts inside them
                own = checker
                seg.checker = None
            q_fixed = getattr(seg, "q_goal", None)
            if q_fixed is not None:
                q_goal = np.asarray(q_fixed, float)
                why = "" if own.is_valid(q_goal) else "in collision: " + ", ".join(
                    str(c) for c in own.contacts(q_goal)[:2])
                q_goal = q_goal if not why else None
            else:
                q_goal, why = _goal_configuration(model, own, poses[-1], q_cur)
            tm["ik"] += (time.perf_counter() - t0) * 1e3
            t0 = time.perf_counter()
            if q_goal is None:
                ok, msg = False, f"the free motion's goal pose is {why}"
                path = q_cur[None]
                q_goal = np.asarray(q_fixed, float) if q_fixed is not None else solve_pose(model, poses[-1], q_cur).q
                problems.append({"frame": frames[-1] if frames[-1] >= 0 else None, "index": len(poses) - 1,
                                 "last_index": len(poses) - 1, "kind": "unreachable" if why == "unreachable"
                                 else "collision", "cause": f"segment {si} ({kind}): goal pose {why}",
                                 "fix": "move the grasp towards the robot, raise the pre-grasp or move T_world_robot",
                                 "segment": si})
                path = np.stack([q_cur, q_goal])
            else:
                r = plan_free(model, q_cur, q_goal, checker=own, planner=planner, timeout_s=timeout_s,
                              resolution=resolution)
                ok, msg = r.ok, r.message
                path = r.path if r.ok else np.stack([q_cur, q_goal])
                if not r.ok:
                    problems.append({"frame": None, "index": 0, "last_index": 0, "kind": "collision",
                                     "cause": f"segment {si} (free): {r.message}", "fix": "remove or move the "
                                     "obstacle, raise the pre-grasp, or raise the planning timeout",
                                     "segment": si})
            tm["free"] += (time.perf_counter() - t0) * 1e3
            targets.append(None)
            seg_frames = [frames[-1]] * len(path)
            g = np.full(len(path), grip[-1] if len(grip) else 0.0)
        else:
            # straight lines between the given poses (a 2-pose approach descends straight onto the object)
            dposes, src = densify_poses(poses, max_step_m, max_step_rad)
            turning = kind in ("follow", "retreat") and "hinge" in str(getattr(seg, "note", "") or "")
            ik = solve_path(model, dposes, q_cur, avoid_limits_rad=TURN_LIMIT_BAND_RAD if turning else 0.0)
            tm["ik"] += (time.perf_counter() - t0) * 1e3
            path = ik.q
            ok = ik.ok
            given = np.r_[0, np.flatnonzero(np.diff(src)) + 1]  # where the input poses are
            msg = f"{kind}: {int(ik.reached[given].sum())}/{len(poses)} waypoints reached"
            targets.append(dposes)
            srcs[len(plans)] = src
            given_frames[len(plans)] = frames
            seg_frames = [frames[i] if i < len(frames) else -1 for i in src]
            g0 = grip if len(grip) == len(poses) else np.full(len(poses), grip[-1] if len(grip) else 0.0)
            g = g0[src]
            # IK path starts at the previous configuration: prepend it so timing starts there
            if np.linalg.norm(path[0] - q_cur) > 1e-6:
                path = np.vstack([q_cur[None], path])
                g = np.concatenate([g[:1], g])
                seg_frames = [seg_frames[0]] + list(seg_frames)
        t0 = time.perf_counter()
        tr = time_parameterize_full(path, model.v_max, model.a_max, s_scale)
        if kind == "follow" and seg_times is not None and len(seg_times) > 1:
            demo = float(seg_times[-1] - seg_times[0])
            if demo > tr.duration:
                tr = tr.stretched(demo / max(tr.duration, 1e-9))
        tm["timing"] += (time.perf_counter() - t0) * 1e3
        trajs.append(tr)
        grips.append(g)
        plans.append(SegmentPlan(kind, path, t_now, t_now + tr.duration, tr.waypoint_t + t_now, ok, msg,
                                 list(seg_frames)))
        t_now += tr.duration
        q_cur = path[-1]

    if t_now > MAX_PLAN_S:   # checked before sampling: at dt = 20 ms an hour is 180,000 states already
        longest = int(np.argmax([p.t1 - p.t0 for p in plans]))
        raise RobotError(f"the planned motion would last {t_now:.0f} s (segment {longest}, {plans[longest].kind}: "
                         f"{plans[longest].t1 - plans[longest].t0:.0f} s), beyond the {MAX_PLAN_S:.0f} s a plan may "
                         "take; raise the speed setting if it is very low, else this is a timing fault on this path: "
                         "keep the bundle and report it")

    # one trajectory on a uniform time grid (the end time appended)
    t0 = time.perf_counter()
    t_out = np.arange(0.0, t_now, dt) if t_now > 0 else np.zeros(1)
    if t_now - t_out[-1] > 1e-9:
        t_out = np.append(t_out, t_now)
    q_out = np.zeros((len(t_out), model.n_arm))
    g_out = np.zeros(len(t_out))
    starts = np.array([p.t0 for p in plans]) if plans else np.zeros(1)
    which = np.clip(np.searchsorted(starts, t_out, side="right") - 1, 0, max(len(plans) - 1, 0))
    if not plans:
        q_out[:] = q_cur
    for i, (p, tr, g) in enumerate(zip(plans, trajs, grips)):
        sel = which == i
        if not sel.any():
            continue
        tl = t_out[sel] - p.t0
        if isinstance(tr, Trajectory):
            q_out[sel] = tr.at(tl)[0]
            wt = p.waypoint_t - p.t0
            g_out[sel] = np.interp(tl, wt, g[: len(wt)]) if len(g) >= len(wt) else g[-1]
        else:
            q_out[sel] = p.q[0]
            g_out[sel] = np.interp(tl, [0.0, max(tr, 1e-9)], [g[0], g[-1]])
    tm["timing"] += (time.perf_counter() - t0) * 1e3

    # checks: waypoints (IK segments), then the timed trajectory between them
    t0 = time.perf_counter()
    for si, (p, tgt) in enumerate(zip(plans, targets)):
        if tgt is None or p.kind == "dwell":
            continue
        off = len(p.q) - len(tgt)  # the prepended start configuration
        rep = check_path(model, tgt, p.q[off:], checker, times=p.waypoint_t[off:], frames=p.frames[off:],
                         speed_scale=scale)
        src = srcs.get(si)
        for pr in rep.problems:
            pr["segment"] = si
            if src is not None:  # waypoint indices of the segment as given (an inserted pose: the next one)
                i0 = int(src[pr["index"]]) + int(pr["index"] > 0 and src[pr["index"]] == src[pr["index"] - 1])
                pr["index"] = min(i0, int(src[-1]))
                pr["last_index"] = max(int(src[pr["last_index"]]), pr["index"])
                fr = given_frames[si]
                pr["frame"] = fr[pr["index"]] if pr["index"] < len(fr) and fr[pr["index"]] >= 0 else None
            problems.append(pr)
    step = motion_step(model, resolution)
    reported = {(pr["segment"], pr["index"]) for pr in problems if pr["kind"] == "collision"}
    for si, p in enumerate(plans):
        if p.kind == "dwell" or not p.ok:
            continue
        sel = (t_out >= p.t0 - 1e-9) & (t_out <= p.t1 + 1e-9)
        qs, ts = q_out[sel], t_out[sel]
        own = (getattr(segments[si], "checker", None) or checker) if p.kind == "free" else checker
        bad = _first_collision(own, qs, step)
        if bad is not None:
            k = int(np.argmin(np.abs(p.waypoint_t - ts[bad])))
            if (si, k) in reported:
                continue
            cs = ", ".join(f"{c.a}/{c.b}" for c in own.contacts(qs[bad])[:3])
            fr = p.frames[k] if k < len(p.frames) and p.frames[k] >= 0 else None
            problems.append({"frame": fr, "index": k, "last_index": k, "kind": "collision",
                             "cause": f"segment {si} ({p.kind}) at t = {ts[bad]:.2f} s: {cs} in contact between "
                             "waypoints", "fix": "raise the pre-grasp or move the waypoint away from the obstacle",
                             "segment": si})
    tm["check"] += (time.perf_counter() - t0) * 1e3
    return RobotPlan(t=t_out, q=q_out, gripper=g_out, segments=plans, problems=problems, timings_ms=tm,
                     flipped=flipped)


def _first_collision(checker: CollisionChecker, qs: np.ndarray, step: float) -> int | None:
    """Index of the first sample of ``qs`` (L, n) at or before which the motion collides (None if free).

    Between samples further apart than ``step`` rad, intermediate states are checked too."""
    if not len(qs):
        return None
    m = checker.model
    if not ((qs >= m.q_min - 1e-9).all() and (qs <= m.q_max + 1e-9).all()):
        bad = np.flatnonzero(((qs < m.q_min - 1e-9) | (qs > m.q_max + 1e-9)).any(axis=1))
        return int(bad[0])
    n_sub = np.maximum(1, np.ceil(np.linalg.norm(np.diff(qs, axis=0), axis=1) / step).astype(int))
    is_free = checker.is_free
    if not is_free(qs[0]):
        return 0
    for i in range(1, len(qs)):
        n = int(n_sub[i - 1])
        if n == 1:
            if not is_free(qs[i]):
                return i
            continue
        for f in np.arange(1, n + 1) / n:
            if not is_free(qs[i - 1] + (qs[i] - qs[i - 1]) * f):
                return i
    return None
