"""Per-waypoint validity of a robot path: reachability, joint-limit margin, collisions, speed.

Inputs: end-effector targets ``T_world_ee`` (N, 4, 4, world, m) and the joint path ``q`` (N, n_arm) rad
that should reach them (e.g. :func:`studio.robot.ik.solve_path`), optionally the times (N,) s at which
they are reached and the demonstration frame of each waypoint. Every problem is a dict
``{"frame", "index", "last_index", "kind", "cause", "fix"}``: ``kind`` is one of ``unreachable``,
``joint_limit``, ``collision``, ``speed``; consecutive waypoints with the same problem are merged
(``index`` .. ``last_index``); ``fix`` says what to change, measured where possible (e.g. how far to move
the grasp towards the robot before the IK reaches it).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from studio.robot.collision import CollisionChecker
from studio.robot.ik import REACH_POS_M, REACH_ROT_RAD, ik_solver, pose_error, solve_pose
from studio.robot.models import RobotModel
from studio.transforms import invert

#: a joint closer than this to its limit (rad) is reported
LIMIT_MARGIN_RAD = 0.05


@dataclass
class ValidityReport:
    """Per waypoint (N,): ``reachable``, ``pos_err_m``, ``rot_err_rad``, ``limit_margin_rad``,
    ``colliding`` (names of what touches, '' if free), ``speed_ratio`` (max_j |qdot_j| / v_max_j, 0 without
    times); ``problems``: list of dicts (see the module docstring)."""

    reachable: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    limit_margin_rad: np.ndarray
    colliding: list[str]
    speed_ratio: np.ndarray
    problems: list[dict] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        """No problem at all."""
        return not self.problems


def _runs(mask: np.ndarray, keys: list[str] | None = None) -> list[tuple[int, int]]:
    """Inclusive index ranges where ``mask`` holds (and ``keys`` stays the same)."""
    out: list[tuple[int, int]] = []
    i, n = 0, len(mask)
    while i < n:
        if not mask[i]:
            i += 1
            continue
        j = i
        while j + 1 < n and mask[j + 1] and (keys is None or keys[j + 1] == keys[i]):
            j += 1
        out.append((i, j))
        i = j + 1
    return out


def _reach_fix(model: RobotModel, T: np.ndarray, q_seed: np.ndarray) -> str:
    """What change of the target ``T_world_ee`` makes it reachable (measured with the IK)."""
    T_wr = model.T_world_robot
    base = T_wr[:3, 3]
    p = T[:3, 3]
    horiz = np.array([base[0] - p[0], base[1] - p[1], 0.0])
    dist = float(np.linalg.norm(horiz))
    towards = horiz / max(dist, 1e-9)
    for cm in range(1, 31):
        for sign, word in ((1.0, "towards"), (-1.0, "away from")):
            T2 = T.copy()
            T2[:3, 3] = p + sign * towards * cm / 100.0
            if solve_pose(model, T2, q_seed, restarts=2).reached:
                return (f"move the grasp {cm} cm {word} the robot (or move T_world_robot {cm} cm "
                        f"{'towards' if sign > 0 else 'away from'} it)")
    for cm in (2, 5, 10):
        T2 = T.copy()
        T2[2, 3] += cm / 100.0
        if solve_pose(model, T2, q_seed, restarts=2).reached:
            return f"raise the waypoint {cm} cm (or raise the pre-grasp)"
    return (f"the target is {dist:.2f} m from the robot base: move T_world_robot closer to the workspace, "
            "or change the gripper orientation")


def _lift_fix(checker: CollisionChecker, model: RobotModel, T: np.ndarray, q: np.ndarray) -> str | None:
    """How far up the waypoint must go to be free (IK from ``q``), or None if 10 cm do not help."""
    for cm in (1, 2, 3, 5, 8, 10):
        T2 = T.copy()
        T2[2, 3] += cm / 100.0
        r = solve_pose(model, T2, q, restarts=0)
        if r.reached and checker.is_valid(r.q):
            return f"raise the waypoint {cm} cm (or raise the pre-grasp)"
    return None


def check_path(model: RobotModel, T_world_ee: np.ndarray | None, q: np.ndarray, checker: CollisionChecker | None = None,
               times: np.ndarray | None = None, frames: list[int] | np.ndarray | None = None,
               speed_scale: float = 1.0, diagnose: bool = True, max_diagnosed: int = 6) -> ValidityReport:
    """The :class:`ValidityReport` of joint path ``q`` (N, n_arm) rad for targets ``T_world_ee`` (N, 4, 4).

    ``T_world_ee`` None: reachability is not checked (a free-space path). ``checker``: collisions (none
    checked without it). ``times`` (N,) s: speeds by finite differences, compared with ``v_max``
    (``speed_scale`` is the scaling the path was timed with, used to word the fix). ``frames``: the
    demonstration frame of each waypoint (-1 = none). ``diagnose``: measure fixes (a few IK solves per
    problem run, for at most ``max_diagnosed`` runs; the others get a generic fix).
    """
    Q = np.atleast_2d(np.asarray(q, float))
    N = len(Q)
    fr = None if frames is None else [int(f) for f in frames]

    def frame_of(i: int) -> int | None:
        return None if fr is None or i >= len(fr) or fr[i] < 0 else fr[i]

    pe, re = np.zeros(N), np.zeros(N)
    reach = np.ones(N, bool)
    Ts = None
    if T_world_ee is not None:
        Ts = np.asarray(T_world_ee, float).reshape(N, 4, 4)
        s = ik_solver(model)
        T_rw = invert(model.T_world_robot)
        for i in range(N):
            pe[i], re[i] = pose_error(s.fk(Q[i]), T_rw @ Ts[i])
        reach = (pe < REACH_POS_M) & (re < REACH_ROT_RAD)
    margins = np.minimum(Q - model.q_min, model.q_max - Q)
    margin = margins.min(axis=1)
    worst_joint = margins.argmin(axis=1)
    colliding = [""] * N
    self_only = [False] * N
    if checker is not None:
        for i in range(N):
            if not checker.is_valid(Q[i]):
                cs = checker.contacts(Q[i])
                colliding[i] = ", ".join(f"{c.a}/{c.b}" for c in cs[:3]) or "joint limits"
                self_only[i] = bool(cs) and all(c.self_collision for c in cs)
    speed = np.zeros(N)
    if times is not None and N > 1:
        t = np.asarray(times, float)
        dt = np.maximum(np.diff(t), 1e-9)
        v = np.abs(np.diff(Q, axis=0)) / dt[:, None] / model.v_max[None]
        r = v.max(axis=1)
        # a step into or out of an unreached waypoint says nothing about speed (that q is only the closest)
        r[~reach[1:] | ~reach[:-1]] = 0.0
        speed[1:] = r
        speed[0] = r[0]
    budget = [max_diagnosed]  # measured fixes cost a few IK solves each

    problems: list[dict] = []

    def add(i: int, j: int, kind: str, cause: str, fix: str) -> None:
        problems.append({"frame": frame_of(i), "index": int(i), "last_index": int(j), "kind": kind,
                         "cause": cause, "fix": fix})

    def span(i: int, j: int) -> str:
        return f"waypoint {i}" if i == j else f"waypoints {i}-{j}"

    def measure() -> bool:
        budget[0] -= 1
        return diagnose and budget[0] >= 0

    for i, j in _runs(~reach):
        k = i + int(np.argmax(pe[i:j + 1] + 0.1 * re[i:j + 1]))
        fix = _reach_fix(model, Ts[k], Q[max(i - 1, 0)]) if Ts is not None and measure() else \
            "move the grasp towards the robot or move T_world_robot"
        add(i, j, "unreachable", f"{span(i, j)}: the gripper misses its target by {pe[k] * 1000:.0f} mm / "
            f"{np.rad2deg(re[k]):.1f} deg (IK)", fix)
    near = margin < LIMIT_MARGIN_RAD
    for i, j in _runs(near, [model.arm_joints[w] for w in worst_joint]):
        jn = model.arm_joints[worst_joint[i]]
        add(i, j, "joint_limit", f"{span(i, j)}: {jn} within {max(margin[i:j + 1].min(), 0.0):.3f} rad of its limit",
            "turn the grasp yaw by 180 deg (the same grasp for a parallel gripper) or by 90 deg, or move "
            "T_world_robot so the arm works away from its limits")
    hit = np.array([c != "" for c in colliding])
    for i, j in _runs(hit, colliding):
        what = colliding[i]
        fix = None
        if self_only[i]:
            fix = "self-collision: change the grasp orientation (yaw) or move T_world_robot"
        elif Ts is not None and checker is not None and measure():
            fix = _lift_fix(checker, model, Ts[i], Q[i])
        if fix is None:
            fix = "raise the pre-grasp, move the waypoint away from the obstacle, or move T_world_robot"
        add(i, j, "collision", f"{span(i, j)}: {what} in contact", fix)
    fast = speed > 1.0 + 1e-6
    for i, j in _runs(fast):
        r = float(speed[i:j + 1].max())
        add(i, j, "speed", f"{span(i, j)}: a joint would move {r:.2f} times faster than its limit",
            f"lower the speed scaling to {speed_scale / r:.2f} or slow these waypoints down")
    problems.sort(key=lambda p: (p["index"], p["kind"]))
    return ValidityReport(reachable=reach, pos_err_m=pe, rot_err_rad=re, limit_margin_rad=margin,
                          colliding=colliding, speed_ratio=speed, problems=problems)
