"""How deep a top-down grasp goes: the finger pads straddle the object's middle, not its top edge.

A rigid round object (a ball, a can lying or standing, a mug) held by the upper part of the pads near its
top is squeezed up and out of the gripper: the contact normals there point up and outwards. Seated so the
pads' middle is at the object's mid-height (where a convex object is widest), the squeeze is horizontal.
Two limits hold it back: the palm (the pads' upper end, ``finger_depth_m - tip_offset_m`` above the
grasp centre) must stay ``palm_clear_m`` above the object's top, and the finger tips
(``tip_offset_m`` below the centre) ``table_clear_m`` above the table.

Frames: world z up, metres; ``T_world_grasp`` as in :mod:`studio.grasps.candidates` (z = approach,
y = closing axis). Only lowers a grasp, along its approach axis; a grasp more than ``max_tilt_deg`` off
vertical is left as it is (a tilted grasp holds an edge or a corner: pushed deeper it presses into the
object, as on a 7.75 cm cube of the wide distribution).
"""

from __future__ import annotations

import numpy as np

from studio.grasps.candidates import GripperGeometry

PALM_CLEAR_M = 0.005
TABLE_CLEAR_M = 0.005
MAX_TILT_DEG = 10.0
TOP_QUANTILE = 0.95


def seated_height(object_height_m: float, table_height: float, g: GripperGeometry,
                  palm_clear_m: float = PALM_CLEAR_M, table_clear_m: float = TABLE_CLEAR_M) -> float:
    """World z (m) of a top-down grasp centre whose pads' middle is at the object's mid-height, within
    the palm and table limits of the module docstring (the palm limit wins when they disagree)."""
    up = g.finger_depth_m - g.tip_offset_m         # pads' upper end above the grasp centre
    mid = 0.5 * (up - g.tip_offset_m)              # pads' middle above the centre
    z = table_height + 0.5 * object_height_m - mid
    z = max(z, table_height + table_clear_m + g.tip_offset_m)
    return max(z, table_height + object_height_m + palm_clear_m - up)


def seat_grasp(T_world_grasp: np.ndarray, object_points: np.ndarray | None, table_height: float,
               g: GripperGeometry, max_tilt_deg: float = MAX_TILT_DEG) -> tuple[np.ndarray, float]:
    """``(T, lowered_m)``: the grasp moved down along world z to :func:`seated_height` when it points
    down and sits higher (object height: the ``TOP_QUANTILE`` of ``object_points`` (N, 3) world m above
    the table); unchanged (and 0) otherwise."""
    T = np.asarray(T_world_grasp, float).copy()
    if object_points is None or len(object_points) < 10:
        return T, 0.0
    if T[2, 2] > -np.cos(np.radians(max_tilt_deg)):       # approach axis not pointing down
        return T, 0.0
    pts = np.asarray(object_points, float).reshape(-1, 3)
    h = float(np.quantile(pts[:, 2], TOP_QUANTILE)) - table_height
    if h <= 0:
        return T, 0.0
    z = seated_height(h, table_height, g)
    if T[2, 3] <= z:
        return T, 0.0
    lowered = float(T[2, 3] - z)
    T[:3, 3] += (lowered / max(-T[2, 2], 1e-6)) * T[:3, 2]     # along the approach, down by ``lowered``
    return T, lowered
