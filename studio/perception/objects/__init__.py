"""The manipulated object, per frame: from the bundle's text prompt, the object's own AprilTag, user
keyframes, or detections imported from another detector.

Frames and units
----------------
Boxes are ``[x0, y0, x1, y1]`` in full-resolution image pixels, ``x`` = column, ``y`` = row, the end
exclusive (a box around pixels 10..19 is ``[10, y0, 20, y1]``), as the synthetic ground truth's
``object_box`` (the *visible* extent of the object). 3D work happens in the camera's optical frame and
in the world (z up), metres, through ``studio.perception.geometry`` (the table plane).

Detectors (``ObjectSettings.detector``)
---------------------------------------
``"builtin"`` (default): the prompt is parsed (:func:`parse_prompt`): colour words give HSV ranges,
kind words give a size prior (largest extent, metres) and a shape, part words ("handle", "lid") name
parts, ``tag N`` names the object's own AprilTag.

1. Colour: a (90 hue x 32 saturation x 16 value) HSV look-up table gives each pixel's object
   probability. It starts as the prompt's HSV ranges; from the first confident detection (or the first
   user keyframe) it becomes **adaptive to the video**: a Bayes ratio ``N_obj / (N_obj + N_bg)`` of
   smoothed hue-saturation histograms of the object's pixels against the rest of the frame (for white /
   black / grey: saturation-value), capped by the prompt's ranges widened by a margin, so that it cannot
   drift to another colour. The skin of a hand visible in that frame counts as background.
2. Depth: the table plane is fitted once (``geometry.table_plane`` on three frames); a pixel's height
   above it is ``B + A(u, v) z``, turned into per-pixel raw-depth thresholds, so "on the table" and
   "too high" are two integer comparisons per pixel. Pixels closer to the plane than ``table_margin_m``
   or higher than ``max_height_m`` are not object pixels (pixels without depth are judged on colour);
   at box edges a smaller margin (``edge_table_margin_m``) keeps the object's bottom row, which touches
   the table.
3. Clusters: outer contours of colour AND above-table. The first detection (frames 0, 3, 6, ...) is the
   largest component whose metric size (extent x median depth / focal length) fits the size prior, that
   stands above the table (most of its pixels with depth) and is not mostly inside a hand box.
   Without a colour word the above-table pixels, cut along depth steps (``depth_step_m``), are
   clustered; the cluster resting on the table, away from the image border, filled and of the kind's
   shape and size wins; its colour is then learned and tracking goes on with colour.
4. Tracking, forwards from the first detection then backwards from it: only a gate around the
   previous box is analysed (moved by the box's velocity, at least the object's usual size around its
   centre, widened by ``gate_margin``), at full resolution when it holds at most ``roi_full_res_px``
   pixels, else at ``work_scale`` with the box edges refined at full resolution in strips along them.
   Every blob in the gate down to ``sliver_fraction`` of the object's usual area counts, unless under
   ``MIN_DEPTH_SHARE`` (20 %) of its pixels have depth (a hole in the depth image of the object's colour,
   e.g. on a table-coloured table: nothing shows it stands above the table), and the box is their union: when the hand hides part of the object, the box is its *visible* extent (the ground
   truth's convention). When the gate is empty the whole frame is searched (at ``work_scale``) and a
   blob re-acquires the object only when it is large (``reacquire_fraction`` of the usual area) and of
   the right size. (A 3D-centroid gate was not needed: the 2D gate never jumped on the synthetic tasks.)
5. Parts: for "red box with a handle" the reported box is the whole box incl. lid and handle (the
   ground truth's object box): the coloured body's extent, which holds the handle in these views
   (adding low-saturation parts to it measured worse). ``report="part"`` reports the part alone: pixels
   standing above the table next to the body, of low saturation, not skin-coloured, not the body's
   colour (a cream or metal handle); the whole object when no such part is seen.
6. Own tag: when ``tag_id`` is set (or the prompt says "tag 10") and ``tags`` are given, a frame where
   that tag is seen anchors the box on the tag's quad (with its white margin), grown by the colour
   blobs around it (``source="tag"``).

Hands: skin is kept out by the adaptive colour model, by refusing first detections and re-acquisitions
mostly inside a ``hand_boxes`` box, by cutting hand boxes out of depth-only clusters, and for parts by a
skin-colour test.

When the object is lost (fully hidden, out of view, no blob in the gate) the frame gets a **'tracked'
prediction with a lower score**, not None: template matching (``cv2.matchTemplate``, normalised
cross-correlation) of the last measured appearance, drift-blended into the next known box; where the
template no longer matches, the box is interpolated towards the next known box (``"interpolated"``, at
most ``max_gap_frames`` apart) or held for ``max_hold_frames``; frames beyond are None. Consumers wanting
measured boxes only keep ``source`` in ("color", "depth", "tag", "user", "imported").

``"tag"``: only frames where the object's tag is seen are detections (grown by the colour blobs around
the tag); the others are filled from them as for ``"imported"``: boxes from a file (next section), whose
gaps are filled by a colour tracker seeded from the known box before the gap (its colour learned from
that box; ``"tracked"``), forwards, and backwards before the first known box, then as above.

User keyframes
--------------
``keyframes`` ``{frame: [x0, y0, x1, y1]}`` (and ``initial_box`` on ``initial_frame``) are inputs: they
are returned unchanged on their frames (``source="user"``, score 1) whatever the detector says, they
teach the colour model (the first keyframe: its pixels of the prompt's colour, else above the table,
else the box's core) and reset the tracking gate (each keyframe): the built-in detector tracks from each
keyframe forwards (and backwards from the first). Frames the detector cannot measure are tracked from
the keyframe and blended into the next one (``"tracked"``), or interpolated. With
``detector="imported"`` and an empty file, keyframes alone are tracked through the video.

Imported results (GroundingDINO, OWL-ViT, ... run elsewhere)
------------------------------------------------------------
JSON, either::

    {"frames": [{"frame": 0, "box": [x0, y0, x1, y1], "score": 0.83, "label": "green stuffed toy"},
                {"frame": 1, "box": null}, ...]}

(frames not listed have no detection; several entries for one frame: the highest score wins; "score"
defaults to 1, "label" is optional and ignored), or a bare list with one entry per frame, each a box
``[x0, y0, x1, y1]``, ``null``, or ``{"box": ..., "score": ...}``. NPZ: ``boxes`` float (N, 4) with a
row of NaN for "no detection", optional ``scores`` (N,). N = number of frames of the bundle. Boxes are
full-resolution pixels ``[x0, y0, x1, y1]`` (not normalised, not centre-size); they are clipped to the
image. Problems raise :class:`ObjectResultsError` naming the file, the problem and the fix.

Bad input never crashes the detector: no object found -> every frame None and a warning naming the
prompt; no colour word -> depth-only clustering with a warning; no depth -> colour only with a
warning; neither -> None everywhere unless keyframes are given.

Modules
-------
- :mod:`studio.perception.objects.result`
- :mod:`studio.perception.objects.settings`
- :mod:`studio.perception.objects.prompt`
- :mod:`studio.perception.objects.colour`
- :mod:`studio.perception.objects.table`
- :mod:`studio.perception.objects.regions`
- :mod:`studio.perception.objects.measure`
- :mod:`studio.perception.objects.builtin`
- :mod:`studio.perception.objects.gaps`
- :mod:`studio.perception.objects.imported`
- :mod:`studio.perception.objects.detect`

Every name is importable from here as before (``from studio.perception.objects import X``).
"""

from __future__ import annotations

from studio.geometry.boxes import box_iou  # noqa: F401 - its old path studio.perception.objects.box_iou
from studio.perception.objects.builtin import _Builtin  # noqa: F401
from studio.perception.objects.colour import (  # noqa: F401
    _H_CENTRES,
    _RANGES,
    _S_CENTRES,
    _V_CENTRES,
    _ColourModel,
    _flat,
    _lookup,
    _range_lut,
    _skin_lut,
    _smooth,
)
from studio.perception.objects.detect import _per_frame, detect_objects  # noqa: F401
from studio.perception.objects.gaps import _fill_gaps, _fill_run, _gray_small, _track_template  # noqa: F401
from studio.perception.objects.imported import _FORMAT_HINT, _parse_box, _parse_score, load_object_results  # noqa: F401
from studio.perception.objects.measure import _Measure, _State  # noqa: F401
from studio.perception.objects.prompt import (  # noqa: F401
    _COLOUR_SYNONYMS,
    _DEFAULT_SIZE,
    _KIND_SYNONYMS,
    _STOP_WORDS,
    COLOURS,
    KINDS,
    PART_WORDS,
    ColourRange,
    KindPrior,
    PromptQuery,
    parse_prompt,
)
from studio.perception.objects.regions import (  # noqa: F401
    _KERNEL3,
    _clip_box,
    _Component,
    _components,
    _inside_fraction,
    _tag_corners,
    _union,
    _View,
)
from studio.perception.objects.result import MEASURED_SOURCES, SOURCES, ObjectDetection, ObjectResultsError  # noqa: F401
from studio.perception.objects.settings import ObjectSettings  # noqa: F401
from studio.perception.objects.table import _Geometry  # noqa: F401

__all__ = [
    "ObjectSettings", "ObjectDetection", "PromptQuery", "ObjectResultsError", "parse_prompt",
    "detect_objects", "load_object_results", "box_iou", "COLOURS", "KINDS",
]
