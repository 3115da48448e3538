"""Palm detection: MediaPipe's palm model (192x192 input) decoded here, as MediaPipe's graph does it.

The whole frame is letterboxed into the model's square input (the long side scaled to 192, the short side
centred and padded with zeros); the model gives, for each of 2016 SSD anchors, a score logit and 18
numbers: the palm box (centre x, centre y, width, height) and 7 palm keypoints (x, y), as offsets in input
pixels relative to the anchor. Decoding: score = sigmoid(clip(logit, +-100)), kept above
``min_score``; box and keypoints = offset / 192 (x anchor size 1, "fixed_anchor_size") + anchor centre;
weighted non-max suppression (IoU > 0.3 merges a box into the best one, averaging boxes and keypoints
weighted by score; the score is the best one's). All results are returned in image pixels ``[u, v]``.

Keypoint order (MediaPipe's): 0 wrist centre, 1 index-finger MCP, 2 middle-finger MCP, 3 ring-finger MCP,
4 little-finger MCP, 5 thumb CMC, 6 thumb MCP.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

__all__ = ["PalmDetection", "ssd_anchors", "palm_input", "decode_palms", "weighted_nms"]

_SIZE = 192


@dataclass
class PalmDetection:
    """One palm: ``box`` [x0, y0, x1, y1] and ``keypoints`` (7, 2) in image pixels, ``score`` in [0, 1]."""

    box: np.ndarray
    keypoints: np.ndarray
    score: float


@lru_cache(maxsize=1)
def ssd_anchors() -> np.ndarray:
    """(2016, 2) anchor centres (x, y), normalised to the 192x192 input, in the model's output order.

    MediaPipe's SsdAnchorsCalculator for this model: 4 layers, strides 8, 16, 16, 16, one aspect ratio
    plus the interpolated scale (2 anchors per layer and cell), offsets 0.5, fixed anchor size 1. Layers of
    equal stride share one feature map: 24x24 cells x 2 anchors, then 12x12 cells x 6 anchors."""
    out = []
    for stride, per_cell in ((8, 2), (16, 6)):
        n = int(np.ceil(_SIZE / stride))
        y, x = np.mgrid[0:n, 0:n]
        c = np.stack([(x.ravel() + 0.5) / n, (y.ravel() + 0.5) / n], axis=1)
        out.append(np.repeat(c, per_cell, axis=0))
    return np.concatenate(out).astype(np.float64)


def palm_input(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The model input (192, 192, 3) float32 in [0, 1] of an RGB frame, and the 2x3 affine image -> input.

    The frame is letterboxed (aspect kept, zero borders) with bilinear sampling, as MediaPipe's
    ImageToTensorCalculator does (pixel centres map to pixel centres, corner to corner)."""
    h, w = rgb.shape[:2]
    side = float(max(w, h))
    s = _SIZE / side
    M = np.array([[s, 0.0, (side - w) / 2 * s], [0.0, s, (side - h) / 2 * s]])
    img = cv2.warpAffine(rgb, M, (_SIZE, _SIZE), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(0, 0, 0))
    return np.multiply(img, np.float32(1.0 / 255.0), dtype=np.float32), M


def _iou(box: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """IoU of one box (4,) with boxes (N, 4), [x0, y0, x1, y1]."""
    ix = np.clip(np.minimum(box[2], boxes[:, 2]) - np.maximum(box[0], boxes[:, 0]), 0, None)
    iy = np.clip(np.minimum(box[3], boxes[:, 3]) - np.maximum(box[1], boxes[:, 1]), 0, None)
    inter = ix * iy
    area = (box[2] - box[0]) * (box[3] - box[1])
    areas = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    union = area + areas - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def weighted_nms(boxes: np.ndarray, keypoints: np.ndarray, scores: np.ndarray,
                 iou_threshold: float = 0.3) -> list[tuple[np.ndarray, np.ndarray, float]]:
    """MediaPipe's weighted NMS: from the best remaining box, every remaining box with IoU > ``iou_threshold``
    (itself included) is merged into a score-weighted mean box and keypoints; the best score is kept."""
    order = np.argsort(-scores, kind="stable")
    out = []
    while len(order):
        best = order[0]
        sim = _iou(boxes[best], boxes[order])
        merge, order = order[sim > iou_threshold], order[sim <= iou_threshold]
        if len(merge) == 0:          # a degenerate (zero-area) best box: keep it alone
            merge, order = np.array([best]), order[order != best]
        wts = scores[merge]
        tot = float(wts.sum())
        out.append(((boxes[merge] * wts[:, None]).sum(axis=0) / tot,
                    (keypoints[merge] * wts[:, None, None]).sum(axis=0) / tot, float(scores[best])))
    return out


def decode_palms(raw_boxes: np.ndarray, raw_scores: np.ndarray, M: np.ndarray,
                 min_score: float = 0.5, iou_threshold: float = 0.3) -> list[PalmDetection]:
    """Palms from the model's outputs ((1, 2016, 18) offsets, (1, 2016, 1) logits) and :func:`palm_input`'s
    affine ``M``, best first, in image pixels."""
    logits = np.clip(raw_scores.reshape(-1).astype(np.float64), -100.0, 100.0)
    scores = 1.0 / (1.0 + np.exp(-logits))
    keep = np.flatnonzero(scores >= min_score)
    if len(keep) == 0:
        return []
    raw = raw_boxes.reshape(-1, 18)[keep].astype(np.float64)
    a = ssd_anchors()[keep]
    c = raw[:, 0:2] / _SIZE + a            # box centre, normalised input coordinates
    wh = raw[:, 2:4] / _SIZE
    boxes = np.concatenate([c - wh / 2, c + wh / 2], axis=1) * _SIZE     # input pixels
    kps = (raw[:, 4:18].reshape(-1, 7, 2) / _SIZE + a[:, None, :]) * _SIZE
    s, tx, ty = M[0, 0], M[0, 2], M[1, 2]
    out = []
    for box, kp, score in weighted_nms(boxes, kps, scores[keep], iou_threshold):
        b = np.array([(box[0] - tx) / s, (box[1] - ty) / s, (box[2] - tx) / s, (box[3] - ty) / s])
        k = np.stack([(kp[:, 0] - tx) / s, (kp[:, 1] - ty) / s], axis=1)
        out.append(PalmDetection(box=b, keypoints=k, score=score))
    return out
