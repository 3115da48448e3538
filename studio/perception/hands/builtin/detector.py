"""The built-in detector's per-video state (:class:`_Builtin`): set-up (table, colour model), per-frame
``prepare`` (masks, components, the likely hand) and ``finish`` (the tracker's choice, in frame order).
One class of ~650 lines: its methods share the per-video state; the algorithm is in the package docstring."""

from __future__ import annotations

import math
import time
import warnings
from typing import Sequence

import cv2
import numpy as np

from studio.perception.geometry import _cross3, depth_to_points, fit_plane_ransac, table_plane
from studio.perception.hands.builtin.helpers import (_GRASP_W, _S, _HandPart, _Prepared, _SkinModel, _Table,
                                                     _components, _cov0, _fit_skin, _hull_zone, _mean0,
                                                     _median1, _nanmedian0, _prior_mask)
from studio.perception.hands.detection import HandDetection
from studio.perception.hands.settings import HandSettings

class _Builtin:
    """State of the built-in detector over one video (plane, colour model, tracking)."""

    def __init__(self, bundle, st: HandSettings, frames: Sequence[int]):
        self.b, self.st = bundle, st
        self.W, self.H = bundle.meta.width, bundle.meta.height
        self.w, self.h = (self.W + _S - 1) // _S, (self.H + _S - 1) // _S
        K = np.asarray(bundle.meta.K, float)
        self.K = K
        # working-resolution intrinsics (pixel centres at _S*x + (_S-1)/2 ... we sample every _S-th pixel)
        self.Kw = np.array([[K[0, 0] / _S, 0, K[0, 2] / _S], [0, K[1, 1] / _S, K[1, 2] / _S], [0, 0, 1.0]])
        v, u = np.mgrid[0:self.h, 0:self.w].astype(np.float64)
        self.ray = np.stack([(u * _S - K[0, 2]) / K[0, 0], (v * _S - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
        self.ray_flat = self.ray.reshape(-1, 3)     # a view: row v * w + u is ray[v, u]
        # the full-image pixel (flat index) each working pixel samples, as the nearest resize picks it
        self.src_px = cv2.resize(np.arange(self.H * self.W, dtype=np.int32).reshape(self.H, self.W), (self.w, self.h),
                                 interpolation=cv2.INTER_NEAREST).ravel().astype(np.intp)
        self.warnings: list[str] = []
        self.frames = list(frames)
        self.use_depth = bundle.has_depth
        self.table: _Table | None = None
        self.bg: np.ndarray | None = None       # temporal median colour (no-depth mode, still camera)
        self.z_bg: np.ndarray | None = None     # temporal median depth (still camera)
        self.model: _SkinModel | None = None
        self.last: dict | None = None
        self.kernel3 = np.ones((3, 3), np.uint8)
        self.times: list[float] = []      # seconds per detect(), excluding reading the frame
        self._refits = 0
        self._n_checked = 0
        self._versions = 0
        self._depth_memo: dict[int, np.ndarray | None] | None = None    # set-up only: frames read more than once

    # -- per-video set-up --------------------------------------------------------------------
    def _small_depth(self, i: int) -> np.ndarray | None:
        """Working-resolution depth (m, NaN = none): every _S-th pixel of the stored depth."""
        memo = self._depth_memo
        if memo is not None:
            if i not in memo:
                memo[i] = self._read_small_depth(i)
            return memo[i]
        return self._read_small_depth(i)

    def _read_small_depth(self, i: int) -> np.ndarray | None:
        raw = self.b.depth_raw(i) if hasattr(self.b, "depth_raw") else None
        if raw is None:
            d = self.b.depth(i)
            return None if d is None else cv2.resize(d, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
        r = cv2.resize(raw, (self.w, self.h), interpolation=cv2.INTER_NEAREST)   # = raw[::_S, ::_S]
        z = np.multiply(r, np.float32(self.b.meta.depth_scale), dtype=np.float32)
        np.copyto(z, np.float32(np.nan), where=r == 0)
        return z

    def _small_hsv(self, i: int, rgb: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Working-resolution RGB and HSV images of frame ``i`` (of its colour ``rgb`` when given)."""
        # nearest sampling: the same pixels as the depth samples (an area average mixes edges)
        small = cv2.resize(self.b.color(i) if rgb is None else rgb, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
        return small, cv2.cvtColor(small, cv2.COLOR_RGB2HSV)

    def _hsv_at(self, rgb: np.ndarray, fi: np.ndarray) -> np.ndarray:
        """(N, 3) HSV (OpenCV 8-bit) of the working pixels ``fi`` (flat indices) of the full-size RGB frame
        ``rgb``: the values of :meth:`_small_hsv`'s image there (a per-pixel conversion of the same samples)."""
        if len(fi) == 0:
            return np.zeros((0, 3), np.uint8)
        px = np.ascontiguousarray(rgb).reshape(-1, 3).take(self.src_px[fi], axis=0)
        return cv2.cvtColor(px.reshape(1, -1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)     # one row: SIMD

    def _fit_table(self, depths: list[np.ndarray], T_wc: np.ndarray) -> _Table | None:
        K = self.Kw     # the depths are working-resolution images
        plane = table_plane(depths, K, T_wc, step=2)
        if plane is not None:
            R, t = T_wc[:3, :3], T_wc[:3, 3]
            n = R.T @ plane.normal
            d = float(plane.normal @ t + plane.d)
        else:
            # no horizontal plane in world terms (unknown extrinsics?): of the large planes, the one that
            # faces the camera and is most "below" it (normal towards image-up, -y), as a table is
            pts = np.concatenate([depth_to_points(x, K, 4).reshape(-1, 3) for x in depths])
            pts = pts[np.isfinite(pts[:, 2])]
            if len(pts) > 20000:
                pts = pts[np.random.default_rng(0).choice(len(pts), 20000, replace=False)]
            total, rest, best = len(pts), pts, None
            for _ in range(3):
                fit = fit_plane_ransac(rest, 0.01, 150)
                if fit is None:
                    break
                n_, d_, mask = fit
                if d_ < 0:   # orient so that the camera (origin) is on the positive side
                    n_, d_ = -n_, -d_
                frac = mask.sum() / max(1, total)
                if frac >= 0.1 and -n_[1] > 0.5 and (best is None or -n_[1] > -best[0][1]):
                    best = (n_, d_)
                rest = rest[~mask]
                if len(rest) < 100:
                    break
            if best is None:
                return None
            n, d = best
        n = n / np.linalg.norm(n)
        e1 = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        A, B, fr = [], [], []
        for x in depths:
            z = x.astype(np.float64)
            P = z[..., None] * self.ray
            h = P @ n + d
            ok = np.isfinite(h)
            inl = ok & (np.abs(h) < 0.012)
            fr.append(inl.sum() / max(1, ok.sum()))
            P_in = P[inl]
            A.append(P_in @ e1)
            B.append(P_in @ e2)
        a, bb = np.concatenate(A), np.concatenate(B)
        if len(a) < 100:
            return None
        origin, zone = _hull_zone(a, bb, self.st.table_margin_m)
        return _Table(n=n, d=d, e1=e1, e2=e2, origin=origin, cell=0.01, zone=zone,
                      inlier_fraction=float(np.median(fr)))

    def setup(self) -> None:
        """Table plane, static depth and skin model of the video (each sampled depth frame read once)."""
        self._depth_memo = {}
        try:
            self._setup()
        finally:
            self._depth_memo = None

    def _setup(self) -> None:
        st, fr = self.st, self.frames
        n = len(fr)
        T_wc = np.asarray(self.b.meta.T_world_camera, float)
        if self.use_depth:
            idx = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(st.plane_frames, n)).astype(int))]
            depths = [self._small_depth(i) for i in idx]
            self._set_table(self._fit_table(depths, T_wc))
            if self.table is None:
                self.warnings.append("hands: no table plane found in the depth frames; detecting hands from skin "
                                     "colour alone (boxes only, no grasp point); keep the table in view")
                self.use_depth = False
        else:
            self.warnings.append("hands: the bundle has no depth; detecting hands from skin colour alone "
                                 "(boxes only, no grasp points); add depth/ for reliable hands")
        idx = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(st.model_frames, n)).astype(int))]
        hsvs = [self._small_hsv(i) for i in idx]
        if not self.use_depth and len(idx) >= 3:
            stack = np.stack([h[0] for h in hsvs])
            bg = np.median(stack, axis=0).astype(np.uint8)
            diff = [np.abs(s.astype(np.int16) - bg).max(axis=2) > 30 for s in stack]
            if np.median([d.mean() for d in diff]) < 0.35:   # a still camera: the median is the background
                self.bg = bg
        if self.use_depth and st.reject_static and len(idx) >= 5:
            zs = np.stack([self._small_depth(i) for i in idx])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                zbg = _nanmedian0(zs)
                moved = [np.nanmean(np.abs(zk - zbg) > 0.03) for zk in zs]
                # static: at the median depth in (nearly) every sampled frame, not only in most of them
                # (a hand resting at the start and the end of a demonstration is not static)
                always = np.mean(np.abs(zs - zbg) < st.static_depth_m, axis=0) >= st.static_share
            if np.nanmedian(moved) < 0.2:        # a still camera: the median depth is the static scene
                self.z_bg = np.where(always, zbg, np.nan).astype(np.float32)
        self.model = self._learn_skin(idx, hsvs)
        if self.model is None and n > len(idx):
            # a hand seen only briefly: look at more frames (between the first ones)
            more = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(4 * st.model_frames, n)).astype(int))]
            more = [i for i in more if i not in set(idx)]
            self.model = self._learn_skin(idx + more, hsvs + [self._small_hsv(i) for i in more])
        if self.model is None:
            self.warnings.append("hands: nothing skin-coloured enters the view in the sampled frames, so no skin "
                                 "colour could be learnt and no hand is reported; a hand under coloured light or in "
                                 "gloves needs imported hand results (detector 'imported')")

    def _learn_skin(self, idx: list[int], hsvs: list) -> _SkinModel | None:
        """The video's skin model from foreground blobs inside the broad prior (preferably entering from the
        image border, as an arm does), or None when they are too few or not skin-like."""
        st = self.st
        seeds, loose = [], []
        for i, (_, hsv) in zip(idx, hsvs, strict=False):
            px = hsv.reshape(-1, 3)
            fi = np.flatnonzero(self._foreground(i, hsv, moving=True))
            fi = fi[_prior_mask(px.take(fi, axis=0), st)]             # foreground pixels inside the prior
            cand = np.zeros((self.h, self.w), np.uint8)
            cand.ravel()[fi] = 1
            nlab, lab, stats = _components(cand)
            if nlab <= 1:
                continue
            x0, y0 = stats[1:, 0], stats[1:, 1]
            x1, y1 = x0 + stats[1:, 2], y0 + stats[1:, 3]
            border = (x0 <= 1) | (y0 <= 1) | (x1 >= self.w - 1) | (y1 >= self.h - 1)
            big = stats[1:, 4] >= max(20, st.min_blob_px // (_S * _S))
            lab_fi = lab.ravel()[fi]          # each candidate pixel's component (raster order, as hsv[mask])
            seeds.append(px.take(fi[np.concatenate([[False], border & big])[lab_fi]], axis=0))
            loose.append(px.take(fi[np.concatenate([[False], big])[lab_fi]], axis=0))
        seed = np.concatenate(seeds) if seeds else np.zeros((0, 3), np.uint8)
        if len(seed) < 300:
            seed = np.concatenate(loose) if loose else seed
        model = _fit_skin(seed, st) if len(seed) >= 300 else None
        if model is not None and not (st.prior_saturation[0] + 0.06 <= model.sat <= st.prior_saturation[1] and
                                      st.prior_hue_deg[0] + 5 <= model.hue_deg <= st.prior_hue_deg[1] - 5):
            model = None     # the densest seed colour sits at the prior's edge: white, yellow or red things
        return model

    # -- per frame -------------------------------------------------------------------------
    def _set_table(self, t: _Table | None) -> None:
        if t is not None:   # per-pixel ray . (n, e1, e2): heights and plane coordinates are z * map (+ d)
            self._versions += 1
            t.version = self._versions
            t.ray_n = (self.ray @ t.n).astype(np.float32)
            t.ray_e1 = (self.ray @ t.e1).astype(np.float32)
            t.ray_e2 = (self.ray @ t.e2).astype(np.float32)
        self.table = t

    @staticmethod
    def _heights(z: np.ndarray, t: _Table) -> np.ndarray:
        return z * t.ray_n + np.float32(t.d)

    def _foreground(self, i: int, hsv: np.ndarray | None, z: np.ndarray | None = None,
                    table: _Table | None = None, moving: bool = False) -> np.ndarray:
        """bool (h, w) foreground: above ``table`` (default: the current one) over its extent (depth), or
        differing from the background (``hsv``: the working-resolution image; not needed with depth). ``moving``: without the pixels at the still scene's depth (within
        ``static_depth_m`` of ``z_bg``: objects that never move), tested at the foreground's pixels only."""
        st = self.st
        if self.use_depth:
            z = self._small_depth(i) if z is None else z
            t = self.table if table is None else table
            h = self._heights(z, t)
            fg = (h > st.min_height_m) & (h < st.max_height_m)
            fi = np.flatnonzero(fg)        # flat indices: faster than 2-D fancy indexing, same pixels
            if len(fi):
                zz = z.ravel()[fi]
                ga = ((zz * t.ray_e1.ravel()[fi] - t.origin[0]) / t.cell).astype(np.int64)
                gb = ((zz * t.ray_e2.ravel()[fi] - t.origin[1]) / t.cell).astype(np.int64)
                gh, gw = t.zone.shape
                inside = (ga >= 0) & (gb >= 0) & (ga < gw) & (gb < gh)
                ok = np.zeros(len(fi), bool)
                ok[inside] = t.zone.ravel()[gb[inside] * gw + ga[inside]] > 0
                if moving and self.z_bg is not None:
                    ok &= ~(np.abs(zz - self.z_bg.ravel()[fi]) < st.static_depth_m)     # NaN: not static
                fg.ravel()[fi[~ok]] = False
            return fg
        if self.bg is not None:
            small = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
            return np.abs(small.astype(np.int16) - self.bg).max(axis=2) > 30
        return np.ones((self.h, self.w), bool)

    def _check_plane(self, z: np.ndarray) -> None:
        """Refit the table when the camera moved (the plane explains far fewer pixels than when fitted)."""
        hh = z[::4, ::4] * self.table.ray_n[::4, ::4] + self.table.d
        ok = np.isfinite(hh)
        if ok.sum() < 100:
            return
        frac = float((np.abs(hh[ok]) < 0.015).mean())
        if frac < 0.5 * self.table.inlier_fraction and self._refits < 1000:
            new = self._fit_table([z], np.asarray(self.b.meta.T_world_camera, float))
            self._refits += 1
            if new is not None:
                self._set_table(new)

    # The per-frame work is split so that everything but the tracking can run in worker threads
    # (:func:`detect_hands` with ``threads`` > 1): ``prepare`` (read, masks, components, and the hand of the
    # blob the tracker will most likely choose) is a pure function of the frame, the table plane and the
    # per-video models; ``finish`` (the plane check, the tracker's choice, its state) runs in frame order
    # and recomputes whatever ``prepare`` guessed wrong, so the result is the same either way.
    def prepare(self, i: int, table: _Table | None = None, predict: bool = True) -> "_Prepared":
        """Frame ``i``'s masks and blobs with ``table`` (default: the current plane), and with ``predict``
        the hand of the largest plausible blob (the tracker's usual choice)."""
        t0 = time.perf_counter()
        table = self.table if table is None else table
        z = self._small_depth(i) if self.use_depth else None
        p = _Prepared(z=z, table=table, has_z=z is not None, table_version=-1 if table is None else table.version)
        self._blobs(i, p, self.b.color(i))
        if predict and p.plausible:
            p.guess = max(p.plausible, key=lambda c: c["area"])
            p.hand = self._hand(p, p.guess)
        p.seconds = time.perf_counter() - t0
        return p

    def _blobs(self, i: int, p: "_Prepared", rgb: np.ndarray) -> None:
        """Candidate hand pixels of frame ``i`` (full-size colour ``rgb``) and their plausible components
        (sets ``p``'s fields)."""
        st, z = self.st, p.z
        hsv = None if self.use_depth else self._small_hsv(i, rgb)[1]       # colour foreground: the whole image
        fg = self._foreground(i, hsv, z, p.table, moving=True)
        if z is not None:
            near = cv2.dilate(fg.view(np.uint8), self.kernel3, iterations=2) > 0
            fg |= np.isnan(z) & near
        fi = np.flatnonzero(fg)          # where a skin-coloured pixel is a candidate: look up only there
        cand = np.zeros((self.h, self.w), np.uint8)
        cand.ravel()[fi[self.model.mask_px(self._hsv_at(rgb, fi))]] = 1
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, self.kernel3)
        p.comps, p.plausible, p.lab = [], [], None
        nlab, lab, stats = _components(cand)
        if nlab <= 1:
            return
        min_px = max(8, st.min_blob_px // (_S * _S))
        order = [k for k in np.argsort(-stats[1:, 4]) + 1 if stats[k, 4] >= min_px][:8]
        comps = []
        for k in order:
            x, y, w, h, area = stats[k]
            zc = None
            if z is not None:
                sub = z[y:y + h, x:x + w][lab[y:y + h, x:x + w] == k]
                sub = sub[np.isfinite(sub)]
                zc = _median1(sub) if len(sub) >= 5 else None
                if zc is None:
                    continue
                mpp = zc / self.Kw[0, 0]
                area_m2 = area * mpp * mpp
            else:
                mpp = None
                area_m2 = None
            comps.append(dict(k=int(k), box=np.array([x, y, x + w, y + h], float), area=int(area), z=zc, mpp=mpp,
                              area_m2=area_m2))
        plausible = [c for c in comps if c["area_m2"] is None or st.min_area_m2 <= c["area_m2"] <= st.max_area_m2]
        if z is None:
            plausible = [c for c in comps if c["area"] * _S * _S >= 4 * st.min_blob_px]
        p.comps, p.plausible, p.lab = comps, plausible, lab

    def finish(self, i: int, p: "_Prepared") -> HandDetection | None:
        """The hand in frame ``i`` from its :meth:`prepare` output; updates the tracking state (frame order)."""
        if p.has_z:
            self._n_checked += 1
            if self._n_checked % 10 == 1:
                self._check_plane(p.z if p.z is not None else self._small_depth(i))
        if p.table_version != (-1 if self.table is None else self.table.version):
            p = self.prepare(i, predict=False)      # prepared with a plane refitted since: redo with this one
        det = self._choose(i, p)
        self.times.append(p.seconds)
        return det

    def worker_state(self) -> dict:
        """What a worker process needs to :meth:`prepare` frames as this detector does (after :meth:`setup`)."""
        return {"st": self.st, "frames": self.frames, "use_depth": self.use_depth, "table": self.table,
                "bg": self.bg, "z_bg": self.z_bg, "model": self.model, "cv2_threads": cv2.getNumThreads()}

    def load_state(self, state: dict) -> None:
        """The set-up of another detector (:meth:`worker_state`), instead of :meth:`setup`."""
        if cv2.getNumThreads() != state["cv2_threads"]:     # the same OpenCV code paths as the caller's
            cv2.setNumThreads(state["cv2_threads"])
        self.use_depth, self.bg, self.z_bg, self.model = state["use_depth"], state["bg"], state["z_bg"], state["model"]
        self.table = state["table"]

    def detect(self, i: int) -> HandDetection | None:
        """The hand in frame ``i`` (or None); updates the tracking state."""
        if self.model is None:
            return None
        return self.finish(i, self.prepare(i, predict=False))

    def _choose(self, i: int, p: "_Prepared") -> HandDetection | None:
        st = self.st
        plausible = p.plausible
        if not plausible:
            return None
        chosen = None
        if self.last is not None:
            gap = max(1, abs(i - self.last["frame"]))
            if gap <= 10:
                lb = self.last["blob_box"]
                mpp = self.last["mpp"] or (1.0 / 300.0)
                gate_px = st.track_gate_m * gap / mpp
                near = []
                for c in plausible:
                    b = c["box"]
                    dx = max(0.0, max(lb[0] - b[2], b[0] - lb[2]))
                    dy = max(0.0, max(lb[1] - b[3], b[1] - lb[3]))
                    if math.hypot(dx, dy) <= gate_px:
                        near.append(c)
                if near:
                    chosen = max(near, key=lambda c: c["area"])
        tracked = chosen is not None
        if chosen is None:
            chosen = max(plausible, key=lambda c: c["area_m2"] if c["area_m2"] is not None else c["area"])
        if p.guess is not None and chosen is p.guess:
            hp = p.hand
        elif p.lab is not None:
            hp = self._hand(p, chosen)
        else:       # prepared elsewhere without its images: again here (the same components, in the same order)
            full = self.prepare(i, predict=False)
            j = next(j for j, c in enumerate(p.plausible) if c is chosen)
            hp = self._hand(full, full.plausible[j])
        if hp is None:
            return None
        # confidence: visible hand area against a small hand's (~60 cm^2), lower for a blob not tracked
        area_m2 = hp.n_px * hp.mpp * hp.mpp if chosen["mpp"] else 0.006
        score = float(np.clip(area_m2 / 0.006, 0.0, 1.0)) * (1.0 if tracked else 0.8)
        self.last = dict(frame=i, blob_box=hp.blob_box, mpp=hp.mpp)
        return HandDetection(box=hp.box, score=score, handedness=None, keypoints=None, mask=hp.mask,
                             grasp_point_camera=hp.grasp, detector="builtin")

    def _hand(self, p: "_Prepared", chosen: dict) -> "_HandPart | None":
        """The hand of blob ``chosen`` (pieces nearby merged in, forearm cut off) with its grasp point; None
        when too little of it is left. A pure function of the frame's blobs, the choice and the plane."""
        st, comps, lab, z = self.st, p.comps, p.lab, p.z
        min_px = max(8, st.min_blob_px // (_S * _S))
        # merge nearby pieces (a finger split off by the held object, the thumb behind a handle)
        ids = [chosen["k"]]
        mpp = chosen["mpp"] or (1.0 / 300.0)
        m_px = st.merge_distance_m / mpp
        box = chosen["box"].copy()
        for c in comps:
            if c is chosen:
                continue
            b = c["box"]
            dx = max(0.0, max(box[0] - b[2], b[0] - box[2]))
            dy = max(0.0, max(box[1] - b[3], b[1] - box[3]))
            if math.hypot(dx, dy) <= m_px and (c["z"] is None or chosen["z"] is None or abs(c["z"] - chosen["z"]) < 0.15):
                ids.append(c["k"])
                box = np.array([min(box[0], b[0]), min(box[1], b[1]), max(box[2], b[2]), max(box[3], b[3])])
        x0, y0, x1, y1 = box.astype(int)
        sub_lab = lab[y0:y1, x0:x1]
        blob = np.isin(sub_lab, ids) if len(ids) > 1 else sub_lab == ids[0]
        hand, axis_info, (vv, uu) = self._cut_forearm(blob, x0, y0, z, mpp)
        if len(uu) < min_px:
            return None
        # a sampled pixel u stands for full-resolution pixels _S*u - _S/2 + 1/2 .. _S*u + _S/2 - 1/2
        h2 = 0.5 * (_S - 1)
        hb = np.array([uu.min() * _S - h2, vv.min() * _S - h2, uu.max() * _S + h2 + 1, vv.max() * _S + h2 + 1])
        hb = np.clip(hb, 0.0, [self.W, self.H, self.W, self.H])
        gp = self._grasp_point(uu, vv, z, axis_info, p.table) if z is not None else None
        mask = None
        if st.keep_masks:
            if self.W == _S * self.w and self.H == _S * self.h:
                # nearest upsampling by _S of the crop only (what cv2.resize does to the whole image)
                mask = np.zeros((self.H, self.W), bool)
                mask[_S * y0:_S * y1, _S * x0:_S * x1] = cv2.resize(
                    hand.view(np.uint8), (_S * (x1 - x0), _S * (y1 - y0)), interpolation=cv2.INTER_NEAREST).view(bool)
            else:
                m_small = np.zeros((self.h, self.w), np.uint8)
                m_small[vv, uu] = 1
                mask = cv2.resize(m_small, (self.W, self.H), interpolation=cv2.INTER_NEAREST) > 0
        return _HandPart(box=hb, grasp=gp, mask=mask, n_px=len(uu), mpp=mpp, blob_box=box)

    def _profile(self, X: np.ndarray, z: np.ndarray | None, gu, gv, a: np.ndarray, binw: float = 2.0):
        """Bins along axis ``a`` (pixels, working image): bin of each pixel, counts, arc length S (m), width (m)."""
        t = X @ a
        kbin = np.floor((t - t.min()) / binw).astype(np.int64)
        nb = int(kbin.max()) + 1
        counts = np.bincount(kbin, minlength=nb).astype(np.float64)
        occupied = counts > 0
        cu = np.bincount(kbin, weights=X[:, 0], minlength=nb) / np.maximum(counts, 1)
        cv_ = np.bincount(kbin, weights=X[:, 1], minlength=nb) / np.maximum(counts, 1)
        zb = None
        if z is not None:
            fi = gv * self.w + gu                       # flat working-image indices (faster than 2-D fancy indexing)
            zz = z.ravel()[fi].astype(np.float64)
            okz = np.isfinite(zz)
            if not okz.all():                           # the pixels with a depth reading (usually all)
                kbin_z, zz, fi = kbin[okz], zz[okz], fi[okz]
            else:
                kbin_z = kbin
            zn = np.bincount(kbin_z, minlength=nb)
            if (zn > 0).sum() >= 2:
                zs = np.bincount(kbin_z, weights=zz, minlength=nb)
                good = zn > 0
                zb = np.interp(np.arange(nb), np.flatnonzero(good), zs[good] / zn[good])
        if zb is not None:
            mpp_b = zb / self.Kw[0, 0]
            P = np.stack([(cu * _S - self.K[0, 2]) / self.K[0, 0] * zb, (cv_ * _S - self.K[1, 2]) / self.K[1, 1] * zb,
                          zb], axis=1)
            idx = np.flatnonzero(occupied)
            step = np.zeros(nb)
            if len(idx) > 1:
                seg = np.linalg.norm(np.diff(P[idx], axis=0), axis=1)
                # a bin's length along the line: at least its length in the image, in metres
                step[idx[1:]] = np.maximum(seg, binw * mpp_b[idx[1:]] * np.diff(idx))
            S = np.cumsum(step)
            width = counts / binw * mpp_b            # metres across the axis, in the image plane
            # 3D width: spread of the bin's points across the blob's 3D axis (a palm seen obliquely is
            # foreshortened in the image but not in 3D): sqrt(12 * largest variance) (a plate's width)
            kz = kbin_z
            Q = zz[:, None] * self.ray_flat.take(fi, axis=0)
            Qc = Q - _mean0(Q)
            _, vecs = np.linalg.eigh(Qc.T @ Qc)
            q1, q2 = Qc @ vecs[:, 0], Qc @ vecs[:, 1]          # coordinates across the principal axis
            n_ = np.maximum(zn, 1).astype(np.float64)
            m1 = np.bincount(kz, q1, nb) / n_
            m2 = np.bincount(kz, q2, nb) / n_
            s11 = np.bincount(kz, q1 * q1, nb) / n_ - m1 * m1
            s22 = np.bincount(kz, q2 * q2, nb) / n_ - m2 * m2
            s12 = np.bincount(kz, q1 * q2, nb) / n_ - m1 * m2
            lam = 0.5 * (s11 + s22) + np.sqrt(np.maximum(0.25 * (s11 - s22) ** 2 + s12 ** 2, 0.0))
            w3 = np.sqrt(12.0 * np.maximum(lam, 0.0))
            width = np.where(zn >= 4, np.maximum(w3, width), width)
        else:
            # no depth: the forearm's width near the blob's thickest end is the metre stick (set by the caller)
            S = np.arange(nb) * binw
            width = counts / binw
            P = None
        return t, kbin, counts, S, width, zb is not None, P

    def _cut_forearm(self, blob: np.ndarray, x0: int, y0: int, z: np.ndarray | None, mpp: float):
        """The hand part of ``blob`` (crop at (x0, y0) of the working image) with the forearm cut off: that
        mask, the profile's details (None for a blob too small to cut) and the hand pixels' working-image
        rows and columns (raster order).

        The blob's principal axis gives a centre line; its length (arc length, metres via depth) and width
        per 2-pixel bin form a profile. The distal (hand) end is the end away from the image border where
        the blob enters, or else the wider end. The hand ends where, coming from the forearm, the profile
        first gets ``wrist_width_ratio`` x wider than the forearm, within the hand-length limits.
        """
        st = self.st
        vv, uu = np.nonzero(blob)
        gu, gv = uu + x0, vv + y0
        if len(uu) < 20:
            return blob, None, (gv, gu)
        P_bins = None
        X = np.stack([gu, gv], axis=1).astype(np.float64)
        c = _mean0(X)
        a = np.linalg.eigh(_cov0(X - c))[1][:, 1]
        _, kbin, counts, S, width, metric, P_bins = self._profile(X, z, gu, gv, a)
        occ = np.flatnonzero(counts >= 2)
        if len(occ) < 3:
            return blob, None, (gv, gu)
        lo_k, hi_k = int(occ[0]), int(occ[-1])
        if not metric:
            # lengths in units of the forearm: the narrower end's width is the forearm's
            q = max(1, (hi_k - lo_k) // 5)
            w_end = min(np.median(width[lo_k:lo_k + q + 1]), np.median(width[hi_k - q:hi_k + 1]))
            scale_px = st.forearm_width_m / max(float(w_end), 1e-6)
            S, width = S * scale_px, width * scale_px
        length = S[hi_k] - S[lo_k]
        border = (gu <= 1) | (gv <= 1) | (gu >= self.w - 2) | (gv >= self.h - 2)
        near_lo = near_hi = False
        if border.any():
            tb = S[kbin[border]] - S[lo_k]
            near_lo = bool(np.any(tb < 0.25 * length))
            near_hi = bool(np.any(tb > 0.75 * length))
        if length <= st.min_hand_length_m:
            distal_hi = near_lo
            D = (S[hi_k] - S) if distal_hi else (S - S[lo_k])
            return blob, dict(axis2d=a if distal_hi else -a, D=D[kbin], cut=float(length), length=float(length),
                              P=P_bins, Dbins=D, counts=counts, width=width), (gv, gu)
        if near_lo != near_hi:
            distal_hi = near_lo
        else:
            # the hand end is the wider one (palm + fingers + thumb against a forearm)
            L = min(0.12, 0.5 * length)
            w_lo = float(width[(S - S[lo_k] <= L) & (counts > 0)].mean())
            w_hi = float(width[(S[hi_k] - S <= L) & (counts > 0)].mean())
            distal_hi = w_hi >= w_lo
        D = (S[hi_k] - S) if distal_hi else (S - S[lo_k])      # distance from the distal end, m
        occ_b = counts > 0
        far = (D > st.max_hand_length_m + 0.02) & occ_b
        w_fa = float(np.median(width[far])) if far.sum() >= 4 else st.forearm_width_m
        w_fa = float(np.clip(w_fa, 0.75 * st.forearm_width_m, 1.5 * st.forearm_width_m))
        scale = float(np.clip(w_fa / st.forearm_width_m, 0.85, 1.2))     # hands vary about +-15 %
        lo_len, hi_len = st.min_hand_length_m * scale, st.max_hand_length_m * scale
        prox = (D >= length - 0.04) & occ_b
        if far.sum() < 4 and prox.any() and np.median(width[prox]) > st.wrist_width_ratio * w_fa:
            # the blob enters the image with a hand-wide end: the forearm is out of view, keep it all
            return blob, dict(axis2d=a if distal_hi else -a, D=D[kbin], cut=float(length), length=float(length),
                              P=P_bins, Dbins=D, counts=counts, width=width, w_fa=w_fa,
                              fore_u=gu[:0], fore_v=gv[:0], fore_D=D[kbin][:0]), (gv, gu)
        cut = None
        bins = np.flatnonzero((counts > 0) & (D <= hi_len) & (D >= lo_len))
        if len(bins):
            bins = bins[np.argsort(-D[bins])]          # from the forearm side towards the fingers
            wide = width[bins] > st.wrist_width_ratio * w_fa
            run, n_start = st.wrist_run, len(bins) - st.wrist_run + 1
            if n_start > 0:       # the first bin starting wrist_run wide bins in a row
                starts = wide[:n_start].copy()
                for r in range(1, run):
                    starts &= wide[r:r + n_start]
                hit = np.flatnonzero(starts)
                if len(hit):
                    cut = float(D[bins[hit[0]]])
        if cut is None:
            cut = st.hand_length_m * scale if length > hi_len else float(length) + 1.0
        keep = D <= cut
        hand = np.zeros_like(blob)
        sel = keep[kbin]
        hand[vv[sel], uu[sel]] = True
        fore = ~sel
        Dk = D[kbin]
        return hand, dict(axis2d=a if distal_hi else -a, D=Dk[sel], cut=float(cut), length=float(length),
                          P=P_bins, Dbins=D, counts=counts, width=width, w_fa=w_fa,
                          fore_u=gu[fore], fore_v=gv[fore], fore_D=Dk[fore]), (gv[sel], gu[sel])

    def _grasp_features(self, uu: np.ndarray, vv: np.ndarray, z: np.ndarray, info: dict | None,
                        table: "_Table | None"):
        """(centroid c, basis rows [ray, axis, lateral], features x) of the hand's depth points, or None.

        c: mean of the hand's back-projected points (m, camera frame); ray: unit viewing ray through c;
        axis: the image axis of the hand towards the fingers, as a camera-frame direction perpendicular to
        the ray; lateral = ray x axis. x = [1, table normal in the basis (3), local surface normal within
        3 cm of c in the basis (3), direction of the forearm next to the wrist in the basis (3; zeros when
        no forearm is seen), 1 if a forearm is seen else 0].
        """
        if len(uu) > 4000:      # ~2000-4000 points are plenty for a centroid and normals
            k = len(uu) // 2000
            uu, vv = uu[::k], vv[::k]
        fi = vv * self.w + uu
        zz = z.ravel()[fi].astype(np.float64)
        ok = np.isfinite(zz)
        if ok.sum() < 10:
            return None
        zk = zz[ok]
        P = zk[:, None] * self.ray_flat.take(fi[ok], axis=0)      # P[:, 2] is zk (rays have z = 1)
        P = P[np.abs(zk - _median1(zk)) < 0.15]
        c = _mean0(P)
        ray = c / np.linalg.norm(c)
        if info is not None:
            a2 = np.asarray(info["axis2d"], float)
        else:
            X = np.stack([uu, vv], axis=1).astype(np.float64)
            a2 = np.linalg.eigh(_cov0(X - _mean0(X)))[1][:, 1]
        ax = np.array([a2[0] / self.Kw[0, 0], a2[1] / self.Kw[1, 1], 0.0])
        ax = ax - (ax @ ray) * ray
        ax /= max(np.linalg.norm(ax), 1e-12)
        lat = _cross3(ray, ax)
        B = np.stack([ray, ax, lat])
        up = table.n if table is not None else np.array([0.0, -1.0, 0.0])
        Ps = P[::max(1, len(P) // 1500)]          # covariances need no more than ~1500 points
        d = Ps - c
        Q = Ps[(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2] < 0.03**2]     # np.sum(d**2, 1)
        if len(Q) < 10:
            Q = Ps
        nl = np.linalg.eigh(_cov0(Q - _mean0(Q)))[1][:, 0]
        if nl @ c > 0:
            nl = -nl
        # the forearm's direction (towards the hand) next to the wrist: the hand's pitch and yaw
        fdir, has_f = np.zeros(3), 0.0
        if info is not None and info.get("fore_u") is not None and len(info["fore_u"]) >= 40:
            fu, fv, fD = info["fore_u"], info["fore_v"], info["fore_D"]
            ffi = (fv * self.w + fu)[fD <= info["cut"] + 0.12]      # the forearm next to the wrist
            fz = z.ravel()[ffi].astype(np.float64)
            okf = np.isfinite(fz)
            if okf.sum() > 3000:
                okf[np.flatnonzero(okf)[1::2]] = False
            if okf.sum() >= 40:
                F = fz[okf, None] * self.ray_flat.take(ffi[okf], axis=0)
                fc = _mean0(F)
                u = np.linalg.eigh(_cov0(F - fc))[1][:, 2]
                if (c - fc) @ u < 0:
                    u = -u
                fdir, has_f = B @ u, 1.0
        x = np.concatenate([[1.0], B @ up, B @ nl, fdir, [has_f]])
        return c, B, x

    def _grasp_point(self, uu: np.ndarray, vv: np.ndarray, z: np.ndarray, info: dict | None,
                     table: "_Table | None") -> np.ndarray | None:
        f = self._grasp_features(uu, vv, z, info, table)
        if f is None:
            return None
        c, B, x = f
        if self.st.grasp_model == "calibrated":
            off = x @ _GRASP_W
        else:
            off = np.array([self.st.grasp_ray_offset_m, 0.0, 0.0])
        return c + off @ B

