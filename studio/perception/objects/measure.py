"""The built-in object detector's measurements of one frame (:class:`_Measure`): views, colour and depth masks,
metric size and shape of components, table contact, box refinement and the named part."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from studio.perception.geometry import table_plane
from studio.perception.objects.colour import _ColourModel, _flat, _lookup, _skin_lut
from studio.perception.objects.prompt import PromptQuery
from studio.perception.objects.regions import (
    _KERNEL3,
    _clip_box,
    _Component,
    _components,
    _inside_fraction,
    _union,
    _View,
)
from studio.perception.objects.settings import ObjectSettings
from studio.perception.objects.table import _Geometry


@dataclass
class _State:
    box: np.ndarray | None = None          # last measured box, full-res
    frame: int = -1
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(4))
    ref_area: float = 0.0                  # object's usual pixel count, full resolution
    ref_wh: np.ndarray = field(default_factory=lambda: np.zeros(2))   # object's usual size, full-res px


class _Measure:
    """The built-in object detector's measurements of one frame: views (colour and depth masks over a
    region, at a scale), components, metric size and shape, the table contact, box refinement and the
    part named by the prompt. :class:`_Builtin` adds the tracking over the sequence on top.
    """

    def __init__(self, bundle, settings: ObjectSettings, query: PromptQuery, hand_boxes, tags, keyframes,
                 warnings: list[str], tag_only: bool = False):
        self.b = bundle
        self.s = settings
        self.q = query
        self.hand_boxes = hand_boxes
        self.tags = tags
        self.keyframes = keyframes
        self.warnings = warnings
        self.tag_only = tag_only
        self.W, self.H = int(bundle.meta.width), int(bundle.meta.height)
        self.f = settings.work_scale
        self.fx = float(bundle.meta.K[0, 0])
        self.tag_id = settings.tag_id if settings.tag_id is not None else query.tag_id
        self.colour = _ColourModel(query.ranges)
        self.skin = _flat(_skin_lut())
        self.depth_only = not query.has_colour
        self.geom: _Geometry | None = None
        self.can_track = True
        self.learned_from_depth = False
        self.has_depth = bool(settings.use_depth and bundle.has_depth)
        if self.has_depth:
            self.geom = self._fit_table()
        if not query.has_colour and self.geom is None and not keyframes:
            warnings.append(f"object prompt {query.text!r} names no colour and there is no usable depth: "
                            "the object cannot be found; give a keyframe box or import detections")

    # -- set-up ---------------------------------------------------------------------------------
    def _fit_table(self) -> _Geometry | None:
        n = len(self.b)
        depths = []
        for i in sorted({0, n // 2, n - 1}):
            try:
                raw = self.b.depth_raw(i)
            except Exception:  # noqa: BLE001 - an unreadable depth frame: use the others
                raw = None
            if raw is None:
                continue
            sub = raw[::4, ::4]
            d = sub.astype(np.float32) * np.float32(self.b.meta.depth_scale)
            d[sub == 0] = np.nan
            depths.append(d)
        K4 = np.asarray(self.b.meta.K, float).copy()
        K4[:2] /= 4.0     # intrinsics of the [::4, ::4] samples (sample u <-> pixel 4u)
        try:
            plane = table_plane(depths, K4, np.asarray(self.b.meta.T_world_camera, float), step=4)
        except Exception:   # noqa: BLE001 - degenerate depth; reported below
            plane = None
        if plane is None or plane.inlier_fraction < 0.1:
            self.warnings.append("no table plane found in the depth images: objects are found on colour alone")
            return None
        return _Geometry(plane, self.b.meta.K, np.asarray(self.b.meta.T_world_camera, float),
                         float(self.b.meta.depth_scale), self.W, self.H, self.s.max_height_m)

    # -- views ------------------------------------------------------------------------------------
    def _view(self, i: int, roi: np.ndarray | None = None, s: int | None = None, depth_mask: bool | None = None,
              margin: float | None = None) -> _View | None:
        """Analyse frame ``i`` over ``roi`` (full-res box; None = whole frame) every ``s`` pixels."""
        s = self.f if s is None else s
        if roi is None:
            x0, y0, x1, y1 = 0, 0, self.W, self.H
        else:
            x0 = int(max(0, np.floor(roi[0]))) // s * s
            y0 = int(max(0, np.floor(roi[1]))) // s * s
            x1 = int(min(self.W, np.ceil(roi[2])))
            y1 = int(min(self.H, np.ceil(roi[3])))
        w, h = (x1 - x0) // s, (y1 - y0) // s
        if w < 2 or h < 2:
            return None
        x1, y1 = x0 + w * s, y0 + h * s
        rgb = self.b.color(i)[y0:y1, x0:x1]
        if s > 1:
            rgb = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA)
        v = _View((x0, y0, x1, y1), s, cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2HSV))
        if self.geom is not None:
            raw = self.b.depth_raw(i)[y0:y1:s, x0:x1:s]
            v.raw = np.ascontiguousarray(raw)
            v.excl, v.valid = self.geom.excluded(v.raw, s, self.s.table_margin_m if margin is None else margin,
                                                 y0 // s, x0 // s)
        use_depth = self.depth_only if depth_mask is None else depth_mask
        if use_depth:
            v.mask = self._depth_mask(v, i) if v.excl is not None else np.zeros(v.hsv.shape[:2], np.uint8)
        else:
            v.mask = self._colour_mask(v)
        return v

    def _colour_mask(self, v: _View) -> np.ndarray:
        m = cv2.compare(self.colour.probability(v.hsv), int(255 * self.s.min_probability), cv2.CMP_GE)
        if v.excl is not None:
            m = cv2.bitwise_and(m, cv2.bitwise_not(v.excl))
        return m

    def _depth_mask(self, v: _View, i: int) -> np.ndarray:
        """Above-table pixels, cut along depth steps (> ``depth_step_m``) so that touching objects at
        different depths (the tongs over the cube) fall apart into separate clusters."""
        m = cv2.bitwise_and(v.valid, cv2.bitwise_not(v.excl))
        z = v.raw.astype(np.float32)
        step = self.s.depth_step_m / self.b.meta.depth_scale
        ex = cv2.absdiff(z[:, 1:], z[:, :-1]) > step
        ey = cv2.absdiff(z[1:, :], z[:-1, :]) > step
        edge = np.zeros(z.shape, bool)
        edge[:, 1:] |= ex
        edge[:, :-1] |= ex
        edge[1:, :] |= ey
        edge[:-1, :] |= ey
        m[edge] = 0
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _KERNEL3)
        hb = self._hand_box(i)
        if hb is not None:      # without colour, the hand is only known by its box
            x0, y0, x1, y1 = v.to_local(hb)
            m[y0:y1, x0:x1] = 0
        return m

    def _hand_box(self, i: int):
        if self.hand_boxes is None or i >= len(self.hand_boxes):
            return None
        hb = self.hand_boxes[i]
        if hb is None:
            return None
        return _clip_box(hb, self.W, self.H)

    # -- geometry of a component ---------------------------------------------------------------
    def _metric_size(self, c: _Component) -> tuple[float | None, float]:
        """(largest extent in m or None, fraction of the component's pixels with depth)."""
        raw = c.view.raw
        if raw is None:
            return None, 0.0
        x0, y0, x1, y1 = c.box
        patch = raw[y0:y1, x0:x1]
        vals = patch[patch > 0]
        frac = vals.size / max(1, c.w * c.h)
        if vals.size < 5:
            return None, frac
        z = float(np.median(vals)) * self.b.meta.depth_scale
        return max(c.w, c.h) * c.view.s * z / self.fx, frac

    def _size_ok(self, size: float | None) -> bool:
        if size is None:
            return True
        lo, hi = self.q.size_range_m
        return lo * 0.6 <= size <= hi * 1.4

    def _shape_score(self, c: _Component, size: float | None) -> float:
        """How well a depth cluster fits the prompt's kind: filled, of the expected aspect, inside the size range."""
        fill = c.area / max(1.0, c.w * c.h)
        aspect = min(c.w, c.h) / max(1.0, max(c.w, c.h))
        score = fill
        if self.q.shape == "compact":
            score *= aspect
        elif self.q.shape == "elongated":
            score *= 1.0 - 0.5 * aspect
        if size is not None:
            lo, hi = self.q.size_range_m
            if size > hi:
                score *= hi / size
            elif size < lo:
                score *= size / lo
        return score

    def _rests_on_table(self, c: _Component) -> bool:
        """True if the component's pixels come within 4 cm of the table plane."""
        v = c.view
        x0, y0, x1, y1 = c.box
        patch = v.raw[y0:y1, x0:x1].astype(np.float32) * self.b.meta.depth_scale
        _, _, A = self.geom.maps(v.s, self.s.table_margin_m)
        r0, c0 = v.roi[1] // v.s, v.roi[0] // v.s
        hgt = self.geom.B + A[r0 + y0:r0 + y1, c0 + x0:c0 + x1] * patch
        ok = patch > 0
        if not np.any(ok):
            return False
        return float(np.percentile(hgt[ok], 5)) < 0.04


    def _mask_of(self, chosen: list[_Component], box: np.ndarray) -> np.ndarray:
        """Full-resolution bool mask of the chosen components over ``box`` (rows y0.., columns x0..)."""
        v = chosen[0].view
        sel = np.zeros_like(v.mask)
        cv2.drawContours(sel, [c.contour for c in chosen], -1, 255, thickness=cv2.FILLED)
        sel = cv2.bitwise_and(sel, v.mask)
        if v.s > 1:
            sel = cv2.resize(sel, (sel.shape[1] * v.s, sel.shape[0] * v.s), interpolation=cv2.INTER_NEAREST)
        x0, y0 = int(np.floor(box[0])) - v.roi[0], int(np.floor(box[1])) - v.roi[1]
        x1, y1 = int(np.ceil(box[2])) - v.roi[0], int(np.ceil(box[3])) - v.roi[1]
        out = np.zeros((y1 - y0, x1 - x0), bool)
        sx0, sy0 = max(0, x0), max(0, y0)
        sx1, sy1 = min(sel.shape[1], x1), min(sel.shape[0], y1)
        if sx1 > sx0 and sy1 > sy0:
            out[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = sel[sy0:sy1, sx0:sx1] > 0
        return out

    def _bottom_edge(self, v: _View, box: np.ndarray) -> np.ndarray:
        """Edges of a full-resolution box where the object meets the table: pixels of the object's colour
        closer to the plane than ``table_margin_m`` (but above ``edge_table_margin_m``) next to the box."""
        bx0, by0, bx1, by1 = v.to_local(box)
        lim = self.f + 1.5 + self._table_px(v.raw[by0:by1, bx0:bx1])
        x0, y0, x1, y1 = v.to_local(box + np.array([-lim, -lim, lim, lim]))
        sub = v.raw[y0:y1, x0:x1]
        excl, _ = self.geom.excluded(np.ascontiguousarray(sub), 1, self.s.edge_table_margin_m,
                                     v.roi[1] + y0, v.roi[0] + x0)
        m = cv2.bitwise_and(cv2.compare(self.colour.probability(np.ascontiguousarray(v.hsv[y0:y1, x0:x1])),
                                        int(255 * self.s.min_probability), cv2.CMP_GE), cv2.bitwise_not(excl))
        sv = _View((v.roi[0] + x0, v.roi[1] + y0, v.roi[0] + x1, v.roi[1] + y1), 1, v.hsv, mask=m)
        comps = [c for c in _components(sv, 6) if _inside_fraction(c.fbox, box) > 0]
        if not comps:
            return box
        new = _union([box] + [c.fbox for c in comps])
        return np.clip(new, box - lim, box + lim)

    def _table_px(self, raw_patch: np.ndarray) -> float:
        """The table margin seen from the camera at the depth of ``raw_patch``: at most this many pixels of
        the object's bottom are within ``table_margin_m`` of the table."""
        vals = raw_patch[::2, ::2]
        vals = vals[vals > 0]
        z = float(np.median(vals)) * self.b.meta.depth_scale if vals.size else 1.0
        return 1.2 * self.s.table_margin_m * self.fx / max(z, 0.1)

    def _refine(self, i: int, box: np.ndarray, ref_wh: np.ndarray | None = None) -> np.ndarray:
        """Box edges at full resolution: the colour mask in a strip along each edge.

        Each edge may move by about one working pixel inwards; outwards too, and when the box is
        smaller than the object's usual size ``ref_wh`` (part hidden) as far as that size allows, so
        that visible slivers of the object count (the ground truth's visible extent).
        """
        pad = self.f + 2
        lim = self.f + 1.5
        grow = np.zeros(2)
        if ref_wh is not None and np.all(ref_wh > 0):
            grow = np.clip(0.9 * ref_wh - (box[2:] - box[:2]), 0, None)
        gx, gy = grow
        x0, y0, x1, y1 = box
        tpx = 0.0
        if self.geom is not None:
            bi = np.clip(box, 0, [self.W, self.H, self.W, self.H]).astype(int)
            tpx = self._table_px(self.b.depth_raw(i)[bi[1]:bi[3], bi[0]:bi[2]])
        span_x = (x0 - pad - gx, x1 + pad + gx)
        span_y = (y0 - pad - gy, y1 + pad + gy)
        strips = {   # edge -> (strip roi, axis of the edge, use min or max)
            0: (np.array([x0 - pad - gx, span_y[0], x0 + lim + 1, span_y[1]]), 0, min),
            2: (np.array([x1 - lim - 1, span_y[0], x1 + pad + gx, span_y[1]]), 2, max),
            1: (np.array([span_x[0], y0 - pad - gy, span_x[1], y0 + lim + 1]), 1, min),
            3: (np.array([span_x[0], y1 - lim - 1, span_x[1], y1 + pad + gy + tpx]), 3, max),
        }
        new = box.copy()
        for k, (roi, axis, pick) in strips.items():
            v = self._view(i, roi, 1, depth_mask=False, margin=self.s.edge_table_margin_m)
            if v is None:
                continue
            comps = _components(v, 6)
            if comps:
                new[k] = pick(c.fbox[axis] for c in comps)
            else:
                new[k] = box[k] + (lim if k < 2 else -lim)
        lo = np.clip(new[:2], box[:2] - lim - grow, box[:2] + lim)
        hi = np.clip(new[2:], box[2:] - lim, box[2:] + lim + grow + np.array([0.0, tpx]))
        if np.any(hi - lo < 1):
            return box
        return np.concatenate([lo, hi])

    def _part(self, v: _View, box: np.ndarray) -> np.ndarray | None:
        """A part of another colour (a cream or metal handle) standing above the table next to the body."""
        x0, y0, x1, y1 = v.to_local(box)
        w, h = x1 - x0, y1 - y0
        H, W = v.mask.shape
        gx0, gy0 = int(max(0, x0 - 0.2 * w)), int(max(0, y0 - 0.2 * h))
        gx1, gy1 = int(min(W, x1 + 0.2 * w + 1)), int(min(H, y1 + 0.2 * h + 1))
        sub_hsv = v.hsv[gy0:gy1, gx0:gx1]
        above = cv2.bitwise_and(v.valid[gy0:gy1, gx0:gx1], cv2.bitwise_not(v.excl[gy0:gy1, gx0:gx1]))
        low_sat = cv2.compare(np.ascontiguousarray(sub_hsv[..., 1]), 70, cv2.CMP_LT)
        bright = cv2.compare(np.ascontiguousarray(sub_hsv[..., 2]), 60, cv2.CMP_GT)
        skin = cv2.compare(_lookup(self.skin, sub_hsv), 128, cv2.CMP_GE)
        body = np.ascontiguousarray(v.mask[gy0:gy1, gx0:gx1])
        cand = cv2.bitwise_and(cv2.bitwise_and(above, low_sat), cv2.bitwise_and(bright, cv2.bitwise_not(skin)))
        cand = cv2.bitwise_and(cand, cv2.bitwise_not(body))
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, _KERNEL3)
        sub = _View((v.roi[0] + gx0 * v.s, v.roi[1] + gy0 * v.s, v.roi[0] + gx1 * v.s, v.roi[1] + gy1 * v.s), v.s,
                    sub_hsv, mask=cand)
        comps = _components(sub, max(3, self.s.min_area_px // (2 * v.s * v.s)))
        # the part touches the body: its neighbourhood (dilated) overlaps the body mask
        body_d = cv2.dilate(body, _KERNEL3, iterations=2)
        for c in comps:
            if cv2.countNonZero(cv2.bitwise_and(body_d[c.y:c.y + c.h, c.x:c.x + c.w],
                                                cand[c.y:c.y + c.h, c.x:c.x + c.w])) >= 2:
                return c.fbox
        return None
