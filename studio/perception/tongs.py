"""Kitchen tongs carrying AprilTags (DeepClaw 2.0): tool-centre point, opening width, finger deformation,
open/close events, contact windows, task phases and state-action arrays.

:func:`detect_tag_sequence` finds the tags of every frame (fast, with ROI tracking), :func:`tongs_state`
turns them into the tongs' state, :func:`state_action_arrays` / :func:`save_npz` export DeepClaw-style
state-action data, :func:`tongs_from_bundle` runs the first two; :func:`evaluate` and
:func:`marker_comparison` measure them on synthetic bundles.

Frames and units
----------------
- World: the bundle's world (z up), metres; camera: OpenCV's optical frame; ``T_a_b`` maps frame-b
  coordinates to frame a (``studio.transforms``). Tag frames as ``studio.perception.tags`` (x right, y up of
  the printed tag, z out of its face). Frames are bundle frame indices; times are ``frame / fps`` s.
- **Tongs frame** (the axes of ``T_world_tcp``): z = the mean of the two end tags' normals (out of the tag
  faces), x = from the midpoint of the two end tags towards the finger tags (the midpoints of the facing
  finger-tag pairs; the mean of the end tags' x axes when no pair is seen), y = z cross x (towards the left
  arm, the one with tags 0, 1, 2). It is the synthetic tongs' frame G (``studio.synth.tasks``).
- **TCP** (DeepClaw): the midpoint of the two end tags plus ``tcp_offset`` in the tongs frame. The default
  ``[0.0526, 0, -0.0091]`` is the synthetic tongs' geometry: end tags 0.202 m and finger pads 0.253 m
  from the hinge along the arms, pads 9.1 mm under the tag faces; with each arm turned by ``a`` the pad
  midpoint is ``(0.051 cos a + 0.0165 sin a, 0, -0.0091)`` from the end-tag midpoint: 0.0524-0.0528 m at
  the widths that grip the 5 cm cube (0.05-0.07 m), 0.0535 m fully open (0.9 mm off, away from the object).
- **Opening width** (m): the gap between the fingers' gripping faces at the pads. For each facing
  finger-tag pair (1, 4) and (2, 5): the distance between the tag centres across the tongs' y axis minus
  ``2 * finger_half_width`` (times the cosine of the arms' half-angle: < 0.3 mm at a grip), moved to the
  pads along the fingers (times ``pad_x / finger_tag_x``: the gap grows linearly from the hinge); the mean
  of the visible pairs. Without a facing pair it is the width of the layout whose half-angle best explains
  the distances between the seen left and right tags (a warning says so).
- ``d1, d2, d3`` (m): distances between the facing tags' centres: end tags (0-3), first (1-4) and second
  (2-5) finger tags: DeepClaw's deformation measures (soft fingers bend: d2, d3 against d1).

Missing and bad tags
--------------------
A tag is left out of the state when the depth contradicts its image pose (a bad quad on a partly hidden
tag), when its normal is further than ``max_normal_spread_deg`` from the one most tongs tags share (a
flipped pose), or when its distance to the tags on the same arm breaks the layout (6 mm + 15 %). When an
end tag is hidden the tongs' pose comes from the visible tags and the **known layout** (``end_tag_x``,
``finger_tag_x``, ``arm_half_width``; each arm turns about the hinge by the half-angle, from this frame's
width or the nearest measured one), with a warning naming the frames. With no tongs tag the frame has no
TCP; gaps of at most ``max_gap_frames`` are interpolated (positions by a cubic through up to 4 measured
frames either side, rotations by slerp, the width linearly), longer ones stay None / NaN.

Events, contact windows, phases
-------------------------------
The width (median of 3 frames) closes onto a grasp plateau (the median width of each stretch below
mid-stroke). A **close** event is the first frame within ``close_margin_m`` of that plateau, the matching
**open** event the first later frame beyond ``close_margin_m + hysteresis_m``. The contact window is
``[close, open - 1]`` (inclusive), kept when the object's tag (when seen) lies between the fingers.
Phases per frame: ``initial`` (before the tongs start moving: back from the first frame
``start_distance_m`` from the resting place to the last one slower than ``start_speed_m_s``),
``picking`` (to the first close), ``manipulation`` (closed, carrying: to the last open), ``placing`` (from
the open event until the TCP is ``leave_distance_m`` from where it let go), ``target`` (after).

Detection and its speed
-----------------------
Frames are decoded ahead in ``read_threads`` threads (PNG decoding releases the GIL), or read in place
from the bundle's decoded-frame cache. With
``roi_tracking`` the AprilTag library runs on crops instead of the whole frame (its cost is about its
area): around each tag seen in the previous frame, moved by its image velocity (a tag found again takes
its nearest companion's on the tongs); for a lost tag, at its last place, moved on as it was moving, and
where its companions put it; for a tongs tag not seen, where the tongs' layout puts it from the tags that
are (also for tags never seen yet; the layout is placed by the image-only IPPE poses of the tags found,
so the search never needs the depth and the final poses can be made anywhere, :class:`TagPoser`). When a
tongs tag falls off its crop while others are found (the arms open fast) the layout is asked again in the
same frame. The whole frame is searched when an object tag or
every tongs tag seen in the previous frame is lost and when nothing is tracked; every ``full_frame_every``
frames it is searched at half resolution (tags of any id; what it finds is found again on a full-resolution
crop). While an object tag is not tracked a half-resolution search runs every ``scout_every`` frames; each
such search that finds nothing doubles the interval (up to ``scout_max_every``) as long as every lost tag
still has crops at its last place (a tag never seen has none: the interval stays). With
``rescue_opencv`` tags the library loses are searched near their predicted
place with OpenCV's detector, which finds tags whose white margin is partly hidden (as it also does, in
turn, in the scouting). Depth refinement is a fast, batched variant of
:func:`studio.perception.tags.refine_pose_with_depth` (the same rules: a plane through the depth of the
tag's inner 80 %, the IPPE solution closest to its normal, the centre where the ray meets it, the same
refusals) on a 10 x 10 grid of depth pixels per tag, seeded by the IPPE normals instead of RANSAC:
~0.15 ms instead of ~0.8 ms per tag, positions 0.09 mm from the truth instead of 0.05 mm.

Measured
--------
On the synthetic tongs bundles of seeds 0-4 (150 frames, 640 x 480; tuned on seeds 100-117), default
settings: TCP position RMS error inside the true contact windows 0.14-0.28 mm (all frames 0.7-1.1 mm),
TCP rotation 0.002-0.004 rad (median); opening width 0.05-0.06 mm (median), d1-d3 0.04-0.09 mm; contact
windows: start and end errors median 0, worst 1 frame; initial/picking boundary 1-3 frames late (the
reach starts from rest); tags with visible_fraction > 0.9 and >= 20 px: 97.8-100 % found (99.0 %
overall, one tag fewer than whole-frame AprilTag detection in every frame; the misses are tags whose
white margin is cut by the other arm or the cube), rotation 0.004 rad / position 0.09 mm (median; p95
0.013 rad, 0.23 mm). Detection plus poses cost 4-5.5 ms of CPU per frame on decoded frames (seeds 0-9;
thread CPU time on a noisy 2-core machine; 5.4 ms at the first measurement, 16.4 ms on whole frames): about
half the AprilTag library on crops, 5-30 % the whole-frame searches for tags not tracked (the most where
the object's tag is hidden from the first frame), about a quarter the poses.
In :func:`studio.pipeline.extract` this stage runs in the worker process beside the hands, which makes the
whole tongs extraction ~200 frames/s (``studio bench perception``). Decoding PNG colour and depth costs
another ~11 ms of CPU per frame, which is why the studio decodes at ingest. :func:`marker_comparison`
gives the DeepClaw-style table (ArUco, AprilTag with and without depth).
"""

from __future__ import annotations

import os
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Literal, Sequence

import cv2
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, Slerp

from studio.perception.tags import (
    DEPTH_SCALE_SIGMA,
    TagDetection,
    TagDetector,
    ippe_solutions,
    quad_center,
    set_image_pose,
    tag_object_points,
)
from studio.transforms import invert, make_T, rotation_angle

PHASES: tuple[str, ...] = ("initial", "picking", "manipulation", "placing", "target")
STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "qw", "qx", "qy", "qz", "width")


class TongsSettings(BaseModel):
    """Tag ids, tongs layout and the thresholds of :func:`detect_tag_sequence` and :func:`tongs_state`.

    Lengths in metres, frames are bundle frame indices. The layout defaults are the synthetic tongs of
    ``studio.synth.tasks`` (DeepClaw 2.0's arrangement).
    """

    model_config = ConfigDict(extra="forbid")
    # tag ids
    left_end: int = Field(0, ge=0, description="tag near the end of the left arm (+y of the tongs frame)")
    left_fingers: list[int] = Field([1, 2], min_length=1, max_length=2,
                                    description="tags on the left soft finger, from the hinge outwards")
    right_end: int = Field(3, ge=0, description="tag near the end of the right arm")
    right_fingers: list[int] = Field([4, 5], min_length=1, max_length=2,
                                     description="tags on the right finger, facing left_fingers in order")
    object_tags: list[int] = Field([10], description="tags on the manipulated object")
    tag_size: float | None = Field(None, gt=0.0, le=1.0,
                                   description="tongs tags' black square (m); None = meta.json's tag_size")
    object_tag_size: float | None = Field(0.034, gt=0.0, le=1.0,
                                          description="object tags' black square (m); None = the tongs tags' size")
    # layout
    tcp_offset: list[float] = Field([0.0526, 0.0, -0.0091], min_length=3, max_length=3,
                                    description="TCP from the end tags' midpoint, tongs frame (m; module docstring)")
    finger_half_width: float = Field(0.0165, ge=0.0, le=0.1,
                                     description="from a finger tag's centre to the finger's gripping face (m)")
    arm_half_width: float = Field(0.0165, ge=0.0, le=0.1,
                                  description="from a closed arm's inner edge (through the hinge) to its tags' "
                                  "centres (m)")
    end_tag_x: float = Field(0.202, gt=0.0, le=2.0, description="hinge to the end tags' centres along the arm (m)")
    finger_tag_x: list[float] = Field([0.2365, 0.2695], min_length=1, max_length=2,
                                      description="hinge to the finger tags' centres along the arm (m), per pair")
    pad_x: float = Field(0.253, gt=0.0, le=2.0, description="hinge to the finger pads' centre along the arm (m)")
    max_normal_spread_deg: float = Field(15.0, gt=0.0, le=90.0,
                                         description="tongs tags whose normal is further than this from the one most "
                                         "share are left out (a flipped or bad pose)")
    # detection
    detector: Literal["apriltag", "opencv"] = Field("apriltag", description="tag detector back-end (tags.py)")
    refine_depth: bool = Field(True, description="place tags on the depth image (fast ViSP-style refinement)")
    roi_tracking: bool = Field(True, description="detect in crops around the predicted tags; the whole frame every "
                               "full_frame_every frames and when a tag is lost (module docstring)")
    full_frame_every: int = Field(15, ge=1, le=1000, description="frames between whole-frame searches")
    rescue_opencv: bool = Field(True, description="tags the AprilTag library loses are searched again near their "
                                "predicted place with OpenCV's detector, which finds tags whose white margin is "
                                "partly hidden (coarser corners); OpenCV also takes part in the scouting")
    scout_every: int = Field(2, ge=0, le=1000, description="frames between half-resolution whole-frame searches while "
                             "an object tag (or every tongs tag) is not tracked (0 = never)")
    scout_max_every: int = Field(8, ge=1, le=1000, description="each search that finds nothing doubles the frames "
                                 "to the next, up to this many (a tag lost behind the tongs stays where it was, "
                                 "and its crops look there every frame)")
    roi_margin_px: float = Field(8.0, ge=2.0, le=200.0, description="least margin around a predicted tag (px)")
    roi_margin_side: float = Field(0.4, ge=0.1, le=5.0, description="margin around a predicted tag as a fraction of "
                                   "its side (the larger of this and roi_margin_px, plus half its image speed)")
    lost_track_frames: int = Field(90, ge=0, le=10000, description="frames a lost tag keeps its crops")
    read_threads: int = Field(2, ge=1, le=16, description="threads decoding frames ahead")
    # state
    max_gap_frames: int = Field(5, ge=0, le=120, description="longest run of frames without a TCP that is interpolated")
    smoothing_window: int = Field(5, ge=1, le=61,
                                  description="mean filter (DeepClaw) on states before differentiating (frames)")
    close_margin_m: float = Field(0.0035, ge=0.0, le=0.05,
                                  description="a width this close to the grasp plateau is closed (m)")
    hysteresis_m: float = Field(0.001, ge=0.0, le=0.05,
                                description="extra opening beyond close_margin_m for an open event (m)")
    min_stroke_m: float = Field(0.01, ge=0.0, le=0.5, description="least open-minus-closed width for events (m)")
    event_gap_frames: int = Field(30, ge=0, le=1000,
                                  description="frames of unknown width inside a closed stretch that do not split it")
    min_closed_frames: int = Field(3, ge=1, le=300, description="shorter closed stretches are no grasp")
    object_margin_m: float = Field(0.03, ge=0.0, le=0.5,
                                   description="the object's tag may lie this far outside the fingers' box (m)")
    start_distance_m: float = Field(0.02, gt=0.0, le=1.0, description="TCP travel that ends the initial phase (m)")
    start_speed_m_s: float = Field(0.02, gt=0.0, le=5.0,
                                   description="TCP speed below which the tongs are at rest (m/s)")
    leave_distance_m: float = Field(0.05, gt=0.0, le=2.0,
                                    description="TCP travel from the release that ends placing (m)")

    @model_validator(mode="after")
    def _check_layout(self) -> "TongsSettings":
        if not len(self.left_fingers) == len(self.right_fingers) == len(self.finger_tag_x):
            raise ValueError("left_fingers, right_fingers and finger_tag_x must have the same length (facing pairs)")
        ids = [self.left_end, self.right_end, *self.left_fingers, *self.right_fingers]
        if len(set(ids)) != len(ids) or set(ids) & set(self.object_tags):
            raise ValueError(f"tag ids must be distinct: tongs {ids}, object {self.object_tags}")
        return self


# --------------------------------------------------------------------------------------------------
# results


@dataclass
class TongsFrame:
    """The tongs in one frame (a view of :class:`TongsResult`).

    Attributes:
        frame: bundle frame index.
        T_world_tcp: (4, 4) TCP pose in the world (m; axes of the tongs frame), or None.
        opening_width, d1, d2, d3: metres, NaN when unknown.
        phase: one of :data:`PHASES`; contact: inside a contact window.
        source: how the TCP was found ("ends", "layout", "interpolated", "none").
    """

    frame: int
    T_world_tcp: np.ndarray | None
    opening_width: float
    d1: float
    d2: float
    d3: float
    phase: str
    contact: bool
    source: str


@dataclass
class TongsResult:
    """Per-frame tongs state (length ``n_frames`` each) and what happened.

    Attributes:
        fps: frames per second.
        T_world_tcp: (4, 4) world pose of the TCP per frame (m), or None.
        tcp_source: "ends" (both end tags), "layout" (fallback from the visible tags), "interpolated", "none".
        opening_width: (N,) m, NaN when unknown; width_source: "fingers", "layout", "interpolated", "none".
        d1, d2, d3: (N,) m, NaN when a tag of the pair is not seen.
        object_world: (N, 3) world position of the first object tag seen (m), NaN rows when unseen.
        events: ``[{"frame": k, "type": "close" | "open"}]`` in time order.
        contact_windows: ``[[start, end], ...]`` inclusive frames closed on the object.
        grasp_widths: plateau width of each contact window (m).
        phases: per frame, one of :data:`PHASES`.
        warnings: what went wrong or was assumed, one line each.
    """

    fps: float
    T_world_tcp: list[np.ndarray | None]
    tcp_source: list[str]
    opening_width: np.ndarray
    width_source: list[str]
    d1: np.ndarray
    d2: np.ndarray
    d3: np.ndarray
    object_world: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)
    contact_windows: list[list[int]] = field(default_factory=list)
    grasp_widths: list[float] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    smoothing_window: int = 5

    @property
    def n_frames(self) -> int:
        return len(self.T_world_tcp)

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: frames with a TCP."""
        return np.array([T is not None for T in self.T_world_tcp], dtype=bool)

    def tcp_positions(self) -> np.ndarray:
        """(N, 3) TCP positions in the world (m), NaN rows where unknown."""
        out = np.full((self.n_frames, 3), np.nan)
        for k, T in enumerate(self.T_world_tcp):
            if T is not None:
                out[k] = T[:3, 3]
        return out

    def contact(self) -> np.ndarray:
        """(N,) bool: frames inside a contact window."""
        c = np.zeros(self.n_frames, dtype=bool)
        for s, e in self.contact_windows:
            c[s:e + 1] = True
        return c

    def frame(self, k: int) -> TongsFrame:
        """Frame ``k`` as a :class:`TongsFrame`."""
        return TongsFrame(k, self.T_world_tcp[k], float(self.opening_width[k]), float(self.d1[k]), float(self.d2[k]),
                          float(self.d3[k]), self.phases[k] if self.phases else "initial", bool(self.contact()[k]),
                          self.tcp_source[k])

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (lists; None for unknown values)."""
        def num(a):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a]
        return {"fps": self.fps,
                "T_world_tcp": [None if T is None else np.round(T, 6).tolist() for T in self.T_world_tcp],
                "tcp_source": list(self.tcp_source), "opening_width": num(self.opening_width),
                "width_source": list(self.width_source), "d1": num(self.d1), "d2": num(self.d2), "d3": num(self.d3),
                "events": list(self.events), "contact_windows": [list(w) for w in self.contact_windows],
                "grasp_widths": [round(float(w), 6) for w in self.grasp_widths], "phases": list(self.phases),
                "warnings": list(self.warnings)}


def _empty_result(n: int, fps: float, warnings: list[str]) -> TongsResult:
    nan = np.full(n, np.nan)
    return TongsResult(fps, [None] * n, ["none"] * n, nan.copy(), ["none"] * n, nan.copy(), nan.copy(), nan.copy(),
                       np.full((n, 3), np.nan), phases=["initial"] * n, warnings=list(warnings))


# --------------------------------------------------------------------------------------------------
# detection


def _tag_sizes(settings: TongsSettings, meta_tag_size: float | None) -> tuple[float | None, float | None]:
    s = settings.tag_size if settings.tag_size is not None else meta_tag_size
    so = settings.object_tag_size if settings.object_tag_size is not None else s
    return s, so


_GRID = np.linspace(0.1, 0.9, 10)   # the tag's inner 80 %, 10 x 10 samples
_GS, _GT = (a.ravel() for a in np.meshgrid(_GRID, _GRID))
#: bilinear weights of the TL, TR, BR, BL corners for each depth sample (100, 4)
_GRID_W = np.stack([(1 - _GS) * (1 - _GT), _GS * (1 - _GT), _GS * _GT, (1 - _GS) * _GT], axis=1)


def _masked_median(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Lower median along the last axis of the entries where ``mask``; 0 where none."""
    srt = np.sort(np.where(mask, a, np.inf), axis=-1)
    cnt = mask.sum(axis=-1)
    med = np.take_along_axis(srt, np.maximum((cnt - 1) // 2, 0)[..., None], axis=-1)[..., 0]
    return np.where(cnt > 0, med, 0.0)


def _dist_of(meta) -> np.ndarray | None:
    """The bundle's distortion coefficients, or None when absent or all zero."""
    if meta.distortion is None or not np.any(meta.distortion):
        return None
    return np.asarray(meta.distortion, dtype=float)


def _depth_fit_batch(items: list[tuple[list[tuple[np.ndarray, float]], np.ndarray]], K: np.ndarray,
                     dist: np.ndarray | None, depth_raw: np.ndarray, depth_scale: float,
                     max_range_change: float = 0.15,
                     max_tilt_deg: float = 40.0) -> list[tuple[np.ndarray | None, str, int, int, float]]:
    """Fast ViSP-style depth refinement (module docstring) of several tags at once.

    ``items``: per tag, its IPPE poses (best first) and corners (4, 2) px; ``depth_raw`` in depth units
    (0 = missing), times ``depth_scale`` = metres. Returns per tag ``(T_camera_tag or None, status,
    solution index, inliers, plane rms m)``, with the rules of :func:`studio.perception.tags.refine_pose_with_depth`.
    """
    nt = len(items)
    if nt == 0:
        return []
    h, w = depth_raw.shape
    C = np.stack([c for _, c in items])                        # (T, 4, 2)
    uv = np.einsum("sk,tkd->tsd", _GRID_W, C)                  # (T, S, 2)
    ui = (uv[..., 0] + 0.5).astype(np.intp)
    vi = (uv[..., 1] + 0.5).astype(np.intp)
    inside = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    z = np.where(inside, depth_raw[np.clip(vi, 0, h - 1), np.clip(ui, 0, w - 1)], 0).astype(float) * depth_scale
    good = z > 0
    n_valid = good.sum(axis=1)
    ns = len(_GRID_W)
    if dist is None:
        x = (ui - K[0, 2]) / K[0, 0]
        y = (vi - K[1, 2]) / K[1, 1]
    else:
        xy = cv2.undistortPoints(np.stack([ui, vi], -1).reshape(-1, 1, 2).astype(float), K, dist).reshape(nt, ns, 2)
        x, y = xy[..., 0], xy[..., 1]
    P = np.stack([x * z, y * z, z], axis=-1)                   # (T, S, 3); rows without depth are 0
    thr = np.maximum(0.004, 0.01 * _masked_median(z, good))[:, None]
    # seed: each IPPE normal with the median offset; keep the one with most inliers
    N = np.stack([np.stack([sols[min(j, len(sols) - 1)][0][:3, 2] for j in (0, 1)]) for sols, _ in items])  # (T, 2, 3)
    r = np.einsum("tsd,tjd->tjs", P, N)                        # (T, 2, S)
    o = -_masked_median(r, np.broadcast_to(good[:, None, :], r.shape))   # (T, 2)
    cnt = ((np.abs(r + o[..., None]) < thr[:, None, :]) & good[:, None, :]).sum(axis=2)
    pick = np.argmax(cnt, axis=1)
    n = N[np.arange(nt), pick]
    o = o[np.arange(nt), pick]
    inl = (np.abs(np.einsum("tsd,td->ts", P, n) + o[:, None]) < thr) & good
    for _ in range(2):   # least squares on the inliers, re-selected
        wgt = inl.astype(float)
        cw = np.maximum(wgt.sum(axis=1), 1.0)
        cen = np.einsum("ts,tsd->td", wgt, P) / cw[:, None]
        D = (P - cen[:, None, :]) * wgt[..., None]
        n = np.linalg.eigh(np.einsum("tsd,tse->tde", D, D))[1][..., 0]
        o = -np.einsum("td,td->t", n, cen)
        inl = (np.abs(np.einsum("tsd,td->ts", P, n) + o[:, None]) < thr) & good
    flip = o < 0
    n[flip], o[flip] = -n[flip], -o[flip]
    res_ = np.einsum("tsd,td->ts", P, n) + o[:, None]
    n_in = inl.sum(axis=1)
    rms = np.sqrt(np.where(inl, res_ ** 2, 0.0).sum(axis=1) / np.maximum(n_in, 1))
    out = []
    for t, (sols, corners) in enumerate(items):
        nv, ni, rm = int(n_valid[t]), int(n_in[t]), float(rms[t])
        if not inside[t].any():
            out.append((None, "tag outside the depth image", 0, 0, float("nan")))
            continue
        if nv < 12 or nv < 0.3 * ns:
            out.append((None, f"too few depth pixels on the tag ({nv} of {ns})", 0, 0, float("nan")))
            continue
        if ni < 0.5 * nv:
            out.append((None, f"the depth on the tag is not planar ({ni} of {nv} pixels on a plane): occluded?", 0,
                        ni, rm))
            continue
        c = quad_center(corners)
        if dist is None:
            ray = np.array([(c[0] - K[0, 2]) / K[0, 0], (c[1] - K[1, 2]) / K[1, 1], 1.0])
        else:
            ray = np.append(cv2.undistortPoints(c.reshape(1, 1, 2), K, dist).ravel(), 1.0)
        nt_, ot = n[t], float(o[t])
        den = float(nt_ @ ray)
        lam = -ot / den if abs(den) > 1e-9 else -1.0
        if lam <= 0:
            out.append((None, "the depth plane does not cross the ray through the tag centre", 0, ni, rm))
            continue
        tvec = lam * ray
        cosines = [float(nt_ @ T[:3, 2]) for T, _ in sols]
        k = int(np.argmax(cosines))
        r_img, r_dep = float(np.linalg.norm(sols[0][0][:3, 3])), float(np.linalg.norm(tvec))
        if abs(r_dep - r_img) > max_range_change * r_img:
            out.append((None, f"the depth puts the tag at {r_dep:.3f} m and the image at {r_img:.3f} m: occluded, "
                              "or a wrong tag size?", k, ni, rm))
            continue
        tilt = float(np.degrees(np.arccos(np.clip(cosines[k], -1.0, 1.0))))
        if tilt > max_tilt_deg:
            out.append((None, f"the depth plane is tilted {tilt:.0f} deg from the image pose: occluded?", k, ni, rm))
            continue
        T = sols[k][0].copy()
        T[:3, 3] = tvec
        out.append((T, "ok", k, ni, rm))
    return out


def _ippe(corners: np.ndarray, K: np.ndarray, size: float, dist: np.ndarray | None) -> list[tuple[np.ndarray, float]]:
    """:func:`studio.perception.tags.ippe_solutions` without its input checks (inputs checked once per sequence)."""
    h = size / 2.0
    obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, corners.reshape(4, 1, 2), K, dist,
                                                    flags=cv2.SOLVEPNP_IPPE_SQUARE)
    except cv2.error:
        return []
    out = []
    errs = np.ravel(errs)
    for i in range(int(n)):
        t = tvecs[i].ravel()
        if not (t[2] > 0 and np.isfinite(t).all()):
            continue
        T = np.eye(4)
        T[:3, :3] = cv2.Rodrigues(rvecs[i])[0]
        T[:3, 3] = t
        out.append((T, float(errs[i])))
    out.sort(key=lambda s: s[1])
    return out


def _pose_detections(ds: Sequence[TagDetection], K: np.ndarray, dist: np.ndarray | None, sizes: Sequence[float],
                     depth_raw: np.ndarray | None, depth_scale: float, refine: bool,
                     corner_sigmas: Sequence[float]) -> None:
    """Fill the pose fields of detections in place (as ``TagDetector.detect`` does: IPPE, then depth),
    with the fast depth refinement run on all of them at once."""
    todo = []
    for d, size, sig in zip(ds, sizes, corner_sigmas):
        sols = _ippe(d.corners, K, size, dist)
        if not sols:
            continue
        set_image_pose(d, sols, sig)
        if depth_raw is None or not refine:
            d.depth_status = "no depth" if depth_raw is None else "refinement off"
            continue
        todo.append((d, sols))
    if not todo:
        return
    fits = _depth_fit_batch([(sols, d.corners) for d, sols in todo], K, dist, depth_raw, depth_scale)
    for (d, _), (Td, status, k, n_in, rms) in zip(todo, fits):
        d.depth_status = status
        if Td is not None:
            d.T_camera_tag = Td
            d.refined_with_depth = True
            d.solution = k
            d.depth_inliers = n_in
            rng = float(np.linalg.norm(Td[:3, 3]))
            d.pos_sigma = float(np.hypot(rms / np.sqrt(max(n_in, 1)), DEPTH_SCALE_SIGMA * rng))


def _pose_detection(d: TagDetection, K: np.ndarray, dist: np.ndarray | None, size: float,
                    depth_raw: np.ndarray | None, depth_scale: float, refine: bool, corner_sigma: float) -> None:
    """:func:`_pose_detections` of one detection."""
    _pose_detections([d], K, dist, [size], depth_raw, depth_scale, refine, [corner_sigma])


def _side_px(corners: np.ndarray) -> float:
    """Mean side (px) of a quad (4, 2)."""
    e = corners[[1, 2, 3, 0]] - corners
    return float(np.sqrt((e * e).sum(axis=1)).mean())


class _RoiTracker:
    """Predicts where each tag will be and which crops to search (module docstring).

    A tag seen in the previous frame is predicted at its last corners moved by its image velocity. A lost
    tag (hidden, or off its crop) keeps two crops for ``lost_frames`` frames: at its last place (a tag on
    an object at rest) and where the tags it was last seen with put it (their image offsets then; a tag
    on the moving tongs, or on an object they carry), each widened as it ages.
    """

    def __init__(self, shape: tuple[int, int], margin_px: float, lost_frames: int, side_frac: float = 0.5):
        self.h, self.w = shape
        self.margin = margin_px
        self.side_frac = side_frac
        self.lost_frames = lost_frames
        self.tracks: dict[int, dict] = {}   # id -> corners, center, vel (2,), last (frame), side, rel
        self.virtual: dict[int, tuple[np.ndarray, float]] = {}   # id -> (points, side px) from the tongs' layout
        self.virtual_frame = -1
        self.group: set[int] = set()               # ids on one rigid body (the tongs)

    def update(self, k: int, dets: list[TagDetection]) -> None:
        vels: dict[int, np.ndarray] = {}
        for d in dets:
            tr = self.tracks.get(d.id)
            if tr is not None and k - tr["last"] == 1:
                v = d.center - tr["center"]
                vels[d.id] = 0.7 * v + 0.3 * tr["vel"] if np.any(tr["vel"]) else v
        centres = {d.id: d.center for d in dets}
        with_v = [i for i in vels if i in self.group]
        for d in dets:
            vel = vels.get(d.id)
            if vel is None:   # a tag found again moves as its nearest companion on the tongs does
                if d.id in self.group and with_v:
                    j = min(with_v, key=lambda i: float(np.sum((centres[i] - d.center) ** 2)))
                    vel = vels[j]
                else:
                    vel = np.zeros(2)
            in_group = d.id in self.group
            self.tracks[d.id] = {"corners": d.corners.copy(), "center": d.center.copy(), "vel": vel, "last": k,
                                 "side": _side_px(d.corners),
                                 "rel": {o.id: d.center - o.center for o in dets
                                         if o.id != d.id and (not in_group or o.id in self.group)}}
        for i in [i for i, tr in self.tracks.items() if k - tr["last"] > self.lost_frames]:
            del self.tracks[i]

    def expected(self, k: int) -> set[int]:
        """Tags seen in the previous frame: each should be found again."""
        return {i for i, tr in self.tracks.items() if tr["last"] == k - 1}

    def _box(self, corners: np.ndarray, m: float) -> list[int] | None:
        x0, y0 = corners.min(axis=0) - m
        x1, y1 = corners.max(axis=0) + m
        b = [max(0, int(x0)), max(0, int(y0)), min(self.w, int(np.ceil(x1))), min(self.h, int(np.ceil(y1)))]
        return b if b[2] - b[0] >= 8 and b[3] - b[1] >= 8 else None

    def predicted_box(self, i: int, k: int) -> list[int] | None:
        """Box where tag i is expected in frame k (fresh tracks only), or None."""
        tr = self.tracks.get(i)
        if tr is None:
            return None
        speed = float(np.linalg.norm(tr["vel"]))
        m = max(self.margin, self.side_frac * tr["side"]) + 0.5 * speed
        return self._box(tr["corners"] + tr["vel"] * (k - tr["last"]), m)

    def crops(self, k: int) -> list[tuple[int, int, int, int]]:
        boxes = []
        fresh = {i: tr for i, tr in self.tracks.items() if tr["last"] == k - 1}
        for i, tr in self.tracks.items():
            side = tr["side"]
            base = max(self.margin, self.side_frac * side)
            if i in fresh:
                speed = float(np.linalg.norm(tr["vel"]))
                boxes.append(self._box(tr["corners"] + tr["vel"], base + 0.5 * speed))
                continue
            age = k - tr["last"]
            m = base + min(2.0 * side, 2.0 * age)
            if i in self.virtual and self.virtual_frame == k - 1:
                continue   # the layout's prediction below is better
            boxes.append(self._box(tr["corners"], m))           # at rest
            if age <= 10 and np.any(tr["vel"]):                   # still moving as it was
                grow = 0.5 * age * float(np.linalg.norm(tr["vel"]))
                boxes.append(self._box(tr["corners"] + tr["vel"] * age, m + grow))
            js = [j for j in tr["rel"] if j in fresh]
            if js:                                                # where its companions put it
                c = np.mean([fresh[j]["center"] + fresh[j]["vel"] + tr["rel"][j] for j in js], axis=0)
                boxes.append(self._box(tr["corners"] + (c - tr["center"]), m))
        if self.virtual_frame == k - 1 and self.virtual:
            vs = [fresh[j]["vel"] for j in fresh if j in self.group]
            v = np.mean(vs, axis=0) if vs else np.zeros(2)
            for i, (c, side) in self.virtual.items():
                m = max(self.margin, self.side_frac * side) + 0.5 * float(np.linalg.norm(v)) + 0.15 * side
                boxes.append(self._box(c + v, m))
        return _merge_boxes([b for b in boxes if b is not None])


def _merge_boxes(boxes: list[list[int]]) -> list[tuple[int, int, int, int]]:
    """Merge two overlapping boxes into their union whenever it is no larger than the two boxes' areas
    together (a detector call costs about its area), repeatedly."""
    def area(b):
        return (b[2] - b[0]) * (b[3] - b[1])

    boxes = [list(b) for b in boxes]
    merged = True
    while merged and len(boxes) > 1:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] <= b[2] and b[0] <= a[2] and a[1] <= b[3] and b[1] <= a[3]:
                    u = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    if area(u) <= area(a) + area(b) or (u == a or u == b):
                        boxes[i] = u
                        del boxes[j]
                        merged = True
                        break
            if merged:
                break
    return [tuple(b) for b in boxes]


def _dedupe(dets: list[TagDetection]) -> list[TagDetection]:
    best: dict[int, TagDetection] = {}
    for d in dets:
        o = best.get(d.id)
        if o is None or (np.nan_to_num(d.decision_margin) > np.nan_to_num(o.decision_margin)):
            best[d.id] = d
    return sorted(best.values(), key=lambda t: t.id)


@dataclass
class DetectionStats:
    """What :func:`detect_tag_sequence` did: frames searched whole, crops searched, seconds spent."""

    frames: int = 0
    full_frames: int = 0
    crops: int = 0
    crop_pixels: float = 0.0
    rescue_crops: int = 0     # OpenCV searches for lost tags
    rescued: int = 0          # tags found by them
    scouts: int = 0           # half-resolution whole-frame searches
    sweeps: int = 0           # periodic half-resolution searches (every ``full_frame_every`` frames)
    scout_found: int = 0      # tags the scouting found
    layout_crops: int = 0     # searches where the layout put a lost tongs tag
    read_s: float = 0.0       # waiting for decoded frames (main thread)
    detect_s: float = 0.0     # detector (corners)
    pose_s: float = 0.0       # IPPE + depth refinement
    wall_s: float = 0.0
    cpu_s: float = 0.0        # CPU time of the detecting thread (detector + poses), without decoding

    def ms_per_frame(self) -> float:
        return 1000.0 * self.wall_s / max(self.frames, 1)


class _Reader:
    """Decodes grey frames (and raw depth) ahead of use in a small thread pool; reads them in place when
    the bundle's decoded-frame cache is open (a frame then costs ~0.1 ms: threads would cost more)."""

    def __init__(self, bundle, want_depth: bool, threads: int, ahead: int = 8):
        self.b = bundle
        self.want_depth = want_depth and bundle.has_depth
        video = getattr(bundle, "_video", None) is not None
        self.pool = None if getattr(bundle, "frame_cache_open", False) else \
            ThreadPoolExecutor(max_workers=1 if video else threads)
        self.ahead = ahead
        self.futs: dict[int, Any] = {}
        self.next = 0
        self.n = len(bundle)

    def _read(self, k: int):
        rgb = self.b.color(k)
        gray = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
        depth = self.b.depth_raw(k) if self.want_depth else None
        return gray, depth

    def get(self, k: int):
        if self.pool is None:
            return self._read(k)
        while self.next < self.n and self.next <= k + self.ahead:
            self.futs[self.next] = self.pool.submit(self._read, self.next)
            self.next += 1
        return self.futs.pop(k).result()

    def close(self) -> None:
        for f in self.futs.values():
            f.cancel()
        if self.pool is not None:
            self.pool.shutdown(wait=True)


def crop_detect(det: TagDetector, gray: np.ndarray, box: Sequence[int]) -> list[TagDetection]:
    """Tags found by ``det`` in ``gray[y0:y1, x0:x1]`` (box = x0, y0, x1, y1), in full-image pixels."""
    x0, y0, x1, y1 = box
    out = det.detect_corners(np.ascontiguousarray(gray[y0:y1, x0:x1]))
    for d in out:
        d.corners = d.corners + [x0, y0]
        d.center = d.center + [x0, y0]
    return out


class _LayoutPredictor:
    """Image corners of the tongs' tags that were not found, from those that were and the known layout."""

    def __init__(self, st: TongsSettings, K: np.ndarray, dist: np.ndarray | None, size: float, wh: tuple[int, int]):
        self.lay = _Layout(st)
        self.K, self.dist = K, dist
        self.obj_pts = tag_object_points(size)
        self.w, self.h = wh
        self.a, self.a_frame = 0.1, -10 ** 9

    def missing_tags(self, dets: list[TagDetection], k: int,
                     only: set[int] | None = None) -> dict[int, tuple[np.ndarray, float]]:
        """Tongs tags not in ``dets`` (frame k): ``{id: (image points (M, 2) px, side px)}``; the points span
        the tag's corners over the half-angles the tongs may have (this frame's when both arms are seen,
        else around the last measured one, else 0-0.45 rad)."""
        P = {d.id: d.T_camera_tag for d in dets if d.id in self.lay.x and d.T_camera_tag is not None}
        missing = [i for i in self.lay.x if i not in P and (only is None or i in only)]
        if not P or not missing:
            return {}
        a = self.lay.fit_half_angle(P)
        if a is not None:
            self.a, self.a_frame = a, k
            angles = [a]
        elif k - self.a_frame <= 30:
            angles = list(self.a + np.linspace(-0.06, 0.06, 3))
        else:
            angles = list(np.linspace(-0.05, 0.45, 6))
        out: dict[int, list] = {}
        for aa in angles:
            Ts = [T @ invert(self.lay.T_ends_tag(i, aa)) for i, T in P.items()]
            T_c_ends = make_T(_mean_rotation([T[:3, :3] for T in Ts]), np.mean([T[:3, 3] for T in Ts], axis=0))
            for j in missing:
                T = T_c_ends @ self.lay.T_ends_tag(j, aa)
                pc = self.obj_pts @ T[:3, :3].T + T[:3, 3]
                if np.any(pc[:, 2] <= 0.02):
                    continue
                if self.dist is None:
                    uv = (pc[:, :2] / pc[:, 2:3]) * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]
                else:
                    uv = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), self.K, self.dist)[0].reshape(-1, 2)
                out.setdefault(j, []).append(uv)
        res = {}
        for j, uvs in out.items():
            pts = np.concatenate(uvs)
            if pts[:, 0].max() < 0 or pts[:, 1].max() < 0 or pts[:, 0].min() >= self.w or pts[:, 1].min() >= self.h:
                continue
            res[j] = (pts, _side_px(uvs[0]))
        return res


class TagPoser:
    """The final poses of one frame's tags (IPPE, then the batched depth refinement; module docstring):
    ``poser(dets, depth_raw)`` fills their pose fields in place. Tags are ``settings.tag_size`` (or
    ``meta.json``'s ``tag_size``), object tags ``object_tag_size``; ``depth_raw`` is the frame's raw depth
    (depth units, 0 = missing) or None. Without any tag size it does nothing."""

    def __init__(self, meta, settings: TongsSettings, has_depth: bool):
        self.st = settings
        self.size, self.obj_size = _tag_sizes(settings, meta.tag_size)
        self.K = np.asarray(meta.K, dtype=float)
        self.dist = _dist_of(meta)
        self.depth_scale = meta.depth_scale
        self.obj_ids = set(settings.object_tags)
        self.corner_sigma = 0.25 if settings.detector == "apriltag" else 0.7  # px (tags.py)
        self.refine = settings.refine_depth and has_depth

    def __call__(self, dets: Sequence[TagDetection], depth_raw: np.ndarray | None, image_only: bool = False) -> None:
        """Pose ``dets`` (``image_only``: IPPE alone, as the layout predictor needs it)."""
        if self.size is None or not dets:
            return
        _pose_detections(dets, self.K, self.dist, [self.obj_size if d.id in self.obj_ids else self.size for d in dets],
                         None if image_only else depth_raw, self.depth_scale, self.refine and not image_only,
                         [0.7 if d.detector == "opencv" else self.corner_sigma for d in dets])


def detect_tag_sequence(bundle, settings: TongsSettings | None = None,
                        on_frame: Callable[[], None] | None = None,
                        stats: DetectionStats | None = None,
                        on_tags: Callable[[int, list[TagDetection]], None] | None = None,
                        poses: bool = True) -> tuple[list[list[TagDetection]], list[str]]:
    """Tags (with poses) in every frame of ``bundle`` (a :class:`studio.io.Bundle`).

    Poses use ``settings.tag_size`` (or ``meta.json``'s ``tag_size``) for every tag but the object's
    (``object_tag_size``); with depth and ``refine_depth`` they are depth-refined (module docstring).
    ``T_camera_tag`` is in the bundle's camera frame (m). Without any tag size the tags are returned with
    corners only (``T_camera_tag`` None) and a warning.

    Args:
        bundle: the demonstration; settings: :class:`TongsSettings` (defaults when None).
        on_frame: called after each frame (progress).
        on_tags: called with each frame's index and final tags as soon as they are known (streaming).
        stats: filled with counts and timings when given.
        poses: give the tags their final poses here; when False the caller does, with :class:`TagPoser`
            (the tags are the same: the search only ever uses image-only poses, for the layout predictor).
    Returns:
        ``(tags per frame (lists sorted by id), warnings)``.
    """
    st = settings or TongsSettings()
    stats = stats if stats is not None else DetectionStats()
    meta = bundle.meta
    n = len(bundle)
    warnings: list[str] = []
    size, _ = _tag_sizes(st, meta.tag_size)
    if size is None:
        warnings.append("no tag size: set meta.json's tag_size or TongsSettings.tag_size (m); tags have corners "
                        "but no poses")
    K = np.asarray(meta.K, dtype=float)
    dist = _dist_of(meta)
    obj_ids = set(st.object_tags)
    det = TagDetector(st.detector, nthreads=1)
    tongs_ids = {st.left_end, st.right_end, *st.left_fingers, *st.right_fingers}
    known_ids = tongs_ids | obj_ids
    if st.refine_depth and not bundle.has_depth:
        warnings.append("the bundle has no depth: tag poses are image-only")
    poser = TagPoser(meta, st, bundle.has_depth)
    reader = _Reader(bundle, st.refine_depth and poses, st.read_threads)
    tracker = _RoiTracker((meta.height, meta.width), st.roi_margin_px, lost_frames=st.lost_track_frames,
                          side_frac=st.roi_margin_side)
    tracker.group = set(tongs_ids)
    predictor = _LayoutPredictor(st, K, dist, size or 0.024, (meta.width, meta.height))
    out: list[list[TagDetection]] = []
    last_full = last_scout = -10 ** 9
    scout_det = TagDetector(st.detector, nthreads=1, quad_decimate=2.0) \
        if st.roi_tracking and st.scout_every > 0 and st.detector == "apriltag" else None
    rescued_last: set[int] = set()
    scout_gap = st.scout_every
    cv_det = TagDetector("opencv", corner_refine="subpix") if st.rescue_opencv else None

    def rescue(gray: np.ndarray, ids: set[int], k: int) -> list[TagDetection]:
        """OpenCV's detector on the predicted boxes of tags the AprilTag library lost."""
        found = []
        for i in sorted(ids):
            b = tracker.predicted_box(i, k)
            if b is None:
                continue
            stats.rescue_crops += 1
            found += [d for d in crop_detect(cv_det, gray, b) if d.id == i]
        stats.rescued += len(found)
        return found

    def _confirm(d: TagDetection) -> list[TagDetection]:
        """A tag found at half resolution, found again on a full-resolution crop around it (or nothing)."""
        box = tracker._box(d.corners, max(st.roi_margin_px, 0.5 * _side_px(d.corners)))
        return [] if box is None else [e for e in crop_detect(det, gray_now[0], box) if e.id == d.id]

    gray_now: list[np.ndarray] = [np.zeros((1, 1), np.uint8)]
    t_start = time.perf_counter()
    try:
        for k in range(n):
            t0 = time.perf_counter()
            gray, depth_raw = reader.get(k)
            gray_now[0] = gray
            c1 = time.thread_time()
            t1 = time.perf_counter()
            stats.read_s += t1 - t0
            full = (not st.roi_tracking) or not tracker.tracks
            # the periodic whole-frame search: at half resolution (new finds confirmed on full-resolution
            # crops) when the scout detector exists, else at full resolution
            periodic = not full and k - last_full >= st.full_frame_every
            if periodic and scout_det is None:
                full = True
            dets: list[TagDetection] = []
            posed: set[int] = set()
            inner_pose = 0.0
            scouted_cv: set[int] = set()

            def pose_all(ds: list[TagDetection]) -> None:
                """Image-only poses, for the layout predictor (the final ones come at the frame's end)."""
                new = [d for d in ds if id(d) not in posed]
                posed.update(id(d) for d in new)
                poser(new, None, image_only=True)

            if not full:
                for box in tracker.crops(k):
                    stats.crops += 1
                    stats.crop_pixels += (box[2] - box[0]) * (box[3] - box[1])
                    dets += crop_detect(det, gray, box)
                dets = _dedupe(dets)
                missing = tracker.expected(k) - {d.id for d in dets}
                if missing & rescued_last:   # lost by the library last frame too: OpenCV first
                    dets = _dedupe(dets + rescue(gray, missing & rescued_last, k))
                    missing = tracker.expected(k) - {d.id for d in dets}
                if missing & tongs_ids and {d.id for d in dets} & tongs_ids and size is not None:
                    # tongs tags off their crops (the arms open or close fast): where the layout puts them now
                    t_p = time.perf_counter()
                    pose_all(dets)
                    inner_pose += time.perf_counter() - t_p
                    for i, (pts, side) in predictor.missing_tags(dets, k, only=missing & tongs_ids).items():
                        box = tracker._box(pts, max(st.roi_margin_px, 0.5 * side))
                        if box is not None:
                            stats.layout_crops += 1
                            dets += [d for d in crop_detect(det, gray, box) if d.id == i]
                    dets = _dedupe(dets)
                    missing = tracker.expected(k) - {d.id for d in dets}
                found = {d.id for d in dets}
                if (missing & obj_ids) or (missing & tongs_ids and not found & tongs_ids) or not found:
                    # a tag seen last frame is not in its crop and nothing says it is hidden: look everywhere
                    # (a tongs tag lost while others of the tongs are found is hidden: its crops stay)
                    full = True
            if full:
                dets = det.detect_corners(gray)
                last_full = k
                stats.full_frames += 1
            elif periodic:
                last_full = k
                stats.sweeps += 1
                dets = _dedupe(dets + [e for d in scout_det.detect_corners(gray) if d.id not in {t.id for t in dets}
                                       for e in _confirm(d)])
            untracked = bool((obj_ids - {d.id for d in dets}) or not (tongs_ids & {d.id for d in dets}))
            if not untracked:
                scout_gap = st.scout_every
            if untracked and scout_det is not None and (k - last_scout >= scout_gap
                                                        or ((full or periodic) and cv_det)):
                # an object tag (or every tongs tag) is not tracked: a quick look around with the AprilTag
                # library at half resolution (skipped right after a whole-frame search), then, every other
                # time and with rescue_opencv, OpenCV's detector, which finds tags whose white margin is partly
                # hidden (the library misses them)
                if not (full or periodic):
                    last_scout = k
                stats.scouts += 1
                found_before = stats.scout_found
                scouts = (([] if full or periodic else [scout_det])
                          + ([cv_det] if cv_det and (full or periodic or stats.scouts % 2) else []))
                for scout in scouts:
                    have = {d.id for d in dets}
                    if not ((obj_ids - have) or not (tongs_ids & have)):
                        break
                    is_cv = scout is cv_det
                    for d in scout.detect_corners(gray):
                        box = tracker._box(d.corners, max(st.roi_margin_px, 0.5 * _side_px(d.corners)))
                        if d.id in have or box is None or (is_cv and d.id not in known_ids):
                            continue
                        again = [e for e in crop_detect(det, gray, box) if e.id == d.id]   # full-resolution corners
                        if again:
                            dets += again
                            stats.scout_found += 1
                        elif is_cv:
                            dets.append(d)
                            scouted_cv.add(d.id)
                            stats.scout_found += 1
                    dets = _dedupe(dets)
                # nothing found, and every lost tag still has crops at its last place (it is likely hidden
                # there): look less often; a tag never seen yet has no crops, so keep looking as often
                have = {d.id for d in dets}
                crops_look = tongs_ids & have and all(i in tracker.tracks for i in obj_ids - have)
                scout_gap = (min(2 * scout_gap, max(st.scout_every, st.scout_max_every))
                             if crops_look and stats.scout_found == found_before else st.scout_every)
            missing = tracker.expected(k) - {d.id for d in dets}
            rescued_last = set(scouted_cv)
            if missing and st.rescue_opencv:
                extra = rescue(gray, missing, k)
                rescued_last |= {d.id for d in extra}
                dets = _dedupe(dets + extra)
            t2 = time.perf_counter()
            stats.detect_s += t2 - t1 - inner_pose
            stats.pose_s += inner_pose
            tracker.update(k, dets)
            if size is not None and st.roi_tracking:
                found = {d.id for d in dets}
                if found & tongs_ids and tongs_ids - found:      # else the predictor has nothing to place
                    pose_all(dets)
                tracker.virtual = predictor.missing_tags(dets, k)
                tracker.virtual_frame = k
            if poses:
                poser(dets, depth_raw)
            stats.pose_s += time.perf_counter() - t2
            stats.cpu_s += time.thread_time() - c1
            out.append(dets)
            stats.frames += 1
            if on_tags is not None:
                on_tags(k, dets)
            if on_frame is not None:
                on_frame()
    finally:
        reader.close()
    stats.wall_s += time.perf_counter() - t_start
    if n and not any(d.id in tongs_ids for ds in out for d in ds):
        warnings.append(f"no tongs tag ({sorted(tongs_ids)}) was found in any of the {n} frames: is this a tongs "
                        "demonstration, and are the tag ids right?")
    return out, warnings


# --------------------------------------------------------------------------------------------------
# the tongs' state


def _tag_pose(t: Any) -> tuple[int, np.ndarray | None, str]:
    """(id, T_camera_tag or None, depth status) of a TagDetection or a dict with "id" and "T_camera_tag"."""
    if isinstance(t, dict):
        T = t.get("T_camera_tag")
        return int(t["id"]), None if T is None else np.asarray(T, dtype=float), str(t.get("depth_status", ""))
    return (int(t.id), None if t.T_camera_tag is None else np.asarray(t.T_camera_tag, dtype=float),
            str(getattr(t, "depth_status", "")))


def _drop_inconsistent(P: dict[int, np.ndarray], lay: "_Layout", spread_deg: float) -> list[int]:
    """Tongs tags of one frame (world poses) that disagree with the others: a normal further than
    ``spread_deg`` from the one most tags share, or a distance to the tags on the same arm that the layout
    cannot explain (6 mm + 15 %, room for soft fingers bending). Returns the ids to drop."""
    ids = [i for i in P if i in lay.x]
    drop: set[int] = set()
    if len(ids) >= 3:
        c = np.cos(np.radians(spread_deg))
        ns = {i: P[i][:3, 2] for i in ids}
        votes = {i: sum(float(ns[i] @ ns[j]) > c for j in ids) for i in ids}
        best = max(votes.values())
        if best >= 2:
            drop |= {i for i in ids if float(ns[i] @ ns[max(votes, key=votes.get)]) <= c}
    for side in (1, -1):
        arm = [i for i in ids if lay.x[i][0] == side and i not in drop]
        if len(arm) < 2:
            continue
        bad = {i: 0 for i in arm}
        for a in range(len(arm)):
            for b in range(a + 1, len(arm)):
                i, j = arm[a], arm[b]
                expect = abs(lay.x[i][1] - lay.x[j][1])
                if abs(float(np.linalg.norm(P[i][:3, 3] - P[j][:3, 3])) - expect) > 0.006 + 0.15 * expect:
                    bad[i] += 1
                    bad[j] += 1
        for i, nb in bad.items():
            if nb and nb == len(arm) - 1 and len(arm) >= 3:   # at odds with every arm-mate, who agree
                drop.add(i)
        if len(arm) == 2 and all(bad.values()):
            drop.update(arm)   # two tags that disagree: neither can be trusted
    return sorted(drop)


def _unit(v: np.ndarray) -> np.ndarray | None:
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-9 else None


def _frame_from_axes(z: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    z = _unit(z)
    if z is None:
        return None
    x = _unit(x - (x @ z) * z)
    if x is None:
        return None
    return np.column_stack([x, np.cross(z, x), z])


def _mean_rotation(Rs: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean of rotation matrices."""
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class _Layout:
    """The tongs' tag layout: each arm turns about the hinge (z of the tongs frame) by the half-angle a."""

    def __init__(self, st: TongsSettings):
        self.st = st
        self.h = st.arm_half_width
        self.x: dict[int, tuple[int, float]] = {st.left_end: (1, st.end_tag_x), st.right_end: (-1, st.end_tag_x)}
        for i, x in zip(st.left_fingers, st.finger_tag_x):
            self.x[i] = (1, x)
        for i, x in zip(st.right_fingers, st.finger_tag_x):
            self.x[i] = (-1, x)

    def T_G_tag(self, i: int, a: float) -> np.ndarray:
        """Tag i in the hinge frame (origin at the hinge, in the tags' plane), arms open by a each."""
        s, x = self.x[i]
        c, sn = np.cos(s * a), np.sin(s * a)
        R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        return make_T(R, R @ np.array([x, s * self.h, 0.0]))

    def T_G_ends(self, a: float) -> np.ndarray:
        """The end-tag midpoint frame (origin of the TCP offset) in the hinge frame."""
        x0 = self.st.end_tag_x
        return make_T(np.eye(3), [x0 * np.cos(a) - self.h * np.sin(a), 0.0, 0.0])

    def T_ends_tag(self, i: int, a: float) -> np.ndarray:
        return invert(self.T_G_ends(a)) @ self.T_G_tag(i, a)

    def half_angle_from_distance(self, d: float, x: float) -> float:
        """a from the distance d between facing tags at x from the hinge: d = 2 (x sin a + h cos a)."""
        R = float(np.hypot(x, self.h))
        return float(np.arcsin(np.clip(d / (2 * R), -1.0, 1.0)) - np.arctan2(self.h, x))

    def width(self, a: float) -> float:
        return float(2 * self.st.pad_x * np.sin(a))

    def half_angle_from_width(self, w: float) -> float:
        return float(np.arcsin(np.clip(w / (2 * self.st.pad_x), -1.0, 1.0)))

    def fit_half_angle(self, P: dict[int, np.ndarray]) -> float | None:
        """The half-angle that best explains the distances between every seen left and right tag (m), or None."""
        L = [i for i in P if i in self.x and self.x[i][0] > 0]
        Rr = [j for j in P if j in self.x and self.x[j][0] < 0]
        if not L or not Rr:
            return None
        pl = np.array([P[i][:3, 3] for i in L])
        pr = np.array([P[j][:3, 3] for j in Rr])
        d = np.linalg.norm(pl[:, None, :] - pr[None, :, :], axis=2).ravel()
        xi = np.repeat([self.x[i][1] for i in L], len(Rr))[:, None]
        xj = np.tile([self.x[j][1] for j in Rr], len(L))[:, None]
        h = self.h

        def cost(a: np.ndarray) -> np.ndarray:
            c, s = np.cos(a)[None, :], np.sin(a)[None, :]
            # left tag at R(a) (xi, h), right tag at R(-a) (xj, -h), in the hinge plane
            dx = (xi - xj) * c
            dy = (xi + xj) * s + 2 * h * c
            return ((np.sqrt(dx * dx + dy * dy) - d[:, None]) ** 2).sum(axis=0)

        a = np.linspace(-0.2, 0.8, 101)
        best = float(a[int(np.argmin(cost(a)))])
        for step in (0.001, 0.0001):
            a = best + step * np.arange(-10, 11)
            best = float(a[int(np.argmin(cost(a)))])
        return best


def _frames_text(frames: Sequence[int], limit: int = 6) -> str:
    """'3-7, 12, 40-41' from sorted frame indices."""
    runs: list[list[int]] = []
    for k in frames:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    parts = [f"{a}" if a == b else f"{a}-{b}" for a, b in runs]
    return ", ".join(parts[:limit]) + (f" and {len(parts) - limit} more" if len(parts) > limit else "")


def _interp_gaps(valid: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """Gaps (start, end exclusive) of invalid frames between valid ones, at most ``max_gap`` long."""
    out = []
    n = len(valid)
    k = 0
    while k < n:
        if not valid[k]:
            j = k
            while j < n and not valid[j]:
                j += 1
            if k > 0 and j < n and j - k <= max_gap:
                out.append((k, j))
            k = j
        else:
            k += 1
    return out


def _median3(w: np.ndarray) -> np.ndarray:
    out = w.copy()
    for k in range(1, len(w) - 1):
        win = w[k - 1:k + 2]
        win = win[np.isfinite(win)]
        if len(win) == 3:
            out[k] = float(np.median(win))
    return out


def _nan_mean_filter(x: np.ndarray, window: int) -> np.ndarray:
    """Centred moving mean over ``window`` frames (odd; even rounds up) ignoring NaN; NaN stays NaN."""
    win = max(1, int(window) | 1)
    if win == 1:
        return x.copy()
    x2 = x.reshape(len(x), -1)
    ok = np.isfinite(x2)
    v = np.where(ok, x2, 0.0)
    r = win // 2
    pad_v = np.pad(v, ((r, r), (0, 0)))
    pad_c = np.pad(ok.astype(float), ((r, r), (0, 0)))
    cs_v = np.cumsum(pad_v, axis=0)
    cs_c = np.cumsum(pad_c, axis=0)
    cs_v = np.vstack([np.zeros((1, x2.shape[1])), cs_v])
    cs_c = np.vstack([np.zeros((1, x2.shape[1])), cs_c])
    s = cs_v[win:] - cs_v[:-win]
    c = cs_c[win:] - cs_c[:-win]
    out = np.where(ok & (c > 0), s / np.maximum(c, 1), np.nan)
    return out.reshape(x.shape)


def _derivative(x: np.ndarray, fps: float) -> np.ndarray:
    """Time derivative (per second) along axis 0: central differences, one-sided next to NaN or the ends."""
    x2 = x.reshape(len(x), -1)
    n = len(x2)
    out = np.full_like(x2, np.nan, dtype=float)
    if n < 2:
        return out.reshape(x.shape)
    ok = np.all(np.isfinite(x2), axis=1)
    for k in range(n):
        if not ok[k]:
            continue
        p = k > 0 and ok[k - 1]
        q = k < n - 1 and ok[k + 1]
        if p and q:
            out[k] = (x2[k + 1] - x2[k - 1]) * fps / 2
        elif q:
            out[k] = (x2[k + 1] - x2[k]) * fps
        elif p:
            out[k] = (x2[k] - x2[k - 1]) * fps
    return out.reshape(x.shape)


def tongs_state(tags_per_frame: Sequence[Sequence[Any]], settings: TongsSettings | None,
                T_world_camera: np.ndarray, fps: float) -> TongsResult:
    """The tongs' TCP, width, d1..d3, events, contact windows and phases from the tags of every frame.

    Args:
        tags_per_frame: per frame, :class:`TagDetection` objects (or dicts with ``id`` and ``T_camera_tag``)
            with poses in the camera frame (m); tags without a pose are ignored.
        settings: :class:`TongsSettings` (defaults when None).
        T_world_camera: (4, 4) camera pose in the world (m), or (N, 4, 4) one per frame.
        fps: frames per second.
    Returns:
        :class:`TongsResult` (frames and definitions in the module docstring); never raises on missing
        tags: frames without tongs get None / NaN and the warnings say what happened.
    """
    st = settings or TongsSettings()
    n = len(tags_per_frame)
    Twc = np.asarray(T_world_camera, dtype=float)
    per_frame_cam = Twc.ndim == 3
    warnings: list[str] = []
    if n == 0:
        return _empty_result(0, fps, ["no frames"])
    lay = _Layout(st)
    left = [st.left_end, *st.left_fingers]
    right = [st.right_end, *st.right_fingers]
    pairs = list(zip(st.left_fingers, st.right_fingers, st.finger_tag_x))
    tongs_ids = set(left) | set(right)
    obj_ids = list(st.object_tags)
    off = np.asarray(st.tcp_offset, dtype=float)

    world: list[dict[int, np.ndarray]] = []
    n_posed = 0
    refused: list[int] = []
    inconsistent: list[int] = []
    for k, tags in enumerate(tags_per_frame):
        Tw = Twc[k] if per_frame_cam else Twc
        d: dict[int, np.ndarray] = {}
        for t in tags:
            i, T, status = _tag_pose(t)
            if T is None or (i not in tongs_ids and i not in obj_ids) or i in d:
                continue
            n_posed += 1
            if status.startswith("the depth puts the tag"):
                refused.append(k)   # the image pose and the depth disagree: a bad quad (partly hidden tag)
                continue
            d[i] = Tw @ T
        bad = _drop_inconsistent(d, lay, st.max_normal_spread_deg)
        if bad:
            inconsistent.append(k)
            for i in bad:
                del d[i]
        world.append(d)
    if refused:
        warnings.append(f"tags whose image pose the depth contradicts were left out in {len(set(refused))} frames "
                        f"({_frames_text(sorted(set(refused)))})")
    if inconsistent:
        warnings.append(f"tags at odds with the tongs' layout were left out in {len(inconsistent)} frames "
                        f"({_frames_text(inconsistent)})")
    if n_posed == 0:
        any_tags = any(len(t) for t in tags_per_frame)
        msg = ("tags were found but none has a pose (no tag size?)" if any_tags else
               "no tags were found in any frame: no tongs state (is this a tongs demonstration?)")
        return _empty_result(n, fps, [msg])

    T_ends: list[np.ndarray | None] = [None] * n      # end-tag midpoint frame in the world
    src = ["none"] * n
    width = np.full(n, np.nan)
    wsrc = ["none"] * n
    d123 = np.full((n, 3), np.nan)
    obj = np.full((n, 3), np.nan)
    layout_frames: list[int] = []
    width_layout_frames: list[int] = []
    flipped_frames: list[int] = []
    pending: list[int] = []
    facing = [(st.left_end, st.right_end), *[(p[0], p[1]) for p in pairs]][:3]

    def pair_gaps(P: dict[int, np.ndarray], y: np.ndarray | None) -> list[float]:
        """Finger gaps at the pads from each facing finger pair (module docstring)."""
        out = []
        for l_id, r_id, x in pairs:
            if l_id in P and r_id in P:
                diff = P[l_id][:3, 3] - P[r_id][:3, 3]
                dy = float(diff @ y) if y is not None else float(np.linalg.norm(diff))
                a = lay.half_angle_from_distance(dy, x)
                gap = dy - 2 * st.finger_half_width * np.cos(a)
                out.append(gap * st.pad_x / x)
        return out

    for k, P in enumerate(world):
        for i in obj_ids:
            if i in P:
                obj[k] = P[i][:3, 3]
                break
        for j, (a_id, b_id) in enumerate(facing):
            if a_id in P and b_id in P:
                d123[k, j] = float(np.linalg.norm(P[a_id][:3, 3] - P[b_id][:3, 3]))
        if not any(i in P for i in tongs_ids):
            continue
        R = None
        if st.left_end in P and st.right_end in P:
            p0, p3 = P[st.left_end][:3, 3], P[st.right_end][:3, 3]
            n0, n3 = P[st.left_end][:3, 2], P[st.right_end][:3, 2]
            z = n0 + n3
            if float(n0 @ n3) < np.cos(np.radians(st.max_normal_spread_deg)):
                # the end tags disagree (an image-only pose flipped): the normals that agree with most tags
                ns = [P[i][:3, 2] for i in P if i in tongs_ids]
                votes = [sum(float(a @ b) > np.cos(np.radians(st.max_normal_spread_deg)) for b in ns) for a in ns]
                good = [a for a, v in zip(ns, votes) if v == max(votes)]
                z = np.sum(good, axis=0)
                flipped_frames.append(k)
            mids = [0.5 * (P[l][:3, 3] + P[r][:3, 3]) for l, r, _ in pairs if l in P and r in P]
            origin = 0.5 * (p0 + p3)
            x = (np.mean(mids, axis=0) - origin) if mids else (P[st.left_end][:3, 0] + P[st.right_end][:3, 0])
            R = _frame_from_axes(z, x)
            if R is not None:
                T_ends[k] = make_T(R, origin)
                src[k] = "ends"
        gaps = pair_gaps(P, None if R is None else R[:, 1])
        if gaps:
            width[k] = float(np.mean(gaps))
            wsrc[k] = "fingers"
        else:
            a = lay.fit_half_angle(P)
            if a is not None:
                width[k] = lay.width(a)
                wsrc[k] = "layout"
                width_layout_frames.append(k)
        if T_ends[k] is None:
            pending.append(k)

    # layout fallback: the half-angle from this frame's width, else the nearest frames' width
    if pending:
        known = np.nonzero(np.isfinite(width))[0]
        for k in pending:
            P = world[k]
            if np.isfinite(width[k]):
                w = width[k]
            elif len(known):
                w = float(np.interp(k, known, width[known]))
            else:
                w = lay.width(0.1)
            a = lay.half_angle_from_width(w)
            Ts = [P[i] @ invert(lay.T_ends_tag(i, a)) for i in P if i in tongs_ids]
            R = _mean_rotation([T[:3, :3] for T in Ts])
            T_ends[k] = make_T(R, np.mean([T[:3, 3] for T in Ts], axis=0))
            src[k] = "layout"
            layout_frames.append(k)
    if layout_frames:
        warnings.append(f"an end tag is hidden in {len(layout_frames)} frames ({_frames_text(layout_frames)}): the "
                        "TCP there comes from the visible tags and the tongs' known layout")
    if flipped_frames:
        warnings.append(f"the end tags' normals disagree by more than {st.max_normal_spread_deg:.0f} deg in "
                        f"{len(flipped_frames)} frames ({_frames_text(flipped_frames)}): the tongs' z there is the "
                        "normal most tags agree on")
    if width_layout_frames:
        warnings.append(f"no facing finger tags in {len(width_layout_frames)} frames "
                        f"({_frames_text(width_layout_frames)}): the width there comes from the other tags and "
                        "the tongs' layout")

    T_tcp: list[np.ndarray | None] = [None if T is None else T @ make_T(np.eye(3), off) for T in T_ends]

    # interpolate short gaps
    valid = np.array([T is not None for T in T_tcp])
    interp_frames: list[int] = []
    for s, e in _interp_gaps(valid, st.max_gap_frames):
        A, B = T_tcp[s - 1], T_tcp[e]
        slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([A[:3, :3], B[:3, :3]])))
        # positions: a cubic through up to 4 measured frames either side (the motion curves), else a line
        ks = [j for j in range(max(0, s - 4), min(n, e + 4)) if valid[j]]
        spline = None
        if sum(j < s for j in ks) >= 2 and sum(j >= e for j in ks) >= 2:
            spline = CubicSpline(ks, np.array([T_tcp[j][:3, 3] for j in ks]), bc_type="natural")
        for k in range(s, e):
            f = (k - s + 1) / (e - s + 1)
            pos = spline(k) if spline is not None else (1 - f) * A[:3, 3] + f * B[:3, 3]
            T_tcp[k] = make_T(slerp([f]).as_matrix()[0], pos)
            src[k] = "interpolated"
            interp_frames.append(k)
    wvalid = np.isfinite(width)
    for s, e in _interp_gaps(wvalid, st.max_gap_frames):
        for k in range(s, e):
            f = (k - s + 1) / (e - s + 1)
            width[k] = (1 - f) * width[s - 1] + f * width[e]
            wsrc[k] = "interpolated"
    missing = [k for k in range(n) if T_tcp[k] is None]
    if interp_frames:
        warnings.append(f"no tongs tag in {len(interp_frames)} frames ({_frames_text(interp_frames)}): interpolated")
    if missing:
        warnings.append(f"no tongs tag in {len(missing)} frames ({_frames_text(missing)}): no TCP there")

    res = TongsResult(fps, T_tcp, src, width, wsrc, d123[:, 0].copy(), d123[:, 1].copy(), d123[:, 2].copy(), obj,
                      warnings=warnings, smoothing_window=st.smoothing_window)
    _events_and_windows(res, st)
    res.phases = _phases(res, st)
    return res


def _events_and_windows(res: TongsResult, st: TongsSettings) -> None:
    """Open/close events with hysteresis around each grasp plateau; contact windows (module docstring)."""
    w = _median3(res.opening_width)
    ok = np.isfinite(w)
    n = len(w)
    if ok.sum() < 3:
        res.warnings.append("the opening width is unknown in almost every frame: no open/close events")
        return
    lo, hi = float(np.nanpercentile(w, 3)), float(np.nanpercentile(w, 97))
    if hi - lo < st.min_stroke_m:
        res.warnings.append(f"the tongs' width stays within {1000 * (hi - lo):.1f} mm "
                            f"({1000 * lo:.1f}-{1000 * hi:.1f} mm): no open/close events")
        return
    mid = 0.5 * (lo + hi)
    low = ok & (w < mid)
    # closed stretches (below mid-stroke), bridging runs of unknown width up to event_gap_frames long
    segs: list[list[int]] = []
    for k in np.nonzero(low)[0]:
        if segs and k - segs[-1][1] - 1 <= st.event_gap_frames and not np.any(ok[segs[-1][1] + 1:k]):
            segs[-1][1] = int(k)
        elif segs and k == segs[-1][1] + 1:
            segs[-1][1] = int(k)
        else:
            segs.append([int(k), int(k)])
    last_end = -1
    for s, e in segs:
        if s <= last_end:
            continue
        vals = w[s:e + 1][np.isfinite(w[s:e + 1])]
        if len(vals) < st.min_closed_frames:
            continue
        plateau = float(np.median(vals))
        thr_close = plateau + st.close_margin_m
        thr_open = thr_close + st.hysteresis_m
        # close: walk back from the stretch's start while within the close threshold
        c = s
        while c - 1 > last_end and (not ok[c - 1] or w[c - 1] <= thr_close):
            c -= 1
        while c <= e and not (ok[c] and w[c] <= thr_close):
            c += 1
        if c > e:
            continue
        o = c
        while o < n and (not ok[o] or w[o] <= thr_open):
            o += 1
        last_end = o
        if o >= n:
            res.warnings.append(f"the tongs close at frame {c} and do not open again before the end")
        # the object between the fingers?
        inside, seen = 0, 0
        for f in range(c, min(o, n)):
            T = res.T_world_tcp[f]
            if T is None or not np.all(np.isfinite(res.object_world[f])):
                continue
            q = T[:3, :3].T @ (res.object_world[f] - T[:3, 3])
            seen += 1
            half = 0.5 * (w[f] if np.isfinite(w[f]) else plateau)
            if abs(q[1]) <= half + st.object_margin_m and abs(q[0]) <= 0.04 + st.object_margin_m \
                    and abs(q[2]) <= 0.05 + st.object_margin_m:
                inside += 1
        res.events.append({"frame": int(c), "type": "close"})
        if o < n:
            res.events.append({"frame": int(o), "type": "open"})
        if seen and inside < 0.5 * seen:
            res.warnings.append(f"the tongs close at frame {c} (width {1000 * plateau:.1f} mm) but the object's tag "
                                "is not between the fingers: no contact window")
            continue
        res.contact_windows.append([int(c), int(min(o, n) - 1)])
        res.grasp_widths.append(plateau)
    if not res.events:
        res.warnings.append("the tongs never close on anything: no events")


def _phases(res: TongsResult, st: TongsSettings) -> list[str]:
    n = res.n_frames
    p = res.tcp_positions()
    ok = np.all(np.isfinite(p), axis=1)
    phases = ["initial"] * n
    if not ok.any():
        return phases
    ps = _nan_mean_filter(p, 5)
    speed = np.linalg.norm(_derivative(ps, res.fps), axis=1)
    first = np.nonzero(ok)[0]
    rest = np.nanmedian(p[first[:5]], axis=0)
    closes = [e["frame"] for e in res.events if e["type"] == "close"]
    opens = [e["frame"] for e in res.events if e["type"] == "open"]
    t_close = closes[0] if closes else n
    # motion start: the last slow frame before the TCP is start_distance_m from its resting place
    far = np.nonzero(ok & (np.linalg.norm(p - rest, axis=1) > st.start_distance_m))[0]
    far = far[far <= t_close] if len(far) else far
    start = int(far[0]) if len(far) else t_close
    while start > 0 and not (np.isfinite(speed[start - 1]) and speed[start - 1] < st.start_speed_m_s):
        start -= 1
    start = min(start, t_close)
    for k in range(start, n):
        phases[k] = "picking"
    if not closes:
        return phases
    t_open = opens[-1] if opens and opens[-1] > t_close else n
    for k in range(t_close, t_open):
        phases[k] = "manipulation"
    if t_open >= n:
        return phases
    p_rel = p[t_open] if ok[t_open] else (p[t_open - 1] if t_open > 0 and ok[t_open - 1] else None)
    leave = n
    if p_rel is not None:
        far = np.nonzero(ok & (np.linalg.norm(p - p_rel, axis=1) > st.leave_distance_m))[0]
        far = far[far > t_open]
        leave = int(far[0]) if len(far) else n
    for k in range(t_open, n):
        phases[k] = "placing" if k < leave else "target"
    return phases


# --------------------------------------------------------------------------------------------------
# state-action arrays


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()   # x, y, z, w
    return np.array([q[3], q[0], q[1], q[2]])


def state_action_arrays(result: TongsResult, fps: float | None = None,
                        smoothing_window: int | None = None) -> dict[str, np.ndarray]:
    """DeepClaw-style state-action arrays of a :class:`TongsResult`.

    Returns a dict of arrays (N = frames):
        ``states`` (N, 8): TCP position x, y, z (world, m), TCP orientation as a unit quaternion
        **w, x, y, z** (world; sign kept continuous from frame to frame), opening width (m); NaN where unknown.
        ``states_smoothed`` (N, 8): centred mean filter over ``smoothing_window`` frames (DeepClaw; default
        the result's, i.e. ``TongsSettings.smoothing_window``; quaternions renormalised).
        ``actions`` (N, 8): time derivatives of ``states_smoothed``, per second (m/s, 1/s).
        ``angular_velocity`` (N, 3): world-frame angular velocity of the TCP (rad/s) from the smoothed
        quaternions. ``times`` (N,) s; ``valid`` (N,) bool (a full state); ``phase_ids`` (N,) int8 into
        ``phase_names``; ``contact`` (N,) bool; ``d1``, ``d2``, ``d3`` (N,) m; ``event_frames``,
        ``event_types`` (0 = close, 1 = open); ``contact_windows`` (W, 2) inclusive frames;
        ``state_names``.
    """
    fps = float(fps or result.fps)
    win = int(smoothing_window or result.smoothing_window)
    n = result.n_frames
    states = np.full((n, 8), np.nan)
    prev = None
    for k, T in enumerate(result.T_world_tcp):
        if T is None:
            continue
        q = _quat_wxyz(T[:3, :3])
        if prev is not None and q @ prev < 0:
            q = -q
        prev = q
        states[k, :3] = T[:3, 3]
        states[k, 3:7] = q
    states[:, 7] = result.opening_width
    sm = _nan_mean_filter(states, win)
    qn = np.linalg.norm(sm[:, 3:7], axis=1, keepdims=True)
    sm[:, 3:7] = sm[:, 3:7] / np.where(qn > 0, qn, np.nan)
    actions = _derivative(sm, fps)
    # angular velocity: omega = 2 dq/dt * conj(q) (vector part), world frame
    q, dq = sm[:, 3:7], actions[:, 3:7]
    w0, v0 = q[:, :1], q[:, 1:]
    dw, dv = dq[:, :1], dq[:, 1:]
    omega = 2 * (w0 * dv - dw * v0 - np.cross(dv, v0))
    phase_ids = np.array([PHASES.index(p) if p in PHASES else 0 for p in (result.phases or ["initial"] * n)],
                         dtype=np.int8)
    ev = result.events
    return {
        "states": states, "states_smoothed": sm, "actions": actions, "angular_velocity": omega,
        "times": np.arange(n, dtype=float) / fps, "valid": np.all(np.isfinite(states), axis=1),
        "phase_ids": phase_ids, "phase_names": np.array(PHASES), "contact": result.contact(),
        "d1": np.asarray(result.d1, float), "d2": np.asarray(result.d2, float), "d3": np.asarray(result.d3, float),
        "event_frames": np.array([e["frame"] for e in ev], dtype=np.int64),
        "event_types": np.array([0 if e["type"] == "close" else 1 for e in ev], dtype=np.int8),
        "contact_windows": np.array(result.contact_windows, dtype=np.int64).reshape(-1, 2),
        "state_names": np.array(STATE_NAMES),
    }


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` to ``path`` (.npz, compressed) atomically: a temporary file beside it, then
    ``os.replace``. Arrays must not be object arrays (they load with ``allow_pickle=False``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def tongs_from_bundle(bundle, settings: TongsSettings | None = None, on_frame: Callable[[], None] | None = None,
                      stats: DetectionStats | None = None) -> tuple[list[list[TagDetection]], TongsResult]:
    """:func:`detect_tag_sequence` then :func:`tongs_state` on a bundle; the result's warnings hold both's."""
    st = settings or TongsSettings()
    tags, warn = detect_tag_sequence(bundle, st, on_frame, stats)
    res = tongs_state(tags, st, bundle.meta.T_world_camera, bundle.meta.fps)
    res.warnings = warn + [w for w in res.warnings if w not in warn]
    return tags, res


# --------------------------------------------------------------------------------------------------
# evaluation against synthetic ground truth, and the marker comparison


def _gt_tag_ok(t: dict, width: int, height: int, inside_only: bool = False) -> bool:
    """A ground-truth tag that should be found: visible_fraction > 0.9 and side >= 20 px (and, with
    ``inside_only``, all corners at least 1 px inside the image)."""
    if not (t["visible_fraction"] > 0.9 and t["side_px"] >= 20):
        return False
    if inside_only:
        c = np.asarray(t["corners"], dtype=float)
        return bool(c.min() >= 1 and c[:, 0].max() < width - 1 and c[:, 1].max() < height - 1)
    return True


def _tag_errors(tags_per_frame: Sequence[Sequence[TagDetection]], gt: dict) -> dict[str, Any]:
    """Detection rate and pose errors of detected tags against ``gt["tags"]`` (synthetic ground truth)."""
    w, h = gt["width"], gt["height"]
    n_gt = n_hit = n_gt_in = n_hit_in = 0
    rot, pos = [], []
    for k, tags in enumerate(tags_per_frame):
        found = {d.id: d for d in tags}
        for t in gt["tags"][k]:
            d = found.get(t["id"])
            if _gt_tag_ok(t, w, h):
                n_gt += 1
                n_hit += d is not None
                if _gt_tag_ok(t, w, h, inside_only=True):
                    n_gt_in += 1
                    n_hit_in += d is not None
            if d is not None and d.T_camera_tag is not None:
                G = np.asarray(t["T_camera_tag"], dtype=float)
                rot.append(rotation_angle(d.T_camera_tag[:3, :3], G[:3, :3]))
                pos.append(float(np.linalg.norm(d.T_camera_tag[:3, 3] - G[:3, 3])))

    def q(a, p):
        return float(np.percentile(a, p)) if len(a) else float("nan")
    return {"gt_tags": n_gt, "detected_pct": 100.0 * n_hit / max(n_gt, 1),
            "gt_tags_inside": n_gt_in, "detected_pct_inside": 100.0 * n_hit_in / max(n_gt_in, 1),
            "rot_err_rad": q(rot, 50), "rot_err_rad_p95": q(rot, 95),
            "pos_err_mm": 1000 * q(pos, 50), "pos_err_mm_p95": 1000 * q(pos, 95), "poses": len(pos)}


def evaluate(bundle, tags_per_frame: Sequence[Sequence[TagDetection]], result: TongsResult) -> dict[str, Any]:
    """Errors of a tongs extraction against a synthetic bundle's ``ground_truth.json``.

    Returns a dict: ``tcp_rms_contact_mm`` (TCP position RMS error inside the ground truth's contact
    windows), ``tcp_rms_mm`` (all frames with a TCP), ``tcp_max_mm``, ``tcp_rot_median_rad``,
    ``width_err_median_mm`` / ``width_err_p95_mm`` / ``width_err_contact_max_mm``, ``d1_err_median_mm`` ..
    ``d3_err_median_mm``, ``window_start_err`` / ``window_end_err`` (frames, estimated minus true, per
    true window; None when unmatched), ``tcp_valid_pct``, and the tag figures of the detections
    (``detected_pct`` of ground-truth tags with visible_fraction > 0.9 and side >= 20 px,
    ``detected_pct_inside`` of those wholly inside the image, ``rot_err_rad``, ``pos_err_mm`` medians and p95).
    """
    gt = bundle.ground_truth()
    if gt is None or not gt.get("tongs"):
        raise ValueError("evaluate needs a synthetic tongs bundle (ground_truth.json with 'tongs')")
    n = len(bundle)
    g = gt["tongs"]
    tcp_gt = np.array([np.asarray(T, dtype=float)[:3, 3] for T in g["T_world_tcp"]])
    inwin = np.zeros(n, dtype=bool)
    for s, e in gt["contact_windows"]:
        inwin[s:e + 1] = True
    err = np.linalg.norm(result.tcp_positions() - tcp_gt, axis=1)
    rot = [rotation_angle(T[:3, :3], np.asarray(G, dtype=float)[:3, :3])
           for T, G in zip(result.T_world_tcp, g["T_world_tcp"]) if T is not None]
    werr = np.abs(result.opening_width - np.asarray(g["opening_width"], dtype=float))

    def nanq(a, p):
        a = np.asarray(a, dtype=float)
        a = a[np.isfinite(a)]
        return float(np.percentile(a, p)) if len(a) else float("nan")
    out: dict[str, Any] = {
        "tcp_rms_contact_mm": 1000 * float(np.sqrt(np.nanmean(err[inwin] ** 2))) if inwin.any() else float("nan"),
        "tcp_rms_mm": 1000 * float(np.sqrt(np.nanmean(err ** 2))) if np.isfinite(err).any() else float("nan"),
        "tcp_max_mm": 1000 * nanq(err, 100), "tcp_rot_median_rad": nanq(rot, 50),
        "tcp_valid_pct": 100.0 * float(result.valid.mean()) if n else 0.0,
        "width_err_median_mm": 1000 * nanq(werr, 50), "width_err_p95_mm": 1000 * nanq(werr, 95),
        "width_err_contact_max_mm": 1000 * nanq(werr[inwin], 100) if inwin.any() else float("nan"),
    }
    for key in ("d1", "d2", "d3"):
        gv = np.array([np.nan if v is None else v for v in g[key]], dtype=float)
        out[f"{key}_err_median_mm"] = 1000 * nanq(np.abs(getattr(result, key) - gv), 50)
    starts, ends = [], []
    for s, e in gt["contact_windows"]:
        best, ov = None, 0
        for s2, e2 in result.contact_windows:
            o = min(e, e2) - max(s, s2) + 1
            if o > ov:
                best, ov = (s2, e2), o
        starts.append(None if best is None else best[0] - s)
        ends.append(None if best is None else best[1] - e)
    out["window_start_err"], out["window_end_err"] = starts, ends
    out["windows_gt"], out["windows"] = gt["contact_windows"], result.contact_windows
    out.update(_tag_errors(tags_per_frame, gt))
    return out


def marker_comparison(bundles: Sequence[Any], max_frames: int | None = None,
                      settings: TongsSettings | None = None) -> list[dict[str, Any]]:
    """DeepClaw-style marker comparison on synthetic tongs bundles (paths or :class:`studio.io.Bundle`).

    Every method runs on whole frames (``max_frames`` first frames of each bundle, all when None) with
    per-id tag sizes (tongs tags from ``meta.json``, object tags ``object_tag_size``), against the
    ground truth's ``T_camera_tag``:

    - ArUco: OpenCV ``cv2.aruco`` on ``DICT_APRILTAG_36h11``, no corner refinement, image-only IPPE pose;
    - ArUco + SUBPIX: the same with ``cv2.cornerSubPix`` corners (tags.py's OpenCV default);
    - AprilTag: the AprilTag 3 library, image-only pose;
    - AprilTag + depth: tags.py's ``refine_pose_with_depth`` (RANSAC plane, up to 1000 depth pixels);
    - AprilTag + fast depth: this module's refinement (10 x 10 depth pixels);
    - AprilTag + fast depth, ROI tracking: :func:`detect_tag_sequence` as the tongs pipeline runs it;
    - checkerboard: skipped (``studio synth`` renders no checkerboard), a row says so.

    Returns rows ``{"method", "frames", "gt_tags", "detected_pct", "detected_pct_inside", "ms_per_frame"
    (wall, detection + pose, decoding excluded), "cpu_ms_per_frame", "rot_err_rad", "rot_err_rad_p95",
    "pos_err_mm", "pos_err_mm_p95"}`` (medians and 95th percentiles over all detected tags).
    """
    from studio.io import open_bundle
    from studio.perception.tags import refine_pose_with_depth

    st = settings or TongsSettings()
    bs = [open_bundle(b) if isinstance(b, (str, os.PathLike)) else b for b in bundles]
    methods = [
        ("ArUco (OpenCV DICT_APRILTAG_36h11, no refinement)", "opencv", "none", "none"),
        ("ArUco + SUBPIX corners", "opencv", "subpix", "none"),
        ("AprilTag (image only)", "apriltag", "subpix", "none"),
        ("AprilTag + depth (tags.py refinement)", "apriltag", "subpix", "tags"),
        ("AprilTag + fast depth (tongs.py)", "apriltag", "subpix", "fast"),
    ]
    frames = [(b, k) for b in bs for k in range(len(b) if max_frames is None else min(len(b), max_frames))]
    decoded = {}
    for b, k in frames:   # decode once, outside the timings
        decoded[(id(b), k)] = (cv2.cvtColor(b.color(k), cv2.COLOR_RGB2GRAY), b.depth_raw(k) if b.has_depth else None)
    rows = []
    for name, back, refine, depth_mode in methods:
        det = TagDetector(back, nthreads=1, corner_refine=refine, refine_edges=True)
        per_bundle: dict[int, list[list[TagDetection]]] = {id(b): [] for b in bs}
        wall = cpu = 0.0
        for b, k in frames:
            gray, raw = decoded[(id(b), k)]
            meta = b.meta
            K = np.asarray(meta.K, dtype=float)
            dist = _dist_of(meta)
            size, obj_size = _tag_sizes(st, meta.tag_size)
            size = size or 0.024
            t0, c0 = time.perf_counter(), time.thread_time()
            dets = det.detect_corners(gray)
            depth_m = None
            if depth_mode == "tags" and raw is not None:
                depth_m = raw.astype(np.float32) * np.float32(meta.depth_scale)
                depth_m[raw == 0] = np.nan
            for d in dets:
                s_i = obj_size if d.id in st.object_tags else size
                if depth_mode == "tags":
                    sols = ippe_solutions(d.corners, K, s_i, dist)
                    if not sols:
                        continue
                    d.T_camera_tag = d.T_camera_tag_image = sols[0][0]
                    if depth_m is not None:
                        fit = refine_pose_with_depth([S for S, _ in sols], d.corners, K, depth_m, dist)
                        d.depth_status = fit.status
                        if fit.T_camera_tag is not None:
                            d.T_camera_tag, d.refined_with_depth = fit.T_camera_tag, True
                else:
                    _pose_detection(d, K, dist, s_i, raw, meta.depth_scale, depth_mode == "fast", 0.25)
            wall += time.perf_counter() - t0
            cpu += time.thread_time() - c0
            per_bundle[id(b)].append(dets)
        rows.append(_comparison_row(name, bs, per_bundle, len(frames), wall, cpu))
    # the tongs pipeline: ROI tracking over the same frames
    per_bundle, wall, cpu = {}, 0.0, 0.0
    for b in bs:
        sub = b if max_frames is None or max_frames >= len(b) else _FirstFrames(b, max_frames)
        stats = DetectionStats()
        tags, _ = detect_tag_sequence(sub, st, stats=stats)
        per_bundle[id(b)] = tags
        wall += stats.detect_s + stats.pose_s
        cpu += stats.cpu_s
    rows.append(_comparison_row("AprilTag + fast depth, ROI tracking (tongs pipeline)", bs, per_bundle, len(frames),
                                wall, cpu))
    rows.append({"method": "checkerboard", "skipped": True,
                 "note": "not measured: studio synth renders no checkerboard target"})
    return rows


class _FirstFrames:
    """The first ``n`` frames of a bundle (the attributes detect_tag_sequence uses)."""

    def __init__(self, b, n: int):
        self._b, self._n = b, n
        self.meta, self.has_depth = b.meta, b.has_depth

    def __len__(self) -> int:
        return self._n

    def color(self, k: int) -> np.ndarray:
        return self._b.color(k)

    def depth_raw(self, k: int) -> np.ndarray | None:
        return self._b.depth_raw(k)


def _comparison_row(name: str, bs, per_bundle: dict, n_frames: int, wall: float, cpu: float) -> dict[str, Any]:
    tags_all: list[list[TagDetection]] = []
    gt_tags: list = []
    for b in bs:
        gt = b.ground_truth()
        tags = per_bundle[id(b)]
        tags_all.extend(tags)
        gt_tags.extend(gt["tags"][:len(tags)])
    gt0 = bs[0].ground_truth()
    e = _tag_errors(tags_all, {"tags": gt_tags, "width": gt0["width"], "height": gt0["height"]})
    return {"method": name, "frames": n_frames, "gt_tags": e["gt_tags"],
            "detected_pct": round(e["detected_pct"], 2), "detected_pct_inside": round(e["detected_pct_inside"], 2),
            "ms_per_frame": round(1000 * wall / max(n_frames, 1), 2),
            "cpu_ms_per_frame": round(1000 * cpu / max(n_frames, 1), 2),
            "rot_err_rad": round(e["rot_err_rad"], 5), "rot_err_rad_p95": round(e["rot_err_rad_p95"], 5),
            "pos_err_mm": round(e["pos_err_mm"], 3), "pos_err_mm_p95": round(e["pos_err_mm_p95"], 3)}
