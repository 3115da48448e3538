"""The annotations model: earlier session files migrate once on read (version kept), edits keep their
rules and messages, and every reader sees the same values."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studio.annotations import (AnnotationError, Annotations, check_edit, default_annotations, migrate)

T = np.eye(4).tolist()


def test_migrate_moves_legacy_locations_and_fills_defaults():
    old = {"version": 7, "grasp": {"0": {"T_world_grasp": T}, "base_xy_yaw": [0.2, 0.5, -90.0], "speed": 0.3}}
    m = migrate(old)
    assert m["grasp"] == {"windows": {"0": T}}
    assert m["base_xy_yaw"] == [0.2, 0.5, -90.0] and m["speed"] == 0.3 and m["version"] == 7
    assert set(m) == set(default_annotations()) and m["robot"] == "panda" and m["box_overrides"] == {}
    assert "base_xy_yaw" in old["grasp"]                                  # the input is left alone
    assert migrate(m) == m                                                # idempotent
    assert migrate(default_annotations()) == default_annotations()        # current files come back equal


def test_migrate_keeps_a_top_level_value_over_the_legacy_copy():
    m = migrate({"speed": 0.8, "grasp": {"windows": {"1": T}, "speed": 0.2, "note": "kept"}})
    assert m["speed"] == 0.8 and m["grasp"] == {"windows": {"1": T}, "note": "kept"}
    assert migrate({"grasp": {"speed": 0.2}})["grasp"] is None            # nothing left in the grasp
    assert migrate({"grasp": 5})["grasp"] is None                         # never a grasp


def test_store_migrates_an_old_session_file_once(store):
    p = store.path("demo") / "annotations.json"
    p.write_text(json.dumps({"version": 4, "contact_windows": [[2, 5]],
                             "grasp": {"windows": {"0": T}, "base_xy_yaw": [0.1, -0.5, 90.0]}}))
    ann = store.annotations("demo")
    assert ann["base_xy_yaw"] == [0.1, -0.5, 90.0] and ann["grasp"] == {"windows": {"0": T}}
    assert ann["version"] == 4 and ann["contact_windows"] == [[2, 5]]
    assert json.loads(p.read_text()) == ann                               # rewritten in the current form
    mtime = p.stat().st_mtime_ns
    assert store.annotations("demo") == ann and p.stat().st_mtime_ns == mtime   # once: no second write
    new = store.patch("demo", {"speed": 0.5})
    assert new["version"] == 5 and new["base_xy_yaw"] == [0.1, -0.5, 90.0] and new["speed"] == 0.5
    assert store.undo("demo")["speed"] is None


def test_readers_agree_on_a_legacy_session():
    """The export (REST) and the page read the same plan inputs from one unmigrated dict."""
    from app.ui.grasp_panel import placement, user_grasps
    from app.ui.plan_panel import plan_inputs
    from studio.exports import plan_settings_from_annotations
    from studio.exports import user_grasps as export_grasps

    old = {"robot": "ur5", "grasp": {"1": T, "base_xy_yaw": [0.1, -0.4, 45.0], "speed": 0.4}}
    st = plan_settings_from_annotations(old)
    page = plan_inputs(old)
    assert (st.robot, st.base_xy_yaw, st.speed) == (page["robot"], page["base_xy_yaw"], page["speed"])
    assert placement(old) == ([0.1, -0.4, 45.0], 0.4)
    assert export_grasps(old) == page["user_grasps"] == user_grasps(old) == {"1": T}


def test_an_edit_with_a_legacy_grasp_moves_base_and_speed_up():
    clean = check_edit({"grasp": {"windows": {"0": T}, "speed": 0.25}})
    assert clean == {"grasp": {"windows": {"0": T}}, "speed": 0.25}
    clean = check_edit({"grasp": {"speed": 0.25}, "speed": None})        # an explicit null in the edit wins
    assert clean == {"grasp": None, "speed": None}
    with pytest.raises(AnnotationError, match=r"speed must be in \(0, 1\]"):
        check_edit({"grasp": {"speed": 3}})


@pytest.mark.parametrize("fields, message", [
    ({"nope": 1}, "unknown annotation field(s) nope; editable: contact_windows, box_overrides, camera, grasp, "
                  "robot, base_xy_yaw, speed, settings"),
    ({"contact_windows": [[5, 2]]}, "contact window [5, 2]: needs 0 <= start <= end (inclusive frame indices)"),
    ({"contact_windows": [[0, 4], [3, 9]]}, "contact windows [0, 4] and [3, 9] overlap; merge them or move one"),
    ({"contact_windows": [[0, 25]]}, "contact window [0, 25]: end is past the last frame 19"),
    ({"robot": "kuka"}, "robot 'kuka' is not known; choose one of panda, ur5, ur3, ur10"),
    ({"box_overrides": {"hand": {"3": [10, 10, 5, 20]}}},
     "box_overrides.hand[3]: [10, 10, 5, 20] needs x0 < x1 and y0 < y1 (pixels)"),
    ({"box_overrides": {"hand": {"3": [0, 0, 500, 20]}}},
     "box_overrides.hand[3]: [0, 0, 500, 20] leaves the 160x120 image; keep 0 <= x <= 160 and 0 <= y <= 120"),
    ({"speed": 0}, "speed must be in (0, 1] (a fraction of the robot's joint speed limits), got 0.0"),
    ({"base_xy_yaw": [5, 0, 0]}, "robot base (5.00, 0.00) m is 5.0 m from the world origin (> 3 m): give metres, "
                                 "near the table"),
    ({"grasp": [1]}, "grasp must be a JSON object or null"),
    ({"settings": {"perception": {"nope": 1}}}, "invalid settings: perception.nope: Extra inputs are not permitted"),
])
def test_store_edit_messages(store, fields, message):
    before = store.annotations("demo")
    with pytest.raises(AnnotationError) as e:
        store.patch("demo", fields)
    assert str(e.value) == message
    assert store.annotations("demo") == before                            # a bad edit changes nothing


def test_typed_view():
    a = Annotations.load({"grasp": {"0": T}, "robot": None, "speed": 0.5})
    assert a.user_grasps == {"0": T} and a.robot is None and a.speed == 0.5 and a.contact_windows is None
    assert a.pipeline_inputs() == {"contact_windows": None, "box_overrides": {}}
    with pytest.raises(AnnotationError, match=r"malformed \(contact_windows: .*\); undo the last edit"):
        Annotations.load({"contact_windows": "all"})
