"""The 3D contact model: the hand-object gap from depth, the touch states, and the judged kinds (grasp /
push / pass-over) with their cue and confidence, on hand-made depth and signals; and on a rendered
demonstration against the box model."""

from __future__ import annotations

import os

import numpy as np
import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from studio.perception.contact import (CameraPlane, ContactInputs, ContactSettings, DepthBlobHands,  # noqa: E402
                                       ObjectMask, ProximityTrack, contact_windows, contacts_3d,
                                       proximity_track)
from studio.perception.contact.decide import candidate_windows, kind_of, touch_states  # noqa: E402

F = 500.0
K = np.array([[F, 0, 320.0], [0, F, 240.0], [0, 0, 1]])
TABLE_Z = 1.0            # a camera looking straight down at a table 1 m away


def _scene_depth(hand_z: float, hand_u: float, obj_h: float = 0.05):
    """A top-down depth image: the table at 1 m, a 40 px object ``obj_h`` tall at [300, 220, 340, 260], and a
    hand block 60 px wide at camera depth ``hand_z`` centred at column ``hand_u`` (covering the object's left
    half when near it). Returns depth, hand box, object box and the object's mask."""
    d = np.full((480, 640), TABLE_Z, np.float32)
    ob = [300.0, 220.0, 340.0, 260.0]
    d[220:260, 300:340] = TABLE_Z - obj_h
    hb = [hand_u - 30, 210.0, hand_u + 30, 270.0]
    hx0, hx1 = int(hand_u - 30), int(hand_u + 30)
    d[210:270, hx0:hx1] = hand_z
    mask = np.zeros((40, 40), bool)
    vis = np.ones(640, bool)
    vis[hx0:hx1] = False
    mask[:, vis[300:340]] = True
    return d, hb, ob, ObjectMask(mask, 300, 220)


PLANE = CameraPlane(normal=np.array([0.0, 0.0, -1.0]), d=TABLE_Z)     # height = 1 m - z


def _gap(hand_z: float, hand_u: float, with_mask: bool = True) -> float:
    d, hb, ob, m = _scene_depth(hand_z, hand_u)
    hands = DepthBlobHands(lambda k: d, K, [hb], [hand_z], PLANE, 0.08, 0.008, 2)
    tr = proximity_track(lambda k: d, K, hands, [hb], [ob], PLANE, 0.008, 2, object_masks=[m if with_mask else None])
    return float(tr.gap_m[0])


def test_camera_plane_from_world_gives_heights_above_the_table():
    from studio.perception.geometry import TablePlane

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0])         # camera looking down: its z is world -z
    T[2, 3] = 1.0
    plane = CameraPlane.from_world(TablePlane(np.array([0.0, 0, 1]), 0.0, 0.0, 1.0), T)
    assert plane.height(np.array([0.0, 0.0, 0.95])) == pytest.approx(0.05)


def test_gap_is_the_metric_distance_between_hand_and_object_points():
    # the hand resting on the object's top (same depth as its top): touching
    assert _gap(TABLE_Z - 0.05, 300.0) < 0.01             # the points are thinned to ~1 cm apart
    # 4 cm above it: the gap is ~4 cm whatever the boxes' overlap in the image
    assert _gap(TABLE_Z - 0.09, 300.0) == pytest.approx(0.04, abs=0.004)
    # beside the object in the image, far in x: the boxes are apart
    assert np.isinf(_gap(TABLE_Z - 0.05, 100.0))


def test_without_a_mask_a_hand_covering_the_object_leaves_the_gap_unknown():
    assert np.isnan(_gap(TABLE_Z - 0.05, 300.0, with_mask=False))


def _track(gaps, centre, top, enclosure=None):
    return ProximityTrack(np.asarray(gaps, float), np.asarray(centre, float), np.asarray(top, float),
                          None if enclosure is None else np.asarray(enclosure, float))


def _boxes(n, hand_u=None):
    hb = [[300.0, 200.0, 400.0, 300.0]] * n
    ob = [[330.0, 230.0, 360.0, 260.0]] * n      # a small object: overlap over the hand box 0.09
    return hb, ob


def test_touch_states_use_hysteresis_and_mark_covered_frames():
    hb, ob = _boxes(8)
    tr = _track([0.05, 0.015, 0.03, np.nan, 0.03, 0.04, np.inf, 0.01], np.zeros((8, 3)), np.zeros(8))
    st = touch_states(tr, hb, ob, ContactSettings())
    assert st.tolist() == [0.0, 1.0, 1.0, 0.5, 1.0, 0.0, 0.0, 1.0]   # covered: the touch goes on


def _demo(n=120, lift=True, touch=True, seed=0):
    """Signals of a reach (frames 0-40: the fingers close on the object over 34-40), contact 40-90 while the
    hand moves 20 cm (50-80) with the object (lifted 6 cm, or slid along the table with an open hand), the
    fingers opening (87-93, half open at 90) and a withdrawal. Hand points in the camera frame (m)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n)
    s = np.clip((t - 50) / 30.0, 0, 1)
    move = 0.2 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    hand = np.stack([move, np.zeros(n), np.full(n, 0.9)], axis=1)
    hand[:40, 1] = -0.1 * (1 - t[:40] / 40.0)              # descends onto it
    hand[90:, 1] = -0.1 * (t[90:] - 90) / 30.0              # and leaves
    obj = np.stack([move, np.zeros(n), np.full(n, 0.92)], axis=1)
    rise = (0.06 * np.clip((t - 50) / 10.0, 0, 1) * np.clip((85 - t) / 5.0, 0, 1)) if lift else np.zeros(n)
    top = 0.05 + rise + rng.normal(0, 0.001, n)
    gaps = np.where((t >= 40) & (t <= 90), 0.004, 0.08) + rng.normal(0, 0.001, n)
    if not touch:
        gaps = np.full(n, 0.06) + rng.normal(0, 0.001, n)
        obj[:] = obj[0]
        top[:] = 0.05
    def mj(x):
        x = np.clip(x, 0, 1)
        return 10 * x**3 - 15 * x**4 + 6 * x**5
    size_px = 100.0 - ((30.0 * mj((t - 34) / 6.0) - 30.0 * mj((t - 87) / 6.0)) if lift else np.zeros(n))
    hb = [[350 + 500 * m - h / 2, 200.0, 350 + 500 * m + h / 2, 200.0 + h] for m, h in zip(move, size_px, strict=True)]
    ob = [[330 + 500 * m, 230.0, 360 + 500 * m, 260.0] for m in move]
    enc = np.full(n, 0.7 if lift else 0.15)          # a hand round the object, or pushing one side of it
    return ContactInputs(hb, ob, [0.9] * n, F, [list(p) for p in hand], _track(gaps, obj, top, enc))


def test_a_small_lifted_object_is_a_grasp_the_box_rule_misses():
    inp = _demo()
    boxes, _, _ = contact_windows(inp.hand_boxes, inp.object_boxes, ContactSettings(refine="none"))
    assert boxes == []                                     # overlap 0.09 never passes 0.3
    wins, sig, warn = contacts_3d(inp, ContactSettings())
    assert len(wins) == 1 and abs(wins[0][0] - 40) <= 2 and abs(wins[0][1] - 90) <= 2, (wins, warn)
    cue = sig["window_cues"][0]
    assert cue["kind"] == "grasp" and cue["cue"] and 0.5 <= cue["confidence"] <= 1.0, cue
    assert sig["model"] == "3d" and len(sig["gap_m"]) == 120


def test_an_object_slid_along_the_table_is_a_push_without_a_window():
    wins, sig, warn = contacts_3d(_demo(lift=False), ContactSettings())
    assert wins == [] and [c["kind"] for c in sig["contacts"]] == ["push"], sig["contacts"]
    assert any("push" in w for w in warn), warn


def test_a_hand_passing_above_the_object_gives_no_window():
    wins, sig, warn = contacts_3d(_demo(touch=False), ContactSettings())
    assert wins == [] and sig["contacts"] == [], (wins, sig["contacts"])


def test_kinds_from_the_cues():
    st = ContactSettings()
    base = {"touching": 1.0, "min_gap_m": 0.002, "comotion": 0.95, "moved_m": 0.2, "rise_m": 0.08, "closing": 0.0,
            "enclosure": 0.2}
    assert kind_of(base, st) == "grasp"
    assert kind_of(base | {"rise_m": 0.0}, st) == "push"
    assert kind_of(base | {"rise_m": 0.0, "enclosure": 0.7}, st) == "grasp"    # a hand round it sliding it
    assert kind_of(base | {"rise_m": 0.0, "closing": 0.3}, st) == "push"       # closing alone: the box size lies
    assert kind_of(base | {"moved_m": 0.0, "comotion": 0.0, "rise_m": 0.0}, st) == "pass-over"
    assert kind_of(base | {"comotion": 0.1, "rise_m": 0.0}, st) == "pass-over"  # it moved, not with the hand
    assert kind_of(base | {"min_gap_m": 0.05, "comotion": 0.1}, st) == "pass-over"   # it rose, never touched
    assert kind_of(base | {"min_gap_m": 0.05, "rise_m": 0.0}, st) == "push"   # 5 cm off, moving with the hand


def test_candidates_need_the_minimum_length():
    st = ContactSettings()
    states = np.zeros(60)
    states[10:14] = 1.0            # 4 frames: a brush
    states[30:50] = 1.0
    assert candidate_windows(states, st) == [[30, 49]]


def test_without_proximity_the_3d_model_is_the_box_model():
    inp = _demo()
    inp.proximity = None
    wins, sig, _ = contacts_3d(inp, ContactSettings())
    assert sig["model"] == "boxes" and wins == contact_windows(inp.hand_boxes, inp.object_boxes, ContactSettings(),
                                                               inp.hand_z, F, hand_points_m=inp.hand_points)[0]


def test_model_setting_is_validated():
    from studio.errors import SettingsError
    from studio.settings import parse_settings

    assert parse_settings({"perception": {"contact": {"model": "boxes"}}}).perception.contact.model == "boxes"
    with pytest.raises(SettingsError, match="perception.contact.model"):
        parse_settings({"perception": {"contact": {"model": "2d"}}})


def test_rendered_demo_3d_and_boxes_models(tmp_path_factory):
    """pick_place seed 5: the 3D model keeps the box model's window (within 3 frames of the truth), says
    which cue decided it with a confidence, and writes its cues into the result JSON."""
    from conftest import synth_bundle_path

    from studio.evaluate import evaluate
    from studio.io import open_bundle
    from studio.pipeline import StageCache, extract
    from studio.settings import PerceptionSettings

    b = open_bundle(synth_bundle_path("pick_place", 5, 150))
    gt = b.ground_truth()
    cache = StageCache()
    r3 = extract(b, cache=cache)
    st = PerceptionSettings()
    st.contact.model = "boxes"
    rb = extract(b, st, cache=cache)
    for r in (r3, rb):
        ev = evaluate(r.to_json(), gt)
        assert ev["windows_missed"] == 0 and ev["windows_found"] == ev["windows_true"], ev
        assert max(abs(e) for e in ev["window_start_errors"] + ev["window_end_errors"]) <= 3, ev
    js = r3.to_json()
    assert js["signals"]["model"] == "3d" and rb.signals["model"] == "boxes"
    wc = js["signals"]["window_cues"]
    assert [w["window"] for w in wc] == js["contact_windows"] and all(w["kind"] == "grasp" for w in wc)
    assert all(0.0 <= w["confidence"] <= 1.0 and w["cue"] for w in wc)
    gap = np.array([np.nan if g is None else g for g in js["signals"]["gap_m"]], float)
    s, e = gt["contact_windows"][0]
    assert np.nanmedian(gap[s:e + 1]) < 0.02                  # touching in 3D while held
    assert np.nanmin(gap[:max(1, s - 15)]) > 0.03               # apart before the reach ends


def test_enclosure_tells_a_hand_round_the_object_from_one_on_its_side():
    from studio.perception.contact.proximity import enclosure

    ang = np.linspace(0, 2 * np.pi, 40, endpoint=False)
    obj = np.stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), np.full(40, 1.0)], axis=1)
    ring = np.stack([0.04 * np.cos(ang), 0.04 * np.sin(ang), np.full(40, 1.0)], axis=1)
    side = ring[(ang > 2.5) & (ang < 3.8)]                      # touching the left side only
    g, e_round = enclosure(ring, obj, 0.02)
    _, e_side = enclosure(side, obj, 0.02)
    assert g == pytest.approx(0.01, abs=1e-6)
    assert e_round > 0.9 and e_side < 0.25
    assert enclosure(ring + [0.0, 0.0, 0.1], obj, 0.02)[1] == 0.0      # 10 cm behind it: not touching


def test_timeline_cue_plot_shows_the_3d_cues_and_nothing_for_the_box_model():
    from app.ui.cue_plot import cue_plot, cue_summary

    inp = _demo()
    wins, sig, _ = contacts_3d(inp, ContactSettings())
    plot = cue_plot(120, 30.0, sig, 0.02, 0.035)
    img = plot.at(60)
    assert img.ndim == 3 and img.shape[2] == 3 and img.shape[1] == 720
    assert (img != 255).any(axis=2).mean() > 0.05                     # lines, strips and labels drawn
    line = cue_summary(sig)
    assert line.startswith(f"- [{wins[0][0]}, {wins[0][1]}] **grasp** by *") and "confidence" in line
    inp.proximity = None
    _, sig_boxes, _ = contacts_3d(inp, ContactSettings())
    assert cue_plot(120, 30.0, sig_boxes, 0.02, 0.035) is None


def test_a_box_window_over_part_of_a_3d_touch_does_not_set_its_ends():
    """A box-overlap window that covers only part of the touch measured in 3D (the object box lost or on the
    sleeve for the rest) would cut the grasp short; the candidate's own refinement sets the ends then."""
    from studio.perception.contact.aperture import metric_hand_size
    from studio.perception.contact.boxes import rolling_median
    from studio.perception.contact.decide import _as_points, _candidate, agrees

    inp, st = _demo(), ContactSettings()
    n = len(inp.hand_boxes)
    states = touch_states(inp.proximity, inp.hand_boxes, inp.object_boxes, st)
    cands = candidate_windows(states, st)
    assert cands == [[40, 90]]
    size = rolling_median(metric_hand_size(inp.hand_boxes, inp.hand_z, inp.focal_px), 3)
    pts = _as_points(inp.hand_points, n)
    used: set[int] = set()
    part = _candidate(0, cands, [[20, 52, "size"]], used, inp, states, size, size, pts, st)
    assert used == {0} and abs(part.start - 40) <= 2 and abs(part.end - 90) <= 2, (part.start, part.end)
    same = _candidate(0, cands, [[41, 89, "size"]], set(), inp, states, size, size, pts, st)
    assert (same.start, same.end) == (41, 89)        # an agreeing box window keeps its refined ends
    assert agrees([40, 90], [45, 80]) and not agrees([40, 90], [20, 52]) and not agrees([40, 90], [91, 99])


def test_window_ends_stay_where_depth_does_not_say_the_hand_is_apart():
    from studio.perception.contact.decide import clip_to_touch

    gap = np.full(40, np.nan)
    gap[:10] = np.inf                         # boxes apart in the image
    gap[10:18] = 0.09                         # the hand slowing 9 cm above a small object
    gap[18:30] = 0.005                        # touching (the 3D candidate)
    gap[30:34] = 0.06                         # withdrawn; 34.. unknown
    # a box window that began while the hand slowed above the object and ended after it left: clipped
    assert clip_to_touch(12, 33, (18, 29), gap, 0.035) == (18, 29)
    assert clip_to_touch(5, 29, (18, 29), gap, 0.035) == (18, 29)          # through the apart-in-image frames
    # unknown gaps (NaN: the hand covering the object) are no evidence of being apart: kept
    assert clip_to_touch(18, 38, (18, 29), gap, 0.035) == (18, 29)         # 30-33 apart are still between
    gap[30:34] = np.nan
    assert clip_to_touch(18, 38, (18, 29), gap, 0.035) == (18, 38)
    assert clip_to_touch(20, 27, (18, 29), gap, 0.035) == (20, 27)         # inside the candidate: unchanged


def test_a_refinement_of_the_candidate_alone_keeps_the_frames_touching_beyond_doubt():
    from studio.perception.contact.decide import hold_firm_touch

    gap = np.full(60, 0.08)
    gap[20:50] = 0.004                        # touching (1 cm is well above depth noise)
    gap[48:50] = 0.015                        # lifting off: near, not beyond doubt
    gap[35] = np.nan
    # a refinement from the hand's box size that started 14 frames late and ended early is moved out
    assert hold_firm_touch(34, 45, (20, 51), gap, 0.01) == (20, 47)
    assert hold_firm_touch(18, 52, (20, 51), gap, 0.01) == (18, 52)       # never moved in
    assert hold_firm_touch(30, 40, (0, 10), gap, 0.01) == (30, 40)        # no firm touch: unchanged


def test_a_hand_on_a_part_is_not_clipped_by_the_gap_to_the_body():
    """The gap is measured to the object's mask, which leaves out a part of another colour (a handle): a hand
    holding it reads centimetres from the body, so the end clip does not apply to a part's refinement."""
    from studio.perception.contact.aperture import metric_hand_size
    from studio.perception.contact.boxes import rolling_median
    from studio.perception.contact.decide import _as_points, _candidate

    inp, st = _demo(), ContactSettings()
    n = len(inp.hand_boxes)
    states = touch_states(inp.proximity, inp.hand_boxes, inp.object_boxes, st)
    cands = candidate_windows(states, st)
    size = rolling_median(metric_hand_size(inp.hand_boxes, inp.hand_z, inp.focal_px), 3)
    pts = _as_points(inp.hand_points, n)
    on_part = _candidate(0, cands, [[41, 97, "part"]], set(), inp, states, size, size, pts, st)
    assert (on_part.start, on_part.end, on_part.cue) == (41, 97, "arrival")
    closing = _candidate(0, cands, [[41, 97, "size"]], set(), inp, states, size, size, pts, st)
    assert (closing.start, closing.end) == (41, cands[0][1])          # 8 cm apart after the candidate: clipped
