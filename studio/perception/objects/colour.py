"""The colour model of the built-in object detector: a (90, 32, 32) HSV look-up table of object probability,
seeded by the prompt's colour ranges and learned from the first confident detection against its background."""

from __future__ import annotations

from typing import Sequence

import cv2
import numpy as np

from studio.perception.objects.prompt import ColourRange

_HB, _SB, _VB = 90, 32, 16


_RANGES = [0, 180, 0, 256, 0, 256]


_H_CENTRES = np.arange(_HB) * (180 / _HB) + 90 / _HB


_S_CENTRES = np.arange(_SB) * (256 / _SB) + 128 / _SB


_V_CENTRES = np.arange(_VB) * (256 / _VB) + 128 / _VB


def _range_lut(ranges: Sequence[ColourRange], grow_h: float = 0.0, grow_sv: float = 0.0) -> np.ndarray:
    """1 inside any of ``ranges`` (widened by ``grow_h`` hue units and ``grow_sv`` S/V units), else 0."""
    lut = np.zeros((_HB, _SB, _VB), np.float32)
    for r in ranges:
        if r.hue is None:
            hm = np.ones(_HB, bool)
        else:
            dh = np.abs(_H_CENTRES - r.hue)
            dh = np.minimum(dh, 180 - dh)
            hm = dh <= r.hue_half_width + grow_h
        sm = (_S_CENTRES >= r.s_min - grow_sv) & (_S_CENTRES <= r.s_max + grow_sv)
        vm = (_V_CENTRES >= r.v_min - grow_sv) & (_V_CENTRES <= r.v_max + grow_sv)
        lut = np.maximum(lut, (hm[:, None, None] & sm[None, :, None] & vm[None, None, :]).astype(np.float32))
    return lut


def _lookup(flat: np.ndarray, hsv: np.ndarray) -> np.ndarray:
    """Per-pixel value of a flattened (90, 32, 16) uint8 HSV look-up table."""
    h, s, v = cv2.split(hsv)
    idx = (h.astype(np.uint16) >> 1) << 9
    idx |= (s >> 3).astype(np.uint16) << 4
    idx |= v >> 4
    return np.take(flat, idx)


def _flat(lut: np.ndarray) -> np.ndarray:
    return np.clip(lut * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(-1)


def _skin_lut() -> np.ndarray:
    """A generic skin look-up (hue 0..25 or 170..180, saturation 45..210, value 35..255)."""
    return _range_lut([ColourRange(6, 17, 45, 210, 35, 255)])


def _smooth(h: np.ndarray, circular_axis0: bool) -> np.ndarray:
    """Gaussian smoothing (sigma ~1 bin) of a 2D histogram; axis 0 wraps around for hue."""
    pad = 3
    if circular_axis0:
        hp = np.concatenate([h[-pad:], h, h[:pad]], axis=0)
    else:
        hp = np.pad(h, ((pad, pad), (0, 0)), mode="edge")
    out = cv2.GaussianBlur(hp.astype(np.float32), (5, 5), 1.0, borderType=cv2.BORDER_REPLICATE)
    return out[pad:-pad]


class _ColourModel:
    """Object probability per HSV bin; starts from the prompt's ranges, then learned from the video."""

    def __init__(self, ranges: Sequence[ColourRange]):
        self.ranges = list(ranges)
        self.chromatic = (not ranges) or any(r.chromatic for r in ranges)
        if ranges:
            self.prior = _range_lut(ranges)
            self.cap = _range_lut(ranges, grow_h=6, grow_sv=35)
        else:
            self.prior = np.ones((_HB, _SB, _VB), np.float32)
            self.cap = self.prior
        self.lut = self.prior.copy()
        self.learned = False

    @property
    def lut(self) -> np.ndarray:
        return self._lut

    @lut.setter
    def lut(self, value: np.ndarray) -> None:
        self._lut = value
        self._flat = np.clip(value * 255.0 + 0.5, 0, 255).astype(np.uint8).reshape(-1)

    def probability(self, hsv: np.ndarray) -> np.ndarray:
        """uint8 object probability x 255 for an HSV image (OpenCV ranges)."""
        return _lookup(self._flat, hsv)

    def learn(self, hsv: np.ndarray, obj_mask: np.ndarray, bg_mask: np.ndarray,
              bg_weight: np.ndarray | None = None) -> bool:
        """Adapt to the video: Bayes ratio of the object's against the background's histograms.

        ``obj_mask``/``bg_mask``: uint8 masks at ``hsv``'s size. ``bg_weight``: optional second
        background mask counted with weight 0.05 (the table, which depth excludes anyway). Returns False
        (model unchanged) when the object has too few pixels.
        """
        if cv2.countNonZero(obj_mask) < 12:
            return False
        ho = cv2.calcHist([hsv], [0, 1, 2], obj_mask, [_HB, _SB, _VB], _RANGES)
        hb = cv2.calcHist([hsv], [0, 1, 2], bg_mask, [_HB, _SB, _VB], _RANGES)
        if bg_weight is not None:
            hb = hb + 0.05 * cv2.calcHist([hsv], [0, 1, 2], bg_weight, [_HB, _SB, _VB], _RANGES)
        cap = self.cap
        if self.chromatic:
            o2, b2 = _smooth(ho.sum(2), True), _smooth(hb.sum(2), True)
            p2 = self.prior.max(axis=2) if self.ranges else np.zeros(cap.shape[:2], np.float32)
            ratio = (o2 + 1.0 * p2) / (o2 + b2 + 1.0)
            lut = ratio[:, :, None] * cap
            # very dark pixels carry no hue: keep them out unless the object itself is dark
            vmin = np.percentile(hsv[..., 2][obj_mask > 0], 2) - 16
            lut[:, :, _V_CENTRES < max(20.0, vmin)] = 0
        else:
            o2 = _smooth(ho.sum(0).T, False).T
            b2 = _smooth(hb.sum(0).T, False).T
            p2 = self.prior.max(axis=0) if self.ranges else np.zeros(cap.shape[1:], np.float32)
            ratio = (o2 + 1.0 * p2) / (o2 + b2 + 1.0)
            lut = ratio[None, :, :] * cap
        self.lut = np.ascontiguousarray(lut.astype(np.float32))
        self.learned = True
        return True
