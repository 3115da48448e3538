"""AprilTag detection, square-tag pose (IPPE) and depth refinement.

Frames and units
----------------
- Camera frame: OpenCV's optical frame (x right, y down, z forward), metres; ``T_camera_tag`` maps
  tag-frame points to camera-frame points (``studio.transforms`` conventions).
- Pixels: ``[u, v]`` = ``[column, row]`` with the centre of the top-left pixel at ``(0, 0)``, as ``K``
  and OpenCV use. (The AprilTag library puts that centre at ``(0.5, 0.5)``; its corners are shifted here.)
- **Tag frame**: origin at the centre of the black square; x towards the right edge and y towards the
  top edge of the tag *as the AprilTag project prints it* (AprilRobotics/apriltag-imgs; the frame of
  ViSP and of the AprilTag 3 library's own pose); z = x cross y, out of the printed face towards the
  viewer. The black square's corners are, in this order, ``TL (-s/2, +s/2, 0)``, ``TR (+s/2, +s/2, 0)``,
  ``BR (+s/2, -s/2, 0)``, ``BL (-s/2, -s/2, 0)`` with ``s`` = ``tag_size`` (side of the black square,
  metres): the object points ``cv2.SOLVEPNP_IPPE_SQUARE`` expects. ``TagDetection.corners`` follows it.
- Beware: ``cv2.aruco``'s ``DICT_APRILTAG_*`` dictionaries hold every code turned by 180 degrees with
  respect to the printed AprilTag images, so ``cv2.aruco.generateImageMarker`` draws the tag upside down
  in these terms and ``cv2.aruco`` reports its corners starting at our BR. Both detectors here are mapped
  to the one frame above. :func:`tag_image` draws a tag the right way up; the pose of the frame of an
  OpenCV-drawn marker is ``T_camera_tag @ T_TAG_OPENCV``.

Detectors
---------
``"apriltag"`` (default) is the AprilTag 3 library (pupil-apriltags) at full resolution
(``quad_decimate=1``) with edge refinement; ``"opencv"`` is ``cv2.aruco.ArucoDetector`` with SUBPIX
corners. The AprilTag library is the more complete and accurate of the two on real photos, OpenCV the
faster; the figures (``studio bench tags``, real photos in ``../shared/data``) are in ``docs/tags.md``.

Depth refinement
----------------
ViSP-style, when a depth image is given: the depth pixels inside the tag quad (shrunk by 20 % about its
centre, keeping the tag's blurred edge out) are back-projected, ``P_c = Z K^-1 [u v 1]``; a plane is
fitted (RANSAC, then least squares on its inliers); the tag centre goes where the ray through the image
of the tag centre meets that plane. The orientation stays IPPE's, but the depth plane picks which of
IPPE's two solutions is right (the one whose normal is closer to the plane's): a single tag's depth
normal is noisier than IPPE's, yet it removes the pose flips (``docs/tags.md``). ``depth_normal=True`` sets z to
the plane's normal instead (in-plane rotation kept from IPPE). When the depth is missing, too sparse, not
planar, or disagrees with the image (an occluder in front of the tag), the image-only pose is kept and
``depth_status`` says why. The position then has the depth sensor's scale (a few percent from a tag
pose with the true size; more than that means a wrong tag size: :mod:`studio.perception.tag_sizes`). It
pays off where the image-only range is weak (small tags, OpenCV corners) and keeps tag positions
consistent with the rest of the depth-based geometry; pass ``refine_depth=False`` for image-only poses.
"""

from __future__ import annotations

import functools
import threading
from dataclasses import dataclass
from typing import Any, Literal, Sequence

import cv2
import numpy as np

from studio.errors import StudioError
from studio.perception.geometry import plane_hypotheses

DetectorName = Literal["apriltag", "opencv"]
CornerRefine = Literal["subpix", "apriltag", "contour", "none"]

#: Detector used when none is named; chosen by measurement on real photos (module docstring).
DEFAULT_DETECTOR: DetectorName = "apriltag"
#: Tag families both back-ends know, with their OpenCV dictionary.
FAMILIES: dict[str, int] = {
    "tag36h11": cv2.aruco.DICT_APRILTAG_36h11,
    "tag25h9": cv2.aruco.DICT_APRILTAG_25h9,
    "tag16h5": cv2.aruco.DICT_APRILTAG_16h5,
}
#: ``T_tag_opencvtag``: the frame of a ``cv2.aruco.generateImageMarker`` image in our tag frame, half a turn about z.
T_TAG_OPENCV: np.ndarray = np.diag([-1.0, -1.0, 1.0, 1.0])

# Index maps from each library's corner order to ours (TL, TR, BR, BL of the printed tag), checked on
# rendered tags of every family in tests/test_tags.py.
_FROM_APRILTAG = np.array([3, 2, 1, 0])  # AprilTag 3 library: BL, BR, TR, TL (counter-clockwise)
_FROM_OPENCV = np.array([2, 3, 0, 1])  # cv2.aruco DICT_APRILTAG_*: TL, TR, BR, BL of the code turned 180 deg
# The AprilTag library's pixel centres are at +0.5 (measured on rendered tags: +0.49 px, std 0.04 px).
_APRILTAG_PIXEL_OFFSET = 0.5
_CV_REFINE = {
    "subpix": cv2.aruco.CORNER_REFINE_SUBPIX,
    "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
    "contour": cv2.aruco.CORNER_REFINE_CONTOUR,
    "none": cv2.aruco.CORNER_REFINE_NONE,
}
# 1-sigma corner noise on real images (px), from the image-only range errors against ViSP's poses on
# frames downscaled until the tags are 13-17 px: AprilTag quad fit ~0.25 px, OpenCV SUBPIX ~0.7 px.
_CORNER_SIGMA_PX = {"apriltag": 0.25, "opencv": 0.7}
#: Relative depth-scale accuracy assumed for pos_sigma of depth-refined poses (D4xx-class sensors).
DEPTH_SCALE_SIGMA = 0.01


class TagError(StudioError):
    """Bad input to tag detection (image, intrinsics, depth or parameters); the message says what to pass."""


@dataclass
class TagDetection:
    """One detected tag in one image.

    Attributes:
        id: tag id in its family.
        corners: (4, 2) float64 pixels ``[u, v]`` of the black square's corners in the order TL, TR,
            BR, BL of the printed tag (object points of ``cv2.SOLVEPNP_IPPE_SQUARE``; module docstring).
        center: (2,) pixels, the image of the tag centre (intersection of the quad's diagonals).
        T_camera_tag: (4, 4) pose of the tag frame in the camera frame (metres), depth-refined when
            ``refined_with_depth``; None when no ``K`` was given or PnP failed.
        T_camera_tag_image: (4, 4) the image-only IPPE pose (lowest reprojection error), or None.
        reprojection_error: RMS corner reprojection error of the image-only pose, pixels.
        ambiguity: ratio of the reprojection errors of IPPE's best and second solutions (0..1); near
            1 the image cannot tell the tag's tilt (small or fronto-parallel tag).
        decision_margin: decoding confidence. AprilTag library: its decision margin (grey levels,
            higher is better; lower than the detector's ``min_decision_margin`` is dropped). OpenCV reports
            none: NaN.
        hamming: number of corrected bits (AprilTag library; OpenCV does not report it: 0).
        refined_with_depth: True when the depth image set the pose (``depth_status == "ok"``).
        depth_status: "ok", "no depth", "no pose", "refinement off", or why the depth was not used.
        solution: which IPPE solution ``T_camera_tag`` uses: 0 = lowest reprojection error, 1 = the
            other one, chosen because the depth plane's normal agrees with it.
        depth_inliers: number of depth pixels on the fitted plane (0 without refinement).
        pos_sigma: rough 1-sigma error of the tag centre along the viewing ray, metres: corner noise
            times range over the tag's side in pixels for an image-only pose; plane-fit noise and a
            ``DEPTH_SCALE_SIGMA`` scale error for a depth-refined one. NaN without a pose.
        detector: the back-end that found the tag ("apriltag" or "opencv").
        tag_size: the side (m) its pose was made with (NaN without a pose; :mod:`studio.perception.tag_sizes`).
        depth_range_m: the range (m) at which the depth plane on the tag meets the ray through its centre,
            also when the refinement then refused the depth (NaN when the depth gave no plane); against the
            image pose's range it tells whether ``tag_size`` is right.
    """

    id: int
    corners: np.ndarray
    center: np.ndarray
    T_camera_tag: np.ndarray | None = None
    T_camera_tag_image: np.ndarray | None = None
    reprojection_error: float = float("nan")
    ambiguity: float = float("nan")
    decision_margin: float = float("nan")
    hamming: int = 0
    refined_with_depth: bool = False
    depth_status: str = "no pose"
    solution: int = 0
    depth_inliers: int = 0
    pos_sigma: float = float("nan")
    detector: str = DEFAULT_DETECTOR
    tag_size: float = float("nan")
    depth_range_m: float = float("nan")


@dataclass
class DepthFit:
    """Result of :func:`refine_pose_with_depth`.

    Attributes:
        T_camera_tag: (4, 4) depth-refined pose (metres), or None when the depth was refused.
        status: "ok" or why the depth was refused.
        solution: index of the IPPE solution kept (into the ``solutions`` passed in).
        normal: (3,) unit normal of the depth plane in the camera frame, towards the camera (or None).
        inliers: depth pixels on the plane; rms: their RMS distance to it (m); valid: depth pixels sampled.
        range_m: where the plane meets the ray through the tag centre (m from the camera), also when the
            range change or the tilt then refused it; NaN before that point.
    """

    T_camera_tag: np.ndarray | None
    status: str
    solution: int = 0
    normal: np.ndarray | None = None
    inliers: int = 0
    rms: float = float("nan")
    valid: int = 0
    range_m: float = float("nan")


# --------------------------------------------------------------------------------------------------
# input checks


def _as_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) uint8 from a grey (H, W) or RGB (H, W, 3) / RGBA (H, W, 4) uint8 image."""
    if not isinstance(image, np.ndarray):
        raise TagError(f"image must be a numpy array, got {type(image).__name__}")
    if image.dtype != np.uint8:
        raise TagError(f"image must be uint8 (grey or RGB), got dtype {image.dtype}; convert it first")
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2:
        gray = image
    elif image.ndim == 3 and image.shape[2] == 3:
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    elif image.ndim == 3 and image.shape[2] == 4:
        gray = cv2.cvtColor(image, cv2.COLOR_RGBA2GRAY)
    else:
        raise TagError(f"image must be (H, W) grey or (H, W, 3) RGB, got shape {image.shape}")
    if gray.shape[0] < 8 or gray.shape[1] < 8:
        raise TagError(f"image is too small to hold a tag: shape {image.shape}")
    return np.ascontiguousarray(gray)


def _check_K(K: np.ndarray) -> np.ndarray:
    K = np.asarray(K, dtype=float)
    if K.shape != (3, 3):
        raise TagError(f"K must be the 3x3 camera matrix [[fx,0,cx],[0,fy,cy],[0,0,1]] in pixels, got shape {K.shape}")
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
        raise TagError(f"K must have fx, fy > 0 and last row [0, 0, 1], got {K.tolist()}")
    return K


def _check_dist(dist: np.ndarray | None) -> np.ndarray | None:
    if dist is None:
        return None
    d = np.asarray(dist, dtype=float).ravel()
    if d.size not in (4, 5, 8, 12, 14) or not np.all(np.isfinite(d)):
        raise TagError(f"dist must hold 4, 5, 8, 12 or 14 finite OpenCV distortion coefficients, got {d.size}")
    return d if np.any(d) else None


def _check_tag_size(tag_size: float) -> float:
    try:
        s = float(tag_size)
    except (TypeError, ValueError):
        raise TagError(f"tag_size must be a number of metres, got {tag_size!r}") from None
    if not np.isfinite(s) or s <= 0 or s > 10:
        raise TagError(f"tag_size must be the black square's side in metres (0 < s <= 10), got {tag_size!r}")
    return s


def _check_depth(depth: np.ndarray | None, shape: tuple[int, int]) -> np.ndarray | None:
    if depth is None:
        return None
    if not isinstance(depth, np.ndarray) or depth.shape != shape:
        got = depth.shape if isinstance(depth, np.ndarray) else type(depth).__name__
        raise TagError(f"depth must be an (H, W) = {shape} array of metres aligned to the image, got {got}")
    if depth.dtype.kind != "f":
        raise TagError(f"depth must be float metres (NaN = missing), got dtype {depth.dtype}; "
                       "multiply raw uint16 depth by its depth scale first")
    return depth


# --------------------------------------------------------------------------------------------------
# geometry


def tag_object_points(tag_size: float) -> np.ndarray:
    """(4, 3) corners TL, TR, BR, BL of a tag of side ``tag_size`` (m) in the tag frame (module docstring)."""
    h = _check_tag_size(tag_size) / 2.0
    return np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])


def tag_image(tag_id: int, module_px: int = 10, family: str = "tag36h11", quiet_modules: int = 1) -> np.ndarray:
    """Grey uint8 image of a tag the right way up, as the AprilTag project prints it.

    The black square is ``(N + 2) * module_px`` pixels wide (N data bits a side) and starts
    ``quiet_modules * module_px`` pixels from each edge; the margin is white. Its top-left corner is the
    tag's TL corner: a tag drawn from this image has the frame of the module docstring.
    """
    if family not in FAMILIES:
        raise TagError(f"unknown tag family {family!r}; choose one of {', '.join(FAMILIES)}")
    if module_px < 1 or quiet_modules < 0:
        raise TagError(f"module_px must be >= 1 and quiet_modules >= 0, got {module_px}, {quiet_modules}")
    d = cv2.aruco.getPredefinedDictionary(FAMILIES[family])
    if not 0 <= int(tag_id) < d.bytesList.shape[0]:
        raise TagError(f"{family} has ids 0..{d.bytesList.shape[0] - 1}, got {tag_id}")
    n = d.markerSize + 2
    marker = cv2.aruco.generateImageMarker(d, int(tag_id), n * module_px)[::-1, ::-1]
    q = quiet_modules * module_px
    return np.pad(marker, q, constant_values=255)


def quad_center(corners: np.ndarray) -> np.ndarray:
    """(2,) intersection of the diagonals TL-BR and TR-BL of a quad (4, 2) px: the image of a square's centre."""
    p = np.asarray(corners, dtype=float).reshape(4, 2)
    d1, d2, r = p[2] - p[0], p[3] - p[1], p[1] - p[0]
    den = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(den) < 1e-12:  # degenerate quad
        return p.mean(axis=0)
    return p[0] + d1 * ((r[0] * d2[1] - r[1] * d2[0]) / den)


def _normalized(uv: np.ndarray, K: np.ndarray, dist: np.ndarray | None) -> np.ndarray:
    """(N, 2) normalised image coordinates (x/z, y/z) of pixels (N, 2), undistorting with ``dist``."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if dist is None:
        return np.stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1]], axis=1)
    return cv2.undistortPoints(uv.reshape(-1, 1, 2), K, dist).reshape(-1, 2)


def set_image_pose(d, sols: list[tuple[np.ndarray, float]], corner_sigma: float) -> None:
    """Fill a detection's image-only pose from its IPPE solutions (best first, non-empty): ``T_camera_tag``
    (= ``T_camera_tag_image``), reprojection error (px), ambiguity (best / second error) and ``pos_sigma``
    (m: range x max(reprojection error, corner noise) / mean side in pixels)."""
    T, err = sols[0]
    d.T_camera_tag = d.T_camera_tag_image = T
    d.reprojection_error = err
    d.ambiguity = sols[0][1] / sols[1][1] if len(sols) > 1 and sols[1][1] > 0 else 0.0
    e = d.corners[[1, 2, 3, 0]] - d.corners
    side = float(np.sqrt((e * e).sum(axis=1)).mean())
    d.pos_sigma = float(np.linalg.norm(T[:3, 3]) * max(err, corner_sigma) / max(side, 1.0))


def ippe_solutions(corners: np.ndarray, K: np.ndarray, tag_size: float,
                   dist: np.ndarray | None = None) -> list[tuple[np.ndarray, float]]:
    """Both ``cv2.SOLVEPNP_IPPE_SQUARE`` poses of a tag from its corners, lowest reprojection error first.

    Args:
        corners: (4, 2) pixels TL, TR, BR, BL (module docstring).
        K: (3, 3) camera matrix (pixels); dist: OpenCV distortion coefficients or None.
        tag_size: side of the black square, metres.
    Returns:
        ``[(T_camera_tag (4, 4) metres, RMS reprojection error px), ...]`` (usually two); solutions
        that put the tag behind the camera are dropped; empty when PnP fails.
    """
    K = _check_K(K)
    dist = _check_dist(dist)
    obj = tag_object_points(tag_size)
    img = np.asarray(corners, dtype=np.float64).reshape(4, 1, 2)
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    except cv2.error:
        return []
    out = []
    for i in range(int(n)):
        t = np.asarray(tvecs[i], dtype=float).ravel()
        if not np.all(np.isfinite(t)) or t[2] <= 0:
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvecs[i])[0]
        T[:3, 3] = t
        out.append((T, float(np.ravel(errs)[i])))
    out.sort(key=lambda s: s[1])
    return out


def estimate_tag_pose(corners: np.ndarray, K: np.ndarray, tag_size: float,
                      dist: np.ndarray | None = None) -> tuple[np.ndarray, float, float] | None:
    """Image-only tag pose: the IPPE solution with the lower reprojection error.

    Returns ``(T_camera_tag (4, 4) metres, RMS reprojection error px, ambiguity)`` where ambiguity is
    best / second error (0..1), or None when PnP fails. Arguments as :func:`ippe_solutions`.
    """
    sols = ippe_solutions(corners, K, tag_size, dist)
    if not sols:
        return None
    amb = sols[0][1] / sols[1][1] if len(sols) > 1 and sols[1][1] > 0 else 0.0
    return sols[0][0], sols[0][1], float(amb)


def _fit_plane_ransac(points: np.ndarray, threshold: float, iterations: int = 100,
                      seed: int = 0) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Robust plane through camera-frame points (N, 3), metres: RANSAC on 3-point samples, then least squares.

    Like ``studio.perception.geometry.fit_plane_ransac`` but with the hypotheses scored all at once
    (0.7 vs 4.9 ms for 1000 points and 100 hypotheses), as it runs for every tag of every frame.

    Returns ``(unit normal (3,), offset, inlier mask (N,))`` with ``normal . p + offset = 0`` on the
    plane and the normal pointing towards the origin (the camera), or None for fewer than 3 points or a
    degenerate set. ``threshold`` is the inlier distance (m). Deterministic for a given ``seed``.
    """
    P = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(P) < 3:
        return None
    hyp = plane_hypotheses(P, iterations, np.random.default_rng(seed), 1e-12)
    if hyp is None:
        return None
    nrm, off = hyp
    S = P[:: max(1, len(P) // 400)]  # hypotheses are scored on <= ~400 points
    counts = (np.abs(S @ nrm.T + off) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, o = nrm[best], float(off[best])
    for _ in range(2):  # least squares on the inliers, re-selected once
        mask = np.abs(P @ n + o) < threshold
        if mask.sum() < 3:
            return None
        Q = P[mask]
        centroid = Q.mean(axis=0)
        Q = Q - centroid
        n = np.linalg.eigh(Q.T @ Q)[1][:, 0]  # direction of least spread
        o = -float(n @ centroid)
    mask = np.abs(P @ n + o) < threshold
    if o < 0:  # the origin on the positive side: the normal points towards the camera
        n, o = -n, -o
    return n, o, mask


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(float(a @ b), -1.0, 1.0))))


def refine_pose_with_depth(solutions: Sequence[np.ndarray], corners: np.ndarray, K: np.ndarray, depth: np.ndarray,
                           dist: np.ndarray | None = None, *, depth_normal: bool = False, shrink: float = 0.8,
                           max_points: int = 1000, max_range_change: float = 0.15,
                           max_tilt_deg: float = 40.0) -> DepthFit:
    """Place an image-only tag pose on the depth plane (ViSP-style RGB-D tag pose; module docstring).

    Args:
        solutions: IPPE poses ``T_camera_tag`` (4, 4), best reprojection error first (:func:`ippe_solutions`).
        corners: (4, 2) pixels TL, TR, BR, BL; K: (3, 3); dist: distortion coefficients or None.
        depth: (H, W) float metres aligned with the image; NaN or 0 = missing.
        depth_normal: set the tag's z to the plane normal (else keep the chosen IPPE solution's).
        shrink: the quad is shrunk about its centre by this factor before sampling depth.
        max_points: depth pixels used at most (an even subsample of the quad).
        max_range_change: refuse when the depth moves the tag along its ray by more than this fraction.
        max_tilt_deg: refuse when the plane normal is further than this from every IPPE solution's z.
    Returns:
        :class:`DepthFit`; its pose has the position where the ray through the image of the tag centre
        meets the plane, and the orientation of the IPPE solution closest to the plane's normal.
    """
    K = _check_K(K)
    dist = _check_dist(dist)
    corners = np.asarray(corners, dtype=float).reshape(4, 2)
    if len(solutions) == 0:
        return DepthFit(None, "no image pose to refine")
    h, w = depth.shape[:2]
    c = quad_center(corners)
    quad = c + shrink * (corners - c)
    x0, y0 = np.maximum(np.floor(quad.min(axis=0)).astype(int), 0)
    x1, y1 = np.minimum(np.ceil(quad.max(axis=0)).astype(int), [w - 1, h - 1])
    if x1 <= x0 or y1 <= y0:
        return DepthFit(None, "tag outside the depth image")
    mask = np.zeros((y1 - y0 + 1, x1 - x0 + 1), np.uint8)
    cv2.fillConvexPoly(mask, np.round((quad - [x0, y0]) * 16).astype(np.int32), 1, lineType=cv2.LINE_8, shift=4)
    rows, cols = np.nonzero(mask)
    n_inside = len(rows)
    z = depth[rows + y0, cols + x0].astype(float)
    good = np.isfinite(z) & (z > 0)
    n_valid = int(good.sum())
    if n_valid < 12 or n_valid < 0.3 * n_inside:
        return DepthFit(None, f"too few depth pixels on the tag ({n_valid} of {n_inside})", valid=n_valid)
    rows, cols, z = rows[good], cols[good], z[good]
    if n_valid > max_points:
        keep = np.linspace(0, n_valid - 1, max_points).astype(int)
        rows, cols, z = rows[keep], cols[keep], z[keep]
    P = np.empty((len(z), 3))
    P[:, :2] = _normalized(np.stack([cols + x0, rows + y0], axis=1), K, dist) * z[:, None]
    P[:, 2] = z
    # inlier band: D4xx-class depth is within ~1 % of range on a flat patch
    fit = _fit_plane_ransac(P, threshold=max(0.004, 0.01 * float(np.median(z))))
    if fit is None:
        return DepthFit(None, "the depth pixels on the tag do not span a plane", valid=n_valid)
    n, o, inl = fit
    n_in = int(inl.sum())
    rms = float(np.sqrt(np.mean((P[inl] @ n + o) ** 2)))
    base = dict(normal=n, inliers=n_in, rms=rms, valid=n_valid)
    if n_in < 0.5 * len(P):
        return DepthFit(None, f"the depth on the tag is not planar ({n_in} of {len(P)} pixels on a plane): occluded?",
                        **base)
    ray = np.append(_normalized(c[None], K, dist)[0], 1.0)
    denom = float(n @ ray)
    lam = -o / denom if abs(denom) > 1e-9 else -1.0
    if lam <= 0:
        return DepthFit(None, "the depth plane does not cross the ray through the tag centre", **base)
    t = lam * ray
    tilts = [_angle_deg(n, T[:3, 2]) for T in solutions]
    k = int(np.argmin(tilts))
    T_img = solutions[k]
    r_img, r_dep = float(np.linalg.norm(solutions[0][:3, 3])), float(np.linalg.norm(t))
    base["range_m"] = r_dep
    if abs(r_dep - r_img) > max_range_change * r_img:
        return DepthFit(None, f"the depth puts the tag at {r_dep:.3f} m and the image at {r_img:.3f} m: "
                              "occluded, or a wrong tag size?", k, **base)
    if tilts[k] > max_tilt_deg:
        return DepthFit(None, f"the depth plane is tilted {tilts[k]:.0f} deg from the image pose: occluded?", k,
                        **base)
    R = T_img[:3, :3].copy()
    if depth_normal:
        zt = n  # towards the camera, as the tag's z
        x = R[:, 0] - (R[:, 0] @ zt) * zt
        x /= np.linalg.norm(x)
        R = np.column_stack([x, np.cross(zt, x), zt])
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return DepthFit(T, "ok", k, **base)


# --------------------------------------------------------------------------------------------------
# detection


@functools.cache
def _pupil_detector(family: str, nthreads: int, quad_decimate: float, quad_sigma: float, refine_edges: bool,
                    decode_sharpening: float) -> tuple[Any, threading.Lock]:
    """A process-wide AprilTag library detector per configuration, with a lock for its ``detect``.

    Kept for the life of the process, and destroyed safely: pupil-apriltags 1.0.4's ``Detector.__del__``
    frees the tag families before the detector, whose destructor then writes into them (use after free,
    found with valgrind; it aborted the test run with "malloc(): mismatching next->prev_size"). The
    subclass detaches the families first. It also sets ``decode_sharpening`` itself, which the binding
    truncates to an int (0.25 -> 0; the true value finds a few more tags on the photos in shared/data).
    """
    try:
        import pupil_apriltags
    except ImportError as e:  # pragma: no cover - a declared dependency
        raise TagError("the 'apriltag' detector needs pupil-apriltags (pip install pupil-apriltags); "
                       "or pass detector='opencv'") from e

    class _SafeDetector(pupil_apriltags.Detector):
        def __del__(self):
            ptr = getattr(self, "tag_detector_ptr", None)
            if ptr is not None:
                self.libc.apriltag_detector_clear_families(ptr)
            super().__del__()

    det = _SafeDetector(families=family, nthreads=nthreads, quad_decimate=quad_decimate, quad_sigma=quad_sigma,
                        refine_edges=int(refine_edges))
    det.tag_detector_ptr.contents.decode_sharpening = float(decode_sharpening)
    return det, threading.Lock()


class TagDetector:
    """A configured tag detector. Cheap to make: the (expensive) AprilTag library detector of each
    configuration is created once per process and shared, its calls serialised by a lock.

    Args:
        detector: "apriltag" (AprilTag 3 library via pupil-apriltags; the default) or "opencv"
            (``cv2.aruco.ArucoDetector``).
        family: "tag36h11" (default), "tag25h9" or "tag16h5".
        quad_decimate: AprilTag library: find quads on the image decimated by this factor. 1 (default)
            finds small tags (on the dt photos 2 finds 35 of the 52 tags that 1 finds) at ~2x the time.
        refine_edges: AprilTag library: snap the quad's edges to the image gradient (sub-pixel corners).
        quad_sigma, decode_sharpening, nthreads: passed to the AprilTag library.
        corner_refine: OpenCV: "subpix" (default, ``cv2.cornerSubPix``), "apriltag" (OpenCV's port of
            the AprilTag quad fit: as accurate as the library, ~7x slower, finds fewer tags), "contour"
            or "none".
        max_hamming: drop detections with more corrected bits (AprilTag library; its default is 2).
        min_decision_margin: drop AprilTag-library detections with a lower decision margin.
        depth_normal: with depth, set the tag's z to the depth plane's normal (see module docstring).
    """

    def __init__(self, detector: DetectorName = DEFAULT_DETECTOR, family: str = "tag36h11", *,
                 quad_decimate: float = 1.0, refine_edges: bool = True, quad_sigma: float = 0.0,
                 decode_sharpening: float = 0.25, nthreads: int = 2, corner_refine: CornerRefine = "subpix",
                 max_hamming: int = 2, min_decision_margin: float = 10.0, depth_normal: bool = False):
        if detector not in ("apriltag", "opencv"):
            raise TagError(f"unknown tag detector {detector!r}; choose 'apriltag' or 'opencv'")
        if family not in FAMILIES:
            raise TagError(f"unknown tag family {family!r}; choose one of {', '.join(FAMILIES)}")
        if corner_refine not in _CV_REFINE:
            raise TagError(f"unknown corner_refine {corner_refine!r}; choose one of {', '.join(_CV_REFINE)}")
        if not (isinstance(quad_decimate, (int, float)) and quad_decimate >= 1.0):
            raise TagError(f"quad_decimate must be a number >= 1, got {quad_decimate!r}")
        if not (isinstance(nthreads, int) and nthreads >= 1):
            raise TagError(f"nthreads must be an int >= 1, got {nthreads!r}")
        self.detector = detector
        self.family = family
        self.quad_decimate = float(quad_decimate)
        self.refine_edges = bool(refine_edges)
        self.corner_refine = corner_refine
        self.max_hamming = int(max_hamming)
        self.min_decision_margin = float(min_decision_margin)
        self.depth_normal = bool(depth_normal)
        if detector == "apriltag":
            self._impl, self._lock = _pupil_detector(family, nthreads, self.quad_decimate, float(quad_sigma),
                                                     self.refine_edges, float(decode_sharpening))
            self._offset = _APRILTAG_PIXEL_OFFSET
            self._corner_sigma = _CORNER_SIGMA_PX["apriltag"]
        else:
            params = cv2.aruco.DetectorParameters()
            params.cornerRefinementMethod = _CV_REFINE[corner_refine]
            self._impl = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(FAMILIES[family]), params)
            # OpenCV's port of the AprilTag quad fit keeps the library's pixel convention
            self._offset = _APRILTAG_PIXEL_OFFSET if corner_refine == "apriltag" else 0.0
            self._corner_sigma = _CORNER_SIGMA_PX["apriltag" if corner_refine == "apriltag" else "opencv"]

    def __repr__(self) -> str:
        return (f"TagDetector(detector={self.detector!r}, family={self.family!r}, quad_decimate={self.quad_decimate}, "
                f"refine_edges={self.refine_edges}, corner_refine={self.corner_refine!r})")

    def detect_corners(self, image: np.ndarray) -> list[TagDetection]:
        """Tags in a grey (H, W) or RGB (H, W, 3) uint8 image: ids and corners, no pose; sorted by id."""
        gray = _as_gray(image)
        out: list[TagDetection] = []
        if self.detector == "apriltag":
            with self._lock:
                raw = self._impl.detect(gray)
            for d in raw:
                if d.hamming > self.max_hamming or d.decision_margin < self.min_decision_margin:
                    continue
                corners = np.asarray(d.corners, dtype=float)[_FROM_APRILTAG] - self._offset
                out.append(TagDetection(id=int(d.tag_id), corners=corners, center=quad_center(corners),
                                        decision_margin=float(d.decision_margin), hamming=int(d.hamming),
                                        detector="apriltag"))
        else:
            corners_list, ids, _ = self._impl.detectMarkers(gray)
            if ids is not None:
                for c, i in zip(corners_list, ids.ravel()):
                    corners = np.asarray(c, dtype=float).reshape(4, 2)[_FROM_OPENCV] - self._offset
                    out.append(TagDetection(id=int(i), corners=corners, center=quad_center(corners),
                                            detector="opencv"))
        out.sort(key=lambda t: (t.id, t.center[1], t.center[0]))
        return out

    def detect(self, image: np.ndarray, K: np.ndarray | None, tag_size: float, dist: np.ndarray | None = None,
               depth: np.ndarray | None = None, refine_depth: bool = True) -> list[TagDetection]:
        """Tags with their poses; arguments and result as :func:`detect_tags`."""
        gray = _as_gray(image)
        s = _check_tag_size(tag_size)
        K = None if K is None else _check_K(K)
        dist = _check_dist(dist)
        depth = _check_depth(depth, gray.shape)
        dets = self.detect_corners(gray)
        if K is None:
            return dets
        for d in dets:
            sols = ippe_solutions(d.corners, K, s, dist)
            if not sols:
                continue
            set_image_pose(d, sols, self._corner_sigma)
            d.tag_size = s
            if depth is None or not refine_depth:
                d.depth_status = "no depth" if depth is None else "refinement off"
                continue
            fit = refine_pose_with_depth([S for S, _ in sols], d.corners, K, depth, dist,
                                         depth_normal=self.depth_normal)
            d.depth_status = fit.status
            d.depth_range_m = fit.range_m
            if fit.T_camera_tag is not None:
                d.T_camera_tag = fit.T_camera_tag
                d.refined_with_depth = True
                d.solution = fit.solution
                d.depth_inliers = fit.inliers
                rng = float(np.linalg.norm(fit.T_camera_tag[:3, 3]))
                d.pos_sigma = float(np.hypot(fit.rms / np.sqrt(fit.inliers), DEPTH_SCALE_SIGMA * rng))
        return dets


@functools.lru_cache(maxsize=8)
def _shared_detector(detector: str, family: str, subpix: bool) -> TagDetector:
    return TagDetector(detector, family, refine_edges=subpix, corner_refine="subpix" if subpix else "none")


def detect_tags(image: np.ndarray, K: np.ndarray | None, tag_size: float, dist: np.ndarray | None = None,
                detector: DetectorName = DEFAULT_DETECTOR, depth: np.ndarray | None = None,
                refine_depth: bool = True, subpix: bool = True, family: str = "tag36h11") -> list[TagDetection]:
    """Detect AprilTags and estimate their poses in one image.

    Uses a module-wide :class:`TagDetector` per (detector, family, subpix).

    Args:
        image: (H, W) grey or (H, W, 3) RGB uint8.
        K: (3, 3) camera matrix in pixels, or None for ids and corners only.
        tag_size: side of the tag's black square, metres.
        dist: OpenCV distortion coefficients of the image, or None (rectified).
        detector: "apriltag" (default) or "opencv".
        depth: (H, W) float depth in metres aligned with the image (NaN = missing), or None.
        refine_depth: refine each pose with ``depth`` (module docstring).
        subpix: sub-pixel corners: the AprilTag library's edge refinement or OpenCV's SUBPIX (else
            the raw quad fit / no refinement).
        family: tag family ("tag36h11", "tag25h9", "tag16h5").
    Returns:
        :class:`TagDetection` list sorted by id; frames and corner order in the module docstring.
    Raises:
        TagError: an image, K, dist, depth or tag size of the wrong shape, type or range.
    """
    if detector not in ("apriltag", "opencv") or family not in FAMILIES:
        raise TagError(f"detector must be 'apriltag' or 'opencv' and family one of {', '.join(FAMILIES)}, "
                       f"got {detector!r}, {family!r}")
    return _shared_detector(detector, family, bool(subpix)).detect(image, K, tag_size, dist=dist, depth=depth,
                                                                   refine_depth=refine_depth)
