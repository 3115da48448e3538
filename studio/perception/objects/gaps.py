"""Filling the object's gaps: template tracking from the nearest measured boxes, drift blending between the two
ends of a gap, interpolation of short gaps."""

from __future__ import annotations

import cv2
import numpy as np

from studio.perception.objects.builtin import _Builtin
from studio.perception.objects.regions import _clip_box
from studio.perception.objects.result import ObjectDetection
from studio.perception.objects.settings import ObjectSettings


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
