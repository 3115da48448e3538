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

Frames (``frame``): ``"world"`` fits the paths as they are; ``"object"`` fits them relative to the object's
position at the grasp and, after the contact, the target's (:mod:`studio.dataset.object_frame`), so demos
whose objects stand at different places give one tight model, and :meth:`MotionModel.world_mean` puts its
mean into any scene (the reference demo's by default).

The reference is the medoid: the demo with the smallest summed DTW distance to the others (it also gives
the contact windows and frame rate of the result). A demo is flagged as far from the others when its RMS
per-frame DTW distance to the GMR mean (m) exceeds the median over the demos by more than ``outlier_mads``
scaled median absolute deviations (1.4826 MAD, a robust standard deviation) and by at least
``min_outlier_m`` (so that demos all within sensor noise of the mean are never flagged).

A fit can be cancelled (a newer one started in the studio): ``cancel()`` is polled between the Gaussians
tried and the GMR steps and raises :class:`FitCancelled`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Literal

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
    frame: Literal["world", "object"] = Field("world", description="fit world paths, or paths relative to the "
                                              "object at the grasp and the target after it")
    outlier_mads: float = Field(3.5, gt=0.0, description="a demo farther from the mean than the median by this many "
                                "scaled MADs is flagged")
    min_outlier_m: float = Field(0.02, ge=0.0, description="... and by at least this (m per frame)")


class FitCancelled(Exception):
    """A newer fit was asked for; this one stopped (not an error for the user)."""


@dataclass
class DemoPath:
    """One demo's path: world metres per frame (NaN where not seen), contact windows, frame rate."""

    id: str
    path: np.ndarray
    windows: list[list[int]]
    fps: float
    aperture: np.ndarray | None = None
    object_xyz: np.ndarray | None = None
    target_xyz: np.ndarray | None = None

    def origins(self, first: int, n: int) -> np.ndarray:
        """(n, 3) object-frame origin of frames ``first..first+n-1`` (needs ``object_xyz``/``target_xyz``)."""
        from studio.dataset.object_frame import origin_curve

        if self.object_xyz is None or self.target_xyz is None:
            raise StudioError(f"demo {self.id}: no object position, so it cannot be generalised in the object's "
                              "frame; use --frame world")
        return origin_curve(n, self.windows, self.object_xyz, self.target_xyz, first)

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
    frame: str = "world"
    object_xyz: np.ndarray | None = None
    target_xyz: np.ndarray | None = None

    def origins(self, object_xyz=None, target_xyz=None) -> np.ndarray:
        """(T, 3) the origin the mean is relative to on the model's clock (zeros in the world frame); the
        reference's object and target unless others are given."""
        if self.frame == "world":
            return np.zeros_like(self.mean)
        from studio.dataset.object_frame import origin_curve

        o = self.object_xyz if object_xyz is None else object_xyz
        p = self.target_xyz if target_xyz is None else target_xyz
        return origin_curve(len(self.mean), self.windows, o, p, self.first_frame)

    def world_mean(self, object_xyz=None, target_xyz=None) -> np.ndarray:
        """(T, 3) the GMR mean in world metres, in the reference's scene or with the object and target at
        ``object_xyz`` / ``target_xyz`` (object frame only; the world frame's mean stays where it is)."""
        return self.mean + self.origins(object_xyz, target_xyz)

    def to_json(self) -> dict:
        r = lambda a, d=5: np.round(np.asarray(a, float), d).tolist()  # noqa: E731
        rel = None if self.frame == "world" else {"mean": r(self.mean), "object_xyz": r(self.object_xyz),
                                                  "target_xyz": r(self.target_xyz)}
        return {"version": 2, "task": self.task, "demos": self.ids, "reference": self.reference, "align": self.align,
                "frame": self.frame, "object_frame": rel,
                "fps": self.fps, "first_frame": self.first_frame, "contact_windows": self.windows,
                "times": r(self.times, 4), "mean": r(self.world_mean()), "cov": r(self.cov, 8),
                "aperture": None if self.aperture is None else r(self.aperture),
                "n_components": self.n_components, "bic": {str(k): round(v, 2) for k, v in self.bic.items()},
                "gaussians": [{"weight": round(float(w), 5), "mean": r(m), "cov": r(c, 8)}
                              for w, m, c in zip(self.weights, self.means, self.covariances, strict=True)],
                "distances_m": {k: round(v, 5) for k, v in self.distances.items()}, "outliers": self.outliers,
                "outlier_rule": "RMS per-frame DTW distance to the GMR mean (m) > median + max(k * 1.4826 MAD, min_outlier_m)"}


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


def _check(cancel: Callable[[], bool] | None) -> None:
    if cancel is not None and cancel():
        raise FitCancelled()


def fit_gmm(X: np.ndarray, st: GeneralizeSettings, cancel: Callable[[], bool] | None = None):
    """(the GaussianMixture with the lowest BIC, {n: BIC}) over ``min..max_components`` (k-means init)."""
    from sklearn.mixture import GaussianMixture

    best, bic = None, {}
    top = min(st.max_components, max(1, len(X) // (2 * X.shape[1])))
    for k in range(min(st.min_components, top), top + 1):
        _check(cancel)
        g = GaussianMixture(k, covariance_type="full", init_params="kmeans", random_state=st.seed,
                            reg_covar=st.reg_covar_m2, n_init=1, max_iter=300).fit(X)
        bic[k] = float(g.bic(X))
        if best is None or bic[k] < bic[best.n_components]:
            best = g
    return best, bic


def gmr(gmm, times: np.ndarray, cancel: Callable[[], bool] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """GMR of the outputs (all dims but 0) on time (dim 0): (mean (T, D-1), covariance (T, D-1, D-1))."""
    from gmr import GMM

    g = GMM(n_components=gmm.n_components, priors=gmm.weights_, means=gmm.means_, covariances=gmm.covariances_)
    means, covs = [], []
    for i, t in enumerate(times):
        if i % 16 == 0:
            _check(cancel)
        mvn = g.condition([0], np.array([t])).to_mvn()
        means.append(mvn.mean)
        covs.append(mvn.covariance)
    return np.array(means), np.array(covs)


def far_demos(distances: dict[str, float], st: GeneralizeSettings) -> list[str]:
    """The demos whose distance to the mean is an outlier by the robust rule of the module docstring."""
    if len(distances) < 3:
        return []
    v = np.array(list(distances.values()))
    med = float(np.median(v))
    mad = 1.4826 * float(np.median(np.abs(v - med)))
    return [k for k, d in distances.items() if d - med > max(st.outlier_mads * mad, st.min_outlier_m)]


def _spans(demos: list[DemoPath], frame: str) -> list[tuple[int, np.ndarray]]:
    """Each demo's (first frame, observed path), relative to its origins in the object frame."""
    spans = [d.observed() for d in demos]
    if frame == "object":
        spans = [(f, p - d.origins(f, len(p))) for d, (f, p) in zip(demos, spans, strict=True)]
    return spans


def generalize(demos: list[DemoPath], settings: GeneralizeSettings | None = None, task: str | None = None,
               cancel: Callable[[], bool] | None = None) -> MotionModel:
    """Fit the motion model of ``demos`` (at least two; see the module docstring).

    BLAS runs single-threaded here: the matrices are 4x4, and a multi-threaded OpenBLAS spends most of the
    fit waking its threads (measured: 2.4x the CPU time on the shared 2-core machine; docs/dataset.md)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        return _generalize(demos, settings or GeneralizeSettings(), task, cancel)


def _generalize(demos: list[DemoPath], st: GeneralizeSettings, task: str | None,
                cancel: Callable[[], bool] | None) -> MotionModel:
    if len(demos) < 2:
        raise StudioError(f"generalising needs at least two demonstrations of the task, got {len(demos)}; add "
                          "demos or pick another --task")
    from dtaidistance import dtw_ndim

    spans = _spans(demos, st.frame)
    D = dtw_distances([p for _f, p in spans])
    r = int(np.argmin(D.sum(axis=1)))
    ref, (ref_first, ref_path) = demos[r], spans[r]
    rows = []
    for d, (first, p) in zip(demos, spans, strict=True):
        _check(cancel)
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
    gmm, bic = fit_gmm(X, st, cancel)
    times = np.arange(len(ref_path)) / ref.fps
    mean, cov = gmr(gmm, times, cancel)
    m3 = np.ascontiguousarray(mean[:, :3], np.double)
    dist = {d.id: float(dtw_ndim.distance(m3, np.ascontiguousarray(p, np.double), use_c=True) / np.sqrt(max(len(p), 1)))
            for d, (_f, p) in zip(demos, spans, strict=True)}
    return MotionModel(task=task, ids=[d.id for d in demos], reference=ref.id, align=st.align, fps=ref.fps,
                       times=times, mean=mean[:, :3], cov=cov[:, :3, :3], windows=ref.windows, first_frame=ref_first,
                       n_components=gmm.n_components, bic=bic, weights=gmm.weights_, means=gmm.means_,
                       covariances=gmm.covariances_, distances=dist, outliers=far_demos(dist, st),
                       aperture=mean[:, 3] if st.aperture else None, frame=st.frame,
                       object_xyz=ref.object_xyz if st.frame == "object" else None,
                       target_xyz=ref.target_xyz if st.frame == "object" else None)
