"""The trajectory's grasp point from the hand's trusted 3D keypoints, the detector's point as the fall-back,
and the smoothing inside contact windows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from test_handpose import K, camera_pose, hand_points as hand_model, render, to_cam

from studio.perception.handpose.gripper import GripperSettings, palm_grasp_point, palm_normal
from studio.perception.handpose.lift import KeypointSource
from studio.perception.handpose.stage import hand_poses
from studio.perception.trajectory import (TrajectorySettings, build_trajectory, hand_points, keypoint_trust,
                                          smooth_windows)

M, B, H = KeypointSource.MEASURED, KeypointSource.BONES, KeypointSource.HAND


def det(point=None, box=(280, 200, 360, 280)):
    return SimpleNamespace(box=np.array(box, float), grasp_point_camera=None if point is None else np.asarray(point))


def poses(points_world: list, grasp: str = "power", source=None):
    """A HandPoses-like object whose gripper points are ``points_world`` (None = no hand)."""
    src = np.full(21, M) if source is None else np.asarray(source)
    return SimpleNamespace(pose3d=[None if p is None else SimpleNamespace(source=src) for p in points_world],
                           gripper=[None if p is None else SimpleNamespace(grasp=grasp, point=np.asarray(p, float))
                                    for p in points_world])


def test_trust_needs_the_palm_measured_and_a_pinch_needs_a_measured_tip():
    src = np.full(21, M)
    assert keypoint_trust(src, "power") is None and keypoint_trust(src, "open") is None
    for inferred in (0, 5, 17):          # the wrist and the two MCPs that set the palm's normal
        s = src.copy()
        s[inferred] = B
        assert "palm keypoints inferred" in keypoint_trust(s, "power")
    s = src.copy()
    s[9] = B                              # one middle MCP inferred: 4 of 5 measured, still trusted
    assert keypoint_trust(s, "power") is None
    s[13] = B
    assert "3 of 5" in keypoint_trust(s, "power")
    assert keypoint_trust(None, None) == "no 3D keypoints"
    assert keypoint_trust(src, None) == "no gripper pose from the keypoints"
    s = src.copy()
    s[[2, 3, 4, 6, 7, 8, 10, 11, 12, 14, 15]] = B               # 10 of 21 measured: the fingers disagree with the palm
    assert "disagree" in keypoint_trust(s, "power")
    s = src.copy()
    s[[4, 8]] = [M, B]
    assert keypoint_trust(s, "pinch") is None
    s[[4, 8]] = [B, B]
    assert "tip" in keypoint_trust(s, "pinch")
    s[[4, 8]] = [M, H]                    # a tip placed from the hand's depth alone is a guess along its ray
    assert "tip" in keypoint_trust(s, "pinch")


def test_a_palm_covered_by_a_lid_in_front_is_rejected_and_the_detector_point_carried():
    """Frames 0-14 a clean hand; frames 15-19 a plate 6 cm in front covers the wrist and palm (as an opening
    lid does): the keypoints lifted onto it are off by 4-5 cm, the frames are not trusted (the palm's
    own readings disagree with its bones), and the detector's point moved by the offset of the clean
    frames stands in."""
    X = to_cam(hand_model(curl=0.5), camera_pose(0.6))
    uv, clean = render(X)
    covered = clean.copy()
    for i in (0, 1, 5, 9, 13, 17):
        u, v = np.round(uv[i]).astype(int)
        covered[v - 6:v + 7, u - 6:u + 7] = X[i, 2] - 0.06
    depths = [clean] * 15 + [covered] * 5
    hp = hand_poses([uv] * 20, ["right"] * 20, lambda k: depths[k], K, np.eye(4))
    truth = palm_grasp_point(X, palm_normal(X, "right"), GripperSettings())
    lifted = [hp.gripper[k].point for k in range(15, 20)]
    assert min(np.linalg.norm(p - truth) for p in lifted) > 0.02         # what the covered keypoints give
    bias = np.array([0.0, 0.01, 0.03])                                    # the detector's blob point, 3 cm deeper
    dets = [det(truth + bias) for _ in range(20)]
    out = hand_points(dets, hp, np.eye(4), windows=[[0, 19]])
    assert out.source == ["keypoints"] * 15 + ["detector+offset"] * 5
    assert all("palm keypoints inferred" in out.why[k] for k in range(15, 20))
    assert np.linalg.norm(out.camera - truth, axis=1).max() < 0.005      # no 3 cm bias, no lid


def test_a_pinch_gives_the_tip_midpoint_and_a_power_grasp_the_palm_point():
    T = camera_pose(0.6)
    for grasp, X in (("pinch", to_cam(hand_model(pinch=True), T)), ("power", to_cam(hand_model(curl=1.0), T))):
        uv, depth = render(X)
        hp = hand_poses([uv], ["right"], lambda k, d=depth: d, K, np.eye(4))
        g = hp.gripper[0]
        assert g.grasp == grasp
        out = hand_points([det([0.0, 0.0, 0.5])], hp, np.eye(4))
        assert out.source == ["keypoints"]
        want = (0.5 * (X[4] + X[8]) if grasp == "pinch" else
                palm_grasp_point(X, palm_normal(X, "right"), GripperSettings()))
        assert np.linalg.norm(out.camera[0] - want) < 0.006


def test_offsets_are_carried_within_the_bridge_and_not_across_a_window_end():
    n = 40
    kp = [[0.0, 0.0, 0.5]] * 10 + [None] * 30                  # trusted keypoints in frames 0-9 only
    dets = [det([0.0, 0.0, 0.53]) for _ in range(n)]           # the detector 3 cm deeper throughout
    out = hand_points(dets, poses(kp), np.eye(4), bridge_frames=15, windows=[[5, 19]])
    assert out.source[:10] == ["keypoints"] * 10
    assert out.source[10:20] == ["detector+offset"] * 10       # inside the window, within 15 frames
    np.testing.assert_allclose(out.camera[10:20], [[0.0, 0.0, 0.5]] * 10, atol=1e-9)
    assert out.source[20:] == ["detector"] * 20                # after the window's end: not carried
    np.testing.assert_allclose(out.camera[20:], [[0.0, 0.0, 0.53]] * 20, atol=1e-9)
    assert out.why[20] == "no 3D keypoints"
    far = hand_points(dets, poses(kp), np.eye(4), bridge_frames=3)
    assert far.source[10:13] == ["detector+offset"] * 3 and far.source[13] == "detector"
    assert hand_points([None, det()], poses([None, None]), np.eye(4)).source == ["none", "none"]


def test_offsets_between_two_trusted_stretches_are_interpolated_in_time():
    kp = [[0.0, 0.0, 0.5]] * 3 + [None] * 3 + [[0.0, 0.0, 0.5]] * 3
    dets = [det([0.0, 0.0, 0.5 + d]) for d in (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.04, 0.04, 0.04)]
    out = hand_points(dets, poses(kp), np.eye(4))
    np.testing.assert_allclose(out.camera[3:6, 2], [0.5 - 0.01, 0.5 - 0.02, 0.5 - 0.03], atol=1e-9)


def test_smoothing_keeps_a_step_within_one_frame_and_removes_noise_and_outliers():
    rng = np.random.default_rng(7)
    n = 40
    truth = np.zeros((n, 3))
    truth[20:, 2] = 0.05                                        # the object lifted off: a 5 cm step
    noisy = truth + rng.normal(0.0, 0.002, truth.shape)
    noisy[8] += 0.03                                            # one wrong frame
    out = smooth_windows(noisy, [[0, n - 1]], 5)
    assert np.all(np.abs(out[:20, 2]) < 0.01) and np.all(np.abs(out[20:, 2] - 0.05) < 0.01)   # step in one frame
    assert np.sqrt(np.mean((out - truth) ** 2)) < 0.7 * np.sqrt(np.mean((noisy - truth) ** 2))
    assert np.linalg.norm(out[8] - truth[8]) < 0.006
    np.testing.assert_array_equal(smooth_windows(noisy, [[0, n - 1]], 1), noisy)
    outside = smooth_windows(noisy, [[25, 30]], 5)
    np.testing.assert_array_equal(outside[:25], noisy[:25])     # only inside the windows


def test_build_trajectory_takes_the_keypoint_point_and_can_be_switched_off():
    n = 20
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.2, 0.8]
    T_inv = np.linalg.inv(T)
    world = [np.array([0.1, -0.2, 1.3]) + [0.002 * k, 0.0, 0.0] for k in range(n)]
    dets = [det(T_inv[:3, :3] @ (p + [0.0, 0.0, 0.04]) + T_inv[:3, 3]) for p in world]
    st = TrajectorySettings(follow_part=False)
    traj = build_trajectory(dets, None, K, T, [[5, 14]], st, handpose=poses(world))
    np.testing.assert_allclose(traj.world, np.array(world), atol=1e-6)
    assert traj.hand_points.summary()["counts"]["keypoints"] == n
    off = build_trajectory(dets, None, K, T, [[5, 14]], TrajectorySettings(follow_part=False, hand_keypoints=False),
                           handpose=poses(world))
    assert off.hand_points is None
    np.testing.assert_allclose(off.world[:, 2], np.array(world)[:, 2] + 0.04, atol=1e-6)


@pytest.mark.parametrize("grasp", ["power", "pinch"])
def test_no_keypoints_leaves_the_detector_point(grasp):
    dets = [det([0.0, 0.0, 0.5]), det([0.0, 0.0, 0.5])]
    src = np.full(21, H)
    out = hand_points(dets, poses([[0.0, 0.0, 0.3], [0.0, 0.0, 0.3]], grasp, src), np.eye(4))
    assert out.source == ["detector", "detector"] and all(w is not None for w in out.why)


def test_a_detector_point_inside_the_palm_stands_and_one_off_it_gives_way():
    """Within ``agree_m`` (the palm's thickness) of the keypoints' point both lie in the palm: the detector's
    stands (made for the grasp-point convention); 3 cm off, the keypoints' is taken."""
    kp = [[0.0, 0.0, 0.5]] * 4
    dets = [det([0.0, 0.0, 0.51]), det([0.0, 0.0, 0.51]), det([0.0, 0.0, 0.53]), det([0.0, 0.0, 0.53])]
    out = hand_points(dets, poses(kp), np.eye(4), agree_m=0.02)
    assert out.source == ["detector (agrees)"] * 2 + ["keypoints"] * 2
    np.testing.assert_allclose(out.camera[:, 2], [0.51, 0.51, 0.5, 0.5])
    assert hand_points(dets, poses(kp), np.eye(4), agree_m=0.0).source == ["keypoints"] * 4


def test_a_window_is_held_one_way_a_frame_read_as_another_grasp_type_is_bridged():
    """Pick_place seed 0 with the lite landmarks: the window's first two frames read as a power grasp (palm
    point), the rest as a pinch (tips' midpoint, 6 cm away): the path must not step by the difference."""
    n = 12
    pts = [[0.0, 0.0, 0.5]] * 2 + [[0.06, 0.0, 0.5]] * 10      # palm point, then the pinch point
    hp = poses(pts, grasp="pinch")
    hp.gripper[0].grasp = hp.gripper[1].grasp = "power"
    dets = [det([0.0, 0.0, 0.52]) for _ in range(n)]           # the detector's point: in the palm, 2 cm deeper
    out = hand_points(dets, hp, np.eye(4), windows=[[0, 11]])
    assert out.why[0] == "grasp type power in a window held as pinch" and out.source[:2] == ["detector+offset"] * 2
    np.testing.assert_allclose(out.camera, [[0.06, 0.0, 0.5]] * n, atol=1e-9)   # one convention, no step
    # outside a window nothing changes: the power frames keep their own point
    free = hand_points(dets, hp, np.eye(4))
    assert free.source[:2] == ["keypoints"] * 2
