"""The demonstration and its robot plan as a ROS 2 recording: an MCAP file (``--format mcap``; Foxglove, rerun
and ``ros2 bag`` open it) or a ROS 2 bag folder (``--format rosbag2``, sqlite3 storage, bag format 8).

Topics (ROS 2 Humble types, CDR), all on one clock that starts at ``start_ns`` (the demonstration's frame k at
k / fps s, the plan's time t at t s: the robot replays while the video plays):

* ``/arm_controller/joint_trajectory`` ``trajectory_msgs/JointTrajectory``: the planned arm motion, once at the
  start; ``/gripper_controller/joint_trajectory`` the gripper's actuated joint (:mod:`studio.exports.ros`);
* ``/joint_states`` ``sensor_msgs/JointState``: MuJoCo's simulated (measured) arm and finger joints at
  :data:`~studio.exports.robot_state.RATE_HZ`; ``/tf`` ``tf2_msgs/TFMessage``: every URDF joint's
  ``T_parent_child`` at those joints; ``/tf_static``: ``world`` -> the robot's root link (``T_world_robot``) and
  ``world`` -> ``camera_color_optical_frame`` (``T_world_camera``);
* ``/robot_description`` ``std_msgs/String``: the robot's URDF (Foxglove's 3D panel draws the robot from it and TF;
  its meshes are ``file://`` paths of the machine that exported, so elsewhere the links show without meshes);
* ``/camera/color/image_raw/compressed`` JPEG, ``/camera/depth/image_raw`` 16UC1 mm (registered to colour, so
  it shares ``/camera/color/camera_info``), one per demonstration frame;
* ``/grasp_path`` ``visualization_msgs/MarkerArray``: the demonstrated grasp-point path (orange) and the
  planned end-effector path (green) as line strips in ``world``; ``/grasp_point`` the grasp point per frame.
"""

from __future__ import annotations

import re
import shutil
import zipfile
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np

from studio.exports import ros_messages as M
from studio.exports.files import atomic_path
from studio.exports.formats import ExportError
from studio.exports.robot_state import LinkFrames, RobotStates, planned_states, simulated_states
from studio.exports.ros import ARM_TOPIC, GRIPPER_TOPIC, gripper_trajectory_msg, joint_trajectory_msg, typestore

COLOR_TOPIC = "/camera/color/image_raw/compressed"
DEPTH_TOPIC = "/camera/depth/image_raw"
INFO_TOPIC = "/camera/color/camera_info"
START_NS = 1_700_000_000 * 10**9   # the recording's clock origin (a fixed date keeps exports reproducible)

Message = tuple[str, str, int, Any]   # (topic, ROS 2 type, log time ns, rosbags message)


def robot_messages(plan: dict, states: RobotStates, start_ns: int) -> Iterator[Message]:
    """The plan (arm, gripper), the joint states, TF (per state) and the static robot base transform."""
    from studio.robot.models import load_robot

    jt = "trajectory_msgs/msg/JointTrajectory"
    yield ARM_TOPIC, jt, start_ns, joint_trajectory_msg(plan, "world")
    model = load_robot(str(plan.get("robot") or "panda"))
    if model.gripper.joints:
        yield GRIPPER_TOPIC, jt, start_ns, gripper_trajectory_msg(plan, "world")
    frames = LinkFrames(model.urdf_path)
    urdf = re.sub(r'filename="(/[^"]+)"', r'filename="file://\1"', Path(model.urdf_path).read_text())
    yield "/robot_description", "std_msgs/msg/String", start_ns, M.make("std_msgs/msg/String", data=urdf)
    T_wr = np.asarray(plan.get("T_world_robot") or np.eye(4), float)
    yield "/tf_static", "tf2_msgs/msg/TFMessage", start_ns, M.tf_message(
        [M.transform(start_ns, M.WORLD, frames.root_link, T_wr)])
    for t, q in zip(states.times, states.positions, strict=True):
        t_ns = start_ns + int(round(t * 1e9))
        yield "/joint_states", "sensor_msgs/msg/JointState", t_ns, M.joint_state(t_ns, states.names, q)
        tfs = [M.transform(t_ns, p, c, T) for p, c, T in frames.transforms(states.names, q)]
        yield "/tf", "tf2_msgs/msg/TFMessage", t_ns, M.tf_message(tfs)


def demo_messages(bundle, extraction, plan: dict, start_ns: int,
                  on_frame: Callable[[], None] | None = None) -> Iterator[Message]:
    """The camera (static TF, CameraInfo, colour JPEG, depth 16UC1 per frame), the grasp point per frame and the
    demonstrated and planned paths as markers."""
    meta = bundle.meta
    yield "/tf_static", "tf2_msgs/msg/TFMessage", start_ns, M.tf_message(
        [M.transform(start_ns, M.WORLD, M.CAMERA_FRAME, meta.T_world_camera)])
    traj = np.asarray(getattr(extraction, "trajectory_world", np.zeros((0, 3))), float).reshape(-1, 3)
    ok = np.all(np.isfinite(traj), axis=1)
    paths = []
    if ok.sum() >= 2:
        paths.append(M.marker(start_ns, "demonstrated_grasp_path", 0, "line_strip", traj[ok], (1.0, 0.55, 0.1, 1.0),
                              0.005))
    ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
    if len(ee) >= 2:
        paths.append(M.marker(start_ns, "planned_ee_path", 1, "line_strip", ee[:, :3, 3], (0.15, 0.7, 0.25, 1.0),
                              0.005))
    if paths:
        yield "/grasp_path", "visualization_msgs/msg/MarkerArray", start_ns, M.marker_array(paths)
    for k in range(len(bundle)):
        t_ns = start_ns + int(round(k / float(meta.fps) * 1e9))
        yield INFO_TOPIC, "sensor_msgs/msg/CameraInfo", t_ns, M.camera_info(t_ns, meta.K, meta.width, meta.height,
                                                                              meta.distortion)
        yield COLOR_TOPIC, "sensor_msgs/msg/CompressedImage", t_ns, M.compressed_image(t_ns, bundle.color(k))
        d = bundle.depth(k)
        if d is not None:
            yield DEPTH_TOPIC, "sensor_msgs/msg/Image", t_ns, M.depth_image(t_ns, d)
        if k < len(traj) and ok[k]:
            yield "/grasp_point", "visualization_msgs/msg/Marker", t_ns, M.marker(
                t_ns, "grasp_point", 2, "sphere", traj[k], (1.0, 0.55, 0.1, 1.0), 0.02)
        if on_frame is not None:
            on_frame()


def simulated_or_planned_states(plan: dict, bundle, extraction, task: str | None = None
                                ) -> tuple[RobotStates, dict[str, Any]]:
    """The robot's joint states from MuJoCo's simulation of the plan, or (when the scene cannot be simulated,
    e.g. no table plane) the plan's own joints, said in ``facts["note"]``; ``facts`` also holds the verdict."""
    from studio.exports.simulation import simulated_run

    facts: dict[str, Any] = {}
    try:
        run, verdict = simulated_run(bundle, extraction, plan, task)
        facts["verdict"] = {k: verdict.get(k) for k in ("success", "reasons")}
        return simulated_states(plan, run), facts
    except ExportError as e:
        facts["note"] = f"joint states are the plan's commanded joints, not simulated: {e}"
        return planned_states(plan), facts


def recording_messages(plan: dict, bundle, extraction, task: str | None = None, start_ns: int = START_NS,
                       on_step: Callable[[], None] | None = None) -> tuple[list[Message], dict[str, Any]]:
    """Every message of the recording in log-time order, and facts (the joint states' source, the verdict)."""
    states, facts = simulated_or_planned_states(plan, bundle, extraction, task)
    facts["joint_states"] = states.source
    msgs = list(robot_messages(plan, states, start_ns)) + list(demo_messages(bundle, extraction, plan, start_ns, on_step))
    msgs.sort(key=lambda m: m[2])
    return msgs, facts


def write_mcap(path: Path, messages: list[Message]) -> None:
    """``messages`` into an MCAP file: ``ros2msg`` schemas (the typestore's full definitions), CDR payloads,
    zstd-compressed chunks (the ``mcap`` writer's default)."""
    from mcap.writer import Writer

    ts = typestore(2)
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="studio")
        schemas: dict[str, int] = {}
        channels: dict[str, int] = {}
        for topic, typ, t_ns, msg in messages:
            if typ not in schemas:
                schemas[typ] = w.register_schema(name=typ, encoding="ros2msg",
                                                  data=ts.generate_msgdef(typ, ros_version=2)[0].encode())
            if topic not in channels:
                channels[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=schemas[typ])
            w.add_message(channels[topic], log_time=t_ns, data=bytes(ts.serialize_cdr(msg, typ)), publish_time=t_ns)
        w.finish()


def write_rosbag2(folder: Path, messages: list[Message]) -> None:
    """``messages`` into a new ROS 2 bag folder (``metadata.yaml`` + sqlite3 ``.db3``) with ``rosbags``."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    ts = typestore(2)
    with Writer(folder, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns: dict[str, Any] = {}
        for topic, typ, t_ns, msg in messages:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], t_ns, bytes(ts.serialize_cdr(msg, typ)))


def _write_folder_atomic(out: Path, msgs: list[Message]) -> None:
    """Write the bag into a hidden sibling folder, then swap it in place of ``out`` (an older bag there is
    removed only once the new one is complete)."""
    import tempfile

    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        write_rosbag2(stage / "bag", msgs)     # folders made by mkdir / sqlite: modes through the umask
        if out.exists():
            out.rename(stage / "old")
        (stage / "bag").rename(out)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def write_bag(fmt: str, out: Path, plan: dict, bundle, extraction, task: str | None = None,
              on_step: Callable[[], None] | None = None) -> dict[str, Any]:
    """Write the recording as ``fmt`` ("mcap" or "rosbag2") to ``out`` (atomically); a rosbag2 is a folder, or
    its zip when ``out`` ends in ``.zip``. Returns facts (topics, messages, the joint states' source)."""
    msgs, facts = recording_messages(plan, bundle, extraction, task, on_step=on_step)
    out = Path(out)
    if fmt == "mcap":
        with atomic_path(out, ".mcap") as tmp:
            write_mcap(tmp, msgs)
    elif out.suffix.lower() == ".zip":
        with atomic_path(out, ".zip") as tmp:
            stage = tmp.with_name(tmp.name + ".d")
            try:
                write_rosbag2(stage / out.stem, msgs)
                with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
                    for p in sorted((stage / out.stem).iterdir()):
                        z.write(p, f"{out.stem}/{p.name}")
            finally:
                shutil.rmtree(stage, ignore_errors=True)
    else:
        if out.exists() and not (out / "metadata.yaml").is_file():
            raise ExportError(f"--out {out}: exists and is not a ROS 2 bag; give a new folder (or a .zip)")
        _write_folder_atomic(out, msgs)
    facts["topics"] = sorted({m[0] for m in msgs})
    facts["messages"] = len(msgs)
    return facts
