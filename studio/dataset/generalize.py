"""Several demonstrations of one task -> one motion: time alignment, a GMM, and GMR (mean path + covariance).

As in the RoboCup@Home pipeline: the demos' grasp-point paths (world metres, z up; tongs: the TCP) are put
on one clock, a Gaussian Mixture Model is fitted on the samples ``(t, x, y, z [, aperture])`` with k-means
initialisation and the number of Gaussians chosen by BIC (scikit-learn's ``GaussianMixture``), and
Gaussian Mixture Regression (the ``gmr`` package) conditions it on ``t`` to give the mean path and its
covariance at every time step of the reference demo.

Alignment (``align``):

- ``"dtw"``: dynamic time warping of each demo's 3D path onto the reference's (``dtaidistance``, multi-
  dimensional, Euclidean); a demo's frame gets the mean reference time of the reference frames it matches;
- ``"phases"``: piecewise linear between the contact windows' ends (start, contact start, contact end, end),
  for demos whose paths differ in shape but share their phases.

The reference is the medoid: the demo with the smallest summed DTW distance to the others (it also gives
the contact windows and frame rate of the result). A demo whose mean per-frame DTW distance to the
reference exceeds ``outlier_factor`` times the median of the others is flagged as far from the rest.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.dataset.phases import fill_gaps
from studio.errors import StudioError


class GeneralizeSettings(BaseModel):
    """How demos are aligned and the mixture is fitted."""

    model_config = ConfigDict(extra="forbid")
    align: Literal["dtw", "phases"] = Field("dtw", description="time alignment (see the module docstring)")
    min_components: int = Field(2, ge=1, le=30, description="fewest Gaussians BIC may choose")
    max_components: int = Field(12, ge=1, le=30, description="most Gaussians BIC may choose")
    aperture: bool = Field(False, description="also model the gripper aperture (tongs opening width, m)")
    seed: int = Field(0, description="k-means initialisation seed")
    reg_covar_m2: float = Field(1e-6, gt=0.0, description="added to the covariance diagonals (m^2, s^2): 1 mm^2")
    outlier_factor: float = Field(2.5, gt=1.0, description="a demo this many times farther from the reference "
                                  "than the median demo is flagged")


@dataclass
class DemoPath:
    """One demo's path: world metres per frame (NaN where not seen), contact windows, frame rate."""

    id: str
    path: np.ndarray
    windows: list[list[int]]
    fps: float
    aperture: np.ndarray | None = None

    def observed(self) -> tuple[int, np.ndarray]:
        """(first frame, the gap-filled path over the observed span)."""
        p = fill_gaps(self.path)
        ok = np.flatnonzero(np.all(np.isfinite(p), axis=1))
        if ok.size < 2:
            raise StudioError(f"demo {self.id}: fewer than two frames with a 3D grasp point; fix its hand box or "
                              "exclude it")
        return int(ok[0]), p[ok[0]:ok[-1] + 1]


@dataclass
class MotionModel:
    """The fitted model: GMR mean path (T, 3) and covariance (T, 3, 3) on the reference's clock ``times``."""

    task: str | None
    ids: list[str]
    reference: str
    align: str
    fps: float
    times: np.ndarray
    mean: np.ndarray
    cov: np.ndarray
    windows: list[list[int]]
    first_frame: int
    n_components: int
    bic: dict[int, float]
    weights: np.ndarray
    means: np.ndarray
    covariances: np.ndarray
    distances: dict[str, float]
    outliers: list[str]
    aperture: np.ndarray | None = None

    def to_json(self) -> dict:
        r = lambda a, d=5: np.round(np.asarray(a, float), d).tolist()  # noqa: E731
        return {"version": 1, "task": self.task, "demos": self.ids, "reference": self.reference, "align": self.align,
                "fps": self.fps, "first_frame": self.first_frame, "contact_windows": self.windows,
                "times": r(self.times, 4), "mean": r(self.mean), "cov": r(self.cov, 8),
                "aperture": None if self.aperture is None else r(self.aperture),
                "n_components": self.n_components, "bic": {str(k): round(v, 2) for k, v in self.bic.items()},
                "gaussians": [{"weight": round(float(w), 5), "mean": r(m), "cov": r(c, 8)}
                              for w, m, c in zip(self.weights, self.means, self.covariances, strict=True)],
                "distances_m": {k: round(v, 5) for k, v in self.distances.items()}, "outliers": self.outliers}


def dtw_distances(paths: list[np.ndarray]) -> np.ndarray:
    """Symmetric matrix of multi-dimensional DTW distances between the paths (metres, summed per frame)."""
    from dtaidistance import dtw_ndim

    m = dtw_ndim.distance_matrix([np.ascontiguousarray(p, dtype=np.double) for p in paths], use_c=True)
    m = np.asarray(m, float)
    m = np.where(np.isfinite(m), m, m.T)
    np.fill_diagonal(m, 0.0)
    return m


def dtw_times(ref: np.ndarray, path: np.ndarray, fps_ref: float) -> np.ndarray:
    """For each frame of ``path``: the mean time (s, reference clock) of the reference frames DTW matches it to."""
    from dtaidistance import dtw_ndim

    wp = dtw_ndim.warping_path(np.ascontiguousarray(ref, np.double), np.ascontiguousarray(path, np.double))
    acc = np.zeros(len(path))
    cnt = np.zeros(len(path))
    for i, j in wp:
        acc[j] += i
        cnt[j] += 1
    return acc / np.maximum(cnt, 1) / fps_ref


def phase_times(demo: DemoPath, first: int, n: int, ref: DemoPath, ref_first: int, ref_n: int) -> np.ndarray:
    """Piecewise-linear time map (s, reference clock) through the ends and contact-window ends."""
    def knots(d: DemoPath, f: int, m: int) -> np.ndarray:
        ks = [f] + ([d.windows[0][0], d.windows[-1][1]] if d.windows else []) + [f + m - 1]
        return np.maximum.accumulate(np.clip(np.array(ks, float), f, f + m - 1))

    a, b = knots(demo, first, n), knots(ref, ref_first, ref_n)
    if len(a) != len(b):
        raise StudioError(f"demo {demo.id} and the reference {ref.id} differ in their contact windows; align "
                          "with 'dtw' instead of 'phases'")
    return np.interp(np.arange(first, first + n), a, b) / ref.fps


def fit_gmm(X: np.ndarray, st: GeneralizeSettings):
    """(the GaussianMixture with the lowest BIC, {n: BIC}) over ``min..max_components`` (k-means init)."""
    from sklearn.mixture import GaussianMixture

    best, bic = None, {}
    top = min(st.max_components, max(1, len(X) // (2 * X.shape[1])))
    for k in range(min(st.min_components, top), top + 1):
        g = GaussianMixture(k, covariance_type="full", init_params="kmeans", random_state=st.seed,
                            reg_covar=st.reg_covar_m2, n_init=1, max_iter=300).fit(X)
        bic[k] = float(g.bic(X))
        if best is None or bic[k] < bic[best.n_components]:
            best = g
    return best, bic


def gmr(gmm, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """GMR of the outputs (all dims but 0) on time (dim 0): (mean (T, D-1), covariance (T, D-1, D-1))."""
    from gmr import GMM

    g = GMM(n_components=gmm.n_components, priors=gmm.weights_, means=gmm.means_, covariances=gmm.covariances_)
    means, covs = [], []
    for t in times:
        mvn = g.condition([0], np.array([t])).to_mvn()
        means.append(mvn.mean)
        covs.append(mvn.covariance)
    return np.array(means), np.array(covs)


def generalize(demos: list[DemoPath], settings: GeneralizeSettings | None = None, task: str | None = None
               ) -> MotionModel:
    """Fit the motion model of ``demos`` (at least two; see the module docstring)."""
    st = settings or GeneralizeSettings()
    if len(demos) < 2:
        raise StudioError(f"generalising needs at least two demonstrations of the task, got {len(demos)}; add "
                          "demos or pick another --task")
    spans = [d.observed() for d in demos]
    D = dtw_distances([p for _f, p in spans])
    r = int(np.argmin(D.sum(axis=1)))
    ref, (ref_first, ref_path) = demos[r], spans[r]
    per_frame = {d.id: float(D[r, i] / max(len(spans[i][1]), 1)) for i, d in enumerate(demos)}
    others = [v for i, v in enumerate(per_frame.values()) if i != r]
    med = float(np.median(others)) if others else 0.0
    outliers = [k for k, v in per_frame.items() if k != ref.id and med > 0 and v > st.outlier_factor * med]
    rows = []
    for d, (first, p) in zip(demos, spans, strict=True):
        t = (dtw_times(ref_path, p, ref.fps) if st.align == "dtw"
             else phase_times(d, first, len(p), ref, ref_first, len(ref_path)))
        cols = [t[:, None], p]
        if st.aperture:
            if d.aperture is None:
                raise StudioError(f"demo {d.id} has no aperture (not a tongs demo); leave out --aperture")
            cols.append(fill_gaps(np.c_[d.aperture, d.aperture, d.aperture])[first:first + len(p), :1])
        rows.append(np.hstack(cols))
    X = np.vstack(rows)
    X = X[np.all(np.isfinite(X), axis=1)]
    gmm, bic = fit_gmm(X, st)
    times = np.arange(len(ref_path)) / ref.fps
    mean, cov = gmr(gmm, times)
    return MotionModel(task=task, ids=[d.id for d in demos], reference=ref.id, align=st.align, fps=ref.fps,
                       times=times, mean=mean[:, :3], cov=cov[:, :3, :3], windows=ref.windows, first_frame=ref_first,
                       n_components=gmm.n_components, bic=bic, weights=gmm.weights_, means=gmm.means_,
                       covariances=gmm.covariances_, distances=per_frame, outliers=outliers,
                       aperture=mean[:, 3] if st.aperture else None)
