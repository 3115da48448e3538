"""Rigid objects of other shapes and sizes: the simulated scene holds them, and a seated grasp keeps them.

Cubes, cylinders (a can, a mug with its handle, a bottle) and spheres of several sizes, picked top-down
by a scripted Panda plan (:mod:`benchmarks.scripted`) at the depth :func:`studio.grasps.depth.seat_grasp`
chooses, must be lifted, carried and put down by the verdict of issue 4. A ball held just below its top
(the depth that made a smooth object slip out) is squeezed out: the test shows the cause it guards.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.errors import SettingsError  # noqa: E402
from studio.grasps import GripperGeometry  # noqa: E402
from studio.grasps.depth import seat_grasp, seated_height  # noqa: E402
from studio.robot.models import load_robot  # noqa: E402
from studio.sim import build_sim_scene, execute  # noqa: E402
from studio.sim.scene import rigid_mass  # noqa: E402
from benchmarks.scripted import pick_place_plan  # noqa: E402
from studio.sim.verdict import judge  # noqa: E402
from studio.transforms import make_T, rot_z  # noqa: E402

H = 0.75
G = GripperGeometry.panda()
PLACE = [-0.12, -0.08]


@pytest.fixture(scope="module")
def panda():
    return load_robot("panda")


def _pick(panda, shape: str, size: list[float], depth_below_top: float):
    sc = build_sim_scene(panda, "pick_place", H, make_T(rot_z(0.3), [0.05, 0.0, H]), size, {"shape": shape})
    (t, q, g), demo = pick_place_plan(sc, PLACE, grasp_depth=depth_below_top)
    run = execute(sc, t, q, g)
    return sc, run, judge(run, "pick_place", demo)


def _seated_depth(size) -> float:
    """How far below the object's top :func:`seated_height` puts the grasp centre (m)."""
    return size[2] - (seated_height(size[2], H, G) - H)


CASES = [("cube", [0.03] * 3), ("cube", [0.06] * 3), ("cylinder", [0.04, 0.04, 0.10]),
         ("cylinder", [0.07, 0.07, 0.12]), ("cup", [0.091, 0.07, 0.074]), ("sphere", [0.04] * 3),
         ("sphere", [0.06] * 3), ("sphere", [0.075] * 3)]


@pytest.mark.parametrize("shape,size", CASES, ids=[f"{s}-{int(z[1] * 1000)}mm" for s, z in CASES])
def test_rigid_shapes_held_by_a_seated_grasp(panda, shape, size):
    sc, run, v = _pick(panda, shape, size, _seated_depth(size))
    assert sc.model.body_subtreemass[sc.object_body] == pytest.approx(rigid_mass(shape, size), rel=1e-6)
    assert v.success, (shape, size, v.reasons)
    assert v.lift_height >= 0.05 and not v.dropped
    held = run.finger_force[run.gripper_cmd > 0.99]
    assert held.min() > 3.0                                      # squeezed from both sides the whole time


def test_a_ball_held_near_its_top_slips_out(panda):
    size = [0.06] * 3
    _, _, v = _pick(panda, "sphere", size, 0.02)                  # 2 cm below the top: above the equator
    assert not v.success and v.dropped, v.reasons
    assert _seated_depth(size) > 0.025                             # the seated grasp goes to the equator


def test_seat_grasp_lowers_top_down_grasps_only():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-0.03, -0.03, H], [0.03, 0.03, H + 0.06], size=(500, 3))
    down = make_T(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, H + 0.05])
    T, lowered = seat_grasp(down, pts, H, G)
    assert lowered > 0.01 and T[2, 3] == pytest.approx(down[2, 3] - lowered)
    h = float(np.quantile(pts[:, 2], 0.95)) - H
    # the pads' middle at mid-height unless the palm would touch the top: it stays above it
    assert T[2, 3] + G.finger_depth_m - G.tip_offset_m >= H + h
    assert T[2, 3] - G.tip_offset_m > H                            # the finger tips above the table
    np.testing.assert_allclose(T[:3, :3], down[:3, :3])
    low = down.copy()
    low[2, 3] = H + 0.02
    assert seat_grasp(low, pts, H, G)[1] == 0.0                    # never raised
    side = make_T(np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float), [0.0, 0.0, H + 0.05])
    assert seat_grasp(side, pts, H, G)[1] == 0.0                   # a side grasp keeps its height
    assert seat_grasp(down, None, H, G)[1] == 0.0


def test_unknown_shape_is_a_settings_error(panda):
    with pytest.raises(SettingsError, match="unknown object shape"):
        build_sim_scene(panda, "pick_place", H, make_T(np.eye(3), [0.05, 0.0, H]), [0.05] * 3, {"shape": "donut"})
