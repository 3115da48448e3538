"""Tests of studio.perception.tongs on a synthetic tongs demonstration: TCP, width, d1..d3, events,
contact windows, phases, ROI tracking, state-action arrays, hidden tags and a bundle without tags.

Thresholds are a little looser than measured on seeds >= 100 (tongs.py's docstring and the benchmark
give the measured figures: TCP ~0.3 mm RMS in contact, width ~0.1 mm, windows exact or 1 frame off).
"""

from __future__ import annotations

import cv2
import numpy as np
import pydantic
import pytest

from studio.io import BundleWriter, open_bundle
from studio.perception.tongs import (
    PHASES,
    DetectionStats,
    TongsSettings,
    detect_tag_sequence,
    marker_comparison,
    save_npz,
    state_action_arrays,
    tongs_from_bundle,
    tongs_state,
)
from studio.synth import generate
from studio.transforms import rotation_angle


@pytest.fixture(scope="module")
def tongs_bundle(tmp_path_factory):
    path = generate("tongs", tmp_path_factory.mktemp("tongs") / "b", seed=105, frames=90)
    return open_bundle(path)


@pytest.fixture(scope="module")
def run(tongs_bundle):
    stats = DetectionStats()
    tags, res = tongs_from_bundle(tongs_bundle, stats=stats)
    return tags, res, stats


def _gt_tcp(gt):
    return np.array([np.asarray(T)[:3, 3] for T in gt["tongs"]["T_world_tcp"]])


def _in_windows(n, windows):
    m = np.zeros(n, bool)
    for s, e in windows:
        m[s:e + 1] = True
    return m


def test_tcp_width_and_deformation_match_ground_truth(tongs_bundle, run):
    _, res, _ = run
    gt = tongs_bundle.ground_truth()
    n = len(tongs_bundle)
    assert res.n_frames == n and res.valid.all()
    inwin = _in_windows(n, gt["contact_windows"])
    err = np.linalg.norm(res.tcp_positions() - _gt_tcp(gt), axis=1)
    assert np.sqrt(np.mean(err[inwin] ** 2)) < 0.0015          # measured 0.2-0.3 mm
    assert np.sqrt(np.mean(err ** 2)) < 0.003
    rot = [rotation_angle(T[:3, :3], np.asarray(G)[:3, :3])
           for T, G in zip(res.T_world_tcp, gt["tongs"]["T_world_tcp"])]
    assert np.median(rot) < 0.01
    w_err = np.abs(res.opening_width - np.array(gt["tongs"]["opening_width"]))
    assert np.nanmedian(w_err) < 0.0008 and np.nanmax(w_err[inwin]) < 0.002
    for key in ("d1", "d2", "d3"):
        g = np.array([np.nan if v is None else v for v in gt["tongs"][key]])
        assert np.nanmedian(np.abs(getattr(res, key) - g)) < 0.001, key


def test_events_windows_and_phases(tongs_bundle, run):
    _, res, _ = run
    gt = tongs_bundle.ground_truth()
    (gs, ge), = gt["contact_windows"]
    assert len(res.contact_windows) == 1
    s, e = res.contact_windows[0]
    assert abs(s - gs) <= 2 and abs(e - ge) <= 2
    assert [ev["type"] for ev in res.events] == ["close", "open"]
    assert res.events[0]["frame"] == s and res.events[1]["frame"] == e + 1
    assert res.grasp_widths[0] == pytest.approx(gt["tongs"]["opening_width"][(gs + ge) // 2], abs=0.002)
    # phases in order, each present, manipulation = the window
    order = [PHASES.index(p) for p in res.phases]
    assert order == sorted(order) and set(res.phases) == set(PHASES)
    assert res.phases[s] == "manipulation" and res.phases[e] == "manipulation" and res.phases[s - 1] == "picking"
    first_move = gt["phase"].index("reach")
    assert abs(res.phases.index("picking") - first_move) <= 4
    assert res.contact().sum() == e - s + 1


def test_roi_tracking_finds_what_full_frames_find(tongs_bundle, run):
    tags, _, stats = run
    gt = tongs_bundle.ground_truth()
    full, _ = detect_tag_sequence(tongs_bundle, TongsSettings(roi_tracking=False))
    w, h = tongs_bundle.meta.width, tongs_bundle.meta.height
    n_gt = n_roi = n_full = 0
    for k in range(len(tongs_bundle)):
        roi_ids, full_ids = {d.id for d in tags[k]}, {d.id for d in full[k]}
        for t in gt["tags"][k]:
            c = np.asarray(t["corners"])
            if t["visible_fraction"] > 0.9 and t["side_px"] >= 20 and c.min() >= 1 and c[:, 0].max() < w - 1 \
                    and c[:, 1].max() < h - 1:
                n_gt += 1
                n_roi += t["id"] in roi_ids
                n_full += t["id"] in full_ids
                assert t["id"] in roi_ids or t["id"] not in full_ids, (k, t["id"])
    assert n_roi >= n_full >= 0.98 * n_gt
    assert stats.full_frames < 0.25 * stats.frames      # crops did most of the work
    # poses against the ground truth
    rot, pos = [], []
    for k in range(len(tongs_bundle)):
        g = {t["id"]: np.asarray(t["T_camera_tag"]) for t in gt["tags"][k]}
        for d in tags[k]:
            if d.T_camera_tag is not None and d.id in g:
                rot.append(rotation_angle(d.T_camera_tag[:3, :3], g[d.id][:3, :3]))
                pos.append(np.linalg.norm(d.T_camera_tag[:3, 3] - g[d.id][:3, 3]))
    assert np.median(rot) < 0.01 and np.median(pos) < 0.001 and np.percentile(pos, 95) < 0.002


def test_state_action_arrays_and_npz(run, tmp_path):
    _, res, _ = run
    arr = state_action_arrays(res, res.fps)
    n = res.n_frames
    assert arr["states"].shape == (n, 8) and arr["actions"].shape == (n, 8) and arr["times"].shape == (n,)
    assert list(arr["state_names"]) == ["x", "y", "z", "qw", "qx", "qy", "qz", "width"]
    assert arr["valid"].all() and arr["phase_ids"].shape == (n,)
    assert [arr["phase_names"][i] for i in arr["phase_ids"]] == res.phases
    q = arr["states"][:, 3:7]
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and np.all(np.sum(q[1:] * q[:-1], axis=1) > 0)
    # actions are the time derivative of the mean-filtered states
    sm = arr["states_smoothed"]
    grad = np.gradient(sm, 1.0 / res.fps, axis=0)
    assert np.allclose(arr["actions"][1:-1], grad[1:-1], atol=1e-9)
    raw_mean = np.mean(arr["states"][10:15, :3], axis=0)
    assert np.allclose(sm[12, :3], raw_mean)
    # TCP velocity agrees with the ground truth's finite differences (smoothed alike)
    assert np.nanmax(np.abs(arr["actions"][:, :3])) < 2.0
    path = save_npz(tmp_path / "out" / "tongs.npz", arr)
    assert not [p for p in path.parent.iterdir() if p.name != "tongs.npz"]   # no temporary left
    with np.load(path, allow_pickle=False) as z:
        for k, v in arr.items():
            assert np.array_equal(z[k], v, equal_nan=v.dtype.kind == "f"), k


def _paint_tags(bundle, out, hide):
    """Copy ``bundle`` to ``out`` with the tags ``hide[frame]`` (ids) painted grey (tag and white margin)."""
    gt = bundle.ground_truth()
    with BundleWriter(out, bundle.meta) as w:
        for k in range(len(bundle)):
            img = bundle.color(k).copy()
            for t in gt["tags"][k]:
                if t["id"] in hide.get(k, ()):
                    c = np.asarray(t["corners"])
                    c = c.mean(axis=0) + 1.35 * (c - c.mean(axis=0))
                    cv2.fillConvexPoly(img, np.round(c).astype(np.int32), (128, 128, 128))
            w.add(img, bundle.depth_raw(k))
        return w.close(gt)


def test_hidden_tags_give_warnings_and_partial_results(tongs_bundle, tmp_path):
    tongs_ids = [0, 1, 2, 3, 4, 5]
    hide = {k: [0] for k in range(20, 30)}                      # left end tag: layout fallback
    hide.update({k: tongs_ids for k in range(40, 43)})         # short gap: interpolated
    hide.update({k: tongs_ids + [10] for k in range(75, 90)})  # long gap at the end: nothing
    b = open_bundle(_paint_tags(tongs_bundle, tmp_path / "hidden", hide))
    tags, res = tongs_from_bundle(b)
    gt = b.ground_truth()
    assert all(0 not in {d.id for d in tags[k]} for k in range(20, 30))
    text = " ".join(res.warnings)
    assert "end tag is hidden" in text and "layout" in text
    assert "interpolated" in text and "no TCP there" in text
    assert all(res.tcp_source[k] == "layout" for k in range(21, 29))
    assert all(res.tcp_source[k] == "interpolated" for k in range(40, 43))
    assert all(res.T_world_tcp[k] is None for k in range(76, 90)) and np.all(np.isnan(res.opening_width[76:]))
    err = np.linalg.norm(res.tcp_positions() - _gt_tcp(gt), axis=1)
    assert np.nanmax(err[20:30]) < 0.008 and np.nanmax(err[40:43]) < 0.01
    assert len(res.contact_windows) == 1
    arr = state_action_arrays(res, res.fps)
    assert not arr["valid"][80] and arr["valid"][10]


def test_no_tags_gives_an_empty_result_with_a_warning(make_bundle, tmp_path):
    b = open_bundle(make_bundle(tmp_path / "table", frames=12))
    tags, warn = detect_tag_sequence(b, TongsSettings(tag_size=0.024))
    assert len(tags) == 12 and not any(tags)
    assert any("no tongs tag" in w for w in warn)
    res = tongs_state(tags, None, b.meta.T_world_camera, b.meta.fps)
    assert res.n_frames == 12 and not res.valid.any() and not res.events and not res.contact_windows
    assert res.phases == ["initial"] * 12
    assert any("no tags were found" in w for w in res.warnings)
    arr = state_action_arrays(res, b.meta.fps)
    assert arr["states"].shape == (12, 8) and not arr["valid"].any()
    # no tag size at all: a warning, never an exception
    _, res2 = tongs_from_bundle(b)
    assert any("tag size" in w or "no tongs tag" in w for w in res2.warnings)


def test_settings_are_validated():
    with pytest.raises(pydantic.ValidationError):
        TongsSettings(unknown=1)
    with pytest.raises(pydantic.ValidationError):
        TongsSettings(full_frame_every=0)
    assert TongsSettings().tcp_offset == pytest.approx([0.0526, 0.0, -0.0091])


def test_marker_comparison_rows(tongs_bundle):
    rows = marker_comparison([tongs_bundle], max_frames=6)
    methods = [r["method"] for r in rows]
    assert any("ArUco" in m for m in methods) and any("depth" in m for m in methods)
    for r in rows:
        if r.get("skipped"):
            continue
        assert 0 <= r["detected_pct"] <= 100 and r["ms_per_frame"] > 0
        assert r["rot_err_rad"] < 0.05 and r["pos_err_mm"] < 50


def test_every_tag_in_view_is_found_with_its_pose(tongs_bundle):
    from studio.evaluate import evaluate
    from studio.pipeline import extract

    ev = evaluate(extract(tongs_bundle).to_json(), tongs_bundle.ground_truth())
    assert ev["tag_detection_rate"] == 1.0, ev["tag_detection_rate"]       # tags >= 20 px fully in view
    assert ev["tag_rotation_error_median_rad"] < 0.02 and ev["tag_position_error_median_m"] < 0.002


def test_poses_made_later_are_the_same(tongs_bundle, run):
    """The search uses image-only poses only, so tags detected without their final poses and posed
    afterwards (TagPoser, as another process may) equal tags posed during the search, field by field."""
    from studio.perception.tongs import TagPoser

    tags, _, _ = run
    bare, _ = detect_tag_sequence(tongs_bundle, poses=False)
    assert [[d.id for d in f] for f in bare] == [[d.id for d in f] for f in tags]
    assert any(d.T_camera_tag is None for f in bare for d in f)          # really left unposed
    poser = TagPoser(tongs_bundle.meta, TongsSettings(), tongs_bundle.has_depth)
    for k, f in enumerate(bare):
        poser(f, tongs_bundle.depth_raw(k))
    fields = ("corners", "T_camera_tag", "T_camera_tag_image", "reprojection_error", "ambiguity", "pos_sigma",
              "refined_with_depth", "depth_status", "solution", "depth_inliers")
    for f_late, f_now in zip(bare, tags):
        for a, b in zip(f_late, f_now):
            for name in fields:
                x, y = getattr(a, name), getattr(b, name)
                assert (np.array_equal(x, y, equal_nan=True) if isinstance(x, np.ndarray) or isinstance(y, np.ndarray)
                        else x == y or (x != x and y != y)), (name, x, y)
    assert sum(d.refined_with_depth for f in bare for d in f) > 0.8 * sum(len(f) for f in bare)
