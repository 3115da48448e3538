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
kind words give a size prior (largest extent, metres) and a shape, part words ("handle", "lid") name
parts, ``tag N`` names the object's own AprilTag.

1. Colour: a (90 hue x 32 saturation x 16 value) HSV look-up table gives each pixel's object
   probability. It starts as the prompt's HSV ranges; from the first confident detection (or the first
   user keyframe) it becomes **adaptive to the video**: a Bayes ratio ``N_obj / (N_obj + N_bg)`` of
   smoothed hue-saturation histograms of the object's pixels against the rest of the frame (for white /
   black / grey: saturation-value), capped by the prompt's ranges widened by a margin, so that it cannot
   drift to another colour. The skin of a hand visible in that frame counts as background.
2. Depth: the table plane is fitted once (``geometry.table_plane`` on three frames); a pixel's height
   above it is ``B + A(u, v) z``, turned into per-pixel raw-depth thresholds, so "on the table" and
   "too high" are two integer comparisons per pixel. Pixels closer to the plane than ``table_margin_m``
   or higher than ``max_height_m`` are not object pixels (pixels without depth are judged on colour);
   at box edges a smaller margin (``edge_table_margin_m``) keeps the object's bottom row, which touches
   the table.
3. Clusters: outer contours of colour AND above-table. The first detection (frames 0, 3, 6, ...) is the
   largest component whose metric size (extent x median depth / focal length) fits the size prior, that
   stands above the table (most of its pixels with depth) and is not mostly inside a hand box.
   Without a colour word the above-table pixels, cut along depth steps (``depth_step_m``), are
   clustered; the cluster resting on the table, away from the image border, filled and of the kind's
   shape and size wins; its colour is then learned and tracking goes on with colour.
4. Tracking, forwards from the first detection then backwards from it: only a gate around the
   previous box is analysed (moved by the box's velocity, at least the object's usual size around its
   centre, widened by ``gate_margin``), at full resolution when it holds at most ``roi_full_res_px``
   pixels, else at ``work_scale`` with the box edges refined at full resolution in strips along them.
   Every blob in the gate down to ``sliver_fraction`` of the object's usual area counts, and the box is
   their union: when the hand hides part of the object, the box is its *visible* extent (the ground
   truth's convention). When the gate is empty the whole frame is searched (at ``work_scale``) and a
   blob re-acquires the object only when it is large (``reacquire_fraction`` of the usual area) and of
   the right size. (A 3D-centroid gate was not needed: the 2D gate never jumped on the synthetic tasks.)
5. Parts: for "red box with a handle" the reported box is the whole box incl. lid and handle (the
   ground truth's object box): the coloured body's extent, which holds the handle in these views
   (adding low-saturation parts to it measured worse). ``report="part"`` reports the part alone: pixels
   standing above the table next to the body, of low saturation, not skin-coloured, not the body's
   colour (a cream or metal handle); the whole object when no such part is seen.
6. Own tag: when ``tag_id`` is set (or the prompt says "tag 10") and ``tags`` are given, a frame where
   that tag is seen anchors the box on the tag's quad (with its white margin), grown by the colour
   blobs around it (``source="tag"``).

Hands: skin is kept out by the adaptive colour model, by refusing first detections and re-acquisitions
mostly inside a ``hand_boxes`` box, by cutting hand boxes out of depth-only clusters, and for parts by a
skin-colour test.

When the object is lost (fully hidden, out of view, no blob in the gate) the frame gets a **'tracked'
prediction with a lower score**, not None: template matching (``cv2.matchTemplate``, normalised
cross-correlation) of the last measured appearance, drift-blended into the next known box; where the
template no longer matches, the box is interpolated towards the next known box (``"interpolated"``, at
most ``max_gap_frames`` apart) or held for ``max_hold_frames``; frames beyond are None. Consumers wanting
measured boxes only keep ``source`` in ("color", "depth", "tag", "user", "imported").

``"tag"``: only frames where the object's tag is seen are detections (grown by the colour blobs around
the tag); the others are filled from them as for ``"imported"``: boxes from a file (next section), whose
gaps are filled by a colour tracker seeded from the known box before the gap (its colour learned from
that box; ``"tracked"``), forwards, and backwards before the first known box, then as above.

User keyframes
--------------
``keyframes`` ``{frame: [x0, y0, x1, y1]}`` (and ``initial_box`` on ``initial_frame``) are inputs: they
are returned unchanged on their frames (``source="user"``, score 1) whatever the detector says, they
teach the colour model (the first keyframe: its pixels of the prompt's colour, else above the table,
else the box's core) and reset the tracking gate (each keyframe): the built-in detector tracks from each
keyframe forwards (and backwards from the first). Frames the detector cannot measure are tracked from
the keyframe and blended into the next one (``"tracked"``), or interpolated. With
``detector="imported"`` and an empty file, keyframes alone are tracked through the video.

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
    include_parts: bool = Field(True, description="for a prompt with a part word, add the parts of another colour "
                                                    "(a cream handle) found next to the body to the object's box")
    work_scale: int = Field(2, ge=1, le=4, description="the image is reduced by this factor for detection")
    min_probability: float = Field(0.5, ge=0.05, le=0.95, description="colour posterior above which a pixel is the object's")
    table_margin_m: float = Field(0.008, ge=0.0, le=0.05, description="pixels closer than this to the table plane are table, m")
    edge_table_margin_m: float = Field(0.0, ge=0.0, le=0.05,
                                       description="the table margin when refining box edges at full resolution "
                                                   "(small: an object's bottom edge touches the table), m")
    depth_step_m: float = Field(0.012, ge=0.002, le=0.5,
                                description="depth clusters are cut where neighbouring depths differ by more, m")
    roi_full_res_px: int = Field(40000, ge=0, le=10_000_000,
                                 description="while tracking, a gate of up to this many pixels is analysed at full "
                                             "resolution (else at work_scale)")
    max_height_m: float = Field(0.6, ge=0.05, le=3.0, description="pixels higher than this above the table are not the object, m")
    gate_margin: float = Field(0.3, ge=0.05, le=3.0, description="tracking gate: previous box widened by this fraction of its size")
    reacquire_fraction: float = Field(0.35, ge=0.0, le=1.0,
                                      description="a component outside the gate re-acquires the object if this large "
                                                  "relative to the object's usual area")
    sliver_fraction: float = Field(0.002, ge=0.0, le=0.5,
                                   description="inside the gate, blobs down to this fraction of the object's usual "
                                               "area count (visible slivers of a partly hidden object)")
    min_area_px: int = Field(40, ge=1, le=100000, description="smallest object component, full-resolution pixels")
    refine: bool = Field(True, description="refine box edges at full resolution")
    learn_colour: bool = Field(True, description="adapt the colour model to the video from the first confident detection")
    use_depth: bool = Field(True, description="use the depth images (table plane, above-table clusters)")
    exclude_hands: bool = Field(True, description="refuse first detections mostly inside hand_boxes")
    track_lost: bool = Field(True, description="fill frames without a detection by template tracking / interpolation")
    track_colour_in_gaps: bool = Field(True, description="follow the object through gaps with the colour tracker "
                                                         "seeded from the known box before template matching")
    template_threshold: float = Field(0.55, ge=0.0, le=1.0, description="normalised correlation needed to keep tracking a template")
    max_hold_frames: int = Field(10, ge=0, le=10000, description="frames a lost object's box is held after tracking fails")
    max_gap_frames: int = Field(90, ge=0, le=100000, description="longest gap interpolated between two known boxes, frames")
    max_track_frames: int = Field(60, ge=0, le=100000, description="longest run of frames tracked by template matching")
    tracked_score: float = Field(0.3, ge=0.0, le=1.0, description="score of 'tracked' frames (times the match quality)")
    interpolated_score: float = Field(0.2, ge=0.0, le=1.0, description="score of 'interpolated' and held frames")
    keep_masks: bool = Field(False, description="return the object pixels' mask over the box with each detection")


@dataclass
class ObjectDetection:
    """The object in one frame.

    box: (4,) float ``[x0, y0, x1, y1]`` full-resolution pixels, end exclusive (visible extent).
    score: confidence in [0, 1] (user keyframes 1; tracked and interpolated frames lower).
    source: "color", "depth", "tag", "tracked", "imported", "user" or "interpolated".
    mask: with ``keep_masks``, a full-resolution bool array over the box (row r, column c is pixel
        ``(floor(x0) + c, floor(y0) + r)``) marking the object's pixels; else None.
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


# --------------------------------------------------------------------------------------------------
# Scene geometry: table plane -> per-pixel depth thresholds
# --------------------------------------------------------------------------------------------------

class _Geometry:
    """Per-pixel raw-depth thresholds for "on the table" and "too high" (see the module docstring).

    ``height = B + A(u, v) z``; the maps are computed on demand for each sampling step (1 = full
    resolution) and table margin, over the whole image, and cropped per region.
    """

    def __init__(self, plane: TablePlane, K: np.ndarray, T_world_camera: np.ndarray, depth_scale: float,
                 width: int, height: int, max_height: float):
        self.plane = plane
        self.K = np.asarray(K, float)
        self.depth_scale = depth_scale
        self.width, self.height = width, height
        self.max_height = max_height
        R, t = T_world_camera[:3, :3], T_world_camera[:3, 3]
        n = plane.normal
        self.B = float(n @ t + plane.d)                       # camera height above the table, m
        self.nR = n @ R                                       # height = B + (nR . ray) z
        self._cache: dict[tuple[int, float], tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def maps(self, step: int, margin: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, A) on the grid u = 0, step, 2 step, ...: raw > lo is on the table (or below), raw < hi
        too high; A the height coefficient."""
        key = (step, round(margin, 6))
        if key not in self._cache:
            K = self.K
            u = np.arange(0, self.width, step, dtype=np.float64)
            v = np.arange(0, self.height, step, dtype=np.float64)
            x = (u - K[0, 2]) / K[0, 0]
            y = (v - K[1, 2]) / K[1, 1]
            A = self.nR[0] * x[None, :] + self.nR[1] * y[:, None] + self.nR[2]
            with np.errstate(divide="ignore", invalid="ignore"):
                z_table = np.where(A < -1e-6, (margin - self.B) / A, np.inf)
                z_high = np.where(A < -1e-6, (self.max_height - self.B) / A, -np.inf)
            lo = np.clip(np.floor(z_table / self.depth_scale), 0, 65535).astype(np.uint16)
            hi = np.clip(np.ceil(z_high / self.depth_scale), 0, 65535).astype(np.uint16)
            self._cache[key] = (lo, hi, A.astype(np.float32))
        return self._cache[key]

    def excluded(self, raw: np.ndarray, step: int, margin: float, r0: int, c0: int):
        """(excluded, valid) uint8 masks (255) for a raw-depth patch sampled every ``step`` pixels whose
        first sample is grid cell (r0, c0): excluded = on the table plane or too high."""
        lo, hi, _ = self.maps(step, margin)
        h, w = raw.shape
        lo, hi = lo[r0:r0 + h, c0:c0 + w], hi[r0:r0 + h, c0:c0 + w]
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
    """``box`` clipped to a w x h image as a float (4,) array, or None if malformed or empty."""
    try:
        b = np.asarray(box, float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if b.size != 4 or not np.all(np.isfinite(b)):
        return None
    b = np.array([np.clip(b[0], 0, w), np.clip(b[1], 0, h), np.clip(b[2], 0, w), np.clip(b[3], 0, h)])
    if b[2] - b[0] < 1 or b[3] - b[1] < 1:
        return None
    return b


def _union(boxes: Sequence[np.ndarray]) -> np.ndarray:
    a = np.asarray(boxes, float).reshape(-1, 4)
    return np.array([a[:, 0].min(), a[:, 1].min(), a[:, 2].max(), a[:, 3].max()])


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
        try:
            if tid is None or int(tid) != int(tag_id):
                continue
        except (TypeError, ValueError):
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
class _View:
    """One frame analysed over a region: ``roi`` (x0, y0, x1, y1) full-res pixels, sampled every ``s``
    pixels (colour averaged over s x s blocks, depth the block's first pixel)."""

    roi: tuple[int, int, int, int]
    s: int
    hsv: np.ndarray
    raw: np.ndarray | None = None
    excl: np.ndarray | None = None
    valid: np.ndarray | None = None
    mask: np.ndarray | None = None

    def to_full(self, x0: float, y0: float, x1: float, y1: float) -> np.ndarray:
        s, (ox, oy) = self.s, self.roi[:2]
        return np.array([ox + s * x0, oy + s * y0, ox + s * x1, oy + s * y1], float)

    def to_local(self, box: np.ndarray) -> tuple[int, int, int, int]:
        s, (ox, oy) = self.s, self.roi[:2]
        h, w = self.hsv.shape[:2]
        x0 = int(np.clip(np.floor((box[0] - ox) / s), 0, w))
        y0 = int(np.clip(np.floor((box[1] - oy) / s), 0, h))
        x1 = int(np.clip(np.ceil((box[2] - ox) / s), x0, w))
        y1 = int(np.clip(np.ceil((box[3] - oy) / s), y0, h))
        return x0, y0, x1, y1


@dataclass
class _Component:
    """A connected blob of a view's mask: local box and pixel count, and the view it lives in."""

    x: int
    y: int
    w: int
    h: int
    area: int
    contour: np.ndarray
    view: _View

    @property
    def box(self) -> tuple[int, int, int, int]:
        return self.x, self.y, self.x + self.w, self.y + self.h

    @property
    def fbox(self) -> np.ndarray:
        return self.view.to_full(*self.box)

    @property
    def farea(self) -> float:
        return float(self.area * self.view.s ** 2)

    @property
    def fcentre(self) -> tuple[float, float]:
        b = self.fbox
        return 0.5 * (b[0] + b[2]), 0.5 * (b[1] + b[3])


def _components(view: _View, min_area: int, mask: np.ndarray | None = None) -> list[_Component]:
    """Outer contours of the view's mask (uint8) with their pixel counts, largest first."""
    mask = view.mask if mask is None else mask
    contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    out = []
    for c in contours:
        x, y, w, h = cv2.boundingRect(c)
        if w * h < min_area:
            continue
        area = cv2.countNonZero(mask[y:y + h, x:x + w]) if w * h > 1 else 1
        if area >= min_area:
            out.append(_Component(x, y, w, h, area, c, view))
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
    ref_area: float = 0.0                  # object's usual pixel count, full resolution
    ref_wh: np.ndarray = field(default_factory=lambda: np.zeros(2))   # object's usual size, full-res px


class _Builtin:
    """Colour + depth clusters + gating, frame by frame (module docstring).

    While tracking, only the gate around the object is analysed, at full resolution when it is small
    (``roi_full_res_px``) and at ``work_scale`` otherwise; the whole frame (at ``work_scale``) only to
    find the object first, and to re-acquire it when the gate holds nothing.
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
                chosen = [c for c in _components(v, small) if self._in_gate(c, gate)]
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

    def _gate(self, state: _State, i: int) -> np.ndarray:
        """Where the object may be in frame ``i``: the last box moved by its velocity, at least the object's
        usual size around its centre (parts hidden by the hand), widened by ``gate_margin``."""
        gap = max(1, abs(i - state.frame))     # frames since the last box, in the direction of tracking
        pred = state.box + state.velocity * min(gap, 5)
        c = 0.5 * (pred[:2] + pred[2:])
        half = np.maximum(0.5 * (pred[2:] - pred[:2]), 0.5 * state.ref_wh)
        m = self.s.gate_margin * float(np.max(half)) * 2 * (1 + 0.3 * min(gap - 1, 10)) + 8
        return np.array([c[0] - half[0] - m, c[1] - half[1] - m, c[0] + half[0] + m, c[1] + half[1] + m])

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
            if self.s.exclude_hands and _inside_fraction(c.fbox, hb) > 0.6:
                continue
            size, _ = self._metric_size(c)
            if self._size_ok(size):
                return c
        return None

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
    out: list[tuple[np.ndarray, float] | None] = [None] * len(frames)
    try:
        g0 = _gray_small(bundle, anchor_frame, f)
    except Exception:  # noqa: BLE001 - an unreadable anchor frame: nothing to track
        return out
    bx = anchor_box / f
    x0, y0 = int(round(bx[0])), int(round(bx[1]))
    x1, y1 = int(round(bx[2])), int(round(bx[3]))
    x0, y0 = max(0, x0), max(0, y0)
    x1, y1 = min(g0.shape[1], x1), min(g0.shape[0], y1)
    if x1 - x0 < 4 or y1 - y0 < 4:
        return out
    tpl = g0[y0:y1, x0:x1]
    tw, th = x1 - x0, y1 - y0
    pos = np.array([x0, y0], float)
    offset = anchor_box - np.array([x0, y0, x0, y0]) * f   # keeps the anchor's sub-pixel box
    for k, i in enumerate(frames):
        try:
            g = _gray_small(bundle, i, f)
        except Exception:  # noqa: BLE001 - an unreadable frame ends the template tracking
            break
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
    """Fill every run of None frames from a known neighbour (in place).

    Runs after a known box are followed forwards from it, the run before the first known box backwards
    from that box: colour tracking seeded from the known box (when ``tracker`` is given), then template
    tracking drift-blended into the next known box, then interpolation towards it or holding.
    """
    n = len(dets)
    i = 0
    while i < n:
        if dets[i] is not None:
            i += 1
            continue
        start = i
        while i < n and dets[i] is None:
            i += 1
        end = i                                   # run is [start, end)
        if start > 0:
            _fill_run(bundle, dets, settings, tracker, start - 1, list(range(start, end)), end if end < n else None)
        elif end < n:
            _fill_run(bundle, dets, settings, tracker, end, list(range(end - 1, -1, -1)), None)


def _fill_run(bundle, dets: list[ObjectDetection | None], settings: ObjectSettings, tracker: "_Builtin | None",
              anchor: int, run: list[int], nxt: int | None) -> None:
    """Fill the consecutive frames ``run`` (ordered away from the known frame ``anchor``); ``nxt`` is the
    known frame just after the run in that direction, or None."""
    W, H = int(bundle.meta.width), int(bundle.meta.height)
    prev = anchor
    if tracker is not None and tracker.can_track and settings.track_colour_in_gaps:
        state = tracker.seed(prev, dets[prev].box)
        k = 0
        while k < len(run):
            try:
                d = tracker._detect(run[k], state)
            except Exception:  # noqa: BLE001 - an unreadable frame ends the colour tracking
                d = None
            if d is None:
                break
            dets[run[k]] = ObjectDetection(box=d.box, score=0.6 * d.score, source="tracked")
            k += 1
        if k == len(run):
            return
        if k > 0:
            prev = run[k - 1]
        run = run[k:]
    tracked: list[tuple[np.ndarray, float] | None] = [None] * len(run)
    if settings.max_track_frames > 0:
        m = min(len(run), settings.max_track_frames)
        tracked[:m] = _track_template(bundle, prev, dets[prev].box, run[:m], settings.work_scale,
                                      settings.template_threshold)
    n_tr = 0
    while n_tr < len(run) and tracked[n_tr] is not None:
        n_tr += 1
    if nxt is not None and n_tr == len(run) and n_tr > 0:
        # drift blend: the tracked boxes are pulled linearly onto the next known box
        drift = dets[nxt].box - tracked[-1][0]
        for k in range(n_tr):
            w = (k + 1) / (len(run) + 1)
            tracked[k] = (tracked[k][0] + w * drift, tracked[k][1])
    for k in range(n_tr):
        box = _clip_box(tracked[k][0], W, H)
        if box is not None:
            dets[run[k]] = ObjectDetection(box=box, score=settings.tracked_score * tracked[k][1], source="tracked")
    rest = run[n_tr:]
    if not rest:
        return
    base_frame = run[n_tr - 1] if n_tr > 0 and dets[run[n_tr - 1]] is not None else prev
    base = dets[base_frame].box
    if nxt is not None and abs(nxt - base_frame) <= settings.max_gap_frames:
        b_box = dets[nxt].box
        for k in rest:
            w = abs(k - base_frame) / abs(nxt - base_frame)
            dets[k] = ObjectDetection(box=(1 - w) * base + w * b_box, score=settings.interpolated_score,
                                      source="interpolated")
    else:
        for k in rest[:settings.max_hold_frames]:
            dets[k] = ObjectDetection(box=base.copy(), score=settings.interpolated_score * 0.5, source="interpolated")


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
    if getattr(seq, "lazy", False) and len(seq) == n:
        return seq      # computed when read (studio.pipeline: hand boxes detected as the tracker asks for them)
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
        tag_warning_at = len(warnings)
        runner = _Builtin(bundle, settings, query, hand_boxes, tags, keys, warnings,
                          tag_only=settings.detector == "tag")
        try:
            dets = runner.run(on_frame)
        except StudioError:
            raise
        except Exception as e:  # noqa: BLE001 - bad frames or degenerate input must not crash the pipeline
            warnings.append(f"object detection stopped: {type(e).__name__}: {e}")
            dets = [None] * n
        # checked after the run: the tags may arrive while it runs (studio.pipeline streams them)
        if tags is not None and tag_id is not None and not any(_tag_corners(t, tag_id) is not None for t in tags):
            warnings.insert(tag_warning_at, f"the object's tag {tag_id} is never seen in the tags given")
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
