"""Depth-image geometry: back-projection, robust depth reads, RANSAC planes and the table plane.

Camera frame: OpenCV optical (x right, y down, z forward), metres. World: z up. Planes are
``n . p + d = 0`` with unit normal ``n``; for the table, ``n`` points up (towards the camera side).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studio.perception._fast import cross3

from studio.transforms import apply


def depth_to_points(depth: np.ndarray, K: np.ndarray, step: int = 1) -> np.ndarray:
    """Camera-frame points (H/step, W/step, 3) from metric depth (H, W) (NaN stays NaN)."""
    h, w = depth.shape
    v, u = np.mgrid[0:h:step, 0:w:step].astype(np.float32)
    z = depth[::step, ::step].astype(np.float32)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    return np.stack([x, y, z], axis=-1)


def robust_depth(depth: np.ndarray, u: float, v: float, radius: int = 4, box: np.ndarray | None = None,
                 min_valid: int = 5, quantile: float = 0.5) -> float | None:
    """Depth (m) at pixel (u, v) that survives holes: a quantile of the valid readings in a patch.

    The patch grows (x2, x4) until ``min_valid`` readings are found; if ``box`` [x0, y0, x1, y1] is
    given the patch is clipped to it. Returns None when no reading is found.
    """
    h, w = depth.shape
    for r in (radius, 2 * radius, 4 * radius):
        x0, x1 = int(max(0, u - r)), int(min(w, u + r + 1))
        y0, y1 = int(max(0, v - r)), int(min(h, v + r + 1))
        if box is not None:
            x0, y0 = max(x0, int(box[0])), max(y0, int(box[1]))
            x1, y1 = min(x1, int(np.ceil(box[2]))), min(y1, int(np.ceil(box[3])))
        if x1 <= x0 or y1 <= y0:
            continue
        patch = depth[y0:y1, x0:x1]
        vals = patch[np.isfinite(patch)]
        if vals.size >= min_valid:
            return float(np.quantile(vals, quantile))
    return None


_cross3 = cross3     # its old private name (imported by the hand detector)


def _refine_plane(points: np.ndarray, pts: np.ndarray, n: np.ndarray, d: float, threshold: float
                  ) -> tuple[np.ndarray, float, np.ndarray]:
    """Least-squares plane through the inliers (of the finite ``pts``) of hypothesis ``n . p + d = 0``, its
    normal on the hypothesis' side, and the inlier mask over all ``points`` (N, 3)."""
    inl = np.abs(pts @ n + d) < threshold
    centre = pts[inl].mean(axis=0)
    _, _, vt = np.linalg.svd(pts[inl] - centre, full_matrices=False)
    n = vt[2] if vt[2] @ n > 0 else -vt[2]
    d = -n @ centre
    mask = np.zeros(len(points), bool)
    finite = np.all(np.isfinite(points), axis=1)
    mask[finite] = np.abs(points[finite] @ n + d) < threshold
    return n, float(d), mask


def fit_plane_ransac(points: np.ndarray, threshold: float = 0.01, iterations: int = 200,
                     rng: np.random.Generator | None = None) -> tuple[np.ndarray, float, np.ndarray] | None:
    """Best plane through ``points`` (N, 3): (unit normal, d, inlier mask), refined by least squares.

    Returns None with fewer than 3 finite points.
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < 3:
        return None
    rng = rng or np.random.default_rng(0)
    best_count, best = -1, None
    for _ in range(iterations):
        a, b, c = pts[rng.choice(len(pts), 3, replace=False)]
        n = _cross3(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        d = -n @ a
        count = int(np.count_nonzero(np.abs(pts @ n + d) < threshold))
        if count > best_count:
            best_count, best = count, (n, d)
    if best is None:
        return None
    n, d = best
    return _refine_plane(points, pts, n, d, threshold)


def plane_hypotheses(pts: np.ndarray, iterations: int, rng: np.random.Generator, min_norm: float
                     ) -> tuple[np.ndarray, np.ndarray] | None:
    """``iterations`` random 3-point planes through ``pts`` (N, 3) at once: (unit normals (M, 3), offsets
    (M,)) with ``normal . p + offset = 0``, the degenerate samples (cross product norm <= ``min_norm``)
    dropped; None when all are degenerate. Points drawn with replacement by ``rng.integers``."""
    idx = rng.integers(0, len(pts), size=(iterations, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > min_norm
    if not np.any(ok):
        return None
    nrm = nrm[ok] / ln[ok, None]
    return nrm, -np.einsum("ij,ij->i", nrm, a[ok])


def fit_plane_ransac_batched(points: np.ndarray, threshold: float = 0.01, iterations: int = 100,
                             rng: np.random.Generator | None = None) -> tuple[np.ndarray, float, np.ndarray] | None:
    """:func:`fit_plane_ransac` with its hypotheses drawn and scored all at once, on at most ~800 of the
    points (one array operation: ~0.4 instead of ~2-4 ms for 100 hypotheses on 3000-10000 points), then
    refined on all of them the same way: for planes fitted in every frame.

    Same contract (unit normal, d, inlier mask; None with fewer than 3 finite points or no proper sample);
    the samples differ (drawn with replacement, degenerate ones dropped), so it is not bit-identical to it.
    """
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < 3:
        return None
    hyp = plane_hypotheses(pts, iterations, rng or np.random.default_rng(0), 1e-9)
    if hyp is None:
        return None
    nrm, off = hyp
    sub = pts[:: max(1, len(pts) // 800)]          # hypotheses scored on <= ~800 of the points
    counts = (np.abs(sub @ nrm.T + off) < threshold).sum(axis=0)
    k = int(np.argmax(counts))
    n, d = nrm[k], float(off[k])
    return _refine_plane(points, pts, n, d, threshold)


@dataclass(frozen=True)
class TablePlane:
    """The support plane in world coordinates: ``normal . p + d = 0``, normal pointing up.

    ``height`` is the plane's z at the world origin's x, y (m); ``inlier_fraction`` of the sampled points.
    """

    normal: np.ndarray
    d: float
    height: float
    inlier_fraction: float

    def signed_height(self, p_world: np.ndarray) -> np.ndarray:
        """Height (m) of points (..., 3) above the plane (negative below)."""
        return np.asarray(p_world) @ self.normal + self.d


def table_plane(depths: list[np.ndarray], K: np.ndarray, T_world_camera: np.ndarray, step: int = 4,
                threshold: float = 0.008, seed: int = 0) -> TablePlane | None:
    """Fit the table as the dominant near-horizontal plane of the lowest large surface in view.

    ``depths``: a few metric depth frames (NaN = missing). Planes whose normal is more than 25 degrees
    from world up are rejected (walls); of the horizontal ones the one with most support wins.
    """
    pts = []
    for d in depths:
        if d is None:
            continue
        p = depth_to_points(d, K, step).reshape(-1, 3)
        pts.append(apply(T_world_camera, p[np.isfinite(p[:, 2])]))
    if not pts:
        return None
    world = np.concatenate(pts)
    if len(world) < 50:
        return None
    rng = np.random.default_rng(seed)
    if len(world) > 20000:
        world = world[rng.choice(len(world), 20000, replace=False)]
    remaining = world
    best: TablePlane | None = None
    for _ in range(3):   # peel off up to three planes, keep the best horizontal one
        fit = fit_plane_ransac(remaining, threshold, 150, rng)
        if fit is None:
            break
        n, d, mask = fit
        if n[2] < 0:
            n, d = -n, -d
        frac = float(mask.mean()) * len(remaining) / len(world)
        if n[2] > np.cos(np.radians(25)) and (best is None or frac > best.inlier_fraction):
            best = TablePlane(normal=n, d=d, height=float(-d / n[2]), inlier_fraction=frac)
        remaining = remaining[~mask]
        if len(remaining) < 50:
            break
    return best
