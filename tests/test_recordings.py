"""ROS 1 / ROS 2 / MCAP recordings -> bundles, with recordings written by rosbags' own writers."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from studio.errors import RecordingError, SettingsError
from studio.io import open_bundle
from studio.io.recordings import (
    DEFAULT_T_WORLD_CAMERA,
    estimate_fps,
    import_recording,
    metres_to_mm,
    pair_frames,
)

TS1 = get_typestore(Stores.ROS1_NOETIC)
TS2 = get_typestore(Stores.ROS2_HUMBLE)
W, H, N = 64, 48, 6
FPS = 30.0
T0 = 1_700_000_000 * 10**9  # ns
PERIOD = int(1e9 / FPS)
K = np.array([[60.0, 0.0, 31.5], [0.0, 61.0, 23.5], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------------------------------------
# synthetic frames and messages
# ------------------------------------------------------------------------------------------------

def color_frame(i: int) -> np.ndarray:
    """RGB uint8 (H, W, 3): gradients plus the frame number in the blue channel."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([x * 4 % 256, y * 5 % 256, np.full_like(x, 20 * i + 7)], axis=-1).astype(np.uint8)


def depth_frame(i: int) -> np.ndarray:
    """uint16 (H, W) mm, 0 (no reading) in the top-left corner."""
    y, x = np.mgrid[0:H, 0:W]
    d = (500 + 3 * x + 2 * y + 10 * i).astype(np.uint16)
    d[:4, :4] = 0
    return d


def header(ts, stamp_ns: int, frame_id: str):
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    if "seq" in Header.__dataclass_fields__:
        return Header(seq=0, stamp=stamp, frame_id=frame_id)
    return Header(stamp=stamp, frame_id=frame_id)


def image_msg(ts, stamp_ns: int, encoding: str, pixels: np.ndarray, frame_id: str = "color_optical"):
    a = np.ascontiguousarray(pixels)
    h, w = a.shape[:2]
    return ts.types["sensor_msgs/msg/Image"](
        header=header(ts, stamp_ns, frame_id), height=h, width=w, encoding=encoding, is_bigendian=0,
        step=a.nbytes // h, data=a.view(np.uint8).reshape(-1))


def encode_color(encoding: str, rgb: np.ndarray) -> np.ndarray:
    return {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., 0]}[encoding]


def compressed_msg(ts, stamp_ns: int, fmt: str, data: bytes, frame_id: str = "color_optical"):
    return ts.types["sensor_msgs/msg/CompressedImage"](
        header=header(ts, stamp_ns, frame_id), format=fmt, data=np.frombuffer(data, np.uint8).copy())


def info_msg(ts, stamp_ns: int, k: np.ndarray = K, w: int = W, h: int = H, frame_id: str = "color_optical"):
    CameraInfo = ts.types["sensor_msgs/msg/CameraInfo"]
    RoI = ts.types["sensor_msgs/msg/RegionOfInterest"]
    names = CameraInfo.__dataclass_fields__
    key = (lambda s: s) if "k" in names else str.upper
    fields = {key("d"): np.array([0.1, -0.05, 0.0, 0.0, 0.01]), key("k"): k.ravel().astype(float),
              key("r"): np.eye(3).ravel(), key("p"): np.hstack([k, np.zeros((3, 1))]).ravel()}
    return CameraInfo(header=header(ts, stamp_ns, frame_id), height=h, width=w, distortion_model="plumb_bob",
                      binning_x=0, binning_y=0, roi=RoI(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
                      **fields)


Topics = dict[str, tuple[str, list[tuple[int, object]]]]  # topic -> (msgtype, [(log ns, message)])


def rgbd_topics(ts, color_enc: str = "rgb8", depth_enc: str | None = "16UC1", n: int = N,
                depth_offset_ns: int = 0, skip_depth: tuple[int, ...] = (), prefix: str = "/camera",
                with_info: bool = True) -> Topics:
    """A RealSense-like recording: colour, aligned depth and CameraInfo topics."""
    topics: Topics = {}
    color = []
    for i in range(n):
        t = T0 + i * PERIOD
        rgb = color_frame(i)
        if color_enc == "jpeg":
            ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
            color.append((t, compressed_msg(ts, t, "rgb8; jpeg compressed bgr8", buf.tobytes())))
        elif color_enc == "png":
            ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            color.append((t, compressed_msg(ts, t, "png", buf.tobytes())))
        else:
            color.append((t, image_msg(ts, t, color_enc, encode_color(color_enc, rgb))))
    if color_enc in ("jpeg", "png"):
        topics[f"{prefix}/color/image_raw/compressed"] = ("sensor_msgs/msg/CompressedImage", color)
    else:
        topics[f"{prefix}/color/image_raw"] = ("sensor_msgs/msg/Image", color)
    if depth_enc is not None:
        depth = []
        for i in range(n):
            if i in skip_depth:
                continue
            t = T0 + i * PERIOD + depth_offset_ns
            d = depth_frame(i)
            if depth_enc == "32FC1":
                m = d.astype(np.float32) / 1000.0
                m[d == 0] = np.nan
                depth.append((t, image_msg(ts, t, "32FC1", m)))
            elif depth_enc == "compressedDepth":
                ok, buf = cv2.imencode(".png", d)
                payload = np.array([0], "<i4").tobytes() + np.zeros(2, "<f4").tobytes() + buf.tobytes()
                depth.append((t, compressed_msg(ts, t, "16UC1; compressedDepth png", payload)))
            else:
                depth.append((t, image_msg(ts, t, depth_enc, d)))
        dtype = "sensor_msgs/msg/CompressedImage" if depth_enc == "compressedDepth" else "sensor_msgs/msg/Image"
        name = "image_raw/compressedDepth" if depth_enc == "compressedDepth" else "image_raw"
        topics[f"{prefix}/aligned_depth_to_color/{name}"] = (dtype, depth)
    if with_info:
        topics[f"{prefix}/color/camera_info"] = ("sensor_msgs/msg/CameraInfo",
                                                 [(T0 + i * PERIOD, info_msg(ts, T0 + i * PERIOD)) for i in range(n)])
    return topics


def write_ros1(path: Path, topics: Topics) -> Path:
    with Writer1(path) as w:
        for topic, (msgtype, msgs) in topics.items():
            conn = w.add_connection(topic, msgtype, typestore=TS1)
            for t, m in msgs:
                w.write(conn, t, TS1.serialize_ros1(m, msgtype))
    return path


def write_ros2(path: Path, topics: Topics, storage: StoragePlugin = StoragePlugin.SQLITE3) -> Path:
    with Writer2(path, version=9, storage_plugin=storage) as w:
        for topic, (msgtype, msgs) in topics.items():
            conn = w.add_connection(topic, msgtype, typestore=TS2)
            for t, m in msgs:
                w.write(conn, t, TS2.serialize_cdr(m, msgtype))
    return path


def write_mcap_file(tmp_path: Path, topics: Topics) -> Path:
    """A plain .mcap file: a ROS 2 bag written with MCAP storage, its .mcap taken out of the folder."""
    folder = write_ros2(tmp_path / "mcap_bag", topics, StoragePlugin.MCAP)
    (inner,) = folder.glob("*.mcap")
    return inner.rename(tmp_path / "recording.mcap")


def assert_roundtrip(bundle_path: Path, n: int = N, depth: bool = True, color_tol: float = 0.0,
                     gray: bool = False) -> None:
    b = open_bundle(bundle_path, deep=True)
    assert len(b) == n
    assert (b.meta.width, b.meta.height) == (W, H)
    np.testing.assert_allclose(b.meta.K, K)
    assert b.meta.fps == pytest.approx(FPS, rel=1e-3)
    assert b.meta.depth_scale == pytest.approx(0.001)
    assert b.meta.object_prompt == "object"
    for i in range(n):
        want = color_frame(i)
        if gray:
            want = np.repeat(want[..., :1], 3, axis=2)
        got = b.color(i)
        if color_tol:
            assert np.abs(got.astype(int) - want).mean() < color_tol
        else:
            np.testing.assert_array_equal(got, want)
        if depth:
            np.testing.assert_array_equal(b.depth_raw(i), depth_frame(i))
    assert b.has_depth == depth


# ------------------------------------------------------------------------------------------------
# round trips: formats and encodings
# ------------------------------------------------------------------------------------------------

def test_ros1_bag_roundtrip(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1))
    calls = []
    report = import_recording(bag, tmp_path / "b", on_frame=lambda: calls.append(1))
    assert report.frames == N and len(calls) == N
    assert report.path == tmp_path / "b"
    assert_roundtrip(report.path)
    b = open_bundle(report.path)
    assert b.meta.distortion == pytest.approx([0.1, -0.05, 0.0, 0.0, 0.01])
    np.testing.assert_allclose(b.meta.T_world_camera, DEFAULT_T_WORLD_CAMERA)
    assert b.summary()["camera_pitch_deg"] == pytest.approx(45.0)
    assert b.meta.extra["source"]["color_topic"] == "/camera/color/image_raw"
    text = "\n".join(report.messages)
    assert "colour topic: /camera/color/image_raw" in text and "chosen automatically" in text
    assert "depth topic: /camera/aligned_depth_to_color/image_raw" in text
    assert "camera info topic: /camera/color/camera_info" in text
    assert "T_world_camera" in text
    assert not list(tmp_path.glob(".b.*")), "temporary bundle folder left behind"


@pytest.mark.parametrize("storage", [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_ros2_bag_roundtrip(tmp_path, storage):
    bag = write_ros2(tmp_path / "rec", rgbd_topics(TS2), storage)
    assert (bag / "metadata.yaml").exists()
    report = import_recording(bag, tmp_path / "b")
    assert_roundtrip(report.path)
    # metadata.yaml itself names the bag too
    assert import_recording(bag / "metadata.yaml", tmp_path / "b2").frames == N


def test_plain_mcap_file(tmp_path):
    mcap = write_mcap_file(tmp_path, rgbd_topics(TS2, color_enc="bgr8", depth_enc="32FC1"))
    report = import_recording(mcap, tmp_path / "b")
    assert_roundtrip(report.path)


@pytest.mark.parametrize("encoding", ["rgb8", "bgr8", "mono8"])
def test_raw_colour_encodings(tmp_path, encoding):
    bag = write_ros2(tmp_path / "rec", rgbd_topics(TS2, color_enc=encoding))
    report = import_recording(bag, tmp_path / "b")
    assert_roundtrip(report.path, gray=encoding == "mono8")


@pytest.mark.parametrize("fmt,tol", [("jpeg", 3.0), ("png", 0.0)])
def test_compressed_colour(tmp_path, fmt, tol):
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1, color_enc=fmt))
    report = import_recording(bag, tmp_path / "b")
    assert_roundtrip(report.path, color_tol=tol)
    assert "compressed" in report.messages[0]


@pytest.mark.parametrize("encoding", ["16UC1", "mono16", "32FC1", "compressedDepth"])
def test_depth_encodings(tmp_path, encoding):
    bag = write_ros2(tmp_path / "rec", rgbd_topics(TS2, depth_enc=encoding))
    report = import_recording(bag, tmp_path / "b")
    assert_roundtrip(report.path)  # 32FC1 metres -> mm exactly, NaN -> 0
    if encoding == "32FC1":
        assert any("32FC1" in m and "millimetres" in m for m in report.messages)


def test_big_endian_and_padded_rows(tmp_path):
    topics = rgbd_topics(TS2, n=2)
    msgtype, msgs = topics["/camera/aligned_depth_to_color/image_raw"]
    for _, m in msgs:
        a = m.data.view("<u2").reshape(H, W).astype(">u2")
        padded = np.zeros((H, W * 2 + 6), np.uint8)
        padded[:, : W * 2] = a.view(np.uint8).reshape(H, W * 2)
        m.is_bigendian, m.step, m.data = 1, W * 2 + 6, padded.reshape(-1)
    report = import_recording(write_ros2(tmp_path / "rec", topics), tmp_path / "b")
    assert_roundtrip(report.path, n=2)


def test_metres_to_mm():
    m = np.array([[0.5, np.nan, -1.0], [np.inf, 70.0, 0.0004]], np.float32)
    mm, lost = metres_to_mm(m)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[500, 0, 0], [0, 0, 0]]
    assert lost == 1


# ------------------------------------------------------------------------------------------------
# topic choice
# ------------------------------------------------------------------------------------------------

def two_cameras(ts) -> Topics:
    topics = rgbd_topics(ts, prefix="/cam_a")
    topics.update(rgbd_topics(ts, prefix="/cam_b", color_enc="bgr8"))
    return topics


def test_ambiguous_colour_topics_name_candidates_and_flag(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", two_cameras(TS1))
    with pytest.raises(RecordingError) as e:
        import_recording(bag, tmp_path / "b")
    msg = str(e.value)
    assert "/cam_a/color/image_raw" in msg and "/cam_b/color/image_raw" in msg and "--color-topic" in msg
    assert not (tmp_path / "b").exists()


def test_ambiguous_depth_topics_need_flag(tmp_path):
    topics = two_cameras(TS1)
    with pytest.raises(RecordingError, match="--depth-topic"):
        import_recording(write_ros1(tmp_path / "rec.bag", topics), tmp_path / "b",
                         color_topic="/cam_b/color/image_raw")


def test_explicit_topics(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", two_cameras(TS1))
    report = import_recording(bag, tmp_path / "b", color_topic="/cam_b/color/image_raw",
                              depth_topic="/cam_b/aligned_depth_to_color/image_raw",
                              info_topic="/cam_b/color/camera_info")
    assert_roundtrip(report.path)
    assert "(given)" in report.messages[0]
    assert (report.color_topic, report.info_topic) == ("/cam_b/color/image_raw", "/cam_b/color/camera_info")


def test_camera_info_chosen_by_namespace(tmp_path):
    topics = rgbd_topics(TS2)
    # the depth camera's own CameraInfo: other namespace, other intrinsics
    topics["/camera/depth/camera_info"] = ("sensor_msgs/msg/CameraInfo",
                                          [(T0, info_msg(TS2, T0, k=K * [[2], [2], [1]], frame_id="depth_optical"))])
    report = import_recording(write_ros2(tmp_path / "rec", topics), tmp_path / "b")
    assert report.info_topic == "/camera/color/camera_info"
    assert any("namespace" in m for m in report.messages)
    np.testing.assert_allclose(open_bundle(report.path).meta.K, K)


def test_wrong_explicit_topics(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1))
    with pytest.raises(RecordingError, match="no such image"):
        import_recording(bag, tmp_path / "b", color_topic="/nope")
    with pytest.raises(RecordingError, match="not a colour image topic"):
        import_recording(bag, tmp_path / "b", color_topic="/camera/aligned_depth_to_color/image_raw")
    with pytest.raises(RecordingError, match="CameraInfo"):
        import_recording(bag, tmp_path / "b", info_topic="/camera/color/image_raw")


def test_raw_preferred_over_its_compressed_copy(tmp_path):
    topics = rgbd_topics(TS1)
    topics.update({k: v for k, v in rgbd_topics(TS1, color_enc="jpeg", depth_enc=None, with_info=False).items()})
    report = import_recording(write_ros1(tmp_path / "rec.bag", topics), tmp_path / "b")
    assert report.color_topic == "/camera/color/image_raw"
    assert_roundtrip(report.path)


def realsense_sdk_topics(units_name: str = "Depth_Units", depth_k: np.ndarray = K) -> Topics:
    """realsense-viewer layout: mono16 depth, Infrared mono8, the depth-units option, a depth CameraInfo."""
    base = rgbd_topics(TS1, depth_enc="mono16")
    return {
        "/device_0/sensor_1/Color_0/image/data": base["/camera/color/image_raw"],
        "/device_0/sensor_1/Color_0/info/camera_info": base["/camera/color/camera_info"],
        "/device_0/sensor_0/Depth_0/image/data": base["/camera/aligned_depth_to_color/image_raw"],
        "/device_0/sensor_0/Infrared_1/image/data": ("sensor_msgs/msg/Image",
                                                     [(T0, image_msg(TS1, T0, "mono8", color_frame(0)[..., 0]))]),
        "/device_0/sensor_0/Depth_0/info/camera_info": ("sensor_msgs/msg/CameraInfo",
                                                        [(T0, info_msg(TS1, T0, k=depth_k, frame_id="depth"))]),
        f"/device_0/sensor_0/option/{units_name}/value": ("std_msgs/msg/Float32",
                                                          [(T0, TS1.types["std_msgs/msg/Float32"](data=0.0001))]),
    }


@pytest.mark.parametrize("units_name", ["Depth_Units", "Depth Units"])     # pre-2019 recordings: with a space
def test_realsense_sdk_bag(tmp_path, units_name):
    """Depth with the colour camera's intrinsics and size is taken as aligned; the depth unit is read in either
    spelling."""
    report = import_recording(write_ros1(tmp_path / "rec.bag", realsense_sdk_topics(units_name)), tmp_path / "b")
    assert report.color_topic.endswith("Color_0/image/data")
    assert report.depth_topic.endswith("Depth_0/image/data")
    assert report.info_topic.endswith("Color_0/info/camera_info")
    assert any(f"option/{units_name}/value" in m for m in report.messages)
    b = open_bundle(report.path)
    assert b.meta.depth_scale == pytest.approx(0.0001)
    np.testing.assert_array_equal(b.depth_raw(2), depth_frame(2))


def test_depth_in_its_own_camera_without_extrinsics_is_refused(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", realsense_sdk_topics(depth_k=K * 0.5 + np.diag([0, 0, 0.5])))
    with pytest.raises(RecordingError) as e:
        import_recording(bag, tmp_path / "b")
    msg = str(e.value)
    assert str(bag) in msg and "/device_0/sensor_0/Depth_0/image/data" in msg and "in its own camera" in msg
    assert "fx 30.0" in msg and "fx 60.0" in msg and "align_depth.enable:=true" in msg
    assert not (tmp_path / "b").exists()


# ------------------------------------------------------------------------------------------------
# timestamps
# ------------------------------------------------------------------------------------------------

def test_pair_frames_nearest_one_to_one():
    c = np.array([0, 100, 200, 300, 400])
    d = np.array([205, 5, 290, 102, 1000])  # out of order; none near 400; 290 nearer to 300
    assert pair_frames(c, d, 20) == [(0, 1), (1, 3), (2, 0), (3, 2)]
    # one depth frame between two colour frames goes to the nearer one only
    assert pair_frames(np.array([0, 10]), np.array([6]), 20) == [(1, 0)]
    assert pair_frames(c, np.array([], np.int64), 20) == []


def test_estimate_fps():
    assert estimate_fps([0, PERIOD, 2 * PERIOD, 4 * PERIOD]) == pytest.approx(FPS, rel=1e-6)
    assert estimate_fps([5]) is None


def test_offset_depth_pairs_and_unpaired_colour_dropped(tmp_path):
    topics = rgbd_topics(TS2, n=10, depth_offset_ns=5_000_000, skip_depth=(3, 7))  # depth 5 ms late, 2 missing
    report = import_recording(write_ros2(tmp_path / "rec", topics), tmp_path / "b")
    assert report.frames == 8 and report.dropped == 2
    text = "\n".join(report.messages)
    assert "paired 8 colour frames" in text and "dropped 2 of 10 colour frames" in text
    b = open_bundle(report.path)
    kept = [i for i in range(10) if i not in (3, 7)]
    for k, i in enumerate(kept):
        np.testing.assert_array_equal(b.color(k), color_frame(i))
        np.testing.assert_array_equal(b.depth_raw(k), depth_frame(i))
    assert b.meta.fps == pytest.approx(FPS, rel=1e-3)


def test_max_pair_dt(tmp_path):
    bag = write_ros2(tmp_path / "rec", rgbd_topics(TS2, depth_offset_ns=10_000_000))  # 10 ms late
    assert import_recording(bag, tmp_path / "b", max_pair_dt=0.012).frames == N
    with pytest.raises(RecordingError, match="within 5.0 ms"):
        import_recording(bag, tmp_path / "c", max_pair_dt=0.005)
    with pytest.raises(SettingsError):
        import_recording(bag, tmp_path / "c", max_pair_dt=-1)


def test_zero_header_stamps_use_log_time(tmp_path):
    topics = rgbd_topics(TS1)
    for _, msgs in topics.values():
        for _, m in msgs:
            m.header.stamp.sec, m.header.stamp.nanosec = 0, 0
    report = import_recording(write_ros1(tmp_path / "rec.bag", topics), tmp_path / "b")
    assert any("log" in m for m in report.messages)
    assert_roundtrip(report.path)


# ------------------------------------------------------------------------------------------------
# colour-only, geometry and options
# ------------------------------------------------------------------------------------------------

def test_colour_only_recording(tmp_path):
    report = import_recording(write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1, depth_enc=None)), tmp_path / "b")
    assert report.depth_topic is None
    assert any("colour-only" in m for m in report.messages)
    assert_roundtrip(report.path, depth=False)


def test_depth_size_mismatch_says_align(tmp_path):
    topics = rgbd_topics(TS2)
    msgtype, msgs = topics["/camera/aligned_depth_to_color/image_raw"]
    topics["/camera/depth/image_rect_raw"] = (msgtype, [(t, image_msg(TS2, t, "16UC1", depth_frame(0)[::2, ::2]))
                                                        for t, _ in msgs])
    del topics["/camera/aligned_depth_to_color/image_raw"]
    with pytest.raises(RecordingError, match="align"):
        import_recording(write_ros2(tmp_path / "rec", topics), tmp_path / "b")


def test_options_pose_and_prompt(tmp_path):
    T = np.eye(4)
    T[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # looking along world +y
    T[2, 3] = 0.4
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1, n=2))
    report = import_recording(bag, tmp_path / "b", object_prompt="green stuffed toy", T_world_camera=T)
    b = open_bundle(report.path)
    np.testing.assert_allclose(b.meta.T_world_camera, T)
    assert b.meta.object_prompt == "green stuffed toy"
    assert not any("T_world_camera" in m for m in report.messages)
    with pytest.raises(SettingsError):
        import_recording(bag, tmp_path / "c", T_world_camera=np.ones((4, 4)))
    with pytest.raises(SettingsError):
        import_recording(bag, tmp_path / "c", object_prompt="  ")


def test_replaces_a_bundle_but_not_another_folder(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1, n=2))
    import_recording(bag, tmp_path / "b")
    assert import_recording(bag, tmp_path / "b").frames == 2  # an existing bundle is replaced
    (tmp_path / "precious").mkdir()
    (tmp_path / "precious" / "notes.txt").write_text("keep me")
    with pytest.raises(RecordingError, match="not a bundle"):
        import_recording(bag, tmp_path / "precious")
    assert (tmp_path / "precious" / "notes.txt").read_text() == "keep me"


# ------------------------------------------------------------------------------------------------
# errors
# ------------------------------------------------------------------------------------------------

def test_missing_camera_info(tmp_path):
    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1, with_info=False))
    with pytest.raises(RecordingError, match="CameraInfo") as e:
        import_recording(bag, tmp_path / "b")
    assert "K" in str(e.value)
    assert not (tmp_path / "b").exists()


def test_no_image_topics(tmp_path):
    Float32 = TS1.types["std_msgs/msg/Float32"]
    bag = write_ros1(tmp_path / "rec.bag", {"/temperature": ("std_msgs/msg/Float32", [(T0, Float32(data=1.0))])})
    with pytest.raises(RecordingError, match="no sensor_msgs/Image") as e:
        import_recording(bag, tmp_path / "b")
    assert "/temperature" in str(e.value)


def test_unsupported_encoding_is_named(tmp_path):
    topics = rgbd_topics(TS2, depth_enc=None)
    msgtype, msgs = topics.pop("/camera/color/image_raw")
    for _, m in msgs:
        m.encoding = "bayer_rggb8"
    topics["/camera/color/image_raw"] = (msgtype, msgs)
    with pytest.raises(RecordingError, match="bayer_rggb8"):
        import_recording(write_ros2(tmp_path / "rec", topics), tmp_path / "b")


@pytest.mark.parametrize("kind", ["garbage_bag", "truncated_bag", "truncated_mcap", "not_a_recording",
                                  "missing", "empty_folder", "bad_metadata"])
def test_unreadable_recordings(tmp_path, kind):
    if kind == "garbage_bag":
        src = tmp_path / "x.bag"
        src.write_bytes(b"this is not a bag" * 100)
    elif kind == "truncated_bag":
        full = write_ros1(tmp_path / "full.bag", rgbd_topics(TS1)).read_bytes()
        src = tmp_path / "x.bag"
        src.write_bytes(full[: len(full) // 2])
    elif kind == "truncated_mcap":
        full = write_mcap_file(tmp_path, rgbd_topics(TS2)).read_bytes()
        src = tmp_path / "x.mcap"
        src.write_bytes(full[: len(full) // 2])
    elif kind == "not_a_recording":
        src = tmp_path / "x.txt"
        src.write_text("hello")
    elif kind == "missing":
        src = tmp_path / "nope.bag"
    elif kind == "empty_folder":
        src = tmp_path / "folder"
        src.mkdir()
    else:
        src = write_ros2(tmp_path / "rec", rgbd_topics(TS2, n=2))
        (src / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(RecordingError) as e:
        import_recording(src, tmp_path / "b")
    assert str(src.name) in str(e.value)
    assert not (tmp_path / "b").exists()


def test_corrupt_frame_is_dropped_not_fatal(tmp_path):
    topics = rgbd_topics(TS1, color_enc="jpeg")
    _, msgs = topics["/camera/color/image_raw/compressed"]
    msgs[2][1].data = np.frombuffer(b"\xff\xd8 broken", np.uint8).copy()
    report = import_recording(write_ros1(tmp_path / "rec.bag", topics), tmp_path / "b")
    assert report.frames == N - 1
    assert any("could not be decoded" in m for m in report.messages)


def test_cli_import_then_info(tmp_path, capsys):
    from app.cli import main

    bag = write_ros1(tmp_path / "rec.bag", rgbd_topics(TS1))
    assert main(["import", str(bag), "--out", str(tmp_path / "b")]) == 0
    out = capsys.readouterr().out
    assert "colour topic" in out and f"({N} frames)" in out
    assert main(["info", str(tmp_path / "b"), "--json"]) == 0
    assert main(["import", str(tmp_path / "missing.bag"), "--out", str(tmp_path / "c")]) == 2
    assert "no such file" in capsys.readouterr().err
