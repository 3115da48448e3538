"""The entry point of object detection (:func:`detect_objects`): imported detections, the tag, user keyframes
or the built-in detector, then gap filling."""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from studio.errors import StudioError
from studio.perception.objects.builtin import _Builtin
from studio.perception.objects.gaps import _fill_gaps
from studio.perception.objects.imported import load_object_results
from studio.perception.objects.prompt import parse_prompt
from studio.perception.objects.regions import _clip_box, _tag_corners
from studio.perception.objects.result import ObjectDetection, ObjectResultsError
from studio.perception.objects.settings import ObjectSettings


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
            (``source="user"``), they seed the colour model and tracking (:mod:`studio.perception.objects`).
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
