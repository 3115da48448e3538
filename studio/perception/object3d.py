"""The object in 3D: its points, footprint, size and pose on the table, from a box and the depth image;
and the motion of a hinged part (a lid) held by the hand, from depth.

World frame z up, metres. The object frame is at the centre of its footprint on the table top, z up, x
along the footprint's long side (yaw from PCA of the points seen from above).

Hinged parts (:func:`track_part_planes`, :func:`fit_hinge`), camera frame (x right, y down, z forward),
metres, radians: the part the hand holds is taken to be a thin plate (a lid). At the start of contact
it is the plane (RANSAC, 6 mm) of the object's depth points near the grasp point that the grasp point
lies over (its projection lands within the extent of the plane's points + 3 cm, the hand at most ``max_gap_m`` above it); the
hand's box is left out. In each later frame the plane is refitted among the points near the previous
plane and its extent (pixel region: the object box and the previous plane's pixels widened by 40 px);
when that fails (the lid seen edge-on, or turned far in one frame) and a hinge is known from the
frames so far, the lid angle is searched about it (-8..+30 degrees from the last, 1 degree steps, the
angle with most points within 8 mm of the turned plane). :func:`fit_hinge` then finds the axis: its
direction is the normal of the plane the lid normals sweep, its position the line from which each
face of the plate keeps a constant distance (least squares over the frames fitted freely, one offset
per face: the camera sees the lid's top before it turns edge-on and its underside after; the two
offsets are tied to ``thickness_m`` apart, weakly, since the axis is poorly determined without it).
Measured on the synthetic box_open demonstrations (seeds 0-4 and 10-14): the lid angle within 1-3
degrees of the truth outside the edge-on frames, the axis within 2-9 mm of the true hinge, 0.25-0.4 s
CPU per 60-frame window.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from studio.perception.geometry import fit_plane_ransac, fit_plane_ransac_batched
from studio.transforms import apply, make_T, rot_z


def object_points(depth: np.ndarray | None, K: np.ndarray, T_world_camera: np.ndarray, box, table_height: float | None,
                  exclude_box=None, step: int = 2, min_height_m: float = 0.008) -> np.ndarray | None:
    """World points (P, 3) inside pixel ``box`` [x0, y0, x1, y1], above the table by ``min_height_m``,
    outside ``exclude_box`` (e.g. the hand). None when nothing is found."""
    if depth is None or box is None:
        return None
    h, w = depth.shape
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return None
    v, u = np.mgrid[y0:y1:step, x0:x1:step]
    z = depth[y0:y1:step, x0:x1:step]
    ok = np.isfinite(z)
    if exclude_box is not None:
        ok &= ~((u >= exclude_box[0]) & (u < exclude_box[2]) & (v >= exclude_box[1]) & (v < exclude_box[3]))
    if not ok.any():
        return None
    zz = z[ok]
    pc = np.stack([(u[ok] - K[0, 2]) / K[0, 0] * zz, (v[ok] - K[1, 2]) / K[1, 1] * zz, zz], axis=1)
    pw = apply(T_world_camera, pc)
    if table_height is not None:
        pw = pw[pw[:, 2] > table_height + min_height_m]
    return pw if len(pw) >= 10 else None


@dataclass
class ObjectEstimate:
    """T_world_object (4x4, footprint centre on the table, z up), size [x, y, z] (m), points used."""

    T_world_object: np.ndarray
    size: list[float]
    n_points: int


def estimate_object(points: np.ndarray | None, table_height: float) -> ObjectEstimate | None:
    """Footprint and height of an object from its world points (robust percentiles, yaw from PCA)."""
    if points is None or len(points) < 10:
        return None
    xy = points[:, :2]
    c = np.median(xy, axis=0)
    _, _, vt = np.linalg.svd(xy - xy.mean(axis=0), full_matrices=False)
    major = vt[0]
    yaw = float(np.arctan2(major[1], major[0]))
    R = rot_z(yaw)
    local = (xy - c) @ R[:2, :2]
    lo, hi = np.percentile(local, [2, 98], axis=0)
    centre_local = 0.5 * (lo + hi)
    centre = c + R[:2, :2] @ centre_local
    height = float(np.percentile(points[:, 2], 98) - table_height)
    size = [float(hi[0] - lo[0]), float(hi[1] - lo[1]), max(height, 0.01)]
    return ObjectEstimate(make_T(R, [centre[0], centre[1], table_height]), size, int(len(points)))


# ------------------------------------------------------------------------------------------------
# a hinged part (lid) held by the hand: plane tracking and hinge axis (camera frame, metres)
# ------------------------------------------------------------------------------------------------

@dataclass
class PartPlane:
    """The held part's plane in one frame, camera frame: ``normal . x = offset`` (unit normal, m), the
    points supporting it, and whether it was fitted freely (False: from the angle search about a hinge)."""

    normal: np.ndarray
    offset: float
    n_points: int
    free: bool


@dataclass
class Hinge:
    """A hinge axis in the camera frame: unit ``direction``, a ``point`` on it (m), the plate's face
    offsets from the axis along the normal (m, [the face on the normal's side, the other]), the lid angle (rad, about
    ``direction``, right-handed, 0 at the first frame) of each frame in ``angles``."""

    direction: np.ndarray
    point: np.ndarray
    face_offsets: np.ndarray
    angles: dict[int, float]
    residual_m: float
    planarity: float

    def rotation(self, angle: float) -> np.ndarray:
        """The 3x3 rotation by ``angle`` (rad) about the axis direction."""
        return rotation_about(self.direction, angle)

    def carry(self, p: np.ndarray, angle: float) -> np.ndarray:
        """Point ``p`` (camera frame, m, at angle 0) turned with the part to ``angle`` (rad)."""
        q = self.point
        return q + self.rotation(angle) @ (np.asarray(p, float) - q)


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rodrigues: the rotation by ``angle`` (rad) about unit-normalised ``axis``."""
    d = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0.0, -d[2], d[1]], [d[2], 0.0, -d[0]], [-d[1], d[0], 0.0]])
    return np.eye(3) + np.sin(angle) * Kx + (1.0 - np.cos(angle)) * Kx @ Kx


def _box_points_camera(depth, K: np.ndarray, box, exclude_box=None, step: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Camera points (P, 3) and their pixels (P, 2) inside ``box``, outside ``exclude_box``."""
    h, w = depth.shape[:2]
    x0, y0 = max(0, int(box[0])), max(0, int(box[1]))
    x1, y1 = min(w, int(np.ceil(box[2]))), min(h, int(np.ceil(box[3])))
    if x1 <= x0 or y1 <= y0:
        return np.zeros((0, 3)), np.zeros((0, 2))
    z = np.asarray(depth[y0:y1:step, x0:x1:step], dtype=float)    # (a DepthView converts only these)
    ok = z > 0                                                       # (False for NaN)
    us, vs = np.arange(x0, x1, step), np.arange(y0, y1, step)
    if exclude_box is not None:
        cu = (us >= exclude_box[0]) & (us < exclude_box[2])
        cv = (vs >= exclude_box[1]) & (vs < exclude_box[3])
        ok &= ~(cv[:, None] & cu[None, :])
    iv, iu = np.nonzero(ok)
    zz = z[iv, iu]
    u, v = us[iu], vs[iv]
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * zz, (v - K[1, 2]) / K[1, 1] * zz, zz], axis=1)
    return pc, np.stack([u, v], axis=1).astype(float)


def _plane_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(n, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(n, e1)


def _initial_plane(P: np.ndarray, grasp: np.ndarray, radius_m: float, max_gap_m: float, threshold: float,
                   rng: np.random.Generator):
    """The plane under the grasp point among points within ``radius_m`` of it (up to 3 RANSAC planes tried)."""
    pts = P[np.linalg.norm(P - grasp, axis=1) < radius_m]
    for _ in range(3):
        if len(pts) < 60:
            return None
        fit = fit_plane_ransac(pts, threshold, 200, rng)
        if fit is None:
            return None
        n, d, m = fit
        c = -d
        if n @ grasp - c < 0:      # the normal points to the hand's side
            n, c = -n, -c
        gap = float(n @ grasp - c)
        inl = pts[m]
        e1, e2 = _plane_basis(n)
        f1, f2 = grasp @ e1, grasp @ e2         # the grasp point's foot on the plane, in its basis
        b1, b2 = inl @ e1, inl @ e2
        over = b1.min() - 0.03 < f1 < b1.max() + 0.03 and b2.min() - 0.03 < f2 < b2.max() + 0.03
        if 0.0 < gap < max_gap_m and over and m.sum() >= 60:
            return n, float(c), m, pts
        pts = pts[~m]
    return None


def track_part_planes(depth_at, K: np.ndarray, frames: list[int], grasp_point: np.ndarray, hand_boxes,
                      object_boxes, radius_m: float = 0.15, max_gap_m: float = 0.1, threshold_m: float = 0.006,
                      thickness_m: float = 0.008, step: int = 2, init_frames: int = 6) -> dict[int, PartPlane]:
    """The held part's plane per frame of ``frames`` (consecutive, the first at rest), camera frame.

    ``depth_at(k)`` gives frame k's metric depth (H, W) (or None); ``grasp_point`` is the hand's grasp
    point (camera frame, m) at the start; the plane is looked for in the first ``init_frames`` frames and
    tracked from the first where it is found; ``hand_boxes`` / ``object_boxes`` are per-frame pixel
    boxes (None = unknown) of the whole video. Frames where the plane is lost are left out; an empty
    dict when no plane lies under the grasp point at the start.
    """
    rng = np.random.default_rng(0)
    out: dict[int, PartPlane] = {}
    if not frames:
        return out
    g = np.asarray(grasp_point, float)
    init = None
    for i, s in enumerate(frames[:init_frames]):     # the first frame with a plane under the grasp point
        d0, ob0 = depth_at(s), object_boxes[s]
        if d0 is None or ob0 is None:
            continue
        P, UV = _box_points_camera(d0, K, ob0, hand_boxes[s], step)
        init = _initial_plane(P, g, radius_m, max_gap_m, threshold_m, rng)
        if init is not None:
            frames = frames[i:]
            break
    if init is None:
        return out
    n, c, _, _ = init
    sel = np.linalg.norm(P - g, axis=1) < radius_m
    inl_mask = np.zeros(len(P), bool)
    inl_mask[sel] = np.abs(P[sel] @ n - c) < threshold_m
    inl, iuv = P[inl_mask], UV[inl_mask]
    out[s] = PartPlane(n, c, int(len(inl)), True)
    first_inl = inl
    for t in frames[1:]:
        d = depth_at(t)
        if d is None:
            continue
        roi = [iuv[:, 0].min() - 40, iuv[:, 1].min() - 40, iuv[:, 0].max() + 40, iuv[:, 1].max() + 40]
        ob = object_boxes[t]
        if ob is not None:
            roi = [min(roi[0], ob[0]), min(roi[1], ob[1]), max(roi[2], ob[2]), max(roi[3], ob[3])]
        P, UV = _box_points_camera(d, K, roi, hand_boxes[t], step)
        if len(P) < 30:
            continue
        e1, e2 = _plane_basis(n)
        a1, a2 = P @ e1, P @ e2
        b1, b2 = inl @ e1, inl @ e2
        cand = ((np.abs(P @ n - c) < 0.03) & (a1 > b1.min() - 0.03) & (a1 < b1.max() + 0.03)
                & (a2 > b2.min() - 0.03) & (a2 < b2.max() + 0.03))
        found = None
        if cand.sum() >= 60:
            fit = fit_plane_ransac_batched(P[cand], threshold_m, 100, rng)
            if fit is not None:
                n2, d2, m2 = fit
                c2 = -d2
                if n2 @ n < 0:
                    n2, c2 = -n2, -c2
                if n2 @ n >= np.cos(np.radians(20.0)) and m2.sum() >= 60:
                    idx = np.nonzero(cand)[0][m2]
                    found = (n2, float(c2), idx, True)
        if found is None:
            found = _angle_search(out, s, first_inl, P, thickness_m)
        if found is None:
            continue
        n, c, idx, free = found
        inl, iuv = P[idx], UV[idx]
        out[t] = PartPlane(n, c, int(len(idx)), free)
    return out


def _angle_search(planes: dict[int, PartPlane], s: int, first_inl: np.ndarray, P: np.ndarray, thickness_m: float,
                  threshold_m: float = 0.008):
    """The lid plane in a new frame by a 1D search of its angle about the hinge fitted so far."""
    hg = fit_hinge(planes, first_inl.mean(axis=0), thickness_m, min_span_deg=8.0, min_planes=4)
    if hg is None:
        return None
    d, q = hg.direction, hg.point
    n0 = planes[s].normal
    a_last = hg.angles[max(hg.angles)]
    rel0 = first_inl - q
    rel0 -= np.outer(rel0 @ d, d)
    rmax = float(np.linalg.norm(rel0, axis=1).max()) + 0.02
    u0 = rel0.mean(axis=0)
    u0 -= (u0 @ n0) * n0
    if np.linalg.norm(u0) < 1e-6:
        return None
    u0 /= np.linalg.norm(u0)
    rel = P - q
    radial = np.linalg.norm(rel - np.outer(rel @ d, d), axis=1) < rmax
    best = None
    for a in a_last + np.radians(np.arange(-8.0, 31.0, 1.0)):
        R = rotation_about(d, a)
        n, u = R @ n0, R @ u0
        h = _face_offset(hg, n)
        m = (np.abs(rel @ n - h) < threshold_m) & (rel @ u > -0.02) & radial
        cnt = int(m.sum())
        if best is None or cnt > best[1]:
            best = (a, cnt, m, n, h)
    a, cnt, m, nr, h = best
    if cnt < 30:
        return None
    return nr, float(nr @ q + h), np.nonzero(m)[0], False


def _face_offset(hg: Hinge, n: np.ndarray) -> float:
    """The plate face the camera (at the origin) sees for a lid normal ``n``: its offset from the axis."""
    c_upper = float(n @ hg.point + hg.face_offsets[0])
    return float(hg.face_offsets[0] if -c_upper > 0 else hg.face_offsets[1])


def fit_hinge(planes: dict[int, PartPlane], anchor: np.ndarray, thickness_m: float = 0.008,
              thickness_weight: float = 10.0, min_span_deg: float = 15.0, min_planes: int = 8,
              min_points: int = 100) -> Hinge | None:
    """The hinge axis of a plate from its planes over time (camera frame, m), or None when the planes
    do not turn by ``min_span_deg`` about one axis. ``anchor`` fixes the axis point's position along the
    axis (the point nearest to it). Only freely fitted planes with ``min_points`` points are used."""
    ks = sorted(k for k, p in planes.items() if p.free and p.n_points >= min_points)
    if len(ks) < min_planes:
        return None
    N = np.array([planes[k].normal for k in ks])
    C = np.array([planes[k].offset for k in ks])
    _, sv, vt = np.linalg.svd(N, full_matrices=False)
    d = vt[2]
    n0 = N[0]
    ang = np.array([np.arctan2(np.cross(n0, n) @ d, n0 @ n) for n in N])
    if np.ptp(ang) < np.radians(min_span_deg):
        return None
    if ang[np.argmax(np.abs(ang))] < 0:
        d, ang = -d, -ang
    upper = -C > 0          # the camera (at the origin) is on the normal's side: it sees that face
    A = np.hstack([N, upper[:, None].astype(float), (~upper)[:, None].astype(float)])
    # the faces' offsets differ by the plate's thickness (the normal's side face is the farther)
    tie = np.r_[0.0, 0.0, 0.0, 1.0, -1.0] * thickness_weight
    gauge = np.r_[d, 0.0, 0.0]
    keep = np.ones(len(N), bool)
    sol = None
    for _ in range(3):
        Aa = np.vstack([A[keep], gauge[None], tie[None]])
        rhs = np.r_[C[keep], d @ anchor, thickness_weight * thickness_m]
        sol = np.linalg.lstsq(Aa, rhs, rcond=None)[0]
        res = A @ sol - C
        med = float(np.median(np.abs(res[keep]))) + 1e-4
        new_keep = np.abs(res) < max(4.0 * med, 0.004)
        if new_keep.sum() < min_planes or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    res = A @ sol - C
    return Hinge(direction=d, point=sol[:3], face_offsets=sol[3:5].copy(),
                 angles={k: float(a) for k, a in zip(ks, ang)},
                 residual_m=float(np.sqrt(np.mean(res[keep] ** 2))), planarity=float(sv[2] / max(sv[1], 1e-9)))


def part_angles(planes: dict[int, PartPlane], hinge: Hinge, min_support: float = 0.3) -> dict[int, float]:
    """The part's angle (rad, about ``hinge.direction``, 0 at the first tracked frame) per tracked frame.

    Planes on fewer points than ``min_support`` x the median (the plate seen nearly edge-on, the least
    sure) are left out, the first frame's always kept."""
    if not planes:
        return {}
    k0 = min(planes)
    d, n0 = hinge.direction, planes[k0].normal
    few = min_support * float(np.median([p.n_points for p in planes.values()]))
    return {k: float(np.arctan2(np.cross(n0, p.normal) @ d, n0 @ p.normal)) for k, p in planes.items()
            if p.n_points >= few or k == k0}
