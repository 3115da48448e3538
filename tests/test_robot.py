"""The robot side of planning: models, IK, collisions, OMPL planning, timing, validity, sequences."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from studio.robot import RobotError, default_T_world_robot, load_robot
from benchmarks.planning import demo_segments, top_down
from studio.robot.collision import make_checker
from studio.robot.ik import fk_world, solve_path, solve_pose
from studio.robot.planning import motion_step, motion_valid, plan_free
from studio.robot.sequence import plan_sequence
from studio.robot.timing import resample, time_parameterize, time_parameterize_full
from studio.transforms import make_T
from studio.robot.validity import check_path
from studio.transforms import is_rigid

H = 0.75  # table height (m)


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda", T_world_robot=default_T_world_robot(H))


@pytest.fixture(scope="module")
def table(panda):
    return make_checker(panda, [], table_height=H)


# ----------------------------------------------------------------------------------------------- models

def test_load_panda(panda):
    m = panda
    assert m.arm_joints == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert m.ee_frame == "panda_hand_tcp" and m.base_frame == "panda_link0"
    assert m.urdf_path.is_file() and "package://" not in m.urdf_path.read_text()
    assert (m.urdf_path.parent / "collisions.json").is_file()
    np.testing.assert_allclose(m.v_max, [2.175] * 4 + [2.61] * 3)
    np.testing.assert_allclose(m.a_max, [15, 7.5, 10, 12.5, 15, 20, 20])
    assert m.q_min[3] == pytest.approx(-3.0718) and m.q_max[5] == pytest.approx(3.7525)
    assert m.gripper.max_opening_m == pytest.approx(0.08)
    assert m.gripper.joints == ("panda_finger_joint1", "panda_finger_joint2")
    assert m.gripper.positions(0.04) == pytest.approx((0.02, 0.02))
    assert ("panda_link0", "panda_link1") in m.srdf_disabled_pairs
    assert np.all(m.q_home >= m.q_min) and np.all(m.q_home <= m.q_max)


def test_load_ur5():
    m = load_robot("ur5")
    assert len(m.arm_joints) == 6 and m.ee_frame == "ur5_tcp" and m.base_frame == "base_link"
    assert m.gripper.joints == ("ur5_finger_joint1", "ur5_finger_joint2")
    np.testing.assert_allclose(m.v_max, 3.14)
    np.testing.assert_allclose(m.a_max, 8.0)
    T = fk_world(m, m.q_home)
    assert T[2, 2] == pytest.approx(-1.0, abs=1e-3)  # the home pose points the gripper down
    assert make_checker(m, [], table_height=H).is_valid(m.q_home)


def test_default_base_on_the_table_edge():
    T = default_T_world_robot(0.8)
    assert is_rigid(T)
    assert T[2, 3] == pytest.approx(0.8) and T[1, 3] > 0.3
    assert T[:3, 0] @ np.array([0, -1.0, 0]) == pytest.approx(1.0)  # facing -y, across the workspace


def test_load_errors(tmp_path, panda):
    with pytest.raises(RobotError, match="unknown robot 'kuka'"):
        load_robot("kuka")
    with pytest.raises(RobotError, match="does not exist"):
        load_robot(str(tmp_path / "nope.urdf"), ee_frame="x")
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot name='x'><link name='a'/><joint")
    with pytest.raises(RobotError, match="does not parse"):
        load_robot(str(bad), ee_frame="a")
    with pytest.raises(RobotError, match="end-effector frame is required"):
        load_robot(str(panda.urdf_path))
    with pytest.raises(RobotError, match="'panda_tcp' does not exist.*panda_hand_tcp"):
        load_robot("panda", ee_frame="panda_tcp")
    nomesh = tmp_path / "nomesh.urdf"
    nomesh.write_text(panda.urdf_text.replace(str(panda.urdf_path.parent.parent), "/missing").replace(
        "meshes/collision/link1.stl", "meshes/collision/none.stl"))
    with pytest.raises(RobotError, match="mesh file"):
        load_robot(str(nomesh), ee_frame="panda_hand_tcp")


def test_load_any_urdf(panda):
    m = load_robot(str(panda.urdf_path), ee_frame="panda_hand")
    assert m.arm_joints == panda.arm_joints and m.gripper.joints == ()
    assert set(m.fixed_joints) == {"panda_finger_joint1", "panda_finger_joint2"}
    assert solve_pose(m, top_down([0.05, 0.0, H + 0.2])).reached


# ----------------------------------------------------------------------------------------------------- IK

def test_ik_reaches_top_down_targets_over_the_workspace(panda):
    # the demonstrations' contact points: x -0.33..0.17, y -0.23..0.17 m over the 60 benchmark bundles
    # (20 cm in front of the base, 20 cm up, top-down, is out: joint 4 at its limit)
    for x in np.linspace(-0.25, 0.35, 4):
        for y in np.linspace(-0.2, 0.17, 3):
            for z in (0.03, 0.2):
                r = solve_pose(panda, top_down([x, y, H + z], 0.3))
                assert r.reached, (x, y, z, r.pos_err_m)
                T = fk_world(panda, r.q)
                assert np.linalg.norm(T[:3, 3] - [x, y, H + z]) < 0.002


def test_ik_reports_far_targets_unreachable(panda):
    r = solve_pose(panda, top_down([0.05, -1.5, H + 0.1]), restarts=2)
    assert not r.reached and r.pos_err_m > 0.3


def test_ik_path_is_continuous(panda):
    follow = demo_segments(panda, H)[3].poses
    ik = solve_path(panda, follow, panda.q_home)
    assert ik.ok and ik.q.shape == (200, 7)
    assert np.max(np.abs(np.diff(ik.q, axis=0))) < 0.2
    assert np.all(ik.pos_err_m < 0.002) and np.all(ik.limit_margin_rad >= 0)


def test_ur5_ik():
    m = load_robot("ur5", T_world_robot=default_T_world_robot(H))
    for p in ([0.0, 0.0, H + 0.05], [0.3, -0.15, H + 0.1], [-0.2, 0.15, H + 0.2]):
        assert solve_pose(m, top_down(p)).reached, p


# ---------------------------------------------------------------------------------------------- collision

def test_collision_table_and_self(panda, table):
    assert table.is_valid(panda.q_home) and not table.static_contacts
    below = solve_pose(panda, top_down([0.05, 0.0, H - 0.03]))
    assert below.reached and not table.is_valid(below.q)
    assert any(c.b == "table" and "finger" in c.a for c in table.contacts(below.q))
    q = panda.q_home.copy()
    q[1], q[3], q[5] = 1.2, -3.0, 3.7  # the forearm folded onto the base
    cs = table.contacts(q)
    assert not table.is_valid(q) and any(c.self_collision for c in cs)
    assert not table.is_valid(panda.q_max + 0.1)  # outside the joint limits


def test_collision_boxes_and_points(panda):
    q = solve_pose(panda, top_down([0.05, 0.0, H + 0.05])).q
    box = {"center": [0.05, 0.0, H + 0.05], "size": [0.1, 0.1, 0.1], "R": np.eye(3).tolist(), "name": "crate"}
    assert any(c.b == "crate" for c in make_checker(panda, [box]).contacts(q))
    g = np.mgrid[-0.1:0.2:0.005, -0.1:0.1:0.005].reshape(2, -1).T
    cloud = np.c_[g, np.full(len(g), H + 0.04)]
    assert not make_checker(panda, [], points=cloud).is_valid(q)      # octree (many points)
    few = np.c_[np.mgrid[0.0:0.1:0.02, -0.04:0.05:0.02].reshape(2, -1).T, np.full(25, H + 0.04)]
    assert not make_checker(panda, [], points=few, point_radius=0.01).is_valid(q)  # spheres (few points)
    assert make_checker(panda, [], points=cloud + [0, 0, -0.2]).is_valid(q)
    with pytest.raises(RobotError, match="center"):
        make_checker(panda, [{"size": [1, 1, 1]}])


# ---------------------------------------------------------------------------------------------- planning

def test_plan_around_a_box(panda):
    qa = solve_pose(panda, top_down([-0.15, 0.0, H + 0.05])).q
    qb = solve_pose(panda, top_down([0.25, 0.0, H + 0.05]), qa).q
    box = {"center": [0.05, 0.0, H + 0.1], "size": [0.15, 0.15, 0.2], "name": "box"}
    chk = make_checker(panda, [box], table_height=H)
    assert chk.is_valid(qa) and chk.is_valid(qb)
    step = motion_step(panda)
    assert not motion_valid(chk, qa, qb, step)  # the straight line is blocked
    r = plan_free(panda, qa, qb, checker=chk, planner="RRTConnect", timeout_s=3.0)
    assert r.ok, r.message
    np.testing.assert_allclose(r.path[0], qa)
    np.testing.assert_allclose(r.path[-1], qb)
    for a, b in zip(r.path[:-1], r.path[1:]):  # every state at a quarter of the planner's resolution
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / (step / 4))))
        assert all(chk.is_valid(a + (b - a) * f) for f in np.linspace(0, 1, n + 1))
    # the time-parameterised path stays collision-free too
    t, q = time_parameterize(r.path, panda.v_max, panda.a_max)
    assert all(chk.is_valid(x) for x in q)


def test_plan_free_reports_blocked_goal_and_bad_planner(panda):
    box = {"center": [0.05, 0.0, H + 0.05], "size": [0.1, 0.1, 0.1], "name": "box"}
    qg = solve_pose(panda, top_down([0.05, 0.0, H + 0.05])).q
    r = plan_free(panda, panda.q_home, qg, [box], table_height=H)
    assert not r.ok and "goal" in r.message and "box" in r.message
    r = plan_free(panda, panda.q_home, panda.q_home + 0.2, [], table_height=H)
    assert r.ok and r.planner == "direct" and len(r.path) == 2
    with pytest.raises(RobotError, match="unknown planner"):
        plan_free(panda, panda.q_home, panda.q_home, planner="A*")


# ------------------------------------------------------------------------------------------------ timing

def _fd(t, q):
    v = np.diff(q, axis=0) / np.diff(t)[:, None]
    tm = 0.5 * (t[1:] + t[:-1])
    a = np.diff(v, axis=0) / np.diff(tm)[:, None]
    return v, a


@pytest.mark.parametrize("scale", [1.0, 0.3])
def test_time_parameterisation_respects_limits(panda, scale):
    rng = np.random.default_rng(1)
    path = panda.q_home + np.cumsum(rng.normal(0, 0.25, (8, 7)), axis=0)
    seg = np.array([1, 1, 1, 1, 1, 0.2, 0.2])
    tr = time_parameterize_full(path, panda.v_max, panda.a_max, scale, seg)
    v_lim, a_lim = scale * panda.v_max, scale * panda.a_max
    # the dense samples, by finite differences
    v, a = _fd(tr.t, tr.q)
    assert np.max(np.abs(v) / v_lim) <= 1.0 and np.max(np.abs(a) / a_lim) <= 1.0
    # exact evaluation at 1 ms: limits, rest at both ends, no velocity jump
    t, q = tr.sample(0.001)
    v, a = _fd(t[:-1], q[:-1])
    assert np.max(np.abs(v) / v_lim) <= 1.0 and np.max(np.abs(a) / a_lim) <= 1.0
    assert np.max(np.abs(np.diff(v, axis=0))) <= 1.01 * np.max(a_lim) * 0.001
    np.testing.assert_allclose(q[0], path[0], atol=1e-12)
    np.testing.assert_allclose(q[-1], path[-1], atol=1e-12)
    assert np.max(np.abs(tr.qd[0])) == 0 and np.max(np.abs(tr.qd[-1])) == 0
    # the slowed segments (after waypoint 5) respect their own scaling
    after = tr.t > tr.waypoint_t[5] + 0.05
    assert np.max(np.abs(tr.qd[after]) / (0.2 * v_lim)) <= 1.0
    assert np.all(np.diff(tr.waypoint_t) > 0)
    # slower scaling, longer trajectory
    assert tr.duration > time_parameterize_full(path, panda.v_max, panda.a_max, scale).duration


def test_time_parameterisation_turns_back_at_rest(panda):
    # down to a grasp and back up the same way: a cusp in joint space
    s = np.sin(np.linspace(0, np.pi, 101))
    path = panda.q_home + 0.4 * s[:, None] * np.linspace(0.5, 1.0, 7)[None]
    tr = time_parameterize_full(path, panda.v_max, panda.a_max)
    k = int(np.argmin(np.abs(tr.t - tr.waypoint_t[50])))
    assert np.max(np.abs(tr.qd[k])) < 1e-6
    t, q = tr.sample(0.002)
    v, a = _fd(t[:-1], q[:-1])
    assert np.max(np.abs(a) / panda.a_max) <= 1.0 and tr.duration < 5


def test_time_parameterisation_brakes_in_time_near_the_end():
    """A 27-waypoint IK path of a real batch demo (pick_place-156 of the 250-demo bench, a 40 cm approach):
    the forward pass once ran into a state from which even its hardest acceleration ended below rest one grid
    step before the end, the speed fell to the floor there and that step took 333,417 s (a 92-hour plan,
    sampled at 50 Hz: 16.7 million states, 21 GB). Backward first, the forward pass stays braking-feasible."""
    d = np.load(Path(__file__).parent / "data" / "robot" / "topp_collapse_path.npz")
    path, v_max, a_max, scale = d["path"], d["v_max"], d["a_max"], float(d["scale"])
    tr = time_parameterize_full(path, v_max, a_max, scale)
    assert tr.duration < 3.0      # 0.94 s here; the path is 0.7 rad long at >= 1.3 rad/s of allowed speed
    t, q = tr.sample(0.001)
    v, a = _fd(t[:-1], q[:-1])
    assert np.max(np.abs(v) / (scale * v_max)) <= 1.0 and np.max(np.abs(a) / (scale * a_max)) <= 1.0
    np.testing.assert_allclose(q[-1], path[-1], atol=1e-12)


def test_resample(panda):
    path = np.stack([panda.q_home, panda.q_home + 0.5, panda.q_home + [0.5, 0, 0, 0, 0, 0, 1.0]])
    t, q = time_parameterize(path, panda.v_max, panda.a_max, 0.5)
    tt, qq = resample(t, q, 0.01)
    assert np.allclose(np.diff(tt)[:-1], 0.01) and tt[-1] == pytest.approx(t[-1])
    np.testing.assert_allclose(qq[[0, -1]], q[[0, -1]], atol=1e-12)
    v = np.diff(qq, axis=0) / np.diff(tt)[:, None]
    assert np.max(np.abs(v) / (0.5 * panda.v_max)) < 1.01
    with pytest.raises(RobotError):
        time_parameterize(path, panda.v_max, panda.a_max, scale=0.0)


# ---------------------------------------------------------------------------------------------- validity

def test_validity_names_an_unreachable_waypoint(panda, table):
    xs = np.linspace(-0.1, 0.2, 12)
    Ts = np.stack([top_down([x, 0.0, H + 0.1]) for x in xs])
    Ts[6, :3, 3] = [0.05, -0.47, H + 0.1]  # 0.92 m from the base: out of reach
    ik = solve_path(panda, Ts, panda.q_home)
    rep = check_path(panda, Ts, ik.q, table, times=np.linspace(0, 3, 12), frames=list(range(40, 52)))
    assert not rep.reachable[6] and rep.reachable[[0, 5, 7, 11]].all()
    un = [p for p in rep.problems if p["kind"] == "unreachable"]
    assert len(un) == 1 and un[0]["index"] == 6 and un[0]["frame"] == 46
    assert "towards the robot" in un[0]["fix"] and "cm" in un[0]["fix"]
    assert set(rep.problems[0]) >= {"frame", "index", "kind", "cause", "fix"}


def test_validity_collision_speed_and_limits(panda, table):
    Ts = np.stack([top_down([0.05, 0.0, H + z]) for z in (0.1, 0.05, -0.01)])
    ik = solve_path(panda, Ts, panda.q_home)
    rep = check_path(panda, Ts, ik.q, table, times=[0.0, 0.01, 0.02])
    kinds = {p["kind"] for p in rep.problems}
    assert {"collision", "speed"} <= kinds
    col = next(p for p in rep.problems if p["kind"] == "collision")
    assert col["index"] == 2 and "table" in col["cause"] and "raise" in col["fix"]
    sp = next(p for p in rep.problems if p["kind"] == "speed")
    assert "speed scaling" in sp["fix"]
    q = ik.q.copy()
    q[0, 6] = panda.q_max[6] - 0.01
    rep = check_path(panda, None, q)
    assert any(p["kind"] == "joint_limit" and "panda_joint7" in p["cause"] for p in rep.problems)


# ---------------------------------------------------------------------------------------------- sequence

def test_plan_sequence_of_a_demonstration(panda):
    box = {"center": [-0.2, 0.15, H + 0.05], "size": [0.1, 0.1, 0.1], "name": "box"}
    chk = make_checker(panda, [box], table_height=H)
    plan = plan_sequence(panda, demo_segments(panda, H), chk)
    assert plan.ok, plan.problems
    assert [s.kind for s in plan.segments] == ["free", "approach", "dwell", "follow", "dwell", "retreat", "free"]
    assert plan.duration > 10.0  # the follow keeps the demonstration's 10 s
    np.testing.assert_allclose(plan.q[0], panda.q_home)
    np.testing.assert_allclose(plan.q[-1], panda.q_home, atol=1e-9)
    v, a = _fd(plan.t[:-1], plan.q[:-1])
    assert np.max(np.abs(v) / panda.v_max) <= 1.0 and np.max(np.abs(a) / panda.a_max) <= 1.0
    assert plan.gripper.min() == 0.0 and plan.gripper.max() == 1.0
    # the gripper reaches the grasp point at the end of the approach
    T = fk_world(panda, plan.segments[1].q[-1])
    np.testing.assert_allclose(T[:3, 3], [0.0, 0.05, H + 0.03], atol=0.002)


def test_plan_sequence_turns_a_grasp_away_from_joint_limits(panda, table):
    segs = demo_segments(panda, H, yaw0=2.6)  # the wrist would run into its limit (panda_joint7)
    plain = plan_sequence(panda, segs, table, symmetric_gripper=False)
    assert any(p["kind"] in ("joint_limit", "unreachable") for p in plain.problems)
    plan = plan_sequence(panda, segs, table)
    assert plan.ok, plan.problems
    assert plan.flipped == [0, 1, 2, 3, 4, 5]  # the free motion to the pre-grasp and the whole skill


def test_plan_sequence_reports_an_unreachable_follow(panda, table):
    segs = demo_segments(panda, H)
    segs[3].poses = segs[3].poses.copy()
    segs[3].poses[100:110, 1, 3] = -0.6  # ten waypoints far out of reach
    plan = plan_sequence(panda, segs, table)
    assert not plan.ok
    un = [p for p in plan.problems if p["kind"] == "unreachable"]
    assert un and un[0]["segment"] == 3 and un[0]["index"] == 100 and un[0]["frame"] == 130


def test_plan_sequence_refuses_a_plan_of_hours(panda, table):
    """A time law that failed must not be sampled into millions of states: beyond MAX_PLAN_S the sequence
    stops with a message that says what to do."""
    from types import SimpleNamespace

    from studio.robot.sequence import MAX_PLAN_S

    T = fk_world(panda, panda.q_home)[None]
    seg = SimpleNamespace(kind="dwell", poses=T, gripper=np.array([0.0, 1.0]), speed=1.0,
                          times=np.array([0.0, 2 * MAX_PLAN_S]), frames=[0])
    with pytest.raises(RobotError, match="would last 7200 s .*raise the speed setting"):
        plan_sequence(panda, [seg], table)


def test_bench_planning_runs(capsys):
    from benchmarks.planning import bench_planning

    out = bench_planning(repeats=1, reach=False)
    assert out["sequence_ms"]["ok"] and out["rrtconnect_wall_ms"]["solved"] == "5/5"
    assert "sequence_ms" in capsys.readouterr().out


def test_plan_sequence_free_motion_with_its_own_obstacles(panda, table):
    """A 'free' segment may bring its own checker (e.g. an opened lid on the way home): it goes around
    what only that checker knows, and the other segments are unaffected."""
    from types import SimpleNamespace

    qa = solve_pose(panda, top_down([-0.15, 0.0, H + 0.05])).q
    qb = solve_pose(panda, top_down([0.25, 0.0, H + 0.05]), qa).q
    box = {"center": [0.05, 0.0, H + 0.1], "size": [0.15, 0.15, 0.2], "name": "lid"}
    own = make_checker(panda, [box], table_height=H)
    seg = SimpleNamespace(kind="free", poses=fk_world(panda, qb)[None], gripper=np.zeros(1), speed=1.0, times=None,
                          frames=[-1], q_goal=qb)
    plain = plan_sequence(panda, [seg], table, q_start=qa)
    assert plain.ok and not all(own.is_valid(q) for q in plain.q)      # straight through the box
    seg.checker = own
    plan = plan_sequence(panda, [seg], table, q_start=qa)
    assert plan.ok, plan.problems
    assert all(own.is_valid(q) for q in plan.q)


def test_bench_window_overlap_names_perception_failures():
    from benchmarks.robot import _cause, window_overlap

    assert window_overlap([[50, 110]], [[49, 112]]) > 0.9
    assert window_overlap([[32, 68]], [[49, 112]]) < 0.3          # ends early: most of the turn missed
    assert window_overlap([[3, 42]], [[46, 115]]) == 0.0
    assert window_overlap([[0, 20], [50, 110]], [[49, 112]]) > 0.9  # a spurious extra window does not hide a good one
    assert window_overlap([], [[1, 2]]) == 0.0
    assert _cause({"reasons": ["the box was pushed 27.5 cm"], "window_overlap": 0.25}).startswith("perceived contact window off")
    assert _cause({"reasons": ["the box was pushed 27.5 cm"], "window_overlap": 0.95}) == "pushed"
    assert _cause({"success": True, "reasons": []}) == "ok"


def test_plan_moves_the_default_base_closer_when_a_skill_pose_is_out_of_reach(panda):
    """With the base search off, a carry just beyond the default base's reach is planned from a base
    BASE_NUDGE_M closer (and says so); with it on (the default) a base that reaches it is found; a base
    the user set is never moved."""
    from studio.planning.plan import BASE_NUDGE_M, PlanSettings, plan_demo

    near = panda.with_base(panda.T_world_robot @ make_T(np.eye(3), [BASE_NUDGE_M, 0.0, 0.0]))
    x = 0.05
    y = next(y for y in np.arange(-0.25, -0.7, -0.01)     # the first y out of reach that the nudged base reaches
             if not solve_pose(panda, top_down([x, y, H + 0.08], 0.0)).reached
             and solve_pose(near, top_down([x, y - 0.03, H + 0.08], 0.0)).reached)
    n = 60
    traj = np.full((n, 3), np.nan)
    traj[10:50] = np.column_stack([np.full(40, x), np.linspace(y, y - 0.03, 40), np.full(40, H + 0.1)])
    plan = plan_demo(traj, [[10, 49]], 30.0, H, PlanSettings(base_search={"enabled": False}))
    assert np.isclose(plan.T_world_robot[1, 3], panda.T_world_robot[1, 3] - BASE_NUDGE_M, atol=1e-9)
    assert plan.valid, plan.validity["problems"]
    assert any("base was moved" in w for w in plan.warnings)
    searched = plan_demo(traj, [[10, 49]], 30.0, H, PlanSettings())
    assert searched.valid, searched.validity["problems"]
    assert searched.validity["base"]["source"] == "search" and searched.validity["base"]["chosen"]["failures"] == 0
    b = panda.T_world_robot[:3, 3]
    user = plan_demo(traj, [[10, 49]], 30.0, H, PlanSettings(base_xy_yaw=[float(b[0]), float(b[1]), -90.0]))
    assert np.allclose(user.T_world_robot[:3, 3], [b[0], b[1], H])
    assert not user.valid


def test_loading_is_memoised_but_an_edited_urdf_loads_again(panda, tmp_path):
    a = load_robot("panda", T_world_robot=np.eye(4))
    b = load_robot("panda")
    assert a is not b and a.q_home is not b.q_home                    # each call its own copy
    assert np.allclose(a.T_world_robot, np.eye(4)) and not np.allclose(b.T_world_robot, np.eye(4))
    a.q_home[:] = 0.0                                                  # a caller's change stays its own
    assert not np.allclose(load_robot("panda").q_home, 0.0)
    f = tmp_path / "arm.urdf"
    f.write_text(panda.urdf_text)
    m1 = load_robot(str(f), ee_frame="panda_hand")
    f.write_text(panda.urdf_text.replace('name="panda_joint1" type="revolute"', 'name="panda_joint1" type="fixed"'))
    m2 = load_robot(str(f), ee_frame="panda_hand")                    # edited: loaded again
    assert m1.n_arm == 7 and m2.n_arm == 6
