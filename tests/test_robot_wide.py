"""The robot on the wide distribution's scenes: a lid's hinge from a clean demonstrated arc (not from object
points that a riser and a handle bias), and a hand pose out of the arm's reach replaced by the proposals.

Wide box demos on risers (e.g. test demo 2018): the depth shows the riser's top rim round the box and the
handle bar above the lid, so the box's "far top edge" and "top" read from the points move the hinge by
2-3 cm; turning the handle about that wrong line pushed the box 2-15 cm. Every point on the lid turns about
the hinge, so an arc that fits its circle to a few millimetres already has the hinge's line.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.planning.retarget import RetargetSettings, retarget  # noqa: E402
from benchmarks.scripted import lid_demo  # noqa: E402
from studio.transforms import make_T, rot_z  # noqa: E402

H = 0.75
BOX = (0.19, 0.125, 0.14)
RISER = 0.12


def _riser_demo():
    T_box = make_T(rot_z(0.2), [0.02, -0.02, H])
    d = lid_demo(BOX, T_box, H, riser_m=RISER)
    L, W, Hb = BOX
    T = make_T(rot_z(0.2), [0.02, -0.02, H + RISER])
    rng = np.random.default_rng(4)
    # what the depth adds: the handle bar 4.2 cm above the hinge line, the riser's top rim 2 cm round the box
    hx = -L / 2 + (L - 0.035)
    bar = np.column_stack([np.full(300, hx), rng.uniform(-0.04, 0.04, 300), np.full(300, Hb + 0.0515)])
    rim = rng.uniform([-L / 2 - 0.03, -W / 2 - 0.03, 0.0], [L / 2 + 0.03, W / 2 + 0.03, 0.0], (3000, 3))
    rim = rim[(np.abs(rim[:, 0]) > L / 2) | (np.abs(rim[:, 1]) > W / 2)]
    extra = np.vstack([bar, rim]) @ T[:3, :3].T + T[:3, 3]
    d["object_points"] = np.vstack([d["object_points"], extra])
    d["hinge_world"] = T[:3, :3] @ np.array([-L / 2, 0.0, Hb]) + T[:3, 3]
    d["axis_world"] = T[:3, :3] @ np.array([0.0, -1.0, 0.0])
    return d


def _hinge_error(arc, d) -> float:
    e = arc.centre - d["hinge_world"]
    return float(np.linalg.norm(e - (e @ d["axis_world"]) * d["axis_world"]))


def test_a_clean_lid_arc_keeps_its_hinge_and_points_would_move_it():
    d = _riser_demo()
    ee = retarget(d["trajectory"], d["windows"], 30.0, H, RetargetSettings(), object_points=d["object_points"],
                  grasps=[d["grasp"]])
    assert ee.arcs[0] is not None and _hinge_error(ee.arcs[0], d) < 0.003
    # the cause: the same points read as the box's far top edge put the hinge centimetres off
    off = retarget(d["trajectory"], d["windows"], 30.0, H, RetargetSettings(lid_arc_trust_rms_m=0.0, robust_lid_arc=False),
                   object_points=d["object_points"], grasps=[d["grasp"]])
    assert _hinge_error(off.arcs[0], d) > 0.01


@pytest.mark.parametrize("trust", [True, False], ids=["fitted hinge", "hinge from points"])
def test_the_box_on_a_riser_opens_without_being_pushed(trust):
    from studio.planning.plan import PlanSettings, plan_demo
    from studio.sim.demo import simulate_plan

    d = _riser_demo()
    st = PlanSettings(retarget={"lid_arc_trust_rms_m": 0.0025 if trust else 0.0, "robust_lid_arc": trust})
    plan = plan_demo(d["trajectory"], d["windows"], 30.0, H, st, object_points=d["object_points"],
                     grasp_poses=[d["grasp"]])
    v = simulate_plan(plan, "box_open", H, d["T_world_object"], list(BOX), None, d["extra"])
    if trust:
        assert plan.valid and v["success"], (plan.validity["problems"][:2], v["reasons"])
    else:       # what the wide riser boxes did before: the box dragged along by the handle
        assert not v["success"] and v["box_pushed"], v["reasons"]


def test_a_hand_pose_out_of_the_arms_reach_falls_back_to_the_proposals():
    """Perceived wide demo 2002: the hand held the mug from the camera's side (approach along +y, away from the
    robot at +y), no proposal within 30 deg of it, so the plan copied the hand's pose: its pre-grasp was out of
    reach. Planned again with the proposals, the plan is valid and says why. Uses the wide demo's cached render
    with the ground-truth windows and a side-on hand pose at the truth's grasp point."""
    from types import SimpleNamespace

    from benchmarks.robot import truth_extraction
    from benchmarks.wide import bundle_path
    from studio.io import open_bundle
    from studio.perception.handpose.gripper import FINGERS, GripperPose
    from studio.planning.plan import PlanSettings, plan_extraction

    p = bundle_path("pick_place", 2002)
    if not (p / "ground_truth.json").is_file():
        pytest.skip(f"{p} is not rendered (studio bench perception --wide renders it)")
    b = open_bundle(p)
    ext = truth_extraction(b)
    s, _ = ext.contact_windows[0]
    R = np.column_stack([[-1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, 1.0, 0.0]])   # approach +y, closing along z
    pose = GripperPose(grasp="power", point=np.asarray(ext.trajectory_world[s], float), R=R,
                       pinch_axis=np.array([0.0, 0.0, 1.0]), aperture_m=0.02, opening_m=0.02,
                       flexion_deg={f: 60.0 for f in FINGERS})
    ext.handpose = SimpleNamespace(gripper=[pose] * ext.n_frames)
    plan = plan_extraction(b, ext, PlanSettings())
    assert plan.valid, plan.validity["problems"][:2]
    assert plan.grasp["windows"][0]["source"] == "proposal"
    assert any("hand pose gave a plan with" in w for w in plan.warnings)


def test_every_wide_failure_gets_one_name():
    from benchmarks.robot import failure_name

    assert failure_name({"success": True}, True) == "ok"
    assert failure_name({"success": False, "windows": []}, True) == "no contact window perceived"
    assert failure_name({"success": False, "windows": [[1, 5]], "window_overlap": 0.3}, True) == \
        "perceived window off the truth's (overlap < 0.6)"
    assert failure_name({"success": False, "plan_valid": False, "plan_problem": "unreachable: goal"}, False) == \
        "plan invalid (unreachable: goal)"
    assert failure_name({"success": False, "reasons": ["lid open only 12 deg at the end; needs 90 deg",
                                                       "the box was pushed 4 cm"]}, False) == "lid shut"
    assert failure_name({"success": False, "reasons": ["the box was pushed 4.1 cm (tolerance 2 cm)"]}, False) == \
        "box pushed"
    wide = ["lifted only 0.3 cm (needs 5 cm); dropped at t = 3 s: the object slipped out of the closed gripper",
            "note: the object (13.0 cm across its narrow side) is wider than the gripper opens (8.0 cm)"]
    assert failure_name({"success": False, "reasons": wide}, False) == "wider than the gripper: slipped"
    assert failure_name({"success": False, "reasons": ["the object was never grasped: only one finger"]},
                        False) == "not grasped"


def _noisy(d, seed: int = 0, noise_m: float = 0.002, jumps: float = 0.15):
    """The riser demo's contact path as perception gives it: 2 mm of noise everywhere and 15 % of the
    frames with the grasp point jumped 2-4 cm (to the hand's edge, a depth hole)."""
    rng = np.random.default_rng(seed)
    traj = d["trajectory"].copy()
    s, e = d["windows"][0]
    n = e - s + 1
    traj[s:e + 1] += rng.normal(0.0, noise_m, (n, 3))
    jump = rng.random(n) < jumps
    jump[:3] = False            # the grasp's start is where the handle was found
    dirs = rng.normal(size=(int(jump.sum()), 3))
    traj[s:e + 1][jump] += dirs / np.linalg.norm(dirs, axis=1, keepdims=True) * rng.uniform(0.02, 0.04, (len(dirs), 1))
    return traj


def test_a_noisy_lid_arc_takes_its_hinge_from_a_robust_circle():
    """The least-squares circle of a path with jumps is centimetres off, and so is the hinge read from the
    points (the riser's rim, the handle bar); the RANSAC circle through the frames on the lid's arc is not."""
    from studio.planning.retarget import fit_arc

    d = _riser_demo()
    traj = _noisy(d)
    s, e = d["windows"][0]
    lsq = fit_arc(traj[s:e + 1])
    assert lsq is not None and lsq.rms > 0.0025        # too noisy to trust its least-squares circle
    assert _hinge_error(lsq, d) > 0.01
    robust = retarget(traj, d["windows"], 30.0, H, RetargetSettings(), object_points=d["object_points"],
                      grasps=[d["grasp"]])
    points = retarget(traj, d["windows"], 30.0, H, RetargetSettings(robust_lid_arc=False),
                      object_points=d["object_points"], grasps=[d["grasp"]])
    assert _hinge_error(robust.arcs[0], d) < 0.006, _hinge_error(robust.arcs[0], d)
    assert _hinge_error(points.arcs[0], d) > 0.01


def test_a_path_on_no_circle_gives_no_robust_hinge():
    """Scattered points (no arc) are not fitted: the hinge then comes from the object's points."""
    from studio.planning.retarget import robust_hinge

    rng = np.random.default_rng(3)
    path = rng.uniform(-0.1, 0.1, (40, 3))
    assert robust_hinge(path, np.array([0.0, 1.0, 0.0]), RetargetSettings()) is None


def test_the_box_on_a_riser_opens_from_a_noisy_arc():
    """MuJoCo: the noisy path's robust hinge opens the riser box without pushing it (perceived wide boxes 2009
    and 2014 were pushed with the hinge read from the points)."""
    from studio.planning.plan import PlanSettings, plan_demo
    from studio.sim.demo import simulate_plan

    d = _riser_demo()
    plan = plan_demo(_noisy(d), d["windows"], 30.0, H, PlanSettings(), object_points=d["object_points"],
                     grasp_poses=[d["grasp"]])
    v = simulate_plan(plan, "box_open", H, d["T_world_object"], list(BOX), None, d["extra"])
    assert plan.valid and v["success"], (plan.validity["problems"][:2], v["reasons"])
