"""Convert recordings into bundles: ROS 1 ``.bag``, ROS 2 bag folders, ``.mcap`` files (ROS 2 schemas, or
Foxglove's protobuf schemas ``foxglove.RawImage`` / ``CompressedImage`` / ``CameraCalibration``) and TUM RGB-D
folders. :func:`import_recording` is the entry point.

One concept per module: :mod:`~studio.io.recordings.reader` opens recordings (``rosbags``' AnyReader,
:mod:`~studio.io.recordings.mcap_foxglove` for protobuf MCAPs), :mod:`~studio.io.recordings.topics` chooses the
colour, depth and CameraInfo topics, :mod:`~studio.io.recordings.decode` decodes images and intrinsics,
:mod:`~studio.io.recordings.timing` pairs frames by timestamp, :mod:`~studio.io.recordings.realsense` reads the
depth units and extrinsics and registers depth recorded in its own camera to the colour camera,
:mod:`~studio.io.recordings.rosbag` converts a ROS recording, :mod:`~studio.io.recordings.tum` a TUM folder.
Timestamps are integer nanoseconds internally; ``max_pair_dt`` is in seconds.
"""

from studio.io.recordings.decode import (
    CAMERA_INFO,
    COLOR_SUPPORTED,
    COMPRESSED,
    IMAGE,
    SUPPORTED,
    compressed_depth_to_depth,
    compressed_to_rgb,
    decode_color,
    decode_depth,
    image_to_depth,
    image_to_rgb,
    intrinsics,
    metres_to_mm,
)
from studio.io.recordings.output import DEFAULT_T_WORLD_CAMERA, ImportReport
from studio.io.recordings.realsense import DEPTH_UNITS_NAMES, FLOAT32, Registration, register_depth
from studio.io.recordings.rosbag import import_recording
from studio.io.recordings.timing import estimate_fps, pair_frames, stamp_ns
from studio.io.recordings.topics import Stream, TopicChoice, choose_depth_info, choose_topics
from studio.io.recordings.tum import import_tum, is_tum_folder

__all__ = [
    "CAMERA_INFO", "COLOR_SUPPORTED", "COMPRESSED", "DEFAULT_T_WORLD_CAMERA", "DEPTH_UNITS_NAMES", "FLOAT32", "IMAGE",
    "ImportReport", "Registration", "SUPPORTED", "Stream", "TopicChoice", "choose_depth_info", "choose_topics",
    "compressed_depth_to_depth", "compressed_to_rgb", "decode_color", "decode_depth", "estimate_fps", "image_to_depth",
    "image_to_rgb", "import_recording", "import_tum", "intrinsics", "is_tum_folder", "metres_to_mm", "pair_frames",
    "register_depth", "stamp_ns",
]
