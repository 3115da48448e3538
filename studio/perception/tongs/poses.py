"""Tag poses of the tongs stage: image-only IPPE poses and the fast batched depth refinement (a plane through a
10 x 10 grid of depth pixels on the tag's inner 80 %, seeded by the IPPE normals).

Camera frame: OpenCV optical (metres); tag sizes in metres; corners in pixels [u, v].
"""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from studio.perception.tag_sizes import TagSizes
from studio.perception.tags import (
    DEPTH_SCALE_SIGMA,
    TagDetection,
    quad_center,
    set_image_pose,
)
from studio.perception.tongs.settings import TongsSettings


def _tag_sizes(settings: TongsSettings, meta) -> TagSizes:
    """The run's tag sizes per id (:meth:`studio.perception.tag_sizes.TagSizes.resolve`; ``meta`` a
    :class:`studio.io.BundleMeta`)."""
    return TagSizes.resolve(settings, meta, settings.object_tags)


_GRID = np.linspace(0.1, 0.9, 10)   # the tag's inner 80 %, 10 x 10 samples


_GS, _GT = (a.ravel() for a in np.meshgrid(_GRID, _GRID))


#: bilinear weights of the TL, TR, BR, BL corners for each depth sample (100, 4)
_GRID_W = np.stack([(1 - _GS) * (1 - _GT), _GS * (1 - _GT), _GS * _GT, (1 - _GS) * _GT], axis=1)


def _masked_median(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Lower median along the last axis of the entries where ``mask``; 0 where none."""
    srt = np.sort(np.where(mask, a, np.inf), axis=-1)
    cnt = mask.sum(axis=-1)
    med = np.take_along_axis(srt, np.maximum((cnt - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    return np.where(cnt > 0, med, 0.0)


def _dist_of(meta) -> np.ndarray | None:
    """The bundle's distortion coefficients, or None when absent or all zero."""
    if meta.distortion is None or not np.any(meta.distortion):
        return None
    return np.asarray(meta.distortion, dtype=float)


# Over 80 lines: one batched numpy pipeline (sample, fit the planes, choose the IPPE solution, place the
# centre, refuse) over all tags at once; split into steps it would pass a dozen parallel arrays around.
def _depth_fit_batch(items: list[tuple[list[tuple[np.ndarray, float]], np.ndarray]], K: np.ndarray,
                     dist: np.ndarray | None, depth_raw: np.ndarray, depth_scale: float,
                     max_range_change: float = 0.15,
                     max_tilt_deg: float = 40.0) -> list[tuple[np.ndarray | None, str, int, int, float, float]]:
    """Fast ViSP-style depth refinement (:mod:`studio.perception.tongs`) of several tags at once.

    ``items``: per tag, its IPPE poses (best first) and corners (4, 2) px; ``depth_raw`` in depth units
    (0 = missing), times ``depth_scale`` = metres. Returns per tag ``(T_camera_tag or None, status,
    solution index, inliers, plane rms m, range m where the plane meets the centre ray or NaN)``, with the rules of :func:`studio.perception.tags.refine_pose_with_depth`.
    """
    nt = len(items)
    if nt == 0:
        return []
    h, w = depth_raw.shape
    C = np.stack([c for _, c in items])                        # (T, 4, 2)
    uv = np.einsum("sk,tkd->tsd", _GRID_W, C)                  # (T, S, 2)
    ui = (uv[..., 0] + 0.5).astype(np.intp)
    vi = (uv[..., 1] + 0.5).astype(np.intp)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    z = np.where(inside, depth_raw[np.clip(vi, 0, h - 1), np.clip(ui, 0, w - 1)], 0).astype(float) * depth_scale
    good = z > 0
    n_valid = good.sum(axis=1)
    ns = len(_GRID_W)
    if dist is None:
        x = (ui - K[0, 2]) / K[0, 0]
        y = (vi - K[1, 2]) / K[1, 1]
    else:
        xy = cv2.undistortPoints(np.stack([ui, vi], -1).reshape(-1, 1, 2).astype(float), K, dist).reshape(nt, ns, 2)
        x, y = xy[..., 0], xy[..., 1]
    P = np.stack([x * z, y * z, z], axis=-1)                   # (T, S, 3); rows without depth are 0
    thr = np.maximum(0.004, 0.01 * _masked_median(z, good))[:, None]
    # seed: each IPPE normal with the median offset; keep the one with most inliers
    N = np.stack([np.stack([sols[min(j, len(sols) - 1)][0][:3, 2] for j in (0, 1)]) for sols, _ in items])  # (T, 2, 3)
    r = np.einsum("tsd,tjd->tjs", P, N)                        # (T, 2, S)
    o = -_masked_median(r, np.broadcast_to(good[:, None, :], r.shape))   # (T, 2)
    cnt = ((np.abs(r + o[..., None]) < thr[:, None, :]) & good[:, None, :]).sum(axis=2)
    pick = np.argmax(cnt, axis=1)
    n = N[np.arange(nt), pick]
    o = o[np.arange(nt), pick]
    inl = (np.abs(np.einsum("tsd,td->ts", P, n) + o[:, None]) < thr) & good
    for _ in range(2):   # least squares on the inliers, re-selected
        wgt = inl.astype(float)
        cw = np.maximum(wgt.sum(axis=1), 1.0)
        cen = np.einsum("ts,tsd->td", wgt, P) / cw[:, None]
        D = (P - cen[:, None, :]) * wgt[..., None]
        n = np.linalg.eigh(np.einsum("tsd,tse->tde", D, D))[1][..., 0]
        o = -np.einsum("td,td->t", n, cen)
        inl = (np.abs(np.einsum("tsd,td->ts", P, n) + o[:, None]) < thr) & good
    flip = o < 0
    n[flip], o[flip] = -n[flip], -o[flip]
    res_ = np.einsum("tsd,td->ts", P, n) + o[:, None]
    n_in = inl.sum(axis=1)
    rms = np.sqrt(np.where(inl, res_ ** 2, 0.0).sum(axis=1) / np.maximum(n_in, 1))
    out = []
    for t, (sols, corners) in enumerate(items):
        nv, ni, rm = int(n_valid[t]), int(n_in[t]), float(rms[t])
        if not inside[t].any():
            out.append((None, "tag outside the depth image", 0, 0, float("nan"), float("nan")))
            continue
        if nv < 12 or nv < 0.3 * ns:
            out.append((None, f"too few depth pixels on the tag ({nv} of {ns})", 0, 0, float("nan"), float("nan")))
            continue
        if ni < 0.5 * nv:
            out.append((None, f"the depth on the tag is not planar ({ni} of {nv} pixels on a plane): occluded?", 0,
                        ni, rm, float("nan")))
            continue
        c = quad_center(corners)
        if dist is None:
            ray = np.array([(c[0] - K[0, 2]) / K[0, 0], (c[1] - K[1, 2]) / K[1, 1], 1.0])
        else:
            ray = np.append(cv2.undistortPoints(c.reshape(1, 1, 2), K, dist).ravel(), 1.0)
        nt_, ot = n[t], float(o[t])
        den = float(nt_ @ ray)
        lam = -ot / den if abs(den) > 1e-9 else -1.0
        if lam <= 0:
            out.append((None, "the depth plane does not cross the ray through the tag centre", 0, ni, rm,
                        float("nan")))
            continue
        tvec = lam * ray
        cosines = [float(nt_ @ T[:3, 2]) for T, _ in sols]
        k = int(np.argmax(cosines))
        r_img, r_dep = float(np.linalg.norm(sols[0][0][:3, 3])), float(np.linalg.norm(tvec))
        if abs(r_dep - r_img) > max_range_change * r_img:
            out.append((None, f"the depth puts the tag at {r_dep:.3f} m and the image at {r_img:.3f} m: occluded, "
                              "or a wrong tag size?", k, ni, rm, r_dep))
            continue
        tilt = float(np.degrees(np.arccos(np.clip(cosines[k], -1.0, 1.0))))
        if tilt > max_tilt_deg:
            out.append((None, f"the depth plane is tilted {tilt:.0f} deg from the image pose: occluded?", k, ni, rm,
                        r_dep))
            continue
        T = sols[k][0].copy()
        T[:3, 3] = tvec
        out.append((T, "ok", k, ni, rm, r_dep))
    return out


def _ippe(corners: np.ndarray, K: np.ndarray, size: float, dist: np.ndarray | None) -> list[tuple[np.ndarray, float]]:
    """:func:`studio.perception.tags.ippe_solutions` without its input checks (inputs checked once per sequence)."""
    h = size / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, corners.reshape(4, 1, 2), K, dist,
                                                    flags=cv2.SOLVEPNP_IPPE_SQUARE)
    except cv2.error:
        return []
    out = []
    errs = np.ravel(errs)
    for i in range(int(n)):
        t = tvecs[i].ravel()
        if not (t[2] > 0 and np.isfinite(t).all()):
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvecs[i])[0]
        T[:3, 3] = t
        out.append((T, float(errs[i])))
    out.sort(key=lambda s: s[1])
    return out


def _pose_detections(ds: Sequence[TagDetection], K: np.ndarray, dist: np.ndarray | None, sizes: Sequence[float],
                     depth_raw: np.ndarray | None, depth_scale: float, refine: bool,
                     corner_sigmas: Sequence[float]) -> None:
    """Fill the pose fields of detections in place (as ``TagDetector.detect`` does: IPPE, then depth),
    with the fast depth refinement run on all of them at once."""
    todo = []
    for d, size, sig in zip(ds, sizes, corner_sigmas):
        sols = _ippe(d.corners, K, size, dist)
        if not sols:
            continue
        set_image_pose(d, sols, sig)
        d.tag_size = float(size)
        if depth_raw is None or not refine:
            d.depth_status = "no depth" if depth_raw is None else "refinement off"
            continue
        todo.append((d, sols))
    if not todo:
        return
    fits = _depth_fit_batch([(sols, d.corners) for d, sols in todo], K, dist, depth_raw, depth_scale)
    for (d, _), (Td, status, k, n_in, rms, r_dep) in zip(todo, fits):
        d.depth_status = status
        d.depth_range_m = r_dep
        if Td is not None:
            d.T_camera_tag = Td
            d.refined_with_depth = True
            d.solution = k
            d.depth_inliers = n_in
            rng = float(np.linalg.norm(Td[:3, 3]))
            d.pos_sigma = float(np.hypot(rms / np.sqrt(max(n_in, 1)), DEPTH_SCALE_SIGMA * rng))


def _pose_detection(d: TagDetection, K: np.ndarray, dist: np.ndarray | None, size: float,
                    depth_raw: np.ndarray | None, depth_scale: float, refine: bool, corner_sigma: float) -> None:
    """:func:`_pose_detections` of one detection."""
    _pose_detections([d], K, dist, [size], depth_raw, depth_scale, refine, [corner_sigma])


def _side_px(corners: np.ndarray) -> float:
    """Mean side (px) of a quad (4, 2)."""
    e = corners[[1, 2, 3, 0]] - corners
    return float(np.sqrt((e * e).sum(axis=1)).mean())
