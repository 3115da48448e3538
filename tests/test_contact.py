"""Contact windows: the overlap rule, its hysteresis, the rest / motion anchors and the two grasp kinds,
on hand-made signals and on rendered demonstrations (window ends within the benchmark's 3 frames)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.evaluate import evaluate  # noqa: E402
from studio.perception.contact import (ContactSettings, contact_windows, hand_speed,  # noqa: E402
                                       hold_anchors, hysteresis_flags)

FOCAL = 500.0
Z = 0.6          # m, hand depth


def _min_jerk(s: np.ndarray) -> np.ndarray:
    s = np.clip(s, 0.0, 1.0)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def _scene(enclosing: bool, n: int = 120, seed: int = 0):
    """A reach-grasp-move-release demonstration as signals, with the true contact window.

    The hand (camera frame, m) descends 6 cm onto the object (frames 30-50), rests (50-55), moves it 20 cm
    (55-85), rests (85-90) and lifts away (90-110). Enclosing: a small object under a hand whose box
    shrinks from 0.18 m to 0.13 m while the fingers close (frames 42-50, contact from 49) and grows again
    while they open (92-98, contact until 94). Part: a large object (a lid) whose box is bigger than the
    hand, the hand keeps its size, contact from 2 cm above the rest point to 2 cm after leaving it.
    """
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    p = np.zeros((n, 3))
    p[:, 2] = Z
    p[:, 1] = -0.06 * (1 - _min_jerk((t - 30) / 20.0))                  # descend 6 cm (y down in the camera)
    move = 0.2 * _min_jerk((t - 55) / 30.0)
    p[:, 0] = move
    lift = 0.08 * _min_jerk((t - 90) / 20.0)
    p[:, 1] -= lift
    p += rng.normal(0, 0.0007, p.shape)
    if enclosing:
        size = 0.18 - 0.05 * _min_jerk((t - 42) / 8.0) + 0.05 * _min_jerk((t - 92) / 6.0)
    else:
        size = np.full(n, 0.16)
    size = size + rng.normal(0, 0.0008, n)
    side_px = size * FOCAL / Z
    cu = 320 + p[:, 0] * FOCAL / Z
    cv = 240 + p[:, 1] * FOCAL / Z
    hand_boxes = [[float(u - s / 2), float(v - s / 2), float(u + s / 2), float(v + s / 2)]
                  for u, v, s in zip(cu, cv, side_px)]
    obj_side = 60.0 if enclosing else 260.0
    ou = 320 + move * FOCAL / Z
    obj_boxes = []
    for k in range(n):
        if enclosing:
            oc = ou[k], 240 + 25.0
            obj_boxes.append([oc[0] - obj_side / 2, oc[1] - obj_side / 2, oc[0] + obj_side / 2, oc[1] + obj_side / 2])
        else:                   # the lid opens: the box grows upwards while the hand moves
            top = 240 - 80 - 150 * _min_jerk((k - 55) / 30.0)
            obj_boxes.append([320 - obj_side / 2, top, 320 + obj_side / 2, 240 + 120])
    if enclosing:
        truth = [49, 94]
    else:
        rest_a, rest_d = p[50], p[90]
        d_a = np.linalg.norm(p - rest_a, axis=1)
        d_d = np.linalg.norm(p - rest_d, axis=1)
        start = int(np.argmax(d_a[:51] <= 0.018))
        end = 90 + int(np.argmax(d_d[90:] > 0.025)) - 1
        truth = [start, end]
    return hand_boxes, obj_boxes, [Z] * n, [list(x) for x in p], truth


def test_hysteresis_keeps_a_window_through_a_dip_but_not_below_the_stay_level():
    sig = np.array([0.0, 0.35, 0.28, 0.2, 0.31, 0.1, 0.4, np.nan, 0.4])
    assert hysteresis_flags(sig, 0.3, 0.15).tolist() == [False, True, True, True, True, False, True, False, True]


def test_hand_speed_is_metres_per_frame():
    p = np.array([[0.0, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [np.nan, 0, 0], [0.05, 0, 0]])
    v = hand_speed(p)
    assert v[1] == pytest.approx(0.01) and v[0] == pytest.approx(0.01)
    assert v[3] == pytest.approx(0.015)      # across a missing frame
    assert np.isnan(v[4])                      # no valid neighbour


def test_anchors_are_the_rests_around_the_object_moving():
    hb, ob, z, p, _ = _scene(enclosing=True)
    speed = hand_speed(np.array(p))
    A, D = hold_anchors(speed, ob, 10, 115, 0.15)
    assert 47 <= A <= 53          # the hand comes to rest at frame 50
    assert 86 <= D <= 92          # and leaves the object at frame 90
    # an object that never moves gives no anchors
    still = [ob[0]] * len(ob)
    assert hold_anchors(speed, still, 10, 115, 0.15) is None


@pytest.mark.parametrize("enclosing", [True, False])
def test_windows_on_synthetic_signals_are_within_a_frame(enclosing: bool):
    hb, ob, z, p, truth = _scene(enclosing)
    wins, sig, warn = contact_windows(hb, ob, ContactSettings(), z, FOCAL, hand_points_m=p)
    assert len(wins) == 1, (wins, warn)
    assert abs(wins[0][0] - truth[0]) <= 1 and abs(wins[0][1] - truth[1]) <= 1, (wins, truth)
    assert sig["refined_by"] == ["enclosing" if enclosing else "part"]


def test_overlap_rule_alone_is_wider_than_the_refined_window():
    hb, ob, z, p, truth = _scene(enclosing=False)
    thesis, _, _ = contact_windows(hb, ob, ContactSettings(refine="none"), z, FOCAL, hand_points_m=p)
    refined, _, _ = contact_windows(hb, ob, ContactSettings(), z, FOCAL, hand_points_m=p)
    assert thesis[0][0] < refined[0][0] - 5        # the big object's box overlaps the hand long before contact
    assert abs(refined[0][0] - truth[0]) <= 1


def test_without_3d_points_the_hand_size_refines_an_enclosing_grasp():
    hb, ob, z, _, truth = _scene(enclosing=True)
    wins, sig, _ = contact_windows(hb, ob, ContactSettings(), z, FOCAL)
    assert sig["refined_by"] == ["size"]
    assert abs(wins[0][0] - truth[0]) <= 3 and abs(wins[0][1] - truth[1]) <= 4, (wins, truth)


def test_a_hand_passing_over_the_object_without_touching_gives_no_window():
    hb, ob, z, p, _ = _scene(enclosing=True)
    n = len(hb)
    flat = [[b[0], b[1], b[0] + 90.0, b[1] + 90.0] for b in hb]     # the hand never changes shape
    still = [ob[0]] * n                                                # and the object never moves
    wins, _, warn = contact_windows(flat, still, ContactSettings(), z, FOCAL, hand_points_m=p)
    assert wins == [] and any("neither closes nor opens" in w for w in warn)


# -- rendered demonstrations (seed 5 of each task: neither a tuning nor a benchmark seed) ----------------

@pytest.fixture(scope="module", autouse=True)
def _frame_cache(tmp_frame_cache):
    """Decoded-frame caches of this module's bundles go to a temporary folder."""


@pytest.mark.parametrize("task", ["pick_place", "box_open"])
def test_rendered_demo_windows_within_three_frames(task: str, tmp_path_factory):
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.synth import generate

    path: Path = generate(task, tmp_path_factory.mktemp("contact") / task, seed=5, frames=150)
    b = open_bundle(path)
    r = extract(b)
    ev = evaluate(r.to_json(), b.ground_truth())
    assert ev["windows_missed"] == 0 and ev["windows_found"] == ev["windows_true"], ev
    errs = [abs(e) for e in ev["window_start_errors"] + ev["window_end_errors"]]
    assert max(errs) <= 3, (ev["window_start_errors"], ev["window_end_errors"])
    assert ev["trajectory_coverage"] > 0.9


def test_two_grasps_in_one_video_give_two_windows():
    hb1, ob1, z1, p1, t1 = _scene(enclosing=True, seed=1)
    hb2, ob2, z2, p2, t2 = _scene(enclosing=True, seed=2)
    n = len(hb1)
    shift = np.array([0.2, 0.0, 0.0])      # the second grasp starts where the first put the object down
    p2 = [list(np.asarray(q) + shift) for q in p2]
    du = 0.2 * FOCAL / Z
    hb2 = [[b[0] + du, b[1], b[2] + du, b[3]] for b in hb2]
    ob2 = [[b[0] + du, b[1], b[2] + du, b[3]] for b in ob2]
    wins, _, warn = contact_windows(hb1 + hb2, ob1 + ob2, ContactSettings(), z1 + z2, FOCAL, hand_points_m=p1 + p2)
    truth = [t1, [t2[0] + n, t2[1] + n]]
    assert len(wins) == 2, (wins, warn)
    for w, t in zip(wins, truth):
        assert abs(w[0] - t[0]) <= 1 and abs(w[1] - t[1]) <= 1, (wins, truth)


# -- a hand holding a hinged part: the lid tracked in depth carries the grasp point ------------------

from studio.perception.contact import grasp_kind  # noqa: E402
from studio.perception.object3d import PartPlane, fit_hinge, rotation_about, track_part_planes  # noqa: E402
from studio.perception.trajectory import TrajectorySettings, build_trajectory, follow_part  # noqa: E402

_K = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])
_AXIS_P = np.array([0.0, 0.02, 0.75])          # camera frame: the hinge, behind and below the view centre
_AXIS_D = np.array([1.0, 0.0, 0.0])            # horizontal, left-right
_N0 = np.array([0.0, -0.6, -0.8])              # the closed lid's top normal, facing the camera
_U0 = np.cross(_AXIS_D, _N0)                   # in the lid, from the hinge towards its free edge
_LID = (0.2, 0.16, 0.01)                       # length from the hinge, width along it, thickness (m)


def _lid_angle(k: int) -> float:
    """The lid's angle about ``_AXIS_D`` (rad): negative lifts its free edge (towards the camera) up."""
    return float(-np.radians(100.0) * _min_jerk(np.array((k - 10) / 30.0)))


def _lid_depth(a: float, h: int = 240, w: int = 320) -> np.ndarray:
    """Depth (m) of a plate turning about the hinge by ``a`` over a far background (ray casting)."""
    R = rotation_about(_AXIS_D, a)
    n, u = R @ _N0, R @ _U0
    v, uu = np.mgrid[0:h, 0:w].astype(float)
    rays = np.stack([(uu - _K[0, 2]) / _K[0, 0], (v - _K[1, 2]) / _K[1, 1], np.ones_like(uu)], axis=-1)
    depth = np.full((h, w), 1.2)
    L, W, t = _LID
    for off in (t, 0.0):            # the top face (t above the axis) and the underside
        c = n @ _AXIS_P + off
        den = rays @ n
        with np.errstate(divide="ignore", invalid="ignore"):
            z = c / den
        P = rays * z[..., None] - _AXIS_P
        inside = (z > 0) & (np.abs(P @ _AXIS_D) < W / 2) & (P @ u > 0) & (P @ u < L)
        depth = np.where(inside & (z < depth), z, depth)
    return depth


def _grasp_truth(k: int) -> np.ndarray:
    """The grasp point: 4 cm above the lid near its free edge, turning with it."""
    g0 = _AXIS_P + 0.17 * _U0 + (_LID[2] + 0.04) * _N0
    return _AXIS_P + rotation_about(_AXIS_D, _lid_angle(k)) @ (g0 - _AXIS_P)


class _Det:
    def __init__(self, box, p):
        self.box, self.grasp_point_camera, self.keypoints = np.asarray(box, float), p, None


def _part_demo(n: int = 50):
    depths = [_lid_depth(_lid_angle(k)) for k in range(n)]
    hands, boxes = [], []
    for k in range(n):
        g = _grasp_truth(k)
        uv = (_K @ g)[:2] / g[2]
        hands.append(_Det([uv[0] - 25, uv[1] - 25, uv[0] + 25, uv[1] + 25],
                          g + np.array([0.0, 0.014, 0.0]) * abs(_lid_angle(k))))   # the detector drifts as it turns
        boxes.append([40.0, 20.0, 300.0, 230.0])
    return depths, hands, boxes


def test_fit_hinge_recovers_the_axis_and_needs_a_turn():
    planes = {}
    for k in range(40):
        n = rotation_about(_AXIS_D, -np.radians(2.5 * k)) @ _N0
        c_top = n @ _AXIS_P + _LID[2]
        c = c_top if -c_top > 0 else n @ _AXIS_P      # the camera sees the top, then (turned past it) the underside
        planes[k] = PartPlane(n, float(c), 1000, True)
    assert not all(-p.offset > 0 for p in planes.values())  # both faces are seen
    hg = fit_hinge(planes, _AXIS_P, thickness_m=_LID[2])
    assert hg is not None
    assert abs(abs(hg.direction @ _AXIS_D) - 1.0) < 1e-6
    assert np.linalg.norm(np.cross(hg.point - _AXIS_P, _AXIS_D)) < 1e-3
    assert abs(hg.angles[39] - np.radians(97.5)) < 1e-3
    few = {k: p for k, p in planes.items() if k < 4}        # 7.5 degrees: no hinge
    assert fit_hinge(few, _AXIS_P, min_planes=3) is None


def test_lid_is_tracked_and_the_grasp_point_carried():
    depths, hands, boxes = _part_demo()
    hb = [h.box for h in hands]
    planes = track_part_planes(lambda k: depths[k], _K, list(range(5, 50)), hands[5].grasp_point_camera, hb, boxes)
    assert len(planes) >= 40
    assert not all(-p.offset > 0 for p in planes.values())      # the underside is seen once it turned past the view
    hg = fit_hinge(planes, hands[5].grasp_point_camera, _LID[2])
    assert hg is not None and np.linalg.norm(np.cross(hg.point - _AXIS_P, _AXIS_D)) < 0.01
    n0 = planes[min(planes)].normal
    a = np.arctan2(np.cross(n0, planes[45].normal) @ hg.direction, n0 @ planes[45].normal)
    assert abs(abs(a) - abs(_lid_angle(45))) < np.radians(2.0)
    assert grasp_kind(hb, boxes, 5) == "part"
    carried, why = follow_part(hands, lambda k: depths[k], _K, (5, 49), boxes, TrajectorySettings())
    assert why == "" and len(carried) >= 40
    errs = [np.linalg.norm(carried[k] - _grasp_truth(k)) for k in carried]
    drift = [np.linalg.norm(hands[k].grasp_point_camera - _grasp_truth(k)) for k in carried]
    assert max(errs) < 0.01 < max(drift)
    # through build_trajectory (identity extrinsics): the window's points are the carried ones
    traj = build_trajectory(hands, lambda k: depths[k], _K, np.eye(4), [[5, 49]], TrajectorySettings(), boxes)
    assert traj.followed_part == [[5, 49]]
    inside = [np.linalg.norm(traj.world[k] - _grasp_truth(k)) for k in range(12, 45)]
    assert max(inside) < 0.01
    off = build_trajectory(hands, lambda k: depths[k], _K, np.eye(4), [[5, 49]],
                           TrajectorySettings(follow_part=False), boxes)
    assert off.followed_part == [] and max(np.linalg.norm(off.world[k] - _grasp_truth(k)) for k in range(12, 45)) > 0.02


def test_enclosing_grasp_is_not_followed():
    depths, hands, _ = _part_demo(20)
    small = [[h.box[0] + 10, h.box[1] + 10, h.box[2] - 10, h.box[3] - 10] for h in hands]   # object inside the hand
    assert grasp_kind([h.box for h in hands], small, 5) == "enclosing"
    carried, why = follow_part(hands, lambda k: depths[k], _K, (5, 19), small, TrajectorySettings())
    assert carried == {} and why == "not a part grasp"
    assert grasp_kind([None] * 5, [None] * 5, 3) is None


def test_followed_part_is_memoised_per_bundle_and_inputs():
    depths, hands, boxes = _part_demo()

    class _Src:
        root = "/nonexistent/demo"
        calls = 0

        def depth(self, k):
            _Src.calls += 1
            return depths[k]

    src = _Src()
    st = TrajectorySettings()
    a = build_trajectory(hands, src.depth, _K, np.eye(4), [[5, 49]], st, boxes)
    n_first = _Src.calls
    b = build_trajectory(hands, src.depth, _K, np.eye(4), [[5, 49]], st, boxes)
    assert np.allclose(a.world, b.world, equal_nan=True) and b.followed_part == [[5, 49]]
    assert _Src.calls - n_first < n_first / 2          # the lid is not tracked again (lifting reads a few)
    moved = [[x + 1.0 for x in bx] for bx in boxes]     # other object boxes: tracked again
    build_trajectory(hands, src.depth, _K, np.eye(4), [[5, 49]], st, moved)
    assert _Src.calls - n_first > n_first / 2


# -- a hand hidden by the lid it opens ------------------------------------------------------------------

def test_a_hand_lost_while_moving_the_part_holds_it_until_the_part_rests():
    """The part scene with the hand lost from frame 75 (mid-motion, its box on the lid's): without the
    hidden hold the hand's rest before the grasp and its rest on the handle make the 'motion' and the
    window ends at 55; with it the lid box still opening until 85 makes the motion, and the unseen release
    comes ``hidden_release`` x the hold after the lid rests."""
    hb, ob, z, p, truth = _scene(enclosing=False)
    n = len(hb)
    hb = [None if k > 75 else b for k, b in enumerate(hb)]
    p = [None if k > 75 else q for k, q in enumerate(p)]
    z = [None if k > 75 else d for k, d in enumerate(z)]
    wins, sig, _ = contact_windows(hb, ob, ContactSettings(), z, FOCAL, hand_points_m=p)
    assert sig["refined_by"] == ["hidden"], (wins, sig["refined_by"])
    rest = max(k for k in range(1, n)                                 # the lid box stops changing (2 px)
               if np.max(np.abs(np.subtract(ob[k], ob[k - 1]))) > 2.0)
    assert 76 < rest < 86
    assert abs(wins[0][0] - truth[0]) <= 1
    assert wins[0][1] == rest + int(np.floor(0.29 * (rest - wins[0][0]) + 0.5)), (wins, rest)
    off, sig_off, _ = contact_windows(hb, ob, ContactSettings(hidden_frames=0), z, FOCAL, hand_points_m=p)
    assert sig_off["refined_by"] != ["hidden"] and (not off or off[0][1] < 76)


def test_a_hand_flying_over_the_object_gives_no_window():
    """The hand crosses the object's box at speed without slowing down (no rest, no anchors), its box
    shrinking on the way (it turns): the size alone would take that for fingers closing on the object."""
    n = 60
    hb, pts, ob = [], [], []
    for k in range(n):
        u = 40 + 10.0 * k                           # 10 px / frame, 12 mm / frame at 0.6 m
        h = 60 - 20 * float(_min_jerk(np.array((k - 26) / 5.0)))
        hb.append([u - h, 240 - h, u + h, 240 + h])
        pts.append([(u - 320) * Z / FOCAL, 0.0, Z])
        ob.append([250.0, 180.0, 390.0, 300.0])
    wins, sig, warn = contact_windows(hb, ob, ContactSettings(), [Z] * n, FOCAL, hand_points_m=pts)
    assert wins == [] and any("passes over the object" in w for w in warn), (wins, warn)


def test_rendered_demo_hand_hidden_behind_the_opened_lid():
    """box_open seed 107 (80 frames): the lid, opened past vertical towards the camera, hides the hand
    holding its handle for the last third of the contact. Before the hidden hold the window was missed
    (its 'motion' was the descent onto the handle, too short to keep)."""
    from conftest import synth_bundle_path

    from studio.io import open_bundle
    from studio.pipeline import extract

    b = open_bundle(synth_bundle_path("box_open", 107, 80))
    gt = b.ground_truth()
    lost = [k for k in range(gt["contact_windows"][0][0], gt["contact_windows"][0][1] + 1)
            if gt["hand_box"][k] is None or (gt["hand_box"][k][2] - gt["hand_box"][k][0]) < 20]
    assert len(lost) >= 8                           # the demo is the case under test: the hand hidden
    r = extract(b)
    ev = evaluate(r.to_json(), gt)
    assert ev["windows_found"] == ev["windows_true"] == 1 and ev["windows_missed"] == 0, ev
    errs = [abs(e) for e in ev["window_start_errors"] + ev["window_end_errors"]]
    assert max(errs) <= 3, (ev["window_start_errors"], ev["window_end_errors"])
    assert r.signals["refined_by"] == ["hidden"], r.signals["refined_by"]
    assert ev["trajectory_coverage"] > 0.9 and ev["trajectory_rms_m"] < 0.015, ev


def test_carried_point_kept_when_the_detector_drifts_in_depth_but_the_hand_box_agrees():
    """The detector's 3D point drifts 6 cm along the camera ray as the lid turns (its box stays on the
    hand): the carried point disagrees in 3D but projects into the hand's box, so it is kept; a box
    elsewhere (the tracked part is not the one in the hand) rejects it."""
    from studio.perception.trajectory import in_box_fraction

    depths, hands, boxes = _part_demo()
    for k, h in enumerate(hands):
        g = _grasp_truth(k)
        h.grasp_point_camera = g * (1.0 + 0.06 / np.linalg.norm(g) * abs(_lid_angle(k)) / np.radians(100.0) * 2)
    carried, why = follow_part(hands, lambda k: depths[k], _K, (5, 49), boxes, TrajectorySettings())
    assert why == "" and max(np.linalg.norm(carried[k] - _grasp_truth(k)) for k in carried) < 0.01
    assert in_box_fraction(carried, [h.box for h in hands], _K) > 0.95
    strict, why = follow_part(hands, lambda k: depths[k], _K, (5, 49), boxes, TrajectorySettings(part_min_in_box=1.0))
    assert strict == {} and "disagrees" in why
    for h in hands:
        h.box = h.box + np.array([120.0, 0.0, 120.0, 0.0])
    off, why = follow_part(hands, lambda k: depths[k], _K, (5, 49), boxes, TrajectorySettings())
    assert off == {} and "disagrees" in why
