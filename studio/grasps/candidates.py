"""Parallel-jaw grasp candidates on the object's cluster: sampling, collision checks, antipodal ranking.

Frames (world z up, metres): a grasp is ``T_world_grasp``, the end-effector frame of
:mod:`studio.planning.retarget` and :mod:`studio.robot.models`: origin at the grasp centre between the finger
pads (the tool-centre point), z = approach direction (out of the hand, into the object), y = the
fingers' closing axis, x = y cross z (across the pads). In that frame a point is ``(u, v, w)`` = (x, y, z).

The gripper model: two finger boxes of ``finger_width_m`` (x) by ``finger_thickness_m`` (y) by
``finger_depth_m`` (z), their inner faces ``max_opening_m`` apart when open, their tips
``tip_offset_m`` beyond the grasp centre along z; behind them the hand (palm) box of ``palm_thickness_m``
(x) by ``palm_length_m`` (y) by ``palm_depth_m`` (z). A candidate is valid when the object between the
pads is narrower than the opening (less a margin), enough points lie between the pads, no cloud point lies
inside a finger or the palm (the gripper arrives open along its approach axis), no part of the gripper is
below the table top, and no finger is in space the camera did not see behind the object.

Ranking (each part in [0, 1], weighted mean): ``antipodal`` (surface normals at the two contact sides
along the closing axis), ``contact`` (closeness to the demonstrated contact point, the depth along the
approach counting less), ``axis`` (approach against the preferred axis), ``narrow`` (closing where the
object is locally narrowest), ``centring`` (contacts at the middle of the pads, the extremes between them:
a deep grasp), ``level`` (a horizontal closing axis), ``balance`` (the cluster's centroid near the plane of
the closing and approach axes: no lever arm for the object's weight about the closing axis). Sampling is two-stage:
every hypothesis on a sparser cloud, the best ones turned a little about their approach and evaluated
again on the full cloud.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field
from scipy.ndimage import minimum_filter
from scipy.spatial import cKDTree

from studio.grasps.cloud import voxel_downsample
from studio.perception.geometry import TablePlane
from studio.transforms import make_T


class GripperGeometry(BaseModel):
    """A parallel-jaw gripper's size (m). ``GripperGeometry(0.08, 0.02, 0.045)`` is the Panda's hand.

    The first three fields may be given by position. Use :meth:`panda` / :meth:`ur` for the defaults of the
    built-in robots and ``model_copy(update=...)`` to edit one.
    """

    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    max_opening_m: float = Field(0.08, gt=0.0, le=0.5, description="distance between the finger pads fully open")
    finger_width_m: float = Field(0.02, gt=0.0, le=0.2, description="pad size across the closing axis (ee x)")
    finger_depth_m: float = Field(0.045, gt=0.0, le=0.3, description="pad length along the approach axis (ee z)")
    finger_thickness_m: float = Field(0.012, gt=0.0, le=0.1, description="finger thickness along the closing axis")
    tip_offset_m: float = Field(0.01, ge=0.0, le=0.2, description="how far the finger tips reach beyond the "
                                "grasp centre (tool-centre point) along the approach axis")
    palm_depth_m: float = Field(0.05, ge=0.0, le=0.5, description="hand body behind the fingers, along the "
                                "approach axis, checked for collisions")
    palm_length_m: float = Field(0.2, gt=0.0, le=1.0, description="hand body size along the closing axis")
    palm_thickness_m: float = Field(0.06, gt=0.0, le=0.5, description="hand body size across the closing axis")

    def __init__(self, max_opening_m: float = 0.08, finger_width_m: float = 0.02, finger_depth_m: float = 0.045,
                 **kwargs: Any):
        super().__init__(max_opening_m=max_opening_m, finger_width_m=finger_width_m,
                         finger_depth_m=finger_depth_m, **kwargs)

    @classmethod
    def panda(cls) -> "GripperGeometry":
        """The Franka hand: 8 cm opening, 2 cm wide, 4.5 cm deep pads."""
        return cls(0.08, 0.02, 0.045)

    @classmethod
    def ur(cls) -> "GripperGeometry":
        """A UR arm's parallel gripper: 8.5 cm opening, 2 cm wide, 4 cm deep pads, a smaller body."""
        return cls(0.085, 0.02, 0.04, tip_offset_m=0.005, palm_length_m=0.12, palm_thickness_m=0.05)

    @classmethod
    def for_robot(cls, name: str) -> "GripperGeometry":
        """The default gripper of a robot kind: 'panda', 'ur' or 'ur5'."""
        if name == "panda":
            return cls.panda()
        if name in ("ur", "ur5"):
            return cls.ur()
        from studio.grasps import GraspError
        raise GraspError(f"no default gripper for robot {name!r}; use 'panda' or 'ur', or give a GripperGeometry")


@dataclass
class GraspCandidate:
    """One grasp. ``T_world_grasp`` (4, 4): see the module docstring. ``width``: object extent between the
    pads along the closing axis (m). ``score`` in [0, 1], the weighted mean of ``parts`` (each in [0, 1]).
    ``approach``: which approach family produced it ('top_down', 'tilted', 'side', 'camera')."""

    T_world_grasp: np.ndarray
    width: float
    score: float
    parts: dict[str, float] = field(default_factory=dict)
    approach: str = ""

    @property
    def position(self) -> np.ndarray:
        """Grasp centre (3,), world m."""
        return self.T_world_grasp[:3, 3]

    @property
    def approach_dir(self) -> np.ndarray:
        """Unit approach direction (ee z), world."""
        return self.T_world_grasp[:3, 2]

    @property
    def closing_dir(self) -> np.ndarray:
        """Unit closing axis (ee y), world."""
        return self.T_world_grasp[:3, 1]

    def to_json(self) -> dict:
        """Plain-list form for the API."""
        return {"T_world_grasp": np.round(self.T_world_grasp, 6).tolist(), "width": round(float(self.width), 5),
                "score": round(float(self.score), 5), "parts": {k: round(float(v), 5) for k, v in self.parts.items()},
                "approach": self.approach}


@dataclass
class SamplerConfig:
    """Numbers of :func:`sample_candidates` (see ``GraspSettings`` for their meaning)."""

    n_samples: int = 120
    approaches_per_sample: int = 6
    contact_fraction: float = 0.4
    contact_radius_m: float = 0.03
    preferred_axis: Literal["top_down", "camera", "none"] = "top_down"
    width_margin_m: float = 0.004
    table_clearance_m: float = 0.003
    min_width_m: float = 0.004
    min_region_points: int = 8
    contact_eps_m: float = 0.004
    antipodal_cone_deg: float = 35.0
    max_collision_points: int = 1
    normal_k: int = 12
    weights: dict[str, float] = field(default_factory=lambda: {"antipodal": 1.0, "contact": 1.0, "axis": 0.5,
                                                               "centring": 0.25,
                                                               "narrow": 0.5, "level": 0.5, "balance": 0.0})
    contact_sigma_m: float = 0.02
    balance_sigma_m: float = 0.03
    contact_depth_weight: float = 0.6
    narrow_scale_m: float = 0.005
    nms_distance_m: float = 0.01
    nms_angle_deg: float = 20.0
    coarse_voxel_m: float = 0.009
    palm_voxel_m: float = 0.012
    refine_top: int = 40
    refine_turns_deg: tuple[float, ...] = (0.0, -10.0, 10.0, -20.0, 20.0)
    seed: int = 0


def estimate_normals(points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None) -> np.ndarray:
    """Unit surface normals (N, 3) from the PCA of each point's ``k`` nearest neighbours, turned towards
    ``viewpoint`` (the camera: visible surfaces face it), else arbitrary sign."""
    n = len(points)
    if n < 3:
        return np.tile([0.0, 0.0, 1.0], (n, 1))
    k = int(min(k, n))
    _, idx = cKDTree(points).query(points, k=k)
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    nrm = vecs[:, :, 0]
    if viewpoint is not None:
        flip = np.einsum("ij,ij->i", nrm, viewpoint - points) < 0
        nrm[flip] = -nrm[flip]
    return nrm


def approach_directions(centroid: np.ndarray, camera_position: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """Approach unit vectors (A, 3) and their family labels: top-down, tilted by 30 and 55 degrees from
    vertical at 8 azimuths, horizontal (side) at 8 azimuths, and along the camera-object axis."""
    dirs, labels = [np.array([0.0, 0.0, -1.0])], ["top_down"]
    for tilt in (np.radians(30), np.radians(55)):
        for az in np.radians(np.arange(0, 360, 45)):
            dirs.append(np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)]))
            labels.append("tilted")
    for az in np.radians(np.arange(0, 360, 45)):
        dirs.append(np.array([np.cos(az), np.sin(az), 0.0]))
        labels.append("side")
    cam = np.asarray(centroid, float) - np.asarray(camera_position, float)
    if np.linalg.norm(cam) > 1e-6:
        dirs.append(cam / np.linalg.norm(cam))
        labels.append("camera")
    return np.array(dirs), labels


def grasp_rotation(approach: np.ndarray, closing: np.ndarray) -> np.ndarray:
    """R_world_ee with z = ``approach`` and y = ``closing`` made perpendicular to it; x = y cross z."""
    z = approach / np.linalg.norm(approach)
    y = closing - (closing @ z) * z
    y /= np.linalg.norm(y)
    return np.stack([np.cross(y, z), y, z], axis=1)


def _rot_z(a: float) -> np.ndarray:
    c, s_ = np.cos(a), np.sin(a)
    return np.array([[c, -s_, 0.0], [s_, c, 0.0], [0.0, 0.0, 1.0]])


def _box_min_height(centres: np.ndarray, R: np.ndarray, table: TablePlane, u: float, v: float,
                    w0: float, w1: float) -> np.ndarray:
    """Lowest height above ``table`` of an ee-frame box |x| <= u, |y| <= v, z in [w0, w1] for each pose."""
    n = table.normal
    ax = np.einsum("cij,i->cj", R, n)          # n . (R e_k) per axis
    base = centres @ n + table.d
    return base - np.abs(ax[:, 0]) * u - np.abs(ax[:, 1]) * v + np.minimum(ax[:, 2] * w0, ax[:, 2] * w1)


@dataclass
class _Eval:
    centres: np.ndarray      # (C, 3) final grasp centres
    width: np.ndarray        # (C,)
    valid: np.ndarray        # (C,) bool
    reason: np.ndarray       # (C,) int code, 0 = valid
    antipodal: np.ndarray    # (C,)
    centring: np.ndarray     # (C,)


#: sine of the closing axis' tilt from horizontal at which the 'level' part falls to 0.37
LEVEL_SCALE = 0.3

#: weight of a surface normal's component along the approach axis in the antipodal test (1 = plain 3D angle)
APPROACH_NORMAL_WEIGHT = 0.5

REASONS = {1: "too_few_points", 2: "too_wide", 3: "collides_with_points", 4: "below_table", 5: "finger_in_unseen_space"}


@dataclass
class _Pairs:
    """(hypothesis, point) pairs whose point lies in the hypothesis' slab |u| <= u_max, hypothesis-sorted,
    with the point's ee-frame coordinates (u, v, w) relative to the hypothesis' first centre."""

    h: np.ndarray
    j: np.ndarray
    u: np.ndarray
    v: np.ndarray
    w: np.ndarray
    starts: np.ndarray
    counts: np.ndarray


def _pairs(points: np.ndarray, centres: np.ndarray, R: np.ndarray, u_max: float,
           w_lim: tuple[float, float] | None = None) -> _Pairs:
    """The (hypothesis, point) pairs with the point in the hypothesis' slab |u| <= ``u_max`` and, with
    ``w_lim``, its depth ``w`` along the approach within [w_lim[0], w_lim[1]] (points deeper or farther
    behind cannot touch the gripper wherever the evaluation moves it). The slab test is a dense (C, N)
    float32 product on coordinates relative to the points' mean (sub-micrometre rounding)."""
    C = len(centres)
    if len(points) == 0 or C == 0:
        z = np.zeros(0)
        return _Pairs(z.astype(int), z.astype(int), z, z, z, np.zeros(C, int), np.zeros(C, int))
    o = points.mean(axis=0)
    p32 = np.ascontiguousarray((points - o).T, dtype=np.float32)             # (3, N)
    r0 = R[:, :, 0].astype(np.float32)
    U = r0[:, 0:1] * p32[0] + r0[:, 1:2] * p32[1] + r0[:, 2:3] * p32[2]
    U -= np.sum((centres - o) * R[:, :, 0], axis=1).astype(np.float32)[:, None]
    flat = np.flatnonzero(np.abs(U) <= u_max)
    h, j = np.divmod(flat, len(points))
    u = U.ravel()[flat].astype(float)
    d = points[j] - centres[h]
    w = np.einsum("mk,mk->m", d, R[h, :, 2])
    if w_lim is not None:
        keep = (w >= w_lim[0]) & (w <= w_lim[1])
        h, j, u, d, w = h[keep], j[keep], u[keep], d[keep], w[keep]
    v = np.einsum("mk,mk->m", d, R[h, :, 1])
    counts = np.bincount(h, minlength=C)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    return _Pairs(h, j, u, v, w, starts, counts)


def _seg_min(vals: np.ndarray, mask: np.ndarray, pr: _Pairs) -> np.ndarray:
    """Per-hypothesis minimum of ``vals`` over pairs where ``mask`` (inf where none)."""
    x = np.where(mask, vals, np.inf)
    if len(x) == 0:
        return np.full(len(pr.counts), np.inf)
    out = np.minimum.reduceat(x, np.minimum(pr.starts, len(x) - 1))
    return np.where(pr.counts > 0, out, np.inf)


def _seg_max(vals: np.ndarray, mask: np.ndarray, pr: _Pairs) -> np.ndarray:
    return -_seg_min(-vals, mask, pr)


def _seg_sum(vals: np.ndarray, pr: _Pairs) -> np.ndarray:
    return np.bincount(pr.h, weights=vals, minlength=len(pr.counts))


def evaluate(centres: np.ndarray, R: np.ndarray, vlo: np.ndarray, vhi: np.ndarray, points: np.ndarray,
             normals: np.ndarray, obstacles: np.ndarray, table: TablePlane | None, g: GripperGeometry,
             cfg: SamplerConfig, palm_points: np.ndarray | None = None) -> _Eval:
    """Evaluate C grasp hypotheses at once.

    ``centres`` (C, 3) and ``R`` (C, 3, 3) a first pose; ``vlo``/``vhi`` (C,) the window along the
    closing axis (ee y, m) in which the object is looked for (a seed on the object's surface whose normal
    is +y looks on its -y side). Pass 1 finds the object's extent in the window and the band of depths
    (ee z) where its extremes are; pass 2 re-centres the grasp between the extremes, at the middle of that
    band (or, when that is too wide or collides, at the seed's depth), and checks width, collisions and
    the table. ``points``/``normals``: the object's cluster; ``obstacles``: other non-table points.
    Re-centring moves along ee y and z only, so the points in each grasp's slab across the pads (ee x)
    are found once (as point-hypothesis pairs) and reused. The hand body is checked against
    ``palm_points`` (a sparser cloud of the object and obstacles; default: both as they are).
    """
    C = len(centres)
    fw = g.finger_width_m / 2
    w_lo, w_hi = -(g.finger_depth_m - g.tip_offset_m), g.tip_offset_m
    ce = cfg.contact_eps_m
    ext = 0.5 * g.finger_depth_m
    if palm_points is None:
        palm_points = np.concatenate([points, obstacles]) if len(obstacles) else points
    # depths (ee z) the evaluation can move a grasp by (see _pass2's callers below): points outside
    # them cannot touch the fingers or the palm
    dw_min, dw_max = min(0.0, w_lo + 0.01), w_hi + ext + pad_middle_depth(g)
    fingers_w = (w_lo + dw_min - 1e-3, w_hi + dw_max + 1e-3)
    palm_w = (w_lo - g.palm_depth_m + dw_min - 1e-3, w_lo + dw_max + 1e-3)
    pr = _pairs(points, centres, R, fw, fingers_w)
    po = _pairs(obstacles, centres, R, fw, fingers_w)
    pp = _pairs(palm_points, centres, R, g.palm_thickness_m / 2, palm_w)
    u, v, w = pr.u, pr.v, pr.w
    in_fw = np.abs(u) <= fw
    # pass 1: the object's extent in the window through the seed, and the depth band of its extremes
    reg = in_fw & (w >= w_lo) & (w <= w_hi + ext) & (v >= vlo[pr.h]) & (v <= vhi[pr.h])
    vmin, vmax = _seg_min(v, reg, pr), _seg_max(v, reg, pr)
    has = np.isfinite(vmin)
    vmin, vmax = np.where(has, vmin, 0.0), np.where(has, vmax, 0.0)
    cont = reg & ((v <= vmin[pr.h] + ce) | (v >= vmax[pr.h] - ce))
    with np.errstate(invalid="ignore"):
        band = 0.5 * (_seg_min(w, cont, pr) + _seg_max(w, cont, pr))
    band = np.where(np.isfinite(band), band, 0.0)
    band = np.clip(band, w_lo + 0.01, w_hi + ext)
    vmid = 0.5 * (vmin + vmax)
    # the extremes at the middle of the pads (a deep grasp: a curved object's widest section, which the
    # camera sees only from above, is then between the pads, not below their tips, where squeezing would
    # push the object out of the hand); where that is invalid (table, collision), shallower, then the
    # seed's own depth
    deep = pad_middle_depth(g)
    best = _pass2(pr, po, pp, vmid, band + deep, centres, R, normals, table, g, cfg)
    for dw in (band + 0.5 * deep, band, np.zeros(C)):
        again = best.reason >= 2
        if not again.any():
            break
        res = _pass2(pr, po, pp, vmid, dw, centres, R, normals, table, g, cfg, only=again)
        take = again & res.valid
        for name in ("centres", "width", "valid", "reason", "antipodal", "centring"):
            getattr(best, name)[take] = getattr(res, name)[take]
    return best


def pad_middle_depth(g: GripperGeometry) -> float:
    """How far (m) the middle of the finger pads lies behind the grasp centre along the approach axis."""
    return max(0.0, g.finger_depth_m / 2 - g.tip_offset_m)


def _pass2(pr: _Pairs, po: _Pairs, pp: _Pairs, dv: np.ndarray, dw: np.ndarray, centres: np.ndarray, R: np.ndarray,
           normals: np.ndarray, table: TablePlane | None, g: GripperGeometry, cfg: SamplerConfig,
           only: np.ndarray | None = None) -> _Eval:
    """Width, collisions, table and quality of the grasps moved by ``dv`` along ee y and ``dw`` along ee z
    from ``centres``, then re-centred between the object's extremes along the closing axis. ``only``: a
    mask of the hypotheses to evaluate (the others come back invalid)."""
    C = len(centres)
    fw, open_ = g.finger_width_m / 2, g.max_opening_m
    w_lo, w_hi = -(g.finger_depth_m - g.tip_offset_m), g.tip_offset_m
    half_len = max(g.palm_length_m, open_ + 2 * g.finger_thickness_m) / 2
    act = np.ones(C, bool) if only is None else only
    sel = act[pr.h]
    u, v, w = pr.u, pr.v - dv[pr.h], pr.w - dw[pr.h]
    au = np.abs(u)
    strip = sel & (au <= fw) & (w >= w_lo) & (w <= w_hi)
    reg = strip & (np.abs(v) <= open_ / 2)
    with np.errstate(invalid="ignore"):
        v0 = 0.5 * (_seg_min(v, reg, pr) + _seg_max(v, reg, pr))
    v0 = np.where(np.isfinite(v0), v0, 0.0)
    v = v - v0[pr.h]
    shift = dv + v0
    new_c = centres + R[:, :, 1] * shift[:, None] + R[:, :, 2] * dw[:, None]
    av = np.abs(v)
    reg = strip & (av <= open_ / 2)
    n_reg = _seg_sum(reg.astype(float), pr)
    vmin, vmax = _seg_min(v, reg, pr), _seg_max(v, reg, pr)
    width = np.where(n_reg > 0, vmax - vmin, 0.0)
    vmin, vmax = np.where(n_reg > 0, vmin, 0.0), np.where(n_reg > 0, vmax, 0.0)
    hit = strip & (av > open_ / 2) & (av <= open_ / 2 + g.finger_thickness_m)
    hits = _seg_sum(hit.astype(float), pr)
    if len(po.h):
        vo, wo = po.v - shift[po.h], po.w - dw[po.h]
        ho = act[po.h] & (wo >= w_lo) & (wo <= w_hi) & (np.abs(vo) <= open_ / 2 + g.finger_thickness_m)
        hits += _seg_sum(ho.astype(float), po)
    if len(pp.h):
        vp, wp = pp.v - shift[pp.h], pp.w - dw[pp.h]
        hp = act[pp.h] & (wp < w_lo) & (wp >= w_lo - g.palm_depth_m) & (np.abs(vp) <= half_len)
        hits += _seg_sum(hp.astype(float), pp)
    reason = np.zeros(C, int)
    reason[(n_reg < cfg.min_region_points) | (width < cfg.min_width_m)] = 1
    reason[(reason == 0) & (width > open_ - cfg.width_margin_m)] = 2
    reason[(reason == 0) & (hits > cfg.max_collision_points)] = 3
    if table is not None:
        uu, vv = fw, open_ / 2 + g.finger_thickness_m
        low = np.minimum(_box_min_height(new_c, R, table, uu, vv, w_lo, w_hi),
                         _box_min_height(new_c, R, table, g.palm_thickness_m / 2, half_len,
                                         w_lo - g.palm_depth_m, w_lo))
        reason[(reason == 0) & (low < cfg.table_clearance_m)] = 4
    reason[~act] = 1
    antipodal, centring = _quality(pr, v, w, reg & (reason == 0)[pr.h], vmin, vmax, R, normals, cfg.contact_eps_m,
                                   w_lo, cfg.antipodal_cone_deg, pad_middle_depth(g))
    return _Eval(new_c, width, reason == 0, reason, antipodal, centring)


def _quality(pr: _Pairs, v: np.ndarray, w: np.ndarray, reg: np.ndarray, vmin: np.ndarray, vmax: np.ndarray,
             R: np.ndarray, normals: np.ndarray, ce: float, w_lo: float, cone_deg: float, pad_mid: float = 0.0
             ) -> tuple[np.ndarray, np.ndarray]:
    """(antipodal, centring) in [0, 1] per hypothesis from the pairs between its pads (``reg``); centring
    is 1 when the contacts lie ``pad_mid`` (m) behind the grasp centre, at the middle of the pads."""
    C = len(vmin)
    antipodal, centring = np.zeros(C), np.zeros(C)
    side_hi = reg & (v >= vmax[pr.h] - ce)
    side_lo = reg & (v <= vmin[pr.h] + ce)
    m = side_hi | side_lo
    if not m.any():
        return antipodal, centring
    h, n = pr.h[m], normals[pr.j[m]]
    # antipodal: surface normals at the two contact sides against the closing axis, their component along
    # the approach counting less (the visible part of a curved side faces the camera and tilts towards it,
    # while the hidden extreme point, where the pad touches, has its normal along the closing axis)
    nx = np.einsum("mk,mk->m", n, R[h, :, 0])
    ny = np.abs(np.einsum("mk,mk->m", n, R[h, :, 1]))
    nz = np.einsum("mk,mk->m", n, R[h, :, 2]) * APPROACH_NORMAL_WEIGHT
    wgt = np.sqrt(nx * nx + ny * ny + nz * nz)
    cmax = np.cos(np.radians(cone_deg))
    good = np.clip((ny / np.maximum(wgt, 1e-6) - cmax) / (1 - cmax), 0.0, 1.0) * wgt
    for side in (side_hi[m], side_lo[m]):
        cnt = np.bincount(h, weights=side.astype(float), minlength=C)
        num = np.bincount(h, weights=good * side, minlength=C)
        den = np.bincount(h, weights=wgt * side, minlength=C) + 0.2 * cnt
        antipodal += 0.5 * np.where(cnt > 0, 1.2 * num / np.maximum(den, 1e-9), 0.0)
    antipodal = np.clip(antipodal, 0.0, 1.0)
    with np.errstate(invalid="ignore"):
        wc = 0.5 * (_seg_min(w, m, pr) + _seg_max(w, m, pr))
    wc = np.where(np.isfinite(wc), wc, w_lo)
    centring = np.exp(-0.5 * ((wc + pad_mid) / 0.01) ** 2)
    return antipodal, centring


@dataclass
class DepthView:
    """What the camera saw around the object: the nearest depth (m, camera z) per pixel of a window.

    ``zmap`` (h, w) with ``inf`` where there was no reading; ``origin`` (u0, v0) its top-left pixel;
    ``K`` (3, 3) and ``T_camera_world`` (4, 4) project world points into it.
    """

    zmap: np.ndarray
    origin: tuple[int, int]
    K: np.ndarray
    T_camera_world: np.ndarray

    @classmethod
    def from_points(cls, points_world: np.ndarray, pixels: np.ndarray, K: np.ndarray,
                    T_camera_world: np.ndarray, fill_px: int = 2) -> "DepthView":
        """From fused crop points (N, 3, world) and their pixels (N, 2); each pixel takes the nearest
        reading within ``fill_px`` pixels."""
        uv = np.floor(pixels).astype(int)
        u0, v0 = uv.min(axis=0) if len(uv) else (0, 0)
        u1, v1 = uv.max(axis=0) + 1 if len(uv) else (1, 1)
        z = points_world @ T_camera_world[2, :3] + T_camera_world[2, 3]
        zmap = np.full((v1 - v0, u1 - u0), np.inf)
        np.minimum.at(zmap, (uv[:, 1] - v0, uv[:, 0] - u0), z)
        if fill_px > 0:   # close the gaps between sparse readings (subsampled pixels, dropouts)
            zmap = minimum_filter(zmap, size=2 * fill_px + 1, mode="constant", cval=np.inf)
        return cls(zmap, (int(u0), int(v0)), np.asarray(K, float), np.asarray(T_camera_world, float))

    def hidden(self, points_world: np.ndarray, tol: float) -> np.ndarray:
        """(N,) True for world points more than ``tol`` (m) behind the seen surface (in unseen space)."""
        pc = points_world @ self.T_camera_world[:3, :3].T + self.T_camera_world[:3, 3]
        out = np.zeros(len(pc), bool)
        front = pc[:, 2] > 1e-6
        u = np.floor(self.K[0, 0] * pc[front, 0] / pc[front, 2] + self.K[0, 2]).astype(int) - self.origin[0]
        v = np.floor(self.K[1, 1] * pc[front, 1] / pc[front, 2] + self.K[1, 2]).astype(int) - self.origin[1]
        h, w = self.zmap.shape
        inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        idx = np.flatnonzero(front)[inside]
        out[idx] = pc[idx, 2] > self.zmap[v[inside], u[inside]] + tol
        return out


def hidden_fingers(centres: np.ndarray, R: np.ndarray, view: DepthView, g: GripperGeometry,
                   tol: float = 0.015) -> np.ndarray:
    """(C,) True where a finger of the grasp would be in space the camera did not see: behind the seen
    surface of the object (``view``) by more than ``tol`` (the object's hidden back, or the inside of a
    solid, where no point can collide). Each finger is probed on its centre line at the tip, the middle and the root; two hidden
    probes reject the grasp."""
    w_lo, w_hi = -(g.finger_depth_m - g.tip_offset_m), g.tip_offset_m
    vf = g.max_opening_m / 2 + g.finger_thickness_m / 2
    probes = np.array([[0.0, sv, w] for sv in (-vf, vf) for w in (w_hi - 0.005, 0.5 * (w_lo + w_hi), w_lo + 0.005)])
    q = centres[:, None, :] + np.einsum("cij,pj->cpi", R, probes)            # (C, P, 3)
    return view.hidden(q.reshape(-1, 3), tol).reshape(len(centres), -1).sum(axis=1) >= 2


def contact_part(centres: np.ndarray, approach: np.ndarray, contact_point: np.ndarray, sigma: float,
                 depth_weight: float) -> np.ndarray:
    """Closeness (C,) in [0, 1] of grasp centres (C, 3) to the demonstrated contact point (3,), world m.

    The offset is split along each grasp's ``approach`` (C, 3) and across it; the part along the approach
    counts ``depth_weight`` times (a demonstrated grasp point says where on the object the hand closed; how
    deep the fingers go follows from the object's shape, and the hand's grasp point at first contact sits
    above the surface). Score = exp(-d^2 / (2 sigma^2)).
    """
    d = centres - contact_point[None, :]
    along = np.sum(d * approach, axis=1)
    across = d - along[:, None] * approach
    dist2 = np.sum(across ** 2, axis=1) + (depth_weight * along) ** 2
    return np.exp(-0.5 * dist2 / sigma ** 2)


def drop_onto_top(point: np.ndarray, cloud: np.ndarray, radius: float = 0.015) -> np.ndarray:
    """``point`` (3,) lowered onto the top of the ``cloud`` (N, 3) below it when it floats above it (world z up):
    the highest cloud point within ``radius`` (m) horizontally gives the height. A demonstrated grasp point is
    inside the palm, centimetres above an object grasped from above; where on the object the hand closed is
    its horizontal position. A point inside or beside the object is returned as it is."""
    p = np.asarray(point, float).copy()
    near = np.hypot(cloud[:, 0] - p[0], cloud[:, 1] - p[1]) <= radius
    if near.any():
        top = float(cloud[near, 2].max())
        if p[2] > top:
            p[2] = top
    return p


def sample_candidates(points: np.ndarray, normals: np.ndarray, obstacles: np.ndarray, table: TablePlane | None,
                      camera_position: np.ndarray, contact_point: np.ndarray | None, g: GripperGeometry,
                      cfg: SamplerConfig, chunk: int = 256, view: DepthView | None = None
                      ) -> tuple[list[GraspCandidate], dict[str, int], list[GraspCandidate]]:
    """Grasp candidates on the cluster ``points`` (N, 3) with ``normals`` (N, 3), ranked best first.

    Seeds are cluster points (a ``contact_fraction`` of them among those within ``contact_radius_m`` of
    the cluster point nearest ``contact_point``, when given). For each seed, ``approaches_per_sample`` approach directions (the preferred
    one always) give a closing axis along the seed's normal made perpendicular to the approach (an
    antipodal guess); a normal nearly along the approach uses the cluster's thinnest horizontal direction
    instead, with the seed as the centre. With ``view`` (what the camera saw), grasps with a finger in
    unseen space are rejected. Returns (candidates after non-maximum suppression, counts of the
    rejection reasons, every valid refined candidate before the suppression, best first).
    """
    rng = np.random.default_rng(cfg.seed)
    n = len(points)
    contact_ref = None if contact_point is None else drop_onto_top(contact_point, points)
    centroid = points.mean(axis=0)
    dirs, labels = approach_directions(centroid, camera_position)
    if cfg.preferred_axis == "camera":
        pref_idx = len(dirs) - 1 if labels[-1] == "camera" else 0
    elif cfg.preferred_axis == "top_down":
        pref_idx = 0
    else:
        pref_idx = None
    pref_dir = dirs[pref_idx] if pref_idx is not None else None
    # seeds
    n_seeds = int(cfg.n_samples)
    seeds: list[int] = []
    if contact_point is not None:
        # the cluster points nearest the contact point (it may lie off the surface: the hand's grasp point
        # at first contact is in the palm, above the object): those within contact_radius_m of the nearest
        dist = np.linalg.norm(points - contact_point, axis=1)
        near = np.flatnonzero(dist <= dist.min() + cfg.contact_radius_m)
        if len(near):
            k = min(len(near), int(round(cfg.contact_fraction * n_seeds)))
            seeds.extend(rng.choice(near, k, replace=False).tolist())
    rest = n_seeds - len(seeds)
    seeds.extend(rng.choice(n, rest, replace=n < rest).tolist())
    seeds_a = np.array(seeds, int)
    # thinnest horizontal direction of the cluster (for seeds whose normal is along the approach)
    xy = points[:, :2] - centroid[:2]
    _, _, vt = np.linalg.svd(xy, full_matrices=False) if n >= 2 else (None, None, np.eye(2))
    minor = np.array([vt[1, 0], vt[1, 1], 0.0])
    # hypotheses: (seed, approach) pairs, closing along the seed's normal made perpendicular to the approach
    open_ = g.max_opening_m
    A = len(dirs)
    k = int(min(A, cfg.approaches_per_sample))
    S = len(seeds_a)
    if pref_idx is not None:
        others = np.array([i for i in range(A) if i != pref_idx])
        perm = others[np.argsort(rng.random((S, len(others))), axis=1)[:, :k - 1]]
        pick = np.concatenate([np.full((S, 1), pref_idx), perm], axis=1)
    else:
        pick = np.argsort(rng.random((S, A)), axis=1)[:, :k]
    a = dirs[pick].reshape(-1, 3)                                   # (S*k, 3)
    nrm = np.repeat(normals[seeds_a], pick.shape[1], axis=0)
    perp = nrm - np.sum(a * nrm, axis=1, keepdims=True) * a
    pn = np.linalg.norm(perp, axis=1)
    on_normal = pn >= 0.3
    alt = minor[None, :] - (a @ minor)[:, None] * a
    bad = np.linalg.norm(alt, axis=1) < 1e-3
    alt[bad] = np.cross(a[bad], [1.0, 0.0, 0.0])
    c = np.where(on_normal[:, None], perp / np.maximum(pn, 1e-9)[:, None], alt)
    y = c - np.sum(c * a, axis=1, keepdims=True) * a
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    R_all = np.stack([np.cross(y, a), y, a], axis=2)
    C_all = np.repeat(points[seeds_a], pick.shape[1], axis=0)
    lo_all = np.where(on_normal, -open_, -open_ / 2)
    hi_all = np.where(on_normal, cfg.contact_eps_m, open_ / 2)
    a_all = pick.reshape(-1)
    # coarse pass on a sparser cloud, then the best ones again on the full cloud
    coarse, _ = voxel_downsample(points, cfg.coarse_voxel_m) if cfg.coarse_voxel_m > 0 else (points, None)
    if len(coarse) < 0.8 * n:
        _, nn = cKDTree(points).query(coarse)
        coarse_n = normals[nn]
    else:
        coarse, coarse_n = points, normals
    palm_cloud, _ = voxel_downsample(np.concatenate([points, obstacles]) if len(obstacles) else points,
                                     cfg.palm_voxel_m)
    ev = _evaluate_chunked(C_all, R_all, lo_all, hi_all, coarse, coarse_n, obstacles, table, g, cfg, chunk,
                           palm_cloud)
    _reject_hidden(ev, R_all, view, g)
    counts = {name: int(np.count_nonzero(ev.reason == code)) for code, name in REASONS.items()}
    counts["valid"] = int(ev.valid.sum())
    counts["evaluated"] = int(len(ev.valid))
    not_few = ev.reason != 1
    counts["min_width_mm"] = int(round(1000 * float(ev.width[not_few].min()))) if np.any(not_few) else -1
    if not ev.valid.any():
        return [], counts, []
    wts = dict(cfg.weights)
    if contact_point is None:
        wts["contact"] = 0.0
    if pref_dir is None:
        wts["axis"] = 0.0

    def scores(e: _Eval, R: np.ndarray, narrow: np.ndarray | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        parts = {"antipodal": e.antipodal, "centring": e.centring}
        if narrow is not None:
            parts["narrow"] = narrow
        if contact_point is not None:
            parts["contact"] = contact_part(e.centres, R[:, :, 2], contact_ref, cfg.contact_sigma_m,
                                            cfg.contact_depth_weight)
        if pref_dir is not None:
            parts["axis"] = np.clip(R[:, :, 2] @ pref_dir, 0.0, 1.0)
        # a level closing axis: the squeeze has no vertical part that pushes a curved object out of the
        # pads (down onto the table or up past the tips) and friction alone holds its weight
        parts["level"] = np.exp(-(R[:, 2, 1] / LEVEL_SCALE) ** 2)
        # balanced: the object's centroid near the plane of the closing and approach axes, so its weight
        # has no lever arm about the closing axis (a mug held at its rim, a toy by one end turn out)
        off = np.einsum("ij,ij->i", centroid[None] - e.centres, R[:, :, 0])
        parts["balance"] = np.exp(-(off / cfg.balance_sigma_m) ** 2)
        total_w = sum(wts.get(k, 0.0) for k in parts) or 1.0
        return sum(wts.get(k, 0.0) * p for k, p in parts.items()) / total_w, parts

    sc, _ = scores(ev, R_all)
    idx = np.flatnonzero(ev.valid)
    idx = idx[np.argsort(-sc[idx], kind="stable")][:cfg.refine_top]
    # refine: the best ones turned a little about their approach axes, on the full cloud
    turns = np.radians(np.asarray(cfg.refine_turns_deg, float))
    R_sel = np.concatenate([R_all[idx] @ _rot_z(t)[None] for t in turns]) if len(turns) else R_all[idx]
    reps = max(1, len(turns))
    ev = _evaluate_chunked(np.tile(C_all[idx], (reps, 1)), R_sel, np.tile(lo_all[idx], reps),
                           np.tile(hi_all[idx], reps), points, normals, obstacles, table, g, cfg, chunk, palm_cloud)
    a_sel = np.tile(a_all[idx], reps)
    _reject_hidden(ev, R_sel, view, g)
    # narrowness: each turned variant against the narrowest valid one of its group (a stable parallel-jaw
    # grasp closes where the object is locally narrowest: across a bar, square to a box's faces)
    wgrid = np.where(ev.valid, ev.width, np.inf).reshape(reps, -1)
    wmin = np.tile(wgrid.min(axis=0), reps)
    narrow = np.where(np.isfinite(wmin), np.exp(-np.maximum(ev.width - wmin, 0.0) / cfg.narrow_scale_m), 0.0)
    counts["refined_valid"] = int(ev.valid.sum())
    if not ev.valid.any():
        return [], counts, []
    score, parts = scores(ev, R_sel, narrow)
    order = np.flatnonzero(ev.valid)
    order = order[np.argsort(-score[order], kind="stable")]
    centres, width = ev.centres, ev.width
    kept: list[int] = []
    cos_nms = np.cos(np.radians(cfg.nms_angle_deg))
    for j in order:
        if kept:
            kk = np.array(kept)
            dup = (np.linalg.norm(centres[kk] - centres[j], axis=1) < cfg.nms_distance_m) & \
                (R_sel[kk, :, 2] @ R_sel[j, :, 2] > cos_nms) & (np.abs(R_sel[kk, :, 1] @ R_sel[j, :, 1]) > cos_nms)
            if dup.any():
                continue
        kept.append(int(j))
    def cand(j: int) -> GraspCandidate:
        return GraspCandidate(make_T(R_sel[j], centres[j]), float(width[j]), float(score[j]),
                              {k: float(v[j]) for k, v in parts.items()}, labels[a_sel[j]])

    return [cand(j) for j in kept], counts, [cand(int(j)) for j in order]


def _reject_hidden(ev: _Eval, R: np.ndarray, view: DepthView | None, g: GripperGeometry) -> None:
    """Mark valid grasps with a finger in unseen space (:func:`hidden_fingers`) as invalid."""
    ok = np.flatnonzero(ev.valid)
    if view is not None and len(ok):
        bad = ok[hidden_fingers(ev.centres[ok], R[ok], view, g)]
        ev.valid[bad] = False
        ev.reason[bad] = 5


def _evaluate_chunked(C_all, R_all, lo_all, hi_all, points, normals, obstacles, table, g, cfg, chunk,
                      palm_points=None) -> _Eval:
    parts = [evaluate(C_all[i:i + chunk], R_all[i:i + chunk], lo_all[i:i + chunk], hi_all[i:i + chunk], points,
                      normals, obstacles, table, g, cfg, palm_points) for i in range(0, len(C_all), chunk)]
    return _Eval(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                   ("centres", "width", "valid", "reason", "antipodal", "centring")))
