"""The rerun recording (``--format rrd``), read back by rerun's own RRD reader (``rerun.chunk.RrdReader``):
video, boxes, keypoints, paths and robot joints on one ``time`` timeline."""

from __future__ import annotations


from studio import exports as E


def test_rrd_reads_back_with_rerun(planned_demo, tmp_path):
    import rerun as rr

    b, ext, plan = planned_demo
    out = tmp_path / "demo-recording.rrd"
    info = E.write_export("rrd", out, plan, bundle=b, extraction=ext)
    assert info["joint_states"] == "simulated"
    reader = rr.chunk.RrdReader(out)
    (entry,) = reader.recordings()
    assert entry.application_id == "studio"
    chunks = list(reader.stream().collect().stream())
    rows: dict[str, int] = {}
    timelines: dict[str, set] = {}
    components: dict[str, set] = {}
    for c in chunks:
        rows[c.entity_path] = rows.get(c.entity_path, 0) + c.num_rows
        timelines.setdefault(c.entity_path, set()).update(c.timeline_names)
        components.setdefault(c.entity_path, set()).update(
            f.name for f in c.to_record_batch().schema if ":" in f.name)
    ents = set(rows)
    assert {"/world/camera", "/world/camera/image", "/world/camera/image/hand_box", "/world/grasp_path",
            "/world/plan/ee_path", "/world/grasp_point", "/world/robot"} <= ents, sorted(ents)
    joints = sorted(e for e in ents if e.startswith("/robot/joints/"))
    assert joints == sorted(f"/robot/joints/{n}" for n in plan["joint_names"] + ["panda_finger_joint1",
                                                                                 "panda_finger_joint2"])
    assert any("AssetVideo" in x for x in components["/world/camera/image"]), components["/world/camera/image"]
    assert any("VideoFrameReference" in x for x in components["/world/camera/image"])
    assert any("Boxes2D" in x for x in components["/world/camera/image/hand_box"])
    # one timeline for all: the video, the detections and the robot
    for e in ("/world/camera/image/hand_box", "/world/robot", joints[0]):
        assert "time" in timelines[e], (e, timelines[e])
    assert rows["/world/robot"] >= 50 * plan["times"][-1]
    n_hand = sum(1 for x in ext.hand_boxes if x is not None)
    assert rows["/world/camera/image/hand_box"] == len(b) and n_hand > 0   # a box or a clear per frame
    if any(h is not None and h.keypoints is not None for h in ext.hand):
        assert "/world/camera/image/hand_keypoints" in ents


def test_rrd_is_readable_by_the_group(planned_demo, tmp_path):
    import stat

    b, ext, plan = planned_demo
    out = tmp_path / "r.rrd"
    E.write_export("rrd", out, plan, bundle=b, extraction=ext)
    assert stat.S_IMODE(out.stat().st_mode) == E.file_mode()
    assert [p.name for p in tmp_path.iterdir()] == ["r.rrd"]
