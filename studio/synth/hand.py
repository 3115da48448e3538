"""A human-like right hand for the synthetic demonstrations: palm, forearm and jointed fingers.

Hand frame H (metres): origin at the palm centre, x along the fingers, y towards the thumb, z out of
the back of the hand (the palm faces -z). The hand is a mocap body: its pose is set per frame; each
finger has three hinge joints driven together by one curl value in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from studio.synth.mjutil import quat

# (name, y offset, length factor) of the four fingers at the palm's front edge.
_FINGERS = (("index", 0.029, 1.0), ("middle", 0.0095, 1.08), ("ring", -0.0095, 1.0), ("little", -0.028, 0.82))
_PHALANX = (0.043, 0.026, 0.021)
_RADIUS = (0.0098, 0.0088, 0.0080)
_FLEX = np.array([1.35, 1.55, 1.05])      # finger joint angles at full curl, rad
_THUMB_FLEX = np.array([0.55, 0.7, 0.75])
_OPEN = 0.12                                # slight rest curl of a relaxed hand, rad

# MediaPipe's 21 hand landmarks as sites ``<body>_kp<i>`` (see :func:`add_hand`): 0 wrist, 1-4 thumb CMC,
# MCP, IP, TIP, then MCP, PIP, DIP, TIP of the index (5-8), middle (9-12), ring (13-16) and little (17-20).
KEYPOINT_NAMES = ("wrist", "thumb_cmc", "thumb_mcp", "thumb_ip", "thumb_tip") + tuple(
    f"{f}_{j}" for f in ("index", "middle", "ring", "little") for j in ("mcp", "pip", "dip", "tip"))
_FINGER_KP0 = {"thumb": 1, "index": 5, "middle": 9, "ring": 13, "little": 17}


@dataclass(frozen=True)
class HandModel:
    """Names and constants of a hand added to a spec (site ``<body>_grasp`` marks ``grasp_point_H``)."""

    body: str
    scale: float
    finger_joints: dict[str, list[str]]
    grasp_point_H: np.ndarray   # (3,) m, hand frame: inside the palm at the finger roots (always hidden by the hand)
    aperture_H: np.ndarray      # (3,) m, hand frame: centre of the closed hand's aperture, where a held handle sits

    def finger_angles(self, curl: dict[str, float]) -> dict[str, float]:
        """Joint angles (rad) for a curl value per finger (keys: index, middle, ring, little, thumb)."""
        out: dict[str, float] = {}
        for finger, joints in self.finger_joints.items():
            c = float(np.clip(curl.get(finger, 0.0), 0.0, 1.0))
            flex = _THUMB_FLEX if finger == "thumb" else _FLEX
            for j, name in enumerate(joints):
                out[name] = _OPEN + c * flex[j]
        return out


def _kp_site(body, name: str, index: int, pos) -> None:
    """An invisible site ``<name>_kp<index>`` (MediaPipe landmark ``index``) at ``pos`` in ``body``."""
    body.add_site(name=f"{name}_kp{index}", pos=[float(v) for v in pos], size=[0.002, 0, 0], rgba=[0, 0, 1, 0],
                  group=5)


def add_hand(spec: mujoco.MjSpec, name: str, scale: float, material: str) -> HandModel:
    """Add a right hand as mocap body ``name`` to ``spec``; ``scale`` 1.0 is an adult hand (~19 cm long).

    MediaPipe's 21 landmarks are sites ``<name>_kp0`` .. ``<name>_kp20`` (:data:`KEYPOINT_NAMES`), placed as
    MediaPipe places them, at joint centres on the bones' axes: the wrist where the forearm meets the palm
    (the forearm capsule's start); a finger's MCP, PIP and DIP at the origins of its three phalanx bodies
    (its hinge joints), its TIP at the end of the distal phalanx's capsule axis (the centre of the rounded
    tip, one finger radius inside the skin); the thumb's CMC, MCP and IP at its three bodies' origins, its
    TIP likewise. The model has no separate metacarpal bones, so the MCPs sit at the palm's front edge
    where the fingers attach.
    """
    s = scale
    hand = spec.worldbody.add_body(name=name, mocap=True)
    common = dict(material=material, contype=0, conaffinity=0, group=1)
    hand.add_geom(name=f"{name}_palm", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.049 * s, 0.044 * s, 0.0155 * s],
                  **common)
    hand.add_geom(name=f"{name}_heel", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[0.03 * s, 0.037 * s, 0.016 * s],
                  pos=[-0.035 * s, -0.003 * s, 0.002 * s], **common)
    hand.add_geom(name=f"{name}_forearm", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.026 * s, 0, 0],
                  fromto=[-0.06 * s, 0, 0.006 * s, -0.30 * s, 0, 0.13 * s], **common)
    _kp_site(hand, name, 0, [-0.06 * s, 0, 0.006 * s])
    joints: dict[str, list[str]] = {}
    for finger, y, lf in _FINGERS:
        parent = hand.add_body(name=f"{name}_{finger}0", pos=[0.043 * s, y * s, 0.001 * s])
        joints[finger] = []
        for k in range(3):
            L = _PHALANX[k] * lf * s
            jn = f"{name}_{finger}_j{k}"
            parent.add_joint(name=jn, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 1, 0], range=[-0.2, 2.0])
            parent.add_geom(name=f"{name}_{finger}_g{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE,
                            size=[_RADIUS[k] * s, 0, 0], fromto=[0, 0, 0, L, 0, 0], **common)
            joints[finger].append(jn)
            _kp_site(parent, name, _FINGER_KP0[finger] + k, [0, 0, 0])
            if k < 2:
                parent = parent.add_body(name=f"{name}_{finger}{k + 1}", pos=[L, 0, 0])
            else:
                _kp_site(parent, name, _FINGER_KP0[finger] + 3, [L, 0, 0])
    # Thumb: base at the palm's thumb side, pointing forward-out-down; flexion turns it under the palm.
    base = np.array([-0.005, 0.036, -0.008]) * s
    d0 = np.array([0.55, 0.72, -0.42])
    d0 /= np.linalg.norm(d0)
    target = np.array([0.075, 0.0, -0.05]) * s - base
    yv = target - d0 * (target @ d0)
    yv /= np.linalg.norm(yv)
    R = np.stack([d0, yv, np.cross(d0, yv)], axis=1)
    parent = hand.add_body(name=f"{name}_thumb0", pos=base.tolist(), quat=quat(R).tolist())
    joints["thumb"] = []
    for k, (L, r) in enumerate(((0.040, 0.0125), (0.032, 0.0105), (0.026, 0.0092))):
        jn = f"{name}_thumb_j{k}"
        parent.add_joint(name=jn, type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], range=[-0.2, 1.6])
        parent.add_geom(name=f"{name}_thumb_g{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[r * s, 0, 0],
                        fromto=[0, 0, 0, L * s, 0, 0], **common)
        joints["thumb"].append(jn)
        _kp_site(parent, name, 1 + k, [0, 0, 0])
        if k < 2:
            parent = parent.add_body(name=f"{name}_thumb{k + 1}", pos=[L * s, 0, 0])
        else:
            _kp_site(parent, name, 4, [L * s, 0, 0])
    grasp = np.array([0.030 * s, 0.004 * s, -0.007 * s])
    aperture = np.array([0.040 * s, 0.004 * s, -(0.0155 * s + 0.022)])
    hand.add_site(name=f"{name}_grasp", pos=grasp.tolist(), size=[0.004, 0, 0], rgba=[1, 0, 0, 0], group=5)
    return HandModel(body=name, scale=s, finger_joints=joints, grasp_point_H=grasp, aperture_H=aperture)
