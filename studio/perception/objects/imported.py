"""Imported object detections (:func:`load_object_results`): the JSON formats accepted, each box checked
against the image, every problem named with its fix (:class:`ObjectResultsError`)."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from studio.perception.objects.regions import _clip_box
from studio.perception.objects.result import ObjectDetection, ObjectResultsError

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
    """Read imported per-frame detections (formats in :mod:`studio.perception.objects`) for a bundle of ``n_frames``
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
