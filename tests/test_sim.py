"""Physics simulation: scripted Panda plans whose outcome is known, judged by the verdict, plus video."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.errors import SettingsError  # noqa: E402
from studio.robot.models import load_robot  # noqa: E402
from studio.sim import build_sim_scene, execute  # noqa: E402
from benchmarks.scripted import lid_open_plan, pick_place_plan, push_plan  # noqa: E402
from studio.sim.verdict import judge  # noqa: E402
from studio.transforms import make_T, rot_z  # noqa: E402

H = 0.75                                 # table height (m)
PLUSH = [0.12, 0.06, 0.07]               # a box-shaped plush toy (m)
BOX = [0.22, 0.17, 0.10]                 # the synthetic box's typical size
PLACE = [-0.12, -0.08]


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


@pytest.fixture(scope="module")
def pick_scene(panda):
    return build_sim_scene(panda, "pick_place", H, make_T(rot_z(0.3), [0.05, 0.0, H]), PLUSH)


@pytest.fixture(scope="module")
def box_scene(panda):
    return build_sim_scene(panda, "box_open", H, make_T(rot_z(0.1), [0.0, -0.05, H]), BOX)


def test_scene_contents(pick_scene, box_scene):
    for sc in (pick_scene, box_scene):
        m = sc.model
        assert m.opt.timestep == pytest.approx(0.002)
        assert len(sc.arm_act) == 7 and len(sc.gripper_act) == 2      # two finger actuators, no mimic
        assert m.neq == 0
        assert [len(f) for f in sc.finger_geoms] == [4, 4]
        # the robot stands where T_world_robot says and holds its home pose against gravity
        sc.reset()
        T0 = sc.ee_pose()
        import mujoco
        mujoco.mj_step(m, sc.data, nstep=250)
        assert np.linalg.norm(sc.ee_pose()[:3, 3] - T0[:3, 3]) < 1e-3
        # the object rests on the table top
        assert sc.object_pose()[2, 3] == pytest.approx(H, abs=2e-3)
    assert pick_scene.model.body_mass[pick_scene.object_body] == pytest.approx(0.1)
    assert box_scene.model.body_subtreemass[box_scene.object_body] == pytest.approx(0.5 + 0.12)
    assert box_scene.lid_qpos is not None and box_scene.handle_geom is not None


def test_pick_place_succeeds(pick_scene):
    (t, q, g), demo = pick_place_plan(pick_scene, PLACE)
    run = execute(pick_scene, t, q, g)
    v = judge(run, "pick_place", demo)
    j = v.to_json()
    print(f"\npick_place: {run.sim_seconds:.1f} s simulated, real-time factor {run.real_time_factor:.0f}x wall, "
          f"{run.cpu_real_time_factor:.0f}x CPU; verdict {j}")
    assert v.success, v.reasons
    assert v.grasped and not v.dropped
    assert v.lift_height >= 0.05
    assert v.place_error < 0.05
    assert v.path_error < 0.04
    assert run.finger_force[run.gripper_cmd > 0.99].min() > 5          # squeezed from both sides
    assert run.cpu_real_time_factor > 25                                 # target 50x; margin for loaded CI
    assert set(j) >= {"success", "lift_height", "place_error", "lid_angle_deg", "lid_angle_rad", "box_pushed",
                      "base_displacement", "dropped", "grasped", "reasons"}


def test_tongs_cube_pick_place(panda):
    sc = build_sim_scene(panda, "tongs", H, make_T(rot_z(-0.2), [0.0, -0.02, H]), [0.05, 0.05, 0.05])
    (t, q, g), demo = pick_place_plan(sc, [-0.15, 0.05])
    v = judge(execute(sc, t, q, g), "tongs", demo)
    assert v.success, v.reasons


def test_early_release_is_a_drop(pick_scene):
    (t, q, g), demo = pick_place_plan(pick_scene, PLACE, release_at=0.5)
    v = judge(execute(pick_scene, t, q, g), "pick_place", demo)
    assert v.grasped and v.dropped and not v.success
    assert any(r.startswith("dropped") for r in v.reasons), v.reasons
    assert v.place_error > 0.05


def test_never_closing_is_not_a_grasp(pick_scene):
    (t, q, g), demo = pick_place_plan(pick_scene, PLACE)
    v = judge(execute(pick_scene, t, q, np.zeros_like(g)), "pick_place", demo)
    assert not v.grasped and not v.success
    assert any("never grasped" in r for r in v.reasons)


def test_pushing_the_box_is_flagged(box_scene):
    t, q, g = push_plan(box_scene, (0.0, 1.0), 0.08)
    v = judge(execute(box_scene, t, q, g), "box_open", {})
    assert v.box_pushed and v.base_displacement > 0.02 and not v.success
    assert any("pushed" in r for r in v.reasons)
    assert v.lid_angle < np.radians(10)


def test_lid_opened_by_its_handle(box_scene):
    t, q, g = lid_open_plan(box_scene)
    assert np.abs(np.diff(q, axis=0)).max() < 0.1                       # a continuous IK path
    run = execute(box_scene, t, q, g)
    v = judge(run, "box_open", {})
    j = v.to_json()
    print(f"\nbox_open: real-time factor {run.real_time_factor:.0f}x wall, {run.cpu_real_time_factor:.0f}x CPU; "
          f"lid {j['lid_angle_deg']} deg, base moved {100 * j['base_displacement']:.2f} cm")
    assert v.grasped
    assert v.lid_angle >= np.pi / 2 and j["lid_angle_deg"] >= 90
    assert not v.box_pushed
    assert v.success, v.reasons


def test_lid_short_of_90_fails(box_scene):
    t, q, g = lid_open_plan(box_scene, angle=np.radians(60), release=False)
    v = judge(execute(box_scene, t, q, g, hold_after=0.3), "box_open", {})
    assert np.radians(50) < v.lid_angle < np.radians(70)
    assert not v.success and not v.box_pushed
    assert any(r.startswith("lid open only") for r in v.reasons), v.reasons


@pytest.mark.parametrize("task", ["pick_place", "box_open"])
def test_synthetic_ground_truth_scene(panda, task, tmp_path):
    """The scene and the demonstration of a synthetic bundle, from its ground truth, with a scripted plan."""
    import json

    from studio.robot.models import default_T_world_robot
    from studio.sim.scene import scene_args_from_ground_truth
    from studio.sim.verdict import demo_from_ground_truth
    from studio.synth import generate

    out = generate(task, tmp_path / task, seed=5, frames=30, width=96, height=72)
    gt = json.loads((out / "ground_truth.json").read_text())
    args = scene_args_from_ground_truth(gt)
    robot = panda.with_base(default_T_world_robot(args["table_height"]))
    sc = build_sim_scene(robot, **args)
    demo = demo_from_ground_truth(gt)
    if task == "box_open":
        plan = lid_open_plan(sc)
    else:
        plan, _ = pick_place_plan(sc, demo["place_position"][:2])
    v = judge(execute(sc, *plan), task, demo)
    assert v.success, v.reasons
    if task == "pick_place":
        assert v.path_error < 0.04 and v.place_error < 0.05


def test_video_written(pick_scene, tmp_path):
    import cv2

    (t, q, g), _ = pick_place_plan(pick_scene, PLACE)
    k = np.searchsorted(t, 1.0)                     # the first second of the plan is enough
    path = tmp_path / "run.mp4"
    run = execute(pick_scene, t[:k + 1], q[:k + 1], g[:k + 1], video_path=path, fps=30, width=320, height=240,
                  hold_after=0.2)
    duration = run.t[-1]
    assert run.video_frames == int(np.floor(duration * 30 + 1e-9)) + 1
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened()
    n, first = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        first = frame if first is None else first
        n += 1
    cap.release()
    assert n == run.video_frames
    assert first.shape == (240, 320, 3) and first.std() > 5             # not a blank image


def test_ur5_scene_holds_still():
    ur5 = load_robot("ur5")
    sc = build_sim_scene(ur5, "pick_place", H, make_T(np.eye(3), [0.05, 0.0, H]), PLUSH)
    assert len(sc.gripper_act) == 2 and len(sc.arm_act) == 6
    t = np.array([0.0, 1.0])
    run = execute(sc, t, np.stack([ur5.q_home] * 2), np.zeros(2))
    assert np.abs(run.q_arm - ur5.q_home).max() < 1e-3
    assert np.linalg.norm(run.object_pos[-1] - run.object_pos[0]) < 1e-3


def test_bad_inputs(panda, pick_scene):
    with pytest.raises(SettingsError):
        build_sim_scene(panda, "juggling", H, np.eye(4), PLUSH)
    with pytest.raises(SettingsError):
        build_sim_scene(panda, "pick_place", H, np.eye(4), [0.1, -0.02, 0.05])
    with pytest.raises(SettingsError):
        build_sim_scene(panda, "pick_place", H, np.ones((4, 4)), PLUSH)
    q = np.stack([panda.q_home] * 3)
    with pytest.raises(SettingsError):
        execute(pick_scene, [0.0, 1.0, 0.5], q, np.zeros(3))                 # times not increasing
    with pytest.raises(SettingsError):
        execute(pick_scene, [0.0, 0.5, 1.0], q[:, :5], np.zeros(3))          # wrong joint count
    with pytest.raises(SettingsError):
        execute(pick_scene, [0.0, 0.5, 1.0], q, np.zeros(2))                 # gripper length
    bad = q.copy()
    bad[1, 2] = np.nan
    with pytest.raises(SettingsError):
        execute(pick_scene, [0.0, 0.5, 1.0], bad, np.zeros(3))


def test_studio_planner_opens_the_lid_from_a_demonstration():
    """The whole robot side on a demonstrated lid opening: retarget (hinge from the box's points, grasp at
    the handle, release and withdrawal), plan (IK, OMPL, timing) and MuJoCo: the lid ends open past 90 deg
    and the box stays put."""
    from studio.planning.plan import PlanSettings, plan_demo
    from studio.sim.demo import simulate_plan

    T_obj = make_T(np.eye(3), [0.0, -0.05, H])
    L, W, Hb = BOX
    handle = np.array([-L / 2 + (L - 0.035), -0.05, H + Hb + 0.01 + 0.032])
    hinge = np.array([-L / 2, -0.05, H + Hb])
    n, s0, k = 120, 30, 60
    u = np.linspace(0, 1, k)
    ang = np.radians(108) * (10 * u ** 3 - 15 * u ** 4 + 6 * u ** 5)          # minimum-jerk turn
    hand0 = handle + [0.0, 0.0, 0.035] - hinge                                 # the hand holds above the bar
    path = np.stack([hinge + [c * hand0[0] - s * hand0[2], hand0[1], s * hand0[0] + c * hand0[2]]
                     for c, s in zip(np.cos(ang), np.sin(ang))])
    traj = np.full((n, 3), np.nan)
    traj[s0:s0 + k] = path
    rng = np.random.default_rng(0)
    top = np.column_stack([rng.uniform(-L / 2, L / 2, 2000), rng.uniform(-W / 2, W / 2, 2000) - 0.05,
                           np.full(2000, H + Hb + 0.01)])
    side = np.column_stack([np.full(800, L / 2), rng.uniform(-W / 2, W / 2, 800) - 0.05,
                            rng.uniform(H, H + Hb, 800)])
    grasp = make_T(np.eye(3), handle)
    plan = plan_demo(traj, [[s0, s0 + k - 1]], 30.0, H, PlanSettings(), object_points=np.vstack([top, side]),
                     grasp_poses=[grasp])
    assert plan.valid, plan.validity["problems"]
    assert any(sk.get("articulated") for sk in plan.skills)
    v = simulate_plan(plan, "box_open", H, T_obj, BOX)
    assert v["success"], v["reasons"]
    assert v["lid_angle_deg"] > 90 and v["base_displacement"] < 0.02


def test_a_slide_is_judged_against_its_demonstration(pick_scene):
    """The wide distribution's 'slide': grasped and slid along the table. Its demonstrated path never
    rises, so no lift is asked for; the same motion against a lifted demonstration is 'lifted only'."""
    (t, q, g), demo = pick_place_plan(pick_scene, PLACE, lift=0.0)
    run = execute(pick_scene, t, q, g)
    v = judge(run, "pick_place", demo)
    assert v.grasped and v.lift_height < 0.05
    assert not any("lifted only" in r for r in v.reasons), v.reasons
    assert v.success, v.reasons
    lifted = dict(demo, object_path=(np.asarray(demo["object_path"]) + [0.0, 0.0, 0.0]).tolist())
    lifted["object_path"][len(lifted["object_path"]) // 2][2] += 0.12
    assert any("lifted only" in r for r in judge(run, "pick_place", lifted).reasons)
