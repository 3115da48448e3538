"""MCAP and ROS 2 bag exports, read back by consumers we did not write: the ``mcap`` reader with the
``mcap-ros2-support`` decoder (what Foxglove's and rerun's loaders build on), and ``rosbags``' AnyReader."""

from __future__ import annotations

import stat
import zipfile

import numpy as np
import pytest

from studio import exports as E

TOPICS = {"/arm_controller/joint_trajectory", "/gripper_controller/joint_trajectory", "/joint_states", "/tf",
          "/tf_static", "/camera/color/image_raw/compressed", "/camera/depth/image_raw", "/camera/color/camera_info",
          "/grasp_path", "/grasp_point", "/robot_description"}


def test_mcap_reads_back_with_the_ros2_decoder(planned_demo, tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    b, ext, plan = planned_demo
    out = tmp_path / "demo-plan.mcap"
    info = E.write_export("mcap", out, plan, bundle=b, extraction=ext)
    assert info["joint_states"] == "simulated" and set(info["topics"]) == TOPICS
    assert stat.S_IMODE(out.stat().st_mode) == E.file_mode()
    with open(out, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert {c.topic for c in summary.channels.values()} == TOPICS
        assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
        seen: dict[str, list] = {}
        for _schema, channel, message, ros in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, []).append((message.log_time, ros))
    arm = seen["/arm_controller/joint_trajectory"][0][1]
    assert list(arm.joint_names) == plan["joint_names"] and len(arm.points) == len(plan["times"])
    assert np.allclose([p.positions for p in arm.points], plan["positions"])
    last = arm.points[-1].time_from_start
    assert abs(last.sec + last.nanosec * 1e-9 - plan["times"][-1]) < 1e-9
    grip = seen["/gripper_controller/joint_trajectory"][0][1]
    assert list(grip.joint_names) == ["panda_finger_joint1"]
    js = seen["/joint_states"]
    assert len(js) >= 50 * plan["times"][-1]                  # 50 Hz over the plan (and the hold after it)
    names = list(js[0][1].name)
    assert names[:7] == plan["joint_names"] and names[7:] == ["panda_finger_joint1", "panda_finger_joint2"]
    # the simulated arm follows the plan: at the plan's end within a few mrad of its last waypoint
    t_end = js[0][0] + int(plan["times"][-1] * 1e9)
    q_end = min(js, key=lambda m: abs(m[0] - t_end))[1].position[:7]
    assert np.abs(np.asarray(q_end) - plan["positions"][-1]).max() < 0.05
    assert "<robot" in seen["/robot_description"][0][1].data
    tf = seen["/tf"][0][1]
    assert {t.child_frame_id for t in tf.transforms} >= {"panda_link1", "panda_link7", "panda_leftfinger"}
    static = {t.child_frame_id: t for _t, m in seen["/tf_static"] for t in m.transforms}
    cam = static["camera_color_optical_frame"].transform.translation
    assert np.allclose([cam.x, cam.y, cam.z], b.meta.T_world_camera[:3, 3])
    # one colour, depth and CameraInfo per demonstration frame, on the demonstration's clock
    for topic in ("/camera/color/image_raw/compressed", "/camera/depth/image_raw", "/camera/color/camera_info"):
        assert len(seen[topic]) == len(b), topic
    times = [t for t, _m in seen["/camera/color/image_raw/compressed"]]
    assert np.allclose(np.diff(times) * 1e-9, 1 / b.meta.fps, atol=1e-6)
    import cv2

    img = cv2.imdecode(np.frombuffer(bytes(seen["/camera/color/image_raw/compressed"][10][1].data), np.uint8),
                       cv2.IMREAD_COLOR)[..., ::-1]
    assert np.abs(img.astype(int) - b.color(10)).mean() < 4            # JPEG quality 90
    d = seen["/camera/depth/image_raw"][10][1]
    mm = np.frombuffer(bytes(d.data), "<u2").reshape(d.height, d.width)
    ref = b.depth(10)
    ok = np.isfinite(ref)
    assert d.encoding == "16UC1" and np.abs(mm[ok] / 1000.0 - ref[ok]).max() <= 0.0006
    ci = seen["/camera/color/camera_info"][0][1]
    assert np.allclose(np.reshape(ci.k, (3, 3)), b.meta.K) and (ci.width, ci.height) == (b.meta.width, b.meta.height)
    paths = {m.ns: m for m in seen["/grasp_path"][0][1].markers}
    assert set(paths) == {"demonstrated_grasp_path", "planned_ee_path"} and paths["planned_ee_path"].type == 4
    assert len(paths["planned_ee_path"].points) == len(plan["ee_poses"])


def test_rosbag2_reads_back_with_rosbags(planned_demo, tmp_path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    b, ext, plan = planned_demo
    out = tmp_path / "demo-rosbag2.zip"
    info = E.write_export("rosbag2", out, plan, bundle=b, extraction=ext)
    assert set(info["topics"]) == TOPICS
    with zipfile.ZipFile(out) as z:
        z.extractall(tmp_path / "unzipped")
        names = z.namelist()
    assert "demo-rosbag2/metadata.yaml" in names and any(n.endswith(".db3") for n in names)
    bag = tmp_path / "unzipped" / "demo-rosbag2"
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as r:
        assert set(r.topics) == TOPICS
        counts = {t: i.msgcount for t, i in r.topics.items()}
        conns = [c for c in r.connections if c.topic == "/arm_controller/joint_trajectory"]
        (_c, _t, raw), = list(r.messages(connections=conns))
        arm = r.deserialize(raw, conns[0].msgtype)
    assert counts["/camera/depth/image_raw"] == len(b) and counts["/joint_states"] == counts["/tf"]
    assert np.allclose([p.positions for p in arm.points], plan["positions"])
    # a folder too, when the name does not end in .zip; a folder that is not a bag is not replaced
    folder = tmp_path / "bag"
    E.write_export("rosbag2", folder, plan, bundle=b, extraction=ext)
    from studio.exports.files import process_umask

    assert (folder / "metadata.yaml").is_file()
    assert stat.S_IMODE(folder.stat().st_mode) == 0o777 & ~process_umask()       # 0755 under umask 022
    E.write_export("rosbag2", folder, plan, bundle=b, extraction=ext)      # an older export is replaced
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []
    other = tmp_path / "other"
    other.mkdir()
    (other / "x.txt").write_text("keep")
    with pytest.raises(E.ExportError, match="not a ROS 2 bag"):
        E.write_export("rosbag2", other, plan, bundle=b, extraction=ext)
    assert (other / "x.txt").read_text() == "keep"


def test_bag_exports_need_the_demonstration(planned_demo, tmp_path):
    _b, _ext, plan = planned_demo
    for fmt in ("mcap", "rosbag2", "rrd"):
        with pytest.raises(E.ExportError, match=f"the {fmt} export needs the bundle"):
            E.write_export(fmt, tmp_path / f"x.{fmt}", plan)
    assert not list(tmp_path.iterdir())


def test_rerun_opens_the_mcap(planned_demo, tmp_path):
    """rerun's own MCAP loader (``rerun.chunk.McapReader``, its ROS 2 decoders) turns the images, the depth and the
    joint states into rerun's image, depth and scalar archetypes."""
    import rerun as rr

    b, ext, plan = planned_demo
    out = tmp_path / "demo-plan.mcap"
    E.write_export("mcap", out, plan, bundle=b, extraction=ext)
    comps: dict[str, set] = {}
    rows: dict[str, int] = {}
    for c in rr.chunk.McapReader(out).stream().collect().stream():
        comps.setdefault(c.entity_path, set()).update(f.name for f in c.to_record_batch().schema)
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
    assert any("EncodedImage:blob" in x for x in comps["/camera/color/image_raw/compressed"])
    assert any("DepthImage:buffer" in x for x in comps["/camera/depth/image_raw"])
    assert any("Scalars:scalars" in x for x in comps["/joint_states/position"])
    assert rows["/joint_states/position"] >= 50 * plan["times"][-1]
