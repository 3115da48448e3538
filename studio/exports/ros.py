"""The plan as ROS ``trajectory_msgs/JointTrajectory`` messages, built with ``rosbags``' own message types.

ROS 2 (Humble/Jazzy, the default): ``std_msgs/Header`` has no ``seq``; ``builtin_interfaces/Time`` and
``Duration`` are ``sec``/``nanosec``. ROS 1 (Noetic): ``header.seq``; times print as ``secs``/``nsecs`` (the
YAML that ``rostopic pub`` reads). The messages are instances of the ``rosbags`` typestore's classes, so they
serialise (CDR, ROS 1) exactly as a ROS node receives them.

The arm and the gripper are separate messages: an arm controller (``joint_trajectory_controller``) rejects
joints it does not own, and the second finger of a parallel gripper is a URDF ``mimic`` joint that no
controller commands. The gripper trajectory holds only the gripper's actuated (non-mimic) joint(s), positions
in the URDF's units (m for the Panda's prismatic fingers), linear between the robot's open and closed positions
for the plan's 0 (open) .. 1 (closed) command.

Units: positions rad (prismatic m), velocities rad/s (m/s), ``time_from_start`` from the plan's start.
"""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from dataclasses import fields, is_dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from studio.exports.formats import ExportError, ExportNotAvailable
from studio.exports.plan_files import _num, _plan_arrays

JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
#: Topics a robot usually listens on (``ros2_control``'s joint_trajectory_controller); written into the YAML
#: comments and used as the bag exports' topic names.
ARM_TOPIC = "/arm_controller/joint_trajectory"
GRIPPER_TOPIC = "/gripper_controller/joint_trajectory"


@lru_cache(maxsize=2)
def typestore(ros: int = 2):
    """The ``rosbags`` typestore of ROS ``ros`` (2: Humble, whose messages Jazzy shares here; 1: Noetic)."""
    from rosbags.typesys import Stores, get_typestore

    if ros not in (1, 2):
        raise ExportError(f"ROS version {ros!r} is not supported; use --ros 2 (Humble, Jazzy) or --ros 1 (Noetic)")
    return get_typestore(Stores.ROS2_HUMBLE if ros == 2 else Stores.ROS1_NOETIC)


def joint_velocities(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(M, n) joint velocities (rad/s) by finite differences on the plan's (possibly uneven) clock: central
    differences inside (``np.gradient`` with the sample times), zero at the first and the last sample (a plan
    starts and ends at rest)."""
    t = np.asarray(times, float)
    q = np.asarray(positions, float)
    if len(t) < 2:
        return np.zeros_like(q)
    v = np.gradient(q, t, axis=0, edge_order=1)
    v[0] = 0.0
    v[-1] = 0.0
    return v


def _sec_nanosec(t: float) -> tuple[int, int]:
    ns = int(round(float(t) * 1e9))
    return ns // 1_000_000_000, ns % 1_000_000_000


def actuated_gripper_joints(robot: str) -> tuple[list[str], np.ndarray, np.ndarray]:
    """The gripper's actuated finger joints of ``robot`` (its URDF joints without ``<mimic>``), with their open and
    closed positions (URDF units); empty for a robot without a gripper spec."""
    from studio.robot.models import load_robot

    model = load_robot(robot)
    g = model.gripper
    if not g.joints:
        return [], np.zeros(0), np.zeros(0)
    mimic = set()
    try:
        for j in ET.parse(model.urdf_path).getroot().iter("joint"):
            if j.find("mimic") is not None:
                mimic.add(j.get("name"))
    except (OSError, ET.ParseError):
        pass
    keep = [i for i, n in enumerate(g.joints) if n not in mimic] or [0]
    return ([g.joints[i] for i in keep], np.asarray(g.open, float)[keep], np.asarray(g.closed, float)[keep])


def gripper_joint_positions(plan: dict, gripper: np.ndarray) -> tuple[list[str], np.ndarray]:
    """The gripper's actuated joints (names, (M, k) positions in URDF units, m) for the plan's gripper command
    (0 open .. 1 closed, linear between the robot's open and closed positions)."""
    names, o, c = actuated_gripper_joints(str(plan.get("robot") or "panda"))
    g = np.asarray(gripper, float)
    return names, o[None, :] + (c - o)[None, :] * g[:, None]


def _trajectory_msg(names: list[str], t: np.ndarray, q: np.ndarray, frame_id: str, ros: int):
    ts = typestore(ros)
    T = ts.types
    Time = T["builtin_interfaces/msg/Time"]
    Duration = T["builtin_interfaces/msg/Duration"]
    hdr = {"stamp": Time(sec=0, nanosec=0), "frame_id": frame_id}
    if ros == 1:
        hdr["seq"] = 0
    header = T["std_msgs/msg/Header"](**hdr)
    v = joint_velocities(t, q)
    empty = np.zeros(0, np.float64)
    Point = T["trajectory_msgs/msg/JointTrajectoryPoint"]
    points = [Point(positions=np.asarray(q[k], np.float64), velocities=np.asarray(v[k], np.float64),
                    accelerations=empty, effort=empty, time_from_start=Duration(*_sec_nanosec(t[k])))
              for k in range(len(t))]
    return T[JOINT_TRAJECTORY](header=header, joint_names=list(names), points=points)


def joint_trajectory_msg(plan: dict, frame_id: str = "world", ros: int = 2):
    """The arm's ``trajectory_msgs/JointTrajectory`` (a ``rosbags`` message of ROS ``ros``): header stamp 0
    ("start now"), the arm joints, per plan sample positions (rad), velocities (:func:`joint_velocities`), no
    accelerations or effort, ``time_from_start`` (ns rounded)."""
    names, t, q, _g = _plan_arrays(plan)
    return _trajectory_msg(names, t, q, frame_id, ros)


def gripper_trajectory_msg(plan: dict, frame_id: str = "world", ros: int = 2):
    """The gripper's own ``JointTrajectory``: only its actuated joint(s) (:func:`actuated_gripper_joints`), on the
    plan's clock. Raises :class:`ExportNotAvailable` for a robot without a gripper."""
    _n, t, _q, g = _plan_arrays(plan)
    names, gq = gripper_joint_positions(plan, g)
    if not names:
        raise ExportNotAvailable(f"robot {plan.get('robot')!r} has no gripper joints to export; drop --gripper")
    return _trajectory_msg(names, t, gq, frame_id, ros)


def message_to_dict(msg: Any, ros: int = 2) -> Any:
    """A ``rosbags`` message as plain Python (dicts, lists, numbers, str) with the field names a ROS ``ros``
    command line tool reads: ROS 1 times and durations as ``secs``/``nsecs``."""
    if is_dataclass(msg):
        out = {}
        for f in fields(msg):
            if f.name.startswith("__"):
                continue
            key = f.name
            if ros == 1 and type(msg).__name__.endswith(("Time", "Duration")) and key in ("sec", "nanosec"):
                key = {"sec": "secs", "nanosec": "nsecs"}[key]
            out[key] = message_to_dict(getattr(msg, f.name), ros)
        return out
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, (list, tuple)):
        return [message_to_dict(x, ros) for x in msg]
    return msg


def joint_trajectory(plan: dict, frame_id: str = "world", ros: int = 2) -> dict[str, Any]:
    """:func:`joint_trajectory_msg` as a dict (ROS ``ros`` field names)."""
    return message_to_dict(joint_trajectory_msg(plan, frame_id, ros), ros)


def _scalar(v: Any) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return _num(v)


def _yaml(d: Any, indent: int) -> list[str]:
    """Block mappings and sequences of mappings; lists of scalars in flow style (as ``ros2 topic echo`` prints)."""
    pad = " " * indent
    lines: list[str] = []
    for k, v in d.items():
        if isinstance(v, dict):
            lines += [f"{pad}{k}:", *_yaml(v, indent + 2)]
        elif isinstance(v, list) and v and isinstance(v[0], dict):
            lines.append(f"{pad}{k}:")
            for item in v:
                sub = _yaml(item, indent + 4)
                lines += [f"{pad}  - {sub[0].lstrip()}", *sub[1:]]
        elif isinstance(v, list):
            lines.append(f"{pad}{k}: [" + ", ".join(_scalar(x) for x in v) + "]")
        else:
            lines.append(f"{pad}{k}: {_scalar(v)}")
    return lines


def message_yaml(msg: Any, ros: int = 2, comment: str = "") -> str:
    """A ``rosbags`` message as the YAML that ``ros2 topic pub TOPIC TYPE "$(cat FILE)"`` (ROS 2) or ``rostopic
    pub -f FILE`` (ROS 1) reads; loads with ``yaml.safe_load`` into :func:`message_to_dict`."""
    head = [f"# {line}" for line in comment.splitlines()] if comment else []
    return "\n".join(head + _yaml(message_to_dict(msg, ros), 0)) + "\n"


def joint_trajectory_yaml(plan: dict, frame_id: str = "world", include_gripper: bool = False, ros: int = 2) -> str:
    """The arm's JointTrajectory as YAML; with ``include_gripper`` a second YAML document (after ``---``) holds
    the gripper's own JointTrajectory (:func:`gripper_trajectory_msg`), for the gripper's controller."""
    names, t, _q, _g = _plan_arrays(plan)
    kind = "trajectory_msgs/msg/JointTrajectory" if ros == 2 else "trajectory_msgs/JointTrajectory"
    pub = "ros2 topic pub --once TOPIC trajectory_msgs/msg/JointTrajectory \"$(cat FILE)\"" if ros == 2 else \
        "rostopic pub -1 TOPIC trajectory_msgs/JointTrajectory -f FILE"
    if include_gripper:
        pub += " (one document per file: the gripper's is after ---)"
    robot = json.dumps(str(plan.get("robot")))
    text = message_yaml(joint_trajectory_msg(plan, frame_id, ros), ros,
                        f"{kind} (ROS {ros}) for {ARM_TOPIC}: robot {robot} arm, {len(t)} points; positions rad "
                        f"(prismatic m), velocities rad/s (m/s)\npublish: {pub}")
    if include_gripper:
        g = gripper_trajectory_msg(plan, frame_id, ros)
        text += "---\n" + message_yaml(g, ros, f"{kind} (ROS {ros}) for {GRIPPER_TOPIC}: robot {robot} gripper, "
                                       f"actuated joint(s) {', '.join(g.joint_names)} only (m)")
    return text


def serialize(msg: Any, ros: int = 2) -> bytes:
    """``msg`` serialised as it travels on the wire: CDR (ROS 2) or the ROS 1 format."""
    ts = typestore(ros)
    ser = ts.serialize_cdr if ros == 2 else ts.serialize_ros1
    return bytes(ser(msg, msg.__msgtype__))
