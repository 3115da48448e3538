"""The base placement search: candidates on the table's edges, scored on the whole path; a user's base stays."""

from __future__ import annotations

import numpy as np
import pytest

from studio.planning.plan import PlanSettings, plan_demo
from studio.robot.models import default_T_world_robot, load_robot
from studio.robot.placement import BaseSearchSettings, base_xy_yaw, candidate_bases, search_base
from studio.planning.retarget import RetargetSettings, retarget

H = 0.75
FPS = 30.0


def carry(p0, p1, n: int = 60, lift: float = 0.10) -> np.ndarray:
    """A grasp-point path (n, 3) from p0 to p1 lifted on an arc (world, m)."""
    s = np.linspace(0, 1, n)[:, None]
    p = (1 - s) * np.asarray(p0, float) + s * np.asarray(p1, float)
    p[:, 2] += lift * np.sin(np.pi * s[:, 0])
    return p


def demo(p0, p1) -> tuple[np.ndarray, list[list[int]]]:
    """A 100-frame demonstration whose contact window [20, 79] carries the object from p0 to p1."""
    traj = np.full((100, 3), np.nan)
    traj[20:80] = carry(p0, p1)
    traj[:20] = traj[20]
    traj[80:] = traj[79]
    return traj, [[20, 79]]


def test_candidates_on_the_edges_within_reach_and_clear_of_the_object():
    st = BaseSearchSettings()
    centroid = np.array([-0.3, -0.1])
    keep = np.array([[-0.3, -0.1], [-0.45, 0.3]])
    cands = candidate_bases(centroid, keep, st)
    assert cands, "some edge positions are within reach"
    for c in cands:
        x, y, yaw = c.xy_yaw
        on_py = abs(y - (0.45 - st.inset_m)) < 1e-9
        on_mx = abs(x - (-0.7 + st.inset_m)) < 1e-9
        assert on_py or on_mx, c
        assert np.hypot(x - centroid[0], y - centroid[1]) <= st.reach_m + 1e-9
        assert np.min(np.linalg.norm(keep - [x, y], axis=1)) >= st.min_clearance_m
        # every candidate faces into the table (square to its edge) or at the path
        fwd = np.array([np.cos(np.radians(yaw)), np.sin(np.radians(yaw))])
        assert fwd @ (centroid - [x, y]) > 0


def test_a_path_out_of_the_defaults_reach_gets_a_base_that_reaches_it():
    # the object far along -x and towards the camera: out of reach from the default base at (0.05, 0.40)
    traj, wins = demo([-0.55, -0.30, H + 0.03], [-0.40, -0.05, H + 0.03])
    rs = RetargetSettings()
    ee = retarget(traj, wins, FPS, H, rs)
    panda = load_robot("panda", T_world_robot=default_T_world_robot(H))
    pl = search_base(panda, ee.segments, H, panda.T_world_robot)
    default = next(c for c in pl.ranked if c.origin == "default")
    assert default.failures > 0
    assert pl.chosen.failures == 0 and pl.chosen.origin != "default"
    assert pl.chosen.quality > 0
    js = pl.to_json()
    assert js["why"] and js["runner_ups"] and js["chosen"]["base_xy_yaw"] == [round(v, 3) for v in pl.chosen.xy_yaw]
    # the plan from it is valid and its validity report names the chosen base and why
    plan = plan_demo(traj, wins, FPS, H, PlanSettings(grasp="offset"))
    base = plan.validity["base"]
    assert base["source"] == "search"
    assert plan.valid, plan.validity["problems"]
    assert base["chosen"]["failures"] == 0 and base["why"]
    assert len(base["runner_ups"]) >= 1 and all("quality" in r for r in base["runner_ups"])
    assert base_xy_yaw(plan.T_world_robot) == pytest.approx(base["chosen"]["base_xy_yaw"], abs=1e-3)
    assert any("robot base was placed" in w for w in plan.warnings)


def test_the_users_base_is_never_moved():
    traj, wins = demo([-0.55, -0.30, H + 0.03], [-0.40, -0.05, H + 0.03])
    user = [0.05, 0.40, -90.0]                    # cannot reach this path: the plan says so, the base stays
    plan = plan_demo(traj, wins, FPS, H, PlanSettings(grasp="offset", base_xy_yaw=user))
    assert base_xy_yaw(plan.T_world_robot) == pytest.approx(user, abs=1e-6)
    assert plan.validity["base"]["source"] == "user"
    assert not plan.valid
    assert any(p["kind"] == "unreachable" for p in plan.validity["problems"])
    assert not any("base was" in w for w in plan.warnings)


def test_the_default_stays_when_it_reaches_everything():
    traj, wins = demo([0.05, 0.0, H + 0.03], [-0.10, -0.08, H + 0.03])
    plan = plan_demo(traj, wins, FPS, H, PlanSettings(grasp="offset"))
    assert plan.valid
    base = plan.validity["base"]
    assert base["source"] == "search" and base["chosen"]["failures"] == 0
    # whichever wins, no candidate reaching everything was passed over for one failing
    assert all(r["failures"] >= base["chosen"]["failures"] for r in base["runner_ups"])
    off = plan_demo(traj, wins, FPS, H, PlanSettings(grasp="offset", base_search={"enabled": False}))
    assert base_xy_yaw(off.T_world_robot) == pytest.approx(base_xy_yaw(default_T_world_robot(H)), abs=1e-6)
    assert off.validity["base"]["source"] == "default"
