"""Tests of studio.perception.tags: corner order and frame, poses on rendered tags, real photos, RGB-D.

Real data is read from ../shared/data beside the checkout (see ../shared/data/PROVENANCE.md); those
tests skip when it is absent.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from benchmarks.tags import corner_match_errors, dt_ids_allowed, dt_images, umich_images, visp_errors, visp_sequence
from studio.errors import StudioError
from studio.perception.tags import (
    FAMILIES,
    T_TAG_OPENCV,
    TagDetector,
    TagError,
    detect_tags,
    quad_center,
    tag_image,
    tag_object_points,
)
from studio.transforms import apply, make_T, project, rot_x, rot_y, rot_z, rotation_angle

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"
K_SYN = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


def _need(sub: str) -> Path:
    p = DATA / sub
    if not p.is_dir():
        pytest.skip(f"real test data {p} is absent (expected ../shared/data beside the checkout)")
    return p


# --------------------------------------------------------------------------------------------------
# rendering helpers


def render_tag(T_camera_tag, K, tag_size, size=(640, 480), tag_id=0, module_px=8, bg=128, blur=0.7, noise=2.0,
               seed=0, supersample=4):
    """Grey image of a tag at a pose, anti-aliased; returns (image, true corners (4, 2) px TL, TR, BR, BL)."""
    w, h = size
    S = supersample
    img_t = tag_image(tag_id, module_px=module_px)  # right way up: its top-left is the tag's TL
    q = module_px
    L = img_t.shape[0] - 2 * q
    # pixel i of the tag image covers [i - 0.5, i + 0.5]: the black square's corners
    src = np.float32([[q - 0.5, q - 0.5], [q + L - 0.5, q - 0.5], [q + L - 0.5, q + L - 0.5], [q - 0.5, q + L - 0.5]])
    corners = project(K, apply(T_camera_tag, tag_object_points(tag_size)))
    H = cv2.getPerspectiveTransform(src, np.float32(corners * S + (S - 1) / 2))
    hi = cv2.warpPerspective(img_t, H, (w * S, h * S), flags=cv2.INTER_LINEAR, borderValue=bg)
    lo = cv2.resize(hi, (w, h), interpolation=cv2.INTER_AREA).astype(float)
    if blur > 0:
        lo = cv2.GaussianBlur(lo, (0, 0), blur)
    if noise > 0:
        lo += np.random.default_rng(seed).normal(0.0, noise, lo.shape)
    return np.clip(lo, 0, 255).astype(np.uint8), corners


def plane_depth(T_camera_tag, K, size=(640, 480), noise=0.0, seed=0):
    """(H, W) float32 depth (m) of the tag's plane extended over the whole image, with Gaussian noise."""
    w, h = size
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u, dtype=float)], axis=-1)
    n = T_camera_tag[:3, 2]
    z = (n @ T_camera_tag[:3, 3]) / (rays @ n)
    z = z + np.random.default_rng(seed).normal(0.0, noise, z.shape)
    return z.astype(np.float32)


def random_pose(rng, z_range=(0.35, 0.9), tilt=0.6):
    R = rot_x(np.pi + rng.uniform(-tilt, tilt)) @ rot_y(rng.uniform(-tilt, tilt)) @ rot_z(rng.uniform(-np.pi, np.pi))
    return make_T(R, [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), rng.uniform(*z_range)])


# --------------------------------------------------------------------------------------------------
# frame and corner order


def test_tag_image_is_the_printed_apriltag():
    # tag36h11 id 0 as the AprilTag project prints it: code 0xd5d628584, 6x6 data bits row-major from
    # the top-left, most significant first, a set bit white, inside a black border and a white margin.
    code = 0xD5D628584
    ref = np.full((10, 10), 255, np.uint8)
    ref[1:9, 1:9] = 0
    for i in range(36):
        if (code >> (35 - i)) & 1:
            ref[2 + i // 6, 2 + i % 6] = 255
    assert np.array_equal(tag_image(0, module_px=1), ref)


@pytest.mark.parametrize("detector,refine", [("apriltag", "subpix"), ("opencv", "subpix"), ("opencv", "apriltag")])
@pytest.mark.parametrize("family", list(FAMILIES))
def test_corner_order_tl_tr_br_bl(detector, refine, family):
    det = TagDetector(detector, family, corner_refine=refine)
    n_ids = cv2.aruco.getPredefinedDictionary(FAMILIES[family]).bytesList.shape[0]
    m = 12
    for tag_id in sorted({0, 1, n_ids // 2, n_ids - 1}):
        t = tag_image(tag_id, module_px=m, family=family)
        img = np.pad(t, 40, constant_values=255)
        q = 40 + m - 0.5
        L = t.shape[0] - 2 * m
        expected = np.array([[q, q], [q + L, q], [q + L, q + L], [q, q + L]])
        found = det.detect_corners(img)
        assert [d.id for d in found] == [tag_id]
        np.testing.assert_allclose(found[0].corners, expected, atol=0.6)
        # a marker as OpenCV draws it is the same tag turned half a turn: our TL is at its bottom right
        cv_img = np.pad(cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(FAMILIES[family]),
                                                      tag_id, L), 40 + m, constant_values=255)
        found = det.detect_corners(cv_img)
        np.testing.assert_allclose(found[0].corners, expected[[2, 3, 0, 1]], atol=0.6)


def test_opencv_marker_frame_constant():
    T = make_T(rot_x(np.pi + 0.2) @ rot_z(0.3), [0.01, 0.02, 0.5])
    P = tag_object_points(0.08)
    # the OpenCV-drawn marker's TL is our BR: T_camera_tag @ T_TAG_OPENCV maps its TL to our BR
    np.testing.assert_allclose(apply(T @ T_TAG_OPENCV, P[0]), apply(T, P[2]), atol=1e-12)


# --------------------------------------------------------------------------------------------------
# rendered tags


def test_pose_on_rendered_tags():
    rng = np.random.default_rng(3)
    s = 0.08
    errs = {"apriltag": [], "opencv": []}
    for k in range(12):
        T = random_pose(rng)
        img, corners = render_tag(T, K_SYN, s, seed=k, tag_id=int(rng.integers(0, 587)))
        for det in errs:
            (d,) = detect_tags(img, K_SYN, s, detector=det)
            assert d.T_camera_tag is not None and not d.refined_with_depth and d.depth_status == "no depth"
            np.testing.assert_allclose(d.center, quad_center(corners), atol=1.0)
            errs[det].append((np.abs(d.corners - corners).max(),
                              np.linalg.norm(d.T_camera_tag[:3, 3] - T[:3, 3]),
                              rotation_angle(d.T_camera_tag[:3, :3], T[:3, :3]),
                              np.linalg.norm(d.T_camera_tag[:3, 3] - T[:3, 3]) / d.pos_sigma))
    a, o = np.array(errs["apriltag"]), np.array(errs["opencv"])
    assert np.median(a[:, 0]) < 0.15 and a[:, 0].max() < 0.4  # px
    assert np.median(a[:, 1]) < 0.002 and a[:, 1].max() < 0.006  # m
    assert np.median(a[:, 2]) < 0.01 and a[:, 2].max() < 0.05  # rad
    assert np.median(o[:, 0]) < 0.6 and np.median(o[:, 1]) < 0.015
    assert np.median(a[:, 3]) < 2.0 and np.median(o[:, 3]) < 2.0  # errors in units of pos_sigma


def test_depth_refinement_on_rendered_tags():
    s = 0.08
    rng = np.random.default_rng(5)
    for k in range(4):
        T = random_pose(rng)
        img, _ = render_tag(T, K_SYN, s, seed=k)
        depth = plane_depth(T, K_SYN, noise=0.003, seed=k)
        (d,) = detect_tags(img, K_SYN, s, depth=depth)
        assert d.refined_with_depth and d.depth_status == "ok" and d.depth_inliers > 100
        assert np.linalg.norm(d.T_camera_tag[:3, 3] - T[:3, 3]) < 0.003
        assert rotation_angle(d.T_camera_tag[:3, :3], T[:3, :3]) < 0.03
        (d0,) = detect_tags(img, K_SYN, s, depth=depth, refine_depth=False)
        assert not d0.refined_with_depth and d0.depth_status == "refinement off"
        np.testing.assert_allclose(d0.T_camera_tag, d.T_camera_tag_image)


def test_depth_fixes_the_range_of_a_small_far_tag():
    # an ~17 px tag at 1.7 m (STACK.md): the image-only range is poor (OpenCV SUBPIX: ~70 mm off), the
    # depth plane's is not
    s = 0.05
    for det in ("apriltag", "opencv"):
        rng = np.random.default_rng(11)
        errs = []
        for k in range(8):
            T = make_T(rot_x(np.pi + rng.uniform(-0.5, 0.5)) @ rot_z(rng.uniform(-3, 3)),
                       [rng.uniform(-0.2, 0.2), rng.uniform(-0.1, 0.1), 1.7])
            img, _ = render_tag(T, K_SYN, s, seed=k, blur=0.8, noise=3.0)
            found = detect_tags(img, K_SYN, s, detector=det, depth=plane_depth(T, K_SYN, noise=0.01, seed=k))
            for d in found:
                assert d.refined_with_depth
                errs.append((np.linalg.norm(d.T_camera_tag_image[:3, 3] - T[:3, 3]),
                             np.linalg.norm(d.T_camera_tag[:3, 3] - T[:3, 3])))
        e = np.array(errs)
        assert len(e) >= 4, det
        assert np.median(e[:, 1]) <= np.median(e[:, 0]) and np.median(e[:, 1]) < 0.005, det


def test_occluded_depth_falls_back_to_the_image_pose():
    s = 0.08
    T = make_T(rot_x(np.pi + 0.3) @ rot_z(0.4), [0.02, -0.01, 0.6])
    img, corners = render_tag(T, K_SYN, s)
    depth = plane_depth(T, K_SYN, noise=0.002)
    # a hand 12 cm in front of the tag over most of its pixels (depth only: the tag is still seen)
    x0, y0 = np.floor(corners.min(axis=0)).astype(int)
    x1, y1 = np.ceil(corners.max(axis=0)).astype(int)
    depth[y0:y1, x0:x0 + int(0.7 * (x1 - x0))] -= 0.12
    (d,) = detect_tags(img, K_SYN, s, depth=depth)
    assert not d.refined_with_depth and d.depth_status != "ok"
    np.testing.assert_allclose(d.T_camera_tag, d.T_camera_tag_image)
    # no depth at all on the tag
    depth[:] = np.nan
    (d,) = detect_tags(img, K_SYN, s, depth=depth)
    assert not d.refined_with_depth and "too few depth pixels" in d.depth_status


def test_partially_hidden_tag_is_dropped_or_flagged():
    s = 0.08
    T = make_T(rot_x(np.pi + 0.3) @ rot_z(0.4), [0.02, -0.01, 0.6])
    img, corners = render_tag(T, K_SYN, s)
    hidden = img.copy()
    cv2.circle(hidden, tuple(int(x) for x in corners[0]), 25, 150, -1)  # a blob over the TL corner
    for det in ("apriltag", "opencv"):
        found = detect_tags(hidden, K_SYN, s, detector=det)
        assert all(d.hamming > 0 or d.reprojection_error > 1.0 for d in found)


def test_images_without_tags():
    for det in ("apriltag", "opencv"):
        assert detect_tags(np.full((480, 640), 128, np.uint8), K_SYN, 0.05, detector=det) == []
        noise = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
        assert detect_tags(noise, K_SYN, 0.05, detector=det, depth=np.full((480, 640), np.nan, np.float32)) == []


def test_corners_only_without_K():
    img, corners = render_tag(make_T(rot_x(np.pi), [0, 0, 0.5]), K_SYN, 0.08)
    (d,) = detect_tags(np.dstack([img] * 3), None, 0.08)
    assert d.T_camera_tag is None and d.depth_status == "no pose"
    np.testing.assert_allclose(d.corners, corners, atol=0.3)


def test_bad_inputs_raise_tag_error():
    img = np.full((480, 640), 128, np.uint8)
    assert issubclass(TagError, StudioError)
    cases = [
        (dict(image=img, K=np.eye(2), tag_size=0.05), "3x3"),
        (dict(image=img, K=np.zeros((3, 3)), tag_size=0.05), "fx, fy > 0"),
        (dict(image=img.astype(np.float32), K=K_SYN, tag_size=0.05), "uint8"),
        (dict(image=np.zeros((480, 640, 2), np.uint8), K=K_SYN, tag_size=0.05), "shape"),
        (dict(image=img, K=K_SYN, tag_size=-1.0), "tag_size"),
        (dict(image=img, K=K_SYN, tag_size="big"), "tag_size"),
        (dict(image=img, K=K_SYN, tag_size=0.05, dist=np.zeros(3)), "distortion"),
        (dict(image=img, K=K_SYN, tag_size=0.05, depth=np.zeros((10, 10), np.float32)), "aligned"),
        (dict(image=img, K=K_SYN, tag_size=0.05, depth=np.zeros((480, 640), np.uint16)), "depth scale"),
        (dict(image=img, K=K_SYN, tag_size=0.05, detector="yolo"), "detector"),
        (dict(image=[[0]], K=K_SYN, tag_size=0.05), "numpy"),
    ]
    for kwargs, words in cases:
        with pytest.raises(TagError, match=words):
            detect_tags(**kwargs)
    with pytest.raises(TagError, match="family"):
        TagDetector(family="tag99h1")


# --------------------------------------------------------------------------------------------------
# real photos


def test_dt_apriltags_ids():
    _need("dt-apriltags-test")
    import pupil_apriltags

    reference = pupil_apriltags.Detector(families="tag36h11", quad_decimate=1.0)  # the AprilTag 3 library itself
    try:
        n_default = n_opencv = 0
        for name, gray, K, s in dt_images(DATA):
            ref_ids = {d.tag_id for d in reference.detect(gray)}
            ids = [d.id for d in detect_tags(gray, K, s)]
            cv_ids = {d.id for d in detect_tags(gray, K, s, detector="opencv")}
            assert ids == sorted(ref_ids), name
            assert set(ids) <= dt_ids_allowed(name), name  # the ids shared/README.md lists
            if name == "test_image.png":
                assert set(ids) == {60, 82, 318, 328, 387}
            elif "rotation" in name:
                assert set(ids) == {76}, name
            else:
                assert len(ids) >= 3, name
            assert cv_ids <= set(ids), name
            n_default += len(ids)
            n_opencv += len(cv_ids)
    finally:  # pupil-apriltags' __del__ writes into freed families unless they are detached first
        reference.libc.apriltag_detector_clear_families(reference.tag_detector_ptr)
    assert n_default == 60 and n_opencv >= 57  # measured: OpenCV misses one tag in multiple_01 and 04


def test_umich_corners_match_reference():
    _need("umich-apriltag-test")
    as_reference = TagDetector(refine_edges=False)  # the settings the reference was made with
    default = TagDetector()
    e_ref, e_def = [], []
    for _, rgb, refs in umich_images(DATA):
        found = as_reference.detect_corners(rgb)
        assert {d.id for d in found} == {0}
        e_ref.append(corner_match_errors(found, refs))
        e_def.append(corner_match_errors(default.detect_corners(rgb), refs))
    e_ref, e_def = np.concatenate(e_ref), np.concatenate(e_def)
    assert len(e_ref) == 47
    # same settings: the reference is reproduced (corner order and pixel convention right)
    assert np.mean(e_ref < 0.5) >= 0.95
    # default (edge refinement moves corners by a few tenths of a pixel)
    assert np.mean(e_def < 1.5) >= 0.9 and np.median(e_def) < 1.0


# --------------------------------------------------------------------------------------------------
# RGB-D sequence with ViSP's tag poses


@pytest.fixture(scope="module")
def visp():
    _need("visp-rbt-rgbd")
    return visp_sequence(DATA)


def _visp_errors(visp, detector: TagDetector, scale: int = 1, depth: bool = True) -> np.ndarray:
    return visp_errors(visp, detector, scale, depth)[0]  # columns: see benchmarks.tags.visp_errors


def test_visp_ids_per_frame(visp):
    det = TagDetector()
    extra = 0
    for f, rgb, _ in visp["frames"]:
        ids, ref = {d.id for d in det.detect_corners(rgb)}, {int(k) for k in visp["detections"][f]}
        assert ref <= ids and ids <= set(range(12)), f  # the board holds ids 0-11
        extra += len(ids - ref)
    assert extra <= 1  # measured: tag 1 at the top edge of frame 57 (2 corrected bits), which ViSP missed


def test_visp_image_only_poses(visp):
    a = _visp_errors(visp, TagDetector(), depth=False)
    assert len(a) == 292  # every ViSP detection in the 33 frames
    # ViSP's cMo comes from the same AprilTag corners: the image-only poses agree closely
    assert np.median(a[:, 0]) < 0.003 and np.median(a[:, 1]) < 0.01
    o = _visp_errors(visp, TagDetector("opencv"), depth=False)
    assert len(o) >= 280 and np.median(o[:, 0]) < 0.012 and np.median(o[:, 1]) < 0.02


def test_visp_depth_refined_poses(visp):
    a = _visp_errors(visp, TagDetector())
    assert a[:, 7].mean() >= 0.95  # refined
    # the depth puts the tags ~1.8 % further than ViSP's image-only poses with the nominal tag size
    # (PROVENANCE.md: depth / cMo z = 1.019): a sensor-scale vs tag-size disagreement the data cannot
    # settle, so at full resolution the depth-refined positions are ~20 mm from ViSP's and the
    # image-only ones ~1.5 mm (same corners as ViSP). Check the refinement is consistent with that.
    assert 1.0 < np.median(a[:, 4]) < 1.035
    assert np.median(a[:, 2]) < 0.03
    # orientation: IPPE's, with the solution picked by the depth plane: never worse, fewer flips
    assert np.median(a[:, 3]) <= np.median(a[:, 1]) + 1e-3
    assert a[:, 6].max() <= a[:, 5].max() and a[:, 6].max() < 20.0  # deg from the board's normal


def test_visp_depth_helps_small_tags(visp):
    # frames downscaled to 1/3: tags ~17 px, where OpenCV's SUBPIX image-only range is weak
    o = _visp_errors(visp, TagDetector("opencv"), scale=3)
    assert len(o) >= 250 and o[:, 7].mean() >= 0.95
    assert np.median(o[:, 2]) <= np.median(o[:, 0])  # depth-refined position at least as close
    assert np.sum(o[:, 6] > 30) <= np.sum(o[:, 5] > 30)  # and no more flipped normals
