"""Object detection: prompt parsing, IoU against the synthetic ground truth, user keyframes and tracking,
imported results, and bad input (absent colour, no colour word, no depth).

The bundles are rendered with seeds 200-202 (seeds 0-4 are kept for the benchmark).
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest

from studio.errors import StudioError
from studio.io import BundleMeta, BundleWriter, open_bundle
from studio.perception.objects import (ObjectDetection, ObjectResultsError, ObjectSettings, box_iou,
                                       detect_objects, load_object_results, parse_prompt)
from studio.transforms import apply, invert, project

os.environ.setdefault("MUJOCO_GL", "egl")
FRAMES = 60


@pytest.fixture(scope="module")
def bundles(tmp_path_factory):
    from studio.synth import generate

    root = tmp_path_factory.mktemp("objects")
    return {task: generate(task, root / task, seed=seed, frames=FRAMES)
            for task, seed in (("pick_place", 200), ("box_open", 201), ("tongs", 202))}


def _ious(bundle, dets):
    gt = bundle.ground_truth()["object_box"]
    return np.array([box_iou(g, d.box if d is not None else None) for g, d in zip(gt, dets, strict=False) if g is not None])


def _with_prompt(src: Path, dst: Path, prompt: str) -> Path:
    """A bundle sharing ``src``'s frames (symlinks) with another object prompt."""
    dst.mkdir()
    for name in ("color", "depth", "ground_truth.json"):
        if (src / name).exists():
            (dst / name).symlink_to(src / name)
    meta = json.loads((src / "meta.json").read_text())
    meta["object_prompt"] = prompt
    (dst / "meta.json").write_text(json.dumps(meta))
    return dst


# -- prompt parsing ------------------------------------------------------------------------------

def test_parse_prompt_colours_kinds_parts_tags():
    q = parse_prompt("green stuffed toy")
    assert q.colours == ["green"] and "toy" in q.kinds and q.unknown == []
    assert q.size_range_m[0] < 0.1 < q.size_range_m[1]
    q = parse_prompt("red box with a handle")
    assert q.colours == ["red"] and q.kinds == ["box"] and q.parts == ["handle"]
    q = parse_prompt("Blue cube, tag 10")
    assert q.colours == ["blue"] and q.kinds == ["cube"] and q.tag_id == 10
    assert q.size_range_m[1] <= 0.2
    q = parse_prompt("red box with a white handle")
    assert q.colours == ["red"]                 # white describes the handle, not the body
    q = parse_prompt("gray zorblax thingamajig")
    assert q.colours == ["grey"] and not q.ranges[0].chromatic
    assert set(q.unknown) == {"zorblax", "thingamajig"}
    assert parse_prompt("").colours == [] and parse_prompt("apriltag 7 block").tag_id == 7


# -- the built-in detector against the ground truth ----------------------------------------------

# Measured on these bundles (seeds 200-202, 60 frames): median IoU 1.00 / 0.99 / 1.00, 10th percentile
# 0.98 / 0.95 / 0.82 (the tongs hide slivers of the cube); thresholds sit a little below.
@pytest.mark.parametrize("task,med,p10", [("pick_place", 0.97, 0.9), ("box_open", 0.97, 0.9),
                                          ("tongs", 0.95, 0.75)])
def test_builtin_iou(bundles, task, med, p10):
    b = open_bundle(bundles[task])
    calls = []
    dets, warnings = detect_objects(b, ObjectSettings(), on_frame=lambda: calls.append(1))
    assert len(dets) == len(b) == len(calls)
    ious = _ious(b, dets)
    assert np.median(ious) >= med, (task, np.median(ious))
    assert np.percentile(ious, 10) >= p10, (task, np.percentile(ious, 10))
    assert all(d is None or d.source in ("color", "depth", "tag", "tracked", "interpolated") for d in dets)
    assert all(d is None or (d.box.shape == (4,) and 0 <= d.score <= 1) for d in dets)


def test_hand_boxes_do_not_hurt(bundles):
    b = open_bundle(bundles["pick_place"])
    hands = b.ground_truth()["hand_box"]
    dets, _ = detect_objects(b, ObjectSettings(), hand_boxes=hands)
    assert np.median(_ious(b, dets)) >= 0.97


def test_tag_anchors_the_cube(bundles):
    b = open_bundle(bundles["tongs"])
    # the tags a detector would see: the visible ones
    tags = [[t for t in frame if t["visible_fraction"] > 0.6] for frame in b.ground_truth()["tags"]]
    dets, warnings = detect_objects(b, ObjectSettings(tag_id=10), tags=tags)
    assert sum(d is not None and d.source == "tag" for d in dets) > FRAMES // 2
    assert np.median(_ious(b, dets)) >= 0.95
    dets, _ = detect_objects(b, ObjectSettings(detector="tag", tag_id=10), tags=tags)
    assert {d.source for d in dets if d is not None} <= {"tag", "tracked", "interpolated"}
    assert np.median(_ious(b, dets)) >= 0.95


def test_handle_part(bundles):
    """report='part' finds the handle: its box holds the handle's projected centre on the closed lid."""
    b = open_bundle(bundles["box_open"])
    g = b.ground_truth()
    dets, _ = detect_objects(b, ObjectSettings(report="part"), hand_boxes=g["hand_box"])
    sc = g["scene"]["object"]
    d = dets[0]
    assert d is not None
    T = np.array(g["T_world_object"][0])
    p = apply(T, np.array(sc["hinge_in_box"]) + np.array(sc["handle_in_lid"]))
    u, v = project(np.array(g["K"]), apply(invert(np.array(g["T_world_camera"])), p))
    assert d.box[0] <= u <= d.box[2] and d.box[1] <= v <= d.box[3]
    whole = g["object_box"][0]
    assert (d.box[2] - d.box[0]) * (d.box[3] - d.box[1]) < 0.5 * (whole[2] - whole[0]) * (whole[3] - whole[1])


# -- keyframes and tracking ----------------------------------------------------------------------

def test_keyframes_override_and_seed_tracking(bundles, tmp_path):
    b = open_bundle(bundles["pick_place"])
    gt = b.ground_truth()["object_box"]
    wrong = [10.0, 10.0, 60.0, 50.0]             # a user box the detector would never give
    dets, _ = detect_objects(b, ObjectSettings(), keyframes={12: wrong})
    assert dets[12].source == "user" and dets[12].score == 1.0
    np.testing.assert_array_equal(dets[12].box, wrong)
    # tracking only: imported results with no detection, two user keyframes
    empty = tmp_path / "empty.json"
    empty.write_text(json.dumps({"frames": []}))
    keys = {0: gt[0], 40: gt[40]}
    dets, _ = detect_objects(b, ObjectSettings(detector="imported", imported_path=str(empty)), keyframes=keys)
    for k, box in keys.items():
        assert dets[k].source == "user"
        np.testing.assert_array_equal(dets[k].box, box)
    between = [dets[i] for i in range(1, 40)]
    assert all(d is not None and d.source in ("tracked", "interpolated") for d in between)
    assert all(d.score < 1 for d in between)
    ious = [box_iou(gt[i], dets[i].box) for i in range(1, 40) if gt[i] is not None]
    assert np.median(ious) >= 0.9
    # template matching and interpolation only (no colour tracking through the gap)
    s = ObjectSettings(detector="imported", imported_path=str(empty), track_colour_in_gaps=False)
    dets, _ = detect_objects(b, s, keyframes=keys)
    assert {dets[i].source for i in range(1, 40)} == {"tracked", "interpolated"}   # the hand defeats the template
    assert dets[0].source == dets[40].source == "user"
    dets, _ = detect_objects(b, s, keyframes={0: gt[0], 10: gt[10]})             # the toy at rest
    assert all(dets[i].source == "tracked" for i in range(1, 10))
    assert min(box_iou(gt[i], dets[i].box) for i in range(1, 10)) >= 0.9
    # the initial_box setting is a keyframe too
    dets, _ = detect_objects(b, ObjectSettings(initial_box=list(gt[5]), initial_frame=5))
    assert dets[5].source == "user"


def test_keyframe_teaches_a_prompt_without_colour(bundles, tmp_path):
    src = bundles["pick_place"]
    b = open_bundle(_with_prompt(src, tmp_path / "noc", "the thing"))
    gt = b.ground_truth()["object_box"]
    dets, warnings = detect_objects(b, ObjectSettings(), keyframes={0: gt[0]})
    assert np.median(_ious(b, dets)) >= 0.9


# -- imported results ----------------------------------------------------------------------------

def test_imported_round_trip(tmp_path):
    n, w, h = 5, 64, 48
    boxes = [[1, 2, 30, 40], None, [5.5, 6, 20, 21], None, [0, 0, 64, 48]]
    scores = [0.9, None, 0.5, None, 1.0]
    frames = [{"frame": i, "box": b, "score": s, "label": "toy"} for i, (b, s) in enumerate(zip(boxes, scores, strict=True))
              if b is not None]
    frames.append({"frame": 2, "box": [0, 0, 3, 3], "score": 0.1})        # lower score: ignored
    p1 = tmp_path / "a.json"
    p1.write_text(json.dumps({"frames": frames}))
    p2 = tmp_path / "b.json"
    p2.write_text(json.dumps(boxes))
    arr = np.array([b if b is not None else [np.nan] * 4 for b in boxes], float)
    p3 = tmp_path / "c.npz"
    np.savez(p3, boxes=arr, scores=np.array([s if s is not None else 0 for s in scores], float))
    for p in (p1, p2, p3):
        dets = load_object_results(p, n, w, h)
        assert len(dets) == n
        for d, b in zip(dets, boxes, strict=True):
            if b is None:
                assert d is None
            else:
                assert isinstance(d, ObjectDetection) and d.source == "imported"
                np.testing.assert_allclose(d.box, b)
    assert load_object_results(p1, n, w, h)[0].score == pytest.approx(0.9)


@pytest.mark.parametrize("content,words", [
    ("not json", "not valid JSON"),
    (json.dumps({"boxes": []}), "'frames'"),
    (json.dumps([None] * 3), "3 entries"),
    (json.dumps({"frames": [{"frame": 9, "box": [0, 0, 1, 1]}]}), "outside 0..4"),
    (json.dumps({"frames": [{"frame": 0, "box": [5, 5, 1, 1]}]}), "x1 <= x0"),
    (json.dumps({"frames": [{"frame": 0, "box": [1, 2, 3]}]}), "expected 4"),
    (json.dumps({"frames": [{"frame": 0, "box": [0.1, 0.1, 0.5, 0.6]}]}), "normalised"),
    (json.dumps({"frames": [{"frame": 0, "box": [1, 1, 9, 9], "score": 7}]}), "outside [0, 1]"),
])
def test_imported_bad_files(tmp_path, content, words):
    p = tmp_path / "bad.json"
    p.write_text(content)
    with pytest.raises(ObjectResultsError) as e:
        load_object_results(p, 5, 64, 48)
    assert words in str(e.value) and str(p) in str(e.value)
    assert isinstance(e.value, StudioError)


def test_imported_bad_npz_and_missing(tmp_path):
    p = tmp_path / "x.npz"
    np.savez(p, rects=np.zeros((5, 4)))
    with pytest.raises(ObjectResultsError, match="no 'boxes'"):
        load_object_results(p, 5, 64, 48)
    np.savez(p, boxes=np.zeros((4, 4)))
    with pytest.raises(ObjectResultsError, match="4 rows"):
        load_object_results(p, 5, 64, 48)
    with pytest.raises(ObjectResultsError, match="no such file"):
        load_object_results(tmp_path / "nope.json", 5, 64, 48)


def test_imported_detector_in_detect_objects(bundles, tmp_path):
    b = open_bundle(bundles["box_open"])
    gt = b.ground_truth()["object_box"]
    p = tmp_path / "dino.json"
    p.write_text(json.dumps({"frames": [{"frame": i, "box": g, "score": 0.8} for i, g in enumerate(gt)
                                        if g is not None and i % 2 == 0]}))
    dets, _ = detect_objects(b, ObjectSettings(detector="imported", imported_path=str(p)))
    assert dets[0].source == "imported" and dets[1].source in ("tracked", "interpolated")
    assert np.median(_ious(b, dets)) > 0.95


# -- bad input -----------------------------------------------------------------------------------

def test_absent_colour_gives_none_and_warning(bundles, tmp_path):
    b = open_bundle(_with_prompt(bundles["pick_place"], tmp_path / "purple", "purple ball"))
    dets, warnings = detect_objects(b, ObjectSettings())
    assert all(d is None for d in dets)
    assert any("purple ball" in w for w in warnings)


def test_prompt_without_colour_uses_depth(bundles, tmp_path):
    b = open_bundle(_with_prompt(bundles["pick_place"], tmp_path / "nocolour", "stuffed toy"))
    dets, warnings = detect_objects(b, ObjectSettings())
    assert any("no colour" in w for w in warnings)
    assert np.median(_ious(b, dets)) >= 0.9


def test_bundle_without_depth(bundles, tmp_path):
    src = open_bundle(bundles["pick_place"])
    meta = src.meta
    with BundleWriter(tmp_path / "nodepth", BundleMeta(**{**meta.__dict__})) as w:
        for i in range(30):
            w.add(src.color(i), None)
        path = w.close(ground_truth=src.ground_truth())
    b = open_bundle(path)
    assert not b.has_depth
    dets, warnings = detect_objects(b, ObjectSettings())
    assert any("no depth" in w for w in warnings)
    assert np.median(_ious(b, dets)) >= 0.9
    # neither colour nor depth: nothing found, warnings, no crash
    meta2 = json.loads((path / "meta.json").read_text())
    meta2["object_prompt"] = "toy"
    (path / "meta.json").write_text(json.dumps(meta2))
    dets, warnings = detect_objects(open_bundle(path), ObjectSettings())
    assert all(d is None for d in dets) and warnings


def test_settings_are_validated(bundles):
    with pytest.raises(ValueError):
        ObjectSettings(unknown_field=1)
    with pytest.raises(ValueError):
        ObjectSettings(work_scale=9)
    with pytest.raises(ObjectResultsError, match="imported_path"):
        detect_objects(open_bundle(bundles["tongs"]), ObjectSettings(detector="imported"))


def test_bad_keyframes_and_hand_boxes_warn(bundles):
    b = open_bundle(bundles["tongs"])
    dets, warnings = detect_objects(b, ObjectSettings(), hand_boxes=[None] * 3,
                                    keyframes={999: [0, 0, 10, 10], 3: [5, 5, 1, 1]})
    assert len(dets) == len(b)
    assert any("hand_boxes" in w for w in warnings) and any("999" in w for w in warnings)
    assert any("keyframe 3" in w for w in warnings)


def test_a_depth_hole_of_the_object_colour_is_not_the_object(bundles, tmp_path):
    """A patch of the object's colour without depth next to it (a table-coloured object on a bright or far
    table leaves such holes) cannot be shown to stand above the table: it stays out of the object's box."""
    src = open_bundle(bundles["pick_place"])
    gt = src.ground_truth()["object_box"]
    x0, y0, x1, y1 = (int(round(v)) for v in gt[0])
    w = x1 - x0
    green = np.median(src.color(0)[y0 + (y1 - y0) // 3:y1 - (y1 - y0) // 3, x0 + w // 3:x1 - w // 3].reshape(-1, 3), axis=0)
    hole = (slice(y0, y0 + 12), slice(max(0, x0 - w // 2 - 12), max(12, x0 - w // 2)))
    with BundleWriter(tmp_path / "hole", BundleMeta(**{**src.meta.__dict__})) as wr:
        for i in range(20):
            rgb, raw = src.color(i).copy(), src.depth_raw(i).copy()
            rgb[hole] = green.astype(np.uint8)
            raw[hole] = 0
            wr.add(rgb, raw)
        path = wr.close(ground_truth={**src.ground_truth(), "object_box": gt[:20]})
    b = open_bundle(path)
    dets, _ = detect_objects(b, ObjectSettings())
    ious = _ious(b, dets)
    assert np.min(ious) >= 0.8, ious.round(2)
