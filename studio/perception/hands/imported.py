"""Hand results computed elsewhere (HaMeR, MediaPipe, WiLoR, a hand-labelled file): :func:`load_hand_results`.

Imported results format
-----------------------
JSON, one hand per frame (when several entries name one frame, the highest score wins)::

    {"frames": [
        {"frame": 0, "box": [x0, y0, x1, y1], "score": 0.97, "handedness": "right",
         "keypoints": [[u, v], ... 21 pairs, MediaPipe order] or null},
        {"frame": 1, "box": null},                      # no hand (frames left out have none either)
        ...]}

or a bare list with one entry per frame (``[{"box": ...}, null, ...]``; ``null`` = no hand). Keys other
than ``box`` are optional: ``score`` (default 1.0), ``handedness`` (``"left"``/``"right"``/null),
``keypoints`` (21 x [u, v] pixels in MediaPipe's order: 0 wrist, 1-4 thumb, 5-8 index, 9-12 middle,
13-16 ring, 17-20 little finger), ``grasp_point_camera`` ([x, y, z] m). Without ``box`` but with
keypoints, the box is the keypoints' extent widened by 10 % of its larger side on each side.

NPZ: ``boxes`` (N, 4) float, a NaN row = no hand; optional ``keypoints`` (N, 21, 2) (NaN = none),
``scores`` (N,), ``handedness`` (N,) strings ("left", "right" or ""). ``N`` must be the bundle's frame
count. Boxes are clipped to the image; a box wholly outside it, wrong shapes, frames out of range or a
file that is not JSON/NPZ raise :class:`HandResultsError` naming the problem and the fix.

Measured
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from studio.perception.hands.detection import HandDetection, HandResultsError, _clip_box, box_from_keypoints

__all__ = ["load_hand_results"]


def _bad(path: Path, what: str) -> HandResultsError:
    return HandResultsError(f"{path.name}: {what} (see the format in studio/perception/hands/imported.py's docstring)")


def _parse_entry(path: Path, where: str, e: dict, width: int, height: int) -> HandDetection | None:
    if not isinstance(e, dict):
        raise _bad(path, f"{where} must be an object {{\"box\": [x0, y0, x1, y1], ...}} or null, got {type(e).__name__}")
    unknown = set(e) - {"frame", "box", "score", "handedness", "keypoints", "grasp_point_camera", "label"}
    if unknown:
        raise _bad(path, f"{where} has unknown key(s) {sorted(unknown)}; allowed: frame, box, score, handedness, "
                         "keypoints, grasp_point_camera")
    kp = None
    if e.get("keypoints") is not None:
        try:
            kp = np.asarray(e["keypoints"], dtype=float)
        except (TypeError, ValueError):
            raise _bad(path, f"{where}: 'keypoints' must be 21 pairs [u, v] of numbers") from None
        if kp.shape != (21, 2):
            raise _bad(path, f"{where}: 'keypoints' must have shape (21, 2) (MediaPipe's 21 landmarks as [u, v] "
                             f"pixels), got {kp.shape}")
    box = None
    if e.get("box") is not None:
        try:
            b = np.asarray(e["box"], dtype=float)
        except (TypeError, ValueError):
            raise _bad(path, f"{where}: 'box' must be [x0, y0, x1, y1] numbers") from None
        if b.shape != (4,) or not np.all(np.isfinite(b)):
            raise _bad(path, f"{where}: 'box' must be 4 finite numbers [x0, y0, x1, y1], got shape {b.shape}")
        if b[2] <= b[0] or b[3] <= b[1]:
            raise _bad(path, f"{where}: 'box' {b.tolist()} needs x1 > x0 and y1 > y0 (corners, not width/height?)")
        box = _clip_box(b, width, height)
        if box is None:
            raise _bad(path, f"{where}: 'box' {b.tolist()} lies outside the {width}x{height} image; pixels of this "
                             "bundle's frames are expected")
    elif kp is not None:
        box = box_from_keypoints(kp, width, height)
    if box is None:
        return None
    score = e.get("score", 1.0)
    if isinstance(score, bool) or not isinstance(score, (int, float)) or not math.isfinite(score):
        raise _bad(path, f"{where}: 'score' must be a number in [0, 1], got {score!r}")
    hd = e.get("handedness", e.get("label"))
    if hd is not None:
        if not isinstance(hd, str) or hd.lower() not in ("left", "right"):
            raise _bad(path, f"{where}: 'handedness' must be \"left\", \"right\" or null, got {hd!r}")
        hd = hd.lower()
    gp = None
    if e.get("grasp_point_camera") is not None:
        try:
            gp = np.asarray(e["grasp_point_camera"], dtype=float)
        except (TypeError, ValueError):
            gp = np.zeros(0)
        if gp.shape != (3,) or not np.all(np.isfinite(gp)):
            raise _bad(path, f"{where}: 'grasp_point_camera' must be [x, y, z] metres in the camera frame")
    return HandDetection(box=box, score=float(np.clip(score, 0.0, 1.0)), handedness=hd, keypoints=kp, mask=None,
                         grasp_point_camera=gp, detector="imported")


def _load_json(path: Path, n_frames: int, width: int, height: int) -> list[HandDetection | None]:
    try:
        raw = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise _bad(path, "is not a text JSON file; give JSON or an .npz archive") from None
    except ValueError as e:
        raise _bad(path, f"is not valid JSON ({e}); fix the syntax or export the results again") from None
    out: list[HandDetection | None] = [None] * n_frames
    if isinstance(raw, list):
        if len(raw) != n_frames and not all(isinstance(e, dict) and "frame" in e for e in raw if e is not None):
            raise _bad(path, f"holds a bare list of {len(raw)} entries but the bundle has {n_frames} frames; give one "
                             "entry per frame (null = no hand) or entries with a 'frame' index")
        entries = raw
        indexed = all(isinstance(e, dict) and "frame" in e for e in raw if e is not None) and len(raw) != n_frames
    elif isinstance(raw, dict) and isinstance(raw.get("frames"), list):
        entries = raw["frames"]
        indexed = True
    else:
        raise _bad(path, "must hold {\"frames\": [{\"frame\": i, \"box\": [x0, y0, x1, y1], ...}, ...]} or a list "
                         "with one entry per frame")
    for k, e in enumerate(entries):
        if e is None:
            if indexed and isinstance(raw, dict):
                raise _bad(path, f"frames[{k}] is null; give {{\"frame\": i, \"box\": null}} for a frame without a hand")
            continue
        if isinstance(e, dict) and "frame" in e:
            f = e["frame"]
            if isinstance(f, bool) or not isinstance(f, (int, float)) or float(f) != int(f):
                raise _bad(path, f"entry {k}: 'frame' must be a whole frame index, got {f!r}")
            f = int(f)
        elif indexed:
            raise _bad(path, f"frames[{k}] has no 'frame' index; add \"frame\": i")
        else:
            f = k
        if not 0 <= f < n_frames:
            raise _bad(path, f"entry {k}: frame {f} is out of range 0..{n_frames - 1}; the results belong to another "
                             "video or count frames from 1 (subtract 1)")
        det = _parse_entry(path, f"frame {f}", e, width, height)
        if det is not None and (out[f] is None or det.score > out[f].score):
            out[f] = det
    return out


def _load_npz(path: Path, n_frames: int, width: int, height: int) -> list[HandDetection | None]:
    try:
        z = np.load(path, allow_pickle=False)
        files = set(z.files)
    except Exception as err:   # noqa: BLE001 - any unreadable archive is the user's file problem
        raise _bad(path, f"cannot be read as an .npz archive ({type(err).__name__}); save it with numpy.savez") from None
    if "boxes" not in files and "keypoints" not in files:
        raise _bad(path, f"has no 'boxes' array (found {sorted(files)}); save boxes=(N, 4) with NaN rows for no hand")
    try:
        boxes = np.asarray(z["boxes"], dtype=float) if "boxes" in files else np.full((n_frames, 4), np.nan)
        kps = np.asarray(z["keypoints"], dtype=float) if "keypoints" in files else None
        scores = np.asarray(z["scores"], dtype=float) if "scores" in files else None
        hands = np.asarray(z["handedness"]).astype(str) if "handedness" in files else None
    except (ValueError, TypeError) as err:
        raise _bad(path, f"arrays must be numeric ({err})") from None
    if boxes.shape != (n_frames, 4):
        raise _bad(path, f"'boxes' must have shape ({n_frames}, 4) (one row per frame of the bundle, NaN = no hand), "
                         f"got {boxes.shape}")
    if kps is not None and kps.shape != (n_frames, 21, 2):
        raise _bad(path, f"'keypoints' must have shape ({n_frames}, 21, 2), got {kps.shape}")
    if scores is not None and scores.shape != (n_frames,):
        raise _bad(path, f"'scores' must have shape ({n_frames},), got {scores.shape}")
    if hands is not None and hands.shape != (n_frames,):
        raise _bad(path, f"'handedness' must have shape ({n_frames},) with 'left', 'right' or '', got {hands.shape}")
    out: list[HandDetection | None] = []
    for i in range(n_frames):
        e: dict = {}
        row = boxes[i]
        if np.all(np.isfinite(row)):
            e["box"] = row.tolist()
        elif np.any(np.isfinite(row)):
            raise _bad(path, f"'boxes' row {i} mixes numbers and NaN; a row is 4 numbers or all NaN")
        if kps is not None and np.all(np.isfinite(kps[i])):
            e["keypoints"] = kps[i].tolist()
        if scores is not None and np.isfinite(scores[i]):
            e["score"] = float(scores[i])
        if hands is not None and hands[i].strip():
            e["handedness"] = hands[i].strip()
        out.append(_parse_entry(path, f"row {i}", e, width, height) if e.get("box") or e.get("keypoints") else None)
    return out


def load_hand_results(path: str | os.PathLike, n_frames: int, width: int, height: int) -> list[HandDetection | None]:
    """Hand results computed elsewhere, one entry per frame (None = no hand); JSON or NPZ (module docstring).

    ``width``/``height`` are the bundle's image size in pixels: boxes are clipped to it.
    Raises :class:`HandResultsError` for a missing file, wrong shapes, frames out of range or bad syntax.
    """
    p = Path(path)
    if not p.is_file():
        raise HandResultsError(f"{p}: hand results file not found; point HandSettings.imported_path to a .json or "
                               ".npz file")
    head = p.read_bytes()[:4]
    if p.suffix.lower() == ".npz" or head.startswith(b"PK"):
        return _load_npz(p, n_frames, width, height)
    return _load_json(p, n_frames, width, height)


# ------------------------------------------------------------------------------------------------
# the built-in detector
