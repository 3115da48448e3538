"""From the hand's 21 keypoints (3D) to a parallel gripper: grasp point, orientation, opening.

Gripper frame (as the Panda's ``panda_hand_tcp`` and :mod:`studio.planning.retarget`'s end-effector frame):
z = approach (out of the gripper, between the fingers, from the palm towards the object), y = closing
axis (from the thumb's finger to the index's), x = y cross z; ``R_world_gripper`` maps gripper axes to
world and is right-handed.

- Approach axis: the palm's normal out of the palm (from the wrist (0), index MCP (5) and little MCP (17),
  the palm's rigid, usually measured points; its sign from the handedness: for a right hand
  ``(p5 - p0) x (p17 - p0)`` points out of the palm; without a handedness, the side the fingers curl to).
- Closing axis, made square to the approach axis: for a pinch (and an open hand) the pinch axis, thumb
  tip (4) -> index tip (8) (``pinch_axis``, reported as it is): the tips face each other across the
  object. For a power grasp the palm's long axis, wrist (0) -> middle MCP (9): an object held in a power
  grasp lies across the palm with the fingers wrapped round it, so jaws copying it squeeze it between the
  fingers' side and the palm's heel; there the raw pinch axis is useless (the curled index tip passes
  under the thumb: it points along the palm normal, and its 2 cm length is within the keypoints' noise).
- Grasp type: ``power`` when at least two of the middle, ring and little fingers are flexed (their joint
  bends add up to ``flexed_deg``: they wrap an object), ``pinch`` when they are not and the thumb and index
  tips are within ``pinch_max_aperture_m``, else ``open`` (not grasping).
- Grasp point: for a pinch, between the thumb and index tips; otherwise the palm's grasp point, inside the
  palm at the finger roots, the studio's grasp-point convention (the synthetic hand's ground truth): from
  the MCPs' centroid, ``palm_back`` x the palm's length (MCP centroid to wrist) back towards the wrist,
  ``palm_in`` x that length into the palm and ``palm_side`` x the palm's width (little MCP -> index MCP)
  towards the index. These fractions are that convention written in the palm's own proportions (read off
  the synthetic hand's model, not fitted to any demonstration).
- Aperture: the thumb-index tip distance (m, joint centres); the gripper opening is the gap between the
  finger pads (aperture less both tips' radii). It is also a contact cue: it stops shrinking when the
  fingers meet the object.

Pure functions on (21, 3) arrays in any one frame (world, usually); metres.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

GraspType = Literal["pinch", "power", "open"]
FINGERS = {"thumb": (1, 2, 3, 4), "index": (5, 6, 7, 8), "middle": (9, 10, 11, 12), "ring": (13, 14, 15, 16),
           "little": (17, 18, 19, 20)}
TIP_RADIUS_M = 0.008     # a fingertip's pad lies this far from the tip keypoint (the fingertip's centre)


class GripperSettings(BaseModel):
    """How the hand's keypoints become a gripper pose (:func:`hand_to_gripper`)."""

    model_config = ConfigDict(extra="forbid")
    flexed_deg: float = Field(60.0, gt=0.0, le=270.0, description="a finger whose three joint bends (MCP, PIP, "
                              "DIP, relative to the palm) add up to this (deg) is flexed")
    pinch_max_aperture_m: float = Field(0.055, gt=0.0, le=0.3, description="thumb-index tip distance (m) up to which "
                                        "a hand with its other fingers straight is pinching")
    palm_back: float = Field(0.125, ge=-1.0, le=1.0, description="the palm grasp point lies this fraction of the "
                             "palm's length back from the MCPs towards the wrist")
    palm_in: float = Field(0.083, ge=-1.0, le=1.0, description="... this fraction of it into the palm")
    palm_side: float = Field(0.065, ge=-1.0, le=1.0, description="... and this fraction of the palm's width "
                             "(little MCP -> index MCP) towards the index")


@dataclass(frozen=True)
class GripperPose:
    """A gripper pose read from a hand (module docstring): grasp type, ``point`` (3,) m, ``R`` (3, 3)
    R_world_gripper (same frame as the keypoints), ``pinch_axis`` (3,) unit thumb tip -> index tip,
    ``aperture_m`` (thumb-index tip distance), ``opening_m`` (gap between the pads), ``flexion_deg`` per finger."""

    grasp: GraspType
    point: np.ndarray
    R: np.ndarray
    pinch_axis: np.ndarray
    aperture_m: float
    opening_m: float
    flexion_deg: dict[str, float]

    @property
    def T(self) -> np.ndarray:
        """4x4 T_world_gripper."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.R, self.point
        return T

    @property
    def closing_axis(self) -> np.ndarray:
        return self.R[:, 1]

    @property
    def approach_axis(self) -> np.ndarray:
        return self.R[:, 2]

    def to_json(self) -> dict[str, Any]:
        return {"grasp": self.grasp, "point": np.round(self.point, 5).tolist(), "R": np.round(self.R, 5).tolist(),
                "pinch_axis": np.round(self.pinch_axis, 5).tolist(),
                "aperture_m": round(self.aperture_m, 4), "opening_m": round(self.opening_m, 4),
                "flexion_deg": {k: round(v, 1) for k, v in self.flexion_deg.items()}}


def _unit(v: np.ndarray) -> np.ndarray | None:
    n = float(np.linalg.norm(v))
    return v / n if n > 1e-9 else None


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = float(np.dot(a, b) / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-12))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def flexion(kp: np.ndarray) -> dict[str, float]:
    """Per finger, the sum (deg) of its joints' bends: the angles between consecutive bones, the first bone
    measured from the palm's direction (wrist -> the finger's MCP; the thumb's from wrist -> CMC)."""
    out = {}
    for name, (a, b, c, d) in FINGERS.items():
        bones = [kp[a] - kp[0], kp[b] - kp[a], kp[c] - kp[b], kp[d] - kp[c]]
        out[name] = sum(_angle_deg(bones[j], bones[j + 1]) for j in range(3))
    return out


def palm_normal(kp: np.ndarray, handedness: str | None = None) -> np.ndarray | None:
    """Unit normal out of the palm (module docstring), or None for a degenerate palm."""
    n = _unit(np.cross(kp[5] - kp[0], kp[17] - kp[0]))
    if n is None:
        return None
    if handedness == "left":
        return -n
    if handedness == "right":
        return n
    centre = kp[[0, 5, 9, 13, 17]].mean(axis=0)       # curled fingertips lie on the palm's side
    side = float(sum((kp[t] - centre) @ n for t in (8, 12, 16, 20)))
    return -n if side < -0.01 else n


def classify(kp: np.ndarray, flex: dict[str, float], st: GripperSettings) -> GraspType:
    """``power``, ``pinch`` or ``open`` (module docstring)."""
    wrapped = sum(flex[f] >= st.flexed_deg for f in ("middle", "ring", "little"))
    if wrapped >= 2:
        return "power"
    if np.linalg.norm(kp[8] - kp[4]) <= st.pinch_max_aperture_m:
        return "pinch"
    return "open"


def palm_grasp_point(kp: np.ndarray, normal: np.ndarray, st: GripperSettings) -> np.ndarray:
    """The palm's grasp point (module docstring), in the keypoints' frame."""
    mcp = kp[[5, 9, 13, 17]].mean(axis=0)
    back = kp[0] - mcp
    return (mcp + st.palm_back * back + st.palm_in * float(np.linalg.norm(back)) * normal
            + st.palm_side * (kp[5] - kp[17]))


def gripper_rotation(closing: np.ndarray, approach: np.ndarray) -> np.ndarray | None:
    """Right-handed R = [x y z] with z = ``approach`` (kept exactly) and y = ``closing`` made square to it;
    None when they are (nearly) parallel."""
    z = _unit(approach)
    if z is None:
        return None
    y = _unit(closing - (closing @ z) * z)
    if y is None or np.linalg.norm(closing - (closing @ z) * z) < 0.05 * np.linalg.norm(closing):
        return None
    return np.stack([np.cross(y, z), y, z], axis=1)


def hand_to_gripper(keypoints: np.ndarray, handedness: str | None = None,
                    settings: GripperSettings | None = None) -> GripperPose | None:
    """The gripper pose of a hand from its 21 keypoints (21, 3) m; None when a keypoint it needs (0, 4,
    5, 8, 9, 13, 17) is missing or the hand is degenerate."""
    st = settings or GripperSettings()
    kp = np.asarray(keypoints, float).reshape(21, 3)
    if not np.all(np.isfinite(kp[[0, 4, 5, 8, 9, 13, 17]])):
        return None
    normal = palm_normal(kp, handedness)
    if normal is None:
        return None
    flex = flexion(np.nan_to_num(kp)) if np.all(np.isfinite(kp)) else {f: float("nan") for f in FINGERS}
    grasp = classify(kp, flex, st) if np.all(np.isfinite(kp)) else "open"
    R = gripper_rotation(kp[9] - kp[0] if grasp == "power" else kp[8] - kp[4], normal)
    if R is None:       # the pinch axis along the palm normal: close across the palm instead
        R = gripper_rotation(kp[5] - kp[17], normal)
    if R is None:
        return None
    point = 0.5 * (kp[4] + kp[8]) if grasp == "pinch" else palm_grasp_point(kp, normal, st)
    aperture = float(np.linalg.norm(kp[8] - kp[4]))
    return GripperPose(grasp=grasp, point=point, R=R, pinch_axis=(kp[8] - kp[4]) / max(aperture, 1e-12),
                       aperture_m=aperture,
                       opening_m=max(0.0, aperture - 2 * TIP_RADIUS_M), flexion_deg=flex)


def mean_rotation(Rs: list[np.ndarray]) -> np.ndarray:
    """Chordal mean of gripper rotations (the rotation nearest their sum). A parallel gripper is the same
    turned half a turn about its approach axis: each is first turned so its closing axis agrees with the
    first one's."""
    flip = np.diag([-1.0, -1.0, 1.0])
    M = sum((R if R[:, 1] @ Rs[0][:, 1] >= 0 else R @ flip) for R in Rs)
    U, _, Vt = np.linalg.svd(M)
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


def window_gripper(poses: list[GripperPose | None], start: int, end: int, frames: int = 6) -> GripperPose | None:
    """The gripper pose of a contact window [start, end] (inclusive frames): from its first ``frames`` frames
    that have a pose (the grasp as it is made; later the hand moves the object): the mean rotation, the
    median point and opening, the commonest grasp type; None when no frame of the window has one."""
    got = [poses[k] for k in range(max(start, 0), min(end + 1, len(poses))) if poses[k] is not None][:frames]
    if not got:
        return None
    types = [g.grasp for g in got]
    grasp = max(("power", "pinch", "open"), key=types.count)
    ap = float(np.median([g.aperture_m for g in got]))
    return GripperPose(grasp=grasp, point=np.median([g.point for g in got], axis=0),
                       R=mean_rotation([g.R for g in got]), pinch_axis=got[0].pinch_axis, aperture_m=ap,
                       opening_m=float(np.median([g.opening_m for g in got])),
                       flexion_deg={f: float(np.median([g.flexion_deg[f] for g in got])) for f in FINGERS})
