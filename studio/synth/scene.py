"""The tabletop scene shared by every synthetic task: floor, wall, table, lights, camera and hand.

World frame: z up, origin on the floor below the table centre, metres. The camera looks at the table
from the -y side; the demonstrator stands at the +x side (the forearm enters the image from the right).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from studio.synth import textures
from studio.synth.hand import HandModel, add_hand
from studio.synth.mjutil import add_material, quat
from studio.transforms import look_at

SKIN_TONES = np.array([[236, 200, 175], [224, 172, 140], [198, 134, 98], [160, 104, 72], [116, 74, 52]], float)


@dataclass
class SceneSpec:
    """A spec under construction plus everything the renderer needs to know about it."""

    spec: mujoco.MjSpec
    rng: np.random.Generator
    width: int
    height: int
    table_height: float
    T_world_camera: np.ndarray
    fovy_deg: float
    hand: HandModel
    object_bodies: list[str] = field(default_factory=list)
    tool_bodies: list[str] = field(default_factory=list)
    tags: list[dict] = field(default_factory=list)     # {"id", "size", "body", "pos", "R"} tag frame in body
    info: dict = field(default_factory=dict)

    @property
    def K(self) -> np.ndarray:
        """Pinhole intrinsics of the MuJoCo camera (square pixels, principal point at the image centre)."""
        f = (self.height / 2) / np.tan(np.radians(self.fovy_deg) / 2)
        return np.array([[f, 0, (self.width - 1) / 2], [0, f, (self.height - 1) / 2], [0, 0, 1.0]])


def base_scene(seed: int, width: int, height: int, cam_distance=(0.75, 0.95), target=(0.0, 0.0)) -> SceneSpec:
    """Floor, wall, table with wood texture, randomised lights and camera, and a skin-toned hand."""
    rng = np.random.default_rng(seed)
    spec = mujoco.MjSpec()
    spec.modelname = "studio_synth"
    spec.compiler.degree = False
    spec.visual.quality.shadowsize = 1024
    spec.visual.quality.offsamples = 0
    spec.visual.map.znear = 0.01
    spec.visual.global_.offwidth = max(width, 640)
    spec.visual.global_.offheight = max(height, 480)
    spec.visual.headlight.ambient = [0.25, 0.25, 0.25]
    spec.visual.headlight.diffuse = [0.25, 0.25, 0.25]
    spec.visual.headlight.specular = [0.05, 0.05, 0.05]

    table_h = float(rng.uniform(0.72, 0.78))
    wood = add_material(spec, "wood", textures.wood(seed, base=rng.uniform([120, 80, 45], [185, 135, 90])),
                        specular=0.25, shininess=0.35, texrepeat=[2, 2])
    floor = add_material(spec, "floor", textures.speckle(seed + 1, rng.uniform([90, 90, 95], [150, 140, 130])),
                         specular=0.05, texrepeat=[6, 6])
    wall = add_material(spec, "wall", textures.speckle(seed + 2, rng.uniform([200, 195, 185], [240, 235, 228]), amount=0.04),
                        specular=0.02)
    wb = spec.worldbody
    nocol = dict(contype=0, conaffinity=0)
    wb.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[3, 3, 0.05], material=floor, **nocol)
    wb.add_geom(name="wall", type=mujoco.mjtGeom.mjGEOM_BOX, size=[3, 0.02, 1.5], pos=[0, 1.6, 1.5], material=wall, **nocol)
    wb.add_geom(name="table_top", type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.7, 0.45, 0.02],
                pos=[0, 0, table_h - 0.02], material=wood, **nocol)
    leg = add_material(spec, "leg", rgba=[0.25, 0.22, 0.2, 1])
    for sx in (-1, 1):
        for sy in (-1, 1):
            wb.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.025, 0.025, (table_h - 0.04) / 2],
                        pos=[sx * 0.65, sy * 0.40, (table_h - 0.04) / 2], material=leg, **nocol)

    # Lights: a key light with shadows from a random direction above, and a soft fill.
    az = rng.uniform(0, 2 * np.pi)
    el = rng.uniform(np.radians(50), np.radians(75))
    key_pos = np.array([np.cos(az) * np.cos(el), np.sin(az) * np.cos(el), np.sin(el)]) * 2.0 + [0, 0, table_h]
    key = rng.uniform(0.55, 0.8)
    wb.add_light(name="key", type=mujoco.mjtLightType.mjLIGHT_SPOT, pos=key_pos.tolist(),
                 dir=(-(key_pos - [0, 0, table_h]) / np.linalg.norm(key_pos - [0, 0, table_h])).tolist(),
                 diffuse=[key, key * rng.uniform(0.93, 1.0), key * rng.uniform(0.85, 1.0)], specular=[0.3, 0.3, 0.3],
                 castshadow=True, cutoff=60.0 if not spec.compiler.degree else 60, exponent=1)
    fill = rng.uniform(0.15, 0.3)
    wb.add_light(name="fill", type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL, pos=[0, -1, 2.5], dir=[0.2, 0.4, -1],
                 diffuse=[fill, fill, fill], specular=[0, 0, 0], castshadow=False)

    # Camera: looking at the workspace from the -y side, elevated, slightly from one side.
    dist = rng.uniform(*cam_distance)
    elev = rng.uniform(np.radians(42), np.radians(62))
    azim = rng.uniform(np.radians(-20), np.radians(20))
    tgt = np.array([target[0] + rng.uniform(-0.03, 0.03), target[1] + rng.uniform(-0.03, 0.03), table_h + 0.04])
    eye = tgt + dist * np.array([np.sin(azim) * np.cos(elev), -np.cos(azim) * np.cos(elev), np.sin(elev)])
    T_world_camera = look_at(eye, tgt)
    fovy = float(rng.uniform(44, 50))
    R_mj = T_world_camera[:3, :3] @ np.diag([1.0, -1.0, -1.0])   # MuJoCo camera: -z forward, y up
    wb.add_camera(name="cam", pos=eye.tolist(), quat=quat(R_mj).tolist(), fovy=fovy)

    tone = SKIN_TONES[rng.integers(len(SKIN_TONES))] * rng.uniform(0.93, 1.05)
    skin = add_material(spec, "skin", textures.skin(seed + 3, tone.clip(0, 255)), specular=0.12, shininess=0.25)
    hand = add_hand(spec, "hand", scale=float(rng.uniform(0.88, 1.1)), material=skin)
    sc = SceneSpec(spec=spec, rng=rng, width=width, height=height, table_height=table_h,
                   T_world_camera=T_world_camera, fovy_deg=fovy, hand=hand)
    sc.info.update(skin_rgb=tone.round(1).tolist(), hand_scale=hand.scale, key_light=key_pos.round(3).tolist())
    return sc
