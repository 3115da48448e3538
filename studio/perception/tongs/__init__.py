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
refusals) on a 10 x 10 grid of depth pixels per tag, seeded by the IPPE normals instead of RANSAC
(its cost and accuracy: ``docs/tongs.md``).

Modules
-------
- :mod:`studio.perception.tongs.settings`
- :mod:`studio.perception.tongs.result`
- :mod:`studio.perception.tongs.poses`
- :mod:`studio.perception.tongs.layout`
- :mod:`studio.perception.tongs.search`
- :mod:`studio.perception.tongs.state`
- :mod:`studio.perception.tongs.npz`
- :mod:`studio.perception.tongs.run`
- :mod:`studio.perception.tongs.evaluation`
- :mod:`studio.perception.tongs.comparison`

Every name is importable from here as before (``from studio.perception.tongs import X``). In
:func:`studio.pipeline.extract` the tag stage runs in the worker process beside the hands. Measured
figures (accuracy, cost per frame and per tag): ``docs/tongs.md``. :func:`marker_comparison`
gives the DeepClaw-style table (ArUco, AprilTag with and without depth).
"""

from __future__ import annotations

from studio.perception.tongs.comparison import _comparison_row, _FirstFrames, marker_comparison  # noqa: F401
from studio.perception.tongs.evaluation import _gt_tag_ok, _tag_errors, evaluate  # noqa: F401
from studio.perception.tongs.layout import (  # noqa: F401
    _drop_inconsistent,
    _frame_from_axes,
    _Layout,
    _LayoutPredictor,
    _mean_rotation,
    _tag_pose,
    _unit,
)
from studio.perception.tongs.npz import _quat_wxyz, save_npz, state_action_arrays  # noqa: F401
from studio.perception.tongs.poses import (  # noqa: F401
    _GRID,
    _GRID_W,
    _depth_fit_batch,
    _dist_of,
    _ippe,
    _masked_median,
    _pose_detection,
    _pose_detections,
    _side_px,
    _tag_sizes,
)
from studio.perception.tongs.result import PHASES, STATE_NAMES, TongsFrame, TongsResult, _empty_result  # noqa: F401
from studio.perception.tongs.run import tongs_from_bundle  # noqa: F401
from studio.perception.tongs.search import (  # noqa: F401
    DetectionStats,
    TagPoser,
    _dedupe,
    _merge_boxes,
    _Reader,
    _RoiTracker,
    crop_detect,
    detect_tag_sequence,
)
from studio.perception.tongs.settings import TongsSettings  # noqa: F401
from studio.perception.tongs.state import (  # noqa: F401
    _derivative,
    _events_and_windows,
    _frames_text,
    _interp_gaps,
    _median3,
    _nan_mean_filter,
    _phases,
    tongs_state,
)

__all__ = ['DetectionStats', 'PHASES', 'STATE_NAMES', 'TagPoser', 'TongsFrame', 'TongsResult', 'TongsSettings', 'crop_detect', 'detect_tag_sequence', 'evaluate', 'marker_comparison', 'save_npz', 'state_action_arrays', 'tongs_from_bundle', 'tongs_state']
