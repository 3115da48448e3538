"""Retargeting: arcs and hinges, gripper orientation, the skill sequence, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from studio.planning.retarget import RetargetSettings, fit_arc, is_hinge_motion, retarget, rodrigues, top_down_rotation
from studio.transforms import make_T


def _lid_path(n=40, sweep=np.radians(105), r=0.2):
    """A handle turning about a hinge along -y at (0, 0, 0.85), starting in front (+x)."""
    a = np.linspace(0, sweep, n)
    return np.stack([r * np.cos(a), np.zeros(n), 0.85 + r * np.sin(a)], axis=1)


def _carry_path(n=40):
    t = np.linspace(0, 1, n)
    return np.stack([0.2 * t, 0.1 * t, 0.78 + 0.12 * np.sin(np.pi * t)], axis=1)


def test_fit_arc_recovers_a_circle():
    arc = fit_arc(_lid_path())
    assert arc.radius == pytest.approx(0.2, abs=1e-6)
    assert np.degrees(arc.sweep) == pytest.approx(105, abs=0.1)
    assert abs(abs(arc.axis[1]) - 1) < 1e-6 and np.allclose(arc.centre, [0, 0, 0.85], atol=1e-6)
    assert fit_arc(np.stack([np.linspace(0, 1, 10)] * 3, axis=1)) is None    # a straight line


def test_hinge_versus_carry():
    st = RetargetSettings()
    lid = _lid_path()
    carry = _carry_path()
    assert is_hinge_motion(fit_arc(lid), lid, st)
    assert not is_hinge_motion(fit_arc(carry), carry, st)
    a = np.linspace(0, np.radians(80), 30)       # a door: vertical axis, level path
    door = np.stack([0.3 * np.cos(a), 0.3 * np.sin(a), np.full(30, 0.9)], axis=1)
    assert is_hinge_motion(fit_arc(door), door, st)


def test_top_down_rotation_is_proper_and_points_down():
    R = top_down_rotation(np.array([1.0, 1.0, 0.3]))
    assert np.allclose(R.T @ R, np.eye(3)) and np.isclose(np.linalg.det(R), 1)
    assert np.allclose(R[:, 2], [0, 0, -1]) and abs(R[2, 1]) < 1e-12
    assert np.allclose(rodrigues(np.array([0, 0, 1.0]), np.pi / 2) @ [1, 0, 0], [0, 1, 0])


def _demo(path, s, n=120):
    traj = np.full((n, 3), np.nan)
    traj[s:s + len(path)] = path
    return traj


def test_skill_sequence_for_a_lid_turns_with_the_hinge():
    lid = _lid_path()
    plan = retarget(_demo(lid, 30), [[30, 69]], 30.0, 0.75, RetargetSettings(grasp_offset_m=[0, 0, 0]))
    kinds = [s.kind for s in plan.segments]
    assert kinds == ["free", "approach", "dwell", "follow", "dwell", "retreat"]
    follow = plan.segments[3]
    assert follow.note == "turn with the hinge"
    R0, R1 = follow.poses[0][:3, :3], follow.poses[-1][:3, :3]
    angle = np.degrees(np.arccos((np.trace(R0.T @ R1) - 1) / 2))
    assert angle == pytest.approx(105, abs=2)
    # the gripper closes across the handle bar (perpendicular to the hinge axis)
    assert abs(follow.poses[0][:3, 1] @ np.array([0, 1, 0])) < 1e-6
    pre, first = plan.segments[1].poses
    assert np.linalg.norm(pre[:3, 3] - first[:3, 3]) == pytest.approx(0.10)
    assert plan.segments[2].gripper[0] == 1 and plan.segments[4].gripper[0] == 0
    assert np.allclose(follow.times[-1], (69 - 30) / 30.0)


def test_carry_keeps_orientation_and_closes_across_the_narrow_side():
    carry = _carry_path()
    rng = np.random.default_rng(0)
    toy = np.column_stack([rng.normal(0, 0.05, 200), rng.normal(0, 0.015, 200), np.full(200, 0.8)])  # long along x
    plan = retarget(_demo(carry, 10), [[10, 49]], 30.0, 0.74, RetargetSettings(), object_points=toy)
    follow = plan.segments[3]
    assert follow.note == "follow the demonstration"
    assert np.allclose(follow.poses[0][:3, :3], follow.poses[-1][:3, :3])
    assert abs(follow.poses[0][:3, 1] @ [0, 1, 0]) > 0.99          # closing along y, the narrow side
    assert np.allclose(follow.poses[0][:3, 3], carry[0] + [0, 0, -0.02])


def test_bad_input_gives_warnings():
    assert retarget(np.zeros((10, 3)), [], 30.0, 0.75, RetargetSettings()).warnings[0].startswith("no contact window")
    plan = retarget(np.zeros((10, 3)), [[5, 20]], 30.0, 0.75, RetargetSettings())
    assert "outside" in plan.warnings[0] and not plan.segments
    plan = retarget(np.full((10, 3), np.nan), [[2, 5]], 30.0, 0.75, RetargetSettings())
    assert "no 3D grasp point" in plan.warnings[0]
    low = np.tile([0.0, 0.0, 0.70], (10, 1))          # through the table at 0.75
    plan = retarget(low, [[2, 7]], 30.0, 0.75, RetargetSettings())
    assert "below the table" in plan.warnings[0]
    assert plan.segments[3].poses[:, 2, 3].min() >= 0.75


def test_arc_axis_turns_the_first_point_onto_the_path():
    """The fitted axis is right-handed: turning the first point about it by the angles reproduces the path
    (the sign was random before, so the gripper turned against the lid)."""
    from studio.planning.retarget import fit_arc

    for path in (_lid_path(), _lid_path()[::-1] + 0.0):
        arc = fit_arc(path)
        for j in (5, 20, len(path) - 1):
            p = arc.centre + rodrigues(arc.axis, arc.angles[j]) @ (path[0] - arc.centre)
            assert np.allclose(p, path[j], atol=1e-6)


def test_lid_follow_turns_the_grasp_rigidly_about_the_hinge_and_withdraws_clear():
    lid = _lid_path()
    grasp = np.eye(4)
    grasp[:3, 3] = lid[0] + [0.01, 0.0, -0.03]              # the handle, below the hand's grasp point
    plan = retarget(_demo(lid, 30), [[30, 69]], 30.0, 0.75, RetargetSettings(), grasps=[grasp])
    follow = plan.segments[3]
    centre = np.array([0.0, 0.0, 0.85])
    r = np.linalg.norm(follow.poses[:, :3, 3] - centre, axis=1)
    assert np.allclose(r, np.linalg.norm(grasp[:3, 3] - centre), atol=1e-6)     # a circle through the handle
    # 'tangent' tilt: backwards out of the gripper is the handle's opening direction at the grasp
    t = np.cross([0, -1.0, 0], grasp[:3, 3] - centre)
    assert -follow.poses[0][:3, 2] @ (t / np.linalg.norm(t)) > 0.99
    assert plan.segments[1].gripper[0] == pytest.approx(RetargetSettings().handle_pre_close)
    ret = plan.segments[5].poses
    assert ret[-1][2, 3] > ret[0][2, 3] + 0.05                 # rises before going home
    assert plan.keep_out and plan.keep_out[0]["name"] == "opened lid"


def test_lid_window_with_reach_frames_and_a_late_start():
    lid = _lid_path()
    reach = np.linspace(lid[0] + [0.15, 0, 0.1], lid[0], 15)   # a straight reach before the contact
    path = np.vstack([reach, lid])
    plan = retarget(_demo(path, 20), [[20, 20 + len(path) - 1]], 30.0, 0.75, RetargetSettings(grasp_offset_m=[0, 0, 0]))
    follow = [s for s in plan.segments if s.kind == "follow"][0]
    assert follow.note == "turn with the hinge"
    assert any("spans frames" in w for w in plan.warnings)
    # a late window (starts 40 deg into the turn) with the handle found on the object: starts at the handle
    grasp = np.eye(4)
    grasp[:3, 3] = lid[0]
    for min_sweep, expected in ((0.0, 105 - RetargetSettings().hinge_start_slack_deg), (100.0, 100.0)):
        st = RetargetSettings(lid_min_sweep_deg=min_sweep)
        plan = retarget(_demo(lid[15:], 30), [[30, 30 + len(lid) - 16]], 30.0, 0.75, st, grasps=[grasp])
        follow = [s for s in plan.segments if s.kind == "follow"][0]
        assert np.allclose(follow.poses[0][:3, 3], lid[0], atol=1e-6)
        R0, R1 = follow.poses[0][:3, :3], follow.poses[-1][:3, :3]
        # the missing start (less the allowance for the hand's own offset), and at least lid_min_sweep_deg
        assert np.degrees(np.arccos((np.trace(R0.T @ R1) - 1) / 2)) == pytest.approx(expected, abs=3)
        assert any("starts" in w and "into the turn" in w for w in plan.warnings)


def test_lid_hinge_from_the_box_points():
    """A perceived arc with its centre 4 cm off: the hinge goes to the box's far top edge instead."""
    from studio.planning.retarget import fit_arc, refine_lid_arc

    lid = _lid_path()                                    # hinge at x = 0, z = 0.85, handle starting at x = 0.2
    rng = np.random.default_rng(1)
    box = np.column_stack([rng.uniform(-0.0, 0.22, 3000), rng.uniform(-0.08, 0.08, 3000), rng.uniform(0.75, 0.86, 3000)])
    arc = fit_arc(lid)
    arc.centre = arc.centre + [0.03, 0.0, -0.03]
    arc.rms = 0.006                                      # a perceived path: not a clean circle
    r = refine_lid_arc(arc, lid, lid[0], box, RetargetSettings(lid_thickness_m=0.0))
    assert abs(r.centre[0] - 0.0) < 0.01 and abs(r.centre[2] - 0.85) < 0.012 and abs(r.axis[2]) < 1e-9
    assert np.degrees(r.sweep) == pytest.approx(105, abs=3)


def test_memo_keeps_the_most_recently_used():
    from studio.memo import Memo

    m = Memo(2)
    m.put("a", 1)
    m.put("b", 2)
    assert m.get("a") == 1          # "a" is now the newest
    m.put("c", 3)                   # drops "b", the least recently used
    assert m.get("b") is None and m.get("a") == 1 and m.get("c") == 3 and len(m) == 2
    assert m.get("missing", "default") == "default"


def test_every_memo_can_be_emptied():
    """A benchmark that times recomputed stages empties every memo first (studio.memo.clear_all)."""
    from studio.memo import Memo, clear_all
    from studio.perception import trajectory

    m = Memo(4)
    m.put("a", 1)
    trajectory._PART_MEMO.put("x", ({}, None))
    clear_all()
    assert len(m) == 0 and m.get("a") is None and trajectory._PART_MEMO.get("x") is None


def test_tongs_tool_centre_point_gets_no_hand_offset_and_the_fingers_stay_off_the_table():
    """Tongs seed 3: a 4.8 cm cube held at its centre (2.4 cm up) planned 2 cm lower by the hand's grasp
    offset put the finger tips into the table. The tongs' tool-centre point is between the pads already."""
    table = 0.725
    n = 40
    path = np.column_stack([np.linspace(0.0, -0.2, n), np.zeros(n), np.full(n, table + 0.024)])
    R = np.array([[0, 0, -1], [0, 1, 0], [1, 0, 0]], float)      # tongs pointing down (approach = -x_tcp)
    tcp = [make_T(R, p) for p in path]
    ee = retarget(path, [[0, n - 1]], 30.0, table, RetargetSettings(), tcp_poses=tcp)
    follow = next(s for s in ee.segments if s.kind == "follow")
    idx = list(range(0, n, 2)) + [n - 1]                            # follow_decimate 2, the last frame kept
    np.testing.assert_allclose(follow.poses[:, :3, 3], path[idx], atol=1e-9)
    assert follow.poses[0, 2, 3] == pytest.approx(table + 0.024)
    # a hand's grasp point as low is offset, then kept 15 mm above the table (the tips 1 cm below the centre)
    ee = retarget(path, [[0, n - 1]], 30.0, table, RetargetSettings())
    follow = next(s for s in ee.segments if s.kind == "follow")
    assert follow.poses[:, 2, 3].min() == pytest.approx(table + 0.015)
    assert any("below the table top" in w for w in ee.warnings)


def test_a_handle_near_its_hinge_is_a_lid_by_the_boxs_geometry_and_a_carry_is_not():
    """A handle 9 cm from the hinge of an 8 cm high box, the hand 3.5 cm above the bar: opened 108 deg the
    hand ends lower than it started, so the rise test misses the lid; the fitted centre on the box's top
    far edge says it is one. A carry over the same box's points is not."""
    from studio.planning.retarget import is_hinge_motion, lid_by_geometry
    from benchmarks.scripted import lid_demo

    H = 0.75
    d = lid_demo((0.16, 0.12, 0.08), make_T(np.eye(3), [0.0, -0.05, H]), H, handle_in_lid_x=0.088)
    s, e = d["windows"][0]
    path = d["trajectory"][s:e + 1]
    rs = RetargetSettings()
    arc = fit_arc(path)
    assert not is_hinge_motion(arc, path, rs) and path[-1, 2] < path[0, 2]
    assert lid_by_geometry(arc, path, d["object_points"], rs)
    ee = retarget(d["trajectory"], d["windows"], 30.0, H, rs, object_points=d["object_points"],
                  grasps=[d["grasp"]])
    assert ee.arcs[0] is not None and any(sg.note == "turn with the hinge" for sg in ee.segments)
    np.testing.assert_allclose(ee.arcs[0].centre[[0, 2]], [-0.08, H + 0.08], atol=0.012)   # the box's -x top edge
    # the opened lid's keep-out box reaches the lid's far edge, not just the handle
    lid = ee.keep_out[0]
    assert lid["size"][0] >= 0.16
    # a carry lifted over the same points: not a lid
    carry = _carry_path() + [0.0, -0.05, H + 0.05 - 0.78]
    assert not lid_by_geometry(fit_arc(carry), carry, d["object_points"], rs)
    assert not lid_by_geometry(arc, path, None, rs)
