"""The built-in hand detector: skin colour + depth, no downloaded weights (``HandSettings.detector="builtin"``).

How it works
------------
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

from studio.perception.hands.builtin.detector import _Builtin, _Prepared, _Table, _HandPart  # noqa: F401
from studio.perception.hands.builtin.helpers import (_GRASP_W, _S, _chroma, _components, _cov0,  # noqa: F401
                                                     _fit_skin, _mahalanobis2, _mean0, _median1, _nanmedian0,
                                                     _prior_mask, _SkinModel)
from studio.perception.hands.builtin.stream import (_CHUNK, _iter_builtin, _run_builtin, _smooth_points,  # noqa: F401
                                                    _worker_init, _worker_prepare)
