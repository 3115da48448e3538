"""The manipulated object, per frame: from the bundle's text prompt, the object's own AprilTag, user
keyframes, or detections imported from another detector.

Frames and units
----------------
Boxes are ``[x0, y0, x1, y1]`` in full-resolution image pixels, ``x`` = column, ``y`` = row, the end
exclusive (a box around pixels 10..19 is ``[10, y0, 20, y1]``), as the synthetic ground truth's
``object_box`` (the *visible* extent of the object). 3D work happens in the camera's optical frame and
in the world (z up), metres, through ``studio.perception.geometry`` (the table plane).

Detectors (``ObjectSettings.detector``)
---------------------------------------
``"builtin"`` (default): the prompt is parsed (:func:`parse_prompt`): colour words give HSV ranges,
kind words give a size prior (largest extent, metres), part words ("handle", "lid") mark an object with
parts of another colour, ``tag N`` names the object's own AprilTag. Each frame is worked at half
resolution (``work_scale``):

1. Colour: an HSV histogram look-up (``cv2.calcBackProject``, 90 hue x 32 saturation x 32 value bins)
   gives each pixel's object probability. It starts as the prompt's HSV ranges; from the first confident
   detection (or the first user keyframe) it becomes **adaptive to the video**: a Bayes ratio
   ``N_obj(h, s) / (N_obj(h, s) + N_bg(h, s))`` of smoothed hue-saturation histograms of the object's
   pixels against the rest of the frame (for white / black / grey: saturation-value), capped by the
   prompt's ranges widened by a margin, so that it cannot drift to another colour.
2. Depth: the table plane is fitted once (``geometry.table_plane`` on three frames); every pixel's height
   above it is ``B + A(u, v) z``, turned into per-pixel raw-depth thresholds, so "on the table" and
   "too high" are two integer comparisons per pixel. Pixels on the table plane (< ``table_margin_m``)
   or above ``max_height_m`` are never object pixels; pixels without depth are judged on colour alone.
3. Clusters: connected components (outer contours) of colour AND above-table. The first detection is
   the component with the most colour evidence whose metric size (extent x median depth / focal
   length) fits the size prior, that stands above the table (most of its pixels with depth) and is not
   mostly inside a hand box. Without a colour word the above-table clusters are used (the one resting
   on the table, of the right size), and a colour model is learned from that cluster.
4. Tracking: later frames keep every component whose centre falls in a gate around the previous box
   (moved by its velocity, widened by ``gate_margin``); their union is the box, so when the hand hides
   part of the object the box is the *visible* part (the ground truth's convention). A component far
   from the gate re-acquires the object only when it is large enough (``reacquire_fraction`` of the
   object's usual area) and fits the size prior. The box edges are refined at full resolution in the
   box's neighbourhood.
5. Parts: for a prompt with a part word ("red box with a handle") pixels standing above the table,
   next to the coloured body, of low saturation and not skin-like (a cream or metal handle) are added
   to the object: the reported box is the whole object incl. lid and handle. ``report="part"``
   reports the part alone (the handle), falling back to the whole object when no part is found.
6. Own tag: when ``tag_id`` is set (or the prompt says "tag 10") and ``tags`` are given, a frame where
   that tag is seen anchors the box on the tag's quad (with its white margin), grown by the colour
   components around it (``source="tag"``).

Hands: the hand (skin) is kept out by the adaptive colour model (skin seen in the frame counts as
background), by refusing first detections mostly inside a ``hand_boxes`` box, and, for parts, by a
skin-colour test.

When the object is lost (fully hidden by the hand, out of view, or no component in the gate) the
frame gets a **'tracked' prediction with a lower score** rather than None: template matching
(``cv2.matchTemplate``, normalised cross-correlation) of the last confident appearance, drift-corrected
towards the next known box; where template matching fails too, the box is held (up to
``max_hold_frames``) or, between two known boxes less than ``max_gap_frames`` apart, interpolated
(``source="interpolated"``). Frames beyond those limits are None. Consumers wanting measured boxes only
keep ``source`` in ("color", "depth", "tag", "user", "imported").

``"tag"``: only frames where the object's tag is seen are detections (grown by colour/depth around the
tag); the others are filled by tracking/interpolation as above. ``"imported"``: boxes from a file (next
section); gaps filled the same way.

User keyframes
--------------
``keyframes`` ``{frame: [x0, y0, x1, y1]}`` (and ``initial_box`` on ``initial_frame``) are inputs: they
are returned unchanged on their frames (``source="user"``, score 1) whatever the detector says, they
teach the colour model (the first keyframe) and reset the tracking gate (each keyframe), and the frames
between them that the detector cannot measure are tracked forward from the keyframe and blended into
the next one (``"tracked"``), or interpolated.

Imported results (GroundingDINO, OWL-ViT, ... run elsewhere)
------------------------------------------------------------
JSON, either::

    {"frames": [{"frame": 0, "box": [x0, y0, x1, y1], "score": 0.83, "label": "green stuffed toy"},
                {"frame": 1, "box": null}, ...]}

(frames not listed have no detection; several entries for one frame: the highest score wins; "score"
defaults to 1, "label" is optional and ignored), or a bare list with one entry per frame, each a box
``[x0, y0, x1, y1]``, ``null``, or ``{"box": ..., "score": ...}``. NPZ: ``boxes`` float (N, 4) with a
row of NaN for "no detection", optional ``scores`` (N,). N = number of frames of the bundle. Boxes are
full-resolution pixels ``[x0, y0, x1, y1]`` (not normalised, not centre-size); they are clipped to the
image. Problems raise :class:`ObjectResultsError` naming the file, the problem and the fix.

Bad input never crashes the detector: no object found -> every frame None and a warning naming the
prompt; no colour word -> depth-only clustering with a warning; no depth -> colour only with a
warning; neither -> None everywhere unless keyframes are given.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from studio.errors import StudioError
from studio.perception.geometry import TablePlane, table_plane

__all__ = [
    "ObjectSettings", "ObjectDetection", "PromptQuery", "ObjectResultsError", "parse_prompt",
    "detect_objects", "load_object_results", "box_iou", "COLOURS", "KINDS",
]

SOURCES = ("color", "depth", "tag", "tracked", "imported", "user", "interpolated")
MEASURED_SOURCES = ("color", "depth", "tag", "imported", "user")


class ObjectResultsError(StudioError):
    """An imported detection file cannot be used; the message names the file, the problem and the fix."""


class ObjectSettings(BaseModel):
    """Parameters of :func:`detect_objects`. Pixels are full-resolution image pixels, lengths metres."""

    model_config = ConfigDict(extra="forbid")

    detector: Literal["builtin", "imported", "tag"] = Field(
        "builtin", description="builtin: prompt colour + depth clusters + tracking; tag: the object's own "
                               "AprilTag; imported: boxes from imported_path (GroundingDINO, OWL, ...)")
    imported_path: str | None = Field(None, description="JSON or NPZ of imported detections (detector='imported')")
    initial_box: list[float] | None = Field(
        None, min_length=4, max_length=4,
        description="[x0, y0, x1, y1] px of the object on initial_frame, given by the user, then tracked")
    initial_frame: int = Field(0, ge=0, description="frame of initial_box")
    tag_id: int | None = Field(None, ge=0, description="id of the AprilTag the object carries, if any")
    report: Literal["object", "part"] = Field(
        "object", description="object: the whole object incl. lid and handle (the ground truth's box); "
                              "part: the part the prompt names (e.g. the handle)")
    work_scale: int = Field(2, ge=1, le=4, description="the image is reduced by this factor for detection")
    min_probability: float = Field(0.5, ge=0.05, le=0.95, description="colour posterior above which a pixel is the object's")
    table_margin_m: float = Field(0.008, ge=0.0, le=0.05, description="pixels closer than this to the table plane are table, m")
    max_height_m: float = Field(0.6, ge=0.05, le=3.0, description="pixels higher than this above the table are not the object, m")
    gate_margin: float = Field(0.5, ge=0.05, le=3.0, description="tracking gate: previous box widened by this fraction of its size")
    reacquire_fraction: float = Field(0.35, ge=0.0, le=1.0,
                                      description="a component outside the gate re-acquires the object if this large "
                                                  "relative to the object's usual area")
    min_area_px: int = Field(40, ge=1, le=100000, description="smallest object component, full-resolution pixels")
    refine: bool = Field(True, description="refine box edges at full resolution")
    learn_colour: bool = Field(True, description="adapt the colour model to the video from the first confident detection")
    use_depth: bool = Field(True, description="use the depth images (table plane, above-table clusters)")
    exclude_hands: bool = Field(True, description="refuse first detections mostly inside hand_boxes")
    track_lost: bool = Field(True, description="fill frames without a detection by template tracking / interpolation")
    template_threshold: float = Field(0.55, ge=0.0, le=1.0, description="normalised correlation needed to keep tracking a template")
    max_hold_frames: int = Field(10, ge=0, le=10000, description="frames a lost object's box is held after tracking fails")
    max_gap_frames: int = Field(90, ge=0, le=100000, description="longest gap interpolated between two known boxes, frames")
    max_track_frames: int = Field(60, ge=0, le=100000, description="longest run of frames tracked by template matching")
    tracked_score: float = Field(0.3, ge=0.0, le=1.0, description="score of 'tracked' frames (times the match quality)")
    interpolated_score: float = Field(0.2, ge=0.0, le=1.0, description="score of 'interpolated' and held frames")
    keep_masks: bool = Field(False, description="return the object pixels' mask (working resolution) with each detection")


@dataclass
class ObjectDetection:
    """The object in one frame.

    box: (4,) float ``[x0, y0, x1, y1]`` full-resolution pixels, end exclusive (visible extent).
    score: confidence in [0, 1] (user keyframes 1; tracked and interpolated frames lower).
    source: "color", "depth", "tag", "tracked", "imported", "user" or "interpolated".
    mask: with ``keep_masks``, bool (H / work_scale, W / work_scale) object pixels at working resolution; else None.
    """

    box: np.ndarray
    score: float
    source: str
    mask: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        return {"box": [round(float(v), 2) for v in self.box], "score": round(float(self.score), 4),
                "source": self.source}


# --------------------------------------------------------------------------------------------------
# Prompt parsing
# --------------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ColourRange:
    """One colour as OpenCV HSV (H 0..180, S and V 0..255): hue centre +- half width (None = any hue)."""

    hue: float | None
    hue_half_width: float
    s_min: int
    s_max: int
    v_min: int
    v_max: int

    @property
    def chromatic(self) -> bool:
        return self.hue is not None


#: Colour words -> HSV ranges (OpenCV units). Synonyms map to the same range.
COLOURS: dict[str, ColourRange] = {
    "red": ColourRange(0, 8, 90, 255, 40, 255),
    "orange": ColourRange(15, 6, 100, 255, 70, 255),
    "yellow": ColourRange(28, 7, 80, 255, 70, 255),
    "green": ColourRange(60, 25, 50, 255, 30, 255),
    "cyan": ColourRange(90, 8, 60, 255, 40, 255),
    "blue": ColourRange(110, 20, 50, 255, 30, 255),
    "purple": ColourRange(140, 12, 40, 255, 30, 255),
    "pink": ColourRange(166, 12, 30, 190, 110, 255),
    "brown": ColourRange(13, 11, 60, 255, 20, 160),
    "white": ColourRange(None, 90, 0, 45, 165, 255),
    "black": ColourRange(None, 90, 0, 255, 0, 60),
    "grey": ColourRange(None, 90, 0, 45, 50, 205),
}
_COLOUR_SYNONYMS = {"gray": "grey", "violet": "purple", "magenta": "pink", "navy": "blue", "turquoise": "cyan",
                    "teal": "cyan", "gold": "yellow", "golden": "yellow", "silver": "grey", "crimson": "red",
                    "scarlet": "red", "lime": "green", "olive": "green", "beige": "white", "cream": "white"}


@dataclass(frozen=True)
class KindPrior:
    """Size prior of a kind of object: its largest extent in metres, and a rough shape."""

    size_min_m: float
    size_max_m: float
    shape: str   # "compact", "elongated", "flat", "any"


#: Kind words -> size/shape priors.
KINDS: dict[str, KindPrior] = {
    "toy": KindPrior(0.03, 0.45, "any"), "plush": KindPrior(0.03, 0.45, "any"),
    "teddy": KindPrior(0.03, 0.45, "any"), "doll": KindPrior(0.03, 0.45, "any"),
    "animal": KindPrior(0.03, 0.45, "any"),
    "box": KindPrior(0.05, 0.7, "compact"), "carton": KindPrior(0.05, 0.7, "compact"),
    "crate": KindPrior(0.1, 0.8, "compact"), "case": KindPrior(0.05, 0.6, "compact"),
    "cube": KindPrior(0.015, 0.15, "compact"), "block": KindPrior(0.015, 0.2, "compact"),
    "dice": KindPrior(0.01, 0.06, "compact"),
    "ball": KindPrior(0.02, 0.35, "compact"), "sphere": KindPrior(0.02, 0.35, "compact"),
    "apple": KindPrior(0.04, 0.12, "compact"), "fruit": KindPrior(0.02, 0.2, "compact"),
    "cup": KindPrior(0.04, 0.2, "compact"), "mug": KindPrior(0.05, 0.18, "compact"),
    "glass": KindPrior(0.04, 0.25, "compact"), "bowl": KindPrior(0.08, 0.4, "flat"),
    "plate": KindPrior(0.1, 0.4, "flat"),
    "bottle": KindPrior(0.05, 0.4, "elongated"), "can": KindPrior(0.05, 0.25, "elongated"),
    "jar": KindPrior(0.05, 0.3, "compact"),
    "tool": KindPrior(0.05, 0.5, "elongated"), "spoon": KindPrior(0.08, 0.35, "elongated"),
    "book": KindPrior(0.1, 0.45, "flat"), "sponge": KindPrior(0.05, 0.2, "compact"),
}
_KIND_SYNONYMS = {"toys": "toy", "boxes": "box", "cubes": "cube", "balls": "ball", "cups": "cup",
                  "bottles": "bottle", "stuffed": "toy", "soft": "toy", "plushie": "plush", "bear": "teddy"}
#: Parts of an object that may have another colour than its body.
PART_WORDS = {"handle", "lid", "knob", "cap", "grip", "strap"}
_STOP_WORDS = {"a", "an", "the", "with", "and", "of", "on", "in", "its", "small", "big", "large", "little",
               "tiny", "object", "thing", "light", "dark", "bright", "pale", "tagged", "carrying", "bearing", "that",
               "has", "is", "to", "for", "apriltag", "marker"}
_DEFAULT_SIZE = (0.01, 0.8)


@dataclass
class PromptQuery:
    """What a prompt asks for.

    colours: recognised colour words (canonical names); ranges: their :class:`ColourRange`.
    kinds: recognised kind words; size_range_m: (min, max) largest extent of the object, metres.
    shape: "compact", "elongated", "flat" or "any". parts: part words ("handle", "lid").
    tag_id: the object's AprilTag id when the prompt says "tag N". unknown: words not understood (ignored).
    """

    text: str
    colours: list[str] = field(default_factory=list)
    ranges: list[ColourRange] = field(default_factory=list)
    kinds: list[str] = field(default_factory=list)
    size_range_m: tuple[float, float] = _DEFAULT_SIZE
    shape: str = "any"
    parts: list[str] = field(default_factory=list)
    tag_id: int | None = None
    unknown: list[str] = field(default_factory=list)

    @property
    def has_colour(self) -> bool:
        return bool(self.ranges)

    @property
    def body_colours(self) -> list[ColourRange]:
        """Colours of the body: with "a red box with a white handle", the colour before the part word."""
        return self.ranges


def parse_prompt(prompt: str) -> PromptQuery:
    """Parse an object prompt such as "green stuffed toy", "red box with a handle", "blue cube, tag 10".

    Colour words become HSV ranges (:data:`COLOURS`), kind words size/shape priors (:data:`KINDS`; with
    several kinds the size range covers them all), part words (:data:`PART_WORDS`) are reported as
    parts; a colour word placed after a part word ("with a white handle") describes the part and not
    the body. "tag N" / "apriltag N" / "tag id N" give ``tag_id``. Unknown words are ignored and listed.
    """
    text = prompt if isinstance(prompt, str) else ""
    q = PromptQuery(text=text)
    words = re.findall(r"[a-z]+|\d+", text.lower())
    sizes: list[KindPrior] = []
    after_part_word = False
    seen_with = False
    k = 0
    while k < len(words):
        w = words[k]
        if w in ("tag", "apriltag", "marker", "id") and k + 1 < len(words):
            nxt = words[k + 1]
            if nxt == "id" and k + 2 < len(words) and words[k + 2].isdigit():
                q.tag_id = int(words[k + 2])
                k += 3
                continue
            if nxt.isdigit():
                q.tag_id = int(nxt)
                k += 2
                continue
        if w.isdigit():
            q.unknown.append(w)
            k += 1
            continue
        c = _COLOUR_SYNONYMS.get(w, w)
        if c in COLOURS:
            if not (seen_with and q.ranges):        # "red box with a white handle": white is the handle's
                if c not in q.colours:
                    q.colours.append(c)
                    q.ranges.append(COLOURS[c])
            k += 1
            continue
        if w == "with":
            seen_with = True
        kind = _KIND_SYNONYMS.get(w, w)
        if kind in KINDS and not after_part_word:
            if kind not in q.kinds:
                q.kinds.append(kind)
                sizes.append(KINDS[kind])
        elif w in PART_WORDS or (w.endswith("s") and w[:-1] in PART_WORDS):
            part = w if w in PART_WORDS else w[:-1]
            if part not in q.parts:
                q.parts.append(part)
            after_part_word = True
        elif w not in _STOP_WORDS and kind not in KINDS:
            q.unknown.append(w)
        k += 1
    if sizes:
        q.size_range_m = (min(s.size_min_m for s in sizes), max(s.size_max_m for s in sizes))
        shapes = {s.shape for s in sizes}
        q.shape = shapes.pop() if len(shapes) == 1 else "any"
    return q


# --------------------------------------------------------------------------------------------------
# Colour model: a (90, 32, 32) HSV look-up of object probability
# --------------------------------------------------------------------------------------------------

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
            p2 = cap.max(axis=2)
            ratio = (o2 + 1.0 * p2) / (o2 + b2 + 1.0)
            lut = ratio[:, :, None] * cap
            # very dark pixels carry no hue: keep them out unless the object itself is dark
            vmin = np.percentile(hsv[..., 2][obj_mask > 0], 2) - 16
            lut[:, :, _V_CENTRES < max(20.0, vmin)] = 0
        else:
            o2 = _smooth(ho.sum(0).T, False).T
            b2 = _smooth(hb.sum(0).T, False).T
            p2 = cap.max(axis=0)
            ratio = (o2 + 1.0 * p2) / (o2 + b2 + 1.0)
            lut = ratio[None, :, :] * cap
        self.lut = np.ascontiguousarray(lut.astype(np.float32))
        self.learned = True
        return True


# --------------------------------------------------------------------------------------------------
# Scene geometry: table plane -> per-pixel depth thresholds
# --------------------------------------------------------------------------------------------------

class _Geometry:
    """Per-pixel raw-depth thresholds for "on the table" and "too high", at full and working resolution."""

    def __init__(self, plane: TablePlane, K: np.ndarray, T_world_camera: np.ndarray, depth_scale: float,
                 width: int, height: int, scale: int, margin: float, max_height: float):
        self.plane = plane
        self.scale = scale
        self.K = np.asarray(K, float)
        self.depth_scale = depth_scale
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        n = plane.normal
        self.B = float(n @ t + plane.d)                       # camera height above the table, m
        self.nR = n @ R                                       # height = B + (nR . ray) z
        self.full = self._maps(width, height, 1, margin, max_height)
        self.work = self._maps(width, height, scale, margin, max_height)

    def _maps(self, width: int, height: int, step: int, margin: float, max_height: float):
        K = self.K
        u = np.arange(0, width, step, dtype=np.float64)
        v = np.arange(0, height, step, dtype=np.float64)
        x = (u - K[0, 2]) / K[0, 0]
        y = (v - K[1, 2]) / K[1, 1]
        A = self.nR[0] * x[None, :] + self.nR[1] * y[:, None] + self.nR[2]
        with np.errstate(divide="ignore", invalid="ignore"):
            z_table = np.where(A < -1e-6, (margin - self.B) / A, np.inf)
            z_high = np.where(A < -1e-6, (max_height - self.B) / A, -np.inf)
        lo = np.clip(np.floor(z_table / self.depth_scale), 0, 65535).astype(np.uint16)   # raw > lo: on table
        hi = np.clip(np.ceil(z_high / self.depth_scale), 0, 65535).astype(np.uint16)     # raw < hi: too high
        return lo, hi, A.astype(np.float32)

    def excluded(self, raw: np.ndarray, which: str = "work", roi: tuple[int, int, int, int] | None = None):
        """uint8 mask (255) of pixels that cannot be the object (on the table, too high) for raw depth."""
        lo, hi, _ = self.work if which == "work" else self.full
        if roi is not None:
            x0, y0, x1, y1 = roi
            lo, hi = lo[y0:y1, x0:x1], hi[y0:y1, x0:x1]
        valid = cv2.compare(raw, 0, cv2.CMP_GT)
        bad = cv2.bitwise_or(cv2.compare(raw, lo, cv2.CMP_GT), cv2.compare(raw, hi, cv2.CMP_LT))
        return cv2.bitwise_and(bad, valid), valid


# --------------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------------

def box_iou(a: Sequence[float] | None, b: Sequence[float] | None) -> float:
    """Intersection over union of two ``[x0, y0, x1, y1]`` boxes (0 when either is None)."""
    if a is None or b is None:
        return 0.0
    ix = max(0.0, min(a[2], b[2]) - max(a[0], b[0]))
    iy = max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    inter = ix * iy
    ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / ua) if ua > 0 else 0.0


def _clip_box(box: Sequence[float], w: int, h: int) -> np.ndarray | None:
    b = np.asarray(box, float).reshape(-1)
    if b.size != 4 or not np.all(np.isfinite(b)):
        return None
    b = np.array([np.clip(b[0], 0, w), np.clip(b[1], 0, h), np.clip(b[2], 0, w), np.clip(b[3], 0, h)])
    if b[2] - b[0] < 1 or b[3] - b[1] < 1:
        return None
    return b


def _inside_fraction(box: Sequence[float], other: Sequence[float] | None) -> float:
    """Fraction of ``box``'s area inside ``other``."""
    if other is None:
        return 0.0
    ix = max(0.0, min(box[2], other[2]) - max(box[0], other[0]))
    iy = max(0.0, min(box[3], other[3]) - max(box[1], other[1]))
    a = max(1e-9, (box[2] - box[0]) * (box[3] - box[1]))
    return ix * iy / a


def _tag_corners(tags_k: Any, tag_id: int) -> np.ndarray | None:
    """(4, 2) corners of tag ``tag_id`` in one frame's tags (dicts or TagDetection objects), or None."""
    if not tags_k:
        return None
    for t in tags_k:
        tid = t.get("id") if isinstance(t, dict) else getattr(t, "id", None)
        if tid is None or int(tid) != int(tag_id):
            continue
        c = t.get("corners") if isinstance(t, dict) else getattr(t, "corners", None)
        try:
            c = np.asarray(c, float).reshape(4, 2)
        except (TypeError, ValueError):
            return None
        if np.all(np.isfinite(c)):
            return c
    return None


@dataclass
class _Component:
    x: int
    y: int
    w: int
    h: int
    area: int
    contour: np.ndarray

    @property
    def box(self) -> tuple[int, int, int, int]:
        return self.x, self.y, self.x + self.w, self.y + self.h

    @property
    def centre(self) -> tuple[float, float]:
        return self.x + self.w / 2, self.y + self.h / 2


def _components(mask: np.ndarray, min_area: int) -> list[_Component]:
    """Outer contours of ``mask`` (uint8) with their pixel counts, largest first."""
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area:
            continue
        area = cv2.countNonZero(mask[y:y + h, x:x + w])
        if area >= min_area:
            out.append(_Component(x, y, w, h, area, c))
    out.sort(key=lambda c: -c.area)
    return out


_KERNEL3 = np.ones((3, 3), np.uint8)


# --------------------------------------------------------------------------------------------------
# The built-in detector
# --------------------------------------------------------------------------------------------------

@dataclass
class _State:
    box: np.ndarray | None = None          # last measured box, full-res
    frame: int = -1
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(4))
    ref_area: float = 0.0                  # object's usual pixel count, working resolution
    ref_wh: np.ndarray = field(default_factory=lambda: np.zeros(2))   # object's usual size, full-res px


class _Builtin:
    """Colour + depth clusters + gating, frame by frame (module docstring)."""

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
        self.Ws, self.Hs = (self.W + self.f - 1) // self.f, (self.H + self.f - 1) // self.f
        self.min_area = max(3, int(round(settings.min_area_px / self.f ** 2)))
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
        idx = sorted({0, n // 2, n - 1})
        depths = []
        for i in idx:
            raw = self.b.depth_raw(i)
            if raw is None:
                continue
            d = raw[::2, ::2].astype(np.float32) * np.float32(self.b.meta.depth_scale)
            d[raw[::2, ::2] == 0] = np.nan
            depths.append(d)
        K2 = np.asarray(self.b.meta.K, float).copy()
        K2[:2] /= 2.0     # intrinsics of the [::2, ::2] subsampled image (pixel centres at 2u)
        K2[0, 2] = self.b.meta.K[0, 2] / 2
        K2[1, 2] = self.b.meta.K[1, 2] / 2
        plane = None
        try:
            plane = table_plane(depths, K2, np.asarray(self.b.meta.T_world_camera, float), step=4)
        except Exception:   # noqa: BLE001 - degenerate depth; reported below
            plane = None
        if plane is None or plane.inlier_fraction < 0.1:
            self.warnings.append("no table plane found in the depth images: objects are found on colour alone")
            return None
        return _Geometry(plane, self.b.meta.K, np.asarray(self.b.meta.T_world_camera, float),
                         float(self.b.meta.depth_scale), self.W, self.H, self.f, self.s.table_margin_m,
                         self.s.max_height_m)

    # -- per-frame images -------------------------------------------------------------------------
    def _prepare(self, i: int):
        rgb = self.b.color(i)
        if self.f > 1:
            small = cv2.resize(rgb, (self.Ws, self.Hs), interpolation=cv2.INTER_AREA)
        else:
            small = rgb
        hsv = cv2.cvtColor(small, cv2.COLOR_RGB2HSV)
        excl = valid = raw = raw_s = None
        if self.geom is not None:
            raw = self.b.depth_raw(i)
            raw_s = raw[::self.f, ::self.f] if self.f > 1 else raw
            raw_s = np.ascontiguousarray(raw_s)
            excl, valid = self.geom.excluded(raw_s)
        return rgb, hsv, raw, raw_s, excl, valid

    def _colour_mask(self, hsv, excl):
        prob = self.colour.probability(hsv)
        m = cv2.compare(prob, int(255 * self.s.min_probability), cv2.CMP_GE)
        if excl is not None:
            m = cv2.bitwise_and(m, cv2.bitwise_not(excl))
        return m, prob

    def _depth_mask(self, excl, valid, i):
        m = cv2.bitwise_and(valid, cv2.bitwise_not(excl))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _KERNEL3)
        hb = self._hand_box(i)
        if hb is not None:      # without colour, the hand is only known by its box
            x0, y0, x1, y1 = (np.asarray(hb) / self.f).astype(int)
            m[max(0, y0):max(0, y1 + 1), max(0, x0):max(0, x1 + 1)] = 0
        return m

    def _hand_box(self, i: int):
        if self.hand_boxes is None or i >= len(self.hand_boxes):
            return None
        hb = self.hand_boxes[i]
        if hb is None:
            return None
        return _clip_box(hb, self.W, self.H)

    # -- geometry of a component ---------------------------------------------------------------
    def _metric_size(self, comp: _Component, raw_s, valid) -> tuple[float | None, float]:
        """(largest extent in m or None, fraction of the component's pixels with depth)."""
        if raw_s is None:
            return None, 0.0
        x0, y0, x1, y1 = comp.box
        patch = raw_s[y0:y1, x0:x1]
        vals = patch[patch > 0]
        frac = vals.size / max(1, comp.w * comp.h)
        if vals.size < 5:
            return None, frac
        z = float(np.median(vals)) * self.b.meta.depth_scale
        return max(comp.w, comp.h) * self.f * z / self.fx, frac

    def _size_ok(self, size: float | None) -> bool:
        if size is None:
            return True
        lo, hi = self.q.size_range_m
        return lo * 0.6 <= size <= hi * 1.4

    # -- bootstrap: the first confident detection ----------------------------------------------
    def _first_detection(self, i: int, prepared) -> tuple[np.ndarray, np.ndarray] | None:
        """(working-res uint8 object mask, full-res box) of a confident detection in frame ``i``."""
        rgb, hsv, raw, raw_s, excl, valid = prepared
        hb = self._hand_box(i)
        if self.depth_only:
            if excl is None:
                return None
            mask = self._depth_mask(excl, valid, i)
        else:
            mask, _ = self._colour_mask(hsv, excl)
        best, best_score = None, 0.0
        for c in _components(mask, max(self.min_area * 2, 8)):
            cb = np.array(c.box, float) * self.f
            if self.s.exclude_hands and _inside_fraction(cb, hb) > 0.6:
                continue
            size, frac = self._metric_size(c, raw_s, valid)
            if not self._size_ok(size):
                continue
            if self.depth_only:
                # resting on the table: its lowest pixels are near the table; not the forearm at the border
                touches = (c.x <= 0) + (c.y <= 0) + (c.x + c.w >= self.Ws) + (c.y + c.h >= self.Hs)
                if touches >= 1 or not self._rests_on_table(c, raw_s):
                    continue
                score = c.area / max(1.0, c.w * c.h) * c.area
            else:
                if excl is not None and frac < 0.3:
                    continue      # mostly without depth: a hole in the depth, not an object
                score = float(c.area)
            if score > best_score:
                best, best_score = c, score
        if best is None:
            return None
        m = np.zeros_like(mask)
        cv2.drawContours(m, [best.contour], -1, 255, thickness=cv2.FILLED)
        m = cv2.bitwise_and(m, mask)
        return m, np.array(best.box, float) * self.f

    def _rests_on_table(self, c: _Component, raw_s) -> bool:
        """True if the component's pixels come within 4 cm of the table plane."""
        g = self.geom
        x0, y0, x1, y1 = c.box
        patch = raw_s[y0:y1, x0:x1].astype(np.float32) * self.b.meta.depth_scale
        A = g.work[2][y0:y1, x0:x1]
        hgt = g.B + A * patch
        ok = patch > 0
        if not np.any(ok):
            return False
        return float(np.percentile(hgt[ok], 5)) < 0.04

    def _learn(self, hsv, obj_mask, box_full, excl) -> None:
        if not self.s.learn_colour:
            return
        x0, y0, x1, y1 = box_full / self.f
        w, h = x1 - x0, y1 - y0
        bg = np.full(obj_mask.shape, 255, np.uint8)
        bg[max(0, int(y0 - 0.3 * h)):int(y1 + 0.3 * h) + 1, max(0, int(x0 - 0.3 * w)):int(x1 + 0.3 * w) + 1] = 0
        table = None
        if excl is not None:
            table = cv2.bitwise_and(bg, excl)
            bg = cv2.bitwise_and(bg, cv2.bitwise_not(excl))
        old = self.colour.lut
        if not self.colour.learn(hsv, obj_mask, bg, table):
            return
        # the learned model must still find most of the object it learned from
        newm, _ = self._colour_mask(hsv, excl)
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

    def _keyframe_mask(self, hsv, box, excl, valid) -> np.ndarray:
        """Object pixels inside a user box: prompt colour if any, else above the table, else the box's core."""
        x0, y0, x1, y1 = (np.asarray(box) / self.f).astype(int)
        x1, y1 = max(x1, x0 + 1), max(y1, y0 + 1)
        inside = np.zeros((self.Hs, self.Ws), np.uint8)
        inside[y0:y1, x0:x1] = 255
        if self.q.has_colour:
            m = cv2.bitwise_and(cv2.compare(_lookup(_flat(self.colour.prior), hsv),
                                            128, cv2.CMP_GE), inside)
            if excl is not None:
                m = cv2.bitwise_and(m, cv2.bitwise_not(excl))
            if cv2.countNonZero(m) >= 0.1 * cv2.countNonZero(inside):
                return m
        if excl is not None:
            m = cv2.bitwise_and(cv2.bitwise_and(valid, cv2.bitwise_not(excl)), inside)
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
        self.learned_from_depth = False
        can_detect = self.q.has_colour or self.geom is not None or bool(self.keyframes)
        if self.tag_only and not self.tags:
            self.warnings.append("detector 'tag' needs the frames' tags: pass tags=... (studio.perception.tags)")
        # Bootstrap the colour model: the first keyframe, else the first confident detection.
        boot = None
        if can_detect and not self.tag_only:
            if self.keyframes:
                k0 = min(self.keyframes)
                prep = self._prepare(k0)
                m = self._keyframe_mask(prep[1], self.keyframes[k0], prep[4], prep[5])
                self._learn(prep[1], m, np.asarray(self.keyframes[k0], float), prep[4])
                boot = k0
            else:
                for i in list(range(0, min(n, 30), 3)) + list(range(30, n, 10)):
                    prep = self._prepare(i)
                    found = self._first_detection(i, prep)
                    if found is not None:
                        self._learn(prep[1], found[0], found[1], prep[4])
                        boot = i
                        break
            if boot is None and not self.tag_only:
                can_detect = False
        state = _State()
        self._template = None
        for i in range(n):
            det = None
            if i in self.keyframes:
                kb = np.asarray(self.keyframes[i], float)
                state.velocity[:] = 0
                state.box, state.frame = kb, i
                self._set_ref(i, kb, state)
                if on_frame is not None:
                    on_frame()
                continue
            if can_detect or self.tag_only:
                det = self._detect(i, state)
            out[i] = det
            if on_frame is not None:
                on_frame()
        return out

    def seed(self, i: int, box: np.ndarray) -> _State:
        """Learn the object's colour from a known box in frame ``i`` and start tracking from it."""
        prep = self._prepare(i)
        m = self._keyframe_mask(prep[1], box, prep[4], prep[5])
        self._learn(prep[1], m, np.asarray(box, float), prep[4])
        state = _State(box=np.asarray(box, float).copy(), frame=i)
        self._set_ref(i, state.box, state)
        return state

    def _set_ref(self, i, box, state):
        x0, y0, x1, y1 = box / self.f
        state.ref_area = max(state.ref_area, 0.5 * (x1 - x0) * (y1 - y0))
        state.ref_wh = box[2:] - box[:2]

    def _detect(self, i: int, state: _State) -> ObjectDetection | None:
        prep = self._prepare(i)
        rgb, hsv, raw, raw_s, excl, valid = prep
        if self.depth_only:
            if excl is None:
                return None
            mask = self._depth_mask(excl, valid, i)
            source = "depth"
        else:
            mask, _ = self._colour_mask(hsv, excl)
            source = "color"
        comps = _components(mask, 2)
        corners = _tag_corners(self.tags[i], self.tag_id) if (self.tags is not None and self.tag_id is not None
                                                              and i < len(self.tags)) else None
        chosen: list[_Component] = []
        tag_box = None
        if corners is not None:
            side = float(np.sqrt(abs(cv2.contourArea(corners.astype(np.float32)))))
            c0 = corners.mean(axis=0)
            printed = c0 + (corners - c0) * 1.25       # the white margin around the black square
            tag_box = np.array([printed[:, 0].min(), printed[:, 1].min(), printed[:, 0].max() + 1,
                                printed[:, 1].max() + 1])
            gate = tag_box + np.array([-1, -1, 1, 1]) * 1.0 * side
            chosen = [c for c in comps if self._in_gate(c, gate)]
            source = "tag"
        elif self.tag_only:
            return None
        elif state.box is not None:
            gate = self._gate(state, i)
            small = max(2, int(0.01 * state.ref_area))
            chosen = [c for c in comps if c.area >= small and self._in_gate(c, gate)]
            if sum(c.area for c in chosen) < self.min_area:
                chosen = []
            if not chosen:
                c = self._reacquire(comps, state, raw_s, valid, i)
                if c is not None:
                    chosen = [c]
        else:
            c = self._reacquire(comps, state, raw_s, valid, i, first=True)
            if c is not None:
                chosen = [c]
        if not chosen and tag_box is None:
            return None
        if chosen:
            x0 = min(c.x for c in chosen)
            y0 = min(c.y for c in chosen)
            x1 = max(c.x + c.w for c in chosen)
            y1 = max(c.y + c.h for c in chosen)
            coarse = np.array([x0, y0, x1, y1], float) * self.f
            area = sum(c.area for c in chosen)
        else:
            coarse, area = None, 0
        box = coarse
        if box is not None and self.s.refine and self.f > 1 and source != "depth":
            box = self._refine(rgb, raw, box)
        if self.q.parts and box is not None and source != "depth" and excl is not None:
            part = self._part(hsv, prep, box, mask)
            if part is not None:
                if self.s.report == "part":
                    box = part
                else:
                    box = np.array([min(box[0], part[0]), min(box[1], part[1]), max(box[2], part[2]),
                                    max(box[3], part[3])])
        if tag_box is not None:
            tb = np.clip(tag_box, 0, [self.W, self.H, self.W, self.H])
            box = tb if box is None else np.array([min(box[0], tb[0]), min(box[1], tb[1]),
                                                   max(box[2], tb[2]), max(box[3], tb[3])])
        box = _clip_box(box, self.W, self.H)
        if box is None:
            return None
        ref = state.ref_area if state.ref_area > 0 else float(area)
        score = 0.95 if source == "tag" else float(np.clip(0.45 + 0.5 * min(1.0, area / max(ref, 1.0)), 0, 0.95))
        if state.box is not None and i - state.frame <= 3:
            state.velocity = 0.5 * state.velocity + 0.5 * (box - state.box) / (i - state.frame)
        else:
            state.velocity = np.zeros(4)
        state.box, state.frame = box, i
        wh = box[2:] - box[:2]
        if area > 0:
            if state.ref_area == 0 or area >= 0.8 * state.ref_area:
                state.ref_wh = wh if not np.any(state.ref_wh) else 0.8 * state.ref_wh + 0.2 * wh
            state.ref_area = area if state.ref_area == 0 else 0.9 * state.ref_area + 0.1 * max(area, 0.5 * state.ref_area)
        msk = None
        if self.s.keep_masks:
            msk = np.zeros(mask.shape, bool)
            for c in chosen:
                sub = np.zeros_like(mask)
                cv2.drawContours(sub, [c.contour], -1, 255, thickness=cv2.FILLED)
                msk |= (sub > 0) & (mask > 0)
        return ObjectDetection(box=box, score=score, source=source, mask=msk)

    def _gate(self, state: _State, i: int) -> np.ndarray:
        """Where the object may be in frame ``i``: the last box moved by its velocity, at least the object's
        usual size around its centre (parts hidden by the hand), widened by ``gate_margin``."""
        gap = i - state.frame
        pred = state.box + state.velocity * min(gap, 5)
        c = 0.5 * (pred[:2] + pred[2:])
        half = np.maximum(0.5 * (pred[2:] - pred[:2]), 0.5 * state.ref_wh)
        m = self.s.gate_margin * float(np.max(half)) * 2 * (1 + 0.3 * min(gap - 1, 10)) + 8
        return np.array([c[0] - half[0] - m, c[1] - half[1] - m, c[0] + half[0] + m, c[1] + half[1] + m])

    def _in_gate(self, c: _Component, gate: np.ndarray) -> bool:
        cx, cy = c.centre[0] * self.f, c.centre[1] * self.f
        return gate[0] <= cx <= gate[2] and gate[1] <= cy <= gate[3]

    def _reacquire(self, comps, state, raw_s, valid, i, first: bool = False) -> _Component | None:
        hb = self._hand_box(i)
        need = self.s.reacquire_fraction * state.ref_area if not first else 2 * self.min_area
        for c in comps:       # largest first
            if c.area < need:
                break
            cb = np.array(c.box, float) * self.f
            if self.s.exclude_hands and _inside_fraction(cb, hb) > 0.6:
                continue
            size, _ = self._metric_size(c, raw_s, valid)
            if self._size_ok(size):
                return c
        return None

    def _refine(self, rgb, raw, box) -> np.ndarray:
        """Box edges at full resolution: the colour mask in the box's neighbourhood."""
        pad = self.f + 2
        x0, y0 = int(max(0, box[0] - pad)), int(max(0, box[1] - pad))
        x1, y1 = int(min(self.W, box[2] + pad)), int(min(self.H, box[3] + pad))
        if x1 - x0 < 3 or y1 - y0 < 3:
            return box
        hsv = cv2.cvtColor(np.ascontiguousarray(rgb[y0:y1, x0:x1]), cv2.COLOR_RGB2HSV)
        m = cv2.compare(self.colour.probability(hsv), int(255 * self.s.min_probability), cv2.CMP_GE)
        if raw is not None and self.geom is not None:
            excl, _ = self.geom.excluded(np.ascontiguousarray(raw[y0:y1, x0:x1]), "full", (x0, y0, x1, y1))
            m = cv2.bitwise_and(m, cv2.bitwise_not(excl))
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, _KERNEL3)
        comps = _components(m, max(4, self.s.min_area_px // 4))
        if not comps:
            return box
        bx0 = min(c.x for c in comps) + x0
        by0 = min(c.y for c in comps) + y0
        bx1 = max(c.x + c.w for c in comps) + x0
        by1 = max(c.y + c.h for c in comps) + y0
        new = np.array([bx0, by0, bx1, by1], float)
        # the refinement may only move edges by about one working pixel
        lim = self.f + 1.5
        return np.clip(new, box - lim, box + lim)

    def _part(self, hsv, prep, box, mask) -> np.ndarray | None:
        """A part of another colour (a cream or metal handle) standing above the table next to the body."""
        rgb, hsv, raw, raw_s, excl, valid = prep
        x0, y0, x1, y1 = box / self.f
        w, h = x1 - x0, y1 - y0
        gx0, gy0 = int(max(0, x0 - 0.2 * w)), int(max(0, y0 - 0.2 * h))
        gx1, gy1 = int(min(self.Ws, x1 + 0.2 * w + 1)), int(min(self.Hs, y1 + 0.2 * h + 1))
        sub_hsv = hsv[gy0:gy1, gx0:gx1]
        above = cv2.bitwise_and(valid[gy0:gy1, gx0:gx1], cv2.bitwise_not(excl[gy0:gy1, gx0:gx1]))
        low_sat = cv2.compare(sub_hsv[..., 1], 70, cv2.CMP_LT)
        bright = cv2.compare(sub_hsv[..., 2], 60, cv2.CMP_GT)
        skin = cv2.compare(_lookup(self.skin, sub_hsv), 128, cv2.CMP_GE)
        body = mask[gy0:gy1, gx0:gx1]
        cand = cv2.bitwise_and(cv2.bitwise_and(above, low_sat), cv2.bitwise_and(bright, cv2.bitwise_not(skin)))
        cand = cv2.bitwise_and(cand, cv2.bitwise_not(body))
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, _KERNEL3)
        comps = _components(cand, max(3, self.min_area // 2))
        if not comps:
            return None
        # the part touches the body: its neighbourhood (dilated) overlaps the body mask
        body_d = cv2.dilate(body, _KERNEL3, iterations=2)
        best = None
        for c in comps:
            if cv2.countNonZero(cv2.bitwise_and(body_d[c.y:c.y + c.h, c.x:c.x + c.w],
                                                cand[c.y:c.y + c.h, c.x:c.x + c.w])) >= 2:
                best = c
                break
        if best is None:
            return None
        return np.array([best.x + gx0, best.y + gy0, best.x + best.w + gx0, best.y + best.h + gy0], float) * self.f


# --------------------------------------------------------------------------------------------------
# Filling gaps: template tracking, drift blending, interpolation
# --------------------------------------------------------------------------------------------------

def _gray_small(bundle, i: int, f: int) -> np.ndarray:
    g = cv2.cvtColor(bundle.color(i), cv2.COLOR_RGB2GRAY)
    if f > 1:
        g = cv2.resize(g, (g.shape[1] // f, g.shape[0] // f), interpolation=cv2.INTER_AREA)
    return g


def _track_template(bundle, anchor_frame: int, anchor_box: np.ndarray, frames: list[int], f: int,
                    threshold: float) -> list[tuple[np.ndarray, float] | None]:
    """Follow the anchor's appearance through ``frames`` (consecutive) by normalised cross-correlation.

    Returns per frame (box, correlation) or None from the first frame where the match is below ``threshold``.
    """
    W, H = int(bundle.meta.width), int(bundle.meta.height)
    g0 = _gray_small(bundle, anchor_frame, f)
    bx = anchor_box / f
    x0, y0 = int(round(bx[0])), int(round(bx[1]))
    x1, y1 = int(round(bx[2])), int(round(bx[3]))
    x0, y0 = max(0, x0), max(0, y0)
    x1, y1 = min(g0.shape[1], x1), min(g0.shape[0], y1)
    out: list[tuple[np.ndarray, float] | None] = [None] * len(frames)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return out
    tpl = g0[y0:y1, x0:x1]
    tw, th = x1 - x0, y1 - y0
    pos = np.array([x0, y0], float)
    offset = anchor_box - np.array([x0, y0, x0, y0]) * f   # keeps the anchor's sub-pixel box
    for k, i in enumerate(frames):
        g = _gray_small(bundle, i, f)
        m = int(0.6 * max(tw, th)) + 6
        sx0, sy0 = int(max(0, pos[0] - m)), int(max(0, pos[1] - m))
        sx1, sy1 = int(min(g.shape[1], pos[0] + tw + m)), int(min(g.shape[0], pos[1] + th + m))
        if sx1 - sx0 < tw or sy1 - sy0 < th:
            break
        res = cv2.matchTemplate(g[sy0:sy1, sx0:sx1], tpl, cv2.TM_CCOEFF_NORMED)
        _, mx, _, loc = cv2.minMaxLoc(res)
        if not np.isfinite(mx) or mx < threshold:
            break
        pos = np.array([sx0 + loc[0], sy0 + loc[1]], float)
        box = np.array([pos[0], pos[1], pos[0], pos[1]]) * f + offset
        box = _clip_box(box, W, H)
        if box is None:
            break
        out[k] = (box, float(mx))
    return out


def _fill_gaps(bundle, dets: list[ObjectDetection | None], settings: ObjectSettings,
               tracker: "_Builtin | None" = None) -> None:
    """Fill runs of None after a known box (in place): colour tracking seeded from that box (when
    ``tracker`` is given), then template tracking drift-blended into the next known box, then
    interpolation towards it or holding the last box."""
    n = len(dets)
    f = settings.work_scale
    i = 0
    while i < n:
        if dets[i] is not None:
            i += 1
            continue
        start = i
        while i < n and dets[i] is None:
            i += 1
        end = i                                   # run is [start, end)
        prev = start - 1 if start > 0 else None
        nxt = end if end < n else None
        if prev is None:
            continue                              # nothing known before: leave None
        run = list(range(start, end))
        if tracker is not None and tracker.can_track:
            state = tracker.seed(prev, dets[prev].box)
            k = 0
            while k < len(run):
                d = tracker._detect(run[k], state)
                if d is None:
                    break
                dets[run[k]] = ObjectDetection(box=d.box, score=0.6 * d.score, source="tracked")
                k += 1
            if k == len(run):
                continue
            prev, run = run[k - 1] if k > 0 else prev, run[k:]
        a_box = dets[prev].box
        tracked: list[tuple[np.ndarray, float] | None] = [None] * len(run)
        if settings.max_track_frames > 0:
            m = min(len(run), settings.max_track_frames)
            tracked[:m] = _track_template(bundle, prev, a_box, run[:m], f, settings.template_threshold)
        n_tr = 0
        while n_tr < len(run) and tracked[n_tr] is not None:
            n_tr += 1
        # drift blend: track one frame further into the next known box when the whole run was tracked
        if nxt is not None and n_tr == len(run) and n_tr > 0:
            last = tracked[-1][0]
            drift = dets[nxt].box - last
            for k in range(n_tr):
                w = (k + 1) / (len(run) + 1)
                tracked[k] = (tracked[k][0] + w * drift, tracked[k][1])
        for k in range(n_tr):
            box = _clip_box(tracked[k][0], int(bundle.meta.width), int(bundle.meta.height))
            if box is not None:
                dets[run[k]] = ObjectDetection(box=box, score=settings.tracked_score * tracked[k][1], source="tracked")
        # the rest: interpolate towards the next known box, or hold
        rest = run[n_tr:]
        if not rest:
            continue
        base_frame = run[n_tr - 1] if n_tr > 0 and dets[run[n_tr - 1]] is not None else prev
        base = dets[base_frame].box
        if nxt is not None and (nxt - base_frame) <= settings.max_gap_frames:
            b_box = dets[nxt].box
            for k in rest:
                w = (k - base_frame) / (nxt - base_frame)
                dets[k] = ObjectDetection(box=(1 - w) * base + w * b_box, score=settings.interpolated_score,
                                          source="interpolated")
        else:
            for k in rest[:settings.max_hold_frames]:
                dets[k] = ObjectDetection(box=base.copy(), score=settings.interpolated_score * 0.5,
                                          source="interpolated")


# --------------------------------------------------------------------------------------------------
# Imported results
# --------------------------------------------------------------------------------------------------

_FORMAT_HINT = ('expected JSON {"frames": [{"frame": i, "box": [x0, y0, x1, y1] | null, "score": s}]}, a JSON list '
                'with one box or null per frame, or NPZ with boxes (N, 4) (NaN rows = none) and scores (N,)')


def _parse_box(v: Any, where: str, path: Path, width: int, height: int) -> np.ndarray | None:
    if v is None:
        return None
    try:
        b = np.asarray(v, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ObjectResultsError(f"{path}: {where}: box {v!r} is not 4 numbers [x0, y0, x1, y1]") from None
    if b.size != 4:
        raise ObjectResultsError(f"{path}: {where}: box has {b.size} numbers, expected 4 [x0, y0, x1, y1] pixels")
    if np.all(np.isnan(b)):
        return None
    if not np.all(np.isfinite(b)):
        raise ObjectResultsError(f"{path}: {where}: box {b.tolist()} holds NaN or infinity; use null for no detection")
    if b[2] <= b[0] or b[3] <= b[1]:
        raise ObjectResultsError(f"{path}: {where}: box {b.tolist()} has x1 <= x0 or y1 <= y0; boxes are "
                                 "[x0, y0, x1, y1] corners (convert centre/size boxes first)")
    if b[2] < 0 or b[3] < 0 or b[0] > width or b[1] > height:
        raise ObjectResultsError(f"{path}: {where}: box {b.tolist()} lies outside the {width}x{height} image; "
                                 "boxes are full-resolution pixels")
    return b


def _parse_score(v: Any, where: str, path: Path) -> float:
    if v is None:
        return 1.0
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ObjectResultsError(f"{path}: {where}: score {v!r} must be a number in [0, 1]")
    if not 0.0 <= v <= 1.0:
        raise ObjectResultsError(f"{path}: {where}: score {v} is outside [0, 1]; rescale the detector's scores")
    return float(v)


def load_object_results(path: str | Path, n_frames: int, width: int, height: int) -> list[ObjectDetection | None]:
    """Read imported per-frame detections (formats in the module docstring) for a bundle of ``n_frames``
    frames of ``width`` x ``height`` pixels. Returns one :class:`ObjectDetection` (source "imported")
    or None per frame.

    Raises:
        ObjectResultsError: missing or unreadable file, wrong structure, frame count or frame numbers,
            malformed boxes or scores; boxes that look normalised to [0, 1].
    """
    p = Path(path)
    if not p.is_file():
        raise ObjectResultsError(f"{p}: no such file; give the path of the detector's JSON or NPZ output")
    out: list[ObjectDetection | None] = [None] * n_frames
    scores_seen: list[float] = [-1.0] * n_frames
    boxes: list[tuple[int, np.ndarray, float]] = []
    if p.suffix.lower() == ".npz":
        try:
            with np.load(p, allow_pickle=False) as z:
                keys = list(z.keys())
                if "boxes" not in z:
                    raise ObjectResultsError(f"{p}: no 'boxes' array (found {', '.join(keys) or 'nothing'}); "
                                             f"{_FORMAT_HINT}")
                arr = np.asarray(z["boxes"], dtype=float)
                sc = np.asarray(z["scores"], dtype=float) if "scores" in z else np.ones(len(arr))
        except ObjectResultsError:
            raise
        except Exception as e:  # noqa: BLE001 - any unreadable archive
            raise ObjectResultsError(f"{p}: cannot be read as NPZ ({e}); save it with numpy.savez(path, boxes=..., "
                                     "scores=...)") from None
        if arr.ndim != 2 or arr.shape[1] != 4:
            raise ObjectResultsError(f"{p}: 'boxes' has shape {arr.shape}, expected ({n_frames}, 4)")
        if len(arr) != n_frames:
            raise ObjectResultsError(f"{p}: 'boxes' has {len(arr)} rows but the bundle has {n_frames} frames; "
                                     "give one row per frame (NaN rows for no detection)")
        if sc.shape != (len(arr),):
            raise ObjectResultsError(f"{p}: 'scores' has shape {sc.shape}, expected ({n_frames},)")
        for i in range(n_frames):
            b = _parse_box(arr[i], f"frame {i}", p, width, height)
            if b is not None:
                s = sc[i]
                boxes.append((i, b, _parse_score(1.0 if not np.isfinite(s) else float(s), f"frame {i}", p)))
    else:
        try:
            data = json.loads(p.read_text())
        except (OSError, UnicodeDecodeError, ValueError) as e:
            raise ObjectResultsError(f"{p}: not valid JSON ({e}); {_FORMAT_HINT}") from None
        if isinstance(data, dict):
            if "frames" not in data or not isinstance(data["frames"], list):
                raise ObjectResultsError(f"{p}: JSON object without a 'frames' list; {_FORMAT_HINT}")
            for k, e in enumerate(data["frames"]):
                where = f"frames[{k}]"
                if not isinstance(e, dict) or "frame" not in e:
                    raise ObjectResultsError(f"{p}: {where} must be an object with 'frame' and 'box'; {_FORMAT_HINT}")
                fi = e["frame"]
                if isinstance(fi, bool) or not isinstance(fi, (int, float)) or float(fi) != int(fi):
                    raise ObjectResultsError(f"{p}: {where}: 'frame' {fi!r} must be a whole frame number")
                fi = int(fi)
                if not 0 <= fi < n_frames:
                    raise ObjectResultsError(f"{p}: {where}: frame {fi} is outside 0..{n_frames - 1} of this bundle; "
                                             "were the detections made on another video?")
                b = _parse_box(e.get("box"), where, p, width, height)
                if b is not None:
                    boxes.append((fi, b, _parse_score(e.get("score"), where, p)))
        elif isinstance(data, list):
            if len(data) != n_frames:
                raise ObjectResultsError(f"{p}: the list has {len(data)} entries but the bundle has {n_frames} frames; "
                                         "give one entry (box or null) per frame, or use the {\"frames\": [...]} form")
            for i, e in enumerate(data):
                where = f"entry {i}"
                if isinstance(e, dict):
                    b = _parse_box(e.get("box"), where, p, width, height)
                    s = _parse_score(e.get("score"), where, p)
                else:
                    b, s = _parse_box(e, where, p, width, height), 1.0
                if b is not None:
                    boxes.append((i, b, s))
        else:
            raise ObjectResultsError(f"{p}: JSON must be an object or a list; {_FORMAT_HINT}")
    if boxes and max(float(np.max(b)) for _, b, _ in boxes) <= 1.5 and max(width, height) > 16:
        raise ObjectResultsError(f"{p}: every box lies within [0, 1.5]: they look normalised; multiply x by the "
                                 f"width ({width}) and y by the height ({height}) to get pixels")
    for i, b, s in boxes:
        b = _clip_box(b, width, height)
        if b is not None and s > scores_seen[i]:
            scores_seen[i] = s
            out[i] = ObjectDetection(box=b, score=s, source="imported")
    return out


# --------------------------------------------------------------------------------------------------
# The entry point
# --------------------------------------------------------------------------------------------------

def _per_frame(seq: Any, n: int, name: str, warnings: list[str]) -> list | None:
    if seq is None:
        return None
    try:
        seq = list(seq)
    except TypeError:
        warnings.append(f"{name} is not a per-frame list: ignored")
        return None
    if len(seq) != n:
        warnings.append(f"{name} has {len(seq)} entries for {n} frames: missing frames count as none")
        seq = (seq + [None] * n)[:n]
    return seq


def detect_objects(bundle, settings: ObjectSettings | None = None, hand_boxes: list | None = None,
                   keyframes: dict[int, list[float]] | None = None, tags: list | None = None,
                   on_frame: Callable[[], None] | None = None) -> tuple[list[ObjectDetection | None], list[str]]:
    """The object's box in every frame of ``bundle`` (a :class:`studio.io.Bundle`).

    Args:
        settings: :class:`ObjectSettings` (defaults when None).
        hand_boxes: per frame the hand's ``[x0, y0, x1, y1]`` px or None; keeps the hand from being taken
            for the object.
        keyframes: ``{frame: [x0, y0, x1, y1]}`` user boxes; returned unchanged on their frames
            (``source="user"``), they seed the colour model and tracking (module docstring).
        tags: per frame a list of tags (dicts with "id" and "corners" (4, 2) px, or ``TagDetection``);
            used when the object carries a tag (``settings.tag_id`` or "tag N" in the prompt).
        on_frame: called once per frame (progress).
    Returns:
        (one :class:`ObjectDetection` or None per frame, warnings). Input problems become warnings;
        only an unusable imported file raises :class:`ObjectResultsError`.
    """
    settings = settings or ObjectSettings()
    n = len(bundle)
    W, H = int(bundle.meta.width), int(bundle.meta.height)
    warnings: list[str] = []
    query = parse_prompt(bundle.meta.object_prompt)
    if query.unknown:
        warnings.append(f"object prompt {query.text!r}: words not understood and ignored: {', '.join(query.unknown)}")
    hand_boxes = _per_frame(hand_boxes, n, "hand_boxes", warnings)
    tags = _per_frame(tags, n, "tags", warnings)
    keys: dict[int, np.ndarray] = {}
    raw_keys: dict[int, Any] = dict(keyframes or {})
    if settings.initial_box is not None and settings.initial_frame not in raw_keys:
        raw_keys[settings.initial_frame] = settings.initial_box
    for k, v in sorted(raw_keys.items(), key=lambda kv: int(kv[0])):
        try:
            ki = int(k)
        except (TypeError, ValueError):
            warnings.append(f"keyframe {k!r} is not a frame number: ignored")
            continue
        if not 0 <= ki < n:
            warnings.append(f"keyframe {ki} is outside 0..{n - 1}: ignored")
            continue
        b = _clip_box(v, W, H) if v is not None else None
        if b is None:
            warnings.append(f"keyframe {ki}: box {v!r} is not [x0, y0, x1, y1] with x1 > x0, y1 > y0 inside the "
                            "image: ignored")
            continue
        keys[ki] = b
    tag_id = settings.tag_id if settings.tag_id is not None else query.tag_id

    dets: list[ObjectDetection | None]
    if settings.detector == "imported":
        if not settings.imported_path:
            raise ObjectResultsError("detector 'imported' needs imported_path: the JSON or NPZ file of detections")
        dets = load_object_results(settings.imported_path, n, W, H)
        if on_frame is not None:
            for _ in range(n):
                on_frame()
    else:
        if settings.detector == "tag" and tag_id is None:
            warnings.append("detector 'tag' needs the object's tag id: set tag_id or say 'tag N' in the prompt")
        if not query.has_colour:
            if bundle.has_depth and settings.use_depth:
                warnings.append(f"object prompt {query.text!r} names no colour: the object is found by depth-only "
                                "clustering (above the table, of the right size), then its colour is learned")
        if not (bundle.has_depth and settings.use_depth):
            warnings.append("the bundle has no depth: the object is found on colour alone (no table plane, "
                            "no size check)")
        if tags is not None and tag_id is not None and not any(_tag_corners(t, tag_id) is not None for t in tags):
            warnings.append(f"the object's tag {tag_id} is never seen in the tags given")
        runner = _Builtin(bundle, settings, query, hand_boxes, tags, keys, warnings,
                          tag_only=settings.detector == "tag")
        try:
            dets = runner.run(on_frame)
        except StudioError:
            raise
        except Exception as e:  # noqa: BLE001 - bad frames or degenerate input must not crash the pipeline
            warnings.append(f"object detection stopped: {type(e).__name__}: {e}")
            dets = [None] * n
    for k, b in keys.items():
        dets[k] = ObjectDetection(box=b.copy(), score=1.0, source="user")
    if not any(d is not None for d in dets):
        warnings.append(f"no object matching the prompt {query.text!r} was found in any frame; give a keyframe "
                        "box, a prompt with the object's colour, or import detections")
        return dets, warnings
    if settings.track_lost:
        try:
            tracker = None
            if settings.detector != "builtin":
                tw: list[str] = []
                tracker = _Builtin(bundle, settings, query, hand_boxes, tags, {}, tw)
                warnings.extend(w for w in tw if w not in warnings)
            _fill_gaps(bundle, dets, settings, tracker)
        except Exception as e:  # noqa: BLE001
            warnings.append(f"tracking through gaps stopped: {type(e).__name__}: {e}")
    for k, b in keys.items():       # user keyframes are never overwritten
        dets[k] = ObjectDetection(box=b.copy(), score=1.0, source="user")
    return dets, warnings
