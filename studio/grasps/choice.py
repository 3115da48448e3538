"""Which proposed grasp to pick up an object with, from its 3D extent and the gripper's opening.

The proposals (:mod:`studio.grasps.candidates`) are ranked by local quality near the demonstrated contact:
antipodal normals, narrowness, depth. On a round rigid object that fits between the open fingers (a mug,
a can, a bottle's body) that ranking often prefers a chord near the wall (a mug held by its side puts the
contact at its wall): the pads then squeeze a curved surface off its axis and it turns out of them in
MuJoCo (wide test demo 2002; docs/robot.md). A grasp whose closing line passes through the object's
vertical axis squeezes it across its full body instead, with no lever arm about the pads.

:func:`body_centre` estimates that axis from the object's cluster: the centre of its footprint's
bounding box in its horizontal principal axes (robust quantiles), which a one-sided view or a handle
biases far less than the points' mean (the camera sees the near side densely). :func:`across_body`
re-ranks the proposals by ``score * exp(-(d / sigma)^2) * exp(-(s / SPAN_SIGMA_M)^2)``, ``d`` the
horizontal distance of the closing line from that centre and ``s`` how much shorter the object's span
between the pads (the candidate's ``width``) is than the footprint's narrow extent: a line through the
axis may still hold a chord, across a top edge with a tilted approach (a 7.95 cm cube held 8 mm under its
top edge, 6.1 cm between the pads, slipped at lift-off: tuning demo 1088), when the object's narrow horizontal extent fits the gripper's opening (less the
sampler's width margin); an object wider than the gripper keeps the proposals' own order (a part of it
is grasped: a bottle's neck, a mug's wall or handle).

Frames: world z up, metres; ``T_world_grasp`` z = approach, y = closing axis.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

#: horizontal distance (m) of the closing line from the object's axis at which the preference falls to 1/e
BODY_SIGMA_M = 0.015
#: how much (m) shorter than the body's narrow extent the span between the pads may be before the preference
#: falls to 1/e (the extent is a robust quantile, so a square grasp spans 0-5 mm more or less than it)
SPAN_SIGMA_M = 0.01
#: footprint quantiles taken as the object's extent (depth noise and stray voxels at the extremes)
FOOTPRINT_QUANTILES = (0.03, 0.97)


def body_centre(points: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """``(centre_xy, extent_xy)``: the footprint's bounding-box centre (2,) world m and its extents (2,) m along
    the horizontal principal axes (largest first), from the object's cluster ``points`` (N, 3); None for fewer
    than 10 points."""
    P = np.asarray(points, float).reshape(-1, 3)[:, :2]
    if len(P) < 10:
        return None
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    q = (P - c) @ vt.T
    lo, hi = np.quantile(q, FOOTPRINT_QUANTILES[0], axis=0), np.quantile(q, FOOTPRINT_QUANTILES[1], axis=0)
    return c + ((lo + hi) / 2) @ vt, hi - lo


def line_distance(T_world_grasp: np.ndarray, centre_xy: np.ndarray) -> float:
    """Horizontal distance (m) of a grasp's closing line (through its centre along its y axis) from ``centre_xy``;
    a vertical closing axis has no horizontal line: the distance of its centre."""
    T = np.asarray(T_world_grasp, float)
    d = np.asarray(centre_xy, float) - T[:2, 3]
    y = T[:2, 1]
    n = float(np.linalg.norm(y))
    if n < 1e-6:
        return float(np.linalg.norm(d))
    y = y / n
    return float(abs(d[0] * y[1] - d[1] * y[0]))


def across_body(candidates: Sequence, points: np.ndarray | None, max_opening_m: float, margin_m: float = 0.004,
                sigma_m: float = BODY_SIGMA_M) -> tuple[int, str | None]:
    """``(index, why)``: the candidate (of ``candidates``, best first, each with ``T_world_grasp`` and ``score``)
    to grasp with, and the reason when it is not the first. Only an object whose narrow footprint extent fits
    ``max_opening_m - margin_m`` is re-ranked (see the module docstring); else 0 and None."""
    if not candidates or points is None:
        return 0, None
    fp = body_centre(points)
    if fp is None:
        return 0, None
    centre, ext = fp
    if float(np.min(ext)) > max_opening_m - margin_m:
        return 0, None
    narrow = float(np.min(ext))
    keyed = [float(c.score) * float(np.exp(-(line_distance(c.T_world_grasp, centre) / sigma_m) ** 2))
             * float(np.exp(-(max(0.0, narrow - float(getattr(c, "width", narrow))) / SPAN_SIGMA_M) ** 2))
             for c in candidates]
    k = int(np.argmax(keyed))
    if k == 0:
        return 0, None
    d = line_distance(candidates[k].T_world_grasp, centre)
    return k, (f"the object ({100 * float(np.min(ext)):.1f} cm across) fits the gripper: closing across its body "
               f"(the line {100 * d:.1f} cm from its axis; the best-ranked proposal's is "
               f"{100 * line_distance(candidates[0].T_world_grasp, centre):.1f} cm off)")
