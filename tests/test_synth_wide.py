"""The wide synthetic distribution: conditions drawn and forced, the interactions' ground truth, determinism."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.errors import SettingsError  # noqa: E402
from studio.io import open_bundle  # noqa: E402
from studio.synth import generate  # noqa: E402
from studio.synth.conditions import CONDITIONS, HAND_LENGTH_M, TEST_SEEDS, TUNING_SEEDS, draw  # noqa: E402

FRAMES = 45
SIZE = dict(width=192, height=144)


def test_seed_ranges_are_disjoint():
    assert not set(TUNING_SEEDS) & set(TEST_SEEDS)
    assert len(TEST_SEEDS) >= 60


def test_draw_is_deterministic_and_varies():
    assert draw("pick_place", 2001) == draw("pick_place", 2001)
    many = [draw("pick_place", s) for s in TEST_SEEDS]
    assert len({c.shape for c in many}) == 4 and len({c.approach for c in many}) == 3
    assert {c.interaction for c in many} == {"grasp", "push", "pass"}
    r = np.array([c.size_ratio for c in many])
    el = np.array([c.elevation_deg for c in many])
    assert r.min() < 0.4 and r.max() > 1.4 and el.min() < 20 and el.max() > 80
    # every named condition that applies to pick_place occurs among the test seeds
    seen = {n for c in many for n in c.names()}
    assert {n for n, c in CONDITIONS.items() if "pick_place" in c.tasks} <= seen
    boxes = {n for s in TEST_SEEDS for n in draw("box_open", s).names()}
    assert {n for n, c in CONDITIONS.items() if "box_open" in c.tasks} <= boxes


def test_forced_conditions_hold():
    c = draw("pick_place", 1005, ["small_object", "steep_camera", "approach_front", "push", "cup", "distractor"])
    assert 0.3 <= c.size_ratio < 0.55 and c.elevation_deg >= 65 and c.approach == "front"
    assert c.interaction == "push" and c.shape == "cup" and c.distractors >= 1
    assert {"small_object", "steep_camera", "approach_front", "push", "cup", "distractor"} <= set(c.names())
    assert draw("box_open", 1005, ["box_raised"]).box_riser_m >= 0.05


@pytest.mark.parametrize("task, force, message", [
    ("pick_place", ["tiny"], "unknown condition 'tiny'"),
    ("pick_place", ["small_object", "large_object"], "contradict"),
    ("box_open", ["push"], "does not apply to box_open"),
    ("tongs", [], "wide distribution covers"),
    ("pick_place", ["slide", "pass"], "contradict|cannot be combined"),
])
def test_bad_conditions_give_clear_errors(task, force, message, tmp_path):
    with pytest.raises(SettingsError, match=message):
        generate(task, tmp_path / "x", seed=1000, frames=30, wide=True, conditions=force, **SIZE)
    assert not (tmp_path / "x").exists()


@pytest.fixture(scope="module")
def wide(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("wide")
    cases = {"grasp": ("pick_place", 1001, ["small_object", "cup", "grasp", "approach_left", "idle_hand"]),
             "push": ("pick_place", 1002, ["push", "toy"]),
             "pass": ("pick_place", 1003, ["pass", "bottle", "large_object"]),
             "box": ("box_open", 1004, ["box_raised", "steep_camera", "approach_front"])}
    return {k: generate(task, root / k, seed=seed, frames=FRAMES, wide=True, conditions=force, **SIZE)
            for k, (task, seed, force) in cases.items()}


def _gt(p: Path) -> dict:
    return json.loads((p / "ground_truth.json").read_text())


def _check_windows(gt: dict) -> None:
    d = np.array(gt["hand_object_distance"])
    flags = d <= gt["contact_distance_m"]
    for s, e in gt["contact_windows"]:
        assert flags[s:e + 1].all() and (s == 0 or not flags[s - 1]) and (e == len(d) - 1 or not flags[e + 1])
    assert flags.sum() == sum(e - s + 1 for s, e in gt["contact_windows"])


def test_wide_bundle_records_its_conditions(wide):
    b = open_bundle(wide["grasp"], deep=True)
    gt = b.ground_truth()
    c = gt["conditions"]
    assert {"small_object", "cup", "approach_left", "idle_hand"} <= set(c["names"]) and c["seed"] == 1001
    assert set(b.meta.extra["synth_conditions"]) == set(c["names"])
    assert gt["interaction"] == "grasp" and "render_seconds" not in gt
    assert json.loads((wide["grasp"] / "render_stats.json").read_text())["render_seconds"] > 0
    # the object's size relative to this hand is the drawn ratio
    extent = gt["scene"]["object"]["extent"]
    assert extent / (HAND_LENGTH_M * gt["scene"]["hand_scale"]) == pytest.approx(c["size_ratio"], rel=1e-3)


def test_grasp_has_one_window_and_lifts(wide):
    gt = _gt(wide["grasp"])
    _check_windows(gt)
    assert len(gt["contact_windows"]) == 1
    s, e = gt["contact_windows"][0]
    z = np.array([np.array(T)[2, 3] for T in gt["T_world_object"]])
    assert z[:s].max() == pytest.approx(gt["table_height"]) and z[s:e + 1].max() - gt["table_height"] > 0.08
    # the camera sees the object at the start and the hand while it holds the object
    assert gt["object_box"][0] is not None and all(gt["hand_box"][k] is not None for k in range(s, e + 1))


def test_push_moves_the_object_along_the_table(wide):
    gt = _gt(wide["push"])
    _check_windows(gt)
    assert gt["interaction"] == "push" and len(gt["contact_windows"]) == 1
    P = np.array([np.array(T)[:3, 3] for T in gt["T_world_object"]])
    assert np.allclose(P[:, 2], P[0, 2]) and np.linalg.norm(P[-1, :2] - P[0, :2]) > 0.07
    s, e = gt["contact_windows"][0]
    moving = np.flatnonzero(np.linalg.norm(np.diff(P[:, :2], axis=0), axis=1) > 1e-6) + 1
    assert s <= moving.min() and moving.max() <= e + 1     # it only moves while the hand touches it


def test_pass_never_touches(wide):
    gt = _gt(wide["pass"])
    assert gt["interaction"] == "pass" and gt["contact_windows"] == []
    assert min(gt["hand_object_distance"]) > 0.005
    P = np.array([np.array(T)[:3, 3] for T in gt["T_world_object"]])
    assert np.ptp(P, axis=0).max() == 0


def test_box_on_a_riser_opens(wide):
    gt = _gt(wide["box"])
    _check_windows(gt)
    c = gt["conditions"]
    assert c["box_riser_m"] >= 0.05
    base = np.array(gt["T_world_object"][0])[2, 3]
    assert base == pytest.approx(gt["table_height"] + c["box_riser_m"], abs=1e-6)
    assert gt["scene"]["object"]["size"] == pytest.approx(c["box_size_m"])
    lid = np.array(gt["lid_angle"])
    assert lid[0] == 0 and lid[-1] > np.radians(95) and len(gt["contact_windows"]) == 1


def test_same_wide_seed_gives_identical_files(wide, tmp_path):
    again = generate("pick_place", tmp_path / "again", seed=1002, frames=FRAMES, wide=True, conditions=["push", "toy"],
                     **SIZE)
    assert (again / "ground_truth.json").read_bytes() == (wide["push"] / "ground_truth.json").read_bytes()
    assert (again / "meta.json").read_bytes() == (wide["push"] / "meta.json").read_bytes()
    assert (again / "depth" / "000020.png").read_bytes() == (wide["push"] / "depth" / "000020.png").read_bytes()


def test_cli_forces_conditions_and_refuses_bad_ones(tmp_path, capsys):
    from app.cli import main

    assert main(["synth", "pick_place", "--out", str(tmp_path / "bad"), "--condition", "small_object,huge"]) == 2
    err = capsys.readouterr()
    assert "unknown condition 'huge'" in err.out + err.err and not (tmp_path / "bad").exists()
    assert main(["synth", "pick_place", "--out", str(tmp_path / "ok"), "--seed", "1007", "--frames", "30",
                 "--width", "160", "--height", "120", "--condition", "pass,far_camera"]) == 0
    gt = _gt(tmp_path / "ok")
    assert gt["interaction"] == "pass" and gt["contact_windows"] == [] and "far_camera" in gt["conditions"]["names"]
    assert "conditions:" in capsys.readouterr().out


@pytest.mark.parametrize("seed, shape", [(1020, "cube"), (1021, "cup"), (1022, "bottle"), (1023, "toy"), (1024, "toy")])
def test_a_large_object_is_never_touched_by_a_pass_nor_before_a_grasp(seed, shape):
    """The hand waits above a large object, not inside it (poses only, no rendering)."""
    import mujoco

    from studio.synth.interactions import _geoms_of, _obj_geoms
    from studio.synth.mjutil import min_distance
    from studio.synth.tasks import CONTACT_DISTANCE, apply_state
    from studio.synth.wide import build_wide

    for interaction in ("pass", "grasp"):
        c = draw("pick_place", seed, [interaction, "large_object", shape])
        sc, model, script, _ = build_wide("pick_place", seed, 160, 120, c)
        data = mujoco.MjData(model)
        states = script(sc, model, data, 60, 30.0)
        hand = [g for g in _geoms_of(model, "hand_") if model.geom(g).name != "hand_forearm"]
        obj = _obj_geoms(model, "object")
        for st in states:
            apply_state(model, data, st)
            d = min_distance(model, data, hand, obj, 0.1)
            if interaction == "pass" or st.phase in ("rest", "reach", "withdraw", "rest2"):
                assert d > 0.002, (interaction, st.phase)
            elif st.phase in ("settle", "carry", "settle2"):
                assert d <= CONTACT_DISTANCE, (st.phase, d)         # held all the way


@pytest.mark.parametrize("seed, shape, size", [(1030, "toy", "small_object"), (1031, "cup", "small_object"),
                                               (1032, "cube", "large_object"), (1033, "bottle", "large_object")])
def test_a_push_touches_during_the_whole_push(seed, shape, size):
    """The open hand meets the object's back and stays on it while both move (poses only, no rendering)."""
    import mujoco

    from studio.synth.interactions import _geoms_of, _obj_geoms
    from studio.synth.mjutil import min_distance
    from studio.synth.tasks import CONTACT_DISTANCE, apply_state
    from studio.synth.wide import build_wide

    c = draw("pick_place", seed, ["push", shape, size])
    sc, model, script, _ = build_wide("pick_place", seed, 160, 120, c)
    data = mujoco.MjData(model)
    states = script(sc, model, data, 60, 30.0)
    hand = [g for g in _geoms_of(model, "hand_") if model.geom(g).name != "hand_forearm"]
    obj = _obj_geoms(model, "object")
    pushing = [st for st in states if st.phase == "push"]
    assert pushing
    for st in pushing:
        apply_state(model, data, st)
        assert min_distance(model, data, hand, obj, 0.1) <= CONTACT_DISTANCE
