"""Grasp proposals: cloud fusion, plane removal, clustering, candidates on synthetic bundles, bad input, snap."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from studio.grasps import GraspError, GraspResult, GraspSettings, GripperGeometry, propose_grasps, snap
from benchmarks.grasps import grasp_errors, valid_grasp_reference
from studio.grasps.candidates import GraspCandidate, estimate_normals
from studio.grasps.cloud import box_overlap_fraction, fusion_frames, voxel_downsample
from studio.grasps.segment import euclidean_clusters, remove_planes, segment_object
from studio.io import open_bundle
from studio.transforms import apply, invert, is_rigid, look_at, make_T, project, rot_z

SETTINGS = GraspSettings(pixel_step=1)     # the test bundles are 320 x 240


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    from studio.synth import generate

    root = tmp_path_factory.mktemp("grasp_bundles")
    return {task: open_bundle(generate(task, root / task, seed=104, frames=60, width=320, height=240))
            for task in ("pick_place", "box_open")}


def _inputs(bundle):
    gt = bundle.ground_truth()
    cf = gt["contact_windows"][0][0]
    return gt, gt["object_box"], gt["hand_box"], cf, np.asarray(gt["grasp_point_world"][cf])


# -- pure pieces ---------------------------------------------------------------------------------

def test_voxel_downsample_and_clusters():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 0.05, (500, 3))
    b = rng.uniform(0, 0.05, (300, 3)) + [0.3, 0, 0]
    pts, counts = voxel_downsample(np.concatenate([a, b]), 0.01)
    assert counts.sum() == 800 and len(pts) <= 2 * 125
    labels, k = euclidean_clusters(pts, 0.02)
    assert k == 2 and set(labels) == {0, 1}
    assert np.all(pts[labels == 0][:, 0] < 0.1)          # the larger cluster gets label 0


def test_fusion_frames_skip_the_hand():
    obj = [[10, 10, 50, 50]] * 20
    hand = [None] * 5 + [[40, 40, 90, 90]] * 15           # over the object from frame 5 on
    frames, warnings = fusion_frames(obj, hand, contact_frame=12, n=4)
    assert frames == [0, 1, 2, 3] and not warnings
    frames, warnings = fusion_frames(obj, [[0, 0, 100, 100]] * 20, contact_frame=12, n=4)
    assert len(frames) == 1 and warnings and "overlaps" in warnings[0]
    assert box_overlap_fraction([0, 0, 10, 10], [5, 0, 20, 10]) == pytest.approx(0.5)


def _synthetic_scene(rng):
    """Table z = 0.75 (40 x 40 cm), a 10 x 8 x 6 cm box on it, a wall at y = 0.3 behind; 5 mm spacing."""
    g = np.arange(-0.2, 0.2, 0.005)
    tx, ty = np.meshgrid(g, g)
    table = np.stack([tx.ravel(), ty.ravel(), np.full(tx.size, 0.75)], 1)
    table = table[~((np.abs(table[:, 0]) < 0.05) & (np.abs(table[:, 1]) < 0.04))]
    bx, by = np.meshgrid(np.arange(-0.05, 0.05, 0.005), np.arange(-0.04, 0.04, 0.005))
    top = np.stack([bx.ravel(), by.ravel(), np.full(bx.size, 0.81)], 1)
    fx, fz = np.meshgrid(np.arange(-0.05, 0.05, 0.005), np.arange(0.765, 0.81, 0.005))
    front = np.stack([fx.ravel(), np.full(fx.size, -0.04), fz.ravel()], 1)
    box = np.concatenate([top, front])
    wx, wz = np.meshgrid(g, np.arange(0.75, 1.0, 0.005))
    wall = np.stack([wx.ravel(), np.full(wx.size, 0.3), wz.ravel()], 1)
    pts = np.concatenate([table, box, wall]) + rng.normal(0, 0.001, (len(table) + len(box) + len(wall), 3))
    kind = np.r_[np.zeros(len(table)), np.ones(len(box)), np.full(len(wall), 2)]
    return pts, kind


def test_plane_removal_keeps_the_object():
    rng = np.random.default_rng(1)
    pts, kind = _synthetic_scene(rng)
    cam = np.array([0.0, -0.6, 1.2])
    keep, planes, table = remove_planes(pts, cam, None)
    assert table is not None and table.height == pytest.approx(0.75, abs=0.003)
    assert keep[kind == 1].mean() > 0.9                      # the box stays
    assert keep[kind == 0].mean() < 0.02                     # the table goes
    assert keep[kind == 2].mean() < 0.05                     # the wall behind goes
    assert any(p.kind == "vertical" and p.removed and "wall" in p.why for p in planes)
    # a crop that is mostly one big vertical face: the face is the object, kept
    face = pts[kind == 1]
    face = face[np.abs(face[:, 1] + 0.04) < 0.003]
    near = pts[(kind == 0) & (np.abs(pts[:, 0]) < 0.05) & (pts[:, 1] < -0.04) & (pts[:, 1] > -0.08)]
    keep2, planes2, table2 = remove_planes(np.concatenate([face, near]), cam, None)
    assert len(face) > len(near) and table2 is not None and table2.height == pytest.approx(0.75, abs=0.003)
    assert keep2[:len(face)].mean() > 0.9 and not keep2[len(face):].any()
    # segmentation: the object's cluster is the box, with its size
    pix = np.zeros((len(pts), 2))
    seg = segment_object(pts, pix, [-1, -1, 1, 1], cam, table)
    assert seg.cluster is not None
    assert np.allclose(np.sort(seg.cluster.extents)[::-1][:2], [0.1, 0.08], atol=0.02)
    assert abs(seg.cluster.centroid[2] - 0.79) < 0.02


def _solid_box_cloud(L=0.2, W=0.15, H=0.1, step=0.005):
    """The faces of a box standing on a table z = 0.75 that a camera in front, right and above sees (top,
    front -y, right +x), and the table."""
    out = []
    x, y = np.meshgrid(np.arange(-L / 2, L / 2 + 1e-9, step), np.arange(-W / 2, W / 2 + 1e-9, step))
    out.append(np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.75 + H)], 1))
    x, z = np.meshgrid(np.arange(-L / 2, L / 2 + 1e-9, step), np.arange(0.75, 0.75 + H, step))
    out.append(np.stack([x.ravel(), np.full(x.size, -W / 2), z.ravel()], 1))
    y, z = np.meshgrid(np.arange(-W / 2, W / 2 + 1e-9, step), np.arange(0.75, 0.75 + H, step))
    out.append(np.stack([np.full(y.size, L / 2), y.ravel(), z.ravel()], 1))
    g = np.arange(-0.25, 0.25, step)
    x, y = np.meshgrid(g, g)
    t = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.75)], 1)
    out.append(t[~((np.abs(t[:, 0]) <= L / 2) & (np.abs(t[:, 1]) <= W / 2))])
    return np.concatenate(out)


def test_a_box_wider_than_the_gripper_is_not_grasped_across():
    from studio.grasps import propose_from_cloud

    pts = _solid_box_cloud()
    cam = np.array([0.1, -0.6, 1.3])
    T_wc = look_at(cam, np.array([0.0, 0.0, 0.8]))
    K = np.array([[500.0, 0, 320], [0, 500.0, 240], [0, 0, 1]])
    pix = project(K, apply(invert(T_wc), pts))
    box = [*pix[:, 0:1].min(0), *pix[:, 1:2].min(0), *pix[:, 0:1].max(0), *pix[:, 1:2].max(0)]
    box = [box[0], box[1], box[2], box[3]]
    res = propose_from_cloud(pts, pix, box, cam, None, None, GripperGeometry.panda(), GraspSettings(), 10, K, T_wc)
    assert res.cluster is not None and res.table is not None
    # nothing across the box's body (only its edges fit in 8 cm, where one side is unseen)
    for c in res.candidates:
        assert c.width <= 0.08
        assert abs(c.position[0]) > 0.07 or abs(c.position[1]) > 0.05, c.position
    # a gripper that opens wide enough grasps it across its 10 cm height or 15 cm width
    wide = GripperGeometry(0.2, 0.02, 0.06, palm_length_m=0.3)
    res = propose_from_cloud(pts, pix, box, cam, None, None, wide, GraspSettings(), 10, K, T_wc)
    assert any(0.09 < c.width <= 0.2 for c in res.candidates), [c.width for c in res.candidates]


def test_contact_point_is_lowered_onto_the_objects_top():
    from studio.grasps.candidates import drop_onto_top

    g = np.arange(-0.03, 0.03, 0.005)
    x, y = np.meshgrid(g, g)
    top = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.80)], 1)           # a flat top at 0.80 m
    assert np.allclose(drop_onto_top(np.array([0.0, 0.0, 0.85]), top), [0.0, 0.0, 0.80])   # palm point above
    assert np.allclose(drop_onto_top(np.array([0.0, 0.0, 0.78]), top), [0.0, 0.0, 0.78])   # inside: as it is
    assert np.allclose(drop_onto_top(np.array([0.2, 0.0, 0.85]), top), [0.2, 0.0, 0.85])   # beside: as it is


def test_geometric_reference_accepts_a_deeper_grasp_of_the_same_section():
    T_obj = make_T(np.eye(3), [0.0, 0.0, 0.75])
    ref = {"kind": "cube", "lo": np.array([0.0, 0.0, 0.025]), "hi": np.array([0.0, 0.0, 0.025]),
           "T_world_object": T_obj}
    down = np.diag([1.0, -1.0, -1.0])                                           # approach straight down
    deep = make_T(down, [0.0, 0.0, 0.775 - 0.012])
    assert grasp_errors(deep, ref)[0] < 1e-3                                   # 12 mm deeper: the same hold
    assert grasp_errors(deep, ref, depth_tolerance_m=0.0)[0] == pytest.approx(0.012, abs=1e-6)
    assert grasp_errors(make_T(down, [0.0, 0.0, 0.775 + 0.012]), ref)[0] == pytest.approx(0.012, abs=1e-6)


def test_normals_face_the_camera():
    g = np.arange(0, 0.05, 0.005)
    x, y = np.meshgrid(g, g)
    pts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    n = estimate_normals(pts, 8, np.array([0.0, 0.0, 1.0]))
    assert np.allclose(n, [0, 0, 1], atol=1e-6)


def test_gripper_and_settings_models():
    assert GripperGeometry.panda().max_opening_m == 0.08 and GripperGeometry.panda().finger_depth_m == 0.045
    ur = GripperGeometry.ur()
    assert (ur.max_opening_m, ur.finger_width_m, ur.finger_depth_m) == (0.085, 0.02, 0.04)
    g = GripperGeometry(0.1, 0.03, 0.05)
    g.max_opening_m = 0.12                                    # editable, validated
    with pytest.raises(ValidationError):
        g.max_opening_m = -1.0
    with pytest.raises(ValidationError):
        GraspSettings(unknown=1)
    with pytest.raises(ValidationError):
        GraspSettings(n_samples=1)
    assert GraspSettings(preferred_axis="camera").preferred_axis == "camera"
    with pytest.raises(GraspError):
        GripperGeometry.for_robot("kuka")


# -- on synthetic demonstrations -------------------------------------------------------------------

def test_toy_grasp_closes_across_the_narrow_side(bundles):
    b = bundles["pick_place"]
    gt, ob, hb, cf, cp = _inputs(b)
    res = propose_grasps(b, ob, hb, cf, cp, GripperGeometry.panda(), SETTINGS)
    assert isinstance(res, GraspResult) and res.candidates, res.warnings
    best = res.candidates[0]
    assert is_rigid(best.T_world_grasp)
    ref = valid_grasp_reference(gt)
    dist, err = grasp_errors(best.T_world_grasp, ref)
    assert dist <= 0.015, dist                                 # on the body's top/centre region
    assert err <= 25.0, err                                    # closing along the toy's y (narrow side)
    assert best.approach_dir[2] < -0.5                         # from above (preferred top-down)
    assert all(c.width <= 0.08 for c in res.candidates)
    scores = [c.score for c in res.candidates]
    assert scores == sorted(scores, reverse=True)
    assert {"antipodal", "contact", "axis"} <= set(best.parts)
    assert res.cluster is not None and res.cluster.n_points > 50
    assert res.to_json()["candidates"][0]["width"] == pytest.approx(best.width, abs=1e-4)
    # preferring the camera-object axis (RoboCup@Home) turns the approach towards the camera's view
    cam_axis = res.cluster.centroid - b.meta.T_world_camera[:3, 3]
    cam_axis /= np.linalg.norm(cam_axis)
    res_cam = propose_grasps(b, ob, hb, cf, cp, GripperGeometry.panda(), SETTINGS.model_copy(
        update={"preferred_axis": "camera", "weight_axis": 2.0}))
    assert res_cam.candidates and res_cam.candidates[0].approach_dir @ cam_axis >= best.approach_dir @ cam_axis


def test_box_grasp_across_the_handle_bar(bundles):
    b = bundles["box_open"]
    gt, ob, hb, cf, cp = _inputs(b)
    res = propose_grasps(b, ob, hb, cf, cp, GripperGeometry.panda(), SETTINGS)
    assert res.candidates, res.warnings
    best = res.candidates[0]
    ref = valid_grasp_reference(gt)
    dist, err = grasp_errors(best.T_world_grasp, ref)
    assert dist <= 0.012, dist                                  # on the bar's axis
    assert err <= 25.0, err                                     # closing square to the bar (hinge axis)
    assert best.width < 0.04                                    # across the bar, not the box
    assert all(c.width <= 0.08 for c in res.candidates)


def test_bad_input_gives_warnings_not_crashes(bundles):
    b = bundles["pick_place"]
    gt, ob, hb, cf, cp = _inputs(b)
    n = len(b)
    # a box outside the image: no depth readings
    res = propose_grasps(b, [[1000, 1000, 1100, 1100]] * n, hb, cf, cp, None, SETTINGS)
    assert not res.candidates and res.warnings and "no depth readings" in res.warnings[-1]
    # a box on empty table (bottom-left corner)
    res = propose_grasps(b, [[4, 200, 60, 236]] * n, [None] * n, cf, cp, None, SETTINGS)
    assert not res.candidates and any("only the table" in w for w in res.warnings), res.warnings
    # an object wider than the gripper opens (the toy's ears are 1.4 cm thick)
    small = GripperGeometry(0.01, 0.01, 0.03)
    res = propose_grasps(b, ob, hb, cf, cp, small, SETTINGS)
    assert not res.candidates and any("wider than the gripper opens" in w for w in res.warnings), res.warnings
    # programmer mistakes raise
    with pytest.raises(GraspError):
        propose_grasps(b, ob[:-1], hb, cf, cp)
    with pytest.raises(GraspError):
        propose_grasps(b, ob, hb, n + 5, cp)
    with pytest.raises(GraspError):
        propose_grasps(b, ob, hb, cf, [1.0, 2.0])


def test_snap_moves_an_edit_to_the_nearest_candidate():
    def cand(p, yaw):
        R = rot_z(yaw) @ np.diag([1.0, -1.0, -1.0])           # pointing down
        return GraspCandidate(make_T(R, p), 0.03, 0.5, {}, "top_down")

    cands = [cand([0.0, 0.0, 0.8], 0.0), cand([0.1, 0.0, 0.8], 0.0), cand([0.0, 0.0, 0.8], np.pi / 2)]
    edit = cands[1].T_world_grasp.copy()
    edit[:3, 3] += [0.01, 0.005, 0.0]
    edit[:3, :3] = rot_z(0.15) @ edit[:3, :3]
    assert snap(edit, cands) is cands[1]
    # a half turn about the approach is the same grasp: snapped, returned turned like the edit
    flipped = cands[0].T_world_grasp.copy()
    flipped[:3, :3] = flipped[:3, :3] @ np.diag([-1.0, -1.0, 1.0])
    s = snap(flipped, cands)
    assert np.allclose(s.position, cands[0].position) and np.allclose(s.T_world_grasp[:3, :3], flipped[:3, :3])
    assert snap(edit, []) is None
    assert snap(edit, cands, max_distance_m=0.001) is None
    with pytest.raises(GraspError):
        snap(np.eye(3), cands)


# -- MuJoCo check of grasps on the true object --------------------------------------------------------

def test_sim_check_lifts_the_toy_with_the_proposal_and_fails_bad_grasps(bundles):
    from benchmarks.grasps import sim_check_seed
    from studio.grasps.simcheck import GraspSim

    b = bundles["pick_place"]
    gt, ob, hb, cf, cp = _inputs(b)
    res = propose_grasps(b, ob, hb, cf, cp, GripperGeometry.panda(), SETTINGS)
    best = res.candidates[0]
    assert any(np.allclose(c.T_world_grasp, best.T_world_grasp) for c in res.near(best.T_world_grasp))
    sim = GraspSim(gt, GripperGeometry.panda())
    good = sim.run(best.T_world_grasp)
    assert good.success and good.cause == "ok", good.detail
    assert good.min_hold_lift_m >= 0.05 and good.approach_shift_m < 0.02
    assert 0.03 < good.closed_width_m < 0.08                     # closed on the toy, not on air
    T_obj = np.asarray(gt["T_world_object"][0])
    # 5 cm beside the toy (the near finger 5 cm past its side, legs included): the fingers close on nothing
    off = best.T_world_grasp.copy()
    side = np.sign(best.closing_dir @ (best.position - T_obj[:3, 3])) or 1.0
    off[:3, 3] = T_obj[:3, 3] + [0, 0, best.position[2] - T_obj[2, 3]]
    g = GripperGeometry.panda()
    reach = 0.034 * gt["scene"]["object"]["scale"] + 0.05 + g.max_opening_m / 2 + g.finger_thickness_m
    off[:3, 3] += side * best.closing_dir * reach
    r = sim.run(off)
    assert not r.success and r.cause == "missed", r.detail
    # closing across the toy's length (about 14 cm, the gripper opens 8): the fingers land on the toy
    across = best.T_world_grasp.copy()
    across[:3, :3] = across[:3, :3] @ rot_z(np.pi / 2)
    r = sim.run(across)
    assert not r.success and r.cause in ("collision", "knocked", "blocked", "pregrasp_collision"), r.detail
    assert r.closed_width_m <= 0.0805
    # the same grasp a little too high (only the toy's top between the pad tips) does not hold it
    high = best.T_world_grasp.copy()
    high[2, 3] = T_obj[2, 3] + 2 * 0.031 * gt["scene"]["object"]["scale"] + 0.002
    assert not sim.run(high).success
    chk = sim_check_seed(res, gt, GripperGeometry.panda())
    assert chk["chosen_ok"] and chk["within_ok"] and chk["n_tried"] == 1


def test_sim_check_opens_the_lid_by_the_handle(bundles):
    from studio.grasps.simcheck import GraspSim, SimCheckError, simulate_grasp

    b = bundles["box_open"]
    gt, ob, hb, cf, cp = _inputs(b)
    res = propose_grasps(b, ob, hb, cf, cp, GripperGeometry.panda(), SETTINGS)
    best = res.candidates[0]
    sim = GraspSim(gt)
    r = sim.run(best.T_world_grasp)
    assert r.success and r.lid_deg >= 20.0 and r.extra["box_moved_m"] < 0.02, r.detail
    # 6 cm towards the hinge from the handle, over the flat lid: nothing to hold, the lid stays shut
    T_box = np.asarray(gt["T_world_object"][0])
    off = best.T_world_grasp.copy()
    off[:3, 3] -= 0.06 * T_box[:3, 0]
    r = sim.run(off)
    assert not r.success and (r.lid_deg is None or r.lid_deg < 20.0), r.detail
    with pytest.raises(SimCheckError):
        simulate_grasp({"task": "pick_place"}, best.T_world_grasp)
    with pytest.raises(SimCheckError):
        simulate_grasp({**gt, "task": "juggling"}, best.T_world_grasp)



def test_a_mug_is_grasped_across_its_body_not_at_its_rim():
    """Wide test demo 2002 (a 6.5 cm mug held by its side, so the demonstrated contact is at the wall): the
    best-ranked proposal closes along a chord near the wall (its closing line ~3 cm from the mug's axis), which
    slips in MuJoCo (tests/test_grasp_choice.py); the plan's choice (:func:`studio.grasps.choice.across_body`)
    takes a proposal whose closing line passes within 1.5 cm of the axis. Needs the wide demo rendered by
    ``studio bench perception --wide``."""
    from benchmarks.robot import truth_extraction
    from benchmarks.wide import bundle_path
    from studio.grasps import propose_grasps
    from studio.grasps.choice import across_body, line_distance
    from studio.io import open_bundle

    p = bundle_path("pick_place", 2002)
    if not (p / "ground_truth.json").is_file():
        pytest.skip(f"{p} is not rendered (studio bench perception --wide renders it)")
    b = open_bundle(p)
    ext = truth_extraction(b)
    s, _ = ext.contact_windows[0]
    axis = np.asarray(b.ground_truth()["T_world_object"][0], float)[:2, 3]
    res = propose_grasps(b, ext.object_boxes, ext.hand_boxes, s, ext.trajectory_world[s], GripperGeometry.panda(),
                         top=5)
    assert line_distance(res.candidates[0].T_world_grasp, axis) > 0.02          # the cause: a chord at the wall
    k, why = across_body(res.candidates, res.cluster.points, GripperGeometry.panda().max_opening_m)
    assert k > 0 and "across its body" in why
    assert line_distance(res.candidates[k].T_world_grasp, axis) < 0.015
