"""The built-in object detector over a sequence (:class:`_Builtin`): the first confident detection, colour
learning, keyframes, and the gated frame-by-frame tracking with re-acquisition (see
:mod:`studio.perception.objects`)."""

from __future__ import annotations

import math
from typing import Callable

import cv2
import numpy as np

from studio.perception.objects.colour import _flat, _lookup
from studio.perception.objects.measure import _Measure, _State
from studio.perception.objects.regions import (
    _clip_box,
    _Component,
    _components,
    _inside_fraction,
    _tag_corners,
    _union,
    _View,
)
from studio.perception.objects.result import ObjectDetection


MIN_DEPTH_SHARE = 0.2   # a blob with fewer of its pixels measured in depth is a depth hole, not the object


class _Builtin(_Measure):
    """Colour + depth clusters + gating, frame by frame (:mod:`studio.perception.objects`).

    While tracking, only the gate around the object is analysed, at full resolution when it is small
    (``roi_full_res_px``) and at ``work_scale`` otherwise; the whole frame (at ``work_scale``) only to
    find the object first, and to re-acquire it when the gate holds nothing.
    """

    # -- bootstrap: the first confident detection ----------------------------------------------
    def _first_detection(self, i: int) -> tuple[_View, np.ndarray, np.ndarray] | None:
        """(whole-frame view, uint8 object mask in it, full-res box) of a confident detection in frame ``i``."""
        v = self._view(i)
        if v is None or (self.depth_only and v.excl is None):
            return None
        hb = self._hand_box(i)
        best, best_score = None, 0.0
        for c in _components(v, max(8, self.s.min_area_px // (2 * v.s * v.s))):
            if self.s.exclude_hands and _inside_fraction(c.fbox, hb) > 0.6:
                continue
            size, frac = self._metric_size(c)
            if not self._size_ok(size):
                continue
            if self.depth_only:
                # resting on the table: its lowest pixels are near the table; not the forearm at the border
                h, w = v.mask.shape
                touches = (c.x <= 0) + (c.y <= 0) + (c.x + c.w >= w) + (c.y + c.h >= h)
                if touches >= 1 or not self._rests_on_table(c):
                    continue
                score = self._shape_score(c, size) * math.sqrt(c.area)
            else:
                if v.excl is not None and frac < 0.3:
                    continue      # mostly without depth: a hole in the depth, not an object
                score = float(c.area)
            if score > best_score:
                best, best_score = c, score
        if best is None:
            return None
        m = np.zeros_like(v.mask)
        cv2.drawContours(m, [best.contour], -1, 255, thickness=cv2.FILLED)
        return v, cv2.bitwise_and(m, v.mask), best.fbox

    def _learn(self, v: _View, obj_mask: np.ndarray, box_full: np.ndarray) -> None:
        """Adapt the colour model to the object's pixels ``obj_mask`` in the whole-frame view ``v``."""
        if not self.s.learn_colour:
            return
        x0, y0, x1, y1 = v.to_local(box_full)
        w, h = x1 - x0, y1 - y0
        bg = np.full(obj_mask.shape, 255, np.uint8)
        bg[max(0, int(y0 - 0.3 * h)):int(y1 + 0.3 * h) + 1, max(0, int(x0 - 0.3 * w)):int(x1 + 0.3 * w) + 1] = 0
        table = None
        if v.excl is not None:
            table = cv2.bitwise_and(bg, v.excl)
            bg = cv2.bitwise_and(bg, cv2.bitwise_not(v.excl))
        old = self.colour.lut
        if not self.colour.learn(v.hsv, obj_mask, bg, table):
            return
        # the learned model must still find most of the object it learned from
        newm = self._colour_mask(v)
        found = cv2.countNonZero(cv2.bitwise_and(newm, obj_mask)) / max(1, cv2.countNonZero(obj_mask))
        if found < 0.5:
            self.colour.lut = old
            if self.depth_only:
                self.warnings.append("the object's colour could not be told from its surroundings: "
                                     "depth clusters only")
                self.colour.learned = False
        elif self.depth_only:
            self.depth_only = False      # the learned colour takes over from depth-only clustering
            self.learned_from_depth = True

    def _keyframe_mask(self, v: _View, box) -> np.ndarray:
        """Object pixels inside a user box: prompt colour if any, else above the table, else the box's core."""
        x0, y0, x1, y1 = v.to_local(np.asarray(box, float))
        x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
        inside = np.zeros(v.hsv.shape[:2], np.uint8)
        inside[y0:y1, x0:x1] = 255
        if self.q.has_colour:
            m = cv2.bitwise_and(cv2.compare(_lookup(_flat(self.colour.prior), v.hsv), 128, cv2.CMP_GE), inside)
            if v.excl is not None:
                m = cv2.bitwise_and(m, cv2.bitwise_not(v.excl))
            if cv2.countNonZero(m) >= 0.1 * cv2.countNonZero(inside):
                return m
        if v.excl is not None:
            m = cv2.bitwise_and(cv2.bitwise_and(v.valid, cv2.bitwise_not(v.excl)), inside)
            if cv2.countNonZero(m) >= 0.2 * cv2.countNonZero(inside):
                return m
        core = np.zeros_like(inside)
        w, h = x1 - x0, y1 - y0
        core[int(y0 + 0.15 * h):int(y1 - 0.15 * h) + 1, int(x0 + 0.15 * w):int(x1 - 0.15 * w) + 1] = 255
        return core

    # -- the main loop --------------------------------------------------------------------------
    def run(self, on_frame: Callable | None = None) -> list[ObjectDetection | None]:
        n = len(self.b)
        out: list[ObjectDetection | None] = [None] * n
        can_detect = self.q.has_colour or self.geom is not None or bool(self.keyframes)
        if self.tag_only and not self.tags:
            self.warnings.append("detector 'tag' needs the frames' tags: pass tags=... (studio.perception.tags)")
        # Bootstrap the colour model: the first keyframe, else the first confident detection.
        boot, boot_box = 0, None
        if can_detect and not self.tag_only:
            found_boot = False
            if self.keyframes:
                boot = min(self.keyframes)
                boot_box = np.asarray(self.keyframes[boot], float)
                try:
                    v = self._view(boot, depth_mask=False)
                    if v is not None:
                        self._learn(v, self._keyframe_mask(v, boot_box), boot_box)
                except Exception as e:  # noqa: BLE001 - an unreadable frame: keep the prompt's colours
                    self.warnings.append(f"frame {boot}: cannot learn the object's colour ({e})")
                found_boot = True
            else:
                for i in list(range(0, min(n, 30), 3)) + list(range(30, n, 10)):
                    try:
                        found = self._first_detection(i)
                    except Exception:  # noqa: BLE001 - an unreadable frame: try the next one
                        continue
                    if found is not None:
                        self._learn(*found)
                        boot, boot_box, found_boot = i, found[2], True
                        break
            if not found_boot:
                can_detect = False
        # Track forwards from the bootstrap frame, then backwards from it to the first frame.
        errors: list[str] = []
        for order in (range(boot, n), range(boot - 1, -1, -1)):
            state = _State()
            if boot_box is not None:
                state.box, state.frame = boot_box.copy(), boot
                self._set_ref(state)
            for i in order:
                if i in self.keyframes:
                    state.velocity = np.zeros(4)
                    state.box, state.frame = np.asarray(self.keyframes[i], float), i
                    self._set_ref(state)
                elif can_detect or self.tag_only:
                    try:
                        out[i] = self._detect(i, state)
                    except Exception as e:  # noqa: BLE001 - an unreadable frame must not stop the others
                        out[i] = None
                        errors.append(f"frame {i}: {e}")
                if on_frame is not None:
                    on_frame()
        if errors:
            self.warnings.append(f"object detection skipped {len(errors)} frame(s): {errors[0]}"
                                 + (" ..." if len(errors) > 1 else ""))
        return out

    def seed(self, i: int, box: np.ndarray) -> _State:
        """Learn the object's colour from a known box in frame ``i`` and start tracking from it."""
        try:
            v = self._view(i, depth_mask=False)
            if v is not None:
                self._learn(v, self._keyframe_mask(v, box), np.asarray(box, float))
        except Exception:  # noqa: BLE001 - an unreadable frame: track with the colours known so far
            pass
        state = _State(box=np.asarray(box, float).copy(), frame=i)
        self._set_ref(state)
        return state

    def _set_ref(self, state: _State) -> None:
        wh = state.box[2:] - state.box[:2]
        state.ref_area = max(state.ref_area, 0.5 * float(wh[0] * wh[1]))
        state.ref_wh = wh

    def _scale_for(self, roi: np.ndarray) -> int:
        area = max(0.0, roi[2] - roi[0]) * max(0.0, roi[3] - roi[1])
        return 1 if area <= self.s.roi_full_res_px else self.f

    def _detect(self, i: int, state: _State) -> ObjectDetection | None:
        corners = None
        if self.tags is not None and self.tag_id is not None and i < len(self.tags):
            corners = _tag_corners(self.tags[i], self.tag_id)
        tag_box = gate = None
        source = "depth" if self.depth_only else "color"
        if corners is not None:
            side = float(np.sqrt(abs(cv2.contourArea(corners.astype(np.float32)))))
            c0 = corners.mean(axis=0)
            printed = c0 + (corners - c0) * 1.25       # the white margin around the black square
            tag_box = np.array([printed[:, 0].min(), printed[:, 1].min(), printed[:, 0].max() + 1,
                                printed[:, 1].max() + 1])
            gate = tag_box + np.array([-1, -1, 1, 1]) * side
            if state.box is not None and abs(i - state.frame) <= 3:
                gate = _union([gate, self._gate(state, i)])
            source = "tag"
        elif self.tag_only:
            return None
        elif state.box is not None:
            gate = self._gate(state, i)
        chosen: list[_Component] = []
        v = None
        if gate is not None:
            roi = np.clip(gate, 0, [self.W, self.H, self.W, self.H])
            v = self._view(i, roi, self._scale_for(roi))
            if v is not None:
                small = max(2, int(self.s.sliver_fraction * state.ref_area / v.s ** 2))
                chosen = [c for c in _components(v, small) if self._in_gate(c, gate) and self._has_depth(c)]
                if corners is None and sum(c.farea for c in chosen) < self.s.min_area_px:
                    chosen = []
        if not chosen and tag_box is None:
            v = self._view(i)
            if v is None:
                return None
            c = self._reacquire(_components(v, 2), state, i, first=state.box is None)
            if c is None:
                return None
            chosen = [c]
        box = _union([c.fbox for c in chosen]) if chosen else None
        area = sum(c.farea for c in chosen)
        if box is not None and self.s.refine and source != "depth":
            if v.s > 1:
                box = self._refine(i, box, state.ref_wh if state.box is not None else None)
            elif v.excl is not None:
                box = self._bottom_edge(v, box)
        part = None
        if (self.q.parts and (self.s.report == "part" or self.s.include_parts) and box is not None
                and source != "depth" and v.excl is not None):
            pb = self._part(v, box)
            part = _clip_box(pb, self.W, self.H) if pb is not None else None
            if part is not None and self.s.report == "object":
                box, part = _union([box, part]), None
        if tag_box is not None:
            tb = np.clip(tag_box, 0, [self.W, self.H, self.W, self.H])
            box = tb if box is None else _union([box, tb])
        box = _clip_box(box, self.W, self.H)
        if box is None:
            return None
        ref = state.ref_area if state.ref_area > 0 else float(area)
        score = 0.95 if source == "tag" else float(np.clip(0.45 + 0.5 * min(1.0, area / max(ref, 1.0)), 0, 0.95))
        if state.box is not None and 0 < abs(i - state.frame) <= 3:
            state.velocity = 0.5 * state.velocity + 0.5 * (box - state.box) / abs(i - state.frame)
        else:
            state.velocity = np.zeros(4)
        state.box, state.frame = box, i
        wh = box[2:] - box[:2]
        if area > 0:
            if state.ref_area == 0 or area >= 0.8 * state.ref_area:
                state.ref_wh = wh if not np.any(state.ref_wh) else 0.8 * state.ref_wh + 0.2 * wh
            state.ref_area = area if state.ref_area == 0 else 0.9 * state.ref_area + 0.1 * max(area, 0.5 * state.ref_area)
        msk = self._mask_of(chosen, box) if self.s.keep_masks and chosen else None
        if part is not None:       # tracking follows the whole object; the part is what is reported
            return ObjectDetection(box=part, score=score, source=source, mask=None)
        return ObjectDetection(box=box, score=score, source=source, mask=msk)

    def _gate(self, state: _State, i: int) -> np.ndarray:
        """Where the object may be in frame ``i``: the last box moved by its velocity, at least the object's
        usual size around its centre (parts hidden by the hand), widened by ``gate_margin``."""
        gap = max(1, abs(i - state.frame))     # frames since the last box, in the direction of tracking
        pred = state.box + state.velocity * min(gap, 5)
        c = 0.5 * (pred[:2] + pred[2:])
        half = np.maximum(0.5 * (pred[2:] - pred[:2]), 0.5 * state.ref_wh)
        m = self.s.gate_margin * float(np.max(half)) * 2 * (1 + 0.3 * min(gap - 1, 10)) + 8
        return np.array([c[0] - half[0] - m, c[1] - half[1] - m, c[0] + half[0] + m, c[1] + half[1] + m])

    def _has_depth(self, c: _Component) -> bool:
        """Whether at least ``MIN_DEPTH_SHARE`` of the blob's pixels have a depth reading (always true without
        depth). A blob of the object's colour with no depth at all is a hole in the depth image (on a
        table-coloured table, a bright or far one: its pixels cannot be shown to stand above the table), not
        the object, whose edges without depth belong to blobs that mostly have it."""
        v = c.view
        if v.valid is None:
            return True
        sub = v.mask[c.y:c.y + c.h, c.x:c.x + c.w]
        with_depth = cv2.countNonZero(cv2.bitwise_and(sub, v.valid[c.y:c.y + c.h, c.x:c.x + c.w]))
        return with_depth >= MIN_DEPTH_SHARE * c.area

    @staticmethod
    def _in_gate(c: _Component, gate: np.ndarray) -> bool:
        cx, cy = c.fcentre
        return gate[0] <= cx <= gate[2] and gate[1] <= cy <= gate[3]

    def _reacquire(self, comps: list[_Component], state: _State, i: int, first: bool = False) -> _Component | None:
        """The largest component (outside the gate) big enough and of the right size to be the object."""
        hb = self._hand_box(i)
        need = self.s.reacquire_fraction * state.ref_area if not first else 2 * self.s.min_area_px
        for c in comps:       # largest first
            if c.farea < need:
                break
            if not self._has_depth(c):
                continue
            if self.s.exclude_hands and _inside_fraction(c.fbox, hb) > 0.6:
                continue
            size, _ = self._metric_size(c)
            if self._size_ok(size):
                return c
        return None
