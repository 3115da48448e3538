"""Scripted plans for the simulator's benchmarks and tests: a damped least-squares IK on the MuJoCo model
and scripted joint-space plans (outside the library: not the studio's planner).

These are not the studio's planner (``studio.robot``): they exist so the simulator and the verdict can
be checked on plans whose outcome is known (a top-down pick-and-place, an early release, a push, a lid
opened along its arc). Poses are ``T_world_ee`` of the scene's ee site (for the Panda ``panda_hand_tcp``:
z = approach, fingers close along y). Metres, radians, seconds.
"""

from __future__ import annotations

import mujoco
import numpy as np

from studio.sim.scene import SimScene
from studio.transforms import make_T, rot_y, rot_z


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return q


def pose_error(T: np.ndarray, T_target: np.ndarray) -> np.ndarray:
    """(6,) [position error, rotation vector] of ``T_target`` relative to ``T`` in world axes."""
    qe = np.zeros(4)
    q_t, q_c = _quat(T_target[:3, :3]), _quat(T[:3, :3])
    q_ci = np.zeros(4)
    mujoco.mju_negQuat(q_ci, q_c)
    mujoco.mju_mulQuat(qe, q_t, q_ci)
    w = np.zeros(3)
    mujoco.mju_quat2Vel(w, qe, 1.0)
    return np.concatenate([T_target[:3, 3] - T[:3, 3], w])


class IK:
    """Damped least squares on the arm joints of a :class:`SimScene` (its own ``MjData``; the scene's is
    untouched). ``solve`` returns ``(q, converged)``; a posture term pulls towards ``q_rest`` in the null
    space."""

    def __init__(self, scene: SimScene, q_rest: np.ndarray | None = None):
        self.sc = scene
        self.m = scene.model
        self.d = mujoco.MjData(self.m)
        self.d.qpos[:] = scene.init_qpos
        self.lo, self.hi = self.m.jnt_range[[self.m.joint(n).id for n in scene.arm_joint_names]].T
        self.q_rest = np.asarray(scene.robot.q_home if q_rest is None else q_rest, float)
        self.jp = np.zeros((3, self.m.nv))
        self.jr = np.zeros((3, self.m.nv))

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_world_ee`` at arm configuration ``q``."""
        self.d.qpos[self.sc.arm_qpos] = q
        mujoco.mj_kinematics(self.m, self.d)
        return self.sc.ee_pose(self.d)

    def solve(self, T_target: np.ndarray, q0: np.ndarray, iters: int = 200, tol_pos: float = 1e-4,
              tol_rot: float = 1e-3, damping: float = 1e-2) -> tuple[np.ndarray, bool]:
        q = np.clip(np.asarray(q0, float).copy(), self.lo, self.hi)
        dof = self.sc.arm_dof
        self._dq_prev = np.zeros(len(q))
        for _ in range(iters):
            T = self.fk(q)
            e = pose_error(T, T_target)
            if np.linalg.norm(e[:3]) < tol_pos and np.linalg.norm(e[3:]) < tol_rot:
                return q, True
            mujoco.mj_comPos(self.m, self.d)
            mujoco.mj_jacSite(self.m, self.d, self.jp, self.jr, self.sc.ee_site)
            J = np.vstack([self.jp[:, dof], self.jr[:, dof]])
            # joint-limit weighting (Chan & Dubey): joints moving towards a near limit are slowed down
            rng2 = (self.hi - self.lo) ** 2
            a, b = np.maximum(self.hi - q, 1e-6), np.maximum(q - self.lo, 1e-6)
            grad = rng2 * (2 * q - self.hi - self.lo) / (4 * a * a * b * b)
            w_inv = 1.0 / (1.0 + np.abs(grad) * (grad * self._dq_prev > 0))
            JW = J * w_inv
            JJ = JW @ J.T + damping ** 2 * np.eye(6)
            dq = JW.T @ np.linalg.solve(JJ, e)
            N = np.eye(len(q)) - JW.T @ np.linalg.solve(JJ, J)
            dq += N @ (0.05 * (self.q_rest - q))
            nrm = np.linalg.norm(dq)
            if nrm > 0.3:
                dq *= 0.3 / nrm
            self._dq_prev = dq
            q = np.clip(q + dq, self.lo, self.hi)
        T = self.fk(q)
        e = pose_error(T, T_target)
        return q, bool(np.linalg.norm(e[:3]) < 10 * tol_pos and np.linalg.norm(e[3:]) < 10 * tol_rot)


def min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return s ** 3 * (10 - 15 * s + 6 * s * s)


def interp_pose(Ta: np.ndarray, Tb: np.ndarray, s: float) -> np.ndarray:
    """Pose a fraction ``s`` from ``Ta`` to ``Tb`` (lerp + slerp)."""
    qa, qb = _quat(Ta[:3, :3]), _quat(Tb[:3, :3])
    if np.dot(qa, qb) < 0:
        qb = -qb
    dq = np.zeros(4)
    qai = np.zeros(4)
    mujoco.mju_negQuat(qai, qa)
    mujoco.mju_mulQuat(dq, qb, qai)
    w = np.zeros(3)
    mujoco.mju_quat2Vel(w, dq, 1.0)
    qs = np.zeros(4)
    mujoco.mju_axisAngle2Quat(qs, w / (np.linalg.norm(w) + 1e-12), np.linalg.norm(w) * s)
    q = np.zeros(4)
    mujoco.mju_mulQuat(q, qs, qa)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return make_T(R.reshape(3, 3), (1 - s) * Ta[:3, 3] + s * Tb[:3, 3])


class Script:
    """A plan built segment by segment in Cartesian space: each segment moves the ee to a pose (or along a
    pose function) in a duration with min-jerk timing while the gripper ramps to a command; sampled at
    ``rate`` Hz and solved by :class:`IK` warm-started from the previous sample."""

    def __init__(self, scene: SimScene, q_start: np.ndarray | None = None, rate: float = 50.0, gripper: float = 0.0):
        self.sc = scene
        self.ik = IK(scene)
        self.rate = rate
        q0 = np.asarray(scene.robot.q_home if q_start is None else q_start, float)
        self.t, self.q, self.g = [0.0], [q0], [float(gripper)]
        self.T = self.ik.fk(q0)
        self.failures = 0

    def _push(self, dt: float, T: np.ndarray, g: float) -> None:
        q, ok = self.ik.solve(T, self.q[-1])
        self.failures += not ok
        self.t.append(self.t[-1] + dt)
        self.q.append(q)
        self.g.append(g)
        self.T = T

    def move(self, T_goal: np.ndarray, duration: float, gripper: float | None = None) -> "Script":
        return self.along(lambda s, Ta=self.T.copy(): interp_pose(Ta, T_goal, s), duration, gripper)

    def along(self, pose_of_s, duration: float, gripper: float | None = None) -> "Script":
        """Follow ``pose_of_s(s)`` for s in (0, 1] (min-jerk in s)."""
        n = max(1, int(round(duration * self.rate)))
        g0 = self.g[-1]
        g1 = g0 if gripper is None else float(gripper)
        for i in range(1, n + 1):
            s = float(min_jerk(i / n))
            self._push(duration / n, pose_of_s(s), g0 + (g1 - g0) * s)
        return self

    def wait(self, duration: float, gripper: float | None = None) -> "Script":
        return self.move(self.T.copy(), duration, gripper)

    def plan(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``times (M,), q_arm (M, n), gripper (M,)``."""
        return np.array(self.t), np.array(self.q), np.array(self.g)


def top_down(p: np.ndarray, yaw: float) -> np.ndarray:
    """A gripper-down ee pose at ``p``: approach -z world, fingers closing along the object's y at ``yaw``."""
    R = rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])
    return make_T(R, p)


def _yaw_near(sc: SimScene, yaw: float, T_now: np.ndarray) -> float:
    """``yaw`` or ``yaw + pi`` (a parallel gripper is symmetric), whichever needs less wrist turn."""
    x_now = T_now[:3, 0]
    a_now = np.arctan2(x_now[1], x_now[0])
    best = min((yaw, yaw + np.pi, yaw - np.pi), key=lambda y: abs(np.angle(np.exp(1j * (y - a_now)))))
    return float(best)


def pick_place_plan(sc: SimScene, place_xy, lift: float = 0.12, release_at: float | None = None,
                    grasp_depth: float | None = None, grasp_offset_xy=(0.0, 0.0), yaw: float | None = None
                    ) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], dict]:
    """A scripted top-down pick of the scene's object and a place at ``place_xy`` (world, m).

    The gripper closes above the object's origin moved by ``grasp_offset_xy`` (world, m), its closing axis
    along world ``yaw`` rad (default: the object's y axis, the nearer of the two half turns).

    The object is carried on a lifted arc (``lift`` m above its start height). ``release_at`` in (0, 1):
    open the gripper at that fraction of the carry instead of at the place (an early release).
    Returns ``(times, q_arm, gripper)`` and a demonstration dict for :func:`studio.sim.verdict.judge`
    (``object_path`` (N, 3) of the object origin, ``place_position``, ``release_time``).
    """
    T_obj = sc.T_world_object
    L, W, H = sc.object_size
    h = sc.table_height
    yaw0 = float(np.arctan2(T_obj[1, 0], T_obj[0, 0]))
    ez = H - 0.02 if grasp_depth is None else H - grasp_depth
    ez = max(ez, 0.5 * H)
    off = np.asarray(grasp_offset_xy, float)
    p_grasp = np.array([T_obj[0, 3] + off[0], T_obj[1, 3] + off[1], h + ez])
    p_place = np.array([place_xy[0] + off[0], place_xy[1] + off[1], h + ez + 0.004])
    scr = Script(sc)
    yaw = _yaw_near(sc, yaw0 if yaw is None else float(yaw), scr.T)
    T_grasp = top_down(p_grasp, yaw)
    T_place = top_down(p_place, yaw)
    T_pre = T_grasp.copy()
    T_pre[2, 3] += 0.10
    scr.move(T_pre, 1.5).move(T_grasp, 1.0).wait(0.6, gripper=1.0).wait(0.2)
    t_grasp_end = scr.t[-1]

    def carry(s: float, part=(0.0, 1.0)) -> np.ndarray:
        u = part[0] + (part[1] - part[0]) * s
        T = interp_pose(T_grasp, T_place, u)
        T[2, 3] += lift * np.sin(np.pi * u) ** 0.8
        return T

    carry_s = 2.5
    release_time = None
    if release_at is None:
        scr.along(carry, carry_s)
        scr.wait(0.2)
        release_time = scr.t[-1]
        scr.wait(0.5, gripper=0.0)
    else:
        r = float(release_at)
        scr.along(lambda s: carry(s, (0.0, r)), carry_s * r)
        scr.wait(0.4, gripper=0.0)
        scr.along(lambda s: carry(s, (r, 1.0)), carry_s * (1 - r))
        release_time = None
    T_after = scr.T.copy()
    T_after[2, 3] += 0.10
    scr.move(T_after, 1.0)
    # the demonstrated object path: the object origin under the grasp point along the carry
    us = np.linspace(0, 1, 60)
    path = np.array([carry(u)[:3, 3] - [off[0], off[1], ez] for u in us])
    demo = {"object_path": path.tolist(), "place_position": [p_place[0] - off[0], p_place[1] - off[1], h],
            "grasp_time": t_grasp_end}
    if release_time is not None:
        demo["release_time"] = release_time
    return scr.plan(), demo


def push_plan(sc: SimScene, direction_xy=(0.0, 1.0), distance: float = 0.10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Close the gripper, come down beside the object (at a third of its height) and push it ``distance``
    m along ``direction_xy`` (world)."""
    T_obj = sc.T_world_object
    L, W, H = sc.object_size
    u = np.array([direction_xy[0], direction_xy[1], 0.0], float)
    u /= np.linalg.norm(u)
    # distance from the object centre to its side along -u (box footprint, any yaw)
    R = T_obj[:3, :3]
    half = 0.5 * (abs(u @ R[:, 0]) * L + abs(u @ R[:, 1]) * W)
    c = np.array([T_obj[0, 3], T_obj[1, 3], sc.table_height + max(0.35 * H, 0.03)])
    start = c - u * (half + 0.04)
    yaw = float(np.arctan2(u[1], u[0])) + np.pi / 2       # fingers closing across the push direction
    scr = Script(sc, gripper=1.0)
    yaw = _yaw_near(sc, yaw, scr.T)
    T_start = top_down(start, yaw)
    T_above = T_start.copy()
    T_above[2, 3] += 0.12
    scr.move(T_above, 1.5).move(T_start, 1.0)
    T_end = top_down(start + u * (0.04 + distance), yaw)
    scr.move(T_end, 1.5)
    T_up = T_end.copy()
    T_up[2, 3] += 0.12
    scr.move(T_up, 1.0)
    return scr.plan()


def lid_open_plan(sc: SimScene, angle: float = np.radians(118), release: bool = True,
                  open_s: float = 3.0, flip: bool | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Grasp the lid's bar handle from above (fingers closing across the bar) and swing the lid open along
    its hinge arc to ``angle`` rad (keep it a few degrees short of the hinge's stop), then release and
    withdraw (``release``)."""
    if sc.handle_geom is None:
        raise ValueError("lid_open_plan needs a box_open scene")
    m, d = sc.model, mujoco.MjData(sc.model)
    d.qpos[:] = sc.init_qpos
    mujoco.mj_kinematics(m, d)
    lid = sc.lid_body
    T_lid0 = make_T(d.xmat[lid].reshape(3, 3), d.xpos[lid].copy())
    handle = d.geom_xpos[sc.handle_geom].copy()
    yaw_box = float(np.arctan2(T_lid0[1, 0], T_lid0[0, 0]))
    scr = Script(sc)
    # fingers close along the box's x (across the bar, which runs along the box's y); of the two hand
    # orientations the one with the smoother joint path is kept (``flip`` forces one)
    if flip is None:
        plans = [lid_open_plan(sc, angle, release, open_s, f) for f in (False, True)]
        return min(plans, key=lambda p: np.abs(np.diff(p[1], axis=0)).max())
    yaw = _yaw_near(sc, yaw_box + np.pi / 2, scr.T) + (np.pi if flip else 0.0)
    T_grasp = top_down(handle, yaw)
    T_lid_ee = np.linalg.inv(T_lid0) @ T_grasp

    def T_world_lid(a: float) -> np.ndarray:
        return T_lid0 @ make_T(rot_y(-a), np.zeros(3))            # the hinge axis is the lid's -y

    T_pre = T_grasp.copy()
    T_pre[2, 3] += 0.08
    scr.move(T_pre, 1.5).move(T_grasp, 1.0).wait(0.5, gripper=1.0).wait(0.2)
    scr.along(lambda s: T_world_lid(s * angle) @ T_lid_ee, open_s)
    scr.wait(0.3)
    if release:
        # Past vertical a released lid falls open onto its stop: let go close to the stop, then slide the
        # fingers off the bar backing out along the approach axis, then rise.
        scr.wait(0.3, gripper=0.0)
        T_back = T_world_lid(angle) @ T_lid_ee
        T_away = T_back.copy()
        T_away[:3, 3] -= T_back[:3, 2] * 0.05
        scr.move(T_away, 0.5)
        T_up = T_away.copy()
        T_up[:3, 3] += 0.08 * np.array([-np.cos(yaw_box), -np.sin(yaw_box), 0.0]) + [0, 0, 0.04]
        scr.move(T_up, 1.6)     # slow: the wrist turns fast here (joint 5 near a singularity)
    return scr.plan()


def lid_demo(box_size, T_world_box: np.ndarray, table_height: float, handle_in_lid_x: float | None = None,
             riser_m: float = 0.0, sweep_deg: float = 108.0, n: int = 120, s0: int = 30, k: int = 60,
             seed: int = 0) -> dict:
    """A demonstrated lid opening as perception would hand it to the planner, for a box of ``box_size``
    [L, W, H] m standing at ``T_world_box`` (its bottom-face centre; only x, y and yaw are used) on a block
    ``riser_m`` high, its handle ``handle_in_lid_x`` m from the hinge (default L - 3.5 cm, as
    :func:`studio.sim.scene._add_box`): the hand's grasp point 3.5 cm above the bar turning by a
    minimum-jerk ``sweep_deg`` about the hinge (the box's -x top edge, axis -y of the box) during frames
    [s0, s0 + k - 1] of ``n``; the lid's and the +x wall's points (as the depth shows them before the
    grasp) and the grasp at the handle. Returns ``trajectory`` (n, 3; NaN outside the window),
    ``windows``, ``object_points``, ``grasp`` (4x4), ``T_world_object`` and ``extra`` for the scene."""
    L, W, Hb = (float(v) for v in box_size)
    hx = L - 0.035 if handle_in_lid_x is None else float(handle_in_lid_x)
    T = np.asarray(T_world_box, float).copy()
    yaw = float(np.arctan2(T[1, 0], T[0, 0]))
    T = make_T(rot_z(yaw), [T[0, 3], T[1, 3], table_height + riser_m])

    def world(p):
        p = np.asarray(p, float)
        return p @ T[:3, :3].T + T[:3, 3]

    hinge = np.array([-L / 2, 0.0, Hb])
    handle = np.array([-L / 2 + hx, 0.0, Hb + 0.01 + 0.032])
    u = np.linspace(0, 1, k)
    ang = np.radians(sweep_deg) * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)
    r = handle + [0.0, 0.0, 0.035] - hinge
    path = np.stack([hinge + [c * r[0] - s * r[2], r[1], s * r[0] + c * r[2]] for c, s in zip(np.cos(ang), np.sin(ang), strict=True)])
    traj = np.full((n, 3), np.nan)
    traj[s0:s0 + k] = world(path)
    rng = np.random.default_rng(seed)
    top = np.column_stack([rng.uniform(-L / 2, L / 2, 2000), rng.uniform(-W / 2, W / 2, 2000), np.full(2000, Hb + 0.01)])
    side = np.column_stack([np.full(800, L / 2), rng.uniform(-W / 2, W / 2, 800), rng.uniform(0, Hb, 800)])
    extra = {"box": {"handle_in_lid": [hx, 0.0, 0.042]}}
    if riser_m > 0:
        extra["riser_m"] = float(riser_m)
    return {"trajectory": traj, "windows": [[s0, s0 + k - 1]], "object_points": world(np.vstack([top, side])),
            "grasp": make_T(T[:3, :3], world(handle)), "T_world_object": make_T(rot_z(yaw), [T[0, 3], T[1, 3], table_height]),
            "extra": extra}
