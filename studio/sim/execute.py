"""Run a joint-space robot plan in the physics scene and record what happened.

``execute`` settles the object for ``settle`` seconds with the robot holding the plan's first
configuration, then steps the physics (``scene.model.opt.timestep``, 2 ms) while the arm's position servos
follow the plan's joint targets, linearly interpolated in time, with the velocity term fed forward
(``ctrl = q_ref + kv/kp * qdot_ref``: a position servo with damping ``kv`` otherwise lags by
``kv/kp * qdot``). The gripper command (0 open .. 1 closed) maps linearly to each finger's target.
After the plan the last targets are held for ``hold_after`` seconds (the released object comes to rest).

Recorded per control step (= physics step): time, object pose, lid angle, box base pose (the object body),
ee pose, arm joint positions and targets, gripper command and finger positions, and per finger whether it
touches the object (with the normal force), plus whether any other robot geom touches the object, the
table or the floor. Optionally an mp4 video (``mujoco.Renderer`` on the calling thread, shadows off,
``cv2.VideoWriter`` with mp4v) at ``fps``, one frame every 1/fps s of simulated time.
Times in s (0 = plan start), metres, radians.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from studio.errors import SettingsError  # noqa: E402
from studio.sim.scene import SETTLE_S, SimScene  # noqa: E402


@dataclass
class SimRun:
    """What one execution did. Arrays have one row per control step (``len(t)``)."""

    task: str
    t: np.ndarray                     # (S,) s, 0 = plan start
    plan_end: float                   # s, time of the plan's last waypoint
    object_pos: np.ndarray            # (S, 3) object (box base) frame origin, world
    object_quat: np.ndarray           # (S, 4) MuJoCo quaternion (w, x, y, z)
    ee_pos: np.ndarray                # (S, 3)
    ee_rot: np.ndarray                # (S, 3, 3)
    q_arm: np.ndarray                 # (S, n) measured
    q_ref: np.ndarray                 # (S, n) interpolated targets
    gripper_cmd: np.ndarray           # (S,) 0 open .. 1 closed
    gripper_q: np.ndarray             # (S, n_fingers) finger joint positions
    finger_contact: np.ndarray        # (S, n_fingers) bool: finger touches the object
    finger_force: np.ndarray          # (S, n_fingers) N, summed normal force finger-object
    arm_object_contact: np.ndarray    # (S,) bool: a robot geom other than the fingers touches the object
    robot_env_contact: np.ndarray     # (S,) bool: a robot geom touches the table or the floor
    lid_angle: np.ndarray | None      # (S,) rad (box_open)
    T_object_start: np.ndarray        # 4x4 after settling (box base for box_open)
    table_height: float
    object_size: list[float]
    timestep: float
    sim_seconds: float                # simulated, settle and hold included
    wall_seconds: float               # stepping and recording, rendering excluded
    cpu_seconds: float = 0.0          # CPU time of the same (this thread), immune to other processes
    render_seconds: float = 0.0
    video_path: str | None = None
    video_frames: int = 0
    video_fps: float = 0.0
    warnings: list[str] = field(default_factory=list)

    @property
    def real_time_factor(self) -> float:
        """Simulated seconds per wall-clock second (rendering excluded)."""
        return self.sim_seconds / max(self.wall_seconds, 1e-9)

    @property
    def cpu_real_time_factor(self) -> float:
        """Simulated seconds per CPU second of the stepping thread (rendering excluded)."""
        return self.sim_seconds / max(self.cpu_seconds, 1e-9)

    @property
    def gripper_width(self) -> np.ndarray:
        """(S,) sum of the finger joint positions (m between the pads for the Panda and the UR5 gripper)."""
        return self.gripper_q.sum(axis=1) if self.gripper_q.size else np.zeros(len(self.t))

    @property
    def base_pos(self) -> np.ndarray:
        """(S, 3) the box base's origin (``box_open``; the object body is the base)."""
        return self.object_pos

    def object_pose(self, k: int) -> np.ndarray:
        """``T_world_object`` at step ``k`` (4x4)."""
        T = np.eye(4)
        R = np.zeros(9)
        mujoco.mju_quat2Mat(R, self.object_quat[k])
        T[:3, :3] = R.reshape(3, 3)
        T[:3, 3] = self.object_pos[k]
        return T

    def ee_pose(self, k: int) -> np.ndarray:
        """``T_world_ee`` at step ``k`` (4x4)."""
        T = np.eye(4)
        T[:3, :3] = self.ee_rot[k]
        T[:3, 3] = self.ee_pos[k]
        return T

    def summary(self) -> dict:
        """A small JSON-able digest (no per-step arrays)."""
        return {"task": self.task, "steps": int(len(self.t)), "plan_end": round(self.plan_end, 4),
                "sim_seconds": round(self.sim_seconds, 4), "wall_seconds": round(self.wall_seconds, 4),
                "real_time_factor": round(self.real_time_factor, 1),
                "cpu_real_time_factor": round(self.cpu_real_time_factor, 1), "render_seconds": round(self.render_seconds, 3),
                "video_path": self.video_path, "video_frames": self.video_frames, "warnings": list(self.warnings)}


def _check_plan(scene: SimScene, times, q_arm, gripper) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(times, float).reshape(-1)
    q = np.asarray(q_arm, float)
    g = np.asarray(gripper, float).reshape(-1)
    n = len(scene.arm_qpos)
    problems = []
    if len(t) < 1:
        problems.append("the plan has no waypoints")
    if q.ndim != 2 or q.shape != (len(t), n):
        problems.append(f"q_arm must be ({len(t)}, {n}) for {len(t)} times and {n} arm joints, got {q.shape}")
    if g.shape != t.shape:
        problems.append(f"gripper must have one value per time ({len(t)}), got {g.shape[0]}")
    if not problems:
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(g))):
            problems.append("the plan contains NaN or infinite values")
        elif len(t) > 1 and np.any(np.diff(t) <= 0):
            problems.append("plan times must be strictly increasing")
        elif t[-1] - t[0] > 600:
            problems.append(f"the plan lasts {t[-1] - t[0]:.0f} s; at most 600 s can be simulated")
    if problems:
        raise SettingsError("; ".join(problems))
    return t - t[0], q, np.clip(g, 0.0, 1.0)


def _quat_to_mat(q: np.ndarray) -> np.ndarray:
    """(S, 4) MuJoCo quaternions (w, x, y, z) -> (S, 3, 3) rotation matrices."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
        np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
        np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1)], axis=1)


class _Video:
    def __init__(self, scene: SimScene, path: str | Path, fps: float, camera: str | int | None, width: int,
                 height: int):
        import cv2

        self.cv2 = cv2
        m = scene.model
        width = int(min(width, m.vis.global_.offwidth))
        height = int(min(height, m.vis.global_.offheight))
        self.renderer = mujoco.Renderer(m, height=height, width=width)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
        self.opt = mujoco.MjvOption()
        self.opt.geomgroup[:] = [1, 1, 1, 0, 0, 0]       # group 3: collision proxies, 4: sites
        self.camera = scene.camera if camera is None else camera
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        self.path = str(path)
        self.writer = cv2.VideoWriter(self.path, cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (width, height))
        if not self.writer.isOpened():
            self.renderer.close()
            raise SettingsError(f"cannot write a video to {path}: check the folder exists and is writable")
        self.frames = 0
        self.seconds = 0.0

    def frame(self, data: mujoco.MjData) -> None:
        t0 = time.perf_counter()
        self.renderer.update_scene(data, camera=self.camera, scene_option=self.opt)
        self.renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        rgb = self.renderer.render()
        self.writer.write(self.cv2.cvtColor(rgb, self.cv2.COLOR_RGB2BGR))
        self.frames += 1
        self.seconds += time.perf_counter() - t0

    def close(self) -> None:
        self.writer.release()
        self.renderer.close()


def execute(scene: SimScene, times, q_arm, gripper, video_path: str | Path | None = None, fps: float = 30,
            camera: str | int | None = None, settle: float = SETTLE_S, hold_after: float = 0.5,
            width: int = 640, height: int = 480) -> SimRun:
    """Simulate the plan ``times`` (M,) s, ``q_arm`` (M, n) rad, ``gripper`` (M,) 0 open..1 closed.

    The scene is reset to its initial state first, then the robot is placed at the plan's first waypoint.
    ``video_path``: write an mp4 (``fps`` frames per simulated second, ``camera`` a camera name of the
    scene, default its ``overview`` camera). Raises :class:`SettingsError` for a malformed plan.
    """
    t_plan, q_plan, g_plan = _check_plan(scene, times, q_arm, gripper)
    m, d = scene.model, scene.data
    dt = float(m.opt.timestep)
    if not 0 < fps <= 1.0 / dt:
        raise SettingsError(f"fps must be in (0, {1.0 / dt:.0f}], got {fps}")
    scene.reset()
    scene.set_robot_state(q_plan[0], float(g_plan[0]))
    warnings: list[str] = list(getattr(scene, "warnings", []))
    lo, hi = m.jnt_range[[m.joint(n).id for n in scene.arm_joint_names]].T
    if np.any(q_plan < lo - 1e-6) or np.any(q_plan > hi + 1e-6):
        warnings.append("the plan leaves the arm's joint limits; the joint limits stop the arm there")
    v_max = getattr(scene.robot, "v_max", None)
    if v_max is not None and len(t_plan) > 1 and len(np.atleast_1d(v_max)) == q_plan.shape[1]:
        v = np.max(np.abs(np.diff(q_plan, axis=0)) / np.diff(t_plan)[:, None], axis=0)
        over = v / np.asarray(v_max, float)
        if np.any(over > 1.0 + 1e-6):
            j = int(np.argmax(over))
            warnings.append(f"the plan moves {scene.arm_joint_names[j]} at {v[j]:.2f} rad/s, {over[j]:.1f} times its "
                            "velocity limit")

    # Settle: servos hold the first waypoint while the object comes to rest on the table.
    n_settle = int(round(settle / dt))
    t_settle, c_settle = time.perf_counter(), time.thread_time()
    if n_settle:
        mujoco.mj_step(m, d, nstep=n_settle)
    t_settle, c_settle = time.perf_counter() - t_settle, time.thread_time() - c_settle
    T_start = scene.object_pose()

    # References at every physics step: linear interpolation in time, velocities by differences.
    plan_end = float(t_plan[-1])
    S = int(np.floor((plan_end + hold_after) / dt + 1e-9)) + 1
    ts = np.arange(S) * dt
    q_ref = np.stack([np.interp(ts, t_plan, q_plan[:, i]) for i in range(q_plan.shape[1])], axis=1)
    qd_ref = np.gradient(q_ref, dt, axis=0) if S > 1 else np.zeros_like(q_ref)
    u_arm = q_ref + qd_ref * (scene.arm_kv / scene.arm_kp)
    g_cmd = np.interp(ts, t_plan, g_plan)
    nf = len(scene.gripper_act)
    if nf:
        qg_ref = scene.gripper_targets(g_cmd)
        qgd = np.gradient(qg_ref, dt, axis=0) if S > 1 else np.zeros_like(qg_ref)
        u_grip = qg_ref + qgd * (scene.gripper_kv / scene.gripper_kp)
    # The whole control of a step in one row: arm servos with the feed-forward, finger servos.
    U = np.tile(d.ctrl, (S, 1))
    U[:, scene.arm_act] = u_arm
    if nf:
        U[:, scene.gripper_act] = u_grip
    sd = np.empty((S, m.nsensordata))

    video = _Video(scene, video_path, fps, camera, width, height) if video_path is not None else None
    frame_steps = set()
    if video is not None:
        n_frames = int(np.floor((S - 1) * dt * fps + 1e-9)) + 1
        frame_steps = {int(round(i / fps / dt)) for i in range(n_frames)}
    wall, cpu = t_settle, c_settle
    try:
        t0, c0 = time.perf_counter(), time.thread_time()
        for k in range(S):
            d.ctrl[:] = U[k]
            mujoco.mj_step(m, d)          # sensors (and contacts, kinematics) describe the state at t_k
            sd[k] = d.sensordata
            if k in frame_steps:
                wall += time.perf_counter() - t0
                cpu += time.thread_time() - c0
                video.frame(d)
                t0, c0 = time.perf_counter(), time.thread_time()
        wall += time.perf_counter() - t0
        cpu += time.thread_time() - c0
    finally:
        if video is not None:
            video.close()
    sl = scene.sensors
    rec_obj_pos, rec_obj_quat = sd[:, sl["s_obj_pos"]], sd[:, sl["s_obj_quat"]]
    rec_ee_pos = sd[:, sl["s_ee_pos"]]
    rec_ee_rot = _quat_to_mat(sd[:, sl["s_ee_quat"]])
    rec_q = np.stack([sd[:, sl[f"s_q_{j}"]][:, 0] for j in scene.arm_joint_names], axis=1)
    rec_gq = np.stack([sd[:, sl[f"s_q_{j}"]][:, 0] for j in scene.gripper_joint_names], axis=1) if nf \
        else np.zeros((S, 0))
    rec_lid = sd[:, sl["s_lid"]][:, 0].copy() if "s_lid" in sl else None
    fin = [sd[:, sl[f"s_finger{i}"]] for i in range(len(scene.finger_geoms))]
    rec_fc = np.stack([f[:, 0] > 0 for f in fin], axis=1) if fin else np.zeros((S, 0), bool)
    rec_ff = np.stack([np.linalg.norm(f[:, 1:4], axis=1) for f in fin], axis=1) if fin else np.zeros((S, 0))
    n_finger_obj = np.sum([f[:, 0] for f in fin], axis=0) if fin else np.zeros(S)
    rec_arm_obj = sd[:, sl["s_robot_obj"]][:, 0] > n_finger_obj + 0.5
    rec_env = (sd[:, sl["s_robot_table"]][:, 0] > 0) | (sd[:, sl["s_robot_floor"]][:, 0] > 0)
    if not np.all(np.isfinite(rec_obj_pos)):
        warnings.append("the simulation became unstable (non-finite state)")
    return SimRun(
        task=scene.task, t=ts, plan_end=plan_end, object_pos=rec_obj_pos, object_quat=rec_obj_quat,
        ee_pos=rec_ee_pos, ee_rot=rec_ee_rot, q_arm=rec_q, q_ref=q_ref, gripper_cmd=g_cmd, gripper_q=rec_gq,
        finger_contact=rec_fc, finger_force=rec_ff, arm_object_contact=rec_arm_obj, robot_env_contact=rec_env,
        lid_angle=rec_lid, T_object_start=T_start, table_height=scene.table_height,
        object_size=list(scene.object_size), timestep=dt, sim_seconds=(n_settle + S) * dt, wall_seconds=wall,
        cpu_seconds=cpu,
        render_seconds=video.seconds if video else 0.0, video_path=str(video_path) if video else None,
        video_frames=video.frames if video else 0, video_fps=float(fps) if video else 0.0, warnings=warnings)
