"""RealSense recordings whose depth is in its own camera (as librealsense's own sample recordings: depth fx ~390
vs colour ~613): the bags are built with rosbags (two cameras with different intrinsics, sizes and lens
distortion, an extrinsic between them), the depth is of a tilted flat wall ray-cast in the depth camera, and
the imported (registered) depth must agree with the same wall seen from the colour camera."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from test_recordings import TS1, TS2, header, image_msg, info_msg, write_ros1, write_ros2

from studio.errors import RecordingError
from studio.io import open_bundle
from studio.io.recordings import import_recording

WC, HC = 160, 120                      # colour
WD, HD = 128, 96                       # depth: another size, a wider field of view (smaller focal length)
KC = np.array([[150.0, 0, 81.0], [0, 151.0, 59.0], [0, 0, 1]])
KD = np.array([[95.0, 0, 63.0], [0, 95.5, 48.5], [0, 0, 1]])
T0, PERIOD, N = 1_700_000_000 * 10**9, 33_333_333, 4
#: depth camera -> colour camera: 15 mm to the side, 2 mm forward, turned 2 degrees about y and 1 about x
T_CD = np.eye(4)
T_CD[:3, :3] = Rotation.from_euler("yx", [2.0, 1.0], degrees=True).as_matrix()
T_CD[:3, 3] = [-0.015, 0.0005, 0.002]
#: the wall in the colour frame: n . P = d (a plane about 0.8 m away, tilted)
N_C = np.array([0.25, -0.1, -1.0]) / np.linalg.norm([0.25, -0.1, -1.0])
D_C = -0.8 * np.linalg.norm([0.25, -0.1, -1.0]) ** -1 * 1.0


def _rays(w: int, h: int, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """(h, w, 3) undistorted rays with z = 1 of every pixel (OpenCV's model, the same as the CameraInfo's)."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    n = cv2.undistortPoints(np.stack([u, v], -1).reshape(-1, 1, 2), K, dist).reshape(h, w, 2)
    return np.concatenate([n, np.ones((h, w, 1))], -1)


DIST = np.array([0.1, -0.05, 0.0, 0.0, 0.01])   # what info_msg writes for both cameras


def wall_depth_in_depth_camera(units_m: float) -> np.ndarray:
    R, t = T_CD[:3, :3], T_CD[:3, 3]
    n_d, d_d = R.T @ N_C, D_C - N_C @ t          # the plane in depth-camera coordinates
    z = d_d / (_rays(WD, HD, KD, DIST) @ n_d)
    return np.rint(z / units_m).astype(np.uint16)


def wall_depth_in_colour_camera() -> np.ndarray:
    return D_C / (_rays(WC, HC, KC, DIST) @ N_C)


def rs_topics(ts, extrinsics: str) -> dict:
    """A two-camera RealSense recording: SDK layout with .../tf/0 extrinsics, or driver layout with /tf_static."""
    sdk = extrinsics == "sdk"
    rgb = np.zeros((HC, WC, 3), np.uint8)
    rgb[::4] = 200
    depth = wall_depth_in_depth_camera(0.001 if not sdk else 0.0001)
    cf, df = ("color", "depth") if sdk else ("camera_color_optical_frame", "camera_depth_optical_frame")
    names = (("/device_0/sensor_1/Color_0/image/data", "/device_0/sensor_1/Color_0/info/camera_info",
              "/device_0/sensor_0/Depth_0/image/data", "/device_0/sensor_0/Depth_0/info/camera_info") if sdk else
             ("/camera/color/image_raw", "/camera/color/camera_info", "/camera/depth/image_rect_raw",
              "/camera/depth/camera_info"))
    times = [T0 + i * PERIOD for i in range(N)]
    topics = {
        names[0]: ("sensor_msgs/msg/Image", [(t, image_msg(ts, t, "rgb8", rgb, cf)) for t in times]),
        names[1]: ("sensor_msgs/msg/CameraInfo", [(times[0], info_msg(ts, times[0], KC, WC, HC, cf))]),
        names[2]: ("sensor_msgs/msg/Image", [(t + 1_000_000, image_msg(ts, t + 1_000_000, "16UC1", depth, df))
                                             for t in times]),
        names[3]: ("sensor_msgs/msg/CameraInfo", [(times[0], info_msg(ts, times[0], KD, WD, HD, df))]),
    }
    T = ts.types
    quat = Rotation.from_matrix

    def transform(M):
        x, y, z, w = quat(M[:3, :3]).as_quat()
        return T["geometry_msgs/msg/Transform"](translation=T["geometry_msgs/msg/Vector3"](*M[:3, 3]),
                                                rotation=T["geometry_msgs/msg/Quaternion"](x, y, z, w))
    if sdk:   # librealsense: each stream's extrinsics to the reference stream (here the depth stream)
        topics["/device_0/sensor_0/Depth_0/tf/0"] = ("geometry_msgs/msg/Transform", [(T0, transform(np.eye(4)))])
        topics["/device_0/sensor_1/Color_0/tf/0"] = ("geometry_msgs/msg/Transform",
                                                     [(T0, transform(np.linalg.inv(T_CD)))])
        topics["/device_0/sensor_0/option/Depth Units/value"] = ("std_msgs/msg/Float32",
                                                                 [(T0, T["std_msgs/msg/Float32"](data=0.0001))])
    else:     # realsense2_camera: camera_link -> each optical frame on /tf_static
        T_link_color = np.eye(4)
        T_link_color[:3, :3] = Rotation.from_euler("zx", [-90, -90], degrees=True).as_matrix()
        T_link_depth = T_link_color @ T_CD                     # so that T_color_depth = T_CD
        trs = [T["geometry_msgs/msg/TransformStamped"](header=header(ts, T0, "camera_link"), child_frame_id=c,
                                                       transform=transform(M))
               for c, M in ((cf, T_link_color), (df, T_link_depth))]
        topics["/tf_static"] = ("tf2_msgs/msg/TFMessage", [(T0, T["tf2_msgs/msg/TFMessage"](transforms=trs))])
    return topics


@pytest.mark.parametrize("layout", ["sdk_ros1", "driver_ros2"])
def test_registered_wall_agrees_with_the_colour_geometry(tmp_path, layout):
    if layout == "sdk_ros1":
        rec = write_ros1(tmp_path / "rec.bag", rs_topics(TS1, "sdk"))
    else:
        rec = write_ros2(tmp_path / "rec", rs_topics(TS2, "tf"))
    report = import_recording(rec, tmp_path / "b")
    said = [m for m in report.messages if "registered to the colour camera" in m]
    assert said and "fx 95.0" in said[0] and "fx 150.0" in said[0], report.messages
    assert ("/tf/0" in said[0]) == (layout == "sdk_ros1") and ("/tf_static" in said[0]) == (layout != "sdk_ros1")
    b = open_bundle(report.path)
    assert (b.meta.width, b.meta.height) == (WC, HC) and np.allclose(b.meta.K, KC)
    assert b.meta.extra["source"]["depth_registered_to_color"] is True
    got = b.depth(1)
    want = wall_depth_in_colour_camera()
    assert got.shape == (HC, WC)
    inner = np.zeros_like(want, bool)
    inner[6:-6, 6:-6] = True                  # the depth camera sees all of it (its field of view is wider)
    ok = np.isfinite(got) & inner
    assert ok.sum() >= 0.98 * inner.sum(), f"holes: {1 - ok.sum() / inner.sum():.3f} of the colour pixels"
    err = np.abs(got[ok] - want[ok])
    step = b.meta.depth_scale
    assert np.median(err) < 0.002 and err.max() < 0.006, (np.median(err), err.max())
    # without registration (depth taken pixel for pixel) it would be off by far more: the test can tell
    naive = cv2.resize(wall_depth_in_depth_camera(step).astype(np.float64) * step, (WC, HC),
                       interpolation=cv2.INTER_NEAREST)
    assert np.median(np.abs(naive[inner] - want[inner])) > 5 * max(np.median(err), step)


def test_missing_extrinsics_names_file_topic_and_fix(tmp_path):
    topics = rs_topics(TS2, "tf")
    del topics["/tf_static"]
    rec = write_ros2(tmp_path / "rec", topics)
    with pytest.raises(RecordingError) as e:
        import_recording(rec, tmp_path / "b")
    msg = str(e.value)
    assert str(rec) in msg and "/camera/depth/image_rect_raw" in msg and "/tf_static" in msg
    assert "align_depth.enable:=true" in msg


def test_depth_info_topic_flag(tmp_path):
    rec = write_ros2(tmp_path / "rec", rs_topics(TS2, "tf"))
    with pytest.raises(RecordingError, match="--depth-info-topic /nope: no such CameraInfo topic"):
        import_recording(rec, tmp_path / "b", depth_info_topic="/nope")
    report = import_recording(rec, tmp_path / "b", depth_info_topic="/camera/depth/camera_info")
    assert any("(given)" in m and "/camera/depth/camera_info" in m for m in report.messages)
