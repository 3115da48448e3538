"""The object prompt (e.g. 'green stuffed toy', 'box lid handle', 'tag 10') parsed into what the detector can
use (:func:`parse_prompt`): colour ranges, a kind with its size prior, a part word, a tag id."""

from __future__ import annotations

import re
from dataclasses import dataclass, field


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
