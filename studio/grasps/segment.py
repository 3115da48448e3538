"""Segmenting the object out of its crop: RANSAC plane removal, Euclidean clustering, the object's cluster.

World frame, z up, metres. Planes are ``n . p + d = 0`` with unit normal ``n``; horizontal planes have
``n`` pointing up. The crop holds the object, some table around it and maybe a wall behind it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from studio.perception.geometry import TablePlane


@dataclass
class Plane:
    """A plane found in the crop. kind: 'table', 'horizontal' or 'vertical'; fraction of the crop's points
    on it; removed: whether its points were taken out; why: the reason in words."""

    kind: str
    normal: np.ndarray
    d: float
    fraction: float
    removed: bool
    why: str


@dataclass
class ClusterInfo:
    """The object's cluster (world, m).

    points: (N, 3). centroid: (3,). axes: (3, 3) principal axes as columns, largest spread first (PCA).
    extents: (3,) size along each axis (max - min of the projections). n_points: N. label: cluster id.
    """

    points: np.ndarray
    centroid: np.ndarray
    axes: np.ndarray
    extents: np.ndarray
    n_points: int
    label: int = 0

    def to_json(self) -> dict:
        """Plain-list summary (no points)."""
        return {"centroid": self.centroid.round(5).tolist(), "axes": self.axes.round(5).tolist(),
                "extents": self.extents.round(5).tolist(), "n_points": int(self.n_points)}


@dataclass
class Segmentation:
    """Result of :func:`segment_object`: the object (or None), the other non-table points (obstacles),
    the planes found, warnings, the number of clusters and the table plane used."""

    cluster: ClusterInfo | None
    obstacles: np.ndarray
    planes: list[Plane] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    n_clusters: int = 0
    table: TablePlane | None = None


def fit_plane_constrained(points: np.ndarray, orientation: Literal["horizontal", "vertical", "any"],
                          threshold: float, iterations: int = 120, max_tilt_deg: float = 20.0,
                          rng: np.random.Generator | None = None) -> tuple[np.ndarray, float, np.ndarray] | None:
    """RANSAC plane through ``points`` (N, 3) whose normal is near world z ('horizontal' plane) or near the
    xy plane ('vertical' plane), within ``max_tilt_deg``. All hypotheses are scored at once.

    Returns (unit normal, d, inlier mask over ``points``) refined by least squares, or None (fewer than
    3 points or no hypothesis of that orientation).
    """
    n_pts = len(points)
    if n_pts < 3:
        return None
    rng = rng or np.random.default_rng(0)
    idx = rng.integers(0, n_pts, size=(iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    nrm = np.cross(b - a, c - a)
    norm = np.linalg.norm(nrm, axis=1)
    ok = norm > 1e-9
    nrm = nrm[ok] / norm[ok, None]
    a = a[ok]
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    if orientation == "horizontal":
        keep = np.abs(nrm[:, 2]) >= cos_tilt
    elif orientation == "vertical":
        keep = np.abs(nrm[:, 2]) <= np.sin(np.radians(max_tilt_deg))
    else:
        keep = np.ones(len(nrm), bool)
    nrm, a = nrm[keep], a[keep]
    if len(nrm) == 0:
        return None
    d = -np.einsum("ij,ij->i", nrm, a)
    sample = points if n_pts <= 1500 else points[rng.choice(n_pts, 1500, replace=False)]   # hypotheses scored on a subset
    counts = (np.abs(sample @ nrm.T + d) < threshold).sum(axis=0)
    best = int(np.argmax(counts))
    n, dd = nrm[best], d[best]
    inl = np.abs(points @ n + dd) < threshold
    if inl.sum() >= 3:
        centre = points[inl].mean(axis=0)
        _, _, vt = np.linalg.svd(points[inl] - centre, full_matrices=False)
        n2 = vt[2] if vt[2] @ n > 0 else -vt[2]
        tilt_ok = abs(n2[2]) >= cos_tilt if orientation == "horizontal" else \
            (abs(n2[2]) <= np.sin(np.radians(max_tilt_deg)) if orientation == "vertical" else True)
        if tilt_ok:
            n, dd = n2, -n2 @ centre
            inl = np.abs(points @ n + dd) < threshold
    if orientation == "horizontal" and n[2] < 0:
        n, dd = -n, -dd
    return n, float(dd), inl


def horizontal_planes(points: np.ndarray, threshold: float = 0.008, min_fraction: float = 0.1, planes: int = 3,
                      seed: int = 0) -> list[TablePlane]:
    """Up to ``planes`` horizontal planes peeled off ``points`` (N, 3, world) by RANSAC, each holding at least
    ``min_fraction`` of them, in the order found (the largest first)."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < 30:
        return []
    rng = np.random.default_rng(seed)
    remaining = pts
    found: list[TablePlane] = []
    for _ in range(planes):
        fit = fit_plane_constrained(remaining, "horizontal", threshold, 150, 20.0, rng)
        if fit is None:
            break
        n, d, mask = fit
        frac = float(mask.sum()) / len(pts)
        if frac < min_fraction:
            break
        found.append(TablePlane(normal=n, d=d, height=float(-d / n[2]), inlier_fraction=frac))
        remaining = remaining[~mask]
        if len(remaining) < 30:
            break
    return found


def find_table(points: np.ndarray, threshold: float = 0.008, min_fraction: float = 0.1, planes: int = 3,
               seed: int = 0, support_z: float | None = None) -> TablePlane | None:
    """The table: the lowest horizontal plane holding at least ``min_fraction`` of ``points`` (N, 3, world).

    Up to ``planes`` horizontal planes are peeled off; an object's top is higher than the table it stands
    on, so the lowest well-supported one wins. With ``support_z`` (world z, m: the lowest of the object's
    crop, where it stands), the highest plane not above it (within 2 cm) wins instead: a camera far from
    the table also sees the floor, the lowest plane, which the object does not stand on. None when no
    horizontal plane has the support.
    """
    found = horizontal_planes(points, threshold, min_fraction, planes, seed)
    if not found:
        return None
    if support_z is not None:
        under = [t for t in found if t.height <= support_z + 0.02]
        if under:
            return max(under, key=lambda t: t.height)
    return min(found, key=lambda t: t.height)


def remove_planes(points: np.ndarray, viewpoint: np.ndarray, table: TablePlane | None,
                  table_threshold: float = 0.01, plane_threshold: float = 0.006, wall_max_fraction: float = 0.5,
                  behind_m: float = 0.03, min_plane_points: int = 40, seed: int = 0
                  ) -> tuple[np.ndarray, list[Plane], TablePlane | None]:
    """Mask (N,) of the points that are not the table or a wall, the planes found, and the table used.

    - the table (given, or found in the crop by :func:`find_table`): points less than ``table_threshold``
      above it (or below it) go;
    - vertical planes (up to two): a plane holding more than ``wall_max_fraction`` of the crop's points
      is kept (it is most likely the object itself, e.g. a box side) unless it is far (3 ``behind_m``)
      behind everything else; a smaller one goes when it is behind the rest as seen from ``viewpoint`` (the
      camera, world m) by more than ``behind_m`` (a wall), since a side of the object is as near as the
      rest of it.
    """
    n = len(points)
    keep = np.ones(n, bool)
    planes: list[Plane] = []
    if n == 0:
        return keep, planes, table
    rng = np.random.default_rng(seed)
    if table is None:
        table = find_table(points, threshold=plane_threshold, seed=seed)
    if table is not None:
        h = points @ table.normal + table.d
        on = h < table_threshold
        keep &= ~on
        planes.append(Plane("table", table.normal, table.d, float(on.mean()), True,
                            f"the table (z = {table.height:.3f} m) and everything below it"))
    for _ in range(2):
        idx = np.flatnonzero(keep)
        if len(idx) < min_plane_points:
            break
        fit = fit_plane_constrained(points[idx], "vertical", plane_threshold, 120, 15.0, rng)
        if fit is None:
            break
        nv, dv, mask = fit
        if mask.sum() < min_plane_points:
            break
        frac = float(mask.sum()) / n
        inl, rest = points[idx[mask]], points[idx[~mask]]
        if len(rest) < min_plane_points:
            planes.append(Plane("vertical", nv, dv, frac, False, "nothing else above the table: kept as the object"))
            break
        dist_in = float(np.median(np.linalg.norm(inl - viewpoint, axis=1)))
        dist_rest = float(np.median(np.linalg.norm(rest - viewpoint, axis=1)))
        behind = dist_in - dist_rest
        if frac > wall_max_fraction and behind <= 3 * behind_m:
            planes.append(Plane("vertical", nv, dv, frac, False,
                                f"covers {frac:.0%} of the crop: kept as part of the object"))
            break
        if behind > behind_m:
            keep[idx[mask]] = False
            planes.append(Plane("vertical", nv, dv, frac, True, f"a wall {behind:.2f} m behind the object"))
        else:
            planes.append(Plane("vertical", nv, dv, frac, False, "as near as the object: kept as part of it"))
            break
    return keep, planes, table


def euclidean_clusters(points: np.ndarray, tolerance: float) -> tuple[np.ndarray, int]:
    """Connected components of ``points`` (N, 3) linking points closer than ``tolerance`` (m).

    Returns (labels (N,) 0..k-1 ordered by size, largest first; k).
    """
    n = len(points)
    if n == 0:
        return np.zeros(0, int), 0
    pairs = cKDTree(points).query_pairs(tolerance, output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    k, labels = connected_components(graph, directed=False)
    sizes = np.bincount(labels, minlength=k)
    order = np.argsort(-sizes, kind="stable")
    remap = np.empty(k, int)
    remap[order] = np.arange(k)
    return remap[labels], int(k)


def principal_axes(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centroid (3,), axes (3, 3) as columns by decreasing spread, extents (3,) m along them)."""
    c = points.mean(axis=0)
    if len(points) < 3:
        return c, np.eye(3), np.zeros(3)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    axes = vt.T.copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] = -axes[:, 2]
    proj = (points - c) @ axes
    return c, axes, proj.max(axis=0) - proj.min(axis=0)


#: a cluster with a point this close to the demonstrated contact point is what the hand touched (m)
TOUCH_RADIUS_M = 0.08


def pick_cluster(labels: np.ndarray, k: int, pixels: np.ndarray, box, min_points: int,
                 heights: np.ndarray | None = None, support_m: float = 0.03, points: np.ndarray | None = None,
                 touched: np.ndarray | None = None, touch_radius_m: float = TOUCH_RADIUS_M) -> int | None:
    """The object's cluster: the largest one near the box centre, standing on the table.

    Each cluster with at least ``min_points`` points scores (points inside ``box``) x exp(-2 r^2), r the
    distance of its mean pixel from the box centre in half-diagonals; with ``heights`` (N,) of the points
    above the table, a cluster whose bottom (5th percentile) is more than ``support_m`` above the table
    (a hand or a tool hovering in front of the object) scores exp(-((bottom - support_m) / support_m)^2)
    times less. None when no cluster qualifies.

    With ``points`` (N, 3) world m and ``touched`` (3,), the demonstrated contact point, a cluster with a
    point within ``touch_radius_m`` of it is preferred to any other and not penalised for hovering: the hand
    touched it, so it is the object (the demonstrator's hand is cut out before), held up by something the
    depth lost (a box on a riser whose sides went out with the vertical planes), and not the larger wall of
    the box next to it (a lid seen at a grazing angle breaks into rows of points).
    """
    x0, y0, x1, y1 = (float(v) for v in box)
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    half = max(1.0, 0.5 * np.hypot(x1 - x0, y1 - y0))
    best, best_score, best_near = None, 0.0, False
    for lab in range(k):
        m = labels == lab
        cnt = int(m.sum())
        if cnt < min_points:
            break            # labels are ordered by size
        uv = pixels[m]
        inside = np.count_nonzero((uv[:, 0] >= x0) & (uv[:, 0] < x1) & (uv[:, 1] >= y0) & (uv[:, 1] < y1))
        r = np.hypot(np.nanmean(uv[:, 0]) - cx, np.nanmean(uv[:, 1]) - cy) / half
        score = inside * float(np.exp(-2.0 * r * r))
        near = (touched is not None and points is not None and
                float(np.min(np.linalg.norm(points[m] - touched, axis=1))) <= touch_radius_m)
        if heights is not None and not near:
            bottom = float(np.percentile(heights[m], 5))
            if bottom > support_m:
                score *= float(np.exp(-((bottom - support_m) / support_m) ** 2))
        if score > 0 and (near, score) > (best_near, best_score):
            best, best_score, best_near = lab, score, near
    return best


#: a cluster floating at most this far above the object's top, inside its outline, is part of it (m)
ATTACH_GAP_M = 0.045
#: how far past the object's outline (in its horizontal principal axes) an attached part may reach (m)
ATTACH_MARGIN_M = 0.01


def attached_parts(points: np.ndarray, labels: np.ndarray, k: int, lab: int, heights: np.ndarray,
                   max_gap_m: float = ATTACH_GAP_M, margin_m: float = ATTACH_MARGIN_M) -> np.ndarray:
    """Labels of the clusters that belong to the object's cluster ``lab`` although the depth does not join
    them: a part that floats above it (its lowest point above the object's top, at most ``max_gap_m`` higher)
    and lies inside its outline (every point within ``margin_m`` of the object's extent along its two
    horizontal principal axes). Nothing floats, so such a part is held up by something the camera misses:
    the thin posts of a lid's bar handle (~1 cm at 1 m is a few depth pixels, often lost to noise and
    holes), a knob. The demonstrator's hand never counts: its pixels are left out before clustering.
    ``points`` (N, 3) world m, ``heights`` (N,) above the table (m)."""
    obj = labels == lab
    P = points[obj, :2]
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    proj = (P - c) @ vt.T
    lo, hi = proj.min(axis=0) - margin_m, proj.max(axis=0) + margin_m
    top = float(np.percentile(heights[obj], 99))
    out = []
    for other in range(k):
        m = labels == other
        if other == lab or m.sum() < 3:
            continue
        bottom = float(heights[m].min())
        if not (top - 0.005 < bottom <= top + max_gap_m):
            continue
        q = (points[m, :2] - c) @ vt.T
        if np.all((q >= lo) & (q <= hi)):
            out.append(other)
    return np.asarray(out, int)


def segment_object(points: np.ndarray, pixels: np.ndarray, box, viewpoint: np.ndarray, table: TablePlane | None,
                   cluster_tolerance: float = 0.012, min_points: int = 30, table_threshold: float = 0.01,
                   plane_threshold: float = 0.006, wall_max_fraction: float = 0.5, seed: int = 0,
                   support_m: float = 0.03, touched: np.ndarray | None = None) -> Segmentation:
    """Planes out, clusters found, the object's cluster kept (see :func:`remove_planes`, :func:`pick_cluster`)
    with the parts floating just above it that the depth did not join to it (:func:`attached_parts`).

    ``points`` (N, 3) world, ``pixels`` (N, 2) their image positions, ``box`` the object's pixel box,
    ``viewpoint`` the camera position (world). The obstacles are the other clusters standing on the table
    (bottom within 2 ``support_m`` of it); ones hovering higher (a hand, a held tool) are left out.
    ``touched``: the demonstrated contact point (world, m), if known (see :func:`pick_cluster`).
    """
    warnings: list[str] = []
    keep, planes, table = remove_planes(points, viewpoint, table, table_threshold, plane_threshold,
                                        wall_max_fraction, seed=seed)
    rest = np.flatnonzero(keep)
    if len(rest) < min_points:
        warnings.append(
            f"only the table (or a wall) is inside the object box ({len(rest)} point(s) above the table): "
            "the box may be on empty table or the object too flat to see; redraw the box around the object")
        return Segmentation(None, points[rest], planes, warnings, 0, table)
    labels, k = euclidean_clusters(points[rest], cluster_tolerance)
    heights = points[rest] @ table.normal + table.d if table is not None else None
    lab = pick_cluster(labels, k, pixels[rest], box, min_points, heights, support_m, points[rest],
                       None if touched is None else np.asarray(touched, float).reshape(3))
    if lab is None:
        warnings.append(f"no cluster of at least {min_points} points near the object box's centre: the object "
                        "is too small or its depth is missing; redraw the box or lower the voxel size")
        return Segmentation(None, points[rest], planes, warnings, k, table)
    m = labels == lab
    if heights is not None:
        m |= np.isin(labels, attached_parts(points[rest], labels, k, lab, heights))
    obj = points[rest[m]]
    c, axes, ext = principal_axes(obj)
    info = ClusterInfo(points=obj, centroid=c, axes=axes, extents=ext, n_points=len(obj), label=int(lab))
    # obstacles: the other clusters that stand on the table; one hovering above it is the demonstrator's
    # hand or the tool it holds, gone when the robot grasps
    obstacle = ~m
    if heights is not None:
        for other in range(k):
            mo = labels == other
            if not m[mo].any() and np.percentile(heights[mo], 5) > 2 * support_m:
                obstacle &= ~mo
    return Segmentation(info, points[rest[obstacle]], planes, warnings, k, table)
