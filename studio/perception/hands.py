"""Hands: a built-in RGB-D hand detector, imported hand results, and an optional MediaPipe adapter.

Frames and units
----------------
Pixels are ``[u, v]`` = ``[column, row]``, the centre of the top-left pixel at ``(0, 0)``; boxes are
``[x0, y0, x1, y1]`` with ``x1``/``y1`` exclusive (the ground truth's convention: a one-pixel box at
column 5 is ``[5, y, 6, y + 1]``). ``grasp_point_camera`` is metres in the camera's optical frame (x right,
y down, z forward, ``studio.transforms``); ``T_world_camera @ p`` takes it to the world.

Detectors (``HandSettings.detector``)
-------------------------------------
``"builtin"`` (default, no downloaded weights)
    Per video, once: the table plane is fitted on ``plane_frames`` depth frames
    (:func:`studio.perception.geometry.table_plane`; without usable extrinsics, the large plane facing
    the camera from below) together with the table's extent (the hull of its inliers, widened by
    ``table_margin_m``: walls behind the table are not foreground). With a still camera, pixels whose
    depth never changes (the median of the sampled frames in nearly all of them) are static objects and
    never a hand. A skin-colour model is learnt from the video itself: pixels more than ``min_height_m``
    above the table, in foreground blobs that enter from the image border (an arm does) and inside a broad
    skin prior (``prior_hue_deg``, ``prior_saturation``, ``min_value``), seed a robust Gaussian around
    their densest colour in the chroma plane (saturation x (cos, sin) hue, where pale highlights stay
    close to the skin they lie on); its Mahalanobis gate (``skin_sigma``) becomes an HSV lookup table.
    When no plausible skin colour is found (even in 4x more frames), no hand is reported, with a warning.

    Per frame, at half resolution (every second pixel, the colour sampled at the depth's pixels): depth
    foreground (above the table, over its extent, not static) AND skin colour (pixels without a depth
    reading count when skin-coloured next to the foreground), a 3x3 opening, connected components, the
    largest plausible blob (``min_area_m2 .. max_area_m2`` with depth) near the last detection
    (``track_gate_m`` per frame elapsed), pieces within ``merge_distance_m`` merged in. The forearm is
    cut off along the blob's principal axis: per 2-pixel bin its arc length (metres, via depth) and width
    (the 3D spread of the bin's points across the axis, so a palm seen obliquely is not foreshortened)
    form a profile; the distal (hand) end is the end away from where the blob touches the image border,
    else the wider end; coming from the forearm, the hand starts at the first ``wrist_run`` bins wider
    than ``wrist_width_ratio`` x the forearm's width, between ``min_hand_length_m`` and
    ``max_hand_length_m`` from the distal end (scaled by the measured forearm width), else
    ``hand_length_m``; a blob whose border end is already hand-wide (the forearm out of view) is kept
    whole.

    The grasp point (``grasp_model="calibrated"``) is the centroid ``c`` of the hand's back-projected
    depth points plus an offset expressed in a local basis (viewing ray through ``c``, the hand's image
    axis towards the fingers, their cross product), predicted linearly from the table normal, the local
    surface normal at ``c`` and the forearm's 3D direction in that basis (``_GRASP_W``: least squares on
    contact-window frames of synthetic tuning seeds >= 100). Grasp points are then averaged over
    ``smooth_frames`` consecutive frames. ``score`` is the visible hand area against a small hand's
    (60 cm^2), x 0.8 for a blob that was not tracked from the previous frames.

    Without depth the detector runs on colour alone (foreground = what differs from the video's temporal
    median colour, if the camera is still; lengths measured in forearm widths) and gives no grasp point.
``"imported"``
    Results computed elsewhere (HaMeR, MediaPipe, WiLoR, a hand-labelled file) read with
    :func:`load_hand_results` from ``imported_path``; the grasp point is lifted with the bundle's depth.
``"mediapipe"``
    MediaPipe Tasks' HandLandmarker on the user's own ``.task`` model file (``mediapipe_model``);
    ``mediapipe`` is imported only then (``pip install mediapipe``); nothing is downloaded.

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
--------
Synthetic benchmark (``studio synth``, seeds 0-4 of each task, 150 frames 640x480; every parameter and
``_GRASP_W`` tuned on seeds 100-117 only). Hand box IoU against ``hand_box`` (median and 10th
percentile over all frames with a hand, a miss counting 0), detection rate where the ground truth has a
hand, false positives where it has none, grasp point RMS against ``grasp_point_world`` inside the
contact windows, and the thesis baseline (the detected box's centre lifted with :func:`lift_box_center`):

=============  ==========  =========  ======  ==========  ===============
task           IoU median  IoU p10    rate    grasp RMS   baseline RMS
=============  ==========  =========  ======  ==========  ===============
pick_place     0.94        0.89       1.000   5.5 mm      32 mm
box_open       0.88        0.62       0.997   20 mm       72 mm
tongs          0.94        0.74       0.987   18 mm       37 mm
=============  ==========  =========  ======  ==========  ===============

False positives: 2 of the 37 hand-less frames (box_open: the bare forearm at the image corner while
the hand itself is out of view). The grasp
error is larger when the hand turns with the lid (box_open) or is a fist seen from its wrist side
(tongs): the visible surface then moves inside the hand and the centroid model cannot follow. The
trajectory stage corrects box_open: a hand holding a hinged part is carried with the lid tracked in
depth (:func:`studio.perception.trajectory.follow_part`; 20 -> 8.1 mm on these seeds).
Speed: 1.8-3.2 ms CPU per frame for the detector after a 0.07-0.1 s per-video set-up (thread time on
one core of this machine, the benchmark's bundles, frames already decoded; decoding a 640x480 colour +
depth PNG pair costs ~10 ms more): colour is converted and tested only at the depth foreground's pixels,
components are labelled on the candidates' bounding box, and numpy's generic reductions are replaced
by bit-for-bit equal ones (``_mean0``, ``_cov0``, ``_median1``, ``_mahalanobis2``). The
per-frame work is split into ``_Builtin.prepare`` (masks, components and the hand of the blob the tracker
will most likely choose: a pure function of the frame, the plane and the video's models) and
``_Builtin.finish`` (plane check, the tracker's choice, in frame order, redoing whatever was guessed
wrong), so a worker process can prepare frames ahead (``detect_hands(workers=...)``; threads do not help:
this code holds the GIL most of the time) with the same result.
On the real ViSP RGB-D sequence (33 frames of a table with objects, a skin-coloured anatomical model,
no hand in the workspace) it reports no hand (0/33 false positives): the learnt colour (pale beige,
saturation 0.17) fails the skin-plausibility check, a narrow margin.

Limits on real video
--------------------
The colour model is learnt per video, but skin colour still fails under strongly coloured light, with
gloves, and is confused by skin-coloured objects touching the hand (wood, cardboard, orange or pink
things): they join the hand blob when they are also above the table, and a skin-coloured object that
moves, or is filmed by a moving camera, can be taken for the hand when no hand is in view. Long sleeves are fine (the blob
then has no forearm to cut) but bare forearms are cut by a width profile tuned to a synthetic arm; a
wrist watch or bracelet moves the cut. Depth foreground needs the table in view (a plane that covers
a good part of the image) and a still camera; when the camera moves the plane is refitted, when no
table is found the detector falls back to colour alone with a warning. The grasp-point offsets are
fitted to the synthetic hand's shape and grasps; a real hand, grasp or camera height differs, so expect
errors nearer the baseline's on real video until it is recalibrated (or use imported keypoints, whose
finger roots give the grasp pixel). One hand only: with two hands the larger / the tracked one is
returned. ``handedness`` and ``keypoints`` are None for the built-in detector.
"""

from __future__ import annotations

import json
import math
import os
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from studio.errors import StudioError
from studio.perception.geometry import _cross3, depth_to_points, fit_plane_ransac, robust_depth, table_plane

__all__ = ["HandSettings", "HandDetection", "HandResultsError", "detect_hands", "load_hand_results",
           "box_from_keypoints", "lift_box_center"]


class HandResultsError(StudioError):
    """Imported hand results (JSON / NPZ) or a hand model file cannot be used; the message says why and how to fix it."""


class HandSettings(BaseModel):
    """Parameters of :func:`detect_hands`. Lengths in metres, areas in square metres, pixels of the full image."""

    model_config = ConfigDict(extra="forbid")

    detector: Literal["builtin", "imported", "mediapipe"] = Field(
        "builtin", description="'builtin' (skin colour + depth, no weights), 'imported' (a results file), "
                               "'mediapipe' (a HandLandmarker .task model file you have)")
    imported_path: str | None = Field(None, description="JSON or NPZ hand results for detector='imported' "
                                                        "(format in the module docstring)")
    mediapipe_model: str | None = Field(None, description="path to a MediaPipe hand_landmarker.task file "
                                                          "for detector='mediapipe'")
    # -- table / depth foreground -----------------------------------------------------------
    plane_frames: int = Field(5, ge=1, le=50, description="depth frames (evenly spaced) the table plane is fitted on")
    min_height_m: float = Field(0.01, ge=0.0, le=0.1, description="a point belongs to the foreground when it is "
                                                                  "this far above the table plane (m)")
    max_height_m: float = Field(0.7, ge=0.05, le=3.0, description="points higher above the table are ignored (m)")
    table_margin_m: float = Field(0.25, ge=0.0, le=2.0, description="foreground must lie over the table's extent "
                                                                   "widened by this much (m); excludes walls")
    # -- skin colour model --------------------------------------------------------------------
    model_frames: int = Field(10, ge=1, le=100, description="frames (evenly spaced) the per-video skin colour "
                                                           "model is learnt on")
    prior_hue_deg: tuple[float, float] = Field((-15.0, 50.0), description="broad skin prior: hue range in degrees "
                                                                          "(negative = magenta side of red)")
    prior_saturation: tuple[float, float] = Field((0.12, 0.68), description="broad skin prior: HSV saturation range")
    min_value: int = Field(35, ge=0, le=255, description="pixels darker than this (HSV value 0..255) are never skin")
    skin_sigma: float = Field(3.5, ge=0.5, le=10.0, description="Mahalanobis gate of the per-video skin Gaussian "
                                                               "in the chroma plane")
    skin_min_sigma: float = Field(0.05, ge=0.0, le=0.5, description="spread added to the learnt skin Gaussian "
                                                                   "(chroma plane: saturation units)")
    # -- blobs and tracking -------------------------------------------------------------------
    min_area_m2: float = Field(0.0012, ge=0.0, le=0.1, description="smallest visible hand (+ forearm) area (m^2)")
    max_area_m2: float = Field(0.15, ge=0.001, le=2.0, description="largest plausible hand + forearm area (m^2)")
    min_blob_px: int = Field(60, ge=1, le=100000, description="components smaller than this (full-image pixels) are noise")
    merge_distance_m: float = Field(0.03, ge=0.0, le=0.3, description="pieces of skin this close to the chosen blob "
                                                                      "(m, image plane) are merged into it")
    track_gate_m: float = Field(0.12, ge=0.01, le=2.0, description="a blob must lie within this distance (m, per "
                                                                  "frame elapsed) of the last detection to be tracked")
    # -- forearm cut --------------------------------------------------------------------------
    hand_length_m: float = Field(0.19, ge=0.05, le=0.4, description="distal length kept when no wrist is found "
                                                                   "(m, for a forearm of forearm_width_m)")
    min_hand_length_m: float = Field(0.10, ge=0.02, le=0.4, description="the wrist is at least this far from the "
                                                                       "distal end (m)")
    max_hand_length_m: float = Field(0.23, ge=0.05, le=0.5, description="the wrist is at most this far from the "
                                                                       "distal end (m)")
    forearm_width_m: float = Field(0.052, ge=0.02, le=0.2, description="typical forearm width (m) when it cannot "
                                                                       "be measured")
    wrist_width_ratio: float = Field(1.25, ge=1.0, le=3.0, description="the hand starts where the blob is this much "
                                                                       "wider than the forearm")
    wrist_run: int = Field(2, ge=1, le=10, description="... for this many consecutive 2-pixel bins (half resolution)")
    # -- grasp point --------------------------------------------------------------------------
    grasp_model: Literal["calibrated", "centroid"] = Field(
        "calibrated", description="'calibrated': the hand centroid plus an offset predicted from the hand's "
                                  "orientation (fitted on synthetic tuning seeds); 'centroid': the centroid "
                                  "moved grasp_ray_offset_m along the viewing ray")
    grasp_ray_offset_m: float = Field(0.02, ge=-0.1, le=0.1, description="for grasp_model='centroid': the offset "
                                                                         "along the viewing ray (m, into the hand)")
    smooth_frames: int = Field(5, ge=1, le=31, description="grasp points are averaged over this many consecutive "
                                                          "frames (odd; 1 = off)")
    reject_static: bool = Field(True, description="with a still camera, ignore skin-coloured things whose depth never "
                                                  "changes (the video's median depth): objects, not hands")
    static_depth_m: float = Field(0.012, ge=0.001, le=0.2, description="a pixel within this of the median depth "
                                                                       "is static (m)")
    keep_masks: bool = Field(True, description="return each frame's full-size hand mask (H*W bytes per frame; "
                                               "turn off for long videos)")


    @field_validator("prior_hue_deg", "prior_saturation")
    @classmethod
    def _check_range(cls, v: tuple[float, float], info) -> tuple[float, float]:
        lo, hi = v
        limits = (-90.0, 90.0) if info.field_name == "prior_hue_deg" else (0.0, 1.0)
        if not (limits[0] <= lo < hi <= limits[1]):
            raise ValueError(f"{info.field_name} must be (low, high) with {limits[0]} <= low < high <= {limits[1]}, "
                             f"got {v}")
        return v


@dataclass
class HandDetection:
    """One hand in one frame.

    box: (4,) [x0, y0, x1, y1] pixels (x1, y1 exclusive). score: confidence in [0, 1].
    handedness: "left" / "right" / None. keypoints: (21, 2) [u, v] pixels in MediaPipe order, or None.
    mask: (H, W) bool, the hand's pixels (forearm excluded), or None.
    grasp_point_camera: (3,) metres, camera optical frame: the hand's grasp point (inside the palm at the
    finger roots), or None.
    """

    box: np.ndarray
    score: float
    handedness: str | None = None
    keypoints: np.ndarray | None = None
    mask: np.ndarray | None = None
    grasp_point_camera: np.ndarray | None = None


# ------------------------------------------------------------------------------------------------
# helpers shared by all detectors
# ------------------------------------------------------------------------------------------------

def box_from_keypoints(keypoints: np.ndarray, width: int, height: int, pad: float = 0.1) -> np.ndarray | None:
    """[x0, y0, x1, y1] pixels around finite ``keypoints`` (K, 2), widened by ``pad`` x its larger side, clipped."""
    kp = np.asarray(keypoints, dtype=float).reshape(-1, 2)
    kp = kp[np.all(np.isfinite(kp), axis=1)]
    if len(kp) < 2:
        return None
    lo, hi = kp.min(axis=0), kp.max(axis=0)
    m = pad * float(max(hi - lo))
    box = np.array([lo[0] - m, lo[1] - m, hi[0] + m + 1, hi[1] + m + 1])
    return _clip_box(box, width, height)


def _clip_box(box: np.ndarray, width: int, height: int) -> np.ndarray | None:
    b = np.array([np.clip(box[0], 0, width), np.clip(box[1], 0, height),
                  np.clip(box[2], 0, width), np.clip(box[3], 0, height)], dtype=float)
    if b[2] <= b[0] or b[3] <= b[1]:
        return None
    return b


def lift_box_center(depth: np.ndarray | None, K: np.ndarray, box: np.ndarray,
                    uv: np.ndarray | None = None) -> np.ndarray | None:
    """The thesis baseline: camera-frame point (m) at the box centre (or pixel ``uv``) lifted with robust depth."""
    if depth is None:
        return None
    u, v = (0.5 * (box[0] + box[2]), 0.5 * (box[1] + box[3])) if uv is None else (float(uv[0]), float(uv[1]))
    z = robust_depth(depth, u, v, radius=4, box=box)
    if z is None:
        return None
    return np.array([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])


def _keypoint_grasp_pixel(kp: np.ndarray) -> np.ndarray | None:
    """Pixel of the grasp point from MediaPipe keypoints: the finger roots (MCPs 5, 9, 13, 17) towards the wrist."""
    pts = kp[[5, 9, 13, 17]]
    ok = np.all(np.isfinite(pts), axis=1)
    if not ok.any():
        return None
    mcp = pts[ok].mean(axis=0)
    wrist = kp[0]
    return mcp if not np.all(np.isfinite(wrist)) else 0.8 * mcp + 0.2 * wrist


# ------------------------------------------------------------------------------------------------
# imported results
# ------------------------------------------------------------------------------------------------

def _bad(path: Path, what: str) -> HandResultsError:
    return HandResultsError(f"{path.name}: {what} (see the format in studio/perception/hands.py's docstring)")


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
                         grasp_point_camera=gp)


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
    except Exception as e:   # noqa: BLE001 - any unreadable archive is the user's file problem
        raise _bad(path, f"cannot be read as an .npz archive ({type(e).__name__}); save it with numpy.savez") from None
    if "boxes" not in files and "keypoints" not in files:
        raise _bad(path, f"has no 'boxes' array (found {sorted(files)}); save boxes=(N, 4) with NaN rows for no hand")
    try:
        boxes = np.asarray(z["boxes"], dtype=float) if "boxes" in files else np.full((n_frames, 4), np.nan)
        kps = np.asarray(z["keypoints"], dtype=float) if "keypoints" in files else None
        scores = np.asarray(z["scores"], dtype=float) if "scores" in files else None
        hands = np.asarray(z["handedness"]).astype(str) if "handedness" in files else None
    except (ValueError, TypeError) as e:
        raise _bad(path, f"arrays must be numeric ({e})") from None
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
# ------------------------------------------------------------------------------------------------

_S = 2   # working resolution: full / _S

#: Grasp-point offset model (m): offset [along ray, along the hand axis, lateral] = x @ _GRASP_W with the
#: features x of ``_Builtin._grasp_features``; least squares on contact-window frames of synthetic
#: tuning seeds 100-111 (and 112-117 for pick_place and tongs), ridge 1e-3, never on the benchmark seeds 0-4.
#: Leave-one-video-out RMS on those seeds (single frames): box_open 21 mm, pick_place 6.5 mm, tongs 16.5 mm.
_GRASP_W = np.array([
    [0.06033, -0.04451, -0.01416],
    [0.03242, -0.03889, -0.0054],
    [0.00094, 0.01195, -0.00486],
    [-0.0073, 0.01859, 0.01821],
    [0.01387, -0.01771, -0.0133],
    [0.01021, -0.0135, 0.01141],
    [-0.00868, -0.01234, 0.00483],
    [0.00112, 0.00901, -0.00197],
    [-0.01405, -0.01105, -0.00197],
    [0.00386, -0.0049, -0.00073],
    [0.01153, 0.00332, -0.00293],
])


@dataclass
class _Table:
    """Table plane in the camera frame (n . p + d = height) and its extent as a grid in plane coordinates."""

    n: np.ndarray
    d: float
    e1: np.ndarray
    e2: np.ndarray
    origin: np.ndarray       # (2,) plane coords of grid cell (0, 0)
    cell: float
    zone: np.ndarray         # (gh, gw) uint8, 1 = over the (widened) table
    inlier_fraction: float   # of valid working-resolution pixels within 1.5 cm of the plane
    # per working-resolution pixel: its viewing ray (z = 1) . n, . e1, . e2 (set by _Builtin._set_table)
    ray_n: np.ndarray | None = None
    ray_e1: np.ndarray | None = None
    ray_e2: np.ndarray | None = None
    version: int = 0         # 1, 2, ... in the order the detector fitted its planes


@dataclass
class _Prepared:
    """One frame's part of the built-in detector that does not depend on the tracking (``_Builtin.prepare``).

    z: working-resolution depth (m, NaN = none) or None; table: the plane
    the masks were made with; comps / plausible: the frame's components (largest first) and those of a
    plausible hand size; lab: their label image; guess / hand: the blob presumed chosen and its hand.
    """

    z: np.ndarray | None
    table: "_Table | None"
    comps: list = field(default_factory=list)
    plausible: list = field(default_factory=list)
    lab: np.ndarray | None = None
    guess: dict | None = None
    hand: "_HandPart | None" = None
    seconds: float = 0.0
    has_z: bool = False
    table_version: int = -1

    def slim(self) -> "_Prepared":
        """Without the images (what a worker process sends back): enough for the tracker's choice and the
        guessed hand; ``_Builtin.finish`` prepares the frame again should it need more."""
        return _Prepared(z=None, table=None, comps=self.comps, plausible=self.plausible, lab=None,
                         guess=self.guess, hand=self.hand, seconds=self.seconds, has_z=self.has_z,
                         table_version=self.table_version)


@dataclass
class _HandPart:
    """The hand cut from a chosen blob: box (full-image px), grasp point (camera, m) or None, full-size mask
    or None, its pixel count (working resolution), metres per working pixel, and the merged blob's box
    (working px) the tracker follows."""

    box: np.ndarray
    grasp: np.ndarray | None
    mask: np.ndarray | None
    n_px: int
    mpp: float
    blob_box: np.ndarray


def _hull_zone(a: np.ndarray, b: np.ndarray, margin: float, cell: float = 0.01):
    lo = np.array([a.min(), b.min()]) - margin - cell
    hi = np.array([a.max(), b.max()]) + margin + cell
    gw, gh = int(np.ceil((hi[0] - lo[0]) / cell)) + 1, int(np.ceil((hi[1] - lo[1]) / cell)) + 1
    zone = np.zeros((gh, gw), np.uint8)
    pts = np.empty((len(a), 2), np.float32)          # grid units (the float64 values rounded, as astype does)
    pts[:, 0] = (a - lo[0]) / cell
    pts[:, 1] = (b - lo[1]) / cell
    hull = cv2.convexHull(_hull_candidates(pts)).astype(np.int32)
    cv2.fillConvexPoly(zone, hull, 1)
    r = int(round(margin / cell))
    if r > 0:
        zone = cv2.dilate(zone, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1)))
    return lo, zone


def _hull_candidates(pts: np.ndarray) -> np.ndarray:
    """``pts`` (N, 2) without points strictly inside the convex polygon of their extreme points (min/max
    of x, y, x + y, x - y; Akl-Toussaint): they cannot be on the convex hull, which is therefore the same
    (an order of magnitude fewer points for cv2.convexHull). Points within a small margin of that
    polygon's edges are kept."""
    if len(pts) < 64:
        return pts
    x, y = pts[:, 0].astype(np.float64), pts[:, 1].astype(np.float64)
    xpy, xmy = x + y, x - y
    idx = [int(np.argmin(x)), int(np.argmax(x)), int(np.argmin(y)), int(np.argmax(y)),
           int(np.argmin(xpy)), int(np.argmax(xpy)), int(np.argmin(xmy)), int(np.argmax(xmy))]
    ext = pts[sorted(set(idx))]
    if len(ext) < 3:
        return pts
    poly = cv2.convexHull(ext).reshape(-1, 2).astype(np.float64)
    if len(poly) < 3:
        return pts
    q0, q1 = poly, np.roll(poly, -1, axis=0)
    e = q1 - q0
    area2 = float(np.sum(q0[:, 0] * q1[:, 1] - q1[:, 0] * q0[:, 1]))       # > 0: counter-clockwise (x right, y up)
    sign = 1.0 if area2 > 0 else -1.0
    eps = 1e-6 * (1.0 + float(np.abs(poly).max())) ** 2
    inside = np.ones(len(pts), bool)
    side, t = np.empty(len(pts)), np.empty(len(pts))
    for (ex, ey), (ox, oy) in zip(e, q0):
        np.subtract(y, oy, out=side)             # side = ex * (y - oy) - ey * (x - ox), in place
        side *= ex
        np.subtract(x, ox, out=t)
        t *= ey
        side -= t
        inside &= (side > eps) if sign > 0 else (side < -eps)      # sign * side > eps
    return pts[~inside]


def _nanmedian0(a: np.ndarray) -> np.ndarray:
    """``np.nanmedian(a, axis=0)`` (same values, same dtype; NaN where a column is all NaN) by one sort,
    ~4x faster than numpy's masked-array route for a few frames."""
    s = np.sort(a, axis=0)                          # NaN sorts last
    n = np.count_nonzero(~np.isnan(a), axis=0)
    lo = np.take_along_axis(s, np.maximum((n - 1) // 2, 0)[None], 0)[0]
    hi = np.take_along_axis(s, (n // 2)[None], 0)[0]
    out = np.where(n % 2 == 1, lo, (lo + hi) / a.dtype.type(2))
    out[n == 0] = np.nan
    return out


def _mean0(a: np.ndarray) -> np.ndarray:
    """``a.mean(axis=0)`` of an (N, k) float64 array, bit for bit (the same running column sums, the same
    division), ~4x faster for a few thousand rows: numpy's axis-0 reduction steps through k-wide rows."""
    return np.einsum("ij->j", a) / len(a)


def _cov0(a: np.ndarray) -> np.ndarray:
    """``np.cov(a.T)``: the (k, k) covariance of the rows of ``a`` (N, k), bit for bit (the same centring,
    the same BLAS product, the same 1 / (N - 1) factor) without np.cov's generic argument handling."""
    c = a - _mean0(a)
    out = np.dot(c.T, c)
    out *= np.true_divide(1, len(a) - 1)
    return out


def _median1(a: np.ndarray) -> float:
    """``float(np.median(a))`` of a 1-D array without NaN, bit for bit (the middle order statistic(s) of one
    partition, a pair averaged in the array's precision) without np.median's generic handling."""
    n = len(a)
    h = n // 2
    if n % 2:
        return float(np.partition(a, h)[h])
    p = np.partition(a, (h - 1, h))
    return float((p[h - 1] + p[h]) / 2)


def _components(mask: np.ndarray) -> tuple[int, np.ndarray | None, np.ndarray | None]:
    """``cv2.connectedComponentsWithStats(mask, connectivity=8)``'s count, labels (``mask``'s shape) and
    stats (rows 1.. as there; row 0, the background, is not) computed on the bounding box of ``mask``'s
    pixels only, its corner rounded down to even coordinates (the algorithm scans 2 x 2 blocks from the
    corner: the same blocks, so the same labels), with 16-bit labels when they cannot overflow."""
    x, y, w, h = cv2.boundingRect(mask)
    if w == 0:
        return 1, None, None
    x0, y0 = x - x % 2, y - y % 2
    sub = mask[y0:y + h, x0:x + w]
    most = ((sub.shape[0] + 1) // 2) * ((sub.shape[1] + 1) // 2) + 1     # isolated pixels, 8-connected
    ltype = cv2.CV_16U if most < 65535 else cv2.CV_32S
    nlab, sub_lab, stats, _ = cv2.connectedComponentsWithStats(sub, connectivity=8, ltype=ltype)
    lab = np.zeros(mask.shape, sub_lab.dtype)
    lab[y0:y + h, x0:x + w] = sub_lab
    stats[:, 0] += x0
    stats[:, 1] += y0
    return nlab, lab, stats


def _mahalanobis2(d: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """``np.einsum("...i,ij,...j->...", d, inv, d)`` for 2-vectors ``d`` (..., 2), bit for bit (the same
    products, summed in the same order) in a few whole-array operations instead of einsum's 3-operand loop."""
    d0, d1 = d[..., 0], d[..., 1]
    return (((d0 * inv[0, 0]) * d0 + (d0 * inv[0, 1]) * d1) + (d1 * inv[1, 0]) * d0) + (d1 * inv[1, 1]) * d1


def _chroma(hue_deg: np.ndarray, sat: np.ndarray) -> np.ndarray:
    """(..., 2) chroma-plane coordinates sat * (cos hue, sin hue): pale colours sit close together whatever
    their (then unreliable) hue, unlike in (hue, saturation)."""
    h = np.radians(hue_deg)
    return np.stack([sat * np.cos(h), sat * np.sin(h)], axis=-1)


class _SkinModel:
    """A Gaussian in the chroma plane (``_chroma``) with a Mahalanobis gate, as a (180, 256) HSV lookup table.

    ``mean``: (2,) chroma of the skin; ``hue_deg``/``sat``: the same in polar form; ``cov``: (2, 2).
    """

    def __init__(self, mean: np.ndarray, cov: np.ndarray, sigma: float, min_value: int):
        self.mean, self.cov = np.asarray(mean, float), np.asarray(cov, float)
        self.hue_deg = float(np.degrees(np.arctan2(self.mean[1], self.mean[0])))
        self.sat = float(np.hypot(*self.mean))
        h = np.arange(180, dtype=np.float64)[:, None] * 2.0          # degrees
        s = np.arange(256, dtype=np.float64)[None, :] / 255.0
        d = _chroma(np.broadcast_to(h, (180, 256)), np.broadcast_to(s, (180, 256))) - self.mean
        inv = np.linalg.pinv(self.cov)
        m2 = _mahalanobis2(d, inv)
        self.lut = np.where(m2 <= sigma**2, 255.0, 0.0).astype(np.float32)
        self.lut_flat = (self.lut > 0).ravel()       # bool, index 256 * H + S
        self.min_value = int(min_value)

    def mask(self, hsv: np.ndarray) -> np.ndarray:
        """bool mask of skin pixels of an HSV (OpenCV 8-bit, H in 0..179) image."""
        bp = cv2.calcBackProject([hsv], [0, 1], self.lut, [0, 180, 0, 256], 1)
        return (bp > 0) & (hsv[..., 2] >= self.min_value)

    def mask_px(self, px: np.ndarray) -> np.ndarray:
        """:meth:`mask` of (N, 3) HSV pixels: (N,) bool, the same values (a lookup per pixel)."""
        return self.lut_flat[px[:, 0].astype(np.intp) * 256 + px[:, 1]] & (px[:, 2] >= self.min_value)


def _prior_mask(hsv: np.ndarray, st: HandSettings) -> np.ndarray:
    hdeg = hsv[..., 0].astype(np.int16) * 2
    lo, hi = st.prior_hue_deg
    hdeg = np.where(hdeg > 180, hdeg - 360, hdeg)
    s = hsv[..., 1]
    return ((hdeg >= lo) & (hdeg <= hi) & (s >= st.prior_saturation[0] * 255) & (s <= st.prior_saturation[1] * 255)
            & (hsv[..., 2] >= st.min_value))


def _fit_skin(hsv_pixels: np.ndarray, st: HandSettings) -> _SkinModel | None:
    """Robust Gaussian (chroma plane) around the densest colour of seed pixels (N, 3) HSV."""
    if len(hsv_pixels) < 150:
        return None
    X = _chroma(hsv_pixels[:, 0].astype(np.float64) * 2.0, hsv_pixels[:, 1].astype(np.float64) / 255.0)
    hist, xe, ye = np.histogram2d(X[:, 0], X[:, 1], bins=[40, 40], range=[[-0.2, 0.8], [-0.3, 0.7]])
    hist = cv2.GaussianBlur(hist.astype(np.float32), (5, 5), 1.0)
    i, j = np.unravel_index(int(np.argmax(hist)), hist.shape)
    mu = np.array([0.5 * (xe[i] + xe[i + 1]), 0.5 * (ye[j] + ye[j + 1])])
    cov = np.diag([0.08**2, 0.08**2])
    for _ in range(6):
        d = X - mu
        m2 = _mahalanobis2(d, np.linalg.pinv(cov))   # pinv: a flat-coloured hand has a singular spread
        sel = X[m2 <= 2.5**2]
        if len(sel) < 50:
            break
        mu = _mean0(sel)
        # the gate keeps a 2.5-sigma core; rescale its covariance to the full Gaussian's
        cov = _cov0(sel) * 1.25 + np.diag([1e-9, 1e-9])
    # floor: shading and highlights spread a skin's colour more than a few frames show
    cov = cov + np.eye(2) * st.skin_min_sigma**2
    return _SkinModel(mu, cov, st.skin_sigma, st.min_value)


class _Builtin:
    """State of the built-in detector over one video (plane, colour model, tracking)."""

    def __init__(self, bundle, st: HandSettings, frames: Sequence[int]):
        self.b, self.st = bundle, st
        self.W, self.H = bundle.meta.width, bundle.meta.height
        self.w, self.h = (self.W + _S - 1) // _S, (self.H + _S - 1) // _S
        K = np.asarray(bundle.meta.K, float)
        self.K = K
        # working-resolution intrinsics (pixel centres at _S*x + (_S-1)/2 ... we sample every _S-th pixel)
        self.Kw = np.array([[K[0, 0] / _S, 0, K[0, 2] / _S], [0, K[1, 1] / _S, K[1, 2] / _S], [0, 0, 1.0]])
        v, u = np.mgrid[0:self.h, 0:self.w].astype(np.float64)
        self.ray = np.stack([(u * _S - K[0, 2]) / K[0, 0], (v * _S - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
        self.ray_flat = self.ray.reshape(-1, 3)     # a view: row v * w + u is ray[v, u]
        # the full-image pixel (flat index) each working pixel samples, as the nearest resize picks it
        self.src_px = cv2.resize(np.arange(self.H * self.W, dtype=np.int32).reshape(self.H, self.W), (self.w, self.h),
                                 interpolation=cv2.INTER_NEAREST).ravel().astype(np.intp)
        self.warnings: list[str] = []
        self.frames = list(frames)
        self.use_depth = bundle.has_depth
        self.table: _Table | None = None
        self.bg: np.ndarray | None = None       # temporal median colour (no-depth mode, still camera)
        self.z_bg: np.ndarray | None = None     # temporal median depth (still camera)
        self.model: _SkinModel | None = None
        self.last: dict | None = None
        self.kernel3 = np.ones((3, 3), np.uint8)
        self.times: list[float] = []      # seconds per detect(), excluding reading the frame
        self._refits = 0
        self._n_checked = 0
        self._versions = 0
        self._depth_memo: dict[int, np.ndarray | None] | None = None    # set-up only: frames read more than once

    # -- per-video set-up --------------------------------------------------------------------
    def _small_depth(self, i: int) -> np.ndarray | None:
        """Working-resolution depth (m, NaN = none): every _S-th pixel of the stored depth."""
        memo = self._depth_memo
        if memo is not None:
            if i not in memo:
                memo[i] = self._read_small_depth(i)
            return memo[i]
        return self._read_small_depth(i)

    def _read_small_depth(self, i: int) -> np.ndarray | None:
        raw = self.b.depth_raw(i) if hasattr(self.b, "depth_raw") else None
        if raw is None:
            d = self.b.depth(i)
            return None if d is None else cv2.resize(d, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
        r = cv2.resize(raw, (self.w, self.h), interpolation=cv2.INTER_NEAREST)   # = raw[::_S, ::_S]
        z = np.multiply(r, np.float32(self.b.meta.depth_scale), dtype=np.float32)
        np.copyto(z, np.float32(np.nan), where=r == 0)
        return z

    def _small_hsv(self, i: int, rgb: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Working-resolution RGB and HSV images of frame ``i`` (of its colour ``rgb`` when given)."""
        # nearest sampling: the same pixels as the depth samples (an area average mixes edges)
        small = cv2.resize(self.b.color(i) if rgb is None else rgb, (self.w, self.h), interpolation=cv2.INTER_NEAREST)
        return small, cv2.cvtColor(small, cv2.COLOR_RGB2HSV)

    def _hsv_at(self, rgb: np.ndarray, fi: np.ndarray) -> np.ndarray:
        """(N, 3) HSV (OpenCV 8-bit) of the working pixels ``fi`` (flat indices) of the full-size RGB frame
        ``rgb``: the values of :meth:`_small_hsv`'s image there (a per-pixel conversion of the same samples)."""
        if len(fi) == 0:
            return np.zeros((0, 3), np.uint8)
        px = np.ascontiguousarray(rgb).reshape(-1, 3).take(self.src_px[fi], axis=0)
        return cv2.cvtColor(px.reshape(1, -1, 3), cv2.COLOR_RGB2HSV).reshape(-1, 3)     # one row: SIMD

    def _fit_table(self, depths: list[np.ndarray], T_wc: np.ndarray) -> _Table | None:
        K = self.Kw     # the depths are working-resolution images
        plane = table_plane(depths, K, T_wc, step=2)
        if plane is not None:
            R, t = T_wc[:3, :3], T_wc[:3, 3]
            n = R.T @ plane.normal
            d = float(plane.normal @ t + plane.d)
        else:
            # no horizontal plane in world terms (unknown extrinsics?): of the large planes, the one that
            # faces the camera and is most "below" it (normal towards image-up, -y), as a table is
            pts = np.concatenate([depth_to_points(x, K, 4).reshape(-1, 3) for x in depths])
            pts = pts[np.isfinite(pts[:, 2])]
            if len(pts) > 20000:
                pts = pts[np.random.default_rng(0).choice(len(pts), 20000, replace=False)]
            total, rest, best = len(pts), pts, None
            for _ in range(3):
                fit = fit_plane_ransac(rest, 0.01, 150)
                if fit is None:
                    break
                n_, d_, mask = fit
                if d_ < 0:   # orient so that the camera (origin) is on the positive side
                    n_, d_ = -n_, -d_
                frac = mask.sum() / max(1, total)
                if frac >= 0.1 and -n_[1] > 0.5 and (best is None or -n_[1] > -best[0][1]):
                    best = (n_, d_)
                rest = rest[~mask]
                if len(rest) < 100:
                    break
            if best is None:
                return None
            n, d = best
        n = n / np.linalg.norm(n)
        e1 = np.cross(n, [0.0, 0.0, 1.0])
        if np.linalg.norm(e1) < 1e-6:
            e1 = np.cross(n, [1.0, 0.0, 0.0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        A, B, fr = [], [], []
        for x in depths:
            z = x.astype(np.float64)
            P = z[..., None] * self.ray
            h = P @ n + d
            ok = np.isfinite(h)
            inl = ok & (np.abs(h) < 0.012)
            fr.append(inl.sum() / max(1, ok.sum()))
            P_in = P[inl]
            A.append(P_in @ e1)
            B.append(P_in @ e2)
        a, bb = np.concatenate(A), np.concatenate(B)
        if len(a) < 100:
            return None
        origin, zone = _hull_zone(a, bb, self.st.table_margin_m)
        return _Table(n=n, d=d, e1=e1, e2=e2, origin=origin, cell=0.01, zone=zone,
                      inlier_fraction=float(np.median(fr)))

    def setup(self) -> None:
        """Table plane, static depth and skin model of the video (each sampled depth frame read once)."""
        self._depth_memo = {}
        try:
            self._setup()
        finally:
            self._depth_memo = None

    def _setup(self) -> None:
        st, fr = self.st, self.frames
        n = len(fr)
        T_wc = np.asarray(self.b.meta.T_world_camera, float)
        if self.use_depth:
            idx = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(st.plane_frames, n)).astype(int))]
            depths = [self._small_depth(i) for i in idx]
            self._set_table(self._fit_table(depths, T_wc))
            if self.table is None:
                self.warnings.append("hands: no table plane found in the depth frames; detecting hands from skin "
                                     "colour alone (boxes only, no grasp point); keep the table in view")
                self.use_depth = False
        else:
            self.warnings.append("hands: the bundle has no depth; detecting hands from skin colour alone "
                                 "(boxes only, no grasp points); add depth/ for reliable hands")
        idx = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(st.model_frames, n)).astype(int))]
        hsvs = [self._small_hsv(i) for i in idx]
        if not self.use_depth and len(idx) >= 3:
            stack = np.stack([h[0] for h in hsvs])
            bg = np.median(stack, axis=0).astype(np.uint8)
            diff = [np.abs(s.astype(np.int16) - bg).max(axis=2) > 30 for s in stack]
            if np.median([d.mean() for d in diff]) < 0.35:   # a still camera: the median is the background
                self.bg = bg
        if self.use_depth and st.reject_static and len(idx) >= 5:
            zs = np.stack([self._small_depth(i) for i in idx])
            with np.errstate(all="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                zbg = _nanmedian0(zs)
                moved = [np.nanmean(np.abs(zk - zbg) > 0.03) for zk in zs]
                # static: at the median depth in (nearly) every sampled frame, not only in most of them
                # (a hand resting at the start and the end of a demonstration is not static)
                always = np.mean(np.abs(zs - zbg) < st.static_depth_m, axis=0) >= 0.85
            if np.nanmedian(moved) < 0.2:        # a still camera: the median depth is the static scene
                self.z_bg = np.where(always, zbg, np.nan).astype(np.float32)
        self.model = self._learn_skin(idx, hsvs)
        if self.model is None and n > len(idx):
            # a hand seen only briefly: look at more frames (between the first ones)
            more = [fr[int(k)] for k in np.unique(np.linspace(0, n - 1, min(4 * st.model_frames, n)).astype(int))]
            more = [i for i in more if i not in set(idx)]
            self.model = self._learn_skin(idx + more, hsvs + [self._small_hsv(i) for i in more])
        if self.model is None:
            self.warnings.append("hands: nothing skin-coloured enters the view in the sampled frames, so no skin "
                                 "colour could be learnt and no hand is reported; a hand under coloured light or in "
                                 "gloves needs imported hand results (detector 'imported')")

    def _learn_skin(self, idx: list[int], hsvs: list) -> _SkinModel | None:
        """The video's skin model from foreground blobs inside the broad prior (preferably entering from the
        image border, as an arm does), or None when they are too few or not skin-like."""
        st = self.st
        seeds, loose = [], []
        for i, (_, hsv) in zip(idx, hsvs):
            px = hsv.reshape(-1, 3)
            fi = np.flatnonzero(self._foreground(i, hsv, moving=True))
            fi = fi[_prior_mask(px.take(fi, axis=0), st)]             # foreground pixels inside the prior
            cand = np.zeros((self.h, self.w), np.uint8)
            cand.ravel()[fi] = 1
            nlab, lab, stats = _components(cand)
            if nlab <= 1:
                continue
            x0, y0 = stats[1:, 0], stats[1:, 1]
            x1, y1 = x0 + stats[1:, 2], y0 + stats[1:, 3]
            border = (x0 <= 1) | (y0 <= 1) | (x1 >= self.w - 1) | (y1 >= self.h - 1)
            big = stats[1:, 4] >= max(20, st.min_blob_px // (_S * _S))
            lab_fi = lab.ravel()[fi]          # each candidate pixel's component (raster order, as hsv[mask])
            seeds.append(px.take(fi[np.concatenate([[False], border & big])[lab_fi]], axis=0))
            loose.append(px.take(fi[np.concatenate([[False], big])[lab_fi]], axis=0))
        seed = np.concatenate(seeds) if seeds else np.zeros((0, 3), np.uint8)
        if len(seed) < 300:
            seed = np.concatenate(loose) if loose else seed
        model = _fit_skin(seed, st) if len(seed) >= 300 else None
        if model is not None and not (st.prior_saturation[0] + 0.06 <= model.sat <= st.prior_saturation[1] and
                                      st.prior_hue_deg[0] + 5 <= model.hue_deg <= st.prior_hue_deg[1] - 5):
            model = None     # the densest seed colour sits at the prior's edge: white, yellow or red things
        return model

    # -- per frame -------------------------------------------------------------------------
    def _set_table(self, t: _Table | None) -> None:
        if t is not None:   # per-pixel ray . (n, e1, e2): heights and plane coordinates are z * map (+ d)
            self._versions += 1
            t.version = self._versions
            t.ray_n = (self.ray @ t.n).astype(np.float32)
            t.ray_e1 = (self.ray @ t.e1).astype(np.float32)
            t.ray_e2 = (self.ray @ t.e2).astype(np.float32)
        self.table = t

    @staticmethod
    def _heights(z: np.ndarray, t: _Table) -> np.ndarray:
        return z * t.ray_n + np.float32(t.d)

    def _foreground(self, i: int, hsv: np.ndarray | None, z: np.ndarray | None = None,
                    table: _Table | None = None, moving: bool = False) -> np.ndarray:
        """bool (h, w) foreground: above ``table`` (default: the current one) over its extent (depth), or
        differing from the background (``hsv``: the working-resolution image; not needed with depth). ``moving``: without the pixels at the still scene's depth (within
        ``static_depth_m`` of ``z_bg``: objects that never move), tested at the foreground's pixels only."""
        st = self.st
        if self.use_depth:
            z = self._small_depth(i) if z is None else z
            t = self.table if table is None else table
            h = self._heights(z, t)
            fg = (h > st.min_height_m) & (h < st.max_height_m)
            fi = np.flatnonzero(fg)        # flat indices: faster than 2-D fancy indexing, same pixels
            if len(fi):
                zz = z.ravel()[fi]
                ga = ((zz * t.ray_e1.ravel()[fi] - t.origin[0]) / t.cell).astype(np.int64)
                gb = ((zz * t.ray_e2.ravel()[fi] - t.origin[1]) / t.cell).astype(np.int64)
                gh, gw = t.zone.shape
                inside = (ga >= 0) & (gb >= 0) & (ga < gw) & (gb < gh)
                ok = np.zeros(len(fi), bool)
                ok[inside] = t.zone.ravel()[gb[inside] * gw + ga[inside]] > 0
                if moving and self.z_bg is not None:
                    ok &= ~(np.abs(zz - self.z_bg.ravel()[fi]) < st.static_depth_m)     # NaN: not static
                fg.ravel()[fi[~ok]] = False
            return fg
        if self.bg is not None:
            small = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
            return np.abs(small.astype(np.int16) - self.bg).max(axis=2) > 30
        return np.ones((self.h, self.w), bool)

    def _check_plane(self, z: np.ndarray) -> None:
        """Refit the table when the camera moved (the plane explains far fewer pixels than when fitted)."""
        hh = z[::4, ::4] * self.table.ray_n[::4, ::4] + self.table.d
        ok = np.isfinite(hh)
        if ok.sum() < 100:
            return
        frac = float((np.abs(hh[ok]) < 0.015).mean())
        if frac < 0.5 * self.table.inlier_fraction and self._refits < 1000:
            new = self._fit_table([z], np.asarray(self.b.meta.T_world_camera, float))
            self._refits += 1
            if new is not None:
                self._set_table(new)

    # The per-frame work is split so that everything but the tracking can run in worker threads
    # (:func:`detect_hands` with ``threads`` > 1): ``prepare`` (read, masks, components, and the hand of the
    # blob the tracker will most likely choose) is a pure function of the frame, the table plane and the
    # per-video models; ``finish`` (the plane check, the tracker's choice, its state) runs in frame order
    # and recomputes whatever ``prepare`` guessed wrong, so the result is the same either way.
    def prepare(self, i: int, table: _Table | None = None, predict: bool = True) -> "_Prepared":
        """Frame ``i``'s masks and blobs with ``table`` (default: the current plane), and with ``predict``
        the hand of the largest plausible blob (the tracker's usual choice)."""
        t0 = time.perf_counter()
        table = self.table if table is None else table
        z = self._small_depth(i) if self.use_depth else None
        p = _Prepared(z=z, table=table, has_z=z is not None, table_version=-1 if table is None else table.version)
        self._blobs(i, p, self.b.color(i))
        if predict and p.plausible:
            p.guess = max(p.plausible, key=lambda c: c["area"])
            p.hand = self._hand(p, p.guess)
        p.seconds = time.perf_counter() - t0
        return p

    def _blobs(self, i: int, p: "_Prepared", rgb: np.ndarray) -> None:
        """Candidate hand pixels of frame ``i`` (full-size colour ``rgb``) and their plausible components
        (sets ``p``'s fields)."""
        st, z = self.st, p.z
        hsv = None if self.use_depth else self._small_hsv(i, rgb)[1]       # colour foreground: the whole image
        fg = self._foreground(i, hsv, z, p.table, moving=True)
        if z is not None:
            near = cv2.dilate(fg.view(np.uint8), self.kernel3, iterations=2) > 0
            fg |= np.isnan(z) & near
        fi = np.flatnonzero(fg)          # where a skin-coloured pixel is a candidate: look up only there
        cand = np.zeros((self.h, self.w), np.uint8)
        cand.ravel()[fi[self.model.mask_px(self._hsv_at(rgb, fi))]] = 1
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, self.kernel3)
        p.comps, p.plausible, p.lab = [], [], None
        nlab, lab, stats = _components(cand)
        if nlab <= 1:
            return
        min_px = max(8, st.min_blob_px // (_S * _S))
        order = [k for k in np.argsort(-stats[1:, 4]) + 1 if stats[k, 4] >= min_px][:8]
        comps = []
        for k in order:
            x, y, w, h, area = stats[k]
            zc = None
            if z is not None:
                sub = z[y:y + h, x:x + w][lab[y:y + h, x:x + w] == k]
                sub = sub[np.isfinite(sub)]
                zc = _median1(sub) if len(sub) >= 5 else None
                if zc is None:
                    continue
                mpp = zc / self.Kw[0, 0]
                area_m2 = area * mpp * mpp
            else:
                mpp = None
                area_m2 = None
            comps.append(dict(k=int(k), box=np.array([x, y, x + w, y + h], float), area=int(area), z=zc, mpp=mpp,
                              area_m2=area_m2))
        plausible = [c for c in comps if c["area_m2"] is None or st.min_area_m2 <= c["area_m2"] <= st.max_area_m2]
        if z is None:
            plausible = [c for c in comps if c["area"] * _S * _S >= 4 * st.min_blob_px]
        p.comps, p.plausible, p.lab = comps, plausible, lab

    def finish(self, i: int, p: "_Prepared") -> HandDetection | None:
        """The hand in frame ``i`` from its :meth:`prepare` output; updates the tracking state (frame order)."""
        if p.has_z:
            self._n_checked += 1
            if self._n_checked % 10 == 1:
                self._check_plane(p.z if p.z is not None else self._small_depth(i))
        if p.table_version != (-1 if self.table is None else self.table.version):
            p = self.prepare(i, predict=False)      # prepared with a plane refitted since: redo with this one
        det = self._choose(i, p)
        self.times.append(p.seconds)
        return det

    def worker_state(self) -> dict:
        """What a worker process needs to :meth:`prepare` frames as this detector does (after :meth:`setup`)."""
        return {"st": self.st, "frames": self.frames, "use_depth": self.use_depth, "table": self.table,
                "bg": self.bg, "z_bg": self.z_bg, "model": self.model, "cv2_threads": cv2.getNumThreads()}

    def load_state(self, state: dict) -> None:
        """The set-up of another detector (:meth:`worker_state`), instead of :meth:`setup`."""
        if cv2.getNumThreads() != state["cv2_threads"]:     # the same OpenCV code paths as the caller's
            cv2.setNumThreads(state["cv2_threads"])
        self.use_depth, self.bg, self.z_bg, self.model = state["use_depth"], state["bg"], state["z_bg"], state["model"]
        self.table = state["table"]

    def detect(self, i: int) -> HandDetection | None:
        """The hand in frame ``i`` (or None); updates the tracking state."""
        if self.model is None:
            return None
        return self.finish(i, self.prepare(i, predict=False))

    def _choose(self, i: int, p: "_Prepared") -> HandDetection | None:
        st = self.st
        plausible = p.plausible
        if not plausible:
            return None
        chosen = None
        if self.last is not None:
            gap = max(1, abs(i - self.last["frame"]))
            if gap <= 10:
                lb = self.last["blob_box"]
                mpp = self.last["mpp"] or (1.0 / 300.0)
                gate_px = st.track_gate_m * gap / mpp
                near = []
                for c in plausible:
                    b = c["box"]
                    dx = max(0.0, max(lb[0] - b[2], b[0] - lb[2]))
                    dy = max(0.0, max(lb[1] - b[3], b[1] - lb[3]))
                    if math.hypot(dx, dy) <= gate_px:
                        near.append(c)
                if near:
                    chosen = max(near, key=lambda c: c["area"])
        tracked = chosen is not None
        if chosen is None:
            chosen = max(plausible, key=lambda c: c["area_m2"] if c["area_m2"] is not None else c["area"])
        if p.guess is not None and chosen is p.guess:
            hp = p.hand
        elif p.lab is not None:
            hp = self._hand(p, chosen)
        else:       # prepared elsewhere without its images: again here (the same components, in the same order)
            full = self.prepare(i, predict=False)
            j = next(j for j, c in enumerate(p.plausible) if c is chosen)
            hp = self._hand(full, full.plausible[j])
        if hp is None:
            return None
        # confidence: visible hand area against a small hand's (~60 cm^2), lower for a blob not tracked
        area_m2 = hp.n_px * hp.mpp * hp.mpp if chosen["mpp"] else 0.006
        score = float(np.clip(area_m2 / 0.006, 0.0, 1.0)) * (1.0 if tracked else 0.8)
        self.last = dict(frame=i, blob_box=hp.blob_box, mpp=hp.mpp)
        return HandDetection(box=hp.box, score=score, handedness=None, keypoints=None, mask=hp.mask,
                             grasp_point_camera=hp.grasp)

    def _hand(self, p: "_Prepared", chosen: dict) -> "_HandPart | None":
        """The hand of blob ``chosen`` (pieces nearby merged in, forearm cut off) with its grasp point; None
        when too little of it is left. A pure function of the frame's blobs, the choice and the plane."""
        st, comps, lab, z = self.st, p.comps, p.lab, p.z
        min_px = max(8, st.min_blob_px // (_S * _S))
        # merge nearby pieces (a finger split off by the held object, the thumb behind a handle)
        ids = [chosen["k"]]
        mpp = chosen["mpp"] or (1.0 / 300.0)
        m_px = st.merge_distance_m / mpp
        box = chosen["box"].copy()
        for c in comps:
            if c is chosen:
                continue
            b = c["box"]
            dx = max(0.0, max(box[0] - b[2], b[0] - box[2]))
            dy = max(0.0, max(box[1] - b[3], b[1] - box[3]))
            if math.hypot(dx, dy) <= m_px and (c["z"] is None or chosen["z"] is None or abs(c["z"] - chosen["z"]) < 0.15):
                ids.append(c["k"])
                box = np.array([min(box[0], b[0]), min(box[1], b[1]), max(box[2], b[2]), max(box[3], b[3])])
        x0, y0, x1, y1 = box.astype(int)
        sub_lab = lab[y0:y1, x0:x1]
        blob = np.isin(sub_lab, ids) if len(ids) > 1 else sub_lab == ids[0]
        hand, axis_info, (vv, uu) = self._cut_forearm(blob, x0, y0, z, mpp)
        if len(uu) < min_px:
            return None
        # a sampled pixel u stands for full-resolution pixels _S*u - _S/2 + 1/2 .. _S*u + _S/2 - 1/2
        h2 = 0.5 * (_S - 1)
        hb = np.array([uu.min() * _S - h2, vv.min() * _S - h2, uu.max() * _S + h2 + 1, vv.max() * _S + h2 + 1])
        hb = np.clip(hb, 0.0, [self.W, self.H, self.W, self.H])
        gp = self._grasp_point(uu, vv, z, axis_info, p.table) if z is not None else None
        mask = None
        if st.keep_masks:
            if self.W == _S * self.w and self.H == _S * self.h:
                # nearest upsampling by _S of the crop only (what cv2.resize does to the whole image)
                mask = np.zeros((self.H, self.W), bool)
                mask[_S * y0:_S * y1, _S * x0:_S * x1] = cv2.resize(
                    hand.view(np.uint8), (_S * (x1 - x0), _S * (y1 - y0)), interpolation=cv2.INTER_NEAREST).view(bool)
            else:
                m_small = np.zeros((self.h, self.w), np.uint8)
                m_small[vv, uu] = 1
                mask = cv2.resize(m_small, (self.W, self.H), interpolation=cv2.INTER_NEAREST) > 0
        return _HandPart(box=hb, grasp=gp, mask=mask, n_px=len(uu), mpp=mpp, blob_box=box)

    def _profile(self, X: np.ndarray, z: np.ndarray | None, gu, gv, a: np.ndarray, binw: float = 2.0):
        """Bins along axis ``a`` (pixels, working image): bin of each pixel, counts, arc length S (m), width (m)."""
        t = X @ a
        kbin = np.floor((t - t.min()) / binw).astype(np.int64)
        nb = int(kbin.max()) + 1
        counts = np.bincount(kbin, minlength=nb).astype(np.float64)
        occupied = counts > 0
        cu = np.bincount(kbin, weights=X[:, 0], minlength=nb) / np.maximum(counts, 1)
        cv_ = np.bincount(kbin, weights=X[:, 1], minlength=nb) / np.maximum(counts, 1)
        zb = None
        if z is not None:
            fi = gv * self.w + gu                       # flat working-image indices (faster than 2-D fancy indexing)
            zz = z.ravel()[fi].astype(np.float64)
            okz = np.isfinite(zz)
            if not okz.all():                           # the pixels with a depth reading (usually all)
                kbin_z, zz, fi = kbin[okz], zz[okz], fi[okz]
            else:
                kbin_z = kbin
            zn = np.bincount(kbin_z, minlength=nb)
            if (zn > 0).sum() >= 2:
                zs = np.bincount(kbin_z, weights=zz, minlength=nb)
                good = zn > 0
                zb = np.interp(np.arange(nb), np.flatnonzero(good), zs[good] / zn[good])
        if zb is not None:
            mpp_b = zb / self.Kw[0, 0]
            P = np.stack([(cu * _S - self.K[0, 2]) / self.K[0, 0] * zb, (cv_ * _S - self.K[1, 2]) / self.K[1, 1] * zb,
                          zb], axis=1)
            idx = np.flatnonzero(occupied)
            step = np.zeros(nb)
            if len(idx) > 1:
                seg = np.linalg.norm(np.diff(P[idx], axis=0), axis=1)
                # a bin's length along the line: at least its length in the image, in metres
                step[idx[1:]] = np.maximum(seg, binw * mpp_b[idx[1:]] * np.diff(idx))
            S = np.cumsum(step)
            width = counts / binw * mpp_b            # metres across the axis, in the image plane
            # 3D width: spread of the bin's points across the blob's 3D axis (a palm seen obliquely is
            # foreshortened in the image but not in 3D): sqrt(12 * largest variance) (a plate's width)
            kz = kbin_z
            Q = zz[:, None] * self.ray_flat.take(fi, axis=0)
            Qc = Q - _mean0(Q)
            _, vecs = np.linalg.eigh(Qc.T @ Qc)
            q1, q2 = Qc @ vecs[:, 0], Qc @ vecs[:, 1]          # coordinates across the principal axis
            n_ = np.maximum(zn, 1).astype(np.float64)
            m1 = np.bincount(kz, q1, nb) / n_
            m2 = np.bincount(kz, q2, nb) / n_
            s11 = np.bincount(kz, q1 * q1, nb) / n_ - m1 * m1
            s22 = np.bincount(kz, q2 * q2, nb) / n_ - m2 * m2
            s12 = np.bincount(kz, q1 * q2, nb) / n_ - m1 * m2
            lam = 0.5 * (s11 + s22) + np.sqrt(np.maximum(0.25 * (s11 - s22) ** 2 + s12 ** 2, 0.0))
            w3 = np.sqrt(12.0 * np.maximum(lam, 0.0))
            width = np.where(zn >= 4, np.maximum(w3, width), width)
        else:
            # no depth: the forearm's width near the blob's thickest end is the metre stick (set by the caller)
            S = np.arange(nb) * binw
            width = counts / binw
            P = None
        return t, kbin, counts, S, width, zb is not None, P

    def _cut_forearm(self, blob: np.ndarray, x0: int, y0: int, z: np.ndarray | None, mpp: float):
        """The hand part of ``blob`` (crop at (x0, y0) of the working image) with the forearm cut off: that
        mask, the profile's details (None for a blob too small to cut) and the hand pixels' working-image
        rows and columns (raster order).

        The blob's principal axis gives a centre line; its length (arc length, metres via depth) and width
        per 2-pixel bin form a profile. The distal (hand) end is the end away from the image border where
        the blob enters, or else the wider end. The hand ends where, coming from the forearm, the profile
        first gets ``wrist_width_ratio`` x wider than the forearm, within the hand-length limits.
        """
        st = self.st
        vv, uu = np.nonzero(blob)
        gu, gv = uu + x0, vv + y0
        if len(uu) < 20:
            return blob, None, (gv, gu)
        P_bins = None
        X = np.stack([gu, gv], axis=1).astype(np.float64)
        c = _mean0(X)
        a = np.linalg.eigh(_cov0(X - c))[1][:, 1]
        _, kbin, counts, S, width, metric, P_bins = self._profile(X, z, gu, gv, a)
        occ = np.flatnonzero(counts >= 2)
        if len(occ) < 3:
            return blob, None, (gv, gu)
        lo_k, hi_k = int(occ[0]), int(occ[-1])
        if not metric:
            # lengths in units of the forearm: the narrower end's width is the forearm's
            q = max(1, (hi_k - lo_k) // 5)
            w_end = min(np.median(width[lo_k:lo_k + q + 1]), np.median(width[hi_k - q:hi_k + 1]))
            scale_px = st.forearm_width_m / max(float(w_end), 1e-6)
            S, width = S * scale_px, width * scale_px
        length = S[hi_k] - S[lo_k]
        border = (gu <= 1) | (gv <= 1) | (gu >= self.w - 2) | (gv >= self.h - 2)
        near_lo = near_hi = False
        if border.any():
            tb = S[kbin[border]] - S[lo_k]
            near_lo = bool(np.any(tb < 0.25 * length))
            near_hi = bool(np.any(tb > 0.75 * length))
        if length <= st.min_hand_length_m:
            distal_hi = near_lo
            D = (S[hi_k] - S) if distal_hi else (S - S[lo_k])
            return blob, dict(axis2d=a if distal_hi else -a, D=D[kbin], cut=float(length), length=float(length),
                              P=P_bins, Dbins=D, counts=counts, width=width), (gv, gu)
        if near_lo != near_hi:
            distal_hi = near_lo
        else:
            # the hand end is the wider one (palm + fingers + thumb against a forearm)
            L = min(0.12, 0.5 * length)
            w_lo = float(width[(S - S[lo_k] <= L) & (counts > 0)].mean())
            w_hi = float(width[(S[hi_k] - S <= L) & (counts > 0)].mean())
            distal_hi = w_hi >= w_lo
        D = (S[hi_k] - S) if distal_hi else (S - S[lo_k])      # distance from the distal end, m
        occ_b = counts > 0
        far = (D > st.max_hand_length_m + 0.02) & occ_b
        w_fa = float(np.median(width[far])) if far.sum() >= 4 else st.forearm_width_m
        w_fa = float(np.clip(w_fa, 0.75 * st.forearm_width_m, 1.5 * st.forearm_width_m))
        scale = float(np.clip(w_fa / st.forearm_width_m, 0.85, 1.2))     # hands vary about +-15 %
        lo_len, hi_len = st.min_hand_length_m * scale, st.max_hand_length_m * scale
        prox = (D >= length - 0.04) & occ_b
        if far.sum() < 4 and prox.any() and np.median(width[prox]) > st.wrist_width_ratio * w_fa:
            # the blob enters the image with a hand-wide end: the forearm is out of view, keep it all
            return blob, dict(axis2d=a if distal_hi else -a, D=D[kbin], cut=float(length), length=float(length),
                              P=P_bins, Dbins=D, counts=counts, width=width, w_fa=w_fa,
                              fore_u=gu[:0], fore_v=gv[:0], fore_D=D[kbin][:0]), (gv, gu)
        cut = None
        bins = np.flatnonzero((counts > 0) & (D <= hi_len) & (D >= lo_len))
        if len(bins):
            bins = bins[np.argsort(-D[bins])]          # from the forearm side towards the fingers
            wide = width[bins] > st.wrist_width_ratio * w_fa
            run, n_start = st.wrist_run, len(bins) - st.wrist_run + 1
            if n_start > 0:       # the first bin starting wrist_run wide bins in a row
                starts = wide[:n_start].copy()
                for r in range(1, run):
                    starts &= wide[r:r + n_start]
                hit = np.flatnonzero(starts)
                if len(hit):
                    cut = float(D[bins[hit[0]]])
        if cut is None:
            cut = st.hand_length_m * scale if length > hi_len else float(length) + 1.0
        keep = D <= cut
        hand = np.zeros_like(blob)
        sel = keep[kbin]
        hand[vv[sel], uu[sel]] = True
        fore = ~sel
        Dk = D[kbin]
        return hand, dict(axis2d=a if distal_hi else -a, D=Dk[sel], cut=float(cut), length=float(length),
                          P=P_bins, Dbins=D, counts=counts, width=width, w_fa=w_fa,
                          fore_u=gu[fore], fore_v=gv[fore], fore_D=Dk[fore]), (gv[sel], gu[sel])

    def _grasp_features(self, uu: np.ndarray, vv: np.ndarray, z: np.ndarray, info: dict | None,
                        table: "_Table | None"):
        """(centroid c, basis rows [ray, axis, lateral], features x) of the hand's depth points, or None.

        c: mean of the hand's back-projected points (m, camera frame); ray: unit viewing ray through c;
        axis: the image axis of the hand towards the fingers, as a camera-frame direction perpendicular to
        the ray; lateral = ray x axis. x = [1, table normal in the basis (3), local surface normal within
        3 cm of c in the basis (3), direction of the forearm next to the wrist in the basis (3; zeros when
        no forearm is seen), 1 if a forearm is seen else 0].
        """
        if len(uu) > 4000:      # ~2000-4000 points are plenty for a centroid and normals
            k = len(uu) // 2000
            uu, vv = uu[::k], vv[::k]
        fi = vv * self.w + uu
        zz = z.ravel()[fi].astype(np.float64)
        ok = np.isfinite(zz)
        if ok.sum() < 10:
            return None
        zk = zz[ok]
        P = zk[:, None] * self.ray_flat.take(fi[ok], axis=0)      # P[:, 2] is zk (rays have z = 1)
        P = P[np.abs(zk - _median1(zk)) < 0.15]
        c = _mean0(P)
        ray = c / np.linalg.norm(c)
        if info is not None:
            a2 = np.asarray(info["axis2d"], float)
        else:
            X = np.stack([uu, vv], axis=1).astype(np.float64)
            a2 = np.linalg.eigh(_cov0(X - _mean0(X)))[1][:, 1]
        ax = np.array([a2[0] / self.Kw[0, 0], a2[1] / self.Kw[1, 1], 0.0])
        ax = ax - (ax @ ray) * ray
        ax /= max(np.linalg.norm(ax), 1e-12)
        lat = _cross3(ray, ax)
        B = np.stack([ray, ax, lat])
        up = table.n if table is not None else np.array([0.0, -1.0, 0.0])
        Ps = P[::max(1, len(P) // 1500)]          # covariances need no more than ~1500 points
        d = Ps - c
        Q = Ps[(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2] < 0.03**2]     # np.sum(d**2, 1)
        if len(Q) < 10:
            Q = Ps
        nl = np.linalg.eigh(_cov0(Q - _mean0(Q)))[1][:, 0]
        if nl @ c > 0:
            nl = -nl
        # the forearm's direction (towards the hand) next to the wrist: the hand's pitch and yaw
        fdir, has_f = np.zeros(3), 0.0
        if info is not None and info.get("fore_u") is not None and len(info["fore_u"]) >= 40:
            fu, fv, fD = info["fore_u"], info["fore_v"], info["fore_D"]
            ffi = (fv * self.w + fu)[fD <= info["cut"] + 0.12]      # the forearm next to the wrist
            fz = z.ravel()[ffi].astype(np.float64)
            okf = np.isfinite(fz)
            if okf.sum() > 3000:
                okf[np.flatnonzero(okf)[1::2]] = False
            if okf.sum() >= 40:
                F = fz[okf, None] * self.ray_flat.take(ffi[okf], axis=0)
                fc = _mean0(F)
                u = np.linalg.eigh(_cov0(F - fc))[1][:, 2]
                if (c - fc) @ u < 0:
                    u = -u
                fdir, has_f = B @ u, 1.0
        x = np.concatenate([[1.0], B @ up, B @ nl, fdir, [has_f]])
        return c, B, x

    def _grasp_point(self, uu: np.ndarray, vv: np.ndarray, z: np.ndarray, info: dict | None,
                     table: "_Table | None") -> np.ndarray | None:
        f = self._grasp_features(uu, vv, z, info, table)
        if f is None:
            return None
        c, B, x = f
        if self.st.grasp_model == "calibrated":
            off = x @ _GRASP_W
        else:
            off = np.array([self.st.grasp_ray_offset_m, 0.0, 0.0])
        return c + off @ B


def _smooth_points(dets: list[HandDetection | None], frames: Sequence[int], k: int) -> None:
    """Average grasp points over ``k`` consecutive frames (centred window, gaps break it)."""
    if k <= 1:
        return
    r = k // 2
    pts = [d.grasp_point_camera if d is not None else None for d in dets]
    for j, d in enumerate(dets):
        if d is None or pts[j] is None:
            continue
        acc = []
        for q in range(max(0, j - r), min(len(dets), j + r + 1)):
            if pts[q] is not None and abs(frames[q] - frames[j]) <= r:
                acc.append(pts[q])
        d.grasp_point_camera = np.mean(acc, axis=0)


# ------------------------------------------------------------------------------------------------
# MediaPipe adapter
# ------------------------------------------------------------------------------------------------

def _mediapipe_detect(bundle, st: HandSettings, frames: Sequence[int], on_frame) -> list[HandDetection | None]:
    if not st.mediapipe_model:
        raise HandResultsError("detector 'mediapipe' needs HandSettings.mediapipe_model: the path to a "
                               "hand_landmarker.task file (MediaPipe's hand landmarker model, downloaded by you)")
    model = Path(st.mediapipe_model)
    if not model.is_file():
        raise HandResultsError(f"{model}: MediaPipe model file not found; point mediapipe_model to your "
                               "hand_landmarker.task file")
    try:
        import mediapipe as mp   # noqa: PLC0415 - optional dependency, imported only when asked for
        from mediapipe.tasks.python import BaseOptions   # noqa: PLC0415
        from mediapipe.tasks.python import vision   # noqa: PLC0415
    except ImportError:
        raise HandResultsError("detector 'mediapipe' needs the mediapipe package: pip install mediapipe "
                               "(into the studio's .venv), or use detector 'builtin' or 'imported'") from None
    opts = vision.HandLandmarkerOptions(base_options=BaseOptions(model_asset_path=str(model)),
                                        running_mode=vision.RunningMode.VIDEO, num_hands=2)
    W, H = bundle.meta.width, bundle.meta.height
    out: list[HandDetection | None] = []
    with vision.HandLandmarker.create_from_options(opts) as lm:
        last_ts = -1
        for i in frames:
            rgb = np.ascontiguousarray(bundle.color(i))
            ts = max(last_ts + 1, int(round(1000.0 * i / bundle.meta.fps)))
            last_ts = ts
            res = lm.detect_for_video(mp.Image(image_format=mp.ImageFormat.SRGB, data=rgb), ts)
            best = None
            for k, lms in enumerate(res.hand_landmarks or []):
                kp = np.array([[p.x * W, p.y * H] for p in lms], float)
                cat = res.handedness[k][0] if res.handedness and len(res.handedness) > k and res.handedness[k] else None
                score = float(cat.score) if cat is not None else 1.0
                # MediaPipe labels hands as if the image were mirrored (selfie view): swap for a scene camera
                hd = None
                if cat is not None and cat.category_name:
                    hd = {"left": "right", "right": "left"}.get(cat.category_name.lower())
                box = box_from_keypoints(kp, W, H)
                if box is not None and (best is None or score > best.score):
                    best = HandDetection(box=box, score=score, handedness=hd, keypoints=kp)
            out.append(best)
            if on_frame is not None:
                on_frame()
    return out


# ------------------------------------------------------------------------------------------------
# entry point
# ------------------------------------------------------------------------------------------------

def _lift_keypoint_or_box(bundle, dets: list[HandDetection | None], frames: Sequence[int]) -> None:
    """Grasp points of imported / MediaPipe results: keypoints' finger roots (else box centre) lifted with depth."""
    if not bundle.has_depth:
        return
    K = np.asarray(bundle.meta.K, float)
    for d, i in zip(dets, frames):
        if d is None or d.grasp_point_camera is not None:
            continue
        uv = _keypoint_grasp_pixel(d.keypoints) if d.keypoints is not None else None
        d.grasp_point_camera = lift_box_center(bundle.depth(i), K, d.box, uv)


_CHUNK = 6      # frames per piece of work handed to a worker process


def _run_builtin(det: _Builtin, frames: list[int], on_frame, workers=None) -> list[HandDetection | None]:
    """The built-in detector over ``frames`` (:func:`_iter_builtin` to the end)."""
    return list(_iter_builtin(det, frames, on_frame, workers))


def _iter_builtin(det: _Builtin, frames: list[int], on_frame, workers=None):
    """The built-in detector over ``frames``, one detection per frame as it is final (a generator). With
    ``workers`` (a one-process executor of :func:`studio.pipeline.worker_pool`, reading the bundle's
    decoded-frame cache), :meth:`_Builtin.prepare` of the frames is shared: this process takes chunks from
    the start, the worker from the end (a chunk it has not started is taken back), and
    :meth:`_Builtin.finish` consumes them in frame order. Whatever the worker cannot do (no frame cache, a
    failure) is done here; the result equals the sequential run. Closing the generator early cancels
    what the worker has not started and waits for what it has."""
    chunks = [frames[a:a + _CHUNK] for a in range(0, len(frames), _CHUNK)]
    futs: dict[int, Any] = {}
    if workers is not None and det.model is not None and len(chunks) >= 4:
        from studio.io.bundle import bundle_spec

        spec = bundle_spec(det.b)
        if spec is not None:
            key = f"{os.getpid()}-{id(det)}-{time.time_ns()}"
            try:
                workers.submit(_worker_init, key, spec, det.worker_state())
                for c in range(len(chunks) - 1, 0, -1):      # the worker works backwards from the end
                    futs[c] = workers.submit(_worker_prepare, key, chunks[c], det.table)
            except Exception:   # noqa: BLE001 - a broken or shut-down pool: everything here
                futs = {}
    try:
        for c, chunk in enumerate(chunks):
            got = None
            fut = futs.pop(c, None)
            if fut is not None and not fut.cancel():      # started by the worker: wait for it
                try:
                    got = fut.result()
                except Exception:   # noqa: BLE001 - the worker failed: redo it here
                    got = None
            for j, f in enumerate(chunk):
                p = got[j] if got is not None else (det.prepare(f) if det.model is not None else None)
                out = det.finish(f, p) if p is not None else None
                if on_frame is not None:
                    on_frame()
                yield out
    finally:
        for fut in futs.values():
            fut.cancel()
        for fut in futs.values():       # none may still be running when the caller goes on
            if not fut.cancelled():
                try:
                    fut.result()
                except Exception:   # noqa: BLE001
                    pass


class HandStream:
    """:func:`detect_hands` frame by frame (:func:`hand_stream`): ``get(j)`` is the detection of the j-th
    requested frame, detecting up to it first (its box is final; its grasp point is smoothed over
    neighbouring frames only by :meth:`finish`); :meth:`finish` detects the rest and returns what
    :func:`detect_hands` returns. :meth:`close` abandons the run (the worker's queued work is cancelled)."""

    def __init__(self, dets: list, it, frames: list[int], finish_fn):
        self._dets, self._it, self.frames, self._finish_fn = dets, it, frames, finish_fn
        self._result: tuple | None = None

    def get(self, j: int) -> HandDetection | None:
        while len(self._dets) <= j:
            if self._it is None:
                raise IndexError(j)
            try:
                self._dets.append(next(self._it))
            except StopIteration:
                self._it = None
        return self._dets[j]

    def finish(self) -> tuple[list[HandDetection | None], list[str]]:
        if self._result is None:
            if self._it is not None:
                self._dets.extend(self._it)
                self._it = None
            self._result = self._finish_fn(self._dets)
        return self._result

    def close(self) -> None:
        if self._it is not None:
            self._it.close()
            self._it = None


_WORKER: dict[str, _Builtin] = {}


def _worker_init(key: str, spec, state: dict) -> bool:
    """In a worker process: the detector of ``key`` (state from :meth:`_Builtin.worker_state`) on the
    bundle of ``spec`` read from its decoded-frame cache; False (and nothing kept) when that cache is gone."""
    from studio.io.bundle import bundle_from_spec

    _WORKER.clear()
    b = bundle_from_spec(spec)
    if b is None:
        return False
    det = _Builtin(b, state["st"], state["frames"])
    det.load_state(state)
    _WORKER[key] = det
    return True


def _worker_prepare(key: str, frames: list[int], table) -> list["_Prepared"] | None:
    """In a worker process: :meth:`_Builtin.prepare` of ``frames`` with ``table``, without the images."""
    det = _WORKER.get(key)
    if det is None:
        return None
    return [det.prepare(f, table).slim() for f in frames]


def detect_hands(bundle, settings: HandSettings | None = None, frames: Sequence[int] | None = None,
                 on_frame: Callable[[], None] | None = None,
                 workers=None) -> tuple[list[HandDetection | None], list[str]]:
    """Hands in ``frames`` (default: all) of ``bundle``: one entry per requested frame (None = no hand), and warnings.

    Boxes and masks are pixels of the full image; ``grasp_point_camera`` is metres in the camera frame.
    ``on_frame()`` is called after each frame. ``workers``: a worker-process executor
    (:func:`studio.pipeline.worker_pool`) that shares the built-in detector's per-frame work when the
    bundle's decoded-frame cache is open (the same result, faster on two cores). Raises
    :class:`HandResultsError` for unusable imported results or MediaPipe model; never for a video without
    a hand (that is a warning).
    """
    return hand_stream(bundle, settings, frames, on_frame, workers).finish()


def hand_stream(bundle, settings: HandSettings | None = None, frames: Sequence[int] | None = None,
                on_frame: Callable[[], None] | None = None, workers=None) -> HandStream:
    """:func:`detect_hands` as a :class:`HandStream`: the built-in detector's frames are detected when
    asked for (its set-up runs now); imported and MediaPipe results are read at once. Same arguments,
    errors and results."""
    st = settings or HandSettings()
    n = len(bundle)
    frames = list(range(n)) if frames is None else [int(f) for f in frames]
    for f in frames:
        if not 0 <= f < n:
            raise IndexError(f"frame {f} is outside 0..{n - 1}")
    warnings: list[str] = []

    def done(dets: list) -> tuple[list[HandDetection | None], list[str]]:
        if frames and all(d is None for d in dets):
            warnings.append(f"hands: no hand found in any of the {len(frames)} frames; check that a bare hand is "
                            "in view (or import hand results)")
        return dets, warnings

    if not frames:
        return HandStream([], None, frames, lambda dets: (dets, warnings))
    if st.detector == "imported":
        if not st.imported_path:
            raise HandResultsError("detector 'imported' needs HandSettings.imported_path: a .json or .npz file of "
                                   "hand results (format in studio/perception/hands.py)")
        allr = load_hand_results(st.imported_path, n, bundle.meta.width, bundle.meta.height)
        dets = [allr[f] for f in frames]
        _lift_keypoint_or_box(bundle, dets, frames)
        if on_frame is not None:
            for _ in frames:
                on_frame()
        return HandStream(dets, None, frames, done)
    if st.detector == "mediapipe":
        dets = _mediapipe_detect(bundle, st, frames, on_frame)
        _lift_keypoint_or_box(bundle, dets, frames)
        return HandStream(dets, None, frames, done)
    det = _Builtin(bundle, st, frames)
    det.setup()

    def done_builtin(dets: list) -> tuple[list[HandDetection | None], list[str]]:
        _smooth_points(dets, frames, st.smooth_frames)
        warnings.extend(det.warnings)
        return done(dets)

    return HandStream([], _iter_builtin(det, frames, on_frame, workers), frames, done_builtin)
