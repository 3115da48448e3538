"""The export formats (name, file suffix, media type) and the export errors."""

from __future__ import annotations

from dataclasses import dataclass

from studio.errors import StudioError

EXPORT_VERSION = 1


@dataclass(frozen=True)
class ExportFormat:
    """One export format: file name suffix (after ``<stem>-``), HTTP media type, what it holds."""

    name: str
    suffix: str
    media_type: str
    description: str


FORMATS: dict[str, ExportFormat] = {f.name: f for f in (
    ExportFormat("json", "plan.json", "application/json", "the plan, exactly as 'studio plan --out' writes it"),
    ExportFormat("csv", "plan.csv", "text/csv", "joint positions: time (s), one column per joint (rad), gripper "
                 "(0 open .. 1 closed), one row per plan sample"),
    ExportFormat("ros", "joint_trajectory.yaml", "application/x-yaml", "the arm's trajectory_msgs/JointTrajectory "
                 "as YAML for 'ros2 topic pub' (ROS 2 by default, ROS 1 with --ros 1; positions rad, velocities "
                 "rad/s); with --gripper a second document for the gripper's actuated joint"),
    ExportFormat("npz", "tongs.npz", "application/octet-stream", "the tongs' state-action arrays (DeepClaw style; "
                 "demonstrations with the AprilTag tongs only)"),
    ExportFormat("mp4", "simulation.mp4", "video/mp4", "the MuJoCo simulation of the plan (H.264, yuv420p: plays in "
                 "browsers)"),
    ExportFormat("html", "scene.html", "text/html", "a standalone 3D replay (viser) that opens without a server"),
    ExportFormat("mcap", "plan.mcap", "application/octet-stream", "an MCAP file with ROS 2 messages (Foxglove, "
                 "rerun, ros2 bag): the planned JointTrajectory, simulated JointState and TF, the demo's colour and "
                 "depth with CameraInfo, the grasp-point path as markers"),
    ExportFormat("rosbag2", "rosbag2.zip", "application/zip", "the same messages as mcap in a ROS 2 bag folder "
                 "(metadata.yaml + sqlite3 .db3), zipped; 'ros2 bag play' reads the unzipped folder"),
    ExportFormat("rrd", "recording.rrd", "application/octet-stream", "a rerun recording: the video, boxes, "
                 "keypoints, the 3D trajectory and the robot's joints on one timeline"),
)}


class ExportError(StudioError):
    """An export cannot be made from this input (the message says why and what to do)."""


class UnknownFormat(ExportError):
    """The export format is not one of :data:`FORMATS`."""


class ExportNotAvailable(ExportError):
    """The export does not apply to this demonstration in its current state (no tongs, no plan samples, ...)."""


def check_format(fmt: str) -> ExportFormat:
    """The :class:`ExportFormat` named ``fmt``; raises :class:`UnknownFormat` listing the formats."""
    f = FORMATS.get(str(fmt).lower().lstrip("."))
    if f is None:
        raise UnknownFormat(f"unknown export format {fmt!r}; choose one of {', '.join(FORMATS)}")
    return f


def export_filename(stem: str, fmt: str) -> str:
    """Download file name: ``<stem>-plan.json``, ``<stem>-simulation.mp4``, ... with ``stem`` made safe
    (:func:`studio.exports.files.safe_name`)."""
    from studio.exports.files import safe_name

    return f"{safe_name(stem)}-{check_format(fmt).suffix}"

