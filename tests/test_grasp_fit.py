"""An object wider than the gripper in every direction is named in the plan's validity, with both widths
and the fixes (issue 12: a physical limit, never a silent failed simulation); one that fits is not."""

from __future__ import annotations

import numpy as np
import pytest

from studio.grasps.circle import ransac_circle
from studio.grasps.fit import gripper_fit_problem, narrowest_width, tight_fit_warning


def _mug(d: float, n: int = 600, seed: int = 0, half: bool = False) -> np.ndarray:
    """Points on a mug's wall (diameter ``d``, m) and a handle sticking out 0.3 d along +x; ``half``: only
    the side facing -y (a low camera's view)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(-np.pi, 0.0, n) if half else rng.uniform(-np.pi, np.pi, n)
    wall = np.column_stack([d / 2 * np.cos(a), d / 2 * np.sin(a), rng.uniform(0.0, d, n)])
    handle = np.column_stack([rng.uniform(d / 2, 0.8 * d, 60), rng.uniform(-0.006, 0.006, 60),
                              rng.uniform(0.3 * d, 0.7 * d, 60)])
    return np.vstack([wall, handle]) + [0.1, -0.2, 0.75]


def test_the_narrowest_width_is_the_body_not_the_handle():
    w, direction = narrowest_width(_mug(0.114))
    assert abs(w - 0.114) < 0.004
    assert abs(direction[1]) > 0.95            # across the body, square to the handle (along x)


def test_a_one_sided_view_reads_no_wider_than_the_object():
    """The depth sees one side: the width is a lower bound (it never calls a fitting object too wide)."""
    w, _ = narrowest_width(_mug(0.114, half=True))
    assert w <= 0.114 + 1e-3


@pytest.mark.parametrize("d,wide", [(0.114, True), (0.214, True), (0.065, False), (0.085, False)])
def test_the_problem_names_both_widths_and_the_fixes(d, wide):
    w, _ = narrowest_width(_mug(d))
    p = gripper_fit_problem(w, 0.08, "panda", [12, 40])
    if not wide:       # fits, or within the depth's tolerance of the opening
        assert p is None
        return
    assert p["kind"] == "gripper" and p["frame"] == 12
    assert f"{w * 100:.1f} cm" in p["cause"] and "opens 8.0 cm" in p["cause"]
    assert "wider gripper" in p["fix"] and "graspable part" in p["fix"]


def test_a_cube_at_the_opening_gets_a_warning_not_a_problem():
    assert gripper_fit_problem(0.0795, 0.08, "panda", [0, 1]) is None
    assert "within 5 mm" in tight_fit_warning(0.0795, 0.08, [0, 1])
    assert tight_fit_warning(0.05, 0.08, [0, 1]) is None


def test_the_plan_is_invalid_with_the_gripper_problem_first():
    from studio.planning.plan import Plan, PlanSettings, _gripper_fit

    plan = Plan(robot="panda", joint_names=[], times=np.zeros(1), positions=np.zeros((1, 7)), gripper=np.zeros(1),
                ee_poses=np.zeros((1, 4, 4)), validity={"valid": True, "problems": [{"kind": "speed"}]},
                warnings=[], skills=[], grasp={"windows": [{"window": [5, 30], "source": "proposal",
                                                           "narrowest_m": 0.114}]})
    _gripper_fit(plan, PlanSettings())
    assert not plan.valid
    assert plan.validity["problems"][0]["kind"] == "gripper"
    assert "11.4 cm" in plan.warnings[0] and "opens 8.0 cm" in plan.warnings[0]
    ok = Plan(robot="panda", joint_names=[], times=np.zeros(1), positions=np.zeros((1, 7)), gripper=np.zeros(1),
              ee_poses=np.zeros((1, 4, 4)), validity={"valid": True, "problems": []}, warnings=[], skills=[],
              grasp={"windows": [{"window": [5, 30], "source": "proposal", "narrowest_m": 0.06}]})
    _gripper_fit(ok, PlanSettings())
    assert ok.valid and not ok.validity["problems"]


def test_ransac_circle_ignores_the_handle():
    rng = np.random.default_rng(1)
    a = rng.uniform(-np.pi, np.pi, 80)
    ring = np.column_stack([0.03 * np.cos(a), 0.03 * np.sin(a)]) + rng.normal(0, 0.0005, (80, 2))
    handle = np.column_stack([rng.uniform(0.03, 0.05, 30), rng.uniform(-0.005, 0.005, 30)])
    c = ransac_circle(np.vstack([ring, handle]) + [0.2, 0.1], 0.002)
    assert c is not None and np.linalg.norm(c.centre - [0.2, 0.1]) < 0.002 and abs(c.radius - 0.03) < 0.002
    assert 0.65 < c.inlier_fraction < 0.8


def test_a_slide_of_a_wide_object_is_a_warning_not_a_problem():
    """Dragged along the table a wide object needs no grasp round it (tuning demo 1043: a 12 cm cube slid)."""
    from studio.planning.plan import Plan, PlanSettings, _gripper_fit

    traj = np.column_stack([np.linspace(0.0, 0.2, 40), np.zeros(40), np.full(40, 0.80)])
    plan = Plan(robot="panda", joint_names=[], times=np.zeros(1), positions=np.zeros((1, 7)), gripper=np.zeros(1),
                ee_poses=np.zeros((1, 4, 4)), validity={"valid": True, "problems": []}, warnings=[], skills=[],
                grasp={"windows": [{"window": [5, 30], "source": "proposal", "narrowest_m": 0.12}]})
    _gripper_fit(plan, PlanSettings(), traj)
    assert plan.valid and "slides it along the table" in plan.warnings[0]
    traj[15:25, 2] += 0.1          # lifted: the problem again
    _gripper_fit(plan, PlanSettings(), traj)
    assert not plan.valid and plan.validity["problems"][0]["kind"] == "gripper"
