"""Did the simulated robot do what the demonstration did? Metrics, a success flag and failure reasons.

``judge(run, task, demo)`` reads a :class:`studio.sim.execute.SimRun`. ``demo`` (all optional except as
noted, world frame, metres, seconds on the plan's clock):

- ``place_position`` [x, y, z]: where the object ends up in the demonstration (its frame origin, the
  bottom-face centre); pick-and-place and tongs. Without it the last ``object_path`` point is used.
- ``object_path`` (N, 3): the demonstrated object origin over time (for example the synthetic ground
  truth's ``T_world_object`` translations, or the lifted grasp trajectory minus the grasp offset).
- ``release_time``: when the demonstration lets go.
- ``path_tolerance``, ``place_tolerance``: override the tolerances below.

Pick-and-place (and tongs) criteria, all of which must hold:

- grasped: every finger touches the object while the gripper is commanded closed; it counts as held
  while every finger touches it (gaps under 50 ms ignored) and it stays within ``SLIP_MAX`` = 2 cm of
  where it sat in the hand (``slip`` reports the largest such drift);
- lifted: the object rises at least ``LIFT_MIN`` = 5 cm above its settled start height (not when the
  demonstration slides it along the table: its ``object_path`` never rises that much);
- carried along the demonstrated path: the mean distance from the object's positions while held to the
  demonstrated path (a polyline) is within ``PATH_TOL`` = 4 cm (only when ``object_path`` is given);
- not dropped: the object does not leave the fingers while the gripper is still closed, nor is it let go
  more than ``DROP_HEIGHT`` = 3 cm above its start height farther than the place tolerance from the
  place, nor more than ``EARLY_RELEASE_S`` = 0.3 s before ``release_time`` when that is given;
- released and placed: it ends out of the gripper with its origin within ``PLACE_TOL`` = 5 cm of
  ``place_position`` in the table plane (x, y; height and orientation are reported, not judged).

Box opening: the lid's hinge angle at the end >= 90 degrees and the box base moved at most
``PUSH_TOL`` = 2 cm (``box_pushed`` otherwise; displacement = the largest distance of the base origin
from its settled start).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from studio.errors import SettingsError
from studio.sim.execute import SimRun

LIFT_MIN = 0.05
PATH_TOL = 0.04
PLACE_TOL = 0.05
DROP_HEIGHT = 0.03
EARLY_RELEASE_S = 0.3
PUSH_TOL = 0.02
LID_MIN = np.pi / 2
HOLD_SMOOTH_S = 0.05
SLIP_MAX = 0.02


@dataclass
class Verdict:
    """The outcome of one simulated execution. Lengths in m, angles in rad (and degrees in ``to_json``)."""

    task: str
    success: bool
    reasons: list[str] = field(default_factory=list)
    grasped: bool = False
    grasp_time: float | None = None
    release_time: float | None = None
    lift_height: float | None = None
    path_error: float | None = None
    place_error: float | None = None
    place_height_error: float | None = None
    dropped: bool = False
    slip: float | None = None
    final_tilt: float | None = None
    lid_angle: float | None = None
    lid_angle_max: float | None = None
    box_pushed: bool = False
    base_displacement: float | None = None
    base_rotation: float | None = None
    robot_table_contact_s: float = 0.0
    thresholds: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        def r(x, n=4):
            return None if x is None else round(float(x), n)

        return {
            "task": self.task, "success": bool(self.success), "reasons": list(self.reasons),
            "grasped": bool(self.grasped), "grasp_time": r(self.grasp_time, 3), "release_time": r(self.release_time, 3),
            "lift_height": r(self.lift_height), "path_error": r(self.path_error), "place_error": r(self.place_error),
            "place_height_error": r(self.place_height_error), "dropped": bool(self.dropped), "slip": r(self.slip),
            "final_tilt_deg": r(None if self.final_tilt is None else np.degrees(self.final_tilt), 2),
            "lid_angle_rad": r(self.lid_angle), "lid_angle_deg": r(None if self.lid_angle is None
                                                                   else np.degrees(self.lid_angle), 2),
            "lid_angle_max_deg": r(None if self.lid_angle_max is None else np.degrees(self.lid_angle_max), 2),
            "box_pushed": bool(self.box_pushed), "base_displacement": r(self.base_displacement),
            "base_rotation_deg": r(None if self.base_rotation is None else np.degrees(self.base_rotation), 2),
            "robot_table_contact_s": r(self.robot_table_contact_s, 3),
            "thresholds": dict(self.thresholds),
        }


def _closing(mask: np.ndarray, w: int) -> np.ndarray:
    """Fill gaps shorter than ``w`` samples in a boolean series (morphological closing)."""
    if w <= 1 or not mask.any():
        return mask.copy()
    out = mask.copy()
    idx = np.flatnonzero(mask)
    gaps = np.flatnonzero(np.diff(idx) > 1)
    for g in gaps:
        a, b = idx[g], idx[g + 1]
        if b - a - 1 < w:
            out[a:b] = True
    return out


def _polyline_distance(p: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Distance (m) of each point ``p`` (K, 3) to the polyline ``path`` (N, 3)."""
    if len(path) == 1:
        return np.linalg.norm(p - path[0], axis=1)
    a, b = path[:-1], path[1:]
    ab = b - a
    L2 = np.maximum(np.sum(ab * ab, axis=1), 1e-12)
    s = np.clip(np.einsum("kij,ij->ki", p[:, None, :] - a[None], ab) / L2, 0.0, 1.0)
    closest = a[None] + s[..., None] * ab[None]
    return np.min(np.linalg.norm(p[:, None, :] - closest, axis=2), axis=1)


def _quat_angle(q0: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between unit quaternions ``q0`` (4,) and each row of ``q`` (K, 4)."""
    c = np.abs(q @ q0) / (np.linalg.norm(q, axis=1) * np.linalg.norm(q0))
    return 2 * np.arccos(np.clip(c, -1.0, 1.0))


def _tilt(q: np.ndarray) -> float:
    """Angle (rad) between the body's z axis and world z for a quaternion (w, x, y, z)."""
    w, x, y, z = q / np.linalg.norm(q)
    return float(np.arccos(np.clip(1 - 2 * (x * x + y * y), -1.0, 1.0)))


def _in_hand(run: SimRun) -> np.ndarray:
    """(S, 3) object origin in the ee frame."""
    return np.einsum("kji,kj->ki", run.ee_rot, run.object_pos - run.ee_pos)


def _holding(run: SimRun) -> tuple[int | None, int | None, float | None]:
    """Grasp index, release index (or None) and the largest slip before the release (m).

    Grasp: the first step at which every finger touches the object while the gripper is commanded closed.
    Held from there while every finger touches it (gaps < 50 ms ignored) and the object stays within
    ``SLIP_MAX`` of where it sat in the hand 0.2 s after the grasp.
    """
    if run.finger_contact.shape[1] == 0:
        return None, None, None
    touch = run.finger_contact.all(axis=1)
    ks = np.flatnonzero(touch & (run.gripper_cmd > 0.5))
    if not len(ks):
        return None, None, None
    k_g = int(ks[0])
    held = _closing(touch, int(round(HOLD_SMOOTH_S / run.timestep)))
    rel = _in_hand(run)
    k0 = min(len(run.t) - 1, k_g + int(round(0.2 / run.timestep)))
    drift = np.linalg.norm(rel - rel[k0], axis=1)
    drift[:k0] = 0.0
    lost = ~held | (drift > SLIP_MAX)
    lost[:k_g] = False
    after = np.flatnonzero(lost)
    k_r = int(after[0]) if len(after) else None
    stop = len(run.t) if k_r is None else k_r
    slip = float(np.max(drift[k_g:stop])) if stop > k_g else 0.0
    return k_g, k_r, slip


def _judge_pick(run: SimRun, demo: dict, v: Verdict) -> None:
    path_tol = float(demo.get("path_tolerance", PATH_TOL))
    place_tol = float(demo.get("place_tolerance", PLACE_TOL))
    v.thresholds.update(lift_min_m=LIFT_MIN, path_tolerance_m=path_tol, place_tolerance_m=place_tol,
                        drop_height_m=DROP_HEIGHT, early_release_s=EARLY_RELEASE_S)
    path = demo.get("object_path")
    path = None if path is None else np.asarray(path, float).reshape(-1, 3)
    path = None if path is None or not len(path) else path[np.all(np.isfinite(path), axis=1)]
    place = demo.get("place_position")
    if place is None and path is not None and len(path):
        place = path[-1]
    place = None if place is None else np.asarray(place, float).reshape(3)

    z0 = float(run.T_object_start[2, 3])
    p = run.object_pos
    k_g, k_r, v.slip = _holding(run)
    v.grasped = k_g is not None
    v.lift_height = float(np.max(p[:, 2]) - z0)
    end = len(run.t) - 1
    v.final_tilt = _tilt(run.object_quat[end])
    if place is not None:
        v.place_error = float(np.linalg.norm(p[end, :2] - place[:2]))
        v.place_height_error = float(p[end, 2] - place[2])
    if not v.grasped:
        touched = run.finger_contact.any(axis=1) if run.finger_contact.size else np.zeros(len(run.t), bool)
        v.reasons.append("the object was never grasped: the fingers did not touch it on both sides while closed"
                         if not touched.any() else
                         "the object was never grasped: only one finger touched it while the gripper was closed")
        v.lift_height = float(np.max(p[:, 2]) - z0)
    else:
        v.grasp_time = float(run.t[k_g])
        stop = end if k_r is None else k_r
        # a demonstration that slides the object along the table (its path never rises LIFT_MIN) needs no lift
        slid = path is not None and len(path) > 1 and float(np.max(path[:, 2]) - path[0, 2]) < LIFT_MIN
        if v.lift_height < LIFT_MIN and not slid:
            v.reasons.append(f"lifted only {100 * v.lift_height:.1f} cm (needs {100 * LIFT_MIN:.0f} cm)")
        if path is not None and len(path):
            carried = p[k_g:stop + 1]
            carried = carried[carried[:, 2] > z0 + 0.01] if np.any(carried[:, 2] > z0 + 0.01) else carried
            v.path_error = float(np.mean(_polyline_distance(carried, path)))
            if v.path_error > path_tol:
                v.reasons.append(f"carried off the demonstrated path: {100 * v.path_error:.1f} cm from it on "
                                 f"average (tolerance {100 * path_tol:.0f} cm)")
        if k_r is None:
            v.reasons.append("never released: the object is still in the gripper at the end")
        else:
            v.release_time = float(run.t[k_r])
            cmd_hold = float(np.max(run.gripper_cmd[k_g:k_r + 1]))
            opening = run.gripper_cmd[k_r] < cmd_hold - 0.02
            height = float(p[k_r, 2] - z0)
            far = None if place is None else float(np.linalg.norm(p[k_r, :2] - place[:2]))
            if not opening:
                v.dropped = True
                v.reasons.append(f"dropped at t = {run.t[k_r]:.2f} s: the object slipped out of the closed gripper "
                                 f"{100 * height:.1f} cm above the table")
            elif height > DROP_HEIGHT and (far is None or far > place_tol):
                v.dropped = True
                where = "" if far is None else f"{100 * far:.1f} cm from the place, "
                v.reasons.append(f"dropped at t = {run.t[k_r]:.2f} s: released {where}{100 * height:.1f} cm above "
                                 "the table")
            elif "release_time" in demo and run.t[k_r] < float(demo["release_time"]) - EARLY_RELEASE_S:
                v.dropped = True
                v.reasons.append(f"released early: at t = {run.t[k_r]:.2f} s, the demonstration releases at "
                                 f"{float(demo['release_time']):.2f} s")
    if place is None:
        v.reasons.append("no demonstrated place position to compare with")
    elif v.place_error is not None and v.place_error >= place_tol:
        v.reasons.append(f"ended {100 * v.place_error:.1f} cm from the demonstrated place (tolerance "
                         f"{100 * place_tol:.0f} cm)")


def _judge_box(run: SimRun, demo: dict, v: Verdict) -> None:
    v.thresholds.update(lid_min_deg=90.0, push_tolerance_m=PUSH_TOL)
    if run.lid_angle is None:
        raise SettingsError("this run has no lid: judge box_open only on a box_open scene")
    v.lid_angle = float(run.lid_angle[-1])
    v.lid_angle_max = float(np.max(run.lid_angle))
    p0 = run.T_object_start[:3, 3]
    v.base_displacement = float(np.max(np.linalg.norm(run.object_pos - p0, axis=1)))
    q0 = run.object_quat[0]
    v.base_rotation = float(np.max(_quat_angle(q0, run.object_quat)))
    v.box_pushed = v.base_displacement > PUSH_TOL
    k_g, k_r, _ = _holding(run)
    v.grasped = k_g is not None
    if v.grasped:
        v.grasp_time = float(run.t[k_g])
        v.release_time = None if k_r is None else float(run.t[k_r])
    if v.lid_angle < LID_MIN:
        extra = f" (at most {np.degrees(v.lid_angle_max):.0f})" if v.lid_angle_max - v.lid_angle > np.radians(5) else ""
        v.reasons.append(f"lid open only {np.degrees(v.lid_angle):.0f} deg at the end{extra}; needs 90 deg")
        if not v.grasped:
            v.reasons.append("the handle was never grasped with both fingers")
    if v.box_pushed:
        v.reasons.append(f"the box was pushed {100 * v.base_displacement:.1f} cm (tolerance {100 * PUSH_TOL:.0f} cm)")


def judge(run: SimRun, task: str | None = None, demo: dict | None = None) -> Verdict:
    """Metrics, success and failure reasons of ``run`` for ``task`` (default the run's task); see the
    module docstring for ``demo`` and the criteria."""
    task = run.task if task is None else task
    demo = dict(demo or {})
    v = Verdict(task=task, success=False)
    if task in ("pick_place", "tongs"):
        _judge_pick(run, demo, v)
    elif task == "box_open":
        _judge_box(run, demo, v)
    else:
        raise SettingsError(f"unknown task {task!r}: use pick_place, box_open or tongs")
    v.robot_table_contact_s = float(np.count_nonzero(run.robot_env_contact) * run.timestep)
    for w in run.warnings:
        if "unstable" in w:
            v.reasons.append(w)
    v.success = not v.reasons
    if v.reasons:       # what the scene or the plan already warned about may explain the failure
        v.reasons += [f"note: {w}" for w in run.warnings if "unstable" not in w]
    return v


def demo_from_ground_truth(gt: dict) -> dict:
    """The ``demo`` dict of :func:`judge` from a synthetic bundle's ``ground_truth.json``: the object's
    path (its frame origin per frame) and where it ends up (no release time: the plan has its own clock)."""
    poses = gt.get("T_world_object") or []
    path = np.array([np.asarray(T, float)[:3, 3] for T in poses if T is not None])
    if not len(path):
        return {}
    return {"object_path": path.tolist(), "place_position": path[-1].tolist()}
