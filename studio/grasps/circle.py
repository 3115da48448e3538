"""A robust circle fit in the plane (RANSAC, then least squares on the inliers).

Used where a plain least-squares circle is pulled off by points that are not on the circle: a mug's
footprint, whose wall and rim lie on its circle but whose handle and visible inside do not
(:func:`studio.grasps.choice.body_centre`), and a lid's perceived arc, whose few frames with the grasp
point jumping to the hand's edge drag the hinge by centimetres (:func:`studio.planning.retarget.robust_arc`).

Units are the caller's (metres everywhere in the studio); the random draw is seeded, so a fit is repeatable.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Circle:
    """centre (2,), radius, the inlier mask (N,) of the points it was fitted to, their RMS distance to it."""

    centre: np.ndarray
    radius: float
    inliers: np.ndarray
    rms: float

    @property
    def inlier_fraction(self) -> float:
        return float(np.mean(self.inliers)) if len(self.inliers) else 0.0


def lsq_circle(xy: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Algebraic least-squares circle (centre (2,), radius) through ``xy`` (N >= 3, 2); None if degenerate."""
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy ** 2).sum(axis=1)
    try:
        (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    except np.linalg.LinAlgError:
        return None
    c = np.array([-D / 2, -E / 2])
    r2 = float(c @ c - F)
    return (c, float(np.sqrt(r2))) if r2 > 0 else None


def _circumcircle(p: np.ndarray) -> tuple[np.ndarray, float] | None:
    a, b, c = p
    d = 2.0 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    if abs(d) < 1e-12:
        return None
    sa, sb, sc = a @ a, b @ b, c @ c
    ux = (sa * (b[1] - c[1]) + sb * (c[1] - a[1]) + sc * (a[1] - b[1])) / d
    uy = (sa * (c[0] - b[0]) + sb * (a[0] - c[0]) + sc * (b[0] - a[0])) / d
    centre = np.array([ux, uy])
    return centre, float(np.linalg.norm(a - centre))


def ransac_circle(xy: np.ndarray, threshold: float, iterations: int = 200, seed: int = 0,
                  max_radius: float = np.inf) -> Circle | None:
    """The circle through most of ``xy`` (N, 2) within ``threshold`` (same unit), refitted by least squares
    on its inliers; circles larger than ``max_radius`` are not considered. None for fewer than 3 points or
    when no sample gives a circle."""
    P = np.asarray(xy, float).reshape(-1, 2)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 3:
        return None
    rng = np.random.default_rng(seed)
    best, best_n = None, 0
    for _ in range(iterations):
        c = _circumcircle(P[rng.choice(len(P), 3, replace=False)])
        if c is None or c[1] > max_radius:
            continue
        n = int(np.sum(np.abs(np.linalg.norm(P - c[0], axis=1) - c[1]) < threshold))
        if n > best_n:
            best, best_n = c, n
    if best is None:
        return None
    inl = np.abs(np.linalg.norm(P - best[0], axis=1) - best[1]) < threshold
    refit = lsq_circle(P[inl]) if inl.sum() >= 3 else None
    if refit is not None and refit[1] <= max_radius:
        cand = np.abs(np.linalg.norm(P - refit[0], axis=1) - refit[1]) < threshold
        if cand.sum() >= inl.sum():
            best, inl = refit, cand
    res = np.linalg.norm(P[inl] - best[0], axis=1) - best[1]
    return Circle(centre=np.asarray(best[0], float), radius=float(best[1]), inliers=inl,
                  rms=float(np.sqrt(np.mean(res ** 2))) if len(res) else 0.0)
