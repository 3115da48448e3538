"""The three synthetic tasks: objects added to the scene, and the hand's scripted motion per frame.

Everything is kinematic (poses set per frame, no dynamics), so the ground truth is exact. Fingers and
tongs close until they touch the object (found by MuJoCo's signed geom distance), as a real grasp does.
World frame z up, metres, radians.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from studio.synth import textures
from studio.synth.mjutil import add_material, add_quad_mesh, min_distance, quat
from studio.synth.motion import Phase, Timeline, interp_pose, min_jerk
from studio.synth.scene import SceneSpec
from studio.synth.shapes import plush_geoms
from studio.transforms import invert, make_T, rot_y, rot_z

CONTACT_DISTANCE = 0.0005   # m: a hand geom this close to the object touches it


@dataclass
class FrameState:
    """What is set in the scene for one frame: mocap poses and joint angles."""

    mocap: dict[str, np.ndarray]                      # body name -> T_world_body (4x4)
    joints: dict[str, float] = field(default_factory=dict)
    phase: str = ""


def apply_state(model: mujoco.MjModel, data: mujoco.MjData, st: FrameState) -> None:
    """Write ``st`` into ``data`` and update kinematics."""
    for body, T in st.mocap.items():
        mid = int(model.body_mocapid[model.body(body).id])
        data.mocap_pos[mid] = T[:3, 3]
        data.mocap_quat[mid] = quat(T[:3, :3])
    for name, q in st.joints.items():
        data.qpos[model.jnt_qposadr[model.joint(name).id]] = q
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)


def _geoms_of(model: mujoco.MjModel, prefix: str) -> np.ndarray:
    return np.array([g for g in range(model.ngeom) if (model.geom(g).name or "").startswith(prefix)], dtype=int)


def _add_tag(sc: SceneSpec, body, tag_id: int, size: float, pos, R=None) -> None:
    """A printed AprilTag (with a white 1-bit margin) on ``body``; tag frame: z out of the face, y = image up."""
    R = np.eye(3) if R is None else R
    name = f"tag{tag_id}"
    margin = size / 8
    mat = add_material(sc.spec, f"{name}_mat", textures.apriltag_image(tag_id), specular=0.05, shininess=0.05)
    mesh = add_quad_mesh(sc.spec, f"{name}_mesh", size / 2 + margin, size / 2 + margin)
    body.add_geom(name=f"{name}_geom", type=mujoco.mjtGeom.mjGEOM_MESH, meshname=mesh, material=mat,
                  pos=list(pos), quat=quat(R).tolist(), contype=0, conaffinity=0, group=2)
    sc.tags.append({"id": tag_id, "size": size, "body": body.name, "pos": np.asarray(pos, float), "R": np.asarray(R, float)})


# --------------------------------------------------------------------------------------------------
# pick_place: a green plush toy
# --------------------------------------------------------------------------------------------------

def add_plush(sc: SceneSpec) -> None:
    """A green plush toy lying on the table: body, head, ears, stubby legs and eyes."""
    rng, spec = sc.rng, sc.spec
    green = rng.uniform([40, 140, 40], [110, 200, 90])
    mat = add_material(spec, "plush", textures.fabric(int(rng.integers(1 << 30)), green, fuzz=0.35), specular=0.02,
                       shininess=0.05)
    dark = add_material(spec, "plush_eye", rgba=[0.05, 0.05, 0.05, 1], specular=0.6, shininess=0.8)
    s = float(rng.uniform(0.9, 1.1))
    toy = spec.worldbody.add_body(name="object", mocap=True)
    bx, by, bz, hr, hx, hz = plush_geoms(toy, "object", s, mat, dark)     # at most 7 cm wide: a Panda closes across it
    sc.object_bodies.append("object")
    sc.info["object"] = {"name": "green plush toy", "size": [2 * (bx + 2 * hr), 2 * by, hz + hr], "scale": s,
                         "grasp_height": 2 * bz}


def _yaw_pose(x: float, y: float, z: float, yaw: float) -> np.ndarray:
    return make_T(rot_z(yaw), [x, y, z])


def _close_to_contact(model, data, base: FrameState, hand, obj_geoms, fingers) -> dict[str, float]:
    """Per finger, the curl in [0, 1] at which it first touches the object (plus a 3% squeeze)."""
    out = {}
    for f in fingers:
        fg = _geoms_of(model, f"{hand.body}_{f}_g")

        def dist(c: float, f: str = f, fg=fg) -> float:
            st = FrameState(dict(base.mocap), {**base.joints, **hand.finger_angles({f: c})})
            apply_state(model, data, st)
            return min_distance(model, data, fg, obj_geoms, distmax=0.05)

        if dist(1.0) > 0:
            out[f] = 0.8       # this finger wraps past the object without touching it
            continue
        lo, hi = 0.0, 1.0
        if dist(0.0) <= 0:
            out[f] = 0.0
            continue
        for _ in range(14):
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if dist(mid) <= 0 else (mid, hi)
        out[f] = min(1.0, hi + 0.03)
    return out


def _grasp_phases(rng: np.random.Generator, move: str) -> list[Phase]:
    """Phases of a reach-to-grasp: the fingers close during the last part of the descent (as people
    preshape and close while arriving), a short grip build-up, the move, and a release in which the
    fingers open as the hand starts to lift away."""
    return [Phase("rest", rng.uniform(0.2, 0.45)), Phase("reach", rng.uniform(0.9, 1.3)),
            Phase("descend", rng.uniform(0.45, 0.65)), Phase("settle", rng.uniform(0.12, 0.25)),
            Phase(move, rng.uniform(1.3, 1.9)), Phase("settle2", rng.uniform(0.1, 0.2)),
            Phase("release", rng.uniform(0.35, 0.5)), Phase("withdraw", rng.uniform(0.6, 0.9)),
            Phase("rest2", rng.uniform(0.2, 0.4))]


CLOSE_START = 0.45    # fraction of the descent at which the fingers start closing
OPEN_END = 0.45       # fraction of the release by which the fingers are open
LIFT_START = 0.15     # fraction of the release at which the hand starts moving away


def _blend(a: dict[str, float], b: dict[str, float], m: float) -> dict[str, float]:
    """Joint angles a fraction ``m`` of the way from ``a`` to ``b``."""
    return {j: (1 - m) * a[j] + m * b[j] for j in b}


def _away(T: np.ndarray, dist: float) -> np.ndarray:
    """``T`` moved ``dist`` m along its own +z (out of the back of the hand) and a little back along -x."""
    out = T.copy()
    out[:3, 3] += T[:3, :3] @ np.array([-0.25 * dist, 0.0, dist])
    return out


_BEFORE = ("rest", "reach", "descend", "settle")   # phases before the object is moved


@dataclass(frozen=True)
class _SkillPoses:
    """Key poses of one grasp skill (4x4 world poses of the hand or tool): start, pre-grasp, grasp, the pose at
    the end of the manipulation (``moved``), release (fingers backed off), the point above it (``after``), end."""

    start: np.ndarray
    pre: np.ndarray
    grasp: np.ndarray
    moved: np.ndarray
    release: np.ndarray
    after: np.ndarray
    end: np.ndarray


def _skill_pose(name: str, s: float, p: _SkillPoses, opened: dict, closed: dict) -> tuple[np.ndarray, dict]:
    """Hand pose and finger angles at progress ``s`` (0..1) of phase ``name`` for every phase a grasp skill
    shares (all but the manipulation itself): reach, descend while closing, settle, release while lifting,
    withdraw over ``after`` to ``end``."""
    m = float(min_jerk(s))
    if name == "rest":
        return p.start, opened
    if name == "reach":
        return interp_pose(p.start, p.pre, m), opened
    if name == "descend":
        return interp_pose(p.pre, p.grasp, m), _blend(opened, closed, float(min_jerk((s - CLOSE_START) / (1 - CLOSE_START))))
    if name == "settle":
        return p.grasp, closed
    if name == "settle2":
        return p.moved, closed
    if name == "release":
        return (interp_pose(p.moved, p.release, float(min_jerk((s - LIFT_START) / (1 - LIFT_START)))),
                _blend(closed, opened, float(min_jerk(s / OPEN_END))))
    if name == "withdraw":
        T = interp_pose(p.release, p.after, min_jerk(min(1.0, 2 * s))) if s < 0.5 else \
            interp_pose(p.after, p.end, min_jerk(2 * s - 1))
        return T, opened
    return p.end, opened


def _hold_script(sc: SceneSpec, model, data, n_frames: int, fps: float, T_obj0, T_obj1, T_obj_hand,
                 extra_joints_open: dict, extra_joints_closed, hand_start: np.ndarray, hold_body: str,
                 tool_body: str | None = None) -> list[FrameState]:
    """Reach, close, carry ``hold_body`` from T_obj0 to T_obj1 along a lifted arc, open, withdraw."""
    rng = sc.rng
    hand = sc.hand
    lift = float(rng.uniform(0.10, 0.16))
    phases = _grasp_phases(rng, "carry")
    tl = Timeline(phases, n_frames, fps)
    carrier = tool_body or hand.body
    T_grasp = T_obj0 @ T_obj_hand               # pose of the carrier (hand or tongs) at the grasp
    T_place = T_obj1 @ T_obj_hand
    T_pre = T_grasp.copy()
    T_pre[2, 3] += float(rng.uniform(0.05, 0.08))
    T_release = _away(T_place, float(rng.uniform(0.03, 0.045)))
    T_after = T_place.copy()
    T_after[2, 3] += float(rng.uniform(0.08, 0.12))
    T_end = hand_start.copy()
    T_end[:3, 3] += rng.uniform([-0.05, -0.05, -0.03], [0.05, 0.05, 0.03])
    grasp_state = FrameState({carrier: T_grasp, hold_body: T_obj0}, dict(extra_joints_open))
    if tool_body is None:
        curls = _close_to_contact(model, data, grasp_state, hand, _obj_geoms(model, hold_body),
                                  ["index", "middle", "ring", "little", "thumb"])
        closed_joints = hand.finger_angles(curls)
        open_joints = hand.finger_angles({})
    else:
        closed_joints = extra_joints_closed(grasp_state)
        open_joints = dict(extra_joints_open)
    poses = _SkillPoses(hand_start, T_pre, T_grasp, T_place, T_release, T_after, T_end)
    states = []
    for k in range(n_frames):
        name, s = tl.at(k)
        T_obj = T_obj0 if name in _BEFORE else T_obj1
        if name == "carry":
            m = float(min_jerk(s))
            T = interp_pose(T_grasp, T_place, m)
            T[2, 3] += lift * np.sin(np.pi * m) ** 0.8
            T_obj = T @ invert(T_obj_hand)
            joints = closed_joints
        else:
            T, joints = _skill_pose(name, s, poses, open_joints, closed_joints)
        mocap = {carrier: T, hold_body: T_obj}
        st_joints = dict(joints)
        if tool_body is not None:
            mocap[hand.body] = T @ sc.info["T_tool_hand"]
            st_joints.update(hand.finger_angles(sc.info["hand_curl_on_tool"]))
        states.append(FrameState(mocap, st_joints, name))
    sc.info["timeline"] = {p.name: [round(float(a), 4), round(float(a + p.duration), 4)]
                           for p, a in zip(tl.phases, tl.starts)}
    return states


def _obj_geoms(model, body: str) -> np.ndarray:
    bid = model.body(body).id
    return np.array([g for g in range(model.ngeom) if _root_of(model, int(model.geom_bodyid[g])) == bid], dtype=int)


def _root_of(model, b: int) -> int:
    while int(model.body_parentid[b]) != 0:
        b = int(model.body_parentid[b])
    return b


def _hand_start(sc: SceneSpec, near: np.ndarray) -> np.ndarray:
    """Where the hand waits before and after: to the demonstrator's side (+x), raised, palm down."""
    rng = sc.rng
    p = near + np.array([rng.uniform(0.22, 0.3), rng.uniform(-0.08, 0.08), rng.uniform(0.16, 0.24)])
    return make_T(rot_z(np.pi + rng.uniform(-0.3, 0.3)) @ rot_y(rng.uniform(-0.25, 0.05)), p)


def script_pick_place(sc: SceneSpec, model, data, n_frames: int, fps: float) -> list[FrameState]:
    rng = sc.rng
    h = sc.table_height
    x0, y0 = rng.uniform(-0.05, 0.1), rng.uniform(-0.1, 0.05)
    yaw0 = np.pi / 2 + rng.uniform(-0.4, 0.4)
    d = rng.uniform(0.16, 0.26)
    ang = rng.uniform(np.radians(120), np.radians(240))      # place away from the demonstrator's side
    x1, y1 = x0 + d * np.cos(ang), y0 + d * np.sin(ang)
    yaw1 = yaw0 + rng.uniform(-0.5, 0.5)
    T0, T1 = _yaw_pose(x0, y0, h, yaw0), _yaw_pose(x1, y1, h, yaw1)
    # Hand over the toy's back, fingers across the body, grasp point 2.2 cm under the palm.
    gh = sc.info["object"]["grasp_height"]
    hand = sc.hand
    R_obj_hand = rot_z(np.pi / 2) @ rot_y(rng.uniform(-0.15, 0.05))
    p_grasp_obj = np.array([rng.uniform(-0.01, 0.006), 0.0, gh - 0.018])
    T_obj_hand = make_T(R_obj_hand, p_grasp_obj - R_obj_hand @ hand.aperture_H)
    start = _hand_start(sc, np.array([x0, y0, h]))
    sc.info["object_start"] = T0.tolist()
    sc.info["object_goal"] = T1.tolist()
    return _hold_script(sc, model, data, n_frames, fps, T0, T1, T_obj_hand, {}, None, start, "object")


# --------------------------------------------------------------------------------------------------
# box_open: a box whose hinged lid carries a large handle
# --------------------------------------------------------------------------------------------------

def add_lidded_box(spec: mujoco.MjSpec, L: float, W: float, H: float, hx: float, mat: str, inner: str,
                   hmat: str, wall_m: float = 0.006, lid_m: float = 0.01, bar_h: float = 0.032) -> None:
    """The mocap body ``object``: a box of outer size ``L`` x ``W`` x ``H`` (m, walls ``wall_m`` thick) whose
    lid (``lid_m`` thick) hinges at its -x edge (joint ``lid_hinge``, axis -y), with a bar handle ``bar_h``
    above the lid at ``hx`` m from the hinge. Visual-only geoms (the scene is posed kinematically)."""
    t, lt = wall_m, lid_m
    nc = dict(contype=0, conaffinity=0, group=2)
    B = mujoco.mjtGeom.mjGEOM_BOX
    box = spec.worldbody.add_body(name="object", mocap=True)
    box.add_geom(name="object_bottom", type=B, size=[L / 2, W / 2, t / 2], pos=[0, 0, t / 2], material=inner, **nc)
    for sx in (-1, 1):
        box.add_geom(name=f"object_wallx{sx}", type=B, size=[t / 2, W / 2, H / 2], pos=[sx * (L - t) / 2, 0, H / 2],
                     material=mat, **nc)
    for sy in (-1, 1):
        box.add_geom(name=f"object_wally{sy}", type=B, size=[L / 2, t / 2, H / 2], pos=[0, sy * (W - t) / 2, H / 2],
                     material=mat, **nc)
    lid = box.add_body(name="lid", pos=[-L / 2, 0, H])
    lid.add_joint(name="lid_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, -1, 0], range=[0, 2.5])
    lid.add_geom(name="object_lid", type=B, size=[L / 2 + 0.004, W / 2 + 0.004, lt / 2], pos=[L / 2, 0, lt / 2],
                 material=mat, **nc)
    hl = min(0.11, W - 0.04)
    for sy in (-1, 1):
        lid.add_geom(name=f"object_post{sy}", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.006, bar_h / 2, 0],
                     pos=[hx, sy * hl / 2, lt + bar_h / 2], material=hmat, **nc)
    lid.add_geom(name="object_handle", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.0095, hl / 2, 0],
                 pos=[hx, 0, lt + bar_h], quat=quat(np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]])).tolist(),
                 material=hmat, **nc)


def add_box(sc: SceneSpec) -> None:
    """A cardboard-like box; the lid hinges at the box's -x edge (axis -y) and has a bar handle at +x."""
    rng, spec = sc.rng, sc.spec
    red = rng.uniform([150, 30, 25], [210, 70, 55])
    mat = add_material(spec, "box", textures.speckle(int(rng.integers(1 << 30)), red, amount=0.12), specular=0.1,
                       shininess=0.2)
    inner = add_material(spec, "box_inner", textures.speckle(int(rng.integers(1 << 30)), red * 0.55), specular=0.05)
    hmat = add_material(spec, "handle", rgba=[0.85, 0.82, 0.75, 1], specular=0.5, shininess=0.6)
    L, W, H = rng.uniform(0.2, 0.25), rng.uniform(0.15, 0.19), rng.uniform(0.09, 0.12)
    lt, bar_h = 0.01, 0.032                 # add_lidded_box's lid thickness and handle height
    hx = L - 0.035
    add_lidded_box(spec, L, W, H, hx, mat, inner, hmat)
    sc.object_bodies.append("object")
    sc.info["object"] = {"name": "red box with a handle", "size": [L, W, H], "handle_in_lid": [hx, 0, lt + bar_h],
                         "hinge_in_box": [-L / 2, 0, H]}


def script_box_open(sc: SceneSpec, model, data, n_frames: int, fps: float) -> list[FrameState]:
    rng = sc.rng
    h = sc.table_height
    x0, y0 = rng.uniform(-0.06, 0.04), rng.uniform(-0.06, 0.06)
    T_box = _yaw_pose(x0, y0, h, rng.uniform(-0.25, 0.25))
    return box_script(sc, model, data, n_frames, fps, T_box, lambda T: _hand_start(sc, T[:3, 3] + [0.1, 0, 0]))


def box_script(sc: SceneSpec, model, data, n_frames: int, fps: float, T_box: np.ndarray,
               hand_start) -> list[FrameState]:
    """Reach the box at ``T_box`` (world, its base), grasp the handle, open the lid, release, withdraw.

    ``hand_start(T_box)`` gives the hand's pose before and after (4x4 world).
    """
    rng = sc.rng
    hinge = np.array(sc.info["object"]["hinge_in_box"])
    handle = np.array(sc.info["object"]["handle_in_lid"])
    hand = sc.hand

    def T_world_lid(a: float) -> np.ndarray:
        R = np.array([[np.cos(a), 0, -np.sin(a)], [0, 1, 0], [np.sin(a), 0, np.cos(a)]])  # about -y
        return T_box @ make_T(R, hinge)

    # Hand above the bar, fingers towards the hinge (-x of the box), grasp point on the bar's axis.
    R_lid_hand = rot_z(np.pi) @ rot_y(rng.uniform(-0.2, 0.0))
    T_lid_hand = make_T(R_lid_hand, handle - R_lid_hand @ hand.aperture_H)
    angle_max = float(np.radians(rng.uniform(100, 118)))
    phases = _grasp_phases(rng, "open_lid")
    tl = Timeline(phases, n_frames, fps)
    T_grasp = T_world_lid(0.0) @ T_lid_hand
    T_pre = T_grasp.copy()
    T_pre[2, 3] += float(rng.uniform(0.05, 0.08))
    start = hand_start(T_box)
    grasp_state = FrameState({hand.body: T_grasp, "object": T_box}, {"lid_hinge": 0.0})
    curls = _close_to_contact(model, data, grasp_state, hand, _obj_geoms(model, "object"),
                              ["index", "middle", "ring", "little", "thumb"])
    closed, opened = hand.finger_angles(curls), hand.finger_angles({})
    T_open = T_world_lid(angle_max) @ T_lid_hand
    T_release = _away(T_open, float(rng.uniform(0.03, 0.045)))
    # Withdraw over the top of the opened lid, turning the palm back down on the way up.
    L, H = sc.info["object"]["size"][0], sc.info["object"]["size"][2]
    T_away = make_T(start[:3, :3], [T_release[0, 3] - 0.04, T_release[1, 3], T_box[2, 3] + H + L + 0.16])
    poses = _SkillPoses(start, T_pre, T_grasp, T_open, T_release, T_away, start)
    states = []
    for k in range(n_frames):
        name, s = tl.at(k)
        if name == "open_lid":
            a = float(min_jerk(s)) * angle_max
            T, joints = T_world_lid(a) @ T_lid_hand, closed
        else:
            a = 0.0 if name in _BEFORE else angle_max
            T, joints = _skill_pose(name, s, poses, opened, closed)
        states.append(FrameState({hand.body: T, "object": T_box}, {**joints, "lid_hinge": a}, name))
    sc.info["timeline"] = {p.name: [round(float(a0), 4), round(float(a0 + p.duration), 4)]
                           for p, a0 in zip(tl.phases, tl.starts)}
    sc.info["object_start"] = T_box.tolist()
    sc.info["lid_angle_max"] = angle_max
    return states


# --------------------------------------------------------------------------------------------------
# tongs: kitchen tongs with six AprilTags (DeepClaw 2.0 layout) picking a tagged cube
# --------------------------------------------------------------------------------------------------

TONGS_ARM = 0.22      # m, hinge to finger base
TONGS_FINGER = 0.066  # m, soft finger length
TONGS_TAG = 0.024     # m, tag size on the tongs
CUBE_TAG = 0.034


def add_tongs(sc: SceneSpec) -> None:
    """Tongs (mocap body ``tongs``, frame G: origin at the hinge, x to the tips, z = tag faces) and a cube.

    Tags 0..2 on the left arm (+y), 3..5 on the right: the first of each near the arm's end, two on the
    back of the soft finger. The cube carries tag 10 on its top face.
    """
    rng, spec = sc.rng, sc.spec
    metal = add_material(spec, "tongs_metal", rgba=[0.72, 0.73, 0.75, 1], specular=0.8, shininess=0.7, reflectance=0.05)
    soft = add_material(spec, "tongs_soft", rgba=[0.95, 0.55, 0.15, 1], specular=0.1)
    tongs = spec.worldbody.add_body(name="tongs", mocap=True)
    nc = dict(contype=0, conaffinity=0, group=2)
    B = mujoco.mjtGeom.mjGEOM_BOX
    tongs.add_geom(name="tongs_hinge", type=mujoco.mjtGeom.mjGEOM_CYLINDER, size=[0.016, 0.012, 0],
                   pos=[0, 0, 0], material=metal, **nc)
    hw = 0.0165
    for side, sign in (("left", 1), ("right", -1)):
        arm = tongs.add_body(name=f"tongs_{side}", pos=[0, 0, 0])
        arm.add_joint(name=f"tongs_{side}_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, sign], range=[0, 0.5])
        arm.add_geom(name=f"tongs_{side}_arm", type=B, size=[TONGS_ARM / 2, hw, 0.0025],
                     pos=[TONGS_ARM / 2, sign * hw, 0], material=metal, **nc)
        fx = TONGS_ARM + TONGS_FINGER / 2
        arm.add_geom(name=f"tongs_{side}_finger", type=B, size=[TONGS_FINGER / 2, hw, 0.009],
                     pos=[fx, sign * hw, -0.0065], material=soft, **nc)
        arm.add_site(name=f"tongs_{side}_pad", pos=[fx, 0.0, -0.0065], size=[0.003, 0, 0], group=5)
        base = tag0 = 0 if sign > 0 else 3
        _add_tag(sc, arm, tag0, TONGS_TAG, [TONGS_ARM - 0.018, sign * hw, 0.0026])
        for k in (1, 2):
            _add_tag(sc, arm, base + k, TONGS_TAG, [TONGS_ARM + 0.0165 + (k - 1) * 0.033, sign * hw, 0.0026])
    sc.tool_bodies.append("tongs")
    green = add_material(spec, "cube", textures.speckle(int(rng.integers(1 << 30)), rng.uniform([40, 90, 170], [90, 140, 220])),
                         specular=0.2)
    cs = float(rng.uniform(0.048, 0.056))
    cube = spec.worldbody.add_body(name="object", mocap=True)
    cube.add_geom(name="object_cube", type=B, size=[cs / 2] * 3, pos=[0, 0, cs / 2], material=green, **nc)
    _add_tag(sc, cube, 10, CUBE_TAG, [0, 0, cs + 0.0003])
    sc.object_bodies.append("object")
    sc.info["object"] = {"name": "tagged blue cube", "size": [cs] * 3, "tag_id": 10}
    sc.info["tongs"] = {"arm": TONGS_ARM, "finger": TONGS_FINGER, "tag_size": TONGS_TAG, "cube_tag_size": CUBE_TAG,
                        "end_tags": [0, 3], "finger_tags": {"left": [1, 2], "right": [4, 5]}}


def script_tongs(sc: SceneSpec, model, data, n_frames: int, fps: float) -> list[FrameState]:
    rng = sc.rng
    h = sc.table_height
    cs = sc.info["object"]["size"][0]
    x0, y0 = rng.uniform(-0.1, 0.0), rng.uniform(-0.06, 0.04)
    yaw0 = rng.uniform(-0.4, 0.4)
    d = rng.uniform(0.14, 0.2)
    ang = rng.uniform(np.radians(150), np.radians(210))
    T0 = _yaw_pose(x0, y0, h, yaw0)
    T1 = _yaw_pose(x0 + d * np.cos(ang) + 0.1, y0 + d * np.sin(ang), h, yaw0 + rng.uniform(-0.4, 0.4))
    # Tongs horizontal-ish, tips pointing to -x (away from the demonstrator), pads at the cube's mid-height.
    pitch = float(rng.uniform(0.12, 0.25))              # tips lower than the hinge
    R_obj_tongs = rot_z(np.pi + rng.uniform(-0.25, 0.25)) @ rot_y(pitch)
    pad_G = np.array([TONGS_ARM + TONGS_FINGER / 2, 0, -0.0065])
    T_obj_tongs = make_T(R_obj_tongs, np.array([0, 0, cs / 2]) - R_obj_tongs @ pad_G)
    open_angle = float(rng.uniform(0.2, 0.26))
    opened = {"tongs_left_hinge": open_angle, "tongs_right_hinge": open_angle}
    obj_geoms = _obj_geoms(model, "object")
    fingers = np.array([model.geom("tongs_left_finger").id, model.geom("tongs_right_finger").id])

    def closed(grasp_state: FrameState) -> dict[str, float]:
        lo, hi = 0.0, open_angle
        for _ in range(16):
            mid = 0.5 * (lo + hi)
            st = FrameState(grasp_state.mocap, {"tongs_left_hinge": mid, "tongs_right_hinge": mid})
            apply_state(model, data, st)
            lo, hi = (mid, hi) if min_distance(model, data, fingers, obj_geoms, 0.05) <= 0 else (lo, mid)
        a = max(0.0, lo - 0.004)
        return {"tongs_left_hinge": a, "tongs_right_hinge": a}

    # The hand holds the tongs at the hinge end, palm on top, fingers wrapped around both arms.
    sc.info["T_tool_hand"] = make_T(np.eye(3), [0.01, 0.0, 0.026 * sc.hand.scale + 0.002])
    sc.info["hand_curl_on_tool"] = {"index": 0.5, "middle": 0.55, "ring": 0.6, "little": 0.6, "thumb": 0.4}
    start = _hand_start(sc, np.array([x0, y0, h]))
    start[:3, :3] = start[:3, :3] @ rot_y(pitch)
    sc.info["object_start"] = T0.tolist()
    sc.info["object_goal"] = T1.tolist()
    return _hold_script(sc, model, data, n_frames, fps, T0, T1, T_obj_tongs, opened, closed, start, "object",
                        tool_body="tongs")


TASKS = {
    "pick_place": (add_plush, script_pick_place, "green stuffed toy"),
    "box_open": (add_box, script_box_open, "red box with a handle"),
    "tongs": (add_tongs, script_tongs, "blue cube"),
}
