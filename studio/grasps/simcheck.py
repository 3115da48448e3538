"""A MuJoCo test of one parallel-jaw grasp on a synthetic demonstration's true object, independent of any arm.

The scene (built from a bundle's ``ground_truth.json``, see :mod:`studio.synth.tasks` for the shapes):

- a table (a box whose top is at ``table_height``), the object at its pose of frame 0 as a free body with
  its *true* collision geometry: the plush toy's ellipsoids (body, head, ears, legs; soft contacts, the
  toy gives ~3 mm, 0.10 kg), the box with 6 mm walls (0.5 kg, free: it can be pushed) and its lid on the
  -x hinge (0.12 kg, damping 0.01 N m s/rad, friction 0.005 N m) with the bar handle on two posts, or the
  tongs' cube (0.08 kg);
- a free-floating parallel gripper with the geometry of :class:`GripperGeometry` (two finger boxes whose
  inner pads are ``max_opening_m`` apart when open, a palm box behind them), gravity-compensated and
  welded to a mocap target (a 6-DoF base servo), fingers on slide joints coupled to move symmetrically (as
  the Panda hand's), each pushed by a force motor (``finger_force_n``, default 35 N each: the Panda hand's
  70 N continuous grasping force shared by its two fingers) with viscous damping (closing at ~0.1 m/s).

Friction: finger pads 1.0 (rubber), plush 0.8, cardboard box 0.6, cube 0.6, table 0.5 (MuJoCo takes the
larger of the two geoms' coefficients); torsional friction 5 mm, elliptic cones; 2 ms steps.

The script (world frame, z up, metres, seconds): the gripper waits open at the pre-grasp ``pregrasp_m``
(10 cm) back along its approach axis (ee z) while the object settles (0.3 s); approaches to the grasp
pose (0.6 s, minimum jerk) and dwells 0.1 s; closes (until the fingers stop: on the object or at their
stop, 0.3-2 s); then

- pick (``pick_place``, ``tongs``): lifts 10 cm straight up (1 s) and holds for 1 s. **Success**: the
  object's origin is at least 5 cm above its start during the whole 1 s hold and both fingers still touch it;
- box (``box_open``): turns about the lid's hinge axis (known from the truth, as the planner fits it from
  the demonstration) by 35 degrees along the opening arc (1.2 s) and holds 0.5 s. **Success**: the lid
  is open at least 20 degrees at the end, both fingers still touch the lid or its handle (they did not
  slip off), and the box base moved less than 2 cm.

Any grasp also fails when the pre-grasp pose already intersects the table or the object
(``pregrasp_collision``), when the gripper shoves the object more than 2 cm while approaching
(``knocked``), when the open gripper presses on the object with more than 10 N while approaching
(``collision``: it lands on the object instead of around it, e.g. across a side wider than the opening;
a real arm's collision reflex trips there), when it cannot reach the grasp pose because something is in the way (``blocked``: the
gripper is held more than 1.5 cm from its target), or when after closing not both fingers touch the object
(``missed``). Causes of a failed lift: ``dropped`` (the object was held after closing but fell or slid
below 5 cm), ``slipped`` (box: the fingers came off the handle), ``lid_not_opened``, ``box_pushed``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from studio.errors import StudioError
from studio.grasps.candidates import GripperGeometry
from studio.transforms import make_T

TIMESTEP = 0.002
FINGER_FORCE_N = 35.0
FINGER_DAMPING = 350.0        # N s/m: the fingers close at about FINGER_FORCE_N / FINGER_DAMPING = 0.1 m/s
PREGRASP_M = 0.10
LIFT_M = 0.10
LIFT_SUCCESS_M = 0.05
HOLD_S = 1.0
LID_TURN_DEG = 35.0
LID_SUCCESS_DEG = 20.0
KNOCK_M = 0.02
BLOCKED_M = 0.015
APPROACH_FORCE_N = 10.0       # a Franka arm's collision reflex trips at about this contact force
BOX_PUSH_M = 0.02

FRICTION = {"finger": "1.0 0.005 0.0001", "plush": "0.8 0.005 0.0001", "box": "0.6 0.005 0.0001",
            "cube": "0.6 0.005 0.0001", "table": "0.5 0.005 0.0001"}
PLUSH_SOL = 'solref="0.01 1" solimp="0.6 0.95 0.006 0.5 2"'


class SimCheckError(StudioError):
    """The ground truth cannot be turned into a grasp test (not a synthetic bundle's ground_truth.json)."""


@dataclass
class SimGraspResult:
    """Outcome of :func:`simulate_grasp`.

    success: the task's success test passed (module docstring). cause: 'ok' or the first failure cause.
    lift_m: the object's rise at the end (pick) / the lid handle's rise (box), m. min_hold_lift_m: the
    lowest rise during the hold (pick). lid_deg: the lid's angle at the end (box; None otherwise).
    approach_shift_m: how far the object moved before the fingers closed. closed_width_m: the distance
    between the pads after closing. detail: the numbers in words.
    """

    success: bool
    cause: str
    lift_m: float = 0.0
    min_hold_lift_m: float = 0.0
    lid_deg: float | None = None
    approach_shift_m: float = 0.0
    closed_width_m: float = 0.0
    detail: str = ""
    extra: dict = field(default_factory=dict)


def _f(v) -> str:
    return " ".join(f"{float(x):.6g}" for x in np.ravel(v))


def _quat(R: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, float).reshape(9))
    return q


def _object_xml(gt: dict) -> tuple[str, str]:
    """(body XML of the object at its frame-0 pose, kind 'plush' | 'box' | 'cube') from the ground truth."""
    task = gt.get("task")
    info = ((gt.get("scene") or {}).get("object")) or {}
    try:
        T = np.asarray(gt["T_world_object"][0], float)
    except (KeyError, IndexError, TypeError, ValueError):
        raise SimCheckError("ground_truth.json has no T_world_object poses: not a synthetic bundle; the MuJoCo "
                            "grasp check needs the true object (studio synth TASK --out DIR)") from None
    pose = f'pos="{_f(T[:3, 3])}" quat="{_f(_quat(T[:3, :3]))}"'
    if task == "pick_place":
        s = float(info.get("scale", 1.0))
        bx, by, bz, hr = 0.052 * s, 0.032 * s, 0.031 * s, 0.029 * s
        hx, hz = bx + 0.2 * hr, 2 * bz - 0.004
        c = f'class="plush"'
        g = [f'<geom {c} type="ellipsoid" size="{_f([bx, by, bz])}" pos="0 0 {bz:.6g}"/>',
             f'<geom {c} type="sphere" size="{hr:.6g}" pos="{hx:.6g} 0 {hz:.6g}"/>']
        for sy in (-1, 1):
            g.append(f'<geom {c} type="ellipsoid" size="{_f(np.array([0.007, 0.012, 0.016]) * s)}" '
                     f'pos="{_f([hx - 0.004, sy * 0.017 * s, hz + hr * 0.9])}"/>')
            for sx in (-1, 1):
                g.append(f'<geom {c} type="ellipsoid" size="{_f(np.array([0.014, 0.012, 0.010]) * s)}" '
                         f'pos="{_f([sx * 0.032 * s, sy * 0.022 * s, 0.010 * s])}"/>')
        vol = [4 / 3 * np.pi * bx * by * bz, 4 / 3 * np.pi * hr ** 3]
        rho = 0.10 / sum(vol)
        body = "\n".join(g).replace('class="plush"', f'class="plush" density="{rho:.6g}"')
        return f'<body name="object" {pose}><freejoint name="object_free"/>{body}</body>', "plush"
    if task == "box_open":
        try:
            L, W, H = (float(v) for v in info["size"])
            hx = float(info["handle_in_lid"][0])
        except (KeyError, TypeError, ValueError):
            raise SimCheckError("ground_truth.json's box has no size or handle_in_lid: re-render the demonstration "
                                "with studio synth box_open") from None
        t, lt, bar_h, hl = 0.006, 0.01, 0.032, min(0.11, W - 0.04)
        walls = [f'<geom class="box" type="box" size="{_f([L / 2, W / 2, t / 2])}" pos="0 0 {t / 2:.6g}"/>']
        hw, zw = (H - t) / 2, t + (H - t) / 2
        for sx in (-1, 1):
            walls.append(f'<geom class="box" type="box" size="{_f([t / 2, W / 2, hw])}" pos="{_f([sx * (L - t) / 2, 0, zw])}"/>')
        for sy in (-1, 1):
            walls.append(f'<geom class="box" type="box" size="{_f([L / 2, t / 2, hw])}" pos="{_f([0, sy * (W - t) / 2, zw])}"/>')
        wall_vol = L * W * t + 2 * t * W * 2 * hw + 2 * L * t * 2 * hw
        rho = 0.5 / wall_vol
        walls = [w.replace('class="box"', f'class="box" density="{rho:.6g}"') for w in walls]
        lid_vol = (L + 0.008) * (W + 0.008) * lt
        lid_rho = 0.12 / lid_vol
        lid = [f'<joint name="lid_hinge" type="hinge" axis="0 -1 0" range="0 125" limited="true" damping="0.01" '
               f'frictionloss="0.005" armature="0.0005"/>',
               f'<geom class="box" name="lid" type="box" size="{_f([L / 2 + 0.004, W / 2 + 0.004, lt / 2])}" '
               f'pos="{_f([L / 2, 0, lt / 2])}" density="{lid_rho:.6g}"/>']
        for sy in (-1, 1):
            lid.append(f'<geom class="box" type="cylinder" size="0.006 {bar_h / 2:.6g}" '
                       f'pos="{_f([hx, sy * hl / 2, lt + bar_h / 2])}" density="300"/>')
        lid.append(f'<geom class="box" name="handle" type="capsule" size="0.0095 {hl / 2:.6g}" '
                   f'pos="{_f([hx, 0, lt + bar_h])}" quat="0.7071068 0.7071068 0 0" density="300"/>')
        body = (f'<body name="object" {pose}><freejoint name="object_free"/>{"".join(walls)}'
                f'<body name="lid" pos="{_f([-L / 2, 0, H])}">{"".join(lid)}</body></body>')
        return body, "box"
    if task == "tongs":
        try:
            cs = float(info["size"][0])
        except (KeyError, TypeError, ValueError, IndexError):
            raise SimCheckError("ground_truth.json's cube has no size: re-render with studio synth tongs") from None
        rho = 0.08 / cs ** 3
        return (f'<body name="object" {pose}><freejoint name="object_free"/><geom class="cube" type="box" '
                f'size="{_f([cs / 2] * 3)}" pos="0 0 {cs / 2:.6g}" density="{rho:.6g}"/></body>'), "cube"
    raise SimCheckError(f"ground truth of task {task!r}: the MuJoCo grasp check knows pick_place, box_open and tongs")


def scene_xml(gt: dict, gripper: GripperGeometry, finger_force_n: float = FINGER_FORCE_N) -> str:
    """MJCF text of the grasp test scene (see the module docstring). The gripper's mocap target starts at
    the world origin; :func:`simulate_grasp` places it."""
    g = gripper
    obj, _ = _object_xml(gt)
    try:
        h = float(gt["table_height"])
    except (KeyError, TypeError, ValueError):
        raise SimCheckError("ground_truth.json has no table_height: not a synthetic bundle") from None
    T0 = np.asarray(gt["T_world_object"][0], float)
    w_lo, w_hi = -(g.finger_depth_m - g.tip_offset_m), g.tip_offset_m
    half_open = g.max_opening_m / 2
    fingers = []
    for name, s in (("finger_l", 1), ("finger_r", -1)):
        fingers.append(
            f'<body name="{name}"><joint name="{name}" type="slide" axis="0 {s} 0" range="0 {half_open:.6g}" '
            f'limited="true" damping="{FINGER_DAMPING}" armature="0.01" solreflimit="0.004 1" '
            f'solimplimit="0.95 0.99 0.001"/>'
            f'<geom class="finger" name="{name}" type="box" size="{_f([g.finger_width_m / 2, g.finger_thickness_m / 2, (w_hi - w_lo) / 2])}" '
            f'pos="{_f([0, s * g.finger_thickness_m / 2, (w_lo + w_hi) / 2])}" mass="0.02"/></body>')
    palm = (f'<geom class="finger" name="palm" type="box" size="{_f([g.palm_thickness_m / 2, g.palm_length_m / 2, max(g.palm_depth_m, 0.005) / 2])}" '
            f'pos="0 0 {w_lo - max(g.palm_depth_m, 0.005) / 2:.6g}" mass="0.7"/>')
    F = float(finger_force_n)
    return f"""<mujoco model="grasp_check">
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <default>
    <geom condim="4" solref="0.005 1"/>
    <default class="finger"><geom friction="{FRICTION['finger']}" contype="2" conaffinity="1"/></default>
    <default class="plush"><geom friction="{FRICTION['plush']}" contype="1" conaffinity="3" {PLUSH_SOL}/></default>
    <default class="box"><geom friction="{FRICTION['box']}" contype="1" conaffinity="3"/></default>
    <default class="cube"><geom friction="{FRICTION['cube']}" contype="1" conaffinity="3"/></default>
  </default>
  <worldbody>
    <geom name="table" type="box" size="0.5 0.5 0.02" pos="{_f([T0[0, 3], T0[1, 3], h - 0.02])}"
          friction="{FRICTION['table']}" contype="1" conaffinity="3"/>
    {obj}
    <body name="target" mocap="true"/>
    <body name="hand" gravcomp="1">
      <freejoint name="hand_free"/>
      {palm}
      {"".join(fingers).replace('<body name="finger', '<body gravcomp="1" name="finger')}
    </body>
  </worldbody>
  <equality>
    <weld body1="target" body2="hand" solref="0.01 1" solimp="0.95 0.99 0.001"/>
    <joint joint1="finger_l" joint2="finger_r" polycoef="0 1 0 0 0" solref="0.005 1"/>
  </equality>
  <actuator>
    <motor name="finger_l" joint="finger_l" ctrlrange="-{F} {F}" ctrllimited="true"/>
    <motor name="finger_r" joint="finger_r" ctrlrange="-{F} {F}" ctrllimited="true"/>
  </actuator>
</mujoco>"""


def _min_jerk(s: float) -> float:
    s = min(1.0, max(0.0, s))
    return s * s * s * (10 - 15 * s + 6 * s * s)


def _interp(Ta: np.ndarray, Tb: np.ndarray, s: float) -> np.ndarray:
    """Pose ``s`` of the way from ``Ta`` to ``Tb`` (position linear, rotation by slerp)."""
    qa, qb = _quat(Ta[:3, :3]), _quat(Tb[:3, :3])
    q = np.zeros(4)
    if qa @ qb < 0:
        qb = -qb
    dq = np.zeros(4)
    mujoco.mju_negQuat(dq, qa)
    rel = np.zeros(4)
    mujoco.mju_mulQuat(rel, dq, qb)
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, rel, 1.0)
    step = np.zeros(4)
    mujoco.mju_axisAngle2Quat(step, v / (np.linalg.norm(v) + 1e-12), np.linalg.norm(v) * s)
    mujoco.mju_mulQuat(q, qa, step)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return make_T(R.reshape(3, 3), (1 - s) * Ta[:3, 3] + s * Tb[:3, 3])


def _axis_rotation(axis: np.ndarray, a: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, axis / np.linalg.norm(axis), a)
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, q)
    return R.reshape(3, 3)


class GraspSim:
    """A compiled grasp-test scene for one demonstration; :meth:`run` tests one grasp (the scene is reset
    each time, so one instance tests many grasps)."""

    def __init__(self, gt: dict, gripper: GripperGeometry | None = None, finger_force_n: float = FINGER_FORCE_N):
        self.gt = gt
        self.gripper = gripper or GripperGeometry.panda()
        self.task = gt.get("task")
        self.model = mujoco.MjModel.from_xml_string(scene_xml(gt, self.gripper, finger_force_n))
        self.data = mujoco.MjData(self.model)
        m = self.model
        self.F = float(finger_force_n)
        self.mocap = int(m.body_mocapid[m.body("target").id])
        self.hand_qpos = int(m.jnt_qposadr[m.joint("hand_free").id])
        self.obj_qpos = int(m.jnt_qposadr[m.joint("object_free").id])
        self.obj_body = m.body("object").id
        self.fl, self.fr = m.geom("finger_l").id, m.geom("finger_r").id
        self.jl, self.jr = (int(m.jnt_qposadr[m.joint(n).id]) for n in ("finger_l", "finger_r"))
        self.al, self.ar = m.actuator("finger_l").id, m.actuator("finger_r").id
        self.table = m.geom("table").id
        self.gripper_geoms = {self.fl, self.fr, m.geom("palm").id}
        obj_root = self.obj_body
        self.object_geoms = {gid for gid in range(m.ngeom) if m.body_rootid[m.geom_bodyid[gid]] == obj_root}
        self.lid_joint = None
        if self.task == "box_open":
            self.lid_joint = int(m.jnt_qposadr[m.joint("lid_hinge").id])
            lid = m.body("lid").id
            self.lid_geoms = {gid for gid in range(m.ngeom) if m.geom_bodyid[gid] == lid}
            info = gt["scene"]["object"]
            T0 = np.asarray(gt["T_world_object"][0], float)
            self.hinge_point = T0[:3, :3] @ np.asarray(info["hinge_in_box"], float) + T0[:3, 3]
            self.hinge_axis = T0[:3, :3] @ np.array([0.0, -1.0, 0.0])

    # -- helpers -------------------------------------------------------------------------------------
    def _set_target(self, T: np.ndarray) -> None:
        self.data.mocap_pos[self.mocap] = T[:3, 3]
        self.data.mocap_quat[self.mocap] = _quat(T[:3, :3])

    def _touching(self, geoms: set[int]) -> tuple[bool, bool]:
        """(left finger, right finger) in contact with any of ``geoms``."""
        d = self.data
        left = right = False
        for i in range(d.ncon):
            c = d.contact[i]
            a, b = int(c.geom1), int(c.geom2)
            if c.dist > 0.001:
                continue
            for f, o in ((a, b), (b, a)):
                if o in geoms:
                    left |= f == self.fl
                    right |= f == self.fr
        return left, right

    def _gripper_in_collision(self) -> bool:
        d = self.data
        for i in range(d.ncon):
            c = d.contact[i]
            a, b = int(c.geom1), int(c.geom2)
            if (a in self.gripper_geoms) != (b in self.gripper_geoms) and c.dist < -0.002:
                return True
        return False

    def _hand_pose(self) -> np.ndarray:
        b = self.model.body("hand").id
        return make_T(self.data.xmat[b].reshape(3, 3), self.data.xpos[b].copy())

    def _obj_pos(self) -> np.ndarray:
        return self.data.qpos[self.obj_qpos:self.obj_qpos + 3].copy()

    def _push_force(self) -> float:
        """Largest normal force (N) of a contact between the gripper and the object now."""
        d, f6 = self.data, np.zeros(6)
        out = 0.0
        for i in range(d.ncon):
            c = d.contact[i]
            a, b = int(c.geom1), int(c.geom2)
            if (a in self.gripper_geoms and b in self.object_geoms) or (b in self.gripper_geoms and a in self.object_geoms):
                mujoco.mj_contactForce(self.model, d, i, f6)
                out = max(out, float(abs(f6[0])))
        return out

    def _steps(self, seconds: float, target=None, watch: bool = False) -> float:
        """Step ``seconds``, moving the mocap target along ``target(s)``, s in (0, 1]. With ``watch``,
        returns the largest gripper-object contact force (N) seen (every 5th step), else 0."""
        n = int(round(seconds / TIMESTEP))
        peak = 0.0
        for k in range(n):
            if target is not None:
                self._set_target(target((k + 1) / n))
            mujoco.mj_step(self.model, self.data)
            if watch and k % 5 == 0 and self.data.ncon:
                peak = max(peak, self._push_force())
        return peak

    def _close(self, settle_s: float = 0.15, max_s: float = 2.0) -> None:
        """Step until the fingers have stopped (both slower than 2 mm/s for ``settle_s``: on the object or
        at their closed stop), at least 0.3 s and at most ``max_s``."""
        m, d = self.model, self.data
        dl, dr = (int(m.jnt_dofadr[m.joint(n).id]) for n in ("finger_l", "finger_r"))
        still, t = 0.0, 0.0
        while t < max_s:
            mujoco.mj_step(m, d)
            t += TIMESTEP
            still = still + TIMESTEP if max(abs(d.qvel[dl]), abs(d.qvel[dr])) < 0.002 else 0.0
            if t >= 0.3 and still >= settle_s:
                break

    # -- the test ------------------------------------------------------------------------------------
    def run(self, T_world_grasp: np.ndarray) -> SimGraspResult:
        """Test the grasp ``T_world_grasp`` (4, 4; the end-effector frame of :mod:`studio.grasps`: z =
        approach, y = closing axis, origin between the pads)."""
        m, d = self.model, self.data
        T_g = np.asarray(T_world_grasp, float)
        T_pre = T_g.copy()
        T_pre[:3, 3] -= PREGRASP_M * T_g[:3, 2]
        mujoco.mj_resetData(m, d)
        d.qpos[self.hand_qpos:self.hand_qpos + 3] = T_pre[:3, 3]
        d.qpos[self.hand_qpos + 3:self.hand_qpos + 7] = _quat(T_pre[:3, :3])
        d.qpos[self.jl] = d.qpos[self.jr] = self.gripper.max_opening_m / 2
        self._set_target(T_pre)
        d.ctrl[self.al] = d.ctrl[self.ar] = 0.3 * self.F        # held open against the stops
        mujoco.mj_forward(m, d)
        if self._gripper_in_collision():
            return SimGraspResult(False, "pregrasp_collision", detail="the gripper at the pre-grasp pose (10 cm back "
                                  "along the approach) already intersects the table or the object")
        self._steps(0.3)                                         # the object settles on the table
        p0 = self._obj_pos()
        lid0 = float(d.qpos[self.lid_joint]) if self.lid_joint is not None else 0.0
        push = self._steps(0.6, lambda s: _interp(T_pre, T_g, _min_jerk(s)), watch=True)
        push = max(push, self._steps(0.1, watch=True))
        shift = float(np.linalg.norm(self._obj_pos() - p0))
        lag = float(np.linalg.norm(self._hand_pose()[:3, 3] - T_g[:3, 3]))
        res = SimGraspResult(False, "", approach_shift_m=shift)
        res.extra["approach_force_n"] = push
        if shift > KNOCK_M:
            res.cause, res.detail = "knocked", f"the gripper shoved the object {shift * 100:.1f} cm while approaching"
            return res
        if push > APPROACH_FORCE_N:
            res.cause, res.detail = "collision", f"the open gripper pressed on the object with {push:.0f} N while " \
                                                 "approaching (it lands on the object instead of around it)"
            return res
        if lag > BLOCKED_M:
            res.cause, res.detail = "blocked", f"the gripper stopped {lag * 100:.1f} cm short of the grasp pose " \
                                               "(the object or the table is in the way)"
            return res
        d.ctrl[self.al] = d.ctrl[self.ar] = -self.F
        self._close()
        res.closed_width_m = float(d.qpos[self.jl] + d.qpos[self.jr])
        left, right = self._touching(self.object_geoms)
        if not (left and right):
            res.cause = "missed"
            res.detail = f"after closing {'no finger' if not (left or right) else 'only one finger'} touches the " \
                         f"object (pads {res.closed_width_m * 100:.1f} cm apart)"
            return res
        if self.task == "box_open":
            return self._open_lid(T_g, p0, lid0, res)
        up = T_g.copy()
        up[2, 3] += LIFT_M
        self._steps(1.0, lambda s: _interp(T_g, up, _min_jerk(s)))
        lows = []
        n = int(round(HOLD_S / TIMESTEP))
        for k in range(n):
            mujoco.mj_step(m, d)
            if k % 10 == 0:
                lows.append(float(self._obj_pos()[2] - p0[2]))
        res.lift_m = float(self._obj_pos()[2] - p0[2])
        res.min_hold_lift_m = min(lows)
        left, right = self._touching(self.object_geoms)
        res.success = res.min_hold_lift_m >= LIFT_SUCCESS_M and left and right
        res.cause = "ok" if res.success else "dropped"
        res.detail = f"lifted {res.lift_m * 100:.1f} cm (lowest {res.min_hold_lift_m * 100:.1f} cm during the " \
                     f"{HOLD_S:.0f} s hold), fingers touching: {left and right}"
        return res

    def _open_lid(self, T_g: np.ndarray, p0: np.ndarray, lid0: float, res: SimGraspResult) -> SimGraspResult:
        d = self.data
        a_max = np.radians(LID_TURN_DEG)

        def along_arc(s: float) -> np.ndarray:
            R = _axis_rotation(self.hinge_axis, a_max * _min_jerk(s))
            T = T_g.copy()
            T[:3, :3] = R @ T_g[:3, :3]
            T[:3, 3] = R @ (T_g[:3, 3] - self.hinge_point) + self.hinge_point
            return T

        self._steps(1.2, along_arc)
        self._steps(0.5)
        lid = float(np.degrees(d.qpos[self.lid_joint] - lid0))
        push = float(np.linalg.norm((self._obj_pos() - p0)[:2]))
        left, right = self._touching(self.lid_geoms)
        res.lid_deg = lid
        res.lift_m = float(np.linalg.norm(self._hand_pose()[:3, 3] - T_g[:3, 3]))
        res.success = lid >= LID_SUCCESS_DEG and left and right and push < BOX_PUSH_M
        if res.success:
            res.cause = "ok"
        elif not (left and right):
            res.cause = "slipped"
        elif push >= BOX_PUSH_M:
            res.cause = "box_pushed"
        else:
            res.cause = "lid_not_opened"
        res.detail = f"lid opened {lid:.1f} deg, fingers on the lid/handle: {left and right}, box base moved " \
                     f"{push * 100:.1f} cm"
        res.extra["box_moved_m"] = push
        return res


def simulate_grasp(gt: dict, T_world_grasp: np.ndarray, gripper: GripperGeometry | None = None) -> SimGraspResult:
    """Test one grasp on a synthetic demonstration's true object (``gt``: its ground_truth.json as a dict)."""
    return GraspSim(gt, gripper).run(T_world_grasp)
