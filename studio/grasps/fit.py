"""Does the object fit between the gripper's fingers? Its narrowest horizontal section against the opening.

A parallel gripper holds an object only across a section narrower than its opening. An object wider than
the opening in every horizontal direction (a 12 cm mug in the Panda's 8 cm) is a physical limit: no
plan of this robot lifts it, and a pinch of its wall or rim swings out in simulation (docs/robot.md). The
plan says so in its validity report, with the measured widths and the two fixes (a robot with a wider
gripper, or the object box drawn round a graspable part: a handle, an edge), instead of handing the user
a plan that fails silently in simulation.

The width is measured on the object's points (world frame, metres, z up) projected on the table plane:
for each horizontal direction, the spread of the points across it (the grasp proposals' cluster, already
cleared of the table, walls, the hand and stray readings); the narrowest over all directions. Trimming a
quantile of the points at either side is not done: the extreme points are a thin row along the object's
silhouette, and dropping 2 % of them at either side read a 7.95 cm cube as 6.9 cm.
A single depth view sees only the object's near side, so a width measured along the view can only be too
small: the figure is a lower bound of the true narrowest section, and the check never flags an object
that fits (it can miss one seen only edge-on).
"""

from __future__ import annotations

import numpy as np

#: directions searched (degrees between them, over half a turn)
STEP_DEG = 2.0
#: fewer points than this give no width (the object is barely seen)
MIN_POINTS = 30
#: an object within this much (m) of the opening is held with almost no room to close in: a warning
TIGHT_MARGIN_M = 0.005
#: a width measured from depth is trusted to this much (m): the depth's mixed pixels at the silhouette and
#: the 8 mm voxels widen it by up to about a voxel, so only wider than the opening by more is a problem
MEASURE_TOLERANCE_M = 0.01


def narrowest_width(points_world: np.ndarray | None) -> tuple[float, np.ndarray] | None:
    """(width m, unit direction (2,) world xy across which it is measured) of the points' narrowest
    horizontal section, or None with fewer than :data:`MIN_POINTS` finite points."""
    if points_world is None:
        return None
    p = np.asarray(points_world, float).reshape(-1, 3)
    p = p[np.all(np.isfinite(p), axis=1)]
    if len(p) < MIN_POINTS:
        return None
    xy = p[:, :2] - p[:, :2].mean(axis=0)
    ang = np.radians(np.arange(0.0, 180.0, STEP_DEG))
    dirs = np.stack([np.cos(ang), np.sin(ang)], axis=1)           # (D, 2)
    proj = xy @ dirs.T                                               # (N, D)
    widths = proj.max(axis=0) - proj.min(axis=0)
    k = int(np.argmin(widths))
    return float(widths[k]), dirs[k]


def gripper_fit_problem(width_m: float | None, opening_m: float, robot: str, window: list[int]) -> dict | None:
    """A blocking validity problem (kind ``gripper``) when the object's narrowest horizontal section
    ``width_m`` (:func:`narrowest_width`, m) is wider than the gripper's ``opening_m`` by more than
    :data:`MEASURE_TOLERANCE_M`; None when it fits or was not measured. ``window``: the contact window
    [start, end] (frames) it concerns."""
    if width_m is None or opening_m <= 0 or width_m <= opening_m + MEASURE_TOLERANCE_M:
        return None
    return {"kind": "gripper", "frame": int(window[0]), "index": 0, "segment": f"grasp of window {list(window)}",
            "narrowest_m": round(float(width_m), 4), "opening_m": round(float(opening_m), 4),
            "cause": f"the object's narrowest section is {width_m * 100:.1f} cm, the gripper ({robot}) opens "
                     f"{opening_m * 100:.1f} cm: it cannot close round the object in any direction",
            "fix": "choose a robot with a wider gripper, or mark a graspable part (draw the object box round a "
                   "handle or an edge narrower than the opening)"}


def tight_fit_warning(width_m: float | None, opening_m: float, window: list[int]) -> str | None:
    """A warning when the narrowest section ``width_m`` fits with less than :data:`TIGHT_MARGIN_M` to spare
    (or is over the opening by less than the measurement's tolerance)."""
    if width_m is None or not (opening_m - TIGHT_MARGIN_M < width_m <= opening_m + MEASURE_TOLERANCE_M):
        return None
    return (f"window {list(window)}: the object's narrowest section ({width_m * 100:.1f} cm) is within "
            f"{TIGHT_MARGIN_M * 1000:.0f} mm of the gripper's opening ({opening_m * 100:.1f} cm) or over it by less "
            "than the depth measures: only grasps square to its faces fit; a wider gripper would hold it more surely")
