"""A round rigid object that fits the gripper is grasped across its body, not by a chord near its wall.

MuJoCo shows the cause: a 6.5 cm mug (wide test demo 2002's size) squeezed top-down along a chord 2.5 cm
off its axis slips out at lift-off; the same squeeze through its axis carries it. The choice
(:func:`studio.grasps.choice.across_body`) picks the grasp through the axis estimated from a one-sided
point cloud, and leaves the ranking alone for an object wider than the gripper.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.grasps.choice import across_body, body_centre, line_distance  # noqa: E402
from benchmarks.scripted import top_down  # noqa: E402
from studio.transforms import make_T, rot_z  # noqa: E402

H = 0.75
MUG = [0.085, 0.0654, 0.0687]          # with its handle along +x; body 6.5 cm across
YAW = 0.3


@dataclass
class _Cand:
    T_world_grasp: np.ndarray
    score: float


def _mug_cloud(r: float, h: float, centre=(0.05, 0.0), seed: int = 0) -> np.ndarray:
    """What a camera at -y, above, sees of a mug: the near half of its wall and the full rim (world m)."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(np.pi, 2 * np.pi, 1500)                  # the near (-y) half of the wall
    z = rng.uniform(H, H + h, 1500)
    wall = np.column_stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), z])
    b = rng.uniform(0, 2 * np.pi, 600)
    rim = np.column_stack([centre[0] + r * np.cos(b), centre[1] + r * np.sin(b), np.full(600, H + h)])
    return np.vstack([wall, rim])


def test_the_footprint_centre_is_the_axis_of_a_one_sided_cloud():
    pts = _mug_cloud(0.0327, 0.069)
    c, ext = body_centre(pts)
    assert np.linalg.norm(c - [0.05, 0.0]) < 0.004, c
    assert np.linalg.norm(pts[:, :2].mean(axis=0) - [0.05, 0.0]) > 0.008     # the mean leans to the camera
    assert np.allclose(ext, 0.065, atol=0.006)


def test_across_the_body_is_chosen_when_it_fits_and_not_when_it_does_not():
    centre = np.array([0.05, 0.0])
    chord = _Cand(top_down(np.r_[centre + [0.0, -0.025], H + 0.04], np.pi / 2), 0.67)   # closing along x, 2.5 cm off
    body = _Cand(top_down(np.r_[centre + [0.004, 0.0], H + 0.04], 0.0), 0.60)
    assert line_distance(chord.T_world_grasp, centre) == pytest.approx(0.025, abs=1e-6)
    k, why = across_body([chord, body], _mug_cloud(0.0327, 0.069), 0.08)
    assert k == 1 and "across its body" in why
    k, why = across_body([chord, body], _mug_cloud(0.057, 0.12), 0.08)      # an 11.4 cm mug: wider than 8 cm
    assert k == 0 and why is None
    assert across_body([], None, 0.08) == (0, None)


def _pick_mug(offset_obj_xy):
    from studio.robot.models import load_robot
    from studio.sim import build_sim_scene, execute
    from benchmarks.scripted import pick_place_plan
    from studio.sim.verdict import judge

    sc = build_sim_scene(load_robot("panda"), "pick_place", H, make_T(rot_z(YAW), [0.05, 0.0, H]), MUG,
                         {"shape": "cup"})
    off = rot_z(YAW)[:2, :2] @ np.asarray(offset_obj_xy, float)
    (t, q, g), demo = pick_place_plan(sc, [-0.12, -0.08], grasp_depth=0.035, grasp_offset_xy=off)
    return judge(execute(sc, t, q, g), "pick_place", demo)


def test_a_mug_squeezed_along_a_chord_slips_and_across_its_body_holds():
    chord = _pick_mug([-0.025, 0.0])          # closing along the mug's y, 2.5 cm behind its axis
    assert not chord.success, chord.reasons
    body = _pick_mug([0.0, 0.0])
    assert body.success, body.reasons
