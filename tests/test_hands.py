"""Hands: the built-in detector on synthetic demonstrations, imported results, the MediaPipe adapter, bad input.

The synthetic bundles use seeds >= 100 (seeds 0-4 are the benchmark); thresholds sit a little below what
the detector measures on them, so that a regression fails.
"""

from __future__ import annotations

import json
import shutil
import sys
import time
import types

import numpy as np
import pytest
from pydantic import ValidationError

from studio.errors import StudioError
from studio.io import open_bundle
from studio.perception.hands import (HandDetection, HandResultsError, HandSettings, box_from_keypoints, detect_hands,
                                     lift_box_center, load_hand_results)
from studio.transforms import apply


def _iou(a, b) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    return inter / ((a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter)


def _scores(bundle, dets):
    gt = bundle.ground_truth()
    T = np.asarray(bundle.meta.T_world_camera)
    ious, hits, n_hand, fps, errs, base = [], 0, 0, 0, [], []
    inwin = np.zeros(len(bundle), bool)
    for s, e in gt["contact_windows"]:
        inwin[s:e + 1] = True
    for i, d in enumerate(dets):
        g = gt["hand_box"][i]
        if g is None:
            fps += d is not None
            continue
        n_hand += 1
        hits += d is not None
        ious.append(_iou(d.box, g) if d is not None else 0.0)
        if inwin[i] and d is not None and d.grasp_point_camera is not None:
            gw = np.asarray(gt["grasp_point_world"][i])
            errs.append(np.linalg.norm(apply(T, d.grasp_point_camera) - gw))
            p = lift_box_center(bundle.depth(i), np.asarray(bundle.meta.K), d.box)
            if p is not None:
                base.append(np.linalg.norm(apply(T, p) - gw))
    rms = lambda x: float(np.sqrt(np.mean(np.square(x)))) * 1000 if x else float("inf")   # noqa: E731
    return dict(rate=hits / max(1, n_hand), iou_med=float(np.median(ious)), iou_p10=float(np.percentile(ious, 10)),
                fp=fps, rms_mm=rms(errs), base_mm=rms(base), n_err=len(errs), n_win=int(inwin.sum()))


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    """Two 60-frame 640x480 synthetic demonstrations (tuning seeds, not the benchmark's 0-4)."""
    from studio.synth import generate

    root = tmp_path_factory.mktemp("hands")
    return {task: generate(task, root / task, seed=seed, frames=60)
            for task, seed in (("pick_place", 101), ("tongs", 103))}


@pytest.fixture(scope="module")
def detected(synth):
    out = {}
    for task, path in synth.items():
        b = open_bundle(path)
        t0 = time.process_time()
        dets, warns = detect_hands(b, HandSettings(detector="builtin"))     # the default is "auto" now
        out[task] = (b, dets, warns, time.process_time() - t0)
    return out


# -- the built-in detector -----------------------------------------------------------------------------

@pytest.mark.parametrize("task,rate,iou_med,iou_p10,rms_mm", [
    ("pick_place", 0.97, 0.88, 0.82, 11.0),    # measured: 1.0, 0.925, 0.88, 7.2 mm
    ("tongs", 0.97, 0.90, 0.78, 12.0),         # measured: 1.0, 0.955, 0.84, 8.2 mm
])
def test_builtin_detector_on_synthetic(detected, task, rate, iou_med, iou_p10, rms_mm):
    b, dets, warns, _ = detected[task]
    assert len(dets) == len(b)
    assert warns == []
    s = _scores(b, dets)
    assert s["rate"] >= rate, s
    assert s["fp"] == 0, s
    assert s["iou_med"] >= iou_med, s
    assert s["iou_p10"] >= iou_p10, s
    assert s["n_err"] >= 0.9 * s["n_win"], s
    assert s["rms_mm"] <= rms_mm, s
    # better than the thesis baseline (the box centre lifted with depth)
    assert s["rms_mm"] < s["base_mm"], s


def test_detections_are_well_formed(detected):
    b, dets, _, _ = detected["pick_place"]
    W, H = b.meta.width, b.meta.height
    for d in dets:
        if d is None:
            continue
        assert isinstance(d, HandDetection)
        assert d.box.shape == (4,) and 0 <= d.box[0] < d.box[2] <= W and 0 <= d.box[1] < d.box[3] <= H
        assert 0.0 <= d.score <= 1.0
        assert d.mask is not None and d.mask.shape == (H, W) and d.mask.dtype == bool and d.mask.any()
        ys, xs = np.nonzero(d.mask)
        assert xs.min() >= d.box[0] and xs.max() < d.box[2] and ys.min() >= d.box[1] and ys.max() < d.box[3]
        assert d.keypoints is None and d.handedness is None
        assert d.grasp_point_camera is not None and d.grasp_point_camera.shape == (3,)
        assert 0.1 < d.grasp_point_camera[2] < 2.0


def test_worker_share_gives_the_same_detections(synth, tmp_path, monkeypatch):
    """detect_hands with workers (here a thread standing in for the worker process) equals the sequential
    run, also when every guess of the worker is wrong, when it cannot read the frame cache, and when the
    plane is refitted (the worker's frames prepared with the old plane are redone)."""
    from concurrent.futures import ThreadPoolExecutor

    import studio.perception.hands as H

    monkeypatch.setenv("STUDIO_FRAME_CACHE", str(tmp_path / "frames"))
    st = HandSettings(keep_masks=True)

    def same(a, b):
        if (a is None) or (b is None):
            return a is None and b is None
        return (np.array_equal(a.box, b.box) and a.score == b.score and np.array_equal(a.mask, b.mask)
                and np.array_equal(a.grasp_point_camera, b.grasp_point_camera))

    b = open_bundle(synth["pick_place"])
    assert b.write_frame_cache()
    ref, ref_w = detect_hands(b, st)
    with ThreadPoolExecutor(1) as ex:
        got, got_w = detect_hands(b, st, workers=ex)
        assert got_w == ref_w and all(same(x, y) for x, y in zip(ref, got))
        used = []
        real = H._worker_prepare

        def wrong_guesses(key, frames, table):
            out = real(key, frames, table)
            used.append(out is not None)
            for p in out or []:
                p.guess, p.hand = (dict(p.plausible[0]) if p.plausible else None), None   # never the chosen blob
            return out
        monkeypatch.setattr(H, "_worker_prepare", wrong_guesses)
        got, _ = detect_hands(b, st, workers=ex)
        assert any(used) and all(same(x, y) for x, y in zip(ref, got))
        monkeypatch.setattr(H, "_worker_prepare", real)
        real_check = H._Builtin._check_plane

        def refit_once(self, z):
            if self._n_checked == 21:       # as if the camera had moved: a new (equal) plane
                self._set_table(self._fit_table([z], np.asarray(self.b.meta.T_world_camera, float)))
            return real_check(self, z)
        monkeypatch.setattr(H._Builtin, "_check_plane", refit_once)
        seq, _ = detect_hands(b, st)
        got, _ = detect_hands(b, st, workers=ex)
        assert all(same(x, y) for x, y in zip(seq, got))
        monkeypatch.setattr(H._Builtin, "_check_plane", real_check)
        b.close()       # no frame cache open: the worker is not used
        plain = open_bundle(synth["pick_place"])
        plain._mm_color = None
        got, _ = detect_hands(plain, st, workers=ex)
        assert all(same(x, y) for x, y in zip(ref, got))


def test_fast_helpers_equal_numpy_bit_for_bit():
    """The detector's replicas of np.mean(axis=0), np.cov, np.median and the Mahalanobis einsum give
    numpy's values exactly (the detections must not change when they replace the generic calls)."""
    import studio.perception.hands as H

    rng = np.random.default_rng(7)
    for t in range(200):
        n, k = int(rng.integers(10, 20000)), int(rng.integers(2, 4))
        a = (rng.integers(0, 320, (n, k)).astype(float) if t % 2 else
             rng.normal(size=(n, k)) * rng.uniform(1e-3, 1.0) + rng.uniform(-1, 1, k))
        assert np.array_equal(H._mean0(a), a.mean(axis=0))
        assert np.array_equal(H._cov0(a - H._mean0(a)), np.cov((a - a.mean(axis=0)).T))
        m = int(rng.integers(1, 3000))
        v = (rng.normal(size=m) * 0.2 + 0.8).astype(np.float32 if t % 2 else np.float64)
        if t % 3 == 0:
            v = np.round(v, 2)          # ties
        assert H._median1(v) == float(np.median(v))
        d = rng.normal(size=(n, 2))
        inv = np.linalg.pinv(np.cov(rng.normal(size=(2, 30))))
        assert np.array_equal(H._mahalanobis2(d, inv), np.einsum("ni,ij,nj->n", d, inv, d))


def test_components_on_the_bounding_box_equal_the_whole_image():
    """Labels and stats of _components (the mask's bounding box, 16-bit labels) equal OpenCV's on the
    whole image, for blobs anywhere (odd offsets, image borders) and for an empty mask."""
    import cv2

    import studio.perception.hands as H

    rng = np.random.default_rng(3)
    assert H._components(np.zeros((240, 320), np.uint8))[0] == 1
    for _ in range(60):
        m = np.zeros((240, 320), np.uint8)
        for _ in range(int(rng.integers(1, 12))):
            cx, cy = int(rng.integers(0, 320)), int(rng.integers(0, 240))
            cv2.ellipse(m, (cx, cy), (int(rng.integers(1, 60)), int(rng.integers(1, 40))),
                        float(rng.uniform(0, 180)), 0, 360, 1, -1)
        m &= (rng.random(m.shape) > 0.05).astype(np.uint8)      # holes and specks: many components
        n, lab, stats = H._components(m)
        n2, lab2, stats2, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
        assert n == n2 and np.array_equal(lab, lab2) and np.array_equal(stats[1:], stats2[1:])


def test_per_pixel_colour_and_foreground_equal_the_whole_image(synth):
    """The skin test on the candidate pixels' own HSV conversion equals the whole working image's
    back-projection there, and the foreground without static pixels equals the whole-image formula."""
    import cv2

    import studio.perception.hands as H

    b = open_bundle(synth["tongs"])
    det = H._Builtin(b, HandSettings(), list(range(len(b))))
    det.setup()
    assert det.model is not None and det.z_bg is not None
    for i in (0, 17, 45):
        rgb = b.color(i)
        small, hsv = det._small_hsv(i)
        assert np.array_equal(small, rgb[::2, ::2])
        z = det._small_depth(i)
        fg = det._foreground(i, None, z, moving=True)
        with np.errstate(invalid="ignore"):
            static = np.abs(z - det.z_bg) < det.st.static_depth_m
        assert np.array_equal(fg, det._foreground(i, None, z) & ~static) and fg.any()
        fi = np.flatnonzero(cv2.dilate(fg.view(np.uint8), np.ones((3, 3), np.uint8), iterations=2))
        px = det._hsv_at(rgb, fi)
        assert np.array_equal(px, hsv.reshape(-1, 3)[fi])
        assert np.array_equal(det.model.mask_px(px), det.model.mask(hsv).ravel()[fi])


def test_subset_of_frames_and_progress(synth):
    b = open_bundle(synth["pick_place"])
    calls = []
    dets, _ = detect_hands(b, HandSettings(keep_masks=False), frames=[5, 6, 7, 40], on_frame=lambda: calls.append(1))
    assert len(dets) == 4 and len(calls) == 4
    assert all(d is not None and d.mask is None for d in dets)
    with pytest.raises(IndexError):
        detect_hands(b, frames=[len(b)])


def test_settings_validation():
    with pytest.raises(ValidationError):
        HandSettings(min_height_m=-1)
    with pytest.raises(ValidationError):
        HandSettings(unknown_knob=3)
    with pytest.raises(ValidationError):
        HandSettings(detector="yolo")
    with pytest.raises(ValidationError, match="low < high"):
        HandSettings(prior_saturation=(0.7, 0.2))
    assert HandSettings.model_json_schema()["properties"]["min_height_m"]["description"]


# -- bad input: no hand, no depth ------------------------------------------------------------------------

def test_no_hand_in_any_frame(tmp_path, make_bundle):
    # a table with a red square sliding over it (flat depth: nothing above the table) and no hand
    b = open_bundle(make_bundle(tmp_path / "table", frames=12, width=320, height=240))
    dets, warns = detect_hands(b)
    assert dets == [None] * 12
    assert any("no hand found" in w for w in warns)


def test_without_depth_falls_back_to_colour(synth, tmp_path):
    src = synth["pick_place"]
    dst = tmp_path / "nodepth"
    shutil.copytree(src, dst)
    shutil.rmtree(dst / "depth")
    b = open_bundle(dst)
    assert not b.has_depth
    dets, warns = detect_hands(b, HandSettings(detector="builtin"))
    assert any("no depth" in w for w in warns)
    s = _scores(b, dets)
    assert s["rate"] >= 0.9, s        # measured 1.0
    assert s["iou_med"] >= 0.45, s    # measured 0.52 (the forearm cut is less sure without depth)
    assert all(d is None or d.grasp_point_camera is None for d in dets)


# -- imported results ------------------------------------------------------------------------------------

def _kp(x0, y0):
    return (np.stack([np.linspace(0, 60, 21), np.linspace(0, 40, 21)], axis=1) + [x0, y0]).tolist()


def test_imported_json_round_trip(tmp_path):
    doc = {"frames": [
        {"frame": 0, "box": [10, 20, 110, 90], "score": 0.9, "handedness": "right", "keypoints": _kp(15, 25)},
        {"frame": 2, "box": None},
        {"frame": 3, "keypoints": _kp(100, 100), "score": 0.5},
        {"frame": 4, "box": [-20, 400, 50, 520], "handedness": "Left"},
        {"frame": 4, "box": [0, 0, 5, 5], "score": 0.1},            # lower score: ignored
    ]}
    p = tmp_path / "hands.json"
    p.write_text(json.dumps(doc))
    r = load_hand_results(p, n_frames=6, width=640, height=480)
    assert len(r) == 6
    assert np.allclose(r[0].box, [10, 20, 110, 90]) and r[0].score == 0.9 and r[0].handedness == "right"
    assert r[0].keypoints.shape == (21, 2)
    assert r[1] is None and r[2] is None and r[5] is None
    kb = box_from_keypoints(np.array(_kp(100, 100)), 640, 480)
    assert np.allclose(r[3].box, kb) and r[3].box[0] < 100 and r[3].box[2] > 160
    assert np.allclose(r[4].box, [0, 400, 50, 480]) and r[4].handedness == "left" and r[4].score == 1.0
    # a bare list, one entry per frame
    p2 = tmp_path / "bare.json"
    p2.write_text(json.dumps([{"box": [1, 2, 3, 4]}, None, {"box": [5, 6, 7, 8], "score": 0.3}]))
    r2 = load_hand_results(p2, 3, 640, 480)
    assert np.allclose(r2[0].box, [1, 2, 3, 4]) and r2[1] is None and r2[2].score == 0.3


def test_imported_npz_round_trip(tmp_path):
    n = 5
    boxes = np.full((n, 4), np.nan)
    boxes[0] = [10, 10, 50, 60]
    boxes[3] = [100, 100, 200, 220]
    kps = np.full((n, 21, 2), np.nan)
    kps[1] = np.array(_kp(300, 200))
    scores = np.array([0.8, 0.7, 0.0, 0.95, 0.0])
    hands = np.array(["right", "left", "", "", ""])
    p = tmp_path / "hands.npz"
    np.savez(p, boxes=boxes, keypoints=kps, scores=scores, handedness=hands)
    r = load_hand_results(p, n, 640, 480)
    assert np.allclose(r[0].box, boxes[0]) and r[0].score == pytest.approx(0.8) and r[0].handedness == "right"
    assert r[1] is not None and r[1].keypoints.shape == (21, 2) and r[1].handedness == "left"
    assert r[1].box[0] < 300 and r[1].box[2] > 360
    assert r[2] is None and r[4] is None
    assert np.allclose(r[3].box, boxes[3]) and r[3].keypoints is None


def test_imported_detector_lifts_grasp_points(synth, tmp_path):
    b = open_bundle(synth["pick_place"])
    gt = b.ground_truth()
    doc = {"frames": [{"frame": i, "box": g} for i, g in enumerate(gt["hand_box"])]}
    p = tmp_path / "gt_boxes.json"
    p.write_text(json.dumps(doc))
    dets, warns = detect_hands(b, HandSettings(detector="imported", imported_path=str(p)), frames=[10, 30])
    assert warns == []
    for d, i in zip(dets, (10, 30)):
        assert np.allclose(d.box, gt["hand_box"][i])
        assert d.grasp_point_camera is not None and 0.2 < d.grasp_point_camera[2] < 2.0


@pytest.mark.parametrize("content,match", [
    (b"\x89PNG\r\n\x1a\nnot json", "not a text JSON|not valid JSON"),
    (b"{\"frames\": [", "not valid JSON"),
    (b"{\"boxes\": []}", "must hold"),
    (json.dumps({"frames": [{"frame": 7, "box": [0, 0, 5, 5]}]}).encode(), "out of range"),
    (json.dumps({"frames": [{"frame": 1, "box": [0, 0, 5]}]}).encode(), "4 finite numbers"),
    (json.dumps({"frames": [{"frame": 1, "box": [10, 10, 5, 5]}]}).encode(), "x1 > x0"),
    (json.dumps({"frames": [{"frame": 1, "box": [700, 500, 800, 600]}]}).encode(), "outside"),
    (json.dumps({"frames": [{"frame": 1, "keypoints": [[1, 2]] * 20}]}).encode(), r"\(21, 2\)"),
    (json.dumps({"frames": [{"frame": 1, "box": [0, 0, 5, 5], "handedness": "both"}]}).encode(), "handedness"),
    (json.dumps({"frames": [{"frame": 1.5, "box": [0, 0, 5, 5]}]}).encode(), "whole frame index"),
    (json.dumps({"frames": [{"box": [0, 0, 5, 5]}]}).encode(), "no 'frame' index"),
    (json.dumps([{"box": [0, 0, 5, 5]}]).encode(), "bare list of 1 entries"),
    (json.dumps({"frames": [{"frame": 0, "bbox": [0, 0, 5, 5]}]}).encode(), "unknown key"),
])
def test_bad_json_files(tmp_path, content, match):
    p = tmp_path / "bad.json"
    p.write_bytes(content)
    with pytest.raises(HandResultsError, match=match) as e:
        load_hand_results(p, n_frames=3, width=640, height=480)
    assert isinstance(e.value, StudioError)
    assert "bad.json" in str(e.value)


def test_bad_npz_files(tmp_path):
    p = tmp_path / "bad.npz"
    np.savez(p, boxes=np.zeros((4, 4)))
    with pytest.raises(HandResultsError, match=r"\(3, 4\)"):
        load_hand_results(p, 3, 640, 480)
    np.savez(p, boxes=np.zeros((3, 4)) + [0, 0, 5, 5], keypoints=np.zeros((3, 20, 2)))
    with pytest.raises(HandResultsError, match=r"\(3, 21, 2\)"):
        load_hand_results(p, 3, 640, 480)
    np.savez(p, something=np.zeros(3))
    with pytest.raises(HandResultsError, match="no 'boxes'"):
        load_hand_results(p, 3, 640, 480)
    boxes = np.full((3, 4), np.nan)
    boxes[1, :2] = 3
    np.savez(p, boxes=boxes)
    with pytest.raises(HandResultsError, match="mixes numbers and NaN"):
        load_hand_results(p, 3, 640, 480)
    p.write_bytes(b"PK\x03\x04 truncated zip")
    with pytest.raises(HandResultsError, match="cannot be read"):
        load_hand_results(p, 3, 640, 480)
    with pytest.raises(HandResultsError, match="not found"):
        load_hand_results(tmp_path / "missing.json", 3, 640, 480)


def test_imported_detector_needs_a_path(synth):
    b = open_bundle(synth["pick_place"])
    with pytest.raises(HandResultsError, match="imported_path"):
        detect_hands(b, HandSettings(detector="imported"))


# -- MediaPipe adapter -----------------------------------------------------------------------------------

def test_mediapipe_errors(synth, tmp_path, monkeypatch):
    b = open_bundle(synth["pick_place"])
    with pytest.raises(HandResultsError, match="mediapipe_model"):
        detect_hands(b, HandSettings(detector="mediapipe"))
    with pytest.raises(HandResultsError, match="not found"):
        detect_hands(b, HandSettings(detector="mediapipe", mediapipe_model=str(tmp_path / "nope.task")))
    model = tmp_path / "hand_landmarker.task"
    model.write_bytes(b"fake")
    monkeypatch.setitem(sys.modules, "mediapipe", None)      # import mediapipe -> ImportError
    with pytest.raises(HandResultsError, match="pip install mediapipe"):
        detect_hands(b, HandSettings(detector="mediapipe", mediapipe_model=str(model)))


def test_mediapipe_adapter_with_a_stand_in_module(synth, tmp_path, monkeypatch):
    """The adapter's calls, against a minimal stand-in for the mediapipe package."""
    b = open_bundle(synth["pick_place"])
    W, H = b.meta.width, b.meta.height
    seen = []

    class Landmarker:
        @classmethod
        def create_from_options(cls, opts):
            assert opts.base_options.model_asset_path.endswith("hand_landmarker.task")
            return cls()

        def __enter__(self):
            return self

        def __exit__(self, *a):
            return False

        def detect_for_video(self, image, ts):
            seen.append(ts)
            assert image.data.shape == (H, W, 3)
            pts = [types.SimpleNamespace(x=0.5 + 0.01 * k, y=0.4 + 0.005 * k) for k in range(21)]
            cat = types.SimpleNamespace(category_name="Left", score=0.8)   # mirrored: a right hand
            return types.SimpleNamespace(hand_landmarks=[pts], handedness=[[cat]])

    ns = types.SimpleNamespace
    vision = ns(HandLandmarkerOptions=lambda **k: ns(**k), RunningMode=ns(VIDEO="video"), HandLandmarker=Landmarker)
    python = ns(BaseOptions=lambda **k: ns(**k), vision=vision)
    mp = types.ModuleType("mediapipe")
    mp.Image = lambda image_format, data: ns(data=data)
    mp.ImageFormat = ns(SRGB="srgb")
    mp.tasks = ns(python=python)
    monkeypatch.setitem(sys.modules, "mediapipe", mp)
    monkeypatch.setitem(sys.modules, "mediapipe.tasks", mp.tasks)
    monkeypatch.setitem(sys.modules, "mediapipe.tasks.python", python)
    model = tmp_path / "hand_landmarker.task"
    model.write_bytes(b"fake")
    dets, _ = detect_hands(b, HandSettings(detector="mediapipe", mediapipe_model=str(model)), frames=[3, 4])
    assert seen == sorted(seen) and len(set(seen)) == 2
    d = dets[0]
    assert d.handedness == "right" and d.score == pytest.approx(0.8) and d.keypoints.shape == (21, 2)
    assert d.keypoints[0, 0] == pytest.approx(0.5 * W) and d.box[0] < 0.5 * W < d.box[2]
    assert d.grasp_point_camera is not None
