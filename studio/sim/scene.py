"""The physics scene of a demonstration: floor, table, the demonstrated object and the robot.

``build_sim_scene`` makes a ``mujoco.MjSpec`` from the robot's URDF (position-servoed arm joints, a
two-actuator parallel gripper, base at ``T_world_robot``) and adds the floor, the table (a box whose top is
at ``table_height``) and the object as a free rigid body:

- ``pick_place``: a plush-like toy: a box-shaped collision body of the given size with soft contacts
  (the fingers sink a few mm into it), 0.1 kg, high friction; drawn as green ellipsoids.
- ``pick_place`` with ``extra["shape"]`` (the wide distribution's ground truth gives it): a rigid, smooth
  cube, can (cylinder), hollow mug with a handle, bottle or ball, mass from its size, stiff contacts whose
  friction (0.6) wins over the finger pads' (:func:`_add_rigid`).
- ``box_open``: a box base (free body, 0.5 kg, so it can be pushed) with a lid (0.12 kg) hinged at the
  box's -x edge (axis -y, as in ``studio.synth.tasks.add_box``), small damping (0.01 N m s/rad) and
  friction (0.005 N m), a stop at 125 degrees, and a bar handle on posts.
- ``tongs``: the tagged cube, 0.08 kg.

``extra["riser_m"]``: the object stands on a block of that height fixed to the table.

Object frame (``T_world_object``): origin at the centre of the object's bottom face (on the table), z up,
x along ``object_size[0]``; the same convention as the synthetic demonstrations' ``T_world_object``.
World z up, metres, radians, kilograms.

Physics: 2 ms steps, implicitfast integration, elliptic friction cones. Robot geoms collide with the
table, floor and object but not with each other; the robot's bodies are gravity-compensated (its
controller's job), arm servos use kp 4500 / kv 450 (Panda joints 1-4) and 2000 / 200 (wrist), each finger
a position servo (kp 800 N/m, at most 35 N).
"""

from __future__ import annotations

import os
import re
import sysconfig
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from studio.errors import SettingsError
from studio.transforms import is_rigid, look_at

TASKS = ("pick_place", "box_open", "tongs")

TIMESTEP = 0.002            # s; with implicitfast integration the servos and soft contacts are stable at this step
SETTLE_S = 0.3

# Collision classes: robot geoms collide with the environment and the object, never with each other
# (the URDF's collision meshes overlap between neighbours in many poses); the rest collide with everything.
ROBOT_CONTYPE, ROBOT_CONAFFINITY = 2, 1
WORLD_CONTYPE, WORLD_CONAFFINITY = 1, 3

OBJECT_MASS = {"pick_place": 0.10, "box_open": 0.50, "tongs": 0.08}
OBJECT_FRICTION = [1.2, 0.02, 0.002]          # sliding, torsional, rolling (MuJoCo takes the max of both geoms)
FINGER_FRICTION = [1.5, 0.02, 0.002]
PLUSH_SOLREF = [0.01, 1.0]                     # soft-ish contact: the toy gives a few mm under the fingers
PLUSH_SOLIMP = [0.6, 0.95, 0.006, 0.5, 2.0]
LID_DAMPING = 0.01                             # N m s / rad
LID_FRICTION = 0.005                           # N m (frictionloss)
LID_MAX = np.radians(125)                      # rad: the hinge's stop (a cardboard lid's crease); past vertical
                                               # a released lid falls open onto it

GRIPPER_KP = 800.0          # N/m per finger
GRIPPER_KV = 20.0
GRIPPER_FORCE = 35.0        # N per finger (the Panda Hand: 70 N continuous grasping force)


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).reshape(9))
    return q


def _pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    return np.asarray(T[:3, 3], float).tolist(), _quat(T[:3, :3]).tolist()


@dataclass
class SimScene:
    """A compiled scene plus the ids that :func:`studio.sim.execute.execute` and the verdict need.

    Arm and gripper index arrays follow ``robot.arm_joints`` and ``robot.gripper.joints``. ``gripper_open``
    and ``gripper_closed`` are per gripper joint (joint units, m for the Panda's fingers).
    """

    model: mujoco.MjModel
    data: mujoco.MjData
    robot: Any
    task: str
    table_height: float
    T_world_object: np.ndarray
    object_size: list[float]
    arm_joint_names: list[str]
    arm_qpos: np.ndarray                 # qpos addresses of the arm joints
    arm_dof: np.ndarray                  # dof addresses
    arm_act: np.ndarray                  # actuator ids
    arm_kp: np.ndarray
    arm_kv: np.ndarray
    gripper_joint_names: list[str]
    gripper_qpos: np.ndarray
    gripper_dof: np.ndarray
    gripper_act: np.ndarray
    gripper_open: np.ndarray
    gripper_closed: np.ndarray
    gripper_kp: float
    gripper_kv: float
    ee_site: int                         # site on the robot's ee frame
    object_body: int                     # the free body (the box base for box_open)
    object_qpos: int                     # qpos address of its free joint (pos 3 + quat 4)
    object_geoms: np.ndarray             # every collision geom of the object (base, lid, handle)
    finger_geoms: list[np.ndarray]       # collision geoms per finger (one array per gripper joint)
    lid_qpos: int | None = None
    lid_joint: int | None = None
    lid_body: int | None = None
    handle_geom: int | None = None
    camera: str = "overview"
    names: dict = field(default_factory=dict)
    spec: mujoco.MjSpec | None = None
    sensors: dict = field(default_factory=dict)   # name -> slice of data.sensordata (see _add_sensors)
    warnings: list[str] = field(default_factory=list)
    init_qpos: np.ndarray | None = None
    init_ctrl: np.ndarray | None = None

    def reset(self) -> None:
        """Back to the initial state (robot at ``q_home``, gripper open, object at ``T_world_object``)."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.init_qpos
        self.data.ctrl[:] = self.init_ctrl
        mujoco.mj_forward(self.model, self.data)

    def ee_pose(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """``T_world_ee`` of the robot's ee frame (4x4)."""
        d = self.data if data is None else data
        T = np.eye(4)
        T[:3, :3] = d.site_xmat[self.ee_site].reshape(3, 3)
        T[:3, 3] = d.site_xpos[self.ee_site]
        return T

    def object_pose(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """``T_world_object`` now (4x4; the box base for ``box_open``)."""
        d = self.data if data is None else data
        T = np.eye(4)
        T[:3, :3] = d.xmat[self.object_body].reshape(3, 3)
        T[:3, 3] = d.xpos[self.object_body]
        return T

    def gripper_targets(self, g: float | np.ndarray) -> np.ndarray:
        """Finger joint targets for gripper commands ``g`` (0 open .. 1 closed): (..., n_fingers)."""
        g = np.clip(np.asarray(g, float), 0.0, 1.0)[..., None]
        return self.gripper_open + g * (self.gripper_closed - self.gripper_open)

    def set_robot_state(self, q_arm: np.ndarray, gripper: float = 0.0, data: mujoco.MjData | None = None) -> None:
        """Put the robot at ``q_arm`` with the gripper at command ``gripper``, at rest, servos holding it."""
        d = self.data if data is None else data
        q_arm = np.asarray(q_arm, float)
        d.qpos[self.arm_qpos] = q_arm
        d.qvel[self.arm_dof] = 0.0
        d.ctrl[self.arm_act] = q_arm
        if len(self.gripper_act):
            qg = self.gripper_targets(gripper)
            d.qpos[self.gripper_qpos] = qg
            d.qvel[self.gripper_dof] = 0.0
            d.ctrl[self.gripper_act] = qg
        mujoco.mj_forward(self.model, d)


# --------------------------------------------------------------------------------------------------
# the robot
# --------------------------------------------------------------------------------------------------

def _share_dir() -> Path:
    return Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"


def _urdf_text(robot: Any) -> str:
    text = getattr(robot, "urdf_text", None)
    if not text:
        text = Path(robot.urdf_path).read_text()
    # package:// paths (if any are left) resolve against the example-robot-data share directory
    share = str(_share_dir())
    text = text.replace("package://", share + "/")
    base = str(Path(getattr(robot, "urdf_path", ".")).resolve().parent)

    def absolute(m: re.Match) -> str:
        f = m.group(2)
        if not os.path.isabs(f) and "://" not in f:
            f = os.path.normpath(os.path.join(base, f))
        return f'{m.group(1)}"{f}"'

    return re.sub(r'(filename\s*=\s*)"([^"]+)"', absolute, text)


def _gripper_fields(robot: Any) -> tuple[list[str], np.ndarray, np.ndarray]:
    g = getattr(robot, "gripper", None)
    if g is None or not getattr(g, "joints", None):
        return [], np.zeros(0), np.zeros(0)
    joints = list(g.joints)
    n = len(joints)
    op = np.broadcast_to(np.asarray(g.open, float), (n,)).copy()
    cl = np.broadcast_to(np.asarray(g.closed, float), (n,)).copy()
    return joints, op, cl


def _arm_gains(effort: float) -> tuple[float, float]:
    """Position-servo gains from the joint's effort limit: kp 4500 / kv 450 for the Panda's big joints
    (87 N m), 2000 / 200 for the wrist (12 N m), as in MuJoCo Menagerie's Panda."""
    kp = float(np.clip(50.0 * effort, 2000.0, 6000.0)) if effort > 0 else 3000.0
    return kp, 0.1 * kp


def _add_robot(spec: mujoco.MjSpec, robot: Any, gripper_joints: list[str]) -> dict:
    """Configure the URDF-made spec in place: base pose, gravity compensation, collision classes, actuators."""
    T = np.asarray(getattr(robot, "T_world_robot", np.eye(4)), float)
    if not is_rigid(T):
        raise SettingsError("T_world_robot is not a rigid 4x4 transform: fix the robot model's base pose")
    roots = [b for b in spec.worldbody.bodies]
    for b in roots:                                   # compose the base pose with each root's own pose
        R_b = np.zeros(9)
        mujoco.mju_quat2Mat(R_b, np.asarray(b.quat, float))
        T_b = np.eye(4)
        T_b[:3, :3] = R_b.reshape(3, 3)
        T_b[:3, 3] = b.pos
        b.pos, b.quat = _pose(T @ T_b)
    robot_bodies = [b for b in spec.bodies if b.name != "world"]
    for b in robot_bodies:
        b.gravcomp = 1.0                              # the robot controller compensates its own gravity
    for g in spec.geoms:
        g.contype, g.conaffinity = ROBOT_CONTYPE, ROBOT_CONAFFINITY
        g.rgba = [0.85, 0.85, 0.87, 1.0]
        g.group = 1
        g.condim = 4
    ee = getattr(robot, "ee_frame", None)
    try:
        ee_body = spec.body(ee) if ee else None
    except Exception:
        ee_body = None
    if ee_body is None:
        raise SettingsError(f"the robot's ee frame {ee!r} is not a link of its URDF: fix RobotModel.ee_frame")
    ee_body.add_site(name="ee", size=[0.005, 0, 0], rgba=[1, 0.2, 0.2, 0.6], group=4)

    arm = list(robot.arm_joints)
    out = {"arm_kp": [], "arm_kv": []}
    for name in arm:
        j = spec.joint(name)
        if j is None:
            raise SettingsError(f"arm joint {name!r} is not in the URDF: fix RobotModel.arm_joints")
        j.armature = 0.1
        j.damping = [0.05, 0.0, 0.0]
        j.frictionloss = 0.0
        effort = float(j.actfrcrange[1]) if j.actfrclimited else 0.0
        kp, kv = _arm_gains(effort)
        a = spec.add_actuator(name=f"act_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=kp, kv=kv)
        if effort > 0:
            a.forcelimited = True
            a.forcerange = [-effort, effort]
        out["arm_kp"].append(kp)
        out["arm_kv"].append(kv)
    # The finger mimic arrives as a joint equality: replace it with one actuator per finger.
    for e in list(spec.equalities):
        if e.type == mujoco.mjtEq.mjEQ_JOINT and (e.name1 in gripper_joints or e.name2 in gripper_joints):
            spec.delete(e)
    finger_bodies = []
    for name in gripper_joints:
        j = spec.joint(name)
        if j is None:
            raise SettingsError(f"gripper joint {name!r} is not in the URDF: fix RobotModel.gripper.joints")
        j.armature = 0.01
        j.damping = [2.0, 0.0, 0.0]
        a = spec.add_actuator(name=f"act_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=GRIPPER_KP, kv=GRIPPER_KV)
        a.forcelimited = True
        a.forcerange = [-GRIPPER_FORCE, GRIPPER_FORCE]
        finger_bodies.append(j.parent.name)
        for g in j.parent.geoms:
            g.friction = FINGER_FRICTION
            g.rgba = [0.25, 0.25, 0.28, 1.0]
    # Joints that are neither arm nor gripper joints are held where the robot model says.
    for name, value in dict(getattr(robot, "fixed_joints", {}) or {}).items():
        j = spec.joint(name)
        if j is None:
            continue
        j.armature = 0.01
        j.damping = [1.0, 0.0, 0.0]
        a = spec.add_actuator(name=f"hold_{name}", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_position(kp=2000.0, kv=50.0)
        out.setdefault("fixed", {})[name] = float(value)
    out["finger_bodies"] = finger_bodies
    out["robot_bodies"] = [b.name for b in robot_bodies]
    return out


# --------------------------------------------------------------------------------------------------
# environment and objects
# --------------------------------------------------------------------------------------------------

def _material(spec: mujoco.MjSpec, name: str, rgba, specular=0.2, shininess=0.2) -> str:
    spec.add_material(name=name, rgba=list(rgba), specular=specular, shininess=shininess)
    return name


def _add_environment(spec: mujoco.MjSpec, table_height: float, robot_T: np.ndarray, obj_xy: np.ndarray,
                     extra: dict) -> None:
    wb = spec.worldbody
    col = dict(contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    tex = spec.add_texture(name="grid", type=mujoco.mjtTexture.mjTEXTURE_2D,
                           builtin=mujoco.mjtBuiltin.mjBUILTIN_CHECKER, width=256, height=256,
                           rgb1=[0.42, 0.43, 0.45], rgb2=[0.36, 0.37, 0.39])
    floor = spec.add_material(name="floor", texrepeat=[8, 8], reflectance=0.0)
    floor.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = tex.name
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[4, 4, 0.05], material="floor",
                friction=[1.0, 0.005, 0.0001], **col)
    # The table: by default the synthetic demonstrations' table (1.4 x 0.9 m centred below the world
    # origin); ``extra["table_center"]`` / ``extra["table_size"]`` override it.
    cx, cy = np.asarray(extra.get("table_center", [0.0, 0.0]), float)[:2]
    sx, sy = np.asarray(extra.get("table_size", [1.4, 0.9]), float)[:2]
    th = 0.04
    _material(spec, "table", [0.62, 0.47, 0.32, 1], specular=0.15)
    wb.add_geom(name="table", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, th / 2],
                pos=[cx, cy, table_height - th / 2], material="table", friction=[0.6, 0.005, 0.0001], **col)
    _material(spec, "leg", [0.25, 0.22, 0.2, 1])
    lh = max(table_height - th, 0.01)
    for ex in (-1, 1):
        for ey in (-1, 1):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.025, 0.025, lh / 2],
                        pos=[cx + ex * (sx / 2 - 0.05), cy + ey * (sy / 2 - 0.05), lh / 2], material="leg",
                        contype=0, conaffinity=0, group=1)
    # A pedestal under the robot's base when it stands off the table.
    bx, by, bz = robot_T[:3, 3]
    on_table = abs(bx - cx) < sx / 2 and abs(by - cy) < sy / 2 and abs(bz - table_height) < 0.01
    if bz > 0.05 and not on_table:
        _material(spec, "pedestal", [0.3, 0.3, 0.32, 1])
        wb.add_geom(name="pedestal", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.11, (bz - 0.002) / 2, 0],
                    pos=[bx, by, (bz - 0.002) / 2], material="pedestal", contype=0, conaffinity=0, group=1)
    # Lights and a camera looking at the workspace (between the robot's base and the object).
    c = np.array([0.5 * (bx + obj_xy[0]), 0.5 * (by + obj_xy[1]), table_height + 0.1])   # light placement
    wb.add_light(name="key", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[c[0], c[1] - 1, 3],
                 dir=[0.1, 0.3, -1], diffuse=[0.7, 0.7, 0.7], specular=[0.2, 0.2, 0.2], castshadow=False)
    wb.add_light(name="fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[c[0], c[1] + 1, 3],
                 dir=[-0.2, -0.3, -1], diffuse=[0.3, 0.3, 0.3], specular=[0, 0, 0], castshadow=False)
    # "overview": from the object's side of the table, looking past the object at the robot (like the
    # demonstration camera, which faces the demonstrator), raised and a little off-axis.
    d = np.array([obj_xy[0] - bx, obj_xy[1] - by])
    u = d / max(np.linalg.norm(d), 1e-6)
    side = np.array([-u[1], u[0]])
    tgt = np.array([0.65 * obj_xy[0] + 0.35 * bx, 0.65 * obj_xy[1] + 0.35 * by, table_height + 0.25])
    eye = tgt + np.array([u[0] * 1.15 + side[0] * 0.5, u[1] * 1.15 + side[1] * 0.5, 0.5])
    T_wc = look_at(eye, tgt)
    R_mj = T_wc[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    wb.add_camera(name="overview", pos=eye.tolist(), quat=_quat(R_mj).tolist(), fovy=50)


def _set_mass(geoms: list, total: float) -> None:
    vol = []
    for g in geoms:
        s = np.asarray(g.size, float)
        if g.type == mujoco.mjtGeom.mjGEOM_BOX:
            vol.append(8 * s[0] * s[1] * s[2])
        elif g.type == mujoco.mjtGeom.mjGEOM_CYLINDER:
            vol.append(np.pi * s[0] ** 2 * 2 * s[1])
        elif g.type == mujoco.mjtGeom.mjGEOM_SPHERE:
            vol.append(4 / 3 * np.pi * s[0] ** 3)
        elif g.type == mujoco.mjtGeom.mjGEOM_CAPSULE:
            vol.append(np.pi * s[0] ** 2 * (2 * s[1] + 4 / 3 * s[0]))
        else:
            vol.append(4 / 3 * np.pi * np.prod(s[:3]))
    rho = total / max(sum(vol), 1e-9)
    for g in geoms:
        g.density = rho


def _obj_col(**kw) -> dict:
    """Collision geom attributes of the object; drawn (group 1) when it has a material, else a hidden proxy."""
    d = dict(contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, friction=OBJECT_FRICTION, condim=4, group=3,
             rgba=[0.5, 0.5, 0.5, 0.3])
    d.update(kw)
    if "material" in kw:
        d.pop("rgba")
        d["group"] = 1
    return d


VIS = dict(contype=0, conaffinity=0, group=1, density=0.0)


def _add_plush(body, size, mass: float, spec, off=(0.0, 0.0)) -> list:
    L, W, H = size
    ox, oy = off
    _material(spec, "plush", [0.35, 0.68, 0.3, 1], specular=0.02, shininess=0.05)
    _material(spec, "plush_eye", [0.05, 0.05, 0.05, 1], specular=0.6, shininess=0.8)
    g = body.add_geom(name="object_collision", type=mujoco.mjtGeom.mjGEOM_BOX, size=[L / 2, W / 2, H / 2],
                      pos=[ox, oy, H / 2], **_obj_col(solref=PLUSH_SOLREF, solimp=PLUSH_SOLIMP), mass=mass)
    E = mujoco.mjtGeom.mjGEOM_ELLIPSOID
    # drawn as a toy: a body ellipsoid, a head at +x, stubby legs, eyes (visual only, no mass)
    bx, by, bz = 0.32 * L, 0.5 * W, 0.36 * H
    body.add_geom(type=E, size=[bx, by, bz], pos=[ox - 0.12 * L, oy, bz + 0.04 * H], material="plush", **VIS)
    hr = min(0.2 * L, 0.45 * W, 0.3 * H)
    hx = ox + 0.5 * L - hr
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[hr, 0, 0], pos=[hx, oy, H - hr], material="plush", **VIS)
    for sy in (-1, 1):
        body.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.14 * hr, 0, 0],
                      pos=[hx + 0.9 * hr, oy + sy * 0.35 * hr, H - 0.8 * hr], material="plush_eye", **VIS)
        for sx in (-1, 1):
            body.add_geom(type=E, size=[0.1 * L, 0.2 * W, 0.12 * H],
                          pos=[ox - 0.12 * L + sx * 0.2 * L, oy + sy * 0.3 * W, 0.12 * H], material="plush", **VIS)
    return [g]


def _add_cube(body, size, mass: float, spec, off=(0.0, 0.0)) -> list:
    L, W, H = size
    ox, oy = off
    _material(spec, "cube", [0.25, 0.45, 0.8, 1], specular=0.2)
    g = body.add_geom(name="object_collision", type=mujoco.mjtGeom.mjGEOM_BOX, size=[L / 2, W / 2, H / 2],
                      pos=[ox, oy, H / 2], **_obj_col(material="cube"), mass=mass)
    s = 0.7 * min(L, W)
    _material(spec, "tag", [0.95, 0.95, 0.95, 1])
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[s / 2, s / 2, 0.0003], pos=[ox, oy, H + 0.0003],
                  material="tag", **VIS)
    return [g]


#: the rigid shapes a pick-and-place object can have (``extra["shape"]``; synth's names mapped by
#: :data:`SHAPE_ALIASES`); "plush" is the soft toy (the default)
RIGID_SHAPES = ("cube", "cylinder", "cup", "bottle", "sphere")
SHAPE_ALIASES = {"toy": "plush", "box": "cube"}
RIGID_FRICTION = [0.6, 0.005, 0.0001]        # smooth plastic / ceramic against the finger pads
RIGID_DENSITY = {"cube": 500.0, "cylinder": 500.0, "cup": 300.0, "bottle": 350.0, "sphere": 350.0}   # kg/m^3
RIGID_MASS_RANGE = (0.03, 0.6)                # kg
CUP_WALL_M = 0.004                             # a mug's wall and bottom (m)
CUP_SEGMENTS = 16                              # flat staves making its round wall


def rigid_mass(shape: str, size) -> float:
    """A plausible mass (kg) of a rigid ``shape`` of extent ``size`` [x, y, z] m: its bounding volume times
    :data:`RIGID_DENSITY` (a mug or bottle counts as partly hollow), clipped to :data:`RIGID_MASS_RANGE`."""
    L, W, H = (float(v) for v in size)
    vol = {"sphere": np.pi / 6 * L ** 3, "cube": L * W * H}.get(shape, np.pi / 4 * W * W * H)
    return float(np.clip(RIGID_DENSITY[shape] * vol, *RIGID_MASS_RANGE))


def _add_rigid(body, shape: str, size, mass: float, spec, off=(0.0, 0.0)) -> list:
    """A rigid, smooth object: a cube (box of ``size``), a cylinder (diameter ``size[1]``, height
    ``size[2]``), a cup (hollow: that cylinder's bottom and wall, open at the top, so a finger can go
    inside its rim, plus a handle along +x filling ``size[0]``), a bottle (body,
    shoulder and a narrower neck), a sphere (diameter ``size[0]``). Stiff contacts; its friction
    (:data:`RIGID_FRICTION`) wins over the finger pads' (geom priority), so a grasp must hold by squeeze,
    not by a sticky pad."""
    L, W, H = (float(v) for v in size)
    ox, oy = off
    _material(spec, "rigid", [0.85, 0.55, 0.2, 1], specular=0.5, shininess=0.6)
    kw = _obj_col(material="rigid", friction=RIGID_FRICTION, priority=1)
    C, B = mujoco.mjtGeom.mjGEOM_CYLINDER, mujoco.mjtGeom.mjGEOM_BOX
    if shape == "cube":
        geoms = [body.add_geom(name="object_collision", type=B, size=[L / 2, W / 2, H / 2], pos=[ox, oy, H / 2], **kw)]
    elif shape == "sphere":
        geoms = [body.add_geom(name="object_collision", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[L / 2, 0, 0],
                               pos=[ox, oy, L / 2], **kw)]
    elif shape == "bottle":
        r, hb = W / 2, 0.72 * H
        geoms = [body.add_geom(name="object_collision", type=C, size=[r, hb / 2, 0], pos=[ox, oy, hb / 2], **kw),
                 body.add_geom(name="object_neck", type=C, size=[0.45 * r, (H - hb) / 2, 0],
                               pos=[ox, oy, hb + (H - hb) / 2], **kw)]
    elif shape == "cup":                        # hollow: a bottom and a wall of CUP_SEGMENTS staves
        r, t = W / 2, CUP_WALL_M
        geoms = [body.add_geom(name="object_collision", type=C, size=[r, t / 2, 0], pos=[ox, oy, t / 2], **kw)]
        half = r * np.tan(np.pi / CUP_SEGMENTS) + 0.001
        for k in range(CUP_SEGMENTS):
            a = 2 * np.pi * k / CUP_SEGMENTS
            geoms.append(body.add_geom(name=f"object_wall{k}", type=B, size=[t / 2, half, H / 2],
                                       pos=[ox + (r - t / 2) * np.cos(a), oy + (r - t / 2) * np.sin(a), H / 2],
                                       quat=[np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)], **kw))
        if L > W + 0.01:
            hw = L - W                             # the handle: a loop outside the wall along +x
            geoms.append(body.add_geom(name="object_handle", type=B, size=[hw / 2, 0.006, 0.26 * H],
                                       pos=[ox + r + hw / 2 - 0.003, oy, 0.52 * H], **kw))
    else:                                       # cylinder: a can
        geoms = [body.add_geom(name="object_collision", type=C, size=[W / 2, H / 2, 0], pos=[ox, oy, H / 2], **kw)]
    _set_mass(geoms, mass)
    return geoms


def _add_box(body, size, mass: float, spec, extra: dict) -> tuple[list, Any, Any]:
    """The box of ``studio.synth.tasks.add_box``: 6 mm walls, a lid hinged at -x, a bar handle near +x."""
    L, W, H = size
    t = 0.006
    _material(spec, "box", [0.72, 0.22, 0.16, 1], specular=0.1)
    _material(spec, "handle", [0.85, 0.82, 0.75, 1], specular=0.5, shininess=0.6)
    B = mujoco.mjtGeom.mjGEOM_BOX
    base_kw = _obj_col(material="box", friction=[0.6, 0.005, 0.0001], condim=3)
    geoms = [body.add_geom(name="object_bottom", type=B, size=[L / 2, W / 2, t / 2], pos=[0, 0, t / 2], **base_kw)]
    hw, zw = (H - t) / 2, t + (H - t) / 2     # walls stand on the bottom: only the bottom touches the table
    for sx in (-1, 1):
        geoms.append(body.add_geom(name=f"object_wallx{sx}", type=B, size=[t / 2, W / 2, hw],
                                   pos=[sx * (L - t) / 2, 0, zw], **base_kw))
    for sy in (-1, 1):
        geoms.append(body.add_geom(name=f"object_wally{sy}", type=B, size=[L / 2, t / 2, hw],
                                   pos=[0, sy * (W - t) / 2, zw], **base_kw))
    _set_mass(geoms, mass)
    lid = body.add_body(name="lid", pos=[-L / 2, 0, H])
    hinge = lid.add_joint(name="lid_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0],
                          range=[0, float(extra.get("lid_max", LID_MAX))],
                          damping=[LID_DAMPING, 0, 0], frictionloss=LID_FRICTION, armature=0.0005)
    hinge.limited = mujoco.mjtLimited.mjLIMITED_TRUE
    lt = 0.01
    lid_kw = dict(base_kw)
    lid_geoms = [lid.add_geom(name="object_lid", type=B, size=[L / 2 + 0.004, W / 2 + 0.004, lt / 2],
                              pos=[L / 2, 0, lt / 2], **lid_kw)]
    info = dict(extra.get("box", {}))
    hx = float(info.get("handle_in_lid", [L - 0.035])[0])
    bar_h = 0.032
    hl = min(0.11, W - 0.04)
    hkw = _obj_col(material="handle", condim=4)
    for sy in (-1, 1):
        lid_geoms.append(lid.add_geom(name=f"object_post{sy}", type=mujoco.mjtGeom.mjGEOM_CYLINDER,
                                      size=[0.006, bar_h / 2, 0], pos=[hx, sy * hl / 2, lt + bar_h / 2], **hkw))
    R = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], float)
    handle = lid.add_geom(name="object_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.0095, hl / 2, 0],
                          pos=[hx, 0, lt + bar_h], quat=_quat(R).tolist(), **hkw)
    lid_geoms.append(handle)
    _set_mass(lid_geoms, float(extra.get("lid_mass", 0.12)))
    return geoms + lid_geoms, lid, hinge


def _add_object(spec: mujoco.MjSpec, body, task: str, size: list[float], extra: dict) -> None:
    """The demonstrated object's geoms on ``body`` (see :func:`build_sim_scene` for ``extra``)."""
    shape = SHAPE_ALIASES.get(str(extra.get("shape", "plush")), str(extra.get("shape", "plush")))
    if task == "pick_place" and shape not in ("plush", *RIGID_SHAPES):
        raise SettingsError(f"unknown object shape {shape!r}: use plush or one of {', '.join(RIGID_SHAPES)}")
    rigid = task == "pick_place" and shape in RIGID_SHAPES
    mass = float(extra.get("mass", rigid_mass(shape, size) if rigid else OBJECT_MASS[task]))
    off = [float(v) for v in np.asarray(extra.get("object_offset", [0.0, 0.0]), float).reshape(-1)[:2]]
    if rigid:
        _add_rigid(body, shape, size, mass, spec, off)
    elif task == "pick_place":
        _add_plush(body, size, mass, spec, off)
    elif task == "tongs":
        _add_cube(body, size, mass, spec, off)
    else:
        _add_box(body, size, mass, spec, extra)


# --------------------------------------------------------------------------------------------------
# the scene
# --------------------------------------------------------------------------------------------------

def build_sim_scene(robot: Any, task: str, table_height: float, T_world_object: np.ndarray,
                    object_size: list[float], extra: dict | None = None) -> SimScene:
    """The physics scene of one demonstration (see the module docstring).

    ``robot``: a :class:`studio.robot.models.RobotModel` (urdf_text or urdf_path, ee_frame, arm_joints,
    gripper, q_home, T_world_robot). ``T_world_object``: the object frame at the start (bottom-face centre,
    z up); only its yaw is kept, the object is stood upright on the table top. ``object_size``: [x, y, z]
    extent (m). ``extra``: optional ``table_center`` [x, y], ``table_size`` [x, y], ``mass`` (kg),
    ``object_offset`` [dx, dy] (the extent's centre in the object frame, m; pick_place and tongs),
    ``shape`` (pick_place: ``plush``, the default, or a rigid ``cube``, ``cylinder``, ``cup``, ``bottle``,
    ``sphere``: see :func:`_add_rigid`; mass from :func:`rigid_mass` unless ``mass`` is given),
    ``lid_mass`` (kg), ``box`` (synth's ``sc.info["object"]`` for ``box_open``: ``handle_in_lid``),
    ``lid_angle`` (initial, rad), ``lid_max`` (the hinge's stop, rad, default 125 deg), ``riser_m`` (the
    object stands on a block this high, fixed to the table; m), ``width`` /
    ``height`` (largest video size, default 640x480).
    """
    extra = dict(extra or {})
    if task not in TASKS:
        raise SettingsError(f"unknown task {task!r}: use one of {', '.join(TASKS)}")
    size = [float(s) for s in np.asarray(object_size, float).reshape(-1)[:3]]
    if len(size) != 3 or not all(np.isfinite(size)) or min(size) <= 0.005 or max(size) > 1.0:
        raise SettingsError(f"object_size {object_size} must be three extents between 5 mm and 1 m")
    T_obj = np.asarray(T_world_object, float)
    if not is_rigid(T_obj):
        raise SettingsError("T_world_object is not a rigid 4x4 transform")
    if not np.isfinite(table_height):
        raise SettingsError("table_height is not a number: run perception (table plane) first")

    gripper_joints, g_open, g_closed = _gripper_fields(robot)
    try:
        spec = mujoco.MjSpec.from_string(_urdf_text(robot))
    except ValueError as e:
        raise SettingsError(f"MuJoCo cannot load the robot's URDF: {e}") from e
    spec.modelname = f"studio_sim_{task}"
    spec.compiler.discardvisual = False
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_ELLIPTIC
    spec.option.impratio = 5.0
    spec.visual.global_.offwidth = int(max(640, extra.get("width", 640)))
    spec.visual.global_.offheight = int(max(480, extra.get("height", 480)))
    spec.visual.quality.shadowsize = 0
    spec.visual.map.znear = 0.01
    info = _add_robot(spec, robot, gripper_joints)
    T_robot = np.asarray(getattr(robot, "T_world_robot", np.eye(4)), float)

    # The object stands upright on the table top with the demonstrated yaw, 1 mm above it (it settles).
    yaw = float(np.arctan2(T_obj[1, 0], T_obj[0, 0]))
    c, s = np.cos(yaw), np.sin(yaw)
    T0 = np.eye(4)
    T0[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    riser = float(extra.get("riser_m", 0.0) or 0.0)
    T0[:3, 3] = [T_obj[0, 3], T_obj[1, 3], table_height + riser + 0.001]
    _add_environment(spec, table_height, T_robot, T0[:2, 3], extra)
    if riser > 0:                    # the object stands on a block fixed to the table
        _material(spec, "riser", [0.55, 0.5, 0.42, 1], specular=0.1)
        spec.worldbody.add_geom(name="riser", type=mujoco.mjtGeom.mjGEOM_BOX,
                                size=[size[0] / 2 + 0.03, size[1] / 2 + 0.03, riser / 2],
                                pos=[T0[0, 3], T0[1, 3], table_height + riser / 2], quat=_quat(T0[:3, :3]).tolist(),
                                material="riser", friction=[0.6, 0.005, 0.0001], contype=WORLD_CONTYPE,
                                conaffinity=WORLD_CONAFFINITY)
    pos, q = _pose(T0)
    body = spec.worldbody.add_body(name="object", pos=pos, quat=q)
    body.add_freejoint(name="object_free")
    _add_object(spec, body, task, size, extra)

    sensors = _add_sensors(spec, robot, gripper_joints, info["finger_bodies"], task)
    q_home = np.asarray(getattr(robot, "q_home", np.zeros(len(robot.arm_joints))), float)
    try:
        model = spec.compile()
    except ValueError as e:
        raise SettingsError(f"the simulation scene does not compile: {e}") from e
    data = mujoco.MjData(model)
    arm_j = [model.joint(n).id for n in robot.arm_joints]
    grip_j = [model.joint(n).id for n in gripper_joints]
    obj_id = model.body("object").id
    free_q = int(model.jnt_qposadr[model.joint("object_free").id])
    obj_geoms = np.array([g for g in range(model.ngeom) if model.geom_contype[g] and
                          _is_under(model, int(model.geom_bodyid[g]), obj_id)], dtype=int)
    finger_geoms = [np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] == model.jnt_bodyid[j]
                              and model.geom_contype[g]], dtype=int) for j in grip_j]
    sc = SimScene(
        model=model, data=data, robot=robot, task=task, table_height=float(table_height), T_world_object=T0,
        object_size=size, arm_joint_names=list(robot.arm_joints),
        arm_qpos=np.array([model.jnt_qposadr[j] for j in arm_j], int),
        arm_dof=np.array([model.jnt_dofadr[j] for j in arm_j], int),
        arm_act=np.array([model.actuator(f"act_{n}").id for n in robot.arm_joints], int),
        arm_kp=np.array(info["arm_kp"]), arm_kv=np.array(info["arm_kv"]),
        gripper_joint_names=gripper_joints,
        gripper_qpos=np.array([model.jnt_qposadr[j] for j in grip_j], int),
        gripper_dof=np.array([model.jnt_dofadr[j] for j in grip_j], int),
        gripper_act=np.array([model.actuator(f"act_{n}").id for n in gripper_joints], int),
        gripper_open=g_open, gripper_closed=g_closed, gripper_kp=GRIPPER_KP, gripper_kv=GRIPPER_KV,
        ee_site=model.site("ee").id, object_body=obj_id, object_qpos=free_q, object_geoms=obj_geoms,
        finger_geoms=finger_geoms, spec=spec, sensors=_sensor_slices(model, sensors),
        names={"object_body": "object", "ee_site": "ee", "finger_bodies": info["finger_bodies"],
               "arm_actuators": [f"act_{n}" for n in robot.arm_joints],
               "gripper_actuators": [f"act_{n}" for n in gripper_joints], "camera": "overview"},
    )
    if task == "box_open":
        sc.lid_joint = model.joint("lid_hinge").id
        sc.lid_qpos = int(model.jnt_qposadr[sc.lid_joint])
        sc.lid_body = model.body("lid").id
        sc.handle_geom = model.geom("object_handle").id
        sc.names.update(lid_joint="lid_hinge", lid_body="lid", handle_geom="object_handle")
    # The initial state (``reset`` returns to it): robot at home, gripper open, object in place.
    mujoco.mj_resetData(model, data)
    for name, value in info.get("fixed", {}).items():
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = value
        data.ctrl[model.actuator(f"hold_{name}").id] = value
    sc.set_robot_state(q_home if len(q_home) == len(arm_j) else np.zeros(len(arm_j)), 0.0)
    data.qpos[free_q:free_q + 3] = pos
    data.qpos[free_q + 3:free_q + 7] = q
    if sc.lid_qpos is not None:
        data.qpos[sc.lid_qpos] = float(extra.get("lid_angle", 0.0))
    mujoco.mj_forward(model, data)
    g = getattr(robot, "gripper", None)
    opening = float(getattr(g, "max_opening_m", 0.0) or 0.0)
    if task != "box_open" and opening > 0 and min(size[0], size[1]) > opening:
        sc.warnings.append(f"the object ({100 * min(size[0], size[1]):.1f} cm across its narrow side) is wider "
                           f"than the gripper opens ({100 * opening:.1f} cm)")
    if not gripper_joints:
        sc.warnings.append(f"robot {getattr(robot, 'name', '')!r} has no gripper joints: it cannot grasp")
    sc.init_qpos = data.qpos.copy()
    sc.init_ctrl = data.ctrl.copy()
    return sc


S = mujoco.mjtSensor
O = mujoco.mjtObj
CONTACT_FOUND, CONTACT_FORCE, REDUCE_NETFORCE = 1, 2, 3


def _add_sensors(spec: mujoco.MjSpec, robot: Any, gripper_joints: list[str], finger_bodies: list[str],
                 task: str) -> list[str]:
    """Everything ``execute`` records, as sensors (one copy of ``data.sensordata`` per step):
    object pose, ee pose, joint positions, lid angle, and contact sensors (count of contacts, net force)
    finger i - object, robot - object, robot - table, robot - floor."""
    names = []

    def add(name, type_, objtype, objname, reftype=O.mjOBJ_UNKNOWN, refname="", intprm=None):
        se = spec.add_sensor(name=name, type=type_, objtype=objtype, objname=objname)
        if refname:
            se.reftype, se.refname = reftype, refname
        if intprm is not None:
            se.intprm = intprm
        names.append(name)

    add("s_obj_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_XBODY, "object")
    add("s_obj_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_XBODY, "object")
    add("s_ee_pos", S.mjSENS_FRAMEPOS, O.mjOBJ_SITE, "ee")
    add("s_ee_quat", S.mjSENS_FRAMEQUAT, O.mjOBJ_SITE, "ee")
    for j in robot.arm_joints:
        add(f"s_q_{j}", S.mjSENS_JOINTPOS, O.mjOBJ_JOINT, j)
    for j in gripper_joints:
        add(f"s_q_{j}", S.mjSENS_JOINTPOS, O.mjOBJ_JOINT, j)
    if task == "box_open":
        add("s_lid", S.mjSENS_JOINTPOS, O.mjOBJ_JOINT, "lid_hinge")
    for i, b in enumerate(finger_bodies):
        add(f"s_finger{i}", S.mjSENS_CONTACT, O.mjOBJ_BODY, b, O.mjOBJ_XBODY, "object",
            [CONTACT_FOUND | CONTACT_FORCE, REDUCE_NETFORCE, 1])
    root = spec.joint(robot.arm_joints[0]).parent.name          # the first moving link: the robot's subtree
    add("s_robot_obj", S.mjSENS_CONTACT, O.mjOBJ_XBODY, root, O.mjOBJ_XBODY, "object",
        [CONTACT_FOUND, REDUCE_NETFORCE, 1])
    add("s_robot_table", S.mjSENS_CONTACT, O.mjOBJ_XBODY, root, O.mjOBJ_GEOM, "table",
        [CONTACT_FOUND, REDUCE_NETFORCE, 1])
    add("s_robot_floor", S.mjSENS_CONTACT, O.mjOBJ_XBODY, root, O.mjOBJ_GEOM, "floor",
        [CONTACT_FOUND, REDUCE_NETFORCE, 1])
    return names


def _sensor_slices(model: mujoco.MjModel, names: list[str]) -> dict:
    out = {}
    for n in names:
        sid = model.sensor(n).id
        a = int(model.sensor_adr[sid])
        out[n] = slice(a, a + int(model.sensor_dim[sid]))
    return out


def _is_under(model: mujoco.MjModel, b: int, root: int) -> bool:
    while b > 0:
        if b == root:
            return True
        b = int(model.body_parentid[b])
    return False


def scene_args_from_ground_truth(gt: dict) -> dict:
    """``build_sim_scene`` keyword arguments (all but ``robot``) from a synthetic bundle's ``ground_truth.json``:
    the task, table height, the object's first pose and its true size (the plush toy's collision box
    fitted to its body and head, the box's handle position)."""
    task = gt.get("task")
    obj = dict((gt.get("scene") or {}).get("object") or {})
    if task not in TASKS or "size" not in obj or not gt.get("T_world_object"):
        raise SettingsError("ground truth without task, object size or object poses: not a synthetic bundle")
    size = [float(v) for v in obj["size"]]
    extra: dict = {}
    if task == "pick_place" and obj.get("shape") not in (None, "toy", "plush"):
        extra["shape"] = str(obj["shape"])      # a rigid shape of the wide distribution, its true extent
    elif task == "pick_place" and "scale" in obj:
        s = float(obj["scale"])                      # studio.synth.tasks.add_plush: body +-bx, head to bx + 1.2 hr
        bx, hr = 0.052 * s, 0.029 * s
        size[0] = 2 * bx + 1.2 * hr
        extra["object_offset"] = [0.6 * hr, 0.0]
    if task == "box_open":
        extra["box"] = {k: obj[k] for k in ("handle_in_lid", "hinge_in_box") if k in obj}
    if float(obj.get("riser_m", 0.0) or 0.0) > 0:
        extra["riser_m"] = float(obj["riser_m"])        # the wide distribution's box on a block
    return {"task": task, "table_height": float(gt["table_height"]),
            "T_world_object": np.asarray(gt["T_world_object"][0], float), "object_size": size, "extra": extra}
