"""The hand's keypoints in 3D (measured / inferred) and the hand -> gripper mapping."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest

from studio.perception.handpose.gripper import (GripperSettings, hand_to_gripper, mean_rotation, palm_normal,
                                                window_gripper)
from studio.perception.handpose.lift import (DEFAULT_BONES_M, RADIUS_M, KeypointSource, LiftSettings, lift_frame,
                                             lift_sequence)
from studio.perception.handpose.stage import hand_poses
from studio.transforms import make_T, rot_z

K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])


def hand_points(curl: float = 0.0, pinch: bool = False) -> np.ndarray:
    """A right hand (21, 3) in its own frame (m): palm in the x-y plane, fingers along +x, thumb towards +y,
    palm facing -z; ``curl`` bends the middle, ring and little fingers (rad per joint) towards -z;
    ``pinch`` brings the index and thumb tips together below the palm."""
    P = np.zeros((21, 3))
    P[0] = [-0.09, 0, 0]
    for base, y in ((5, 0.028), (9, 0.009), (13, -0.01), (17, -0.028)):
        P[base] = [0.0, y, 0]
        a = curl if base > 5 else 0.0
        d = np.array([1.0, 0, 0])
        for j, L in enumerate((0.04, 0.025, 0.02)):
            ang = a * (j + 1)
            d = np.array([np.cos(ang), 0, -np.sin(ang)])
            P[base + j + 1] = P[base + j] + L * d
    P[1] = [-0.06, 0.03, -0.01]
    for j, L in enumerate((0.04, 0.03, 0.025)):
        P[2 + j] = P[1 + j] + L * np.array([0.6, 0.8, -0.1])
    if pinch:
        P[6], P[7], P[8] = [0.03, 0.03, -0.02], [0.045, 0.035, -0.04], [0.04, 0.045, -0.055]
        P[4] = [0.03, 0.06, -0.05]
        P[3] = [0.0, 0.06, -0.035]
    return P


def camera_pose(z: float = 0.6) -> np.ndarray:
    """T_camera_hand: the hand ``z`` m in front of the camera, its back (+z_hand) facing the camera."""
    R = np.diag([1.0, -1.0, -1.0])      # hand z -> camera -z: the back of the hand faces the camera
    return make_T(R, [0.0, 0.0, z])


def render(X_cam: np.ndarray, background_m: float = 0.9, radius_px: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Keypoint pixels (21, 2) and a depth image (m): a plane at ``background_m`` with a disk of the skin's
    depth (the joint's centre less its depth under the skin, along the ray) around each keypoint."""
    uv = (X_cam[:, :2] / X_cam[:, 2:3]) * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
    depth = np.full((480, 640), background_m, np.float32)
    order = np.argsort(-X_cam[:, 2])      # far first: nearer joints cover farther ones
    for i in order:
        unit = X_cam[i] / np.linalg.norm(X_cam[i])
        zs = (X_cam[i] - RADIUS_M[i] * unit)[2]
        u, v = np.round(uv[i]).astype(int)
        depth[v - radius_px:v + radius_px + 1, u - radius_px:u + radius_px + 1] = zs
    return uv, depth


def bones_of(P: np.ndarray) -> dict:
    """The bone lengths of a hand (what :func:`lift_sequence` measures over a sequence)."""
    return {(a, b): float(np.linalg.norm(P[a] - P[b])) for a, b in DEFAULT_BONES_M}


def to_cam(P: np.ndarray, T: np.ndarray) -> np.ndarray:
    return P @ T[:3, :3].T + T[:3, 3]


def test_every_keypoint_measured_on_a_clean_hand_lifts_back_to_its_3d_point():
    X = to_cam(hand_points(), camera_pose())
    uv, depth = render(X)
    P, src, zh = lift_frame(uv, depth, K, DEFAULT_BONES_M, LiftSettings())
    assert np.all(src == KeypointSource.MEASURED)
    assert np.max(np.linalg.norm(P - X, axis=1)) < 0.002
    assert 0.55 < zh < 0.65


def test_a_fingertip_without_depth_is_inferred_from_its_bones():
    X = to_cam(hand_points(), camera_pose())
    uv, depth = render(X)
    u, v = np.round(uv[8]).astype(int)
    depth[v - 4:v + 5, u - 4:u + 5] = np.nan
    P, src, _ = lift_frame(uv, depth, K, bones_of(X), LiftSettings())
    assert src[8] == KeypointSource.BONES
    assert (src == KeypointSource.MEASURED).sum() == 20
    assert np.linalg.norm(P[8] - X[8]) < 0.01


def test_a_fingertip_reading_the_object_behind_it_is_rejected_and_inferred():
    X = to_cam(hand_points(), camera_pose())
    uv, depth = render(X)
    for tip in (8, 12):
        u, v = np.round(uv[tip]).astype(int)
        depth[v - 4:v + 5, u - 4:u + 5] += 0.05       # the pixel shows the object 5 cm behind the finger
    P, src, _ = lift_frame(uv, depth, K, bones_of(X), LiftSettings())
    assert src[8] == KeypointSource.BONES and src[12] == KeypointSource.BONES
    assert np.linalg.norm(P[8] - X[8]) < 0.01 and np.linalg.norm(P[12] - X[12]) < 0.01
    u, v = np.round(uv[8]).astype(int)
    assert depth[v, u] - X[8, 2] > 0.04          # what a lift by its own reading would have been off by


def test_no_depth_places_nothing_and_says_so():
    X = to_cam(hand_points(), camera_pose())
    uv, _ = render(X)
    out = lift_sequence([uv, None], None, K, np.eye(4))
    assert out[1] is None
    assert np.all(out[0].source == KeypointSource.NONE) and np.all(np.isnan(out[0].world))
    hp = hand_poses([uv], ["right"], None, K, np.eye(4))
    assert hp.gripper == [None] and hp.to_json()["frames"][0]["world"] == [None] * 21


def test_sequence_measures_the_bones_and_goes_to_world():
    T_wc = make_T(rot_z(0.3), [0.1, -0.2, 1.0])
    frames = []
    truth = []
    for k in range(8):
        X = to_cam(hand_points(), camera_pose(0.55 + 0.01 * k))
        uv, depth = render(X)
        frames.append((uv, depth))
        truth.append(X @ T_wc[:3, :3].T + T_wc[:3, 3])
    out = lift_sequence([f[0] for f in frames], lambda k: frames[k][1], K, T_wc, LiftSettings(min_bone_samples=3))
    for p, w in zip(out, truth, strict=True):
        assert np.max(np.linalg.norm(p.world - w, axis=1)) < 0.003
        assert p.measured.all() and not p.inferred.any()


def test_pinch_point_axes_and_aperture():
    P = hand_points(pinch=True)
    g = hand_to_gripper(P, "right")
    assert g.grasp == "pinch"
    assert np.allclose(g.point, 0.5 * (P[4] + P[8]))
    R = g.R
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(R), 1.0)
    assert np.allclose(R[:, 2], [0, 0, -1], atol=0.05)          # approach: out of the palm (-z_hand)
    closing = P[8] - P[4]
    closing -= closing[2] * np.array([0, 0, 1.0])
    assert R[:, 1] @ (closing / np.linalg.norm(closing)) > 0.99   # thumb -> index, square to the approach
    assert np.isclose(g.aperture_m, np.linalg.norm(P[8] - P[4]))
    assert np.isclose(g.opening_m, g.aperture_m - 0.016)


def test_power_grasp_closes_along_the_palm_and_grasps_at_the_palm():
    P = hand_points(curl=0.7)
    g = hand_to_gripper(P, "right")
    assert g.grasp == "power"
    assert g.flexion_deg["middle"] > 100 and g.flexion_deg["index"] < 25
    assert g.R[:, 1] @ np.array([1.0, 0, 0]) > 0.99                 # wrist -> middle MCP
    assert g.point[2] < 0 and -0.03 < g.point[0] < 0.0               # inside the palm, behind the knuckles
    assert hand_to_gripper(hand_points(), "right").grasp == "open"


def test_handedness_and_curl_decide_the_palm_side():
    P = hand_points(curl=0.7)
    assert palm_normal(P, "right") @ [0, 0, -1] > 0.99
    assert palm_normal(P, "left") @ [0, 0, 1] > 0.99
    assert palm_normal(P, None) @ [0, 0, -1] > 0.99        # the curled fingers are on the palm's side
    mirrored = P * [1, -1, 1]                              # a left hand, palm still down
    assert palm_normal(mirrored, "left") @ [0, 0, -1] > 0.99
    assert hand_to_gripper(np.full((21, 3), np.nan)) is None


def test_window_gripper_averages_the_first_frames_and_keeps_a_symmetric_gripper_together():
    g = hand_to_gripper(hand_points(pinch=True), "right")
    flipped = SimpleNamespace(**{**g.__dict__, "R": g.R @ np.diag([-1.0, -1.0, 1.0])})
    R = mean_rotation([g.R, flipped.R, g.R])
    assert np.allclose(R, g.R, atol=1e-9)
    w = window_gripper([None, g, g, None], 0, 3)
    assert w.grasp == "pinch" and np.allclose(w.R, g.R) and window_gripper([None, None], 0, 1) is None


def test_the_planner_uses_the_hand_orientation_when_no_grasp_is_set():
    from studio.planning.plan import PlanSettings, choose_grasps
    from studio.planning.retarget import RetargetSettings, retarget

    g = hand_to_gripper(hand_points(pinch=True) @ rot_z(0.7).T + [0.1, 0.0, 0.8], "right")
    n = 30
    traj = np.tile(g.point, (n, 1)) + np.linspace(0, 0.1, n)[:, None] * [0, 0, 1]
    ext = SimpleNamespace(contact_windows=[[5, 20]], trajectory_world=traj, tongs=None,
                          handpose=SimpleNamespace(gripper=[g] * n))
    st = PlanSettings(grasp="offset")
    poses, info, _ = choose_grasps(None, ext, st)
    assert info[0]["source"] == "hand" and "hand" in info[0]["why"]
    assert np.allclose(poses[0][:3, :3], g.R)
    plan = retarget(traj, [[5, 20]], 30.0, 0.7, RetargetSettings(), grasps=poses,
                    pre_close=[w.get("pre_close") for w in info])
    follow = [s for s in plan.segments if s.kind == "follow"][0]
    assert np.allclose(follow.poses[0][:3, :3], g.R)
    approach = [s for s in plan.segments if s.kind == "approach"][0]
    assert np.allclose(approach.gripper, info[0]["pre_close"]) and info[0]["pre_close"] > 0
    # the user's grasp wins; without the hand the old fall-back is used and said
    poses_u, info_u, _ = choose_grasps(None, ext, st, user_grasps={"0": np.eye(4).tolist()})
    assert info_u[0]["source"] == "user" and np.allclose(poses_u[0], np.eye(4))
    _, info_o, _ = choose_grasps(None, ext, st.model_copy(update={"hand": False}))
    assert info_o[0]["source"] == "offset"


def test_a_proposal_near_the_hand_orientation_gives_the_position():
    from studio.grasps import GripperGeometry
    from studio.planning.plan import PlanSettings, _hand_grasp

    g = hand_to_gripper(hand_points(pinch=True), "right")
    near = make_T(g.R @ rot_z(0.2), [0.3, 0.0, 0.1])
    far = make_T(rot_z(1.5) @ g.R, [0.5, 0.0, 0.1])
    cand = [SimpleNamespace(T_world_grasp=far, width=0.03, to_json=lambda: {"score": 1.0}),
            SimpleNamespace(T_world_grasp=near, width=0.03, to_json=lambda: {"score": 0.5})]
    T, info = _hand_grasp(g, SimpleNamespace(candidates=cand), PlanSettings(), GripperGeometry.panda(), 0, 5)
    assert np.allclose(T, near) and info["rank"] == 1 and info["angle_to_hand_deg"] < 15
    # among grasps that agree with the hand, the better-ranked one wins (not the one nearest the hand)
    ok20 = make_T(g.R @ rot_z(np.radians(20)), [0.2, 0.0, 0.1])
    both = [SimpleNamespace(T_world_grasp=ok20, width=0.03, to_json=lambda: {"score": 1.0}), cand[1]]
    T3, info3 = _hand_grasp(g, SimpleNamespace(candidates=both), PlanSettings(), GripperGeometry.panda(), 0, 5)
    assert np.allclose(T3, ok20) and info3["rank"] == 0
    T2, info2 = _hand_grasp(g, SimpleNamespace(candidates=cand[:1]), PlanSettings(), GripperGeometry.panda(), 0, 5)
    assert np.allclose(T2[:3, :3], g.R) and "no grasp proposal within" in info2["why"]
    # a power grasp's thumb-index aperture is not the gripper's opening: it approaches open
    power = hand_to_gripper(hand_points(curl=0.7), "right")
    _, info4 = _hand_grasp(power, None, PlanSettings(), GripperGeometry.panda(), 0, 5)
    assert power.grasp == "power" and info4["pre_close"] is None
    # a pinch copied onto a proposal approaches at least 2 cm wider than the object there (the fingers pass
    # round it, not onto it): a 6.4 cm toy under a 8 cm gripper means fully open
    wide = [SimpleNamespace(T_world_grasp=near, width=0.064, to_json=lambda: {"score": 0.5})]
    _, info5 = _hand_grasp(g, SimpleNamespace(candidates=wide), PlanSettings(), GripperGeometry.panda(), 0, 5)
    assert info["pre_close"] > 0 and info5["pre_close"] == 0.0


def test_synthetic_hand_round_trip_through_its_ground_truth(synth_bundle):
    """The synthetic hand's true keypoints (pixels) lifted with the bundle's noisy depth give back its true
    3D keypoints, grasp point and closing axis."""
    from studio.evaluate import handpose_errors
    from studio.io import open_bundle

    b = open_bundle(synth_bundle)
    gt = b.ground_truth()
    assert len(gt["hand_keypoints_px"]) == gt["frames"] and len(gt["hand_keypoints_world"][0]) == 21
    assert np.allclose(np.linalg.norm(gt["pinch_axis_world"], axis=1), 1.0, atol=1e-4)
    kps = [np.asarray(gt["hand_keypoints_px"][k]) if np.mean(gt["hand_keypoints_visible"][k]) >= 0.5 else None
           for k in range(gt["frames"])]
    hp = hand_poses(kps, ["right"] * len(kps), b.depth_view, b.meta.K, b.meta.T_world_camera)
    err = handpose_errors(json.loads(json.dumps(hp.to_json())), gt)
    assert err["keypoint_px_error_median"] < 0.01       # (rounded to 0.01 px in the JSON)
    assert err["keypoint_error_measured_median_m"] < 0.008
    assert err["grasp_point_rms_keypoints_m"] < 0.008
    assert err["closing_axis_error_median_deg"] < 15
    assert err["approach_axis_error_median_deg"] < 15


@pytest.mark.parametrize("bad", [np.zeros((21, 3)), np.ones((21, 3))])
def test_degenerate_hands_give_no_gripper(bad):
    assert hand_to_gripper(bad, "right", GripperSettings()) is None


def test_extraction_stores_the_hand_in_3d_and_writes_it(synth_bundle, tmp_path):
    """Keypoints from a results file (the imported-detector path) go through the extraction: per-frame 3D
    keypoints with their flags and the gripper, in ``to_json()``, scored by ``evaluate``."""
    from studio.evaluate import evaluate
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.settings import parse_settings

    b = open_bundle(synth_bundle)
    gt = b.ground_truth()
    rng = np.random.default_rng(3)
    frames = [{"frame": k, "box": gt["hand_box"][k], "handedness": "right",
               "keypoints": (np.asarray(gt["hand_keypoints_px"][k]) + rng.normal(0, 2.0, (21, 2))).tolist()}
              for k in range(gt["frames"]) if gt["hand_box"][k] is not None]
    (tmp_path / "hands.json").write_text(json.dumps({"frames": frames}))
    st = parse_settings({"perception": {"hands": {"detector": "imported",
                                                  "imported_path": str(tmp_path / "hands.json")}}})
    ex = extract(b, st.perception, parallel=False, frame_cache=False)
    assert ex.handpose is not None
    out = json.loads(json.dumps(ex.to_json()))
    f = out["handpose"]["frames"][frames[len(frames) // 2]["frame"]]
    assert len(f["keypoints_px"]) == 21 and len(f["source"]) == 21 and f["gripper"]["grasp"] in ("power", "pinch",
                                                                                                   "open")
    assert out["handpose"]["sources"]["1"] == "measured"
    m = evaluate(out, gt)
    assert m["keypoint_px_error_median"] < 4 and m["grasp_point_rms_keypoints_m"] < 0.012
    # the trajectory's grasp point comes from the trusted keypoints, and is nearer the truth than the
    # imported path's own point (the finger roots' pixel lifted onto the back of the hand)
    used = out["signals"]["grasp_point"]
    inside = [k for s, e in gt["contact_windows"] for k in range(s, e + 1)]
    assert sum(used["source"][k] == "keypoints" for k in inside) >= 0.8 * len(inside)
    det_only = extract(b, parse_settings({"perception": {"hands": {"detector": "imported", "imported_path": str(
        tmp_path / "hands.json")}, "trajectory": {"hand_keypoints": False}}}).perception, parallel=False,
        frame_cache=False)
    assert "grasp_point" not in det_only.signals
    m_det = evaluate(json.loads(json.dumps(det_only.to_json())), gt)
    assert m["trajectory_rms_m"] < 0.012 and m["trajectory_rms_m"] < m_det["trajectory_rms_m"]
    off = extract(b, parse_settings({"perception": {"hands": {"detector": "imported", "imported_path": str(
        tmp_path / "hands.json")}, "handpose": {"enabled": False}}}).perception, parallel=False, frame_cache=False)
    assert off.handpose is None and off.to_json()["handpose"] is None


def test_keypoints_drawn_coloured_by_how_they_were_placed():
    from app.ui.draw import KEYPOINT_INFERRED, KEYPOINT_MEASURED, draw_hand_keypoints

    img = np.zeros((240, 320, 3), np.uint8)
    kp = np.column_stack([np.linspace(40, 280, 21), np.full(21, 120.0)])
    src = np.array([1] * 10 + [2] * 11)
    out = draw_hand_keypoints(img, kp, src)
    assert tuple(out[120, 40]) == KEYPOINT_MEASURED and tuple(out[120, 280]) == KEYPOINT_INFERRED
    assert img.sum() == 0 and out[120, 40:280].any(axis=1).mean() > 0.9      # a copy, with the skeleton drawn
    assert draw_hand_keypoints(img, None) is img
