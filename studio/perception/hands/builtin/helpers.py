"""Pieces of the built-in detector: the grasp-offset model, the per-frame records, the plane-extent grid,
numpy reductions replicated bit for bit (faster on small arrays), connected components on a bounding box
and the per-video skin-colour model (chroma plane: saturation x (cos, sin) hue)."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from studio.perception.hands.settings import HandSettings

_S = 2   # working resolution: full / _S

#: Grasp-point offset model (m): offset [along ray, along the hand axis, lateral] = x @ _GRASP_W with the
#: features x of ``_Builtin._grasp_features``; least squares on contact-window frames of synthetic
#: tuning seeds 100-111 (and 112-117 for pick_place and tongs), ridge 1e-3, never on the benchmark seeds 0-4.
#: Leave-one-video-out RMS on those seeds (single frames): box_open 21 mm, pick_place 6.5 mm, tongs 16.5 mm.
_GRASP_W = np.array([
    [0.06033, -0.04451, -0.01416],
    [0.03242, -0.03889, -0.0054],
    [0.00094, 0.01195, -0.00486],
    [-0.0073, 0.01859, 0.01821],
    [0.01387, -0.01771, -0.0133],
    [0.01021, -0.0135, 0.01141],
    [-0.00868, -0.01234, 0.00483],
    [0.00112, 0.00901, -0.00197],
    [-0.01405, -0.01105, -0.00197],
    [0.00386, -0.0049, -0.00073],
    [0.01153, 0.00332, -0.00293],
])


@dataclass
class _Table:
    """Table plane in the camera frame (n . p + d = height) and its extent as a grid in plane coordinates."""

    n: np.ndarray
    d: float
    e1: np.ndarray
    e2: np.ndarray
    origin: np.ndarray       # (2,) plane coords of grid cell (0, 0)
    cell: float
    zone: np.ndarray         # (gh, gw) uint8, 1 = over the (widened) table
    inlier_fraction: float   # of valid working-resolution pixels within 1.5 cm of the plane
    # per working-resolution pixel: its viewing ray (z = 1) . n, . e1, . e2 (set by _Builtin._set_table)
    ray_n: np.ndarray | None = None
    ray_e1: np.ndarray | None = None
    ray_e2: np.ndarray | None = None
    version: int = 0         # 1, 2, ... in the order the detector fitted its planes


@dataclass
class _Prepared:
    """One frame's part of the built-in detector that does not depend on the tracking (``_Builtin.prepare``).

    z: working-resolution depth (m, NaN = none) or None; table: the plane
    the masks were made with; comps / plausible: the frame's components (largest first) and those of a
    plausible hand size; lab: their label image; guess / hand: the blob presumed chosen and its hand.
    """

    z: np.ndarray | None
    table: "_Table | None"
    comps: list = field(default_factory=list)
    plausible: list = field(default_factory=list)
    lab: np.ndarray | None = None
    guess: dict | None = None
    hand: "_HandPart | None" = None
    seconds: float = 0.0
    has_z: bool = False
    table_version: int = -1

    def slim(self) -> "_Prepared":
        """Without the images (what a worker process sends back): enough for the tracker's choice and the
        guessed hand; ``_Builtin.finish`` prepares the frame again should it need more."""
        return _Prepared(z=None, table=None, comps=self.comps, plausible=self.plausible, lab=None,
                         guess=self.guess, hand=self.hand, seconds=self.seconds, has_z=self.has_z,
                         table_version=self.table_version)


@dataclass
class _HandPart:
    """The hand cut from a chosen blob: box (full-image px), grasp point (camera, m) or None, full-size mask
    or None, its pixel count (working resolution), metres per working pixel, and the merged blob's box
    (working px) the tracker follows."""

    box: np.ndarray
    grasp: np.ndarray | None
    mask: np.ndarray | None
    n_px: int
    mpp: float
    blob_box: np.ndarray


def _hull_zone(a: np.ndarray, b: np.ndarray, margin: float, cell: float = 0.01):
    lo = np.array([a.min(), b.min()]) - margin - cell
    hi = np.array([a.max(), b.max()]) + margin + cell
    gw, gh = int(np.ceil((hi[0] - lo[0]) / cell)) + 1, int(np.ceil((hi[1] - lo[1]) / cell)) + 1
    zone = np.zeros((gh, gw), np.uint8)
    pts = np.empty((len(a), 2), np.float32)          # grid units (the float64 values rounded, as astype does)
    pts[:, 0] = (a - lo[0]) / cell
    pts[:, 1] = (b - lo[1]) / cell
    hull = cv2.convexHull(_hull_candidates(pts)).astype(np.int32)
    cv2.fillConvexPoly(zone, hull, 1)
    r = int(round(margin / cell))
    if r > 0:
        zone = cv2.dilate(zone, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return lo, zone


def _hull_candidates(pts: np.ndarray) -> np.ndarray:
    """``pts`` (N, 2) without points strictly inside the convex polygon of their extreme points (min/max
    of x, y, x + y, x - y; Akl-Toussaint): they cannot be on the convex hull, which is therefore the same
    (an order of magnitude fewer points for cv2.convexHull). Points within a small margin of that
    polygon's edges are kept."""
    if len(pts) < 64:
        return pts
    x, y = pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64)
    xpy, xmy = x + y, x - y
    idx = [int(np.argmin(x)), int(np.argmax(x)), int(np.argmin(y)), int(np.argmax(y)),
           int(np.argmin(xpy)), int(np.argmax(xpy)), int(np.argmin(xmy)), int(np.argmax(xmy))]
    ext = pts[sorted(set(idx))]
    if len(ext) < 3:
        return pts
    poly = cv2.convexHull(ext).reshape(-1, 2).astype(np.float64)
    if len(poly) < 3:
        return pts
    q0, q1 = poly, np.roll(poly, -1, axis=0)
    e = q1 - q0
    area2 = float(np.sum(q0[:, 0] * q1[:, 1] - q1[:, 0] * q0[:, 1]))       # > 0: counter-clockwise (x right, y up)
    sign = 1.0 if area2 > 0 else -1.0
    eps = 1e-6 * (1.0 + float(np.abs(poly).max())) ** 2
    inside = np.ones(len(pts), bool)
    side, t = np.empty(len(pts)), np.empty(len(pts))
    for (ex, ey), (ox, oy) in zip(e, q0, strict=False):
        np.subtract(y, oy, out=side)             # side = ex * (y - oy) - ey * (x - ox), in place
        side *= ex
        np.subtract(x, ox, out=t)
        t *= ey
        side -= t
        inside &= (side > eps) if sign > 0 else (side < -eps)      # sign * side > eps
    return pts[~inside]


def _nanmedian0(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=0)`` (same values, same dtype; NaN where a column is all NaN) by one sort,
    ~4x faster than numpy's masked-array route for a few frames."""
    s = np.sort(a, axis=0)                          # NaN sorts last
    n = np.count_nonzero(~np.isnan(a), axis=0)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(s, (n // 2)[None], 0)[0]
    out = np.where(n % 2 == 1, lo, (lo + hi) / a.dtype.type(2))
    out[n == 0] = np.nan
    return out


def _mean0(a: np.ndarray) -> np.ndarray:
    """``a.mean(axis=0)`` of an (N, k) float64 array, bit for bit (the same running column sums, the same
    division), ~4x faster for a few thousand rows: numpy's axis-0 reduction steps through k-wide rows."""
    return np.einsum("ij->j", a) / len(a)


def _cov0(a: np.ndarray) -> np.ndarray:
    """``np.cov(a.T)``: the (k, k) covariance of the rows of ``a`` (N, k), bit for bit (the same centring,
    the same BLAS product, the same 1 / (N - 1) factor) without np.cov's generic argument handling."""
    c = a - _mean0(a)
    out = np.dot(c.T, c)
    out *= np.true_divide(1, len(a) - 1)
    return out


def _median1(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a 1-D array without NaN, bit for bit (the middle order statistic(s) of one
    partition, a pair averaged in the array's precision) without np.median's generic handling."""
    n = len(a)
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2)


def _components(mask: np.ndarray) -> tuple[int, np.ndarray | None, np.ndarray | None]:
    """``cv2.connectedComponentsWithStats(mask, connectivity=8)``'s count, labels (``mask``'s shape) and
    stats (rows 1.. as there; row 0, the background, is not) computed on the bounding box of ``mask``'s
    pixels only, its corner rounded down to even coordinates (the algorithm scans 2 x 2 blocks from the
    corner: the same blocks, so the same labels), with 16-bit labels when they cannot overflow."""
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0:
        return 1, None, None
    x0, y0 = x - x % 2, y - y % 2
    sub = mask[y0:y + h, x0:x + w]
    most = ((sub.shape[0] + 1) // 2) * ((sub.shape[1] + 1) // 2) + 1     # isolated pixels, 8-connected
    ltype = cv2.CV_16U if most < 65535 else cv2.CV_32S
    nlab, sub_lab, stats, _ = cv2.connectedComponentsWithStats(sub, connectivity=8, ltype=ltype)
    lab = np.zeros(mask.shape, sub_lab.dtype)
    lab[y0:y + h, x0:x + w] = sub_lab
    stats[:, 0] += x0
    stats[:, 1] += y0
    return nlab, lab, stats


def _mahalanobis2(d: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """``np.einsum("...i,ij,...j->...", d, inv, d)`` for 2-vectors ``d`` (..., 2), bit for bit (the same
    products, summed in the same order) in a few whole-array operations instead of einsum's 3-operand loop."""
    d0, d1 = d[..., 0], d[..., 1]
    return (((d0 * inv[0, 0]) * d0 + (d0 * inv[0, 1]) * d1) + (d1 * inv[1, 0]) * d0) + (d1 * inv[1, 1]) * d1


def _chroma(hue_deg: np.ndarray, sat: np.ndarray) -> np.ndarray:
    """(..., 2) chroma-plane coordinates sat * (cos hue, sin hue): pale colours sit close together whatever
    their (then unreliable) hue, unlike in (hue, saturation)."""
    h = np.radians(hue_deg)
    return np.stack([sat * np.cos(h), sat * np.sin(h)], axis=-1)


class _SkinModel:
    """A Gaussian in the chroma plane (``_chroma``) with a Mahalanobis gate, as a (180, 256) HSV lookup table.

    ``mean``: (2,) chroma of the skin; ``hue_deg``/``sat``: the same in polar form; ``cov``: (2, 2).
    """

    def __init__(self, mean: np.ndarray, cov: np.ndarray, sigma: float, min_value: int):
        self.mean, self.cov = np.asarray(mean, float), np.asarray(cov, float)
        self.hue_deg = float(np.degrees(np.arctan2(self.mean[1], self.mean[0])))
        self.sat = float(np.hypot(*self.mean))
        h = np.arange(180, dtype=np.float64)[:, None] * 2.0          # degrees
        s = np.arange(256, dtype=np.float64)[None, :] / 255.0
        d = _chroma(np.broadcast_to(h, (180, 256)), np.broadcast_to(s, (180, 256))) - self.mean
        inv = np.linalg.pinv(self.cov)
        m2 = _mahalanobis2(d, inv)
        self.lut = np.where(m2 <= sigma**2, 255.0, 0.0).astype(np.float32)
        self.lut_flat = (self.lut > 0).ravel()       # bool, index 256 * H + S
        self.min_value = int(min_value)

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """bool mask of skin pixels of an HSV (OpenCV 8-bit, H in 0..179) image."""
        bp = cv2.calcBackProject([hsv], [0, 1], self.lut, [0, 180, 0, 256], 1)
        return (bp > 0) & (hsv[..., 2] >= self.min_value)

    def mask_px(self, px: np.ndarray) -> np.ndarray:
        """:meth:`mask` of (N, 3) HSV pixels: (N,) bool, the same values (a lookup per pixel)."""
        return self.lut_flat[px[:, 0].astype(np.intp) * 256 + px[:, 1]] & (px[:, 2] >= self.min_value)


def _prior_mask(hsv: np.ndarray, st: HandSettings) -> np.ndarray:
    hdeg = hsv[..., 0].astype(np.int16) * 2
    lo, hi = st.prior_hue_deg
    hdeg = np.where(hdeg > 180, hdeg - 360, hdeg)
    s = hsv[..., 1]
    return ((hdeg >= lo) & (hdeg <= hi) & (s >= st.prior_saturation[0] * 255) & (s <= st.prior_saturation[1] * 255)
            & (hsv[..., 2] >= st.min_value))


def _fit_skin(hsv_pixels: np.ndarray, st: HandSettings) -> _SkinModel | None:
    """Robust Gaussian (chroma plane) around the densest colour of seed pixels (N, 3) HSV."""
    if len(hsv_pixels) < 150:
        return None
    X = _chroma(hsv_pixels[:, 0].astype(np.float64) * 2.0, hsv_pixels[:, 1].astype(np.float64) / 255.0)
    hist, xe, ye = np.histogram2d(X[:, 0], X[:, 1], bins=[40, 40], range=[[-0.2, 0.8], [-0.3, 0.7]])
    hist = cv2.GaussianBlur(hist.astype(np.float32), (5, 5), 1.0)
    i, j = np.unravel_index(int(np.argmax(hist)), hist.shape)
    mu = np.array([0.5 * (xe[i] + xe[i + 1]), 0.5 * (ye[j] + ye[j + 1])])
    cov = np.diag([0.08**2, 0.08**2])
    for _ in range(6):
        d = X - mu
        m2 = _mahalanobis2(d, np.linalg.pinv(cov))   # pinv: a flat-coloured hand has a singular spread
        sel = X[m2 <= 2.5**2]
        if len(sel) < 50:
            break
        mu = _mean0(sel)
        # the gate keeps a 2.5-sigma core; rescale its covariance to the full Gaussian's
        cov = _cov0(sel) * 1.25 + np.diag([1e-9, 1e-9])
    # floor: shading and highlights spread a skin's colour more than a few frames show
    cov = cov + np.eye(2) * st.skin_min_sigma**2
    return _SkinModel(mu, cov, st.skin_sigma, st.min_value)


