"""Synthetic demonstrations: determinism, ground-truth consistency, plausibility of the frames."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.errors import SettingsError  # noqa: E402
from studio.io import open_bundle  # noqa: E402
from studio.synth import TASKS, generate  # noqa: E402
from studio.synth.render import contact_windows, noisy_depth  # noqa: E402
from studio.transforms import apply, invert, project  # noqa: E402

FRAMES = 60


@pytest.fixture(scope="module")
def bundles(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("synth")
    return {task: generate(task, root / task, seed=3, frames=FRAMES) for task in TASKS}


def test_contact_windows_from_flags():
    assert contact_windows(np.array([0, 1, 1, 0, 0, 1, 1, 1], bool)) == [[1, 2], [5, 7]]
    assert contact_windows(np.zeros(4, bool)) == []


def test_same_seed_same_ground_truth(tmp_path: Path):
    a = generate("pick_place", tmp_path / "a", seed=11, frames=30, width=160, height=120)
    b = generate("pick_place", tmp_path / "b", seed=11, frames=30, width=160, height=120)
    c = generate("pick_place", tmp_path / "c", seed=12, frames=30, width=160, height=120)
    assert (a / "ground_truth.json").read_bytes() == (b / "ground_truth.json").read_bytes()   # no timing inside
    ga, gc = (json.loads((p / "ground_truth.json").read_text()) for p in (a, c))
    assert "render_seconds" not in ga and json.loads((a / "render_stats.json").read_text())["frames"] == 30
    assert ga["interaction"] == "grasp" and "conditions" not in ga      # the default distribution
    assert ga["grasp_point_world"] != gc["grasp_point_world"]
    assert (a / "depth" / "000015.png").read_bytes() == (b / "depth" / "000015.png").read_bytes()
    assert (a / "color" / "000015.png").read_bytes() == (b / "color" / "000015.png").read_bytes()


@pytest.mark.parametrize("task", list(TASKS))
def test_bundle_is_valid_and_has_contact(bundles, task):
    b = open_bundle(bundles[task], deep=True)
    gt = b.ground_truth()
    assert len(b) == FRAMES and b.meta.task == task and b.meta.object_prompt
    assert len(gt["contact_windows"]) == 1
    s, e = gt["contact_windows"][0]
    assert 5 < s < e < FRAMES - 5
    # contact flags agree with the windows and with the hand-object distance
    d = np.array(gt["hand_object_distance"])
    assert np.all(d[s:e + 1] <= gt["contact_distance_m"]) and d[s - 1] > gt["contact_distance_m"]
    for key in ("hand_box", "object_box", "grasp_point_world", "T_world_object", "tags", "phase"):
        assert len(gt[key]) == FRAMES, key


@pytest.mark.parametrize("task", list(TASKS))
def test_grasp_point_projects_into_hand_box_and_depth_agrees(bundles, task):
    """The grasp point (inside the palm) lands in the hand box; depth there is never behind it."""
    b = open_bundle(bundles[task])
    gt = b.ground_truth()
    T_camera_world = invert(b.meta.T_world_camera)
    checked = 0
    for k in range(FRAMES):
        box = gt["hand_box"][k]
        p_c = apply(T_camera_world, np.array(gt["grasp_point_world"][k]))
        u, v = project(b.meta.K, p_c)
        if box is None or not (0 <= u < b.meta.width and 0 <= v < b.meta.height):
            continue    # hand outside the image
        assert box[0] - 1 <= u <= box[2] + 1 and box[1] - 1 <= v <= box[3] + 1, (k, u, v, box)
        z = b.depth(k)[int(round(v)), int(round(u))]
        if np.isnan(z):
            continue    # a depth hole
        noise = 4 * (0.0006 + 0.0016 * p_c[2] ** 2) * 1.4 + 0.001
        assert z <= p_c[2] + noise, f"frame {k}: depth {z:.3f} m behind the grasp point at {p_c[2]:.3f} m"
        if gt["grasp_pixel_sees"][k] == "hand":   # hidden by the hand itself (palm, curled fingers)
            assert z >= p_c[2] - 0.07, f"frame {k}: depth {z:.3f} m far in front of the grasp point {p_c[2]:.3f} m"
        checked += 1
    assert checked > FRAMES // 3


@pytest.mark.parametrize("task", list(TASKS))
def test_object_box_contains_projected_object_origin_at_start(bundles, task):
    b = open_bundle(bundles[task])
    gt = b.ground_truth()
    p_c = apply(invert(b.meta.T_world_camera), np.array(gt["T_world_object"][0])[:3, 3])
    u, v = project(b.meta.K, p_c)
    x0, y0, x1, y1 = gt["object_box"][0]
    assert x0 - 3 <= u <= x1 + 3 and y0 - 3 <= v <= y1 + 3


def test_pick_place_object_moves_and_lands(bundles):
    gt = json.loads((bundles["pick_place"] / "ground_truth.json").read_text())
    T0, T1 = np.array(gt["T_world_object"][0]), np.array(gt["T_world_object"][-1])
    assert np.linalg.norm(T1[:2, 3] - T0[:2, 3]) > 0.12
    assert abs(T1[2, 3] - gt["table_height"]) < 1e-6 and abs(T0[2, 3] - gt["table_height"]) < 1e-6
    z = np.array([np.array(T)[2, 3] for T in gt["T_world_object"]])
    assert z.max() - gt["table_height"] > 0.08          # lifted during the carry


def test_box_lid_opens_past_90_degrees(bundles):
    gt = json.loads((bundles["box_open"] / "ground_truth.json").read_text())
    lid = np.array(gt["lid_angle"])
    assert lid[0] == 0 and lid[-1] > np.radians(95)
    s, e = gt["contact_windows"][0]
    assert lid[s] < 0.02 and lid[e] > np.radians(95)    # the hand holds the handle while the lid turns


def test_tongs_tags_width_and_tcp(bundles):
    gt = json.loads((bundles["tongs"] / "ground_truth.json").read_text())
    ids = {t["id"] for t in gt["tags"][0]}
    assert {0, 1, 2, 3, 4, 5, 10} <= ids
    sides = [t["side_px"] for f in gt["tags"] for t in f if t["visible_fraction"] > 0.9]
    assert np.mean(np.array(sides) >= 20) > 0.9 and np.median(sides) > 25
    w = np.array(gt["tongs"]["opening_width"])
    s, e = gt["contact_windows"][0]
    cube = gt["scene"]["object"]["size"][0]
    assert w[0] > cube + 0.02 and w[s + 2:e - 2].max() < cube + 0.035
    tcp = np.array(gt["tongs"]["T_world_tcp"][(s + e) // 2])
    obj = np.array(gt["T_world_object"][(s + e) // 2])
    assert np.linalg.norm(tcp[:3, 3] - (obj[:3, 3] + [0, 0, cube / 2])) < 0.02


def test_tag_corners_match_the_apriltag_library(bundles):
    """The reference AprilTag 3 library reads the rendered tags with the ground truth's ids and corner order."""
    from studio.perception.tags import TagDetector

    b = open_bundle(bundles["tongs"])
    gt = b.ground_truth()
    det = TagDetector("apriltag")
    errs = []
    for k in range(0, FRAMES, 10):
        truth = {t["id"]: np.array(t["corners"]) for t in gt["tags"][k]}
        for d in det.detect_corners(b.color(k)):
            assert d.id in truth
            errs.append(np.abs(d.corners - truth[d.id]).max())
    assert len(errs) > 10 and np.median(errs) < 1.0


def test_tag_corners_match_an_independent_detector(bundles):
    import cv2

    b = open_bundle(bundles["tongs"])
    gt = b.ground_truth()
    det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11))
    errs = []
    for k in range(0, FRAMES, 10):
        corners, ids, _ = det.detectMarkers(cv2.cvtColor(b.color(k), cv2.COLOR_RGB2GRAY))
        # cv2.aruco's 36h11 codes are the printed tags turned by 180 deg: its first corner is the tag's BR
        found = {int(i): np.roll(c.reshape(4, 2), 2, axis=0) for i, c in zip(ids.ravel(), corners)} if ids is not None else {}
        for t in gt["tags"][k]:
            if t["id"] in found:
                errs.append(np.abs(found[t["id"]] - np.array(t["corners"])).max())
    assert len(errs) > 10 and np.median(errs) < 1.5


def test_frames_look_plausible(bundles):
    """Not flat colour: textured table, shading, the hand's skin tone differs from the table."""
    b = open_bundle(bundles["pick_place"])
    gt = b.ground_truth()
    img = b.color(FRAMES // 2).astype(float)
    assert img.std() > 15
    x0, y0, x1, y1 = map(int, gt["object_box"][0])
    toy = b.color(0)[y0:y1, x0:x1].reshape(-1, 3).astype(float)
    assert np.median(toy[:, 1]) > np.median(toy[:, 0]) + 20        # the toy is green
    table = img[-60:, 200:440]
    assert table.std() > 3                                            # wood grain, not flat


def test_depth_noise_and_holes():
    rng = np.random.default_rng(0)
    z = np.full((120, 160), 0.8, np.float32)
    z[:, 80:] = 1.2
    d = noisy_depth(z, rng, 1.0)
    valid = d[:, :70][d[:, :70] > 0].astype(float) / 1000
    assert 0.0005 < valid.std() < 0.004 and abs(valid.mean() - 0.8) < 0.001
    assert (d == 0).mean() > 0.002
    assert (d[:, 78:82] == 0).mean() > 0.2                                # edge dropouts


def test_bad_parameters_give_clear_errors(tmp_path: Path):
    with pytest.raises(SettingsError, match="unknown task"):
        generate("juggling", tmp_path / "x")
    with pytest.raises(SettingsError, match="--frames"):
        generate("pick_place", tmp_path / "x", frames=5)
    assert not (tmp_path / "x").exists()
