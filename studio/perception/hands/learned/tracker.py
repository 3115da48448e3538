"""Tracking hands through a video with the palm and landmark models (MediaPipe's hand-tracking scheme).

Per frame, each tracked hand's crop comes from its previous frame's landmarks
(:func:`~studio.perception.hands.learned.landmarks.rect_from_landmarks`); the landmark model runs on it and
the hand is lost when its presence score falls below ``min_presence``. The palm detector (the costly
part: a whole-frame pass) runs only when no hand is tracked, or every ``redetect_every`` frames while
fewer than ``max_hands`` are; a palm whose crop overlaps a tracked hand is that hand. When neither finds a
hand, boxes from another detector (the built-in depth/skin blob, in RGB-D) seed crops: the box's square
tried at four rotations (the hand's direction is unknown), the best presence kept; after a seeding that
found nothing, the next one waits ``seed_every`` frames (the other detector's box is used meanwhile).

When the models track some hands but not all that the other detector sees, a seed box that overlaps no
tracked hand is tried as well (while fewer than ``max_hands`` are tracked): the models may hold on to a
resting hand and never see the one that moves.

Which hand manipulates (:class:`HandChooser`): the one of the ``handedness`` setting when set; among those,
a hand that moves beats a still one (a track is still once tracked for a third of a second while its
wrist stays within half a palm length, wrist to middle-finger root, of where it was first seen: a hand
resting on the table jitters by a few per cent of that, a reaching hand travels several palm lengths), then the one chosen before while it stays
tracked, else the one whose wrist moved furthest from where it was first seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from studio.perception.hands.learned.landmarks import (HandRect, Landmarks, crop, decode_landmarks,
                                                       rect_from_box, rect_from_landmarks, rect_from_palm)
from studio.perception.hands.learned.models import HandModelFiles
from studio.perception.hands.learned.palm import PalmDetection, decode_palms, palm_input
from studio.perception.hands.learned.runtime import TfliteModel

__all__ = ["TrackedHand", "HandTracker", "HandChooser"]


@dataclass
class TrackedHand:
    """One hand in one frame: its track ``id`` (stable while tracked), the decoded ``landmarks``, the crop
    they came from, how it was found (``source``: "tracked", "palm" or "seed") and the wrist's travel (px)."""

    id: int
    landmarks: Landmarks
    rect: HandRect
    source: str
    travel_px: float = 0.0
    moved_px: float = 0.0            # the wrist's largest distance from where the track was first seen (px)
    age: int = 0                     # frames tracked before this one

    @property
    def palm_px(self) -> float:
        """Palm length in pixels: wrist (landmark 0) to the middle finger's root (landmark 9)."""
        kp = self.landmarks.keypoints
        return float(np.hypot(*(kp[9] - kp[0])))

    @property
    def still(self) -> bool:
        """Tracked for at least :data:`STILL_MIN_FRAMES` frames, and the wrist has stayed within
        :data:`STILL_PALMS` palm lengths of where the track was first seen (a new track is not judged yet)."""
        return self.age >= STILL_MIN_FRAMES and self.moved_px < STILL_PALMS * max(self.palm_px, 1.0)

    @property
    def moving(self) -> bool:
        """The wrist has gone :data:`STILL_PALMS` palm lengths or more from where the track was first seen
        (a new track is neither still nor moving)."""
        return self.moved_px >= STILL_PALMS * max(self.palm_px, 1.0)


STILL_PALMS = 0.5     # a track whose wrist stayed this many palm lengths from its first place is a resting hand
STILL_MIN_FRAMES = 10     # ... once tracked this long (1/3 s at 30 fps: a reaching hand moves a palm in less)


@dataclass
class _Track:
    id: int
    rect: HandRect
    last: Landmarks
    travel_px: float = 0.0
    start: np.ndarray | None = None       # the wrist's first pixel
    moved_px: float = 0.0
    age: int = 0


def _kp_box(kp: np.ndarray) -> np.ndarray:
    return np.array([kp[:, 0].min(), kp[:, 1].min(), kp[:, 0].max(), kp[:, 1].max()])


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return inter / union if union > 0 else 0.0


@dataclass
class TrackerStats:
    """Model calls made so far (for the benchmark's figures)."""

    palm_calls: int = 0
    landmark_calls: int = 0
    seed_calls: int = 0
    frames: int = 0


class HandTracker:
    """Hands frame after frame (call :meth:`step` in frame order). Pixels [u, v] of the given frames."""

    def __init__(self, files: HandModelFiles, max_hands: int = 2, min_palm_score: float = 0.5,
                 min_presence: float = 0.5, redetect_every: int = 10, seed_every: int = 5):
        self.palm_model = TfliteModel(files.palm)
        self.landmark_model = TfliteModel(files.landmarks)
        self.max_hands, self.min_palm_score = max_hands, min_palm_score
        self.min_presence, self.redetect_every = min_presence, redetect_every
        self.seed_every = seed_every          # after a failed seeding (4 landmark calls), frames before the next
        self._seed_wait = 0
        self.tracks: list[_Track] = []
        self.stats = TrackerStats()
        self._next_id = 0
        self._since_palm = 10 ** 9

    def reset(self) -> None:
        """Forget every track (a cut in the video: the next frame starts with the palm detector)."""
        self.tracks = []
        self._since_palm = 10 ** 9

    def landmarks(self, rgb: np.ndarray, rect: HandRect) -> Landmarks:
        """The landmark model on the crop ``rect`` of ``rgb``."""
        self.stats.landmark_calls += 1
        return decode_landmarks(self.landmark_model(crop(rgb, rect)[None]), rect)

    def palms(self, rgb: np.ndarray) -> list[PalmDetection]:
        """The palm detector on the whole frame, best first."""
        self.stats.palm_calls += 1
        x, M = palm_input(rgb)
        raw_boxes, raw_scores = self.palm_model(x[None])
        return decode_palms(raw_boxes, raw_scores, M, min_score=self.min_palm_score)

    def step(self, rgb: np.ndarray, seed_boxes: Sequence[np.ndarray] = ()) -> list[TrackedHand]:
        """The hands of the next frame ``rgb`` (H, W, 3) uint8; ``seed_boxes`` ([x0, y0, x1, y1] px) are tried
        only when the models find no hand. Equals :meth:`models_step` then :meth:`finish_step`."""
        return self.finish_step(rgb, self.models_step(rgb), seed_boxes)

    def models_step(self, rgb: np.ndarray) -> list[TrackedHand]:
        """The model part of :meth:`step` (tracked crops, the palm detector when due); the tracks are not
        updated until :meth:`finish_step`. Touches only the tracker, so it may run in another thread while
        the caller computes the seed boxes (the models release the GIL)."""
        self.stats.frames += 1
        self._since_palm += 1
        out: list[TrackedHand] = []
        for tr in self.tracks:
            lm = self.landmarks(rgb, tr.rect)
            if lm.presence >= self.min_presence:
                out.append(self._update(tr, lm, tr.rect, "tracked"))
        out = self._dedupe(out)
        if not out or (len(out) < self.max_hands and self._since_palm >= self.redetect_every):
            out = self._from_palms(rgb, out)
        return out

    def finish_step(self, rgb: np.ndarray, out: list[TrackedHand],
                    seed_boxes: Sequence[np.ndarray] = ()) -> list[TrackedHand]:
        """The rest of :meth:`step`: ``seed_boxes`` tried when ``out`` (of :meth:`models_step`) is empty; the
        next frame's crops made from the hands kept, which are returned."""
        self._seed_wait -= 1
        free = [b for b in seed_boxes if not any(_iou(np.asarray(b, float), _kp_box(h.landmarks.keypoints)) > 0.1
                                                 for h in out)]
        if free and len(out) < self.max_hands and self._seed_wait <= 0:
            found = self._from_seeds(rgb, free)
            if found:
                out = self._dedupe(out + found)
            else:                        # the models do not see this hand: try again only every seed_every frames
                self._seed_wait = self.seed_every
        starts = {tr.id: tr.start for tr in self.tracks}
        self.tracks = [_Track(h.id, rect_from_landmarks(h.landmarks.keypoints), h.landmarks, h.travel_px,
                              starts.get(h.id, h.landmarks.keypoints[0].copy()), h.moved_px, h.age + 1) for h in out]
        return out

    def _update(self, tr: _Track, lm: Landmarks, rect: HandRect, source: str) -> TrackedHand:
        tr.travel_px += float(np.hypot(*(lm.keypoints[0] - tr.last.keypoints[0])))
        if tr.start is not None:
            tr.moved_px = max(tr.moved_px, float(np.hypot(*(lm.keypoints[0] - tr.start))))
        return TrackedHand(tr.id, lm, rect, source, tr.travel_px, tr.moved_px, tr.age)

    def _new(self, lm: Landmarks, rect: HandRect, source: str) -> TrackedHand:
        self._next_id += 1
        return TrackedHand(self._next_id, lm, rect, source)

    def _dedupe(self, hands: list[TrackedHand]) -> list[TrackedHand]:
        """Two tracks that converged on one hand: the older (lower id) is kept."""
        kept: list[TrackedHand] = []
        for h in sorted(hands, key=lambda h: h.id):
            box = _kp_box(h.landmarks.keypoints)
            if all(_iou(box, _kp_box(k.landmarks.keypoints)) <= 0.5 for k in kept):
                kept.append(h)
        return kept

    def _from_palms(self, rgb: np.ndarray, out: list[TrackedHand]) -> list[TrackedHand]:
        self._since_palm = 0
        for p in self.palms(rgb):
            if len(out) >= self.max_hands:
                break
            rect = rect_from_palm(p.box, p.keypoints)
            c = np.array([rect.cx, rect.cy])
            if any(_inside(c, _kp_box(h.landmarks.keypoints)) or _iou(p.box, _kp_box(h.landmarks.keypoints)) > 0.3
                   for h in out):
                continue     # the palm of a hand already tracked
            lm = self.landmarks(rgb, rect)
            if lm.presence >= self.min_presence:
                out = self._dedupe(out + [self._new(lm, rect, "palm")])
        return out

    def _from_seeds(self, rgb: np.ndarray, boxes: Sequence[np.ndarray]) -> list[TrackedHand]:
        best: tuple[float, Landmarks, HandRect] | None = None
        for box in boxes:
            for rot in (0.0, math.pi / 2, -math.pi / 2, math.pi):
                rect = rect_from_box(np.asarray(box, float), rotation=rot)
                self.stats.seed_calls += 1
                lm = self.landmarks(rgb, rect)
                if lm.presence >= self.min_presence and (best is None or lm.presence > best[0]):
                    best = (lm.presence, lm, rect)
        return [] if best is None else [self._new(best[1], best[2], "seed")]


def _inside(p: np.ndarray, box: np.ndarray) -> bool:
    return bool(box[0] <= p[0] <= box[2] and box[1] <= p[1] <= box[3])


@dataclass
class HandChooser:
    """Picks the manipulating hand among a frame's hands (rule in the module docstring); counts frames with
    more than one hand and the frames where a moving hand was preferred to a still one (``still_passed``)."""

    handedness: str = "any"
    chosen: int | None = None
    multi_frames: int = 0
    first_multi: int | None = None
    still_passed: int = 0
    first_still_passed: int | None = None
    _seen: set = field(default_factory=set)

    def choose(self, frame: int, hands: list[TrackedHand]) -> TrackedHand | None:
        if not hands:
            return None
        if len(hands) > 1:
            self.multi_frames += 1
            self.first_multi = frame if self.first_multi is None else self.first_multi
        pool = hands
        if self.handedness in ("left", "right"):
            same = [h for h in hands if h.landmarks.handedness == self.handedness]
            pool = same or hands
        moving = [h for h in pool if not h.still]
        if moving and len(moving) < len(pool):
            self.still_passed += 1
            self.first_still_passed = frame if self.first_still_passed is None else self.first_still_passed
            pool = moving
        pick = next((h for h in pool if h.id == self.chosen), None)
        if pick is None:
            pick = max(pool, key=lambda h: (h.moved_px, h.landmarks.presence))
        self.chosen = pick.id
        return pick

    def warning(self) -> str | None:
        if not self.multi_frames:
            return None
        how = (f"the {self.handedness} hand" if self.handedness != "any" else
               "the one that moves, else the one tracked before")
        still = ("" if not self.still_passed else
                 f"; in {self.still_passed} of them (first at frame {self.first_still_passed}) a hand that stayed "
                 f"within {STILL_PALMS:g} palm lengths of where it was first seen was passed over as a resting hand")
        return (f"hands: {self.multi_frames} frames show more than one hand (first at frame {self.first_multi}); "
                f"{how} was kept{still}; set hands.handedness to 'left' or 'right' to choose, or fix boxes by hand")
