"""The learned detector over a video: tracker + chooser -> one :class:`HandDetection` per frame.

``detector="learned"``: the models alone. ``detector="auto"`` (:func:`iter_auto`): with depth, the built-in
detector runs alongside in frame order; its box seeds the landmark crop where the models track no hand, and
where they still find none its own detection is used (``detector="builtin"`` on it; not a warning:
each detection says which detector made it, and ``fallback_frames`` counts them). Where both find the hand (boxes overlapping, IoU > ``_FUSE_IOU``) the detection is
``detector="fused"``: the keypoints and handedness of the models, the box and grasp point of the built-in
detector (the extent of the hand's skin pixels above the table, and its 3D point inside the palm): the
landmarks are joints, whose padded extent misses the skin around them, while the skin/depth blob alone
cannot tell a hand from a forearm or a skin-coloured object (the models can). Where both find a hand and
the boxes are apart: the built-in one when the models' hand is a resting one (still, see
:class:`~studio.perception.hands.learned.tracker.HandChooser`; the blob never is: static depth is not
foreground), the models' one when it moves and the blob lies on a resting hand they track (the one
passed over as not manipulating) or has itself not moved (a skin-coloured object waiting to be moved),
else the one continuing the previous frame's box (at a start: the built-in one, which depth supports).
Without depth: the models alone, boxes and keypoints, no 3D (one warning).
"""

from __future__ import annotations

from typing import Iterator, Sequence

import cv2
import numpy as np

from studio.perception.hands.detection import HandDetection, box_from_keypoints
from studio.perception.hands.learned.models import find_models
from studio.perception.hands.learned.tracker import STILL_PALMS, HandChooser, HandTracker, TrackedHand, _kp_box
from studio.perception.hands.settings import HandSettings

__all__ = ["LearnedRun", "iter_learned", "iter_auto"]

_FUSE_IOU = 0.3     # boxes of the two detectors overlapping this much are one hand


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


_DARK_P99 = 100     # frames whose 99th-percentile value (0..255) is below this are brightened for the models


def brighten(rgb: np.ndarray) -> tuple[np.ndarray, bool]:
    """An under-exposed frame scaled so that its 99th percentile reaches 200 (the models were trained on
    normally exposed images and miss a hand at a tenth of the light), and whether it was dark; other
    frames unchanged."""
    p99 = float(np.percentile(rgb[::8, ::8], 99))
    if p99 >= _DARK_P99:
        return rgb, False
    if p99 <= 2.0:            # black: nothing to bring out
        return rgb, True
    lut = np.clip(np.arange(256) * (200.0 / p99), 0, 255).astype(np.uint8)
    return cv2.LUT(rgb, lut), True


class LearnedRun:
    """The learned detector's state over one video (raises ModelFilesError when its models are missing)."""

    def __init__(self, bundle, st: HandSettings):
        self.b, self.st = bundle, st
        self.W, self.H = bundle.meta.width, bundle.meta.height
        self.tracker = HandTracker(find_models(variant=st.landmark_model), max_hands=st.max_hands, min_palm_score=st.min_palm_score,
                                   min_presence=st.min_presence, redetect_every=st.redetect_every)
        self.chooser = HandChooser(st.handedness)
        self.fallback_frames = 0
        self.fused_frames = 0
        self.disagree_frames = 0          # both found a hand, apart: the built-in one kept
        self.blob_on_other_frames = 0     # ... the built-in blob on a hand the chooser passed over: the models' kept
        self.blob_still_frames = 0        # ... the models' hand moving, the blob still: the models' kept
        self._blob_prev: np.ndarray | None = None     # the built-in box of the previous frame
        self._blob_start: np.ndarray | None = None    # its centre where that blob was first seen (px)
        self._blob_moved = 0.0
        self._prev_box: np.ndarray | None = None      # the box given for the previous frame
        self.dark_frames = 0
        self.warnings: list[str] = []
        self._last_frame: int | None = None

    def detect(self, i: int, seed: HandDetection | None = None) -> HandDetection | None:
        """The manipulating hand in frame ``i`` (frames in increasing order; a jump restarts tracking)."""
        rgb = self.frame(i)
        return self.complete(i, rgb, self.tracker.models_step(rgb), seed)

    def frame(self, i: int) -> np.ndarray:
        """Frame ``i`` as the models see it (brightened when dark); restarts tracking after a jump."""
        if self._last_frame is not None and i != self._last_frame + 1:
            self.tracker.reset()
            self._prev_box = self._blob_prev = self._blob_start = None
        self._last_frame = i
        rgb, dark = brighten(self.b.color(i))
        self.dark_frames += dark
        return rgb

    def complete(self, i: int, rgb: np.ndarray, hands: list[TrackedHand],
                 seed: HandDetection | None) -> HandDetection | None:
        """:meth:`detect` after the models' part (``hands`` of :meth:`HandTracker.models_step` on ``rgb``):
        the seed tried when they found none, the manipulating hand chosen, fused with ``seed``."""
        hands = self.tracker.finish_step(rgb, hands, [seed.box] if seed is not None else [])
        self._follow_blob(seed)
        pick = self.chooser.choose(i, hands)
        if pick is None:
            if seed is not None:
                self.fallback_frames += 1
            self._prev_box = None if seed is None else seed.box
            return seed
        det = self._detection(pick)
        if det is not None and seed is not None:
            if _iou(det.box, seed.box) > _FUSE_IOU:
                det.box, det.mask, det.grasp_point_camera = seed.box, seed.mask, seed.grasp_point_camera
                det.detector = "fused"
                self.fused_frames += 1
            else:
                det = self._disagree(det, pick, hands, seed)
        self._prev_box = None if det is None else det.box
        return det

    def _follow_blob(self, seed: HandDetection | None) -> None:
        """How far the built-in blob's box centre has moved (px) since the blob was first seen (a box that
        does not overlap the previous frame's starts a new blob)."""
        if seed is None:
            self._blob_prev = self._blob_start = None
            return
        c = (seed.box[:2] + seed.box[2:]) / 2
        if self._blob_prev is None or self._blob_start is None or _iou(seed.box, self._blob_prev) <= 0.0:
            self._blob_start, self._blob_moved = c, 0.0
        else:
            self._blob_moved = max(self._blob_moved, float(np.hypot(*(c - self._blob_start))))
        self._blob_prev = seed.box

    def _disagree(self, det: HandDetection, pick: TrackedHand, hands: list[TrackedHand],
                  seed: HandDetection) -> HandDetection:
        """Both detectors found a hand, boxes apart: which one is the manipulating hand. The built-in blob
        when the models' hand is a resting one (still: the blob is never static depth); the models' hand
        when it moves and the blob lies on a resting hand they track (the one the chooser passed over) or has
        itself stayed within half the models' palm length of where it was first seen (a skin-coloured
        object waiting to be moved); else the one continuing the previous frame's box, at a start the
        built-in one (depth supports it)."""
        others = [h for h in hands if h.id != pick.id]
        if pick.moving and any(h.still and _iou(seed.box, _kp_box(h.landmarks.keypoints)) > _FUSE_IOU
                               for h in others):
            self.blob_on_other_frames += 1
            return det
        if pick.moving and self._blob_moved < STILL_PALMS * max(pick.palm_px, 1.0):
            self.blob_still_frames += 1
            return det
        if pick.still or self._prev_box is None or _iou(seed.box, self._prev_box) > _iou(det.box, self._prev_box):
            self.disagree_frames += 1
            return seed
        return det

    def _detection(self, h: TrackedHand) -> HandDetection | None:
        kp = h.landmarks.keypoints
        box = box_from_keypoints(kp, self.W, self.H)
        if box is None:
            return None
        return HandDetection(box=box, score=float(np.clip(h.landmarks.presence, 0.0, 1.0)),
                             handedness=h.landmarks.handedness, keypoints=kp.copy(), detector="learned",
                             keypoints_metric=h.landmarks.metric)

    def finish_warnings(self, n_frames: int) -> list[str]:
        out = list(self.warnings)
        if self.dark_frames:
            out.append(f"hands: {self.dark_frames} of {n_frames} frames are very dark (99th percentile below "
                       f"{_DARK_P99} of 255); they were brightened for the hand models, but a hand may still be "
                       "missed there: add light or raise the camera's exposure")
        w = self.chooser.warning()
        if w:
            out.append(w)
        if self.blob_still_frames:
            out.append(f"hands: in {self.blob_still_frames} of {n_frames} frames the built-in skin/depth blob stayed "
                       "where it was first seen while the models' hand moved (a skin-coloured object?); the models' "
                       "hand was kept there")
        if self.blob_on_other_frames:
            out.append(f"hands: in {self.blob_on_other_frames} of {n_frames} frames the built-in skin/depth blob lay "
                       "on the hand passed over as not manipulating; the models' hand was kept there")
        return out


def _overlapped(run: LearnedRun, frames: Sequence[int], seeds) -> Iterator[HandDetection | None]:
    """One detection per frame of ``frames``; ``seeds`` yields the other detector's detection of each frame
    (None: the models alone). Frame after frame in this thread: running the models' part of the next frame
    in a thread beside the built-in detector (tried in session 6: the wall time per frame near the larger of
    the two on two cores) changed the keypoints when the worker process shares the built-in detector's
    frames (``tests/test_pipeline.py::test_fast_paths_give_the_same_extraction``, from the frame where the
    worker's share starts; cause not found yet), so it is off until that equivalence holds."""
    for i in frames:
        yield run.detect(i, next(seeds) if seeds is not None else None)


def iter_learned(run: LearnedRun, frames: Sequence[int], on_frame) -> Iterator[HandDetection | None]:
    """The learned detector alone over ``frames``, one detection per frame (a generator)."""
    for d in _overlapped(run, frames, None):
        if on_frame is not None:
            on_frame()
        yield d


def iter_auto(run: LearnedRun, frames: Sequence[int], builtin_iter) -> Iterator[HandDetection | None]:
    """Learned + built-in: ``builtin_iter`` yields the built-in detection of each of ``frames`` (it calls
    ``on_frame``); the learned hand is used when found, else the built-in one (and it seeds the crop)."""
    it = iter(builtin_iter)
    yield from _overlapped(run, frames, it)
    if next(it, None) is not None:
        raise ValueError("iter_auto: the built-in detector yielded more detections than frames")
