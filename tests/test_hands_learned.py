"""The learned hand detector (MediaPipe Hands' models, our decoding): decoding pieces without the models,
then, with the models (installed by ``make install``), real video frames, tracking, RGB-only and RGB-D
bundles, a hand entering and leaving, two hands, a very dark hand, and the missing-model message.

Real data is read in place from /work/shared/data (tests skip with a reason when it is absent).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from studio.io import open_bundle
from studio.perception.hands import HandSettings, detect_hands
from studio.perception.hands.learned.landmarks import HandRect, crop, rect_from_landmarks, rect_from_palm
from studio.perception.hands.learned.models import ModelFilesError, find_models, models_available
from studio.perception.hands.learned.palm import ssd_anchors, weighted_nms

DATA = Path("/work/shared/data")
VIDEO = DATA / "dex-retargeting-hand" / "human_hand_video.mp4"
needs_models = pytest.mark.skipif(not models_available(), reason="hand models not installed: run `make install` "
                                  "(or python tools/fetch_models.py)")
needs_video = pytest.mark.skipif(not VIDEO.is_file(), reason=f"{VIDEO} absent (real hand video, see PROVENANCE.md)")


# -- decoding pieces (no models needed) -------------------------------------------------------------------

def test_ssd_anchors_match_mediapipes_layout():
    a = ssd_anchors()
    assert a.shape == (2016, 2)
    assert np.allclose(a[0], [0.5 / 24, 0.5 / 24]) and np.allclose(a[1], a[0])      # 2 anchors per 24x24 cell
    assert np.allclose(a[2], [1.5 / 24, 0.5 / 24])                                    # x runs fastest
    assert np.allclose(a[1152:1158], [0.5 / 12, 0.5 / 12])                            # 6 per 12x12 cell
    assert np.allclose(a[-1], [11.5 / 12, 11.5 / 12])


def test_weighted_nms_merges_overlaps_by_score():
    boxes = np.array([[0, 0, 10, 10], [1, 0, 11, 10], [50, 50, 60, 60]], float)
    kps = np.zeros((3, 7, 2))
    kps[1] += 3.0
    out = weighted_nms(boxes, kps, np.array([0.9, 0.3, 0.8]))
    assert len(out) == 2
    box, kp, score = out[0]
    assert score == 0.9 and np.allclose(box, [0.25, 0, 10.25, 10]) and np.allclose(kp, 0.75)
    assert np.allclose(out[1][0], boxes[2]) and out[1][2] == 0.8


def test_rotated_crop_geometry():
    # wrist straight below the middle-finger MCP: no rotation; the crop is shifted towards the fingers
    kp = np.zeros((7, 2))
    kp[0], kp[2] = (100, 200), (100, 150)
    r = rect_from_palm(np.array([80.0, 150, 120, 200]), kp)
    assert abs(r.rotation) < 1e-9 and r.side == pytest.approx(2.6 * 50) and r.cy == pytest.approx(175 - 25)
    # fingers pointing right: +90 degrees, shift along +x
    kp[2] = (150, 200)
    r = rect_from_palm(np.array([100.0, 180, 150, 220]), kp)
    assert r.rotation == pytest.approx(math.pi / 2) and r.cx > 125
    # the crop maps the rect's top-left corner to the input's top-left pixel
    img = np.zeros((300, 300, 3), np.uint8)
    rect = HandRect(150, 150, 100, 0.0)
    img[100:102, 100:102] = 255
    x = crop(img, rect)
    assert x.shape == (224, 224, 3) and x[0:3, 0:3].max() > 0.5 and x[10:, 10:].max() == 0


def test_landmark_rect_follows_the_hand_rotation():
    kp = np.zeros((21, 2))
    kp[:, 0] = 200
    kp[:, 1] = np.linspace(300, 100, 21)       # a straight hand, fingers up
    kp[0] = (200, 300)
    for j in (5, 9, 13):
        kp[j] = (200, 220)
    r = rect_from_landmarks(kp)
    assert abs(r.rotation) < 1e-9
    R = np.array([[0, -1], [1, 0]])             # the same hand turned 90 degrees clockwise about (200, 300)
    r2 = rect_from_landmarks((kp - (200, 300)) @ R.T + (200, 300))
    assert r2.rotation == pytest.approx(math.pi / 2) and r2.side == pytest.approx(r.side)


def test_missing_models_name_the_fix(tmp_path, monkeypatch, make_bundle):
    monkeypatch.setenv("STUDIO_MODELS_DIR", str(tmp_path / "none"))
    assert not models_available()
    with pytest.raises(ModelFilesError, match=r"make install"):
        find_models()
    b = open_bundle(make_bundle(tmp_path / "b", frames=4, width=160, height=120))
    with pytest.raises(ModelFilesError, match=r"palm_detection_full.tflite is missing.*make install"):
        detect_hands(b, HandSettings(detector="learned"))
    dets, warns = detect_hands(b)        # auto: the built-in detector, with the reason
    assert len(dets) == 4 and any("make install" in w and "built-in" in w for w in warns)


def test_fetch_script_spots_a_corrupt_model(tmp_path):
    import importlib.util

    spec = importlib.util.spec_from_file_location("fetch_models", Path(__file__).parents[1] / "tools" / "fetch_models.py")
    fm = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(fm)
    files = json.loads(fm.SPEC.read_text())
    assert set(fm.missing(files, tmp_path)) == set(files["files"])
    if models_available(variant="full") and models_available(variant="lite"):
        src = find_models(variant="full")
        for p in (src.palm, src.landmarks, src.licence, find_models(variant="lite").landmarks):
            shutil.copy(p, tmp_path / p.name)
        assert fm.missing(files, tmp_path) == []
        assert find_models(tmp_path, variant="lite").landmarks.name == "hand_landmark_lite.tflite"
        (tmp_path / "hand_landmark_lite.tflite").unlink()       # the full variant does not need the lite file
        assert fm.missing(files, tmp_path) == ["hand_landmark_lite.tflite"]
        assert models_available(tmp_path, variant="full") and not models_available(tmp_path, variant="lite")
        with pytest.raises(ModelFilesError, match=r"hand_landmark_lite.tflite is missing.*make install"):
            find_models(tmp_path, variant="lite")
        data = bytearray((tmp_path / src.palm.name).read_bytes())
        data[1000] ^= 0xFF
        (tmp_path / src.palm.name).write_bytes(bytes(data))
        assert fm.missing(files, tmp_path) == [src.palm.name, "hand_landmark_lite.tflite"]
        with pytest.raises(ModelFilesError, match="sha256"):
            find_models(tmp_path)


# -- with the models: real frames ---------------------------------------------------------------------------

def _video_frames(idx, scale=0.5) -> list[np.ndarray]:
    import av

    want, out = set(idx), {}
    with av.open(str(VIDEO)) as c:
        for k, f in enumerate(c.decode(video=0)):
            if k in want:
                im = f.to_ndarray(format="rgb24")
                out[k] = cv2.resize(im, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)
            if k >= max(want):
                break
    return [out[k] for k in idx]


def _bundle(folder: Path, frames: list[np.ndarray], depth: list[np.ndarray] | None = None) -> Path:
    (folder / "color").mkdir(parents=True)
    for k, im in enumerate(frames):
        cv2.imwrite(str(folder / "color" / f"{k:06d}.png"), cv2.cvtColor(im, cv2.COLOR_RGB2BGR))
    if depth is not None:
        (folder / "depth").mkdir()
        for k, d in enumerate(depth):
            cv2.imwrite(str(folder / "depth" / f"{k:06d}.png"), d)
    h, w = frames[0].shape[:2]
    (folder / "meta.json").write_text(json.dumps({
        "fps": 30, "width": w, "height": h, "K": [[w, 0, w / 2], [0, w, h / 2], [0, 0, 1]], "depth_scale": 0.001,
        "T_world_camera": np.eye(4).tolist(), "object_prompt": "yellow toy duck"}))
    return folder


@pytest.fixture(scope="module")
def clip():
    """40 consecutive frames (200-239) of the real hand video at 640x360."""
    if not VIDEO.is_file():
        pytest.skip(f"{VIDEO} absent (real hand video, see PROVENANCE.md)")
    return _video_frames(list(range(200, 240)))


@needs_models
@needs_video
def test_real_frames_give_a_hand_whose_box_holds_its_keypoints(tmp_path):
    frames = _video_frames([0, 207, 414, 620])     # frames looked at in PROVENANCE.md: one right hand each
    b = open_bundle(_bundle(tmp_path / "b", frames))
    dets, warns = detect_hands(b, HandSettings(detector="learned"), frames=[0, 1, 2, 3])    # each a new track
    for d in dets:
        assert d is not None and d.detector == "learned" and d.keypoints.shape == (21, 2)
        assert d.handedness == "right" and d.score > 0.9
        assert np.all(d.keypoints >= d.box[:2]) and np.all(d.keypoints <= d.box[2:])
        w, h = d.box[2] - d.box[0], d.box[3] - d.box[1]
        assert 40 < w < 400 and 40 < h < 360          # a hand at 640x360, not the whole frame
        assert d.grasp_point_camera is None            # no depth
    assert any("no depth" in w for w in warns)


@needs_models
def test_tracking_is_continuous_and_cheap(clip):
    from studio.perception.hands.learned.tracker import HandTracker

    T = HandTracker(find_models(), max_hands=1)
    ids, prev = set(), None
    for im in clip:
        hands = T.step(im)
        assert len(hands) == 1
        ids.add(hands[0].id)
        kp = hands[0].landmarks.keypoints
        if prev is not None:
            assert np.median(np.linalg.norm(kp - prev, axis=1)) < 15      # px per frame at 640x360
        prev = kp
    assert ids == {1} and T.stats.palm_calls == 1 and T.stats.landmark_calls == len(clip)


@needs_models
def test_rgb_only_video_bundle(tmp_path, clip):
    """color.mp4 and no depth, as a phone records: boxes and keypoints in every frame, no 3D, one warning."""
    folder = tmp_path / "phone"
    folder.mkdir()
    h, w = clip[0].shape[:2]
    import av

    with av.open(str(folder / "color.mp4"), "w") as c:
        s = c.add_stream("libx264", rate=30)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        for im in clip[:20]:
            c.mux(s.encode(av.VideoFrame.from_ndarray(im, format="rgb24")))
        c.mux(s.encode())
    (folder / "meta.json").write_text(json.dumps({
        "fps": 30, "width": w, "height": h, "K": [[w, 0, w / 2], [0, w, h / 2], [0, 0, 1]], "depth_scale": 0.001,
        "T_world_camera": np.eye(4).tolist(), "object_prompt": "yellow toy duck"}))
    b = open_bundle(folder)
    assert not b.has_depth and len(b) == 20
    dets, warns = detect_hands(b)
    assert all(d is not None and d.keypoints is not None and d.grasp_point_camera is None for d in dets)
    assert len([x for x in warns if "no depth" in x]) == 1
    from studio.pipeline import extract

    ex = extract(b)          # the whole extraction says it once too (the hands' warning, not a second one)
    assert len([x for x in ex.warnings if "depth" in x and "keypoints" in x]) == 1, ex.warnings


@needs_models
def test_hand_entering_and_leaving(tmp_path, clip):
    """The frame slides so that the hand leaves the view on the left and comes back: no box while it is
    out, found again (by the palm detector) once back, never a crash."""
    h, w = clip[0].shape[:2]
    shifts = [0, 0, -150, -300, -450, -600, -640, -640, -450, -200, 0, 0]
    frames = []
    for k, dx in enumerate(shifts):
        M = np.float32([[1, 0, dx], [0, 1, 0]])
        frames.append(cv2.warpAffine(clip[k], M, (w, h), borderMode=cv2.BORDER_CONSTANT, borderValue=(90, 90, 90)))
    b = open_bundle(_bundle(tmp_path / "slide", frames))
    dets, _ = detect_hands(b, HandSettings(detector="learned"))
    assert dets[0] is not None and dets[1] is not None
    assert dets[6] is None and dets[7] is None            # the whole frame content is out of view
    assert dets[10] is not None and dets[11] is not None
    for d in dets:
        assert d is None or (0 <= d.box[0] < d.box[2] <= w and 0 <= d.box[1] < d.box[3] <= h)


@needs_models
def test_two_hands_keep_one_and_warn(tmp_path, clip):
    """A right hand and its mirror image (a left hand) side by side: one box per frame, a warning, and the
    handedness setting picks the side."""
    frames = [np.ascontiguousarray(np.hstack([im[:, 160:480], im[:, 160:480][:, ::-1]])) for im in clip[:8]]
    b = open_bundle(_bundle(tmp_path / "two", frames))
    for want, side in (("right", 0), ("left", 1)):
        dets, warns = detect_hands(b, HandSettings(detector="learned", handedness=want))
        assert all(d is not None and d.handedness == want for d in dets)
        cx = [(d.box[0] + d.box[2]) / 2 for d in dets]
        assert all((c < 320) == (side == 0) for c in cx)
        assert any("more than one hand" in x for x in warns)
    dets, warns = detect_hands(b, HandSettings(detector="learned", max_hands=1))
    assert all(d is not None for d in dets)


@needs_models
def test_very_dark_hand_gives_boxes_or_a_clear_warning(tmp_path, clip):
    """Down to 3 % of the light the hand is found (dark frames are brightened for the models); in nearly
    black frames it is not, and a warning says why; never a crash."""
    light = (0.25, 0.1, 0.05, 0.03, 0.012, 0.012)
    frames = [(im.astype(np.float32) * f).astype(np.uint8) for im, f in zip(clip[:6], light, strict=True)]
    b = open_bundle(_bundle(tmp_path / "dark", frames))
    dets, warns = detect_hands(b)
    assert [d is not None for d in dets] == [True, True, True, True, False, False]
    assert any("6 of 6 frames are very dark" in w and "add light" in w for w in warns)
    for d in dets[:4]:
        assert d.keypoints is not None and np.all(np.isfinite(d.keypoints)) and d.handedness == "right"
    black, warns = detect_hands(open_bundle(_bundle(tmp_path / "black", [f[:] * 0 for f in frames])))
    assert black == [None] * 6 and any("no hand found" in w for w in warns)


@needs_models
def test_no_hand_on_the_visp_sequence(tmp_path):
    from benchmarks.hands import _visp_bundle

    p = _visp_bundle(tmp_path / "visp")
    if p is None:
        pytest.skip("/work/shared/data/visp-rbt-rgbd absent (see PROVENANCE.md)")
    b = open_bundle(p)
    for det in ("auto", "learned"):
        dets, warns = detect_hands(b, HandSettings(detector=det))
        assert dets == [None] * len(b), det
        assert any("no hand found" in w for w in warns)


@needs_models
def test_auto_in_rgbd_fuses_with_the_builtin_detector(synth_bundle):
    """On a synthetic RGB-D demonstration every box says which detector made it; where both found the hand
    the learned keypoints come with the built-in box and 3D grasp point."""
    b = open_bundle(synth_bundle)
    dets, _ = detect_hands(b)
    made = {d.detector for d in dets if d is not None}
    assert made <= {"fused", "learned", "builtin"} and "fused" in made
    for d in dets:
        if d is not None and d.detector == "fused":
            assert d.keypoints.shape == (21, 2) and d.grasp_point_camera is not None and d.handedness in ("left", "right")


@needs_models
def test_extraction_says_which_detector_made_each_hand_box(synth_bundle):
    from studio.pipeline import StageCache, extract

    r = extract(open_bundle(synth_bundle), cache=StageCache(),
                annotations={"box_overrides": {"hand": {"3": [10, 10, 60, 60]}}}).to_json()
    made = r["hand_detectors"]
    assert len(made) == len(r["hand_boxes"]) and made[3] == "user"
    assert all((m is None) == (b is None) for m, b in zip(made, r["hand_boxes"], strict=True))
    assert set(made) - {None} <= {"fused", "learned", "builtin", "user"} and "fused" in made


def _recolour_hand(im: np.ndarray, kp: np.ndarray, kind: str) -> np.ndarray:
    """``im`` with the hand's skin (skin-hued pixels near the keypoints' hull; the forearm beyond the wrist
    mostly stays bare, as with a real glove) recoloured: "blue" (a nitrile glove), "black" (a black glove)
    or "dark" (a very dark skin tone: hue kept, value x0.35); the shading is kept."""
    m = np.zeros(im.shape[:2], np.uint8)
    cv2.fillConvexPoly(m, cv2.convexHull(kp.astype(np.int32)), 255)
    m = cv2.dilate(m, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (21, 21))) > 0
    hsv = cv2.cvtColor(im, cv2.COLOR_RGB2HSV).astype(np.float32)
    mask = m & ((hsv[..., 0] < 25) | (hsv[..., 0] > 165)) & (hsv[..., 1] > 30) & (hsv[..., 2] > 40)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    if kind == "blue":
        h[mask], s[mask] = 110, 170
    elif kind == "black":
        s[mask], v[mask] = 20, v[mask] * 0.25
    else:
        v[mask], s[mask] = v[mask] * 0.35, np.minimum(s[mask] * 1.2, 255)
    return cv2.cvtColor(hsv.clip(0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB)


@needs_models
@pytest.mark.parametrize("kind", ["blue", "black", "dark"])
def test_gloved_or_very_dark_hand(tmp_path, clip, kind):
    """The real hand recoloured as a blue or black glove, or a very dark skin tone: the learned detector
    (the default without depth) still finds it in every frame, on the hand (its keypoints within a few
    pixels of the bare hand's); the colour-only built-in detector, which looks for skin, finds the bare
    forearm or nothing, and says so when it finds nothing; never a crash."""
    bare, _ = detect_hands(open_bundle(_bundle(tmp_path / "bare", clip[:12])), HandSettings(detector="learned"))
    frames = [_recolour_hand(im, d.keypoints, kind) for im, d in zip(clip[:12], bare, strict=True)]
    b = open_bundle(_bundle(tmp_path / kind, frames))
    dets, warns = detect_hands(b)
    assert all(d is not None and d.detector == "learned" for d in dets), kind
    for d, ref in zip(dets, bare, strict=True):
        assert np.median(np.linalg.norm(d.keypoints - ref.keypoints, axis=1)) < 6.0      # px at 640x360
        assert np.all(d.keypoints >= d.box[:2]) and np.all(d.keypoints <= d.box[2:])
    builtin, warns = detect_hands(b, HandSettings(detector="builtin"))
    assert len(builtin) == 12
    if all(d is None for d in builtin):
        assert any("no hand found" in w for w in warns)


#: MediaPipe's expected landmarks for tests/data/hands/hands.jpg (see the PROVENANCE.md beside it), px
HANDS_JPG = Path(__file__).parent / "data" / "hands" / "hands.jpg"
HANDS_JPG_LANDMARKS = np.array([
    [[580, 34], [504, 50], [459, 94], [429, 146], [397, 182], [507, 167], [479, 245], [469, 292], [464, 330],
     [545, 180], [534, 265], [533, 319], [536, 360], [581, 172], [587, 252], [593, 304], [599, 346], [615, 168],
     [628, 223], [638, 258], [648, 288]],
    [[138, 343], [211, 330], [257, 286], [289, 237], [322, 203], [219, 216], [238, 138], [249, 90], [253, 51],
     [177, 204], [184, 115], [187, 60], [185, 19], [138, 208], [131, 127], [124, 77], [117, 36], [106, 222],
     [92, 159], [79, 124], [68, 93]]], float)


@needs_models
@pytest.mark.parametrize("variant", ["full", "lite"])
def test_mediapipes_own_test_image_two_hands(tmp_path, variant):
    """MediaPipe's test image (two hands, Apache-2.0): both hands found, each within MediaPipe's own
    tolerance (12 px) of its expected landmarks, with both models; the pipeline keeps one and warns."""
    from studio.perception.hands.learned.tracker import HandTracker

    im = cv2.cvtColor(cv2.imread(str(HANDS_JPG)), cv2.COLOR_BGR2RGB)
    hands = HandTracker(find_models(variant=variant), max_hands=2).step(im)
    assert len(hands) == 2
    matched = set()
    for h in hands:
        err = [np.linalg.norm(h.landmarks.keypoints - e, axis=1) for e in HANDS_JPG_LANDMARKS]
        j = int(np.argmin([e.mean() for e in err]))
        matched.add(j)
        assert err[j].max() < 12.0 and np.median(err[j]) < 7.0, (variant, j, err[j])
    assert matched == {0, 1}
    dets, warns = detect_hands(open_bundle(_bundle(tmp_path / "img", [im])),
                               HandSettings(detector="learned", landmark_model=variant))
    d = dets[0]
    assert d is not None and any("more than one hand" in w for w in warns)
    ref = min(HANDS_JPG_LANDMARKS, key=lambda e: np.linalg.norm(d.keypoints - e, axis=1).mean())
    assert np.all(ref >= d.box[:2] - 1) and np.all(ref <= d.box[2:] + 1)      # its box holds the true hand
