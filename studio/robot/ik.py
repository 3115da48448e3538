"""Inverse kinematics of the arm with placo: end-effector poses in the world -> arm joint positions.

Frames: targets are ``T_world_ee`` (4x4, the model's ``ee_frame`` -> world); they are moved into the robot
base frame with ``model.T_world_robot``. Units: metres, radians.

placo facts this follows (STACK.md): placo adds a floating base (masked here), it does not apply the finger
mimic (finger and other non-arm joints are masked: they stay where :func:`studio.robot.models` puts them),
and ``KinematicsSolver.solve(True)`` is ONE QP step, so :meth:`IKSolver.solve` loops until converged. The
posture task (towards ``q_home``) weighs 1e-6: heavier ones stall short of the target. Joint limits are hard
constraints of the QP; self-collision avoidance (placo's constraint, ~2.4 ms per step) is optional.

placo objects are not thread-safe: :func:`ik_solver` keeps one solver per model and per thread.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np

from studio.robot.models import RobotError, RobotModel
from studio.transforms import invert

#: a waypoint is reached within these (the validity report's thresholds)
REACH_POS_M = 0.002
REACH_ROT_RAD = 0.02


@dataclass
class IKResult:
    """One pose: ``q`` (n_arm,) rad, errors to the target (m, rad), smallest distance to a joint limit (rad)."""

    q: np.ndarray
    reached: bool
    pos_err_m: float
    rot_err_rad: float
    limit_margin_rad: float
    #: True if the solution is for the target turned by pi about its z axis (``symmetric=True``)
    flipped: bool = False


@dataclass
class IKPath:
    """IK along a path of N poses: ``q`` (N, n_arm) rad; per waypoint ``reached`` (N,) bool, ``pos_err_m``,
    ``rot_err_rad``, ``limit_margin_rad`` (N,), and ``step_rad`` (N,): the largest joint change from the
    previous waypoint (the seed for the first)."""

    q: np.ndarray
    reached: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    limit_margin_rad: np.ndarray
    step_rad: np.ndarray

    @property
    def ok(self) -> bool:
        """Every waypoint reached."""
        return bool(np.all(self.reached))


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """Position (m) and rotation (rad) distance between two poses (4x4) given in the same frame."""
    dp = float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3]))
    c = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return dp, float(np.arccos(np.clip(c, -1.0, 1.0)))


def _log_R(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) rad of a rotation matrix (axis * angle)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    a = float(np.arccos(c))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if a < 1e-9:
        return 0.5 * w
    if a > np.pi - 1e-6:  # 180 deg: axis from the symmetric part
        B = (R + np.eye(3)) / 2.0
        axis = B[:, int(np.argmax(np.diag(B)))]
        return a * axis / np.linalg.norm(axis)
    return a / (2.0 * np.sin(a)) * w


def _exp_R(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector ``w`` (3,) rad (Rodrigues)."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K


def step_towards(T_from: np.ndarray, T_to: np.ndarray, max_pos_m: float, max_rot_rad: float) -> np.ndarray:
    """A pose (4x4) on the way from ``T_from`` to ``T_to``, at most ``max_pos_m`` / ``max_rot_rad`` away."""
    dp = T_to[:3, 3] - T_from[:3, 3]
    w = _log_R(T_from[:3, :3].T @ T_to[:3, :3])
    s = min(1.0, max_pos_m / max(float(np.linalg.norm(dp)), 1e-12),
            max_rot_rad / max(float(np.linalg.norm(w)), 1e-12))
    if s >= 1.0:
        return T_to
    T = np.eye(4)
    T[:3, :3] = T_from[:3, :3] @ _exp_R(s * w)
    T[:3, 3] = T_from[:3, 3] + s * dp
    return T


def limit_margin(q: np.ndarray, q_min: np.ndarray, q_max: np.ndarray) -> float:
    """Smallest distance (rad) of ``q`` (n,) to its joint limits; negative outside them."""
    return float(np.min(np.minimum(q - q_min, q_max - q)))


class IKSolver:
    """A placo kinematics solver for one model (robot-base frame targets). Not thread-safe.

    ``tol_pos_m``/``tol_rot_rad``: convergence thresholds of the loop; ``max_steps``: QP steps per solve;
    ``max_step_m``/``max_step_rad``: how far along the way to the target each step aims.
    ``self_collision``: add placo's hard self-collision constraint (slow; for validation).
    """

    def __init__(self, model: RobotModel, self_collision: bool = False, tol_pos_m: float = 2e-5,
                 tol_rot_rad: float = 2e-4, max_steps: int = 80, max_step_m: float = 0.08,
                 max_step_rad: float = 0.4):
        import placo

        self.model = model
        self.tol_pos_m, self.tol_rot_rad, self.max_steps = tol_pos_m, tol_rot_rad, max_steps
        self.max_step_m, self.max_step_rad = max_step_m, max_step_rad
        try:
            self.robot = placo.RobotWrapper(str(model.urdf_path), 0)
        except Exception as e:  # placo raises RuntimeError on a bad model
            raise RobotError(f"placo cannot load {model.urdf_path}: {e}") from e
        self.solver = placo.KinematicsSolver(self.robot)
        self.solver.mask_fbase(True)
        self.solver.enable_joint_limits(True)
        for name in (*model.gripper.joints, *model.fixed_joints):
            self.solver.mask_dof(name)
        for name, v in model.joint_positions(model.q_home, 0.0).items():
            self.robot.set_joint(name, v)
        self._q_idx = np.array([self.robot.get_joint_offset(n) for n in model.arm_joints])
        self._v_idx = np.array([self.robot.get_joint_v_offset(n) for n in model.arm_joints])   # Jacobian columns
        self.frame_task = self.solver.add_frame_task(model.ee_frame, np.eye(4))
        self.frame_task.configure("ee", "soft", 1.0, 1.0)
        self.posture = self.solver.add_joints_task()
        self.posture.set_joints({n: float(v) for n, v in zip(model.arm_joints, model.q_home)})
        self.posture.configure("posture", "soft", 1e-6)
        if self_collision:
            c = self.solver.add_avoid_self_collisions_constraint()
            c.configure("self_collisions", "hard")
            c.self_collisions_margin = 0.005
            c.self_collisions_trigger = 0.03
        self.robot.update_kinematics()

    def fk(self, q: np.ndarray) -> np.ndarray:
        """``T_robot_ee`` (4x4) at arm configuration ``q`` (n_arm,) rad."""
        self._set_q(q)
        self.robot.update_kinematics()
        return np.array(self.robot.get_T_world_frame(self.model.ee_frame))

    def _set_q(self, q: np.ndarray) -> None:
        st = self.robot.state.q
        st[self._q_idx] = q
        self.robot.state.q = st

    def _get_q(self) -> np.ndarray:
        return np.array(self.robot.state.q)[self._q_idx]

    def solve(self, T_robot_ee: np.ndarray, q_seed: np.ndarray) -> tuple[np.ndarray, float, float]:
        """Arm configuration (n_arm,) reaching ``T_robot_ee`` (4x4, robot base frame) from ``q_seed``.

        Returns ``(q, pos_err_m, rot_err_rad)`` of the best iterate (the loop stops when converged, after
        ``max_steps`` QP steps, or when a step no longer improves the error).
        """
        m = self.model
        q0 = np.clip(np.asarray(q_seed, dtype=float), m.q_min, m.q_max)
        self._set_q(q0)
        self.robot.update_kinematics()
        ee = self.model.ee_frame
        T_cur = np.array(self.robot.get_T_world_frame(ee))
        best = (q0, *pose_error(T_cur, T_robot_ee))
        stall = 0
        for _ in range(self.max_steps):
            if best[1] < self.tol_pos_m and best[2] < self.tol_rot_rad:
                break
            # an intermediate target keeps each linearised step short (far targets otherwise throw the
            # arm into a distant, often worse, configuration)
            self.frame_task.T_world_frame = step_towards(T_cur, T_robot_ee, self.max_step_m, self.max_step_rad)
            try:
                self.solver.solve(True)
            except RuntimeError:  # an infeasible QP (hard self-collision constraint): keep the best iterate
                break
            self.robot.update_kinematics()
            T_cur = np.array(self.robot.get_T_world_frame(ee))
            pe, re = pose_error(T_cur, T_robot_ee)
            if pe + 0.1 * re < best[1] + 0.1 * best[2] - 1e-7:
                best, stall = (self._get_q(), pe, re), 0
            else:
                stall += 1
                if stall >= 4:
                    break
        return np.clip(best[0], m.q_min, m.q_max), best[1], best[2]


_local = threading.local()


def ik_solver(model: RobotModel, self_collision: bool = False) -> IKSolver:
    """The cached :class:`IKSolver` of ``model`` for the calling thread."""
    cache = getattr(_local, "cache", None)
    if cache is None:
        cache = _local.cache = {}
    key = (str(model.urdf_path), model.ee_frame, model.arm_joints, self_collision,
           tuple(np.round(model.q_home, 9)), tuple(sorted(model.fixed_joints.items())))
    s = cache.get(key)
    if s is None:
        s = cache[key] = IKSolver(model, self_collision=self_collision)
    s.model = model  # same kinematics; T_world_robot may differ (targets are converted by the callers)
    return s


def _to_robot(model: RobotModel, T_world_ee: np.ndarray) -> np.ndarray:
    return invert(model.T_world_robot) @ np.asarray(T_world_ee, dtype=float)


#: turns an end-effector pose by pi about its own z (approach) axis: the same grasp for a parallel gripper
FLIP_Z = np.diag([-1.0, -1.0, 1.0, 1.0])


def _better(a: IKResult, b: IKResult) -> IKResult:
    """Reached first, then the larger joint-limit margin, then the smaller error."""
    if a.reached != b.reached:
        return a if a.reached else b
    if a.reached:
        return a if a.limit_margin_rad >= b.limit_margin_rad else b
    return a if a.pos_err_m + 0.1 * a.rot_err_rad <= b.pos_err_m + 0.1 * b.rot_err_rad else b


def solve_pose(model: RobotModel, T_world_ee: np.ndarray, q_seed: np.ndarray | None = None, *,
               restarts: int = 8, self_collision: bool = False, seed: int = 0, symmetric: bool = False) -> IKResult:
    """IK of one end-effector pose ``T_world_ee`` (4x4, world) from ``q_seed`` (n_arm,; default ``q_home``).

    If the seed does not reach it, up to ``restarts`` more starts are tried (``q_home``, then random
    configurations from ``seed``); the closest result is returned with ``reached`` set by the 2 mm /
    0.02 rad thresholds. ``symmetric``: also solve for the pose turned by pi about its z axis (a parallel
    gripper's equivalent grasp) and keep the solution farther from the joint limits (``flipped`` says
    which). Measured on the Panda over the workspace: joints within 0.05 rad of a limit in 67/420
    top-down poses, 3/420 with ``symmetric``.
    """
    if symmetric:
        a = solve_pose(model, T_world_ee, q_seed, restarts=restarts, self_collision=self_collision, seed=seed)
        b = solve_pose(model, np.asarray(T_world_ee, float) @ FLIP_Z, q_seed, restarts=restarts,
                       self_collision=self_collision, seed=seed)
        b.flipped = True
        return _better(a, b)
    s = ik_solver(model, self_collision)
    T = _to_robot(model, T_world_ee)
    seeds = [model.q_home if q_seed is None else np.asarray(q_seed, dtype=float)]
    best = None
    rng = np.random.default_rng(seed)
    for k in range(restarts + 1):
        if k == 1 and q_seed is not None:
            seeds.append(model.q_home)
        elif k >= 1:
            seeds.append(rng.uniform(model.q_min, model.q_max))
        q, pe, re = s.solve(T, seeds[k])
        if best is None or pe + 0.1 * re < best[1] + 0.1 * best[2]:
            best = (q, pe, re)
        if pe < REACH_POS_M and re < REACH_ROT_RAD:
            break
    q, pe, re = best
    return IKResult(q=q, reached=bool(pe < REACH_POS_M and re < REACH_ROT_RAD), pos_err_m=pe, rot_err_rad=re,
                    limit_margin_rad=limit_margin(q, model.q_min, model.q_max))


def solve_path(model: RobotModel, T_world_ee: np.ndarray, q_seed: np.ndarray | None = None, *,
               self_collision: bool = False, restart_first: bool = True, avoid_limits_rad: float = 0.0) -> IKPath:
    """IK along a path of poses ``T_world_ee`` (N, 4, 4, world), each seeded with the previous solution.

    Seeding with the previous waypoint keeps the arm on one IK branch (no joint jumps on a smooth path).
    The first waypoint starts from ``q_seed`` (default ``q_home``); with ``restart_first`` it falls back
    to :func:`solve_pose`'s restarts when the seed does not reach it. A waypoint that is not reached keeps
    its closest configuration; the next one is seeded from the last reached one. ``avoid_limits_rad`` > 0:
    each reached waypoint within that margin of a joint limit is moved along the arm's null space away
    from it (:func:`away_from_limits`; the next waypoint is seeded from there, so the whole path drifts
    smoothly to the safer branch).
    """
    Ts = np.asarray(T_world_ee, dtype=float).reshape(-1, 4, 4)
    n = len(Ts)
    s = ik_solver(model, self_collision)
    T_rw = invert(model.T_world_robot)
    q_prev = np.asarray(model.q_home if q_seed is None else q_seed, dtype=float)
    qs = np.zeros((n, model.n_arm))
    reached = np.zeros(n, bool)
    pe = np.zeros(n)
    re = np.zeros(n)
    q_last_good = q_prev
    for i in range(n):
        q, pe[i], re[i] = s.solve(T_rw @ Ts[i], q_last_good)
        ok = pe[i] < REACH_POS_M and re[i] < REACH_ROT_RAD
        if not ok and i == 0 and restart_first:
            r = solve_pose(model, Ts[0], q_prev, self_collision=self_collision)
            q, pe[i], re[i], ok = r.q, r.pos_err_m, r.rot_err_rad, r.reached
        if ok and avoid_limits_rad > 0:
            q = away_from_limits(model, Ts[i], q, avoid_limits_rad)
        qs[i], reached[i] = q, ok
        if ok:
            q_last_good = q
    prev = np.vstack([q_prev[None], qs[:-1]]) if n else qs
    step = np.max(np.abs(qs - prev), axis=1) if n else np.zeros(0)
    margin = np.min(np.minimum(qs - model.q_min, model.q_max - qs), axis=1) if n else np.zeros(0)
    return IKPath(q=qs, reached=reached, pos_err_m=pe, rot_err_rad=re, limit_margin_rad=margin, step_rad=step)


def fk_world(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """End-effector poses ``T_world_ee`` for arm configurations ``q`` ((n_arm,) -> (4,4); (N,n_arm) -> (N,4,4))."""
    s = ik_solver(model)
    q = np.asarray(q, dtype=float)
    if q.ndim == 1:
        return model.T_world_robot @ s.fk(q)
    return np.stack([model.T_world_robot @ s.fk(qi) for qi in q])


def jacobian(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """The end-effector's (6, n_arm) Jacobian at ``q`` (n_arm,) rad: rows [linear m/rad; angular rad/rad]
    in the robot base's axes (placo's ``local_world_aligned`` frame at the ee origin)."""
    s = ik_solver(model)
    s._set_q(np.asarray(q, float))
    s.robot.update_kinematics()
    J = np.array(s.robot.frame_jacobian(model.ee_frame, "local_world_aligned"))
    return J[:, s._v_idx]


def manipulability(model: RobotModel, q: np.ndarray) -> float:
    """Yoshikawa's manipulability ``sqrt(det(J J^T))`` of the end effector at ``q`` (n_arm,) rad: 0 at a
    singularity, larger where the arm moves the gripper freely in every direction (the Panda's home: 0.08)."""
    J = jacobian(model, q)
    return float(np.sqrt(max(np.linalg.det(J @ J.T), 0.0)))


def limit_gradient(model: RobotModel, q: np.ndarray, margin_rad: float = 0.5) -> np.ndarray:
    """(n_arm,) descent direction of a joint-limit cost that is zero while every joint is farther than
    ``margin_rad`` from its limits and grows quadratically inside that band (pushes joints away from
    the limit they approach; rad)."""
    q = np.asarray(q, float)
    lo = q - model.q_min
    hi = model.q_max - q
    g = np.zeros_like(q)
    near_lo = lo < margin_rad
    near_hi = hi < margin_rad
    g[near_lo] += (margin_rad - lo[near_lo])
    g[near_hi] -= (margin_rad - hi[near_hi])
    return g


def away_from_limits(model: RobotModel, T_world_ee: np.ndarray, q: np.ndarray, margin_rad: float = 0.5,
                     gain: float = 0.5, steps: int = 3) -> np.ndarray:
    """``q`` (n_arm,) moved in the Jacobian's null space away from joint limits (the arm's redundancy:
    the Panda's elbow can swing without moving the gripper), then polished back onto ``T_world_ee``
    (world) with the IK. Returns ``q`` unchanged when it is not near a limit or when the moved
    configuration no longer reaches the pose or is closer to a limit."""
    q0 = np.asarray(q, float)
    if limit_margin(q0, model.q_min, model.q_max) >= margin_rad:
        return q0
    s = ik_solver(model)
    T = _to_robot(model, T_world_ee)
    q_new = q0.copy()
    for _ in range(steps):
        g = limit_gradient(model, q_new, margin_rad)
        if not g.any():
            break
        J = jacobian(model, q_new)
        N = np.eye(len(q_new)) - np.linalg.pinv(J, rcond=1e-4) @ J
        q_new = np.clip(q_new + gain * (N @ g), model.q_min, model.q_max)
    q_new, pe, re = s.solve(T, q_new)
    better = limit_margin(q_new, model.q_min, model.q_max) > limit_margin(q0, model.q_min, model.q_max) + 1e-4
    return q_new if (pe < REACH_POS_M and re < REACH_ROT_RAD and better) else q0
