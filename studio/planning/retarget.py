"""Retargeting: the demonstration's contact trajectory becomes end-effector targets and gripper events.

For each contact window (a skill): a pre-grasp ``pre_grasp_m`` back along the approach axis, a slow final
approach to the first contact point, close, follow the demonstrated path, open at the last contact point,
withdraw along the approach axis. Several windows become a sequence of skills. The hand's grasp point is
not the gripper's origin (the thesis' first failure), so a grasp offset (world, m) is added to every
contact point. When the contact path is an arc (a lid, a door), the gripper turns with it about the fitted
hinge axis instead of dragging the object along a chord (the thesis' "box pushed" failure).

The hinge skill (a lid): the handle is where the grasp (proposal) says, not where the hand was; the arc is
found inside the window even when it also holds reach or withdrawal frames; a lid's hinge is put at the
box's far top edge from the object's points (the circle fitted to a perceived path is centimetres off);
the grasp pose turns rigidly about that line by the demonstrated angles (a window that starts late first
turns the missing part from the handle's rest; a lid is opened at least past vertical, at most
``hinge_max_sweep_deg``); the gripper approaches half-open, tilted square to the handle's path, so that
a lid let go past vertical falls into the palm; it then moves along the opening tangent, backs out and
rises, and the way home keeps out of the opened lid (``EEPlan.keep_out``).

Frames: world z up, metres. End-effector frame (as the Panda's ``panda_hand_tcp``): z = approach
direction (out of the gripper, between the fingers), y = finger closing axis, x = y cross z.
"""

from __future__ import annotations

import hashlib

from dataclasses import dataclass, field
from typing import Literal, Sequence

import numpy as np

from pydantic import BaseModel, ConfigDict, Field

from studio.memo import Memo
from studio.transforms import make_T


class RetargetSettings(BaseModel):
    """How contact trajectories become gripper targets."""

    model_config = ConfigDict(extra="forbid")
    orientation: Literal["top_down", "side", "tongs"] = Field(
        "top_down", description="gripper orientation: 'top_down' (the thesis), 'side' (horizontal approach from "
        "the robot), 'tongs' (from the tongs' tags when present)")
    grasp_offset_m: list[float] = Field([0.0, 0.0, -0.02], min_length=3, max_length=3,
                                        description="added to every contact point (world, m): from the hand's grasp "
                                        "point to where the gripper's centre should be (not to a tongs' "
                                        "tool-centre point, already between the pads)")
    yaw_deg: float | None = Field(None, ge=-180, le=180, description="gripper yaw about world z for top-down grasps; "
                                  "None = close across the object's narrow side (or across a hinge's handle)")
    pre_grasp_m: float = Field(0.10, ge=0.0, le=0.5, description="pre-grasp distance back along the approach axis")
    approach_speed: float = Field(0.25, gt=0.0, le=1.0, description="speed scaling of the final approach and retreat")
    dwell_s: float = Field(0.4, ge=0.0, le=5.0, description="time to close or open the gripper")
    follow_decimate: int = Field(2, ge=1, le=30, description="use every n-th trajectory frame while following")
    articulated: Literal["auto", "yes", "no"] = Field("auto", description="treat contact paths as turning about "
                                                       "a hinge: 'auto' = when the path is an arc that a hinge explains")
    hinge_tilt: Literal["tangent", "balanced", "none"] = Field(
        "tangent", description="for a turn about a hinge, how the gripper is tilted at the grasp: 'tangent' = its "
        "approach axis square to the handle's path (the palm faces the way the handle moves, so a lid let go past "
        "vertical falls into the palm and the fingers slide off it), 'balanced' = tilted back by half the sweep "
        "so the wrist turns from -half to +half, 'none' = straight down; at most hinge_tilt_max_deg either way")
    hinge_tilt_max_deg: float = Field(30.0, ge=0.0, le=90.0, description="largest tilt (deg) at the grasp: "
                                      "more brings the hand and the open fingers down onto a flat lid")
    handle_pre_close: float = Field(0.45, ge=0.0, le=0.9, description="gripper command (0 open .. 1 closed) while "
                                    "approaching a hinge's handle: a half-open gripper (4.4 cm for the Panda) keeps the "
                                    "tilted fingers off the lid around a bar handle")
    hinge_release_m: float = Field(0.08, ge=0.0, le=0.3, description="after letting go of a handle, move this far "
                                   "along the lid's opening tangent (a lid falling open rides in the palm, then slides off)")
    hinge_backout_m: float = Field(0.065, ge=0.0, le=0.3, description="after the release move, back out of the handle "
                                   "this far along the approach axis")
    hinge_backout_rise: float = Field(0.15, ge=0.0, le=1.0, description="rise per metre of that back-out (easier "
                                      "to reach; within the open fingers' slack around the handle)")
    hinge_clear_m: float = Field(0.10, ge=0.0, le=0.5, description="then rise this far before going home")
    hinge_max_sweep_deg: float = Field(118.0, ge=10.0, le=360.0, description="turn a hinge at most this far (a noisy "
                                       "path's overshoot would press an opened lid against its stop)")
    refine_lid: bool = Field(True, description="put a lid's hinge at the box's top far edge (from the object's "
                             "points) instead of the centre of the circle fitted to the hand's path")
    lid_arc_trust_rms_m: float = Field(0.0025, ge=0.0, le=0.05, description="a lid's path this close to its fitted "
                                       "circle (RMS, m) keeps the circle's centre as the hinge: every point on the lid "
                                       "turns about the hinge, so a clean arc locates it to millimetres, the object's "
                                       "points only to 1-3 cm (a box on a riser, a handle above the lid)")
    robust_lid_arc: bool = Field(True, description="a lid path farther than lid_arc_trust_rms_m from its "
                                 "least-squares circle takes its hinge from a robust circle (robust_hinge) before "
                                 "the object's points")
    lid_arc_inlier_m: float = Field(0.006, gt=0.0, le=0.05, description="a noisy lid path's points within this "
                                    "distance (m) of a robust circle (RANSAC, horizontal axis) are on the lid's arc; "
                                    "frames where the grasp point jumped are not")
    lid_arc_min_inliers: float = Field(0.8, ge=0.0, le=1.0, description="the robust circle gives the hinge when this "
                                       "share of the path lies on it over at least arc_min_deg; else the hinge comes "
                                       "from the object's points")
    lid_hinge_height_tol_m: float = Field(0.02, ge=0.0, le=0.2, description="a robust hinge farther than this "
                                          "(m) in height from the lid's rim (object points) is not used")
    hinge_edge_quantile: float = Field(0.98, ge=0.5, le=1.0, description="quantile of the object's points across the "
                                       "hinge axis taken as the box's far edge (the hinge)")
    lid_top_quantile: float = Field(0.9, ge=0.5, le=1.0, description="quantile of the object's point heights taken as "
                                    "the lid's top (the hinge's height)")
    lid_thickness_m: float = Field(0.01, ge=0.0, le=0.1, description="the hinge is this far below the lid's top "
                                   "(at the lid's underside, on the box's rim)")
    lid_min_sweep_deg: float = Field(100.0, ge=0.0, le=180.0, description="open a lid (horizontal hinge) at least "
                                     "this far: one let go before vertical falls shut (0 = as demonstrated)")
    hinge_start_slack_deg: float = Field(12.0, ge=0.0, le=90.0, description="a contact path starting more than this "
                                         "far into the turn (seen from the handle on the object) started late: the "
                                         "follow starts at the handle and turns the missing part first")
    arc_min_deg: float = Field(30.0, ge=1.0, le=360.0, description="a contact path sweeping at least this angle on "
                               "a circle is treated as an articulated motion (lid, door)")
    hinge_min_radius_m: float = Field(0.06, ge=0.0, le=1.0, description="smallest hinge radius (m) of a turn: a "
                                      "handle sits at least this far from its hinge (tighter curves are a hand's wrist)")
    arc_max_rms_m: float = Field(0.012, gt=0.0, le=0.2, description="largest RMS distance of the path from the fitted "
                                 "circle for it to count as an arc")
    same_support_m: float = Field(0.03, ge=0.0, le=0.2, description="a carry that ends within this height of where "
                                  "it started puts the object down on the same support: the last part of the "
                                  "path is bent so the release happens at the grasp's height (0 = off)")
    min_height_m: float = Field(0.015, ge=0.0, le=0.2, description="contact points are kept at least this far "
                                "above the table (trajectories through the table are clipped and reported): the Panda's "
                                "finger tips reach 1 cm below the gripper's centre, plus 5 mm")


@dataclass
class Arc:
    """A circular arc fitted to points: centre (3,), unit axis (3,), radius (m), angles (N,) rad from the
    first point (right-handed about ``axis``), rms (m)."""

    centre: np.ndarray
    axis: np.ndarray
    radius: float
    angles: np.ndarray
    rms: float

    @property
    def sweep(self) -> float:
        return float(self.angles[-1] - self.angles[0]) if len(self.angles) else 0.0


def fit_arc(points: np.ndarray) -> Arc | None:
    """Best circle through ``points`` (N, 3) in their best-fit plane; None for fewer than 5 points or a
    degenerate (straight) path."""
    pts = points[np.all(np.isfinite(points), axis=1)]
    if len(pts) < 5:
        return None
    c0 = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - c0, full_matrices=False)
    if sv[1] < 1e-4:
        return None
    e1, e2 = vt[0], vt[1]
    normal = np.cross(e1, e2)      # (e1, e2, normal) right-handed: angles in the plane turn about normal
    xy = np.stack([(pts - c0) @ e1, (pts - c0) @ e2], axis=1)
    # algebraic circle fit: x^2 + y^2 + D x + E y + F = 0
    A = np.column_stack([xy, np.ones(len(xy))])
    b = -(xy ** 2).sum(axis=1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    cx, cy = -D / 2, -E / 2
    r2 = cx ** 2 + cy ** 2 - F
    if r2 <= 0:
        return None
    r = float(np.sqrt(r2))
    centre = c0 + cx * e1 + cy * e2
    ang = np.unwrap(np.arctan2(xy[:, 1] - cy, xy[:, 0] - cx))
    if ang[-1] < ang[0]:           # make the sweep positive about the axis
        normal = -normal
        e2 = -e2
        xy[:, 1] = -xy[:, 1]
        cy = -cy
        ang = np.unwrap(np.arctan2(xy[:, 1] - cy, xy[:, 0] - cx))
    in_plane = np.hypot(xy[:, 0] - cx, xy[:, 1] - cy) - r
    off_plane = (pts - c0) @ normal
    rms = float(np.sqrt(np.mean(in_plane ** 2 + off_plane ** 2)))
    return Arc(centre=centre, axis=normal / np.linalg.norm(normal), radius=r, angles=ang - ang[0], rms=rms)


def hinge_angles(arc: Arc, max_sweep: float = np.inf) -> np.ndarray:
    """The arc's angles (rad) made monotonic (a lid or door held by the hand does not turn back and
    forth; back-steps are perception noise): the running maximum, clipped to [0, min(sweep, max_sweep)]."""
    return np.clip(np.maximum.accumulate(arc.angles), 0.0, max(min(arc.sweep, max_sweep), 0.0))


def hinge_tilt(arc: Arc, p_grasp: np.ndarray, settings: RetargetSettings) -> float:
    """Tilt (rad, about ``-arc.axis``) of a top-down grasp at ``p_grasp`` for ``settings.hinge_tilt``.

    'tangent': the tilt that turns the gripper's backwards direction (-z_ee, straight up for a top-down
    grasp) onto the handle's opening tangent ``axis x (p_grasp - centre)``; 'balanced': half the sweep;
    'none': 0. Clipped to +-``hinge_tilt_max_deg``.
    """
    lim = np.radians(settings.hinge_tilt_max_deg)
    if settings.hinge_tilt == "none":
        return 0.0
    if settings.hinge_tilt == "balanced":
        return float(min(arc.sweep / 2, lim))
    t = np.cross(arc.axis, p_grasp - arc.centre)
    if np.linalg.norm(t) < 1e-9:
        return 0.0
    t /= np.linalg.norm(t)
    up = np.array([0.0, 0.0, 1.0])
    alpha = float(np.arctan2(arc.axis @ np.cross(up, t), up @ t))      # rotation about the axis taking up to t
    return float(np.clip(-alpha, -lim, lim))


def refine_lid_arc(arc: Arc, path: np.ndarray, p_handle: np.ndarray, object_points: np.ndarray | None,
                   settings: RetargetSettings) -> Arc:
    """A lid's hinge from the object's geometry rather than the hand's noisy arc (radius and centre of a
    circle fitted to 80-110 degrees of a perceived path are off by centimetres).

    The axis is made horizontal. With the object's points (world, m, before the contact) the hinge is put
    at the lid's underside (``lid_top_quantile`` of the points' heights less ``lid_thickness_m``) at its far edge from the handle
    ``p_handle`` across the axis (``hinge_edge_quantile``); the path's angles are then measured about that
    line. Without points, or when the path lies within ``lid_arc_trust_rms_m`` of its circle, only the axis is
    levelled."""
    axis = np.array([arc.axis[0], arc.axis[1], 0.0])
    if np.linalg.norm(axis) < 1e-6:
        return arc
    axis /= np.linalg.norm(axis)
    centre = arc.centre.copy()
    pts = None if object_points is None else np.asarray(object_points, float).reshape(-1, 3)
    robust = robust_hinge(path, axis, settings) \
        if settings.robust_lid_arc and arc.rms > settings.lid_arc_trust_rms_m else None
    if robust is not None and pts is not None and len(pts) >= 50:
        # the hinge is on the box's rim, under the lid's top: a circle through most of a path that drifts
        # smoothly (perceived box 1001: 83 % of it within 6 mm of a circle 3.8 cm too low) is not the lid's
        z_rim = float(np.quantile(pts[:, 2], settings.lid_top_quantile)) - settings.lid_thickness_m
        if abs(float(robust[2]) - z_rim) > settings.lid_hinge_height_tol_m:
            robust = None
    if robust is not None:
        centre = robust
    elif pts is not None and len(pts) >= 50 and arc.rms > settings.lid_arc_trust_rms_m:
        d = np.cross(axis, [0.0, 0.0, 1.0])
        if (arc.centre - p_handle) @ d < 0:
            d = -d                                    # from the handle towards the hinge
        q = (pts - p_handle) @ d
        q_back = float(np.quantile(q, settings.hinge_edge_quantile))
        z_top = float(np.quantile(pts[:, 2], settings.lid_top_quantile))
        if q_back > 0.03:
            centre = p_handle + q_back * d
            centre[2] = z_top - settings.lid_thickness_m
    u0 = path[0] - centre
    u0 -= (u0 @ axis) * axis
    v = path - centre
    v -= np.outer(v @ axis, axis)
    ang = np.unwrap(np.arctan2(np.cross(u0, v) @ axis, v @ u0))
    if ang[-1] < 0:                                    # keep the sweep positive about the axis
        axis, ang = -axis, -ang
    r = float(np.median(np.linalg.norm(v, axis=1)))
    return Arc(centre=centre, axis=axis, radius=r, angles=ang, rms=arc.rms)


def robust_hinge(path: np.ndarray, axis: np.ndarray, settings: RetargetSettings) -> np.ndarray | None:
    """The hinge (a point on it, world m) of a noisy lid path ``path`` (N, 3) turning about the horizontal
    unit ``axis``: a RANSAC circle (:func:`studio.grasps.circle.ransac_circle`) in the vertical plane across
    the axis, through the points within ``lid_arc_inlier_m`` of it. The least-squares circle of a perceived
    path is pulled centimetres off by the few frames where the grasp point jumps (to the hand's edge, a
    depth hole), and the object's points put the hinge at a riser's rim or under the handle bar (wide boxes
    pushed: docs/robot.md); most of a perceived path still lies on the lid's circle. None when under
    ``lid_arc_min_inliers`` of the path is on one circle, the inliers sweep less than ``arc_min_deg`` or
    the radius is under ``hinge_min_radius_m``."""
    from studio.grasps.circle import ransac_circle

    P = np.asarray(path, float).reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 8:
        return None
    e_u = np.cross(axis, [0.0, 0.0, 1.0])
    e_u /= max(float(np.linalg.norm(e_u)), 1e-9)
    uz = np.stack([(P - P[0]) @ e_u, P[:, 2] - P[0, 2]], axis=1)
    circ = ransac_circle(uz, settings.lid_arc_inlier_m, iterations=300, max_radius=0.6)
    if circ is None or circ.inlier_fraction < settings.lid_arc_min_inliers or circ.radius < settings.hinge_min_radius_m:
        return None
    rel = uz[circ.inliers] - circ.centre
    ang = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    if np.degrees(float(np.ptp(ang))) < settings.arc_min_deg:
        return None
    along = float(np.mean((P - P[0]) @ axis))
    return P[0] + circ.centre[0] * e_u + np.array([0.0, 0.0, circ.centre[1]]) + along * axis


_HINGE_MEMO = Memo(64)


def hinge_analysis(raw: np.ndarray, settings: RetargetSettings) -> tuple[Arc | None, bool, tuple | None]:
    """``(arc, articulated, sub)`` of a window's demonstrated path ``raw`` (N, 3), world m: the circle fitted
    to it (:func:`fit_arc`), whether it is a turn about a hinge (per ``settings.articulated``), and when it
    is not but part of it is, that part :func:`hinge_subwindow`'s ``(a, b, arc)`` (else None).

    Depends only on the path and the settings (not on the grasp), so it is memoised: a grasp edit re-plans
    without fitting again (the sub-window search is ~40 ms on a 10 s demonstration)."""
    h = hashlib.sha1(np.ascontiguousarray(raw, dtype=np.float64).tobytes())
    h.update(settings.model_dump_json().encode())
    key = h.hexdigest()
    hit = _HINGE_MEMO.get(key)
    if hit is not None:
        return hit
    arc = fit_arc(raw)      # the hinge is where the demonstrated path turns about (not shifted by the grasp)
    articulated = is_hinge_motion(arc, raw, settings) if settings.articulated == "auto" else \
        (settings.articulated == "yes" and arc is not None)
    sub = hinge_subwindow(raw, settings) if not articulated and settings.articulated == "auto" else None
    _HINGE_MEMO.put(key, (arc, articulated, sub))
    return arc, articulated, sub


def hinge_subwindow(path: np.ndarray, settings: RetargetSettings, step: int = 4
                    ) -> tuple[int, int, Arc] | None:
    """The part [a, b] (indices into ``path`` (N, 3), world m) that is a turn about a hinge, with its arc: the
    sub-window with the largest sweep that :func:`is_hinge_motion` accepts (a perceived contact window
    often includes some reach and withdrawal; the part must be at least half the window); None if there
    is none. A window that ends at the height it
    started from (a carry: up, over, down) has no lid in it. Candidates every ``step`` frames."""
    n = len(path)
    best = None
    for a in range(0, max(n - 10, 1), step):
        for b in range(n - 1, a + 9, -step):
            arc = fit_arc(path[a:b + 1])
            if b - a + 1 < 0.5 * n:
                break        # most of the window must be the turn (a carry's put-down also curves)
            if arc is not None and is_hinge_motion(arc, path[a:b + 1], settings):
                if abs(arc.axis[2]) < 0.8 and path[-1, 2] - path[0, 2] <= LID_RISE * arc.radius:
                    break    # a lid's window ends above where it starts; a carry's (up, over, down) does not
                if best is None or arc.sweep > best[2].sweep:
                    best = (a, b, arc)
                break        # shorter windows from this start sweep less
    return best


def hinge_start_angle(arc: Arc, p_grasp: np.ndarray, p_start: np.ndarray, settings: RetargetSettings) -> float:
    """How far (rad, about ``arc.axis``, >= 0) the turn had got when the contact path starts at ``p_start``,
    seen from the grasp at the handle ``p_grasp`` (the handle's rest): the angle between the two about the
    hinge, less ``hinge_start_slack_deg`` (the hand holds a handle a little off its centre)."""
    u, v = p_grasp - arc.centre, p_start - arc.centre
    u, v = u - (u @ arc.axis) * arc.axis, v - (v @ arc.axis) * arc.axis
    ang = float(np.arctan2(arc.axis @ np.cross(u, v), u @ v))
    return max(0.0, ang - np.radians(settings.hinge_start_slack_deg))


def hinge_withdraw(arc: Arc, R0: np.ndarray, p_grasp: np.ndarray, angle_end: float, settings: RetargetSettings
                   ) -> np.ndarray:
    """Poses (K, 4, 4) T_world_ee leaving an opened lid's handle after the release.

    A lid let go past vertical falls on open (one let go before vertical falls shut): either way its
    handle moves along the arc's tangent. The open gripper first moves ``hinge_release_m`` along the
    opening tangent at the handle (with the 'tangent' tilt that is straight back out of the grasp): it stays
    ahead of a falling handle, which rests in the palm, never pushing it against the lid's stop nor dragging
    it (and the box) sideways, and the fingers slide off the handle once the lid stops; then it backs out
    along its approach axis (``hinge_backout_m``, clear of the handle) and rises ``hinge_clear_m``, so the
    way home passes above the lid instead of sweeping it shut. ``R0``/``p_grasp``: the grasp at angle 0;
    angles rad about ``arc.axis``.
    """
    R_end = rodrigues(arc.axis, angle_end)
    T_rel = make_T(R_end @ R0, arc.centre + R_end @ (p_grasp - arc.centre))
    r = T_rel[:3, 3] - arc.centre
    tangent = np.cross(arc.axis, r)
    tangent /= max(np.linalg.norm(tangent), 1e-9)
    T1 = T_rel.copy()
    T1[:3, 3] += settings.hinge_release_m * tangent
    T2 = T1.copy()
    T2[:3, 3] -= settings.hinge_backout_m * T2[:3, 2]
    T2[2, 3] += 0.15 * settings.hinge_backout_m         # a little up: within the fingers' slack, easier to reach
    T3 = T2.copy()
    T3[2, 3] += settings.hinge_clear_m
    return np.array([T_rel, T1, T2, T3])


LID_RISE = 0.15     # a lid's path ends at least this many radii above its start (one opened to ~140 deg
                    # from a hand held 25 deg above the hinge's plane still ends 0.2 r higher); a carry ends level


def is_hinge_motion(arc: Arc | None, path: np.ndarray, settings: RetargetSettings) -> bool:
    """Whether a contact path is a turn about a fixed hinge rather than a carry.

    A door turns about a vertical axis (the path stays level); a lid about a horizontal one and its handle
    ends well above where it started. A pick-and-place also traces an arc (up, over, down) but ends at the
    height it started from, so it is not mistaken for a lid.
    """
    if arc is None or np.degrees(arc.sweep) < settings.arc_min_deg or arc.rms > settings.arc_max_rms_m \
            or arc.radius < settings.hinge_min_radius_m:
        return False
    if abs(arc.axis[2]) > 0.8:
        return True
    return abs(arc.axis[2]) < 0.3 and path[-1, 2] - path[0, 2] > LID_RISE * arc.radius


#: a lid's fitted hinge lies within these (m) of the object's top (height) and of its far top edge seen
#: from the handle (horizontally)
LID_TOP_TOL_M = 0.025
LID_EDGE_TOL_M = 0.035


def lid_by_geometry(arc: Arc | None, path: np.ndarray, object_points: np.ndarray | None,
                    settings: RetargetSettings) -> bool:
    """Whether a level-ending arc (a handle near its hinge: the hand ends about as high as it started, so
    :func:`is_hinge_motion`'s rise test misses it) is a lid turning about the object's top edge.

    From the object's points (world, m, before the contact): the arc's axis is horizontal, it sweeps at
    least ``arc_min_deg`` within ``arc_max_rms_m`` and ``hinge_min_radius_m``, the path starts and ends
    above its centre, and that centre lies on the object: within ``LID_TOP_TOL_M`` of the points' top
    (``lid_top_quantile``) and within ``LID_EDGE_TOL_M`` (horizontally) of the far top edge seen from the
    path's start (``hinge_edge_quantile``), where :func:`refine_lid_arc` puts the hinge. A carry's arc is
    centred between its start and end, below the object's top, far from its edge."""
    if arc is None or object_points is None or len(object_points) < 50 or abs(arc.axis[2]) >= 0.3 \
            or np.degrees(arc.sweep) < settings.arc_min_deg or arc.rms > settings.arc_max_rms_m \
            or arc.radius < settings.hinge_min_radius_m:
        return False
    if min(path[0, 2], path[-1, 2]) <= arc.centre[2]:
        return False
    pts = np.asarray(object_points, float).reshape(-1, 3)
    z_top = float(np.quantile(pts[:, 2], settings.lid_top_quantile)) - settings.lid_thickness_m
    if abs(arc.centre[2] - z_top) > LID_TOP_TOL_M:
        return False
    d = np.cross(arc.axis, [0.0, 0.0, 1.0])
    d[2] = 0.0
    if np.linalg.norm(d) < 1e-6:
        return False
    d /= np.linalg.norm(d)
    if (arc.centre - path[0]) @ d < 0:
        d = -d                                     # from the start (the handle) towards the fitted centre
    q_edge = float(np.quantile((pts - path[0]) @ d, settings.hinge_edge_quantile))
    q_centre = float((arc.centre - path[0]) @ d)
    return abs(q_centre - q_edge) <= LID_EDGE_TOL_M


def put_down_level(path: np.ndarray, z_release: float, fraction: float = 0.3) -> np.ndarray:
    """Bend the last ``fraction`` of ``path`` (N, 3) so it ends at height ``z_release`` (smoothly, from zero
    correction at the start of that part): the object is set down where it was picked up from, not
    pressed into or dropped onto the table by the perceived path's height error."""
    out = path.copy()
    n = len(path)
    k0 = int((1 - fraction) * (n - 1))
    if n - k0 < 2:
        out[-1, 2] = z_release
        return out
    w = np.linspace(0.0, 1.0, n - k0)
    w = w * w * (3 - 2 * w)
    out[k0:, 2] += w * (z_release - path[-1, 2])
    return out


def rodrigues(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix of ``angle`` rad about unit ``axis``."""
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def top_down_rotation(closing_dir: np.ndarray) -> np.ndarray:
    """R_world_ee of a gripper pointing straight down (z_ee = -z_world) closing along ``closing_dir``."""
    y = np.array([closing_dir[0], closing_dir[1], 0.0])
    if np.linalg.norm(y) < 1e-9:
        y = np.array([0.0, 1.0, 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], axis=1)


def side_rotation(approach_dir: np.ndarray) -> np.ndarray:
    """R_world_ee of a horizontal approach along ``approach_dir``, fingers closing horizontally."""
    z = np.array([approach_dir[0], approach_dir[1], 0.0])
    z /= np.linalg.norm(z)
    y = np.cross([0.0, 0.0, 1.0], z)
    return np.stack([np.cross(y, z), y, z], axis=1)


def narrow_axis(points_world: np.ndarray | None) -> np.ndarray | None:
    """The horizontal direction across an object's narrow side, from its 3D points (PCA); None if unknown."""
    if points_world is None or len(points_world) < 10:
        return None
    xy = points_world[:, :2] - points_world[:, :2].mean(axis=0)
    _, _, vt = np.linalg.svd(xy, full_matrices=False)
    minor = vt[1]
    return np.array([minor[0], minor[1], 0.0])


@dataclass
class Segment:
    """A piece of the end-effector plan.

    kind: 'free' (collision-free motion to ``poses[-1]``, planned in joint space), 'approach' and 'retreat'
    (straight, slow), 'follow' (the demonstrated path, timed by ``times``), 'dwell' (gripper closes/opens).
    poses: (K, 4, 4) T_world_ee. gripper: (K,) 0 open .. 1 closed. times: (K,) s from the segment start
    for 'follow' (the demonstration's timing), else None. frames: demonstration frame per pose or -1.
    """

    kind: str
    poses: np.ndarray
    gripper: np.ndarray
    speed: float = 1.0
    times: np.ndarray | None = None
    frames: list[int] = field(default_factory=list)
    skill: int = 0
    note: str = ""
    obstacles: list[dict] | None = None    # extra keep-out boxes ({center, size, R, name}) for a 'free' motion


@dataclass
class EEPlan:
    segments: list[Segment]
    warnings: list[str]
    arcs: list[Arc | None]
    keep_out: list[dict] = field(default_factory=list)   # boxes the motions after the skills must avoid


def lid_extent(arc: Arc, p_grasp: np.ndarray, object_points: np.ndarray | None) -> tuple[float, float] | None:
    """(length m from the hinge line towards and past the handle, width m along the axis) of the lid,
    from the object's points (world, m; the 98th percentiles), or None without enough points."""
    if object_points is None or len(object_points) < 50:
        return None
    pts = np.asarray(object_points, float).reshape(-1, 3) - arc.centre
    d = p_grasp - arc.centre
    d = d - (d @ arc.axis) * arc.axis
    d[2] = 0.0
    if np.linalg.norm(d) < 1e-6:
        return None
    d /= np.linalg.norm(d)
    along = pts @ arc.axis
    return (float(np.quantile(pts @ d, 0.98)),
            float(np.quantile(along, 0.99) - np.quantile(along, 0.01)))


def opened_lid_box(arc: Arc, p_grasp: np.ndarray, angle: float, width_m: float = 0.3, thickness_m: float = 0.04,
                   margin_m: float = 0.03, length_m: float | None = None) -> dict:
    """A keep-out box {center, size, R, name} (world, m) for a lid left open at ``angle`` (rad about
    ``arc.axis`` from the grasp): from the hinge line out to the handle, or to ``length_m`` when the lid
    reaches farther (a handle halfway along a long lid), plus ``margin_m``; ``width_m`` along the axis,
    ``thickness_m`` across the lid's plane."""
    r = p_grasp - arc.centre
    u0 = r - (r @ arc.axis) * arc.axis
    radius = max(float(np.linalg.norm(u0)), float(length_m or 0.0)) + margin_m
    u0 /= max(np.linalg.norm(u0), 1e-9)
    u = rodrigues(arc.axis, angle) @ u0
    n = np.cross(arc.axis, u)
    R = np.stack([u, arc.axis, n], axis=1)
    return {"center": (arc.centre + (r @ arc.axis) * arc.axis + u * radius / 2).tolist(),
            "size": [radius, width_m, thickness_m], "R": R.tolist(), "name": "opened lid"}


def _interp_missing(points: np.ndarray) -> np.ndarray:
    out = points.copy()
    ok = np.all(np.isfinite(out), axis=1)
    if ok.sum() < 2:
        return out
    idx = np.arange(len(out))
    for d in range(3):
        out[:, d] = np.interp(idx, idx[ok], out[ok, d])
    return out


def _first_rotation(settings: RetargetSettings, arc: Arc | None, tilt: float, T_grasp: np.ndarray | None,
                    tcp_pose: np.ndarray | None, p0: np.ndarray, object_points: np.ndarray | None) -> np.ndarray:
    """The gripper's rotation ``R_world_gripper`` at a window's first contact. ``arc``: the hinge for an
    articulated motion (else None), ``tilt`` (rad) how far the handle is turned about it there; ``T_grasp``:
    a chosen grasp; ``tcp_pose``: the tongs' T_world_tcp at that frame; ``p0``: the first contact point (m)."""
    if arc is not None and settings.yaw_deg is None and settings.orientation == "top_down":
        # a handle turning about a hinge: grip it from above (the lid's normal at the start), closing
        # across the handle, i.e. square to the hinge axis; the grasp gives only where the handle is
        h = np.array([arc.axis[0], arc.axis[1], 0.0])
        closing = np.cross([0.0, 0.0, 1.0], h) if np.linalg.norm(h) > 1e-6 else np.array([1.0, 0, 0])
        return rodrigues(arc.axis, -tilt) @ top_down_rotation(closing)
    if T_grasp is not None:
        R0 = np.asarray(T_grasp)[:3, :3]
        return rodrigues(arc.axis, -tilt) @ R0 if arc is not None else R0
    if settings.orientation == "tongs" and tcp_pose is not None:
        return np.asarray(tcp_pose)[:3, :3] @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
    if settings.orientation == "side":
        return side_rotation(p0[:2] - np.zeros(2) if np.linalg.norm(p0[:2]) > 1e-6 else np.array([1.0, 0, 0]))
    if settings.yaw_deg is not None:
        a = np.radians(settings.yaw_deg)
        closing = np.array([-np.sin(a), np.cos(a), 0.0])
    elif arc is not None:
        h = np.array([arc.axis[0], arc.axis[1], 0.0])
        closing = np.cross([0.0, 0.0, 1.0], h) if np.linalg.norm(h) > 1e-6 else np.array([1.0, 0, 0])
    else:
        closing = narrow_axis(object_points)
        if closing is None:
            closing = np.array([0.0, 1.0, 0.0])
    R0 = top_down_rotation(closing)
    return rodrigues(arc.axis, -tilt) @ R0 if arc is not None else R0


def retarget(trajectory_world: np.ndarray, windows: Sequence[Sequence[int]], fps: float, table_height: float | None,
             settings: RetargetSettings, object_points: np.ndarray | None = None,
             tcp_poses: list[np.ndarray | None] | None = None,
             grasps: Sequence[np.ndarray | None] | None = None,
             pre_close: Sequence[float | None] | None = None) -> EEPlan:
    """End-effector segments for every contact window of a demonstration.

    ``trajectory_world``: (N, 3) grasp points per frame (NaN = unknown), metres. ``windows``: inclusive
    frame ranges. ``object_points``: the object's 3D points (world) before contact, for the grasp yaw.
    ``tcp_poses``: per frame T_world_tcp from the tongs (orientation='tongs'). ``grasps``: per window a
    chosen grasp ``T_world_grasp`` (from the object's geometry, or the user's gizmo) or None: it replaces
    the grasp offset (the whole window's path is shifted so it starts at the grasp) and the orientation.
    ``pre_close``: per window the gripper command (0 open .. 1 closed) while approaching, or None (open; a
    hinge's handle: ``handle_pre_close``): the demonstrator's hand opening, when the grasp copies the hand.
    """
    warnings: list[str] = []
    segs: list[Segment] = []
    arcs: list[Arc | None] = []
    keep_out: list[dict] = []
    offset = np.asarray(settings.grasp_offset_m, dtype=float)
    if not windows:
        return EEPlan([], ["no contact window: nothing to plan; add a window in the studio or check the boxes"], [])
    for i, (s, e) in enumerate(windows):
        s, e = int(s), int(e)
        if not (0 <= s <= e < len(trajectory_world)):
            warnings.append(f"contact window [{s}, {e}] is outside the demonstration's 0..{len(trajectory_world) - 1}: skipped")
            arcs.append(None)
            continue
        path = _interp_missing(trajectory_world[s:e + 1])
        if not np.all(np.isfinite(path)):
            warnings.append(f"contact window [{s}, {e}] has no 3D grasp point: skipped; fix the hand boxes or depth")
            arcs.append(None)
            continue
        raw = path.copy()
        T_grasp = None if grasps is None or i >= len(grasps) else grasps[i]
        if T_grasp is not None:
            path = path + (np.asarray(T_grasp)[:3, 3] - path[0])
        elif tcp_poses is None or tcp_poses[s] is None:    # a tongs' tool-centre point is already between
            path = path + offset                            # the pads: the hand's offset is not added to it
        if table_height is not None:
            low = path[:, 2] < table_height + settings.min_height_m
            if low.any():
                warnings.append(f"skill {i + 1}: {int(low.sum())} contact point(s) below the table top "
                                f"(+{settings.min_height_m * 1000:.0f} mm) were raised to it; check the grasp offset")
                path[low, 2] = table_height + settings.min_height_m
        arc, articulated, sub = hinge_analysis(raw, settings)
        if not articulated and sub is None and settings.articulated == "auto" \
                and lid_by_geometry(arc, raw, object_points, settings):
            articulated = True
            warnings.append(f"skill {i + 1}: a turn about the object's top edge (a handle near its hinge)")
        if sub is not None:
            a, b, arc = sub
            warnings.append(f"skill {i + 1}: the turn about the hinge spans frames {s + a}..{s + b} of the "
                            f"window [{s}, {e}]; following that part")
            path = path[a:b + 1] + (path[0] - path[a])
            raw = raw[a:b + 1]
            s, e = s + a, s + b
            articulated = True
        if articulated and abs(arc.axis[2]) < 0.3 and settings.refine_lid:      # a lid: hinge from the box
            arc = refine_lid_arc(arc, raw, path[0], object_points, settings)
        tilt = 0.0
        if articulated:
            angles = hinge_angles(arc, np.radians(settings.hinge_max_sweep_deg))
            tilt = hinge_tilt(arc, path[0], settings)
            th0 = hinge_start_angle(arc, path[0], raw[0], settings) if T_grasp is not None else 0.0
            rate = max(float(angles[-1]) / max(len(angles) - 1, 1), 1e-3)     # rad per frame
            k_pre = int(np.ceil(th0 / rate)) if th0 > np.radians(3.0) else 0
            if k_pre:       # a late window: turn from the handle's rest (the grasp) to where the window starts
                warnings.append(f"skill {i + 1}: the window starts {np.degrees(th0):.0f} deg into the turn; the "
                                "follow starts at the handle found on the object")
                angles = np.concatenate([np.linspace(0.0, th0, k_pre, endpoint=False), th0 + angles])
                path = np.vstack([np.repeat(path[:1], k_pre, axis=0), path])
                s = s - k_pre
            if abs(arc.axis[2]) < 0.3 and np.degrees(angles[-1]) < settings.lid_min_sweep_deg:
                # a lid left open rests past vertical: a shorter perceived turn would let it fall shut
                warnings.append(f"skill {i + 1}: the lid turns {np.degrees(angles[-1]):.0f} deg in the demonstration's "
                                f"path; opened to {settings.lid_min_sweep_deg:.0f} deg so it stays open")
                angles = angles * (np.radians(settings.lid_min_sweep_deg) / max(float(angles[-1]), 1e-6))
        dz = path[-1, 2] - path[0, 2]
        if not articulated and settings.same_support_m > 0 and 0 < abs(dz) <= settings.same_support_m:
            path = put_down_level(path, path[0, 2])
        arcs.append(arc if articulated else None)
        tcp0 = tcp_poses[s] if settings.orientation == "tongs" and tcp_poses is not None else None
        R0 = _first_rotation(settings, arc if articulated else None, tilt, T_grasp, tcp0, path[0], object_points)
        # follow: rotate with the arc for articulated motions, else keep the grasp orientation
        idx = list(range(0, len(path), settings.follow_decimate))
        if idx[-1] != len(path) - 1:
            idx.append(len(path) - 1)
        follow = []
        for j in idx:
            if articulated:     # the grasp turns rigidly about the hinge, as the handle does (s + j may be < 0:
                # frames before the window when it started late)
                Rj = rodrigues(arc.axis, angles[j])
                follow.append(make_T(Rj @ R0, arc.centre + Rj @ (path[0] - arc.centre)))
                continue
            R = R0
            if settings.orientation == "tongs" and tcp_poses is not None and tcp_poses[s + j] is not None:
                R = np.asarray(tcp_poses[s + j])[:3, :3] @ np.array([[0, 0, 1], [0, 1, 0], [-1, 0, 0]], float)
            follow.append(make_T(R, path[j]))
        follow = np.array(follow)
        T_first, T_last = follow[0], follow[-1]
        approach_dir = T_first[:3, 2]
        T_pre = T_first.copy()
        T_pre[:3, 3] -= settings.pre_grasp_m * approach_dir
        g_pre = settings.handle_pre_close if articulated else 0.0
        if not articulated and pre_close is not None and i < len(pre_close) and pre_close[i] is not None:
            g_pre = float(np.clip(pre_close[i], 0.0, 1.0))
        if articulated:
            retreat = hinge_withdraw(arc, R0, path[0], float(angles[-1]), settings)
            ext = lid_extent(arc, path[0], object_points)
            keep_out.append(opened_lid_box(arc, path[0], float(angles[-1]), width_m=max(0.3, ext[1] + 0.04) if ext
                                           else 0.3, length_m=None if ext is None else ext[0]))
            note = "withdraw turning with the hinge, then clear the opened lid"
        else:
            T_post = T_last.copy()
            T_post[:3, 3] -= settings.pre_grasp_m * T_last[:3, 2]
            retreat = np.array([T_last, T_post])
            note = "withdraw"
        segs.append(Segment("free", T_pre[None], np.full(1, g_pre), skill=i, note="to pre-grasp"))
        segs.append(Segment("approach", np.array([T_pre, T_first]), np.full(2, g_pre), speed=settings.approach_speed,
                            frames=[-1, max(s, 0)], skill=i, note="slow final approach"))
        segs.append(Segment("dwell", T_first[None], np.ones(1), times=np.array([settings.dwell_s]), frames=[max(s, 0)],
                            skill=i, note="close"))
        segs.append(Segment("follow", follow, np.ones(len(follow)), times=np.array(idx, float) / fps,
                            frames=[max(s + j, 0) for j in idx], skill=i,
                            note="turn with the hinge" if articulated else "follow the demonstration"))
        segs.append(Segment("dwell", T_last[None], np.zeros(1), times=np.array([settings.dwell_s]), frames=[e],
                            skill=i, note="open"))
        segs.append(Segment("retreat", retreat, np.zeros(len(retreat)),
                            speed=min(1.0, 2 * settings.approach_speed) if articulated else settings.approach_speed,
                            frames=[e] + [-1] * (len(retreat) - 1), skill=i, note=note))
    return EEPlan(segs, warnings, arcs, keep_out)
