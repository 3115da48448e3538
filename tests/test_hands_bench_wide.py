"""``studio bench hands --wide``'s pieces: the idle hand's pixel and the per-condition figures."""

from __future__ import annotations

import numpy as np
import pytest

from benchmarks.hands import idle_hand_pixel, wide_conditions


def _gt(idle_xy):
    # camera 1 m above the table point (0, 0, 0.75), looking straight down (optical z = world -z)
    T_world_camera = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, 1.75], [0, 0, 0, 1]])
    K = [[500.0, 0, 240], [0, 500.0, 180], [0, 0, 1]]
    scene = {"idle_hand": {"xy": idle_xy, "yaw": 0.0}} if idle_xy is not None else {}
    return {"scene": scene, "table_height": 0.75, "T_world_camera": T_world_camera.tolist(), "K": K}


def test_idle_hand_pixel_projects_its_resting_place():
    assert idle_hand_pixel(_gt([0.0, 0.0])) == pytest.approx([240.0, 180.0])
    assert idle_hand_pixel(_gt([0.1, 0.2])) == pytest.approx([240.0 + 50.0, 180.0 - 100.0])
    assert idle_hand_pixel(_gt(None)) is None


def test_wide_conditions_weigh_frames_and_put_the_worst_first():
    rows = [{"n": 90, "rate": 1.0, "iou_med": 0.9, "conditions": ["grasp"]},
            {"n": 30, "rate": 0.0, "iou_med": 0.1, "conditions": ["grasp", "idle_hand"]},
            {"n": 0, "rate": float("nan"), "iou_med": float("nan"), "conditions": ["idle_hand"]}]
    out = wide_conditions(rows)
    assert [c["condition"] for c in out] == ["all", "idle_hand", "grasp"]
    assert out[0]["rate"] == pytest.approx(90 / 120) and out[0]["bad_demos"] == 1
    assert out[1]["iou_med"] == pytest.approx(0.1) and out[1]["demos"] == 2
