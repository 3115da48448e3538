"""Other recorders' files as input: MCAP written with Foxglove's own protobuf schemas (foxglove.RawImage /
CompressedImage / CameraCalibration, written by ``mcap-protobuf-support`` as Foxglove's SDK does), MCAP with ROS 2
schemas written by ``mcap-ros2-support`` (not by ros2 bag), and TUM RGB-D benchmark folders."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from test_recordings import FPS, H, K, N, PERIOD, T0, W, color_frame, depth_frame

from studio.errors import RecordingError
from studio.io import open_bundle
from studio.io.recordings import import_recording


def _ts(t_ns: int):
    from google.protobuf.timestamp_pb2 import Timestamp

    return Timestamp(seconds=t_ns // 10**9, nanos=t_ns % 10**9)


def write_foxglove_mcap(path, compressed: bool = False, with_calibration: bool = True):
    from foxglove_schemas_protobuf.CameraCalibration_pb2 import CameraCalibration
    from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
    from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
    from mcap_protobuf.writer import Writer

    with open(path, "wb") as f, Writer(f) as w:
        for i in range(N):
            t = T0 + i * PERIOD
            rgb = color_frame(i)
            if compressed:
                ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
                w.write_message("/cam/color", CompressedImage(timestamp=_ts(t), frame_id="cam", data=buf.tobytes(),
                                                              format="png"), log_time=t, publish_time=t)
            else:
                w.write_message("/cam/color", RawImage(timestamp=_ts(t), frame_id="cam", width=W, height=H,
                                                       encoding="rgb8", step=3 * W, data=rgb.tobytes()),
                                log_time=t, publish_time=t)
            d = depth_frame(i)
            w.write_message("/cam/depth", RawImage(timestamp=_ts(t), frame_id="cam", width=W, height=H,   # step unset
                                                   encoding="16UC1", data=d.astype("<u2").tobytes()),
                            log_time=t, publish_time=t)
            if with_calibration:
                w.write_message("/cam/calibration", CameraCalibration(
                    timestamp=_ts(t), frame_id="cam", width=W, height=H, distortion_model="plumb_bob",
                    D=[0.0] * 5, K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
                    P=np.hstack([K, np.zeros((3, 1))]).ravel().tolist()), log_time=t, publish_time=t)
    return path


@pytest.mark.parametrize("compressed", [False, True])
def test_foxglove_protobuf_mcap(tmp_path, compressed):
    rec = write_foxglove_mcap(tmp_path / "fox.mcap", compressed)
    report = import_recording(rec, tmp_path / "b")
    assert (report.color_topic, report.depth_topic, report.info_topic) == ("/cam/color", "/cam/depth",
                                                                          "/cam/calibration")
    b = open_bundle(report.path)
    assert len(b) == N and np.allclose(b.meta.K, K) and b.meta.fps == pytest.approx(FPS, rel=1e-3)
    for i in (0, N - 1):
        np.testing.assert_array_equal(b.color(i), color_frame(i))
        np.testing.assert_array_equal(b.depth_raw(i), depth_frame(i))


def test_foxglove_mcap_without_calibration_names_file_and_fix(tmp_path):
    rec = write_foxglove_mcap(tmp_path / "fox.mcap", with_calibration=False)
    with pytest.raises(RecordingError, match="no sensor_msgs/CameraInfo topic.*camera_info topic with the images"):
        import_recording(rec, tmp_path / "b")


def test_ros2_schema_mcap_written_by_mcap_ros2(tmp_path):
    from mcap_ros2.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    rec = tmp_path / "ros2.mcap"
    with open(rec, "wb") as f:
        w = Writer(f)
        sch = {t: w.register_msgdef(t, ts.generate_msgdef(t, ros_version=2)[0])
               for t in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CameraInfo")}
        for i in range(N):
            t = T0 + i * PERIOD
            hdr = {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": "cam"}
            w.write_message("/c/image", sch["sensor_msgs/msg/Image"], {
                "header": hdr, "height": H, "width": W, "encoding": "rgb8", "is_bigendian": 0, "step": 3 * W,
                "data": color_frame(i).tobytes()}, log_time=t, publish_time=t)
            w.write_message("/c/depth", sch["sensor_msgs/msg/Image"], {
                "header": hdr, "height": H, "width": W, "encoding": "16UC1", "is_bigendian": 0, "step": 2 * W,
                "data": depth_frame(i).astype("<u2").tobytes()}, log_time=t, publish_time=t)
            w.write_message("/c/camera_info", sch["sensor_msgs/msg/CameraInfo"], {
                "header": hdr, "height": H, "width": W, "distortion_model": "plumb_bob", "d": [0.0] * 5,
                "k": K.ravel().tolist(), "r": np.eye(3).ravel().tolist(),
                "p": np.hstack([K, np.zeros((3, 1))]).ravel().tolist(), "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}},
                log_time=t, publish_time=t)
        w.finish()
    b = open_bundle(import_recording(rec, tmp_path / "b").path)
    assert len(b) == N
    np.testing.assert_array_equal(b.depth_raw(2), depth_frame(2))
    np.testing.assert_array_equal(b.color(3), color_frame(3))


# -- TUM RGB-D ----------------------------------------------------------------------------------------
def write_tum(root, n: int = 6, depth_offset_s: float = 0.004, skip_depth: tuple = (), period_s: float = 1 / 30.0):
    """A TUM RGB-D folder: rgb.txt / depth.txt with comments, PNGs, depth 5000 units per metre."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_lines = ["# color images", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    depth_lines = ["# depth maps", "# file: 'rgbd_dataset_freiburg1_xyz.bag'", "# timestamp filename"]
    for i in range(n):
        t = 1305031102.175304 + i * period_s
        cv2.imwrite(str(root / f"rgb/{t:.6f}.png"), cv2.cvtColor(color_frame(i), cv2.COLOR_RGB2BGR))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if i in skip_depth:
            continue
        td = t + depth_offset_s
        cv2.imwrite(str(root / f"depth/{td:.6f}.png"), (depth_frame(i).astype(np.uint32) * 5).astype(np.uint16))
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    return root


def test_tum_folder(tmp_path):
    root = write_tum(tmp_path / "rgbd_dataset_freiburg1_xyz", skip_depth=(2,))
    report = import_recording(root, tmp_path / "b")
    b = open_bundle(report.path)
    assert len(b) == 5 and report.dropped == 0                       # the colour frame without depth is not paired
    assert b.meta.depth_scale == pytest.approx(0.0002) and b.meta.fps == pytest.approx(30.0, rel=1e-3)
    assert b.meta.K[0, 0] == pytest.approx(517.3) and any("freiburg1" in m for m in report.messages)
    np.testing.assert_allclose(b.depth(0)[10, 10], depth_frame(0)[10, 10] / 1000.0, atol=1e-6)   # metres agree
    np.testing.assert_array_equal(b.color(2), color_frame(3))


def test_tum_associations_file_and_limits(tmp_path):
    root = write_tum(tmp_path / "mine", depth_offset_s=0.05, period_s=0.5)
    with pytest.raises(RecordingError, match="within 20 ms.*--max-pair-dt"):
        import_recording(root, tmp_path / "b")
    report = import_recording(root, tmp_path / "b", max_pair_dt=0.06)
    assert report.frames == 6 and any("ROS default Kinect intrinsics" in m for m in report.messages)
    rgb = [ln.split()[1] for ln in (root / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    dep = [ln.split()[1] for ln in (root / "depth.txt").read_text().splitlines() if not ln.startswith("#")]
    (root / "associations.txt").write_text("".join(f"0 {c} 0 {d}\n" for c, d in zip(rgb[:3], dep[1:4], strict=True)))
    b = open_bundle(import_recording(root, tmp_path / "b2").path)
    assert len(b) == 3
    np.testing.assert_array_equal(b.depth_raw(0), depth_frame(1) * 5)
    (root / "rgb.txt").write_text("1305031102.1 \n")
    with pytest.raises(RecordingError, match="rgb.txt:1: expected 'timestamp filename'"):
        import_recording(root, tmp_path / "b3")


def test_cli_import_max_pair_dt(tmp_path, capsys):
    from app.cli import main

    root = write_tum(tmp_path / "t", depth_offset_s=0.05, period_s=0.5)
    assert main(["import", str(root), "--out", str(tmp_path / "b")]) == 2
    assert "--max-pair-dt" in capsys.readouterr().err
    assert main(["import", str(root), "--out", str(tmp_path / "b"), "--max-pair-dt", "0.06"]) == 0
    assert "wrote" in capsys.readouterr().out
    assert main(["import", str(root), "--out", str(tmp_path / "c"), "--max-pair-dt", "-1"]) == 2
    assert "max_pair_dt must be > 0" in capsys.readouterr().err
