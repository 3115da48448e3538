"""Generalisation in the object's frame, the far-demo rule, cancelling a fit, and the view's meshes."""

from __future__ import annotations

import numpy as np
import pytest

from studio.dataset.generalize import DemoPath, FitCancelled, GeneralizeSettings, far_demos, generalize
from studio.dataset.object_frame import origin_curve
from studio.dataset.synthetic import OBJECT_XYZ, TARGET_XYZ, shifted_demos, shifted_truth


def _sigma_mm(model) -> float:
    return float(np.mean(np.sqrt(np.trace(model.cov, axis1=1, axis2=2) / 3)) * 1000)


def _rms_mm(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))) * 1000)


def test_origin_curve_is_the_object_then_a_blend_then_the_target():
    o, p = np.array([0.1, 0.0, 0.7]), np.array([0.3, 0.2, 0.7])
    c = origin_curve(30, [[10, 20]], o, p)
    assert np.allclose(c[:11], o) and np.allclose(c[20:], p) and np.allclose(c[15], (o + p) / 2)
    assert np.allclose(origin_curve(5, [[10, 20]], o, p, first=18)[2:], p)     # frames 18..22
    assert np.allclose(origin_curve(4, [], o, p), o)


def test_object_frame_gives_a_tight_model_that_follows_a_new_object_position():
    """Demos whose object and target stand up to 8 cm apart (test seed 23; nothing was tuned on it): in the
    world frame the model is loose and its mean misses a new scene; in the object frame it is tight, and the
    mean put into a scene with the object and target moved again lies within 1 cm of that scene's true path."""
    demos, phases = shifted_demos(6, 0.08, 0.003, seed=23)
    world = generalize(demos, GeneralizeSettings(frame="world", max_components=10))
    obj = generalize(demos, GeneralizeSettings(frame="object", max_components=10))
    assert obj.frame == "object" and world.frame == "world"
    assert _sigma_mm(obj) < 10 and _sigma_mm(world) > 2.5 * _sigma_mm(obj)
    r = [d.id for d in demos].index(obj.reference)
    ref = demos[r]
    # the reference's own scene: the object-frame mean is the reference's path, in world coordinates
    own = shifted_truth(phases[r], ref.windows, ref.object_xyz, ref.target_xyz)
    assert _rms_mm(obj.world_mean(), own[obj.first_frame:obj.first_frame + len(obj.mean)]) < 10
    # a new scene: object and target moved to where no demo had them
    o2, t2 = OBJECT_XYZ + np.array([0.10, -0.07, 0.0]), TARGET_XYZ + np.array([-0.06, 0.10, 0.0])
    truth = shifted_truth(phases[r], ref.windows, o2, t2)[obj.first_frame:obj.first_frame + len(obj.mean)]
    assert _rms_mm(obj.world_mean(o2, t2), truth) < 10
    w = [d.id for d in demos].index(world.reference)
    wtruth = shifted_truth(phases[w], demos[w].windows, o2, t2)[world.first_frame:world.first_frame + len(world.mean)]
    assert _rms_mm(world.world_mean(o2, t2), wtruth) > 50             # the world frame cannot move with it
    js = obj.to_json()
    assert js["frame"] == "object" and np.allclose(js["mean"], obj.world_mean(), atol=1e-4)
    assert np.allclose(js["object_frame"]["object_xyz"], ref.object_xyz, atol=1e-4)


def test_object_frame_needs_the_object_positions():
    demos, _ = shifted_demos(3, seed=5)
    bare = [DemoPath(d.id, d.path, d.windows, d.fps) for d in demos]
    with pytest.raises(Exception, match="no object position.*--frame world"):
        generalize(bare, GeneralizeSettings(frame="object"))


def test_far_demo_rule_needs_both_the_robust_spread_and_the_floor():
    st = GeneralizeSettings()
    assert far_demos({"a": 0.010, "b": 0.011, "c": 0.012, "d": 0.011}, st) == []
    assert far_demos({"a": 0.010, "b": 0.011, "c": 0.012, "d": 0.060}, st) == ["d"]
    # far by MADs but within 2 cm of the median: demos within sensor noise of each other are never flagged
    assert far_demos({"a": 0.0050, "b": 0.0051, "c": 0.0052, "d": 0.015}, st) == []
    assert far_demos({"a": 0.01, "b": 0.09}, st) == []                 # two demos: nothing to compare with


def test_a_cancelled_fit_stops():
    demos, _ = shifted_demos(4, seed=9)
    calls = []

    def cancel() -> bool:
        calls.append(1)
        return len(calls) > 3
    with pytest.raises(FitCancelled):
        generalize(demos, GeneralizeSettings(frame="object"), cancel=cancel)


def test_tube_and_ellipsoid_meshes_are_two_sigma_wide():
    from app.generalize.meshes import ellipsoid_mesh, tube_mesh

    t = np.linspace(0, 1, 20)
    mean = np.c_[t, 0.2 * t, np.zeros_like(t)]
    cov = np.repeat((0.01 ** 2 * np.eye(3))[None], len(t), axis=0)
    v, f = tube_mesh(mean, cov, sigmas=2.0, sides=12)
    assert v.shape == (20 * 12, 3) and f.shape == (2 * 19 * 12, 3) and f.max() < len(v)
    r = np.linalg.norm(v.reshape(20, 12, 3) - mean[:, None], axis=2)
    assert np.allclose(r, 0.02, atol=1e-9)                             # isotropic 1 cm -> 2 cm ring
    c = np.diag([0.03, 0.01, 0.005]) ** 2
    v, f = ellipsoid_mesh(np.array([1.0, 2.0, 3.0]), c, sigmas=2.0)
    ext = v.max(axis=0) - v.min(axis=0)
    assert np.allclose(ext, [0.12, 0.04, 0.02], rtol=0.03) and f.max() < len(v)


@pytest.mark.slow
def test_rendered_demos_object_positions_from_depth_and_a_tighter_object_frame(tmp_path):
    """Three rendered pick_place demos (seeds 0-2: object and place at different spots): the object and
    target positions estimated from depth lie within 1.5 cm of the ground truth, and the object frame's
    model is tighter than the world frame's."""
    import shutil

    from test_dataset import small_demo

    from studio.dataset.model_plan import load_paths
    from studio.io import open_bundle
    from studio.sim.scene import scene_args_from_ground_truth
    from studio.sim.verdict import demo_from_ground_truth

    root = tmp_path / "ds"
    root.mkdir()
    for s in (0, 1, 2):
        shutil.copytree(small_demo("pick_place", s), root / f"pick-{s}")
    paths, task, skipped = load_paths(root, tmp_path / "work", frame="object")
    assert task == "pick_place" and skipped == [] and len(paths) == 3
    for d in paths:
        gt = open_bundle(root / d.id).ground_truth()
        obj = scene_args_from_ground_truth(gt)["T_world_object"][:3, 3]
        place = np.asarray(demo_from_ground_truth(gt)["place_position"], float)
        assert np.linalg.norm(d.object_xyz[:2] - obj[:2]) < 0.015, (d.id, d.object_xyz, obj)
        assert np.linalg.norm(d.target_xyz[:2] - place[:2]) < 0.015, (d.id, d.target_xyz, place)
    world = generalize(paths, GeneralizeSettings(frame="world", max_components=6))
    obj = generalize(paths, GeneralizeSettings(frame="object", max_components=6))
    assert _sigma_mm(obj) < 0.7 * _sigma_mm(world)


def test_generalize_cli_needs_out_or_view(tmp_path):
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    env = {**os.environ, "PYTHONPATH": str(root)}
    r = subprocess.run([sys.executable, "-m", "app.cli", "generalize", str(tmp_path)], capture_output=True, text=True,
                       cwd=root, env=env, timeout=120)
    assert r.returncode == 2 and "needs --out MODEL.json" in r.stderr and "--view" in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
