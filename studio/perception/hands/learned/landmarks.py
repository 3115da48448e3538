"""The rotated hand crop and MediaPipe's 21-landmark model (224x224 input) decoded to image pixels.

A crop is a :class:`HandRect`: a square in image pixels, rotated so that the wrist is at the bottom and
the fingers point up in the crop. From a palm detection (:func:`rect_from_palm`): the palm box's centre
shifted by half its height towards the fingers, side 2.6x the box's longer side, rotation from the wrist
keypoint to the middle-finger MCP. From the previous frame's landmarks (:func:`rect_from_landmarks`,
tracking): the extent of the stable landmarks (wrist, MCPs, the thumb's base joints, PIPs) in the hand's
rotated frame, shifted 0.1 of its height towards the fingers, side 2x the longer side. These are the
constants of MediaPipe's hand-tracking graph.

The model sees the crop as float RGB in [0, 1] (bilinear, borders replicated) and returns 21 landmarks
(x, y in crop pixels, z relative depth in the same scale), a hand-presence score, a handedness score and
21 metric landmarks (m, origin near the hand's centre, axes of the crop). Landmarks are projected back with
the crop's rotation and side. Handedness: the model answers for a mirrored (selfie) image; a scene camera
is not mirrored, so its "left" is a right hand (as in MediaPipe's documentation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["HandRect", "Landmarks", "rect_from_palm", "rect_from_landmarks", "rect_from_box", "crop",
           "decode_landmarks"]

_SIZE = 224
#: landmarks MediaPipe's tracker builds the next crop from (fingertips and distal joints move too fast)
_STABLE = np.array([0, 1, 2, 3, 5, 6, 9, 10, 13, 14, 17, 18])


@dataclass
class HandRect:
    """A rotated square crop: centre (cx, cy) and side (pixels), rotation (rad, clockwise in the image:
    the crop's up axis is the image's up axis turned by it)."""

    cx: float
    cy: float
    side: float
    rotation: float

    def corners(self) -> np.ndarray:
        """(4, 2) pixels: the crop's top-left, top-right, bottom-right, bottom-left corners."""
        c, s, h = math.cos(self.rotation), math.sin(self.rotation), self.side / 2
        local = np.array([[-h, -h], [h, -h], [h, h], [-h, h]])
        return np.stack([self.cx + c * local[:, 0] - s * local[:, 1],
                         self.cy + s * local[:, 0] + c * local[:, 1]], axis=1)


@dataclass
class Landmarks:
    """Decoded landmark model output: ``keypoints`` (21, 2) image pixels [u, v], ``z`` (21,) relative depth
    (pixels, smaller = nearer, wrist-relative), ``metric`` (21, 3) m in the hand's frame (crop axes rotated
    back to the image's), ``presence`` and ``handedness`` ("left" / "right") with its ``handedness_score``."""

    keypoints: np.ndarray
    z: np.ndarray
    metric: np.ndarray
    presence: float
    handedness: str
    handedness_score: float


def _normalize_angle(a: float) -> float:
    return a - 2 * math.pi * math.floor((a + math.pi) / (2 * math.pi))


def _rotation(p0: np.ndarray, p1: np.ndarray) -> float:
    """Crop rotation that puts ``p1`` straight above ``p0`` (MediaPipe: target angle 90 degrees)."""
    return _normalize_angle(math.pi / 2 - math.atan2(-(p1[1] - p0[1]), p1[0] - p0[0]))


def _transform(cx: float, cy: float, w: float, h: float, rotation: float, scale: float, shift_y: float) -> HandRect:
    """MediaPipe's RectTransformationCalculator in pixels: shift along the rotated y axis, square the long side, scale."""
    cx += -h * shift_y * math.sin(rotation)
    cy += h * shift_y * math.cos(rotation)
    return HandRect(cx, cy, max(w, h) * scale, rotation)


def rect_from_palm(box: np.ndarray, keypoints: np.ndarray) -> HandRect:
    """The landmark crop of a palm detection (box [x0, y0, x1, y1] and 7 keypoints, pixels)."""
    rot = _rotation(keypoints[0], keypoints[2])
    return _transform(0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]), box[2] - box[0], box[3] - box[1], rot,
                      scale=2.6, shift_y=-0.5)


def rect_from_landmarks(kp: np.ndarray) -> HandRect:
    """The next frame's crop from this frame's 21 landmarks (pixels), as MediaPipe's tracker makes it."""
    pts = kp[_STABLE]
    mid = 0.5 * (0.5 * (kp[5] + kp[13]) + kp[9])        # index/ring MCPs averaged, then with the middle MCP
    rot = _rotation(kp[0], mid)
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = 0.5 * (lo + hi)
    c, s = math.cos(-rot), math.sin(-rot)
    d = pts - centre
    proj = np.stack([d[:, 0] * c - d[:, 1] * s, d[:, 0] * s + d[:, 1] * c], axis=1)
    plo, phi = proj.min(axis=0), proj.max(axis=0)
    pc = 0.5 * (plo + phi)
    cr, sr = math.cos(rot), math.sin(rot)
    cx = pc[0] * cr - pc[1] * sr + centre[0]
    cy = pc[0] * sr + pc[1] * cr + centre[1]
    w, h = phi - plo
    return _transform(cx, cy, float(w), float(h), rot, scale=2.0, shift_y=-0.1)


def rect_from_box(box: np.ndarray, rotation: float = 0.0, scale: float = 1.25) -> HandRect:
    """A crop around a hand box from another detector (the built-in blob): centred, ``scale`` x its longer side."""
    return HandRect(0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3]),
                    scale * float(max(box[2] - box[0], box[3] - box[1])), rotation)


def crop(rgb: np.ndarray, rect: HandRect) -> np.ndarray:
    """The model input (224, 224, 3) float32 in [0, 1]: the rotated square ``rect`` of ``rgb``, bilinear,
    borders replicated (MediaPipe's ImageToTensorCalculator: crop corners onto output corners)."""
    src = rect.corners()[[0, 1, 3]].astype(np.float32)
    dst = np.array([[0, 0], [_SIZE, 0], [0, _SIZE]], np.float32)
    img = cv2.warpAffine(rgb, cv2.getAffineTransform(src, dst), (_SIZE, _SIZE), flags=cv2.INTER_LINEAR,
                         borderMode=cv2.BORDER_REPLICATE)
    return np.multiply(img, np.float32(1.0 / 255.0), dtype=np.float32)


def decode_landmarks(outputs: list[np.ndarray], rect: HandRect) -> Landmarks:
    """Landmarks in image pixels from the model's outputs (landmarks (1, 63), presence (1, 1), handedness
    (1, 1), metric landmarks (1, 63)) for the crop ``rect``."""
    raw = outputs[0].reshape(21, 3).astype(np.float64)
    x, y = raw[:, 0] / _SIZE - 0.5, raw[:, 1] / _SIZE - 0.5
    c, s = math.cos(rect.rotation), math.sin(rect.rotation)
    kp = np.stack([(c * x - s * y) * rect.side + rect.cx, (s * x + c * y) * rect.side + rect.cy], axis=1)
    m = outputs[3].reshape(21, 3).astype(np.float64)
    metric = np.stack([c * m[:, 0] - s * m[:, 1], s * m[:, 0] + c * m[:, 1], m[:, 2]], axis=1)
    p_left_mirrored = float(outputs[2].reshape(-1)[0])
    right = p_left_mirrored >= 0.5          # "Left" in a mirrored image = a right hand in a scene camera
    return Landmarks(keypoints=kp, z=raw[:, 2] / _SIZE * rect.side, metric=metric,
                     presence=float(outputs[1].reshape(-1)[0]), handedness="right" if right else "left",
                     handedness_score=p_left_mirrored if right else 1.0 - p_left_mirrored)
