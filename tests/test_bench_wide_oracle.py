"""The wide bench's oracle hand (a diagnostic): the true hand box as the user's box overrides, no hand where
the render sees none, and the true grasp point in the camera frame while the patch lasts."""

from __future__ import annotations

import importlib
from types import SimpleNamespace

import numpy as np
import pytest

from benchmarks.wide import oracle_grasp_points, oracle_hand_annotations
from studio.perception.hands.detection import HandDetection


def _gt():
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.0, 0.0]          # camera 10 cm along world x
    return {"hand_box": [[1.0, 2.0, 3.0, 4.0], None, [5.0, 6.0, 7.0, 8.0]],
            "grasp_point_world": [[0.1, 0.0, 0.5], None, [0.3, 0.1, 0.6]], "T_world_camera": T.tolist()}


def test_oracle_annotations_override_the_frames_where_the_hand_is_seen():
    ann = oracle_hand_annotations(_gt())
    assert ann == {"box_overrides": {"hand": {0: [1.0, 2.0, 3.0, 4.0], 2: [5.0, 6.0, 7.0, 8.0]}}}


def test_oracle_grasp_points_replace_the_detected_ones_and_drop_unseen_hands():
    ex = importlib.import_module("studio.pipeline.extract")
    original = ex.detect
    hands = [HandDetection(box=np.zeros(4), score=1.0) for _ in range(3)]
    det = SimpleNamespace(hands=hands, hand_boxes=[[0.0, 0, 1, 1]] * 3)
    ex.detect = lambda run, hand_over, obj_over, parallel=True: det
    try:
        with oracle_grasp_points(_gt()):
            out = ex.detect(None, {}, {})
        assert ex.detect is not original and out is det
    finally:
        ex.detect = original
    assert det.hands[1] is None and det.hand_boxes[1] is None          # an idle hand where the true one is unseen
    assert det.hands[0].grasp_point_camera == pytest.approx([0.0, 0.0, 0.5])
    assert det.hands[2].grasp_point_camera == pytest.approx([0.2, 0.1, 0.6])


def test_the_patch_is_undone_after_the_block():
    ex = importlib.import_module("studio.pipeline.extract")
    before = ex.detect
    with oracle_grasp_points(_gt()):
        assert ex.detect is not before
    assert ex.detect is before
