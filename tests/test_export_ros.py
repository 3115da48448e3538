"""The ``ros`` export as ROS consumers take it: the YAML is turned into a message of ``rosbags``' own Humble
(ROS 2) and Noetic (ROS 1) types — every field the type has and no other, as ``ros2 topic pub`` demands — and
serialised (CDR / ROS 1 wire format), then read back."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from rosbags.typesys import Stores, get_typestore
from test_export import toy_plan

from studio import exports as E

STORES = {2: get_typestore(Stores.ROS2_HUMBLE), 1: get_typestore(Stores.ROS1_NOETIC)}
_NUM = {"float64": np.float64, "float32": np.float32, "int32": np.int32, "uint32": np.uint32, "uint8": np.uint8}
_ROS1_TIME = {"secs": "sec", "nsecs": "nanosec"}


def build(ts, typename: str, d: dict, ros: int):
    """A rosbags message of ``typename`` from a YAML dict; a missing or unknown field fails the test."""
    _consts, fields = ts.fielddefs[typename]
    if ros == 1 and typename.startswith("builtin_interfaces/"):
        d = {_ROS1_TIME.get(k, k): v for k, v in d.items()}
    names = [n for n, _ in fields]
    assert set(d) == set(names), f"{typename}: fields {sorted(d)} != {sorted(names)}"
    values = {}
    for name, (kind, detail) in fields:
        v = d[name]
        if int(kind) == 2:
            values[name] = build(ts, detail, v, ros)
        elif int(kind) == 4:
            sub, _n = detail
            if int(sub[0]) == 2:
                values[name] = [build(ts, sub[1], x, ros) for x in v]
            elif sub[1][0] in _NUM:
                values[name] = np.asarray(v, _NUM[sub[1][0]])
            else:
                values[name] = list(v)
        else:
            values[name] = v
    return ts.types[typename](**values)


@pytest.mark.parametrize("ros", [2, 1])
def test_yaml_builds_and_serialises_as_a_ros_message(ros):
    plan = toy_plan()
    ts = STORES[ros]
    arm, grip = yaml.safe_load_all(E.joint_trajectory_yaml(plan, include_gripper=True, ros=ros))
    for doc, names in ((arm, plan["joint_names"]), (grip, ["panda_finger_joint1"])):
        msg = build(ts, "trajectory_msgs/msg/JointTrajectory", doc, ros)
        raw = ts.serialize_cdr(msg, msg.__msgtype__) if ros == 2 else ts.serialize_ros1(msg, msg.__msgtype__)
        back = ts.deserialize_cdr(raw, msg.__msgtype__) if ros == 2 else ts.deserialize_ros1(raw, msg.__msgtype__)
        assert list(back.joint_names) == names and len(back.points) == len(plan["times"])
        t = [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in back.points]
        assert np.allclose(t, plan["times"], atol=1e-9)
    assert np.array_equal([p.positions for p in build(ts, "trajectory_msgs/msg/JointTrajectory", arm, ros).points],
                          plan["positions"])
    # the library's own message object serialises to the same bytes as the one built from the YAML
    direct = E.joint_trajectory_msg(plan, ros=ros)
    from_yaml = build(ts, "trajectory_msgs/msg/JointTrajectory", arm, ros)
    assert E.serialize(direct, ros) == E.serialize(from_yaml, ros)


def test_ros1_yaml_is_not_a_ros2_message():
    """The check above can fail: ROS 1 YAML (with header.seq) is not a ROS 2 JointTrajectory."""
    doc = yaml.safe_load(E.joint_trajectory_yaml(toy_plan(), ros=1))
    with pytest.raises(AssertionError, match="std_msgs/msg/Header"):
        build(STORES[2], "trajectory_msgs/msg/JointTrajectory", doc, 2)


def test_ur5_gripper_and_the_actuated_joints():
    plan = toy_plan()
    plan["robot"] = "ur5"
    plan["joint_names"] = [f"j{i}" for i in range(7)]
    assert E.gripper_trajectory_msg(plan).joint_names == ["ur5_finger_joint1"]
    from studio.exports.ros import actuated_gripper_joints

    names, o, c = actuated_gripper_joints("panda")
    assert names == ["panda_finger_joint1"] and o[0] == pytest.approx(0.04) and c[0] == 0.0


def test_cli_ros1_with_gripper(synth_bundle, tmp_path, capsys):
    import json

    from app.cli import main

    from studio.exports.files import process_umask

    plan = toy_plan()
    plan["skills"] = [{"name": "follow"}]          # a plan with motion (toy_plan has no skills)
    (tmp_path / "plan.json").write_text(json.dumps(plan))
    out = tmp_path / "t.yaml"
    assert main(["export", str(synth_bundle), "--format", "ros", "--plan", str(tmp_path / "plan.json"), "--ros", "1",
                 "--gripper", "--out", str(out)]) == 0
    arm, grip = yaml.safe_load_all(out.read_text())
    assert "seq" in arm["header"] and grip["joint_names"] == ["panda_finger_joint1"]
    assert out.stat().st_mode & 0o777 == 0o666 & ~process_umask()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["export", str(synth_bundle), "--format", "ros", "--ros", "3", "--out", str(out)])
    assert e.value.code == 2 and "invalid choice: 3" in capsys.readouterr().err
