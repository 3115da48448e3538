"""The 3D contact model: cues fused into contact windows, each with its kind, confidence and deciding cue.

Per frame the proximity cue (:mod:`.proximity`) says whether the hand touches the object in 3D (gap <=
``touch_m``, kept while <= ``release_m``; or within ``near_m`` while the object moves with the hand, for
touching surfaces the camera cannot see), is apart from it, or covers it (the object hidden behind the
hand: unknown). Candidate contacts are the runs of touching or covered frames. Each candidate is then
judged by what happened to the object and the hand (:mod:`.motion`, :mod:`.aperture`):

* **grasp** (a window): the object rose off the table while the hand touched it (lifted, or a lid
  opened), or it moved with the hand (co-motion) held round (a slide); also a touch in which the hand
  closed round an object that stayed;
* **push** (no window, reported): the object moved with the hand along the table without rising, away
  from the hand (:func:`.motion.push_alignment` >= ``PUSH_COS``: an open hand can push an object only
  away from itself), and the hand touched it on one side only (its enclosure,
  :func:`.proximity.enclosure`, below ``ENCLOSED``): a push is not a grasp the robot should copy as one;
  a hand round it, or one that took it sideways, towards itself or from above, slid it: a grasp;
* **pass-over** (no window, reported): the object did not move and the hand neither touched it in 3D
  nor closed (a hand covering the object in the image on its way past it).

Window ends: where the box model (:mod:`.boxes`, the thesis' overlap with its refinement by the hand's
rest, closing and 3D arrival) finds a window that agrees with the candidate (:func:`agrees`: their frames'
intersection over union >= ``AGREE_IOU``), its ends are kept (they are within a frame or two on the
default seeds; the rest anchors, aperture and hidden-hand logic are metric); else the same refinement runs
on the candidate itself and keeps the frames where the gap is a centimetre or less
(:func:`hold_firm_touch`), else the candidate's own ends (the proximity cue). Either way no end stays
where depth measures the hand apart from the object (:func:`clip_to_touch`).
A box window that no candidate overlaps, where the gap was measured, is dropped: the hand stays apart from
the object in 3D (boxes overlap in the image only).

``confidence`` in [0, 1] is the mean of four agreements: the hand measured touching (share of known
frames within ``release_m``), the object moving with it (co-motion ratio / ``comotion_ratio``, capped),
the hand resting on it (the refinement found rest anchors) and the hand closing (closing fraction / 0.15,
capped); an unknown cue counts 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from studio.perception.contact.aperture import closing_fraction, metric_hand_size
from studio.perception.contact.boxes import (contact_windows as box_windows, overlap, refine_window,
                                             rolling_median, windows_from_flags)
from studio.perception.contact.motion import (comotion_ratio, moving_together, object_moved_m, object_rise_m,
                                              push_alignment)
from studio.perception.contact.proximity import ProximityTrack
from studio.perception.contact.settings import ContactSettings

Box = Sequence[float]

CUE_OF_REFINEMENT = {"enclosing": "aperture", "part": "arrival", "hidden": "hidden", "size": "aperture",
                     "none": "boxes"}
CLOSED_FRACTION = 0.15      # the hand's size shrinks by this share when fingers close on an object
ENCLOSED = 0.25             # a hand on one side of an object touches it round at most a quarter turn (a push)
PUSH_COS = 0.5              # a push moves the object away from the hand: within the contact's friction cone
                            # (~45 deg for skin, mu ~1) plus 15 deg for the hand point's error; cos 60 deg


@dataclass
class ContactInputs:
    """What the contact model reads, per frame (lists of the bundle's length).

    ``hand_boxes`` / ``object_boxes``: [x0, y0, x1, y1] pixels or None. ``hand_z``: camera z of the hand (m).
    ``hand_points``: the hand's reference 3D point (camera frame, m; its grasp point) or None.
    ``proximity``: the 3D cue track (None without depth). ``aperture_m``: the hand's aperture (m; None =
    its metric size from the box). ``depth_at`` / ``K``: frame -> metric depth and intrinsics, for the
    box model's lid tracking."""

    hand_boxes: Sequence[Box | None]
    object_boxes: Sequence[Box | None]
    hand_z: Sequence[float | None] | None = None
    focal_px: float | None = None
    hand_points: Sequence[Sequence[float] | None] | None = None
    proximity: ProximityTrack | None = None
    aperture_m: np.ndarray | None = None
    depth_at: object = None
    K: np.ndarray | None = None


@dataclass
class Contact:
    """One judged contact: inclusive frames, ``kind`` (grasp / push / pass-over), ``cue`` (what set its
    ends), ``confidence`` in [0, 1] and the cue values behind it."""

    start: int
    end: int
    kind: str
    cue: str
    confidence: float
    cues: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"window": [self.start, self.end], "kind": self.kind, "cue": self.cue,
                "confidence": round(self.confidence, 3),
                "cues": {k: (None if v is None or not np.isfinite(v) else round(float(v), 4))
                         for k, v in self.cues.items()}}


def touch_states(track: ProximityTrack, hand_boxes, object_boxes, settings: ContactSettings,
                 together: np.ndarray | None = None) -> np.ndarray:
    """Per frame: 1 = touching in 3D (gap within ``touch_m``, or within ``release_m`` after touching, or
    within ``near_m`` while the object moves with the hand: ``together``), 0.5 = the hand covers the
    object (gap unknown, the boxes overlap), 0 = apart or unknown otherwise."""
    n = len(track.gap_m)
    out = np.zeros(n)
    on = False
    for k in range(n):
        g = track.gap_m[k]
        if np.isfinite(g):
            on = g <= settings.touch_m or (on and g <= settings.release_m) or \
                bool(together is not None and together[k] and g <= settings.near_m)
            out[k] = 1.0 if on else 0.0
        elif np.isnan(g) and hand_boxes[k] is not None and object_boxes[k] is not None \
                and overlap(hand_boxes[k], object_boxes[k], "min") > 0:
            out[k] = 0.5
        else:
            on = False
    return out


def candidate_windows(states: np.ndarray, settings: ContactSettings) -> list[list[int]]:
    """Runs of touching or covered frames (rolling median, gaps up to ``merge_gap`` merged, at least
    ``min_window`` long) that contain a touching frame or are mostly covered."""
    filt = rolling_median((states > 0).astype(float), settings.median_window) > 0.5
    wins: list[list[int]] = []
    for w in windows_from_flags(filt, 1):
        if wins and w[0] - wins[-1][1] - 1 <= settings.merge_gap:
            wins[-1][1] = w[1]
        else:
            wins.append(w)
    return [w for w in wins if w[1] - w[0] + 1 >= settings.min_window]


def _agree(x: float, scale: float) -> float:
    return 0.5 if not np.isfinite(x) else float(np.clip(x / scale, 0.0, 1.0))


def judge(s: int, e: int, inp: ContactInputs, states: np.ndarray, aperture: np.ndarray | None,
          points: np.ndarray | None, settings: ContactSettings) -> dict:
    """The cue values of candidate [s, e]: touching share, co-motion, object moved / rise (m), closing."""
    tr = inp.proximity
    known = states[s:e + 1][states[s:e + 1] != 0.5]
    g = tr.gap_m[s:e + 1]
    g = g[np.isfinite(g)]
    hand = points if points is not None else np.full((len(states), 3), np.nan)
    enc = tr.enclosure[s:e + 1] if tr.enclosure is not None else np.zeros(0)
    enc = enc[np.isfinite(enc) & (np.nan_to_num(tr.gap_m[s:e + 1], nan=1.0) <= settings.touch_m)] if enc.size else enc
    return {"touching": float(np.mean(known == 1.0)) if known.size else float("nan"),
            "enclosure": float(np.median(enc)) if enc.size else float("nan"),
            "min_gap_m": float(g.min()) if g.size else float("nan"),
            "comotion": comotion_ratio(hand, tr.object_centre, s, e, settings.move_m),
            "ahead": push_alignment(hand, tr.object_centre, tr.up, s, e, settings.move_m),
            "moved_m": object_moved_m(tr.object_centre, s, e),
            "rise_m": object_rise_m(tr.object_top_m, s, e),
            "closing": float("nan") if aperture is None else closing_fraction(aperture, s, e)}


def kind_of(c: dict, settings: ContactSettings) -> str:
    """grasp / push / pass-over from :func:`judge`'s cues (see the module docstring): an object that rose
    while the hand touched it was lifted (or its lid opened); one moved with the hand along the table was
    held (slid) when the hand touched it round at least ``ENCLOSED`` of the turn, else pushed; a touch
    that moved nothing is a grasp only when the hand closed on the object and held it round."""
    touched = not np.isfinite(c["min_gap_m"]) or c["min_gap_m"] <= settings.touch_m or \
        (c["min_gap_m"] <= settings.near_m and np.isfinite(c["comotion"]) and c["comotion"] >= settings.comotion_ratio)
    lifted = np.isfinite(c["rise_m"]) and c["rise_m"] >= settings.lift_m
    moved = np.isfinite(c["moved_m"]) and c["moved_m"] >= settings.move_m and \
        (not np.isfinite(c["comotion"]) or c["comotion"] >= settings.comotion_ratio)
    enc, ahead = c.get("enclosure", float("nan")), c.get("ahead", float("nan"))
    # held round it, or taken where an open hand cannot push it (sideways, towards the hand, from above);
    # with neither cue measured it counts as held (a window the user can remove)
    held = (np.isfinite(enc) and enc >= ENCLOSED) or (np.isfinite(ahead) and ahead < PUSH_COS) or \
        (not np.isfinite(enc) and not np.isfinite(ahead))
    closed = np.isfinite(c["closing"]) and c["closing"] >= CLOSED_FRACTION
    if lifted and touched:
        return "grasp"
    if moved and touched:
        return "grasp" if held or not np.isfinite(c["rise_m"]) else "push"
    return "grasp" if closed and held and touched else "pass-over"


def confidence(c: dict, refined_by: str, settings: ContactSettings) -> float:
    rest = 1.0 if refined_by in ("enclosing", "part", "hidden") else 0.5
    return float(np.mean([_agree(c["touching"], 1.0), _agree(c["comotion"], settings.comotion_ratio), rest,
                          _agree(c["closing"], CLOSED_FRACTION)]))


def _as_points(pts, n: int) -> np.ndarray | None:
    if pts is None:
        return None
    return np.array([np.full(3, np.nan) if p is None else np.asarray(p, float) for p in pts]).reshape(n, 3)


def _merge(contacts: list[Contact]) -> list[Contact]:
    """Overlapping or touching contacts of the same kind become one (the earlier one's cue, the higher
    confidence)."""
    out: list[Contact] = []
    for c in sorted(contacts, key=lambda c: (c.start, c.end)):
        if out and out[-1].kind == c.kind and c.start <= out[-1].end + 1:
            out[-1].end = max(out[-1].end, c.end)
            out[-1].confidence = max(out[-1].confidence, c.confidence)
        else:
            out.append(c)
    return out


def _box_only(i: int, w: list, inp: ContactInputs, states, aperture, points, settings,
              warnings: list[str]) -> Contact | None:
    """A box-model window no 3D candidate overlaps: dropped when the gap was measured there and the hand stays
    apart in 3D; else kept, decided by the boxes."""
    s, e, how = int(w[0]), int(w[1]), str(w[2])
    g = inp.proximity.gap_m[s:e + 1]
    known = g[np.isfinite(g)]
    if known.size >= max(3, (e - s + 1) // 3) and float(known.min()) > settings.release_m:
        warnings.append(f"window [{s}, {e}] of the box overlap dropped: the hand stays {known.min():.2f} m or "
                        "more from the object in 3D (the boxes overlap in the image only); add it by hand if "
                        "it is a contact")
        return None
    c = judge(s, e, inp, states, aperture, points, settings)
    return Contact(s, e, kind_of(c, settings), "boxes", confidence(c, how, settings), c)


AGREE_IOU = 0.5     # a box window whose frames share less than this with the 3D candidate's (over their union)
                    # saw another contact, or part of it: the image overlap is not where the hand touched in 3D


def agrees(candidate: Sequence[int], box_window: Sequence[int]) -> bool:
    """Whether a box-model window describes the same contact as a 3D candidate (inclusive frames): their
    intersection over union is at least ``AGREE_IOU``. Then the box window's refined ends are kept; else the
    refinement runs on the candidate (measured touching in 3D is the direct evidence, box overlap the
    indirect one; a box window covering a third of a 40-frame touch would cut the grasp short)."""
    inter = min(candidate[1], box_window[1]) - max(candidate[0], box_window[0]) + 1
    union = max(candidate[1], box_window[1]) - min(candidate[0], box_window[0]) + 1
    return inter > 0 and inter / union >= AGREE_IOU


HELD_PART = ("part", "hidden")   # refinements of a hand on a part (a handle, a lid) the object's mask leaves out


def clip_to_touch(ws: int, we: int, cand: Sequence[int], gap_m: np.ndarray, release_m: float) -> tuple[int, int]:
    """Window ends ``ws``, ``we`` (inclusive frames) moved in so that, outside the 3D candidate ``cand``, the
    window holds no frame where the hand was measured apart from the object (gap > ``release_m``, or the boxes
    apart in the image): a contact cannot go on where depth says the hand is centimetres away. Not for a
    hand on a part (``HELD_PART``): its gap to the body reads 3-5 cm while it holds the handle. The box
    refinement's ends (the hand's rest and closing, read from its box) often lead or trail the touch by
    10 or more frames when the hand slows near a small object before reaching it."""
    apart = np.nan_to_num(np.asarray(gap_m, float), nan=0.0, posinf=np.inf) > release_m
    s, e = int(cand[0]), int(cand[1])
    for k in range(ws, min(s, we + 1)):
        if apart[k]:
            ws = k + 1
    for k in range(we, max(e, ws - 1), -1):
        if apart[k]:
            we = k - 1
    return ws, we


FIRM = 0.5          # a gap under this share of touch_m (10 mm) is touching beyond doubt: depth noise is ~5 mm


def hold_firm_touch(ws: int, we: int, cand: Sequence[int], gap_m: np.ndarray, firm_m: float) -> tuple[int, int]:
    """Ends ``ws``, ``we`` (inclusive frames) that the box refinement set on the 3D candidate ``cand`` alone
    (no box window agreed with it), moved out to the candidate's first and last frame where the measured gap
    is at most ``firm_m``: the refinement reads the hand's closing from its box size, which lags or leads the
    touch when the hand turns or its fingers are hidden (20 frames late on a low camera), while a gap of a
    centimetre is a touch whatever the hand's shape."""
    g = np.asarray(gap_m, float)[int(cand[0]):int(cand[1]) + 1]
    firm = np.nonzero(np.isfinite(g) & (g <= firm_m))[0]
    if not firm.size:
        return ws, we
    return min(ws, int(cand[0]) + int(firm[0])), max(we, int(cand[0]) + int(firm[-1]))


def _part_hold(candidate: Sequence[int], span: Sequence[int], hows: Sequence[str]) -> bool:
    """Whether the box model's windows over a 3D candidate (their ``span``, refined by ``hows``) hold a hand on a
    part (``HELD_PART``: its rest on a handle, or a hand hidden by the lid it opens) round the whole
    candidate. Then their ends stand even where they share under ``AGREE_IOU`` of their frames with it: the
    candidate is where the gap to the object's mask was small, and a handle, or a lid turning up out of the
    mask, is not in that mask (tuning box_open 1005: candidate [31, 46], the hold on the handle [29, 67])."""
    return all(h in HELD_PART for h in hows) and span[0] <= candidate[0] and span[1] >= candidate[1]


def _candidate(j: int, cands: list[list[int]], refined: list, used: set[int], inp: ContactInputs,
               states: np.ndarray, size, aperture, points, settings: ContactSettings) -> Contact:
    """Candidate ``j`` judged: its ends from the box model's overlapping windows (marked ``used``), else
    refined on its own (:func:`refine_window`), else its own (cue "proximity")."""
    s, e = cands[j]
    n = len(states)
    over = [i for i, r in enumerate(refined) if r[0] <= e and r[1] >= s]
    used.update(over)           # a box window over a candidate is this contact, whether its ends are taken or not
    span = [min(refined[i][0] for i in over), max(refined[i][1] for i in over)] if over else None
    if span is not None and (agrees(cands[j], span) or _part_hold(cands[j], span, [refined[i][2] for i in over])):
        ws, we, how = span[0], span[1], refined[over[0]][2]
    else:
        bounds = (cands[j - 1][1] + 1 if j else 0, cands[j + 1][0] - 1 if j + 1 < len(cands) else n - 1)
        s2, e2, how = refine_window(s, e, size, points, inp.hand_boxes, inp.object_boxes, settings,
                                    bounds=bounds, depth_at=inp.depth_at, K=inp.K)
        if how == "pass" or (s2 is None and e2 is None):
            s2, e2, how = s, e, "proximity"
        ws, we = (s if s2 is None else int(s2)), (e if e2 is None else int(e2))
        if we - ws + 1 < settings.min_window:
            ws, we = s, e
        if how not in HELD_PART:  # a hand reaching over a lid hovers a centimetre above the body
            ws, we = hold_firm_touch(ws, we, (s, e), inp.proximity.gap_m, FIRM * settings.touch_m)
    if how not in HELD_PART:      # the gap is to the object's mask: a held handle or lid is not in it
        ws, we = clip_to_touch(ws, we, (s, e), inp.proximity.gap_m, settings.release_m)
    c = judge(min(s, ws), max(e, we), inp, states, aperture, points, settings)
    return Contact(int(ws), int(we), kind_of(c, settings), CUE_OF_REFINEMENT.get(how, how),
                   confidence(c, how, settings), c)


def contacts_3d(inp: ContactInputs, settings: ContactSettings) -> tuple[list[list[int]], dict, list[str]]:
    """Grasp windows ``[[start, end], ...]`` (inclusive frames), the signals (with ``contacts``: every judged
    contact, grasp or not, :meth:`Contact.to_json`; ``window_cues``: per grasp window its cue, confidence
    and kind) and warnings. Without a proximity track this is the box model (``model`` "boxes")."""
    n = len(inp.hand_boxes)
    wins_b, sig, warn = box_windows(inp.hand_boxes, inp.object_boxes, settings, inp.hand_z, inp.focal_px,
                                    hand_points_m=inp.hand_points, depth_at=inp.depth_at, K=inp.K)
    if inp.proximity is None:
        sig["model"] = "boxes"
        hows = {(int(r[0]), int(r[1])): r[2] for r in sig.get("refined", [])}
        sig["window_cues"] = [{"window": w, "kind": "grasp", "cue": "boxes:" + str(hows.get(tuple(w), "overlap")),
                               "confidence": None} for w in wins_b]
        return wins_b, sig, warn
    points = _as_points(inp.hand_points, n)
    together = None if points is None else moving_together(points, inp.proximity.object_centre,
                                                           settings.comotion_ratio, settings.move_m / 4)
    states = touch_states(inp.proximity, inp.hand_boxes, inp.object_boxes, settings, together)
    cands = candidate_windows(states, settings)
    aperture = inp.aperture_m
    size = None
    if aperture is None and inp.hand_z is not None and inp.focal_px:
        aperture = rolling_median(metric_hand_size(inp.hand_boxes, inp.hand_z, inp.focal_px), 3)
        size = aperture
    refined = sig.get("refined", [])
    used: set[int] = set()
    warnings: list[str] = []
    contacts: list[Contact] = []
    for j in range(len(cands)):
        contacts.append(_candidate(j, cands, refined, used, inp, states, size, aperture, points, settings))
    for i, r in enumerate(refined):
        if i not in used:
            c = _box_only(i, r, inp, states, aperture, points, settings, warnings)
            if c is not None:
                contacts.append(c)
    contacts = _merge(contacts)
    grasps = [c for c in contacts if c.kind == "grasp"]
    for c in contacts:
        if c.kind != "grasp":
            what = ("the object moved along the table without rising and the hand did not close on it: a push "
                    "or slide, not a grasp" if c.kind == "push" else
                    "the hand passed over the object (it did not move and the hand did not close on it)")
            warnings.append(f"frames [{c.start}, {c.end}]: {what}; no contact window (add one by hand if it is one)")
    windows = [[c.start, c.end] for c in grasps]
    # the box model's own warnings about windows that the 3D model keeps are not the user's concern
    keep = [w for w in warn if not windows or not ("never overlap" in w or "only briefly" in w
                                                   or "dropped" in w)]
    sig.update({"model": "3d", "gap_m": [None if not np.isfinite(g) else round(float(g), 4)
                                         for g in inp.proximity.gap_m],
                "touch_state": states.tolist(),
                "aperture_m": None if aperture is None else [None if not np.isfinite(a) else round(float(a), 4)
                                                             for a in aperture],
                "contacts": [c.to_json() for c in contacts],
                "window_cues": [{"window": [c.start, c.end], "kind": c.kind, "cue": c.cue,
                                 "confidence": round(c.confidence, 3)} for c in grasps]})
    return windows, sig, keep + warnings
