"""What else is on the table in a wide demonstration: distractor objects and a second, idle hand.

Distractors are shapes from :mod:`studio.synth.shapes` named ``clutter<i>`` (never ``object_``, so the
ground truth's object box and contact ignore them); the idle hand is a second hand model named ``idle``
(posed once, fingers flat; its geoms are not ``hand_``, so the ground truth's hand box is the demonstrating hand's). Both are placed
on free spots of the table away from the object's start and goal and the path of the demonstrating hand.
World frame, metres.
"""

from __future__ import annotations

import numpy as np

from studio.synth.conditions import SHAPES
from studio.synth.hand import HandModel, add_hand
from studio.synth.scene import SceneSpec
from studio.synth.shapes import add_shape


def _seg_dist(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance (m) in the table plane from ``p`` to the segment ``a``-``b``."""
    ab = b - a
    t = float(np.clip((p - a) @ ab / max(ab @ ab, 1e-12), 0.0, 1.0))
    return float(np.linalg.norm(p - (a + t * ab)))


def free_spot(rng: np.random.Generator, centre: np.ndarray, keep_out: list[tuple[np.ndarray, np.ndarray, float]],
              radius: float = 0.32, tries: int = 200) -> np.ndarray | None:
    """A table point (x, y) within ``radius`` of ``centre`` at least ``clearance`` from each keep-out segment
    (a, b, clearance), and on the table top (|x| <= 0.6, |y| <= 0.38); None when there is none."""
    for _ in range(tries):
        r, a = radius * np.sqrt(rng.uniform(0.15, 1.0)), rng.uniform(0, 2 * np.pi)
        p = centre + r * np.array([np.cos(a), np.sin(a)])
        if abs(p[0]) > 0.6 or abs(p[1]) > 0.38:
            continue
        if all(_seg_dist(p, s0, s1) >= c for s0, s1, c in keep_out):
            return p
    return None


def add_distractors(sc: SceneSpec, n: int, centre: np.ndarray, keep_out: list, hand_length: float,
                    base_z: float) -> list[dict]:
    """Add ``n`` distractor shapes of random kind, size (0.3-1.0 x ``hand_length``) and colour; returns their
    descriptions (``keep_out`` grows with each placed one)."""
    rng = sc.rng
    out = []
    for i in range(n):
        shape = str(rng.choice(SHAPES))
        extent = float(rng.uniform(0.3, 1.0)) * hand_length
        p = free_spot(rng, centre, keep_out)
        if p is None:
            continue
        rgb = rng.uniform(30, 230, 3)
        yaw = float(rng.uniform(-np.pi, np.pi))
        add_shape(sc.spec, f"clutter{i}", shape, extent, rgb, int(rng.integers(1 << 30)),
                  pos=(float(p[0]), float(p[1]), base_z), yaw=yaw)
        keep_out.append((p, p, 0.6 * extent + 0.05))
        out.append({"name": f"clutter{i}", "shape": shape, "extent": round(extent, 4),
                    "xy": [round(float(v), 4) for v in p], "rgb": [round(float(v), 1) for v in rgb]})
    return out


def add_idle_hand(sc: SceneSpec, centre: np.ndarray, away: np.ndarray, keep_out: list, skin: str) -> dict | None:
    """A second hand resting palm-down on the table, forearm pointing ``away`` (unit xy), at a free spot.

    Mocap body ``idle`` posed at compile time (it does not move); fingers relaxed (``idle_joints``).
    """
    rng = sc.rng
    p = free_spot(rng, centre + 0.18 * away, keep_out, radius=0.2)
    if p is None:
        return None
    hand: HandModel = add_hand(sc.spec, "idle", scale=sc.hand.scale * float(rng.uniform(0.97, 1.03)), material=skin)
    yaw = float(np.arctan2(-away[1], -away[0]) + rng.uniform(-0.4, 0.4))     # fingers towards the workspace
    z = sc.table_height + 0.0155 * hand.scale + 0.002
    body = sc.spec.body("idle")
    body.pos = [float(p[0]), float(p[1]), z]
    body.quat = [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]
    keep_out.append((p, p - 0.25 * away, 0.09))
    sc.info["idle_joints"] = {j: 0.04 for js in hand.finger_joints.values() for j in js}   # flat on the table
    return {"xy": [round(float(v), 4) for v in p], "yaw": round(yaw, 4)}
