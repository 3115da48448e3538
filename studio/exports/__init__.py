"""Exports of a planned demonstration: the plan as JSON, CSV or ROS ``JointTrajectory`` messages (ROS 2 and
ROS 1, built with ``rosbags``' types), the tongs' state-action arrays, the simulation video (H.264), a
standalone 3D replay (HTML), MCAP and ROS 2 bags (plan, simulated joint states and TF, the demonstration's
images, the grasp-point path), and a rerun recording.

Units everywhere: seconds (plan clock, 0 = plan start), radians for revolute joints and the URDF's units
(metres) for prismatic ones, metres in the world frame (z up, the table top at ``z = table_height``);
``gripper`` is the plan's command, 0 = open .. 1 = closed. ``T_world_robot`` maps robot base coordinates
to world coordinates.

One concept per module:

* :mod:`~studio.exports.formats` the formats and errors; :mod:`~studio.exports.files` atomic writes (0644
  through the umask) and safe names;
* pure functions on the plan JSON (what ``studio plan --out`` writes): :mod:`~studio.exports.plan_files`
  (JSON, CSV), :mod:`~studio.exports.ros` (JointTrajectory messages and YAML), :mod:`~studio.exports.tongs`;
* bundle-level exports that need the demonstration: :mod:`~studio.exports.simulation` (MuJoCo),
  :mod:`~studio.exports.video` (H.264), :mod:`~studio.exports.html` (viser replay), :mod:`~studio.exports.bag`
  (MCAP / rosbag2), :mod:`~studio.exports.rerun` (.rrd); :func:`write_export` dispatches;
* session-level, cached: :mod:`studio.service.planning` (:func:`session_plan`, :func:`session_simulation`,
  :func:`session_export`; also re-exported here and by :mod:`~studio.exports.session`), reading the
  annotations through :mod:`~studio.exports.annotations`.
"""

from studio.errors import StudioError
from studio.exports.annotations import plan_settings_from_annotations, user_grasps
from studio.exports.files import _video_to, _write_atomic, atomic_path, file_mode, safe_name
from studio.exports.formats import (
    EXPORT_VERSION,
    FORMATS,
    ExportError,
    ExportFormat,
    ExportNotAvailable,
    UnknownFormat,
    check_format,
    export_filename,
)
from studio.exports.html import demo_point_cloud, scene_html, scene_html_for_demo, side_view
from studio.exports.plan_files import (
    _num,
    _plan_arrays,
    plan_csv,
    plan_from_json,
    plan_json,
    plan_json_text,
    read_plan_csv,
    require_motion,
)
from studio.exports.ros import (
    gripper_joint_positions,
    gripper_trajectory_msg,
    joint_trajectory,
    joint_trajectory_msg,
    joint_trajectory_yaml,
    joint_velocities,
    message_to_dict,
    serialize,
)
from studio.exports.simulation import simulate_json
from studio.exports.tongs import tongs_arrays, tongs_result_from_json
from studio.exports.write import write_export

__all__ = [
    "CACHE_KEEP", "CACHE_SUBDIR", "EXPORT_VERSION", "FORMATS", "CachedResult", "ExportError", "ExportFile",
    "ExportFormat", "ExportNotAvailable", "SessionInputs", "StudioError", "UnknownFormat", "atomic_path", "check_format",
    "demo_point_cloud", "export_filename", "file_mode", "gripper_joint_positions", "gripper_trajectory_msg",
    "joint_trajectory", "joint_trajectory_msg", "joint_trajectory_yaml", "joint_velocities", "message_to_dict",
    "plan_csv", "plan_from_json", "plan_json", "plan_json_text", "plan_settings_from_annotations", "read_plan_csv",
    "require_motion", "safe_name", "scene_html", "scene_html_for_demo", "serialize", "session_export",
    "session_inputs", "session_plan", "session_simulation", "side_view", "simulate_json", "tongs_arrays",
    "tongs_result_from_json", "user_grasps", "write_export",
    "_num", "_plan_arrays", "_state_errors", "_video_to", "_write_atomic",
]


_SESSION = {"CACHE_KEEP", "CACHE_SUBDIR", "CachedResult", "ExportFile", "SessionInputs", "_state_errors", "session_export",
            "session_inputs", "session_plan", "session_simulation"}


def __getattr__(name: str):
    """The session-level names (:mod:`studio.service.planning`, which builds on this package) on first use:
    importing them here at once would be an import circle."""
    if name in _SESSION:
        from studio.service import planning

        return getattr(planning, name)
    raise AttributeError(f"module 'studio.exports' has no attribute {name!r}")
