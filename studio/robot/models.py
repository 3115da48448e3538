"""Robot models: the Franka Panda, a UR5 with a simple parallel gripper, or any URDF.

A :class:`RobotModel` is plain data: a URDF with absolute mesh paths (``package://`` resolved, written to a
cache directory), the arm joints (the chain from the root link to the end-effector frame), their limits,
the gripper, a home configuration, and the robot base pose in the world ``T_world_robot``.

Frames: the world has z up, the table top at ``z = table_height``. ``T_world_robot`` maps the robot's root
link frame (``base_frame``) to the world. The end-effector frame (``ee_frame``) of both built-in robots is a
tool-centre point between the finger pads with z along the approach direction (out of the hand) and the
fingers closing along its y axis. Units: metres, radians, seconds.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import sysconfig
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studio.errors import StudioError
from studio.memo import Memo
from studio.transforms import make_T, rot_z

#: Table height (m) used when none is given (the synthetic tables are 0.72-0.78 m high).
DEFAULT_TABLE_HEIGHT = 0.75

ROBOT_NAMES = ("panda", "ur5")


class RobotError(StudioError):
    """A robot cannot be loaded: unknown name, a URDF that does not parse, a missing frame or mesh."""


@dataclass(frozen=True)
class GripperSpec:
    """A parallel gripper. Lengths in metres, joint positions in the URDF's units (m for prismatic).

    ``max_opening_m``: distance between the finger pads fully open. ``finger_width_m``: pad size across the
    closing direction; ``finger_depth_m``: pad length along the approach direction. ``joints``: the finger
    joints (mimic joints included) with their positions when ``closed`` and fully ``open``.
    """

    max_opening_m: float = 0.0
    finger_width_m: float = 0.0
    finger_depth_m: float = 0.0
    joints: tuple[str, ...] = ()
    closed: tuple[float, ...] = ()
    open: tuple[float, ...] = ()

    def positions(self, opening_m: float) -> tuple[float, ...]:
        """Finger joint positions for a pad distance ``opening_m`` (clipped to [0, max]), linear in between."""
        if not self.joints or self.max_opening_m <= 0:
            return tuple(self.closed)
        s = float(np.clip(opening_m / self.max_opening_m, 0.0, 1.0))
        return tuple(c + s * (o - c) for c, o in zip(self.closed, self.open))


@dataclass
class RobotModel:
    """A robot arm with its gripper, placed in the world. See the module docstring for frames.

    Per arm joint (order of ``arm_joints``): ``q_min``/``q_max`` (rad or m), ``v_max`` (rad/s),
    ``a_max`` (rad/s^2); ``q_home`` is the home configuration (n_arm,).
    ``srdf_disabled_pairs`` lists link pairs never checked for self-collision (SRDF, adjacency, and
    pairs touching in the home pose).
    """

    name: str
    urdf_path: Path
    urdf_text: str
    ee_frame: str
    base_frame: str
    arm_joints: tuple[str, ...]
    gripper: GripperSpec
    q_home: np.ndarray
    q_min: np.ndarray
    q_max: np.ndarray
    v_max: np.ndarray
    a_max: np.ndarray
    T_world_robot: np.ndarray
    srdf_disabled_pairs: list[tuple[str, str]] = field(default_factory=list)
    #: joints that are neither arm nor gripper joints, held at these positions (URDF units)
    fixed_joints: dict[str, float] = field(default_factory=dict)

    @property
    def n_arm(self) -> int:
        """Number of arm joints."""
        return len(self.arm_joints)

    def with_base(self, T_world_robot: np.ndarray) -> RobotModel:
        """A copy placed at ``T_world_robot`` (4x4, robot base -> world)."""
        return dataclasses.replace(self, T_world_robot=np.asarray(T_world_robot, dtype=float).copy())

    def joint_positions(self, q_arm: np.ndarray, gripper_opening_m: float = 0.0) -> dict[str, float]:
        """Every movable joint's position: arm ``q_arm`` (n_arm,), fingers at ``gripper_opening_m``, the rest fixed."""
        out = dict(self.fixed_joints)
        out.update(zip(self.gripper.joints, self.gripper.positions(gripper_opening_m)))
        out.update(zip(self.arm_joints, (float(v) for v in q_arm)))
        return out


# --------------------------------------------------------------------------------------------------
# placement


def default_T_world_robot(table_height: float = DEFAULT_TABLE_HEIGHT, x: float = 0.05, y: float = 0.40,
                          yaw: float = -math.pi / 2) -> np.ndarray:
    """Robot base pose ``T_world_robot`` (4x4): on the table top at its +y edge, facing the workspace.

    The demonstrations happen around x in [-0.25, 0.35], y in [-0.2, 0.2] m (demonstrator at +x, camera
    at -y), so the base sits at ``(x, y, table_height)`` with its x axis turned by ``yaw`` (rad, about
    world z; -pi/2 points the robot's x axis at world -y, across the workspace). The workspace is then
    0.2-0.67 m from the base. Measured for the Panda (top-down grasps on a 7 x 5 grid over the
    workspace, 2 / 10 / 25 cm above the table, 4 yaws): 413/420 reached without collision at y = 0.45
    (the misses: self-collisions right next to the base, joint 7 at two yaws), 419 at y = 0.50, 413 at
    y = 0.40, 305 from the -x side. The lid opening decides: the box stands near y = 0 and its lid swings
    open away from the robot, so the withdrawal from the opened lid's handle (palm facing away) is the
    farthest pose of any skill. ``studio bench robot --truth`` box_open, seeds 100-109 (grasp offsets
    <= 3 cm): 9/10 from y = 0.45 (the withdrawal out of reach, the box pushed, the lid closed again),
    10/10 from y = 0.40 and from 0.35 (perceived: 7/10 -> 9/10 at 0.40); from y = 0.50 it pushes the box
    on seed 0 already. 0.40 keeps a margin on both sides (pick-and-place close to the base: see the
    bench). Override per session with ``PlanSettings.base_xy_yaw``.
    """
    return make_T(rot_z(yaw), np.array([x, y, table_height], dtype=float))


# --------------------------------------------------------------------------------------------------
# URDF helpers (pure functions on text)


def robots_share_dir() -> Path:
    """``<site-packages>/cmeel.prefix/share``: where ``package://example-robot-data/...`` resolves."""
    return Path(sysconfig.get_paths()["purelib"]) / "cmeel.prefix" / "share"


def _erd_robots() -> Path:
    return robots_share_dir() / "example-robot-data" / "robots"


def _package_candidates(pkg: str, rest: str, urdf_dir: Path | None) -> list[Path]:
    cands = [robots_share_dir() / pkg / rest]
    for root in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep):
        if root:
            cands += [Path(root) / pkg / rest, Path(root) / rest]
    if urdf_dir is not None:
        for anc in [urdf_dir, *urdf_dir.parents]:
            if anc.name == pkg:
                cands.append(anc / rest)
            cands.append(anc / pkg / rest)
    return cands


def resolve_mesh_paths(urdf_text: str, urdf_dir: Path | None) -> str:
    """The URDF text with every mesh ``filename`` made absolute.

    ``package://pkg/rest`` is looked up in the example-robot-data share dir, ``ROS_PACKAGE_PATH`` and the
    URDF's ancestor folders; ``file://`` is stripped; relative paths are relative to ``urdf_dir``.
    Raises :class:`RobotError` naming the first mesh that cannot be found.
    """
    try:
        root = ET.fromstring(urdf_text)
    except ET.ParseError as e:
        raise RobotError(f"the robot file does not parse as XML: {e}; give a valid URDF") from e
    missing: list[str] = []
    for mesh in root.iter("mesh"):
        fn = mesh.get("filename", "")
        if fn.startswith("package://"):
            pkg, _, rest = fn[len("package://"):].partition("/")
            found = next((p for p in _package_candidates(pkg, rest, urdf_dir) if p.is_file()), None)
        elif fn.startswith("file://"):
            p = Path(fn[len("file://"):])
            found = p if p.is_file() else None
        else:
            p = Path(fn)
            if not p.is_absolute() and urdf_dir is not None:
                p = urdf_dir / p
            found = p if p.is_file() else None
        if found is None:
            missing.append(fn)
        else:
            mesh.set("filename", str(found.resolve()))
    if missing:
        raise RobotError(f"{len(missing)} mesh file(s) of the robot not found, first: {missing[0]}; "
                         "set ROS_PACKAGE_PATH or use absolute mesh paths")
    return ET.tostring(root, encoding="unicode")


def _continuous_to_revolute(root: ET.Element) -> None:
    """Continuous joints become revolute in [-pi, pi] (one angle per joint for IK and planning)."""
    for j in root.iter("joint"):
        if j.get("type") == "continuous":
            j.set("type", "revolute")
            lim = j.find("limit")
            if lim is None:
                lim = ET.SubElement(j, "limit", effort="100", velocity="1.0")
            lim.set("lower", f"{-math.pi:.9f}")
            lim.set("upper", f"{math.pi:.9f}")


@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float
    mimic: str | None


def _parse_joints(root: ET.Element) -> dict[str, _Joint]:
    joints = {}
    for j in root.findall("joint"):
        lim = j.find("limit")
        mim = j.find("mimic")
        parent, child = j.find("parent"), j.find("child")
        if parent is None or child is None:
            raise RobotError(f"joint {j.get('name')!r} has no parent or child link; fix the URDF")

        def _f(key: str, default: float) -> float:
            return float(lim.get(key, default)) if lim is not None else default

        joints[j.get("name", "")] = _Joint(
            name=j.get("name", ""), type=j.get("type", "fixed"), parent=parent.get("link", ""),
            child=child.get("link", ""), lower=_f("lower", -math.pi), upper=_f("upper", math.pi),
            velocity=_f("velocity", 0.0), mimic=None if mim is None else mim.get("joint"))
    return joints


def _chain(joints: dict[str, _Joint], root_link: str, link: str) -> list[_Joint]:
    """Joints from ``root_link`` down to ``link`` (in order)."""
    by_child = {j.child: j for j in joints.values()}
    out = []
    while link != root_link:
        j = by_child.get(link)
        if j is None:
            break
        out.append(j)
        link = j.parent
    return out[::-1]


def _root_link(root: ET.Element, joints: dict[str, _Joint]) -> str:
    links = [lk.get("name", "") for lk in root.findall("link")]
    children = {j.child for j in joints.values()}
    roots = [lk for lk in links if lk not in children]
    if not roots:
        raise RobotError("the URDF has no root link (a cycle?); fix the URDF")
    return roots[0]


def _parse_srdf_pairs(srdf_text: str) -> list[tuple[str, str]]:
    root = ET.fromstring(srdf_text)
    return [(d.get("link1", ""), d.get("link2", "")) for d in root.iter("disable_collisions")]


def _srdf_home(srdf_text: str, joints: tuple[str, ...], state: str = "default") -> np.ndarray | None:
    root = ET.fromstring(srdf_text)
    for gs in root.iter("group_state"):
        if gs.get("name") == state:
            vals = {j.get("name"): float(j.get("value", 0)) for j in gs.iter("joint")}
            if all(n in vals for n in joints):
                return np.array([vals[n] for n in joints])
    return None


# --------------------------------------------------------------------------------------------------
# the UR5 gripper (added to ur_description's UR5 as URDF links and joints)

UR5_TCP_OFFSET_M = 0.15
_UR5_GRIPPER = f"""
  <link name="ur5_gripper_body">
    <visual><origin xyz="0 0 0.035"/><geometry><box size="0.05 0.11 0.07"/></geometry>
      <material name="ur5_gripper_grey"><color rgba="0.3 0.3 0.32 1"/></material></visual>
    <collision><origin xyz="0 0 0.035"/><geometry><box size="0.05 0.11 0.07"/></geometry></collision>
    <inertial><mass value="0.6"/><origin xyz="0 0 0.035"/>
      <inertia ixx="0.0009" ixy="0" ixz="0" iyy="0.0004" iyz="0" izz="0.0007"/></inertial>
  </link>
  <joint name="ur5_gripper_mount" type="fixed">
    <parent link="tool0"/><child link="ur5_gripper_body"/><origin xyz="0 0 0" rpy="0 0 0"/>
  </joint>
  <link name="ur5_left_finger">
    <visual><origin xyz="0 0.006 0.0425"/><geometry><box size="0.02 0.012 0.085"/></geometry>
      <material name="ur5_finger_dark"><color rgba="0.15 0.15 0.15 1"/></material></visual>
    <collision><origin xyz="0 0.006 0.0425"/><geometry><box size="0.02 0.012 0.085"/></geometry></collision>
    <inertial><mass value="0.05"/><origin xyz="0 0.006 0.0425"/>
      <inertia ixx="3e-5" ixy="0" ixz="0" iyy="3e-5" iyz="0" izz="3e-6"/></inertial>
  </link>
  <link name="ur5_right_finger">
    <visual><origin xyz="0 -0.006 0.0425"/><geometry><box size="0.02 0.012 0.085"/></geometry>
      <material name="ur5_finger_dark"><color rgba="0.15 0.15 0.15 1"/></material></visual>
    <collision><origin xyz="0 -0.006 0.0425"/><geometry><box size="0.02 0.012 0.085"/></geometry></collision>
    <inertial><mass value="0.05"/><origin xyz="0 -0.006 0.0425"/>
      <inertia ixx="3e-5" ixy="0" ixz="0" iyy="3e-5" iyz="0" izz="3e-6"/></inertial>
  </link>
  <joint name="ur5_finger_joint1" type="prismatic">
    <parent link="ur5_gripper_body"/><child link="ur5_left_finger"/><origin xyz="0 0 0.07"/>
    <axis xyz="0 1 0"/><limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/>
  </joint>
  <joint name="ur5_finger_joint2" type="prismatic">
    <parent link="ur5_gripper_body"/><child link="ur5_right_finger"/><origin xyz="0 0 0.07"/>
    <axis xyz="0 -1 0"/><limit effort="100" lower="0.0" upper="0.04" velocity="0.2"/>
    <mimic joint="ur5_finger_joint1"/>
  </joint>
  <link name="ur5_tcp"/>
  <joint name="ur5_tcp_joint" type="fixed">
    <parent link="tool0"/><child link="ur5_tcp"/><origin xyz="0 0 {UR5_TCP_OFFSET_M}" rpy="0 0 0"/>
  </joint>
"""
_UR5_GRIPPER_PAIRS = [
    ("ur5_gripper_body", "ur5_left_finger"), ("ur5_gripper_body", "ur5_right_finger"),
    ("ur5_left_finger", "ur5_right_finger"), ("ur5_gripper_body", "wrist_3_link"),
    ("ur5_gripper_body", "wrist_2_link"), ("ur5_gripper_body", "ee_link"),
    ("ur5_left_finger", "wrist_3_link"), ("ur5_right_finger", "wrist_3_link"),
    ("wrist_3_link", "ee_link"), ("wrist_2_link", "ee_link"), ("wrist_1_link", "ee_link"),
]


# --------------------------------------------------------------------------------------------------
# loading


def _cache_root() -> Path:
    base = os.environ.get("STUDIO_CACHE_DIR")
    cands = [Path(base)] if base else []
    cands += [Path.home() / ".cache" / "studio", Path(tempfile.gettempdir()) / "studio-cache"]
    for c in cands:
        try:
            (c / "robots").mkdir(parents=True, exist_ok=True)
            return c / "robots"
        except OSError:
            continue
    raise RobotError("no writable cache directory for robot files; set STUDIO_CACHE_DIR")


def _atomic_write(path: Path, text: str) -> None:
    if path.is_file() and path.read_text() == text:
        return
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def _collision_setup(urdf_text: str, disabled: set[frozenset[str]], q_check: dict[str, float]
                     ) -> tuple[list[tuple[int, int]], list[tuple[str, str]]]:
    """Geometry-index pairs to check (placo's ``collisions.json``) and link pairs found touching at ``q_check``.

    Pairs between geometries of the same link or of links in ``disabled`` are dropped; pairs in contact
    at ``q_check`` (joint name -> position) are reported so the caller can disable them too.
    """
    import pinocchio as pin

    model = pin.buildModelFromXML(urdf_text)
    geom = pin.buildGeomFromUrdfString(model, urdf_text, pin.GeometryType.COLLISION)
    link_of = [model.frames[g.parentFrame].name for g in geom.geometryObjects]
    q = pin.neutral(model)
    for name, v in q_check.items():
        if model.existJointName(name):
            jid = model.getJointId(name)
            if model.joints[jid].nq == 1:
                q[model.joints[jid].idx_q] = v
    geom.addAllCollisionPairs()
    data, gdata = model.createData(), pin.GeometryData(geom)
    pin.computeCollisions(model, data, geom, gdata, q, False)
    keep, touching = [], set()
    for k, cp in enumerate(geom.collisionPairs):
        a, b = link_of[cp.first], link_of[cp.second]
        if a == b or frozenset((a, b)) in disabled:
            continue
        if gdata.collisionResults[k].isCollision():
            touching.add(tuple(sorted((a, b))))
            continue
        keep.append((int(cp.first), int(cp.second)))
    keep = [p for p in keep if tuple(sorted((link_of[p[0]], link_of[p[1]]))) not in touching]
    return keep, sorted(touching)


def _frame_names(urdf_root: ET.Element) -> list[str]:
    return [lk.get("name", "") for lk in urdf_root.findall("link")]


def _file_stamp(path: str | Path | None) -> tuple | None:
    """(resolved path, size, mtime ns) of a file, or None: part of the loaded-robot memo's key."""
    if path is None:
        return None
    p = Path(path).expanduser()
    try:
        st = p.stat()
    except OSError:
        return (str(p), None, None)
    return (str(p.resolve()), st.st_size, st.st_mtime_ns)


_LOADED = Memo(8)


def load_robot(name_or_path: str = "panda", ee_frame: str | None = None, T_world_robot: np.ndarray | None = None,
               srdf_path: str | Path | None = None) -> RobotModel:
    """Load ``"panda"``, ``"ur5"`` or a URDF file (then ``ee_frame`` is required) as a :class:`RobotModel`.

    ``T_world_robot`` (4x4, robot base -> world) defaults to :func:`default_T_world_robot` at
    :data:`DEFAULT_TABLE_HEIGHT`. For a URDF file, ``srdf_path`` (optional) lists disabled collision pairs
    and a ``default`` home pose (else the middle of the joint ranges); the gripper spec is empty and
    non-arm joints are held at 0 (clipped to their range). Continuous joints become revolute in [-pi, pi]. Raises :class:`RobotError` with the fix.

    Loading (URDF parse, mesh paths, self-collision pairs: ~50 ms for the Panda) is memoised by the robot,
    the end-effector frame and the files' size and modification time (an edited URDF loads again); each
    call returns its own copy, placed at ``T_world_robot``.
    """
    T = default_T_world_robot() if T_world_robot is None else np.asarray(T_world_robot, dtype=float)
    if T.shape != (4, 4):
        raise RobotError(f"T_world_robot must be 4x4, got shape {T.shape}")
    key = (str(name_or_path).lower() if str(name_or_path).lower() in ("panda", "ur5") else _file_stamp(name_or_path),
           ee_frame, _file_stamp(srdf_path))
    m = _LOADED.get(key)
    if m is None or not m.urdf_path.exists():    # (the written robot.urdf may have been cleaned away)
        m = _load_robot(name_or_path, ee_frame, srdf_path)
        _LOADED.put(key, m)
    return dataclasses.replace(
        m, T_world_robot=T.copy(), q_home=m.q_home.copy(), q_min=m.q_min.copy(), q_max=m.q_max.copy(),
        v_max=m.v_max.copy(), a_max=m.a_max.copy(), srdf_disabled_pairs=list(m.srdf_disabled_pairs),
        fixed_joints=dict(m.fixed_joints))


def _load_robot(name_or_path: str, ee_frame: str | None, srdf_path: str | Path | None) -> RobotModel:
    """:func:`load_robot` without the memo, placed at the default base."""
    key = str(name_or_path)
    srdf_text: str | None = None
    urdf_dir: Path | None
    if key.lower() == "panda":
        d = _erd_robots() / "panda_description"
        raw, urdf_dir = (d / "urdf" / "panda.urdf").read_text(), d / "urdf"
        srdf_text = (d / "srdf" / "panda.srdf").read_text()
        name, ee, kind = "panda", ee_frame or "panda_hand_tcp", "panda"
    elif key.lower() == "ur5":
        d = _erd_robots() / "ur_description"
        raw, urdf_dir = (d / "urdf" / "ur5_joint_limited_robot.urdf").read_text(), d / "urdf"
        raw = raw.replace("</robot>", _UR5_GRIPPER + "</robot>")
        srdf_text = (d / "srdf" / "ur5.srdf").read_text()
        name, ee, kind = "ur5", ee_frame or "ur5_tcp", "ur5"
    else:
        p = Path(key).expanduser()
        if not p.suffix and not p.exists():
            raise RobotError(f"unknown robot {key!r}; use one of {', '.join(ROBOT_NAMES)} or a path to a .urdf file")
        if not p.is_file():
            raise RobotError(f"robot file {p} does not exist; give one of {', '.join(ROBOT_NAMES)} or a URDF path")
        if ee_frame is None:
            raise RobotError(f"{p.name}: an end-effector frame is required for a URDF file (ee_frame=...)")
        try:
            raw = p.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise RobotError(f"robot file {p} cannot be read: {e}") from e
        urdf_dir = p.resolve().parent
        if srdf_path is not None:
            srdf_text = Path(srdf_path).read_text()
        name, ee, kind = p.stem, ee_frame, "urdf"

    try:
        text = resolve_mesh_paths(raw, urdf_dir)
    except RobotError as e:
        raise RobotError(f"{key}: {e}") from e
    root = ET.fromstring(text)
    if root.tag != "robot":
        raise RobotError(f"the robot file of {name!r} is XML but not a URDF (root <{root.tag}>, expected <robot>)")
    _continuous_to_revolute(root)
    text = ET.tostring(root, encoding="unicode")
    joints = _parse_joints(root)
    frames = _frame_names(root)
    if ee not in frames:
        close = [f for f in frames if ee.lower() in f.lower() or f.lower() in ee.lower()][:3]
        show = close + [f for f in frames[::-1] if f not in close][: 6 - len(close)]
        raise RobotError(f"end-effector frame {ee!r} does not exist in {name}; frames include: {', '.join(show)}")
    base = _root_link(root, joints)
    if kind == "ur5":
        base = "base_link"
    chain = [j for j in _chain(joints, base, ee) if j.type in ("revolute", "prismatic") and j.mimic is None]
    if not chain:
        raise RobotError(f"no movable joint between {base!r} and {ee!r} in {name}; pick another ee_frame")
    arm = tuple(j.name for j in chain)
    q_min = np.array([joints[n].lower for n in arm])
    q_max = np.array([joints[n].upper for n in arm])

    if kind == "panda":
        gripper = GripperSpec(0.08, 0.02, 0.045, ("panda_finger_joint1", "panda_finger_joint2"),
                              (0.0, 0.0), (0.04, 0.04))
        v_max = np.array([2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61])
        a_max = np.array([15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0])
    elif kind == "ur5":
        gripper = GripperSpec(0.08, 0.02, 0.04, ("ur5_finger_joint1", "ur5_finger_joint2"), (0.0, 0.0), (0.04, 0.04))
        v_max = np.full(6, 3.14)
        a_max = np.full(6, 8.0)
    else:
        gripper = GripperSpec()
        v_max = np.array([joints[n].velocity if joints[n].velocity > 0 else 1.0 for n in arm])
        a_max = np.full(len(arm), 5.0)

    home = None
    if srdf_text is not None:
        try:
            home = _srdf_home(srdf_text, arm)
        except ET.ParseError as e:
            raise RobotError(f"the SRDF of {name} does not parse: {e}") from e
    if kind == "ur5":
        # shoulder towards the workspace, elbow up, tool pointing down
        home = np.array([0.0, -1.9, 1.9, -1.571, -1.571, 0.0])
    if home is None:  # the middle of each joint's range: away from limits and from the stretched-out singularity
        home = 0.5 * (q_min + q_max)

    fixed = {j.name: float(np.clip(0.0, j.lower, j.upper)) for j in joints.values()
             if j.type in ("revolute", "prismatic") and j.name not in arm and j.name not in gripper.joints}

    disabled = [(a, b) for a, b in (_parse_srdf_pairs(srdf_text) if srdf_text else [])]
    if kind == "ur5":
        disabled += _UR5_GRIPPER_PAIRS
    # adjacent links never count
    disabled += [(j.parent, j.child) for j in joints.values()]
    dset = {frozenset(p) for p in disabled}
    q_check = dict(fixed)
    q_check.update(zip(gripper.joints, gripper.closed))
    q_check.update(zip(arm, home))
    try:
        pairs, touching = _collision_setup(text, dset, q_check)
    except RobotError:
        raise
    except Exception as e:  # pinocchio raises ValueError/RuntimeError on bad models
        raise RobotError(f"the robot file of {name!r} does not load: {e}") from e
    disabled += touching
    seen: set[frozenset[str]] = set()
    disabled_unique = []
    for a, b in disabled:
        k = frozenset((a, b))
        if k not in seen and a != b:
            seen.add(k)
            disabled_unique.append((a, b))

    digest = hashlib.sha256(text.encode()).hexdigest()[:12]
    cache = _cache_root() / f"{kind}-{name}-{digest}"
    cache.mkdir(parents=True, exist_ok=True)
    urdf_path = cache / "robot.urdf"
    _atomic_write(urdf_path, text)
    _atomic_write(cache / "collisions.json", json.dumps([list(p) for p in pairs]))

    T = default_T_world_robot()
    return RobotModel(name=name, urdf_path=urdf_path, urdf_text=text, ee_frame=ee, base_frame=base,
                      arm_joints=arm, gripper=gripper, q_home=np.asarray(home, dtype=float),
                      q_min=q_min, q_max=q_max, v_max=v_max, a_max=a_max, T_world_robot=T.copy(),
                      srdf_disabled_pairs=disabled_unique, fixed_joints=fixed)
