"""Graspable objects of the wide distribution: a plush toy, a cup, a cube and a bottle of any size and colour.

Each shape is a mocap body standing on its base (body frame: origin at the centre of the base on the
table, z up, x along the object's long axis), its geoms named ``<name>_*`` (the renderer's segmentation
and the contact distance use the ``object_`` prefix; distractors use another name). Sizes in metres.
``extent`` is the largest dimension, which the wide distribution sets relative to the hand's length.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from studio.synth import textures
from studio.synth.mjutil import add_material, quat

_NC = dict(contype=0, conaffinity=0, group=2)
_TOY_LENGTH = 2 * 0.052 + 1.2 * 0.029      # m, plush toy at scale 1 (body + head), see plush_geoms


@dataclass(frozen=True)
class ShapeInfo:
    """What a grasp needs to know about a shape (metres, body frame).

    ``grasp``: ``top`` (palm down over it, fingers wrapping across) or ``side`` (palm against it).
    ``height``: top of the object above its base. ``radius``: half its width across the grasp.
    ``grasp_height``: where a side grasp holds it.
    """

    shape: str
    extent: float
    height: float
    radius: float
    grasp: str
    grasp_height: float
    size: tuple[float, float, float]

    def to_json(self) -> dict:
        return {"shape": self.shape, "extent": round(self.extent, 4), "height": round(self.height, 4),
                "radius": round(self.radius, 4), "grasp": self.grasp, "grasp_height": round(self.grasp_height, 4),
                "size": [round(v, 4) for v in self.size]}


def plush_geoms(body, prefix: str, s: float, mat: str, dark: str) -> tuple[float, float, float, float, float, float]:
    """The plush toy's geoms at scale ``s`` on ``body``: body, head, ears, eyes, stubby legs.

    Returns (bx, by, bz, hr, hx, hz): body half-sizes, head radius, head centre x and z (m).
    """
    E = mujoco.mjtGeom.mjGEOM_ELLIPSOID
    bx, by, bz = 0.052 * s, 0.032 * s, 0.031 * s
    body.add_geom(name=f"{prefix}_body", type=E, size=[bx, by, bz], pos=[0, 0, bz], material=mat, **_NC)
    hr = 0.029 * s
    hx, hz = bx + 0.2 * hr, 2 * bz - 0.004
    body.add_geom(name=f"{prefix}_head", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[hr, 0, 0], pos=[hx, 0, hz],
                  material=mat, **_NC)
    for sy in (-1, 1):
        body.add_geom(name=f"{prefix}_ear{sy}", type=E, size=[0.007 * s, 0.012 * s, 0.016 * s],
                      pos=[hx - 0.004, sy * 0.017 * s, hz + hr * 0.9], material=mat, **_NC)
        body.add_geom(name=f"{prefix}_eye{sy}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.0045 * s, 0, 0],
                      pos=[hx + hr * 0.9, sy * 0.011 * s, hz + 0.006], material=dark, **_NC)
        for sx in (-1, 1):
            body.add_geom(name=f"{prefix}_leg{sx}{sy}", type=E, size=[0.014 * s, 0.012 * s, 0.010 * s],
                          pos=[sx * 0.032 * s, sy * 0.022 * s, 0.009 * s], material=mat, **_NC)
    return bx, by, bz, hr, hx, hz


def add_shape(spec: mujoco.MjSpec, name: str, shape: str, extent: float, rgb, seed: int,
              pos=(0.0, 0.0, 0.0), yaw: float = 0.0) -> ShapeInfo:
    """Add mocap body ``name`` holding ``shape`` whose largest dimension is ``extent`` m, coloured ``rgb``."""
    body = spec.worldbody.add_body(name=name, mocap=True, pos=list(pos),
                                   quat=[np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])
    rgb = np.asarray(rgb, float)
    if shape == "toy":
        mat = add_material(spec, f"{name}_mat", textures.fabric(seed, rgb, fuzz=0.35), specular=0.02, shininess=0.05)
        dark = add_material(spec, f"{name}_eye", rgba=[0.05, 0.05, 0.05, 1], specular=0.6, shininess=0.8)
        s = extent / _TOY_LENGTH
        bx, by, bz, hr, hx, hz = plush_geoms(body, name, s, mat, dark)
        h = hz + hr
        return ShapeInfo("toy", extent, h, by, "top", bz, (extent, 2 * by, h))
    if shape == "cube":
        mat = add_material(spec, f"{name}_mat", textures.speckle(seed, rgb, amount=0.1), specular=0.25, shininess=0.3)
        a = extent
        body.add_geom(name=f"{name}_cube", type=mujoco.mjtGeom.mjGEOM_BOX, size=[a / 2] * 3, pos=[0, 0, a / 2],
                      material=mat, **_NC)
        return ShapeInfo("cube", extent, a, a / 2, "top", a / 2, (a, a, a))
    if shape == "cup":
        return _cup(spec, body, name, extent, rgb, seed)
    if shape == "bottle":
        return _bottle(spec, body, name, extent, rgb, seed)
    raise ValueError(f"unknown shape {shape!r}")


def _cup(spec, body, name: str, extent: float, rgb, seed: int) -> ShapeInfo:
    """A mug: a cylinder with a darker inside showing at the rim and a loop handle along +x."""
    mat = add_material(spec, f"{name}_mat", textures.speckle(seed, rgb, amount=0.05), specular=0.5, shininess=0.7)
    inner = add_material(spec, f"{name}_in", rgba=[*(rgb * 0.45 / 255), 1], specular=0.2)
    d = extent / 1.3                    # diameter; the handle sticks out 0.3 d
    h = 1.05 * d
    r = d / 2
    C = mujoco.mjtGeom.mjGEOM_CYLINDER
    body.add_geom(name=f"{name}_wall", type=C, size=[r, h / 2, 0], pos=[0, 0, h / 2], material=mat, **_NC)
    body.add_geom(name=f"{name}_inside", type=C, size=[0.88 * r, 0.002, 0], pos=[0, 0, h - 0.0015], material=inner, **_NC)
    hr = 0.06 * d                       # handle: three capsules forming a loop from the wall
    pts = np.array([[r - 0.01 * d, 0, 0.78 * h], [r + 0.26 * d, 0, 0.7 * h], [r + 0.26 * d, 0, 0.32 * h],
                    [r - 0.01 * d, 0, 0.25 * h]])
    for k in range(3):
        body.add_geom(name=f"{name}_handle{k}", type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[hr, 0, 0],
                      fromto=[*pts[k], *pts[k + 1]], material=mat, **_NC)
    return ShapeInfo("cup", extent, h, r, "side", 0.55 * h, (d * 1.3, d, h))


def _bottle(spec, body, name: str, extent: float, rgb, seed: int) -> ShapeInfo:
    """A bottle: body, shoulder, neck and cap; a label band in a second colour."""
    mat = add_material(spec, f"{name}_mat", textures.speckle(seed, rgb, amount=0.04), specular=0.6, shininess=0.8)
    label_rgb = np.clip(255 - rgb * 0.8, 0, 255)
    label = add_material(spec, f"{name}_label", textures.speckle(seed + 1, label_rgb, amount=0.1), specular=0.1)
    cap = add_material(spec, f"{name}_capm", rgba=[0.9, 0.9, 0.92, 1], specular=0.4)
    h = extent
    r = h / 5.2
    C = mujoco.mjtGeom.mjGEOM_CYLINDER
    hb = 0.62 * h
    body.add_geom(name=f"{name}_body", type=C, size=[r, hb / 2, 0], pos=[0, 0, hb / 2], material=mat, **_NC)
    body.add_geom(name=f"{name}_label", type=C, size=[r * 1.01, 0.14 * h, 0], pos=[0, 0, 0.36 * h], material=label, **_NC)
    body.add_geom(name=f"{name}_shoulder", type=mujoco.mjtGeom.mjGEOM_ELLIPSOID, size=[r, r, 0.13 * h],
                  pos=[0, 0, hb], material=mat, **_NC)
    body.add_geom(name=f"{name}_neck", type=C, size=[0.4 * r, 0.1 * h, 0], pos=[0, 0, hb + 0.17 * h], material=mat, **_NC)
    body.add_geom(name=f"{name}_cap", type=C, size=[0.46 * r, 0.04 * h, 0], pos=[0, 0, h - 0.04 * h], material=cap, **_NC)
    return ShapeInfo("bottle", extent, h, r, "side", 0.4 * h, (2 * r, 2 * r, h))


def rotz_quat(yaw: float) -> list[float]:
    """MuJoCo quaternion of a rotation by ``yaw`` rad about z."""
    return quat(np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])).tolist()
