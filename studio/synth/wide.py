"""Build a scene of the wide distribution from its :class:`~studio.synth.conditions.Conditions`.

The default scene (:func:`studio.synth.scene.base_scene`, same seed) is the starting point; on top of it:
lighting, a sleeve, the object (a shape of :mod:`studio.synth.shapes` sized relative to the hand, or a box
of any size with its handle anywhere along the lid, on a riser), distractors and an idle hand. The script
(:mod:`studio.synth.interactions`) poses everything per frame and then places the camera
(:func:`place_camera`) so that it sees the object and the hand while they interact.

World frame z up, metres; the camera's azimuth 0 looks along +y from the -y side.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass
from functools import partial

import mujoco
import numpy as np

from studio.synth import textures
from studio.synth.conditions import HAND_LENGTH_M, Conditions
from studio.synth.distractors import add_distractors, add_idle_hand
from studio.synth.mjutil import add_material, quat
from studio.synth.scene import SceneSpec, base_scene
from studio.synth.shapes import add_shape
from studio.synth.tasks import add_lidded_box
from studio.transforms import look_at, make_T, project, rot_z

_LIGHT = {"dim": (0.25, 0.35, 0.06, 0.12), "normal": (0.55, 0.8, 0.15, 0.3), "bright": (0.95, 1.3, 0.35, 0.5)}


@dataclass(frozen=True)
class Layout:
    """Where things are (world, metres): object start and goal (x, y), base height, yaw; the unit direction
    from the object to where the hand comes from (``side``), the image-right direction, the far direction."""

    start: np.ndarray
    goal: np.ndarray
    base_z: float
    yaw: float
    side: np.ndarray
    right: np.ndarray
    far: np.ndarray


def _unit(a: float) -> np.ndarray:
    return np.array([np.cos(a), np.sin(a)])


def _layout(sc: SceneSpec, c: Conditions) -> Layout:
    rng = sc.rng
    az = np.radians(c.azimuth_deg)
    right, far = _unit(az), _unit(az + np.pi / 2)
    base = {"right": az, "left": az + np.pi, "front": az + np.pi / 2}[c.approach]
    side = _unit(base + rng.uniform(-0.3, 0.3))
    start = rng.uniform([-0.08, -0.08], [0.08, 0.06])
    if c.interaction == "push":
        d = rng.uniform(0.08, 0.16)
    else:
        d = rng.uniform(0.14, 0.24)
    heading = np.arctan2(-side[1], -side[0]) + rng.uniform(-0.9, 0.9)   # away from the hand's side
    goal = np.clip(start + d * _unit(heading), [-0.45, -0.3], [0.45, 0.3])
    base_z = sc.table_height + (c.box_riser_m if c.task == "box_open" else 0.0)
    return Layout(start, goal, base_z, float(rng.uniform(-np.pi, np.pi)), side, right, far)


def _lighting(sc: SceneSpec, c: Conditions) -> None:
    """Key and fill light intensity and a colour temperature (warm or cool) per ``c.light``."""
    rng = sc.rng
    k0, k1, f0, f1 = _LIGHT[c.light]
    key, fill = float(rng.uniform(k0, k1)), float(rng.uniform(f0, f1))
    tint = np.array([1.0, 0.96, 0.88]) if rng.uniform() < 0.5 else np.array([0.9, 0.95, 1.0])
    sc.spec.light("key").diffuse = (key * tint).tolist()
    sc.spec.light("fill").diffuse = (fill * tint).tolist()
    amb = {"dim": 0.12, "normal": 0.25, "bright": 0.35}[c.light]
    sc.spec.visual.headlight.ambient = [amb] * 3
    sc.info["light"] = {"key": round(key, 3), "fill": round(fill, 3), "tint": tint.round(3).tolist()}


def _walls(sc: SceneSpec) -> None:
    """Walls on the other three sides too: a camera turned to the side or looking low must not see the void."""
    for name, pos, size in (("wall_s", [0, -2.4, 1.5], [3, 0.02, 1.5]), ("wall_e", [2.4, 0, 1.5], [0.02, 3, 1.5]),
                            ("wall_w", [-2.4, 0, 1.5], [0.02, 3, 1.5])):
        sc.spec.worldbody.add_geom(name=name, type=mujoco.mjtGeom.mjGEOM_BOX, size=size, pos=pos, material="wall",
                                   contype=0, conaffinity=0)


def _sleeve(sc: SceneSpec, c: Conditions) -> None:
    if c.sleeve_rgb is None:
        return
    mat = add_material(sc.spec, "sleeve", textures.fabric(c.seed + 11, c.sleeve_rgb, fuzz=0.2), specular=0.05)
    sc.spec.geom("hand_forearm").material = mat


def colour_word(rgb) -> str:
    """The colour name a person would give ``rgb`` (0..255), one of the object prompt's colour words."""
    h, s, v = colorsys.rgb_to_hsv(*(np.asarray(rgb, float) / 255))
    if v < 0.22:
        return "black"
    if s < 0.18:
        return "white" if v > 0.7 else "grey"
    deg = 360 * h
    if 10 <= deg < 45 and v < 0.65:
        return "brown"
    for name, lim in (("red", 12), ("orange", 40), ("yellow", 68), ("green", 165), ("cyan", 195), ("blue", 255),
                      ("purple", 290), ("pink", 340), ("red", 361)):
        if deg < lim:
            return name
    return "red"


def _prompt(c: Conditions, extent: float) -> str:
    kind = {"toy": "stuffed toy", "cup": "cup", "bottle": "bottle", "cube": "cube" if extent <= 0.15 else "box"}
    return f"{colour_word(c.object_rgb)} {kind[c.shape]}"


def _add_box(sc: SceneSpec, c: Conditions, lay: Layout) -> None:
    """A box of ``c.box_size_m`` with its handle at ``c.handle_frac`` along the lid, standing on a riser when
    ``c.box_riser_m`` > 0; the same bodies, joint and info keys as :func:`studio.synth.tasks.add_box`."""
    rng, spec = sc.rng, sc.spec
    red = np.asarray(c.object_rgb, float)
    mat = add_material(spec, "box", textures.speckle(int(rng.integers(1 << 30)), red, amount=0.12), specular=0.1, shininess=0.2)
    inner = add_material(spec, "box_inner", textures.speckle(int(rng.integers(1 << 30)), red * 0.55), specular=0.05)
    hmat = add_material(spec, "handle", rgba=[0.85, 0.82, 0.75, 1], specular=0.5, shininess=0.6)
    L, W, H = c.box_size_m
    t, lt, bar_h = 0.006, 0.01, 0.032
    B = mujoco.mjtGeom.mjGEOM_BOX
    nc = dict(contype=0, conaffinity=0, group=2)
    if c.box_riser_m > 0:
        wood = add_material(spec, "riser", textures.speckle(int(rng.integers(1 << 30)), rng.uniform(60, 200, 3)), specular=0.1)
        r = c.box_riser_m / 2
        spec.worldbody.add_geom(name="riser", type=B, size=[L / 2 + 0.03, W / 2 + 0.03, r],
                                pos=[*lay.start, sc.table_height + r], quat=_yaw_quat(lay.yaw), material=wood, **nc)
    hx = float(np.clip(c.handle_frac * L, 0.06, L - 0.025))
    add_lidded_box(spec, L, W, H, hx, mat, inner, hmat, wall_m=t, lid_m=lt, bar_h=bar_h)
    sc.object_bodies.append("object")
    sc.info["object"] = {"name": f"{colour_word(red)} box with a handle", "size": [L, W, H],
                         "handle_in_lid": [hx, 0, lt + bar_h], "hinge_in_box": [-L / 2, 0, H], "riser_m": c.box_riser_m}


def _yaw_quat(yaw: float) -> list[float]:
    return quat(rot_z(yaw)).tolist()


def build_wide(task: str, seed: int, width: int, height: int, c: Conditions):
    """(scene, compiled model, script, object prompt) of the wide demonstration with conditions ``c``."""
    from studio.synth.interactions import script_wide

    sc = base_scene(seed, width, height)
    _walls(sc)
    hand_len = HAND_LENGTH_M * sc.hand.scale
    _lighting(sc, c)
    _sleeve(sc, c)
    lay = _layout(sc, c)
    if task == "box_open":
        box_yaw = float(np.arctan2(lay.side[1], lay.side[0]) + sc.rng.uniform(-0.3, 0.3))   # handle towards the hand
        lay = Layout(lay.start, lay.start, lay.base_z, box_yaw, lay.side, lay.right, lay.far)
        _add_box(sc, c, lay)
        prompt = sc.info["object"]["name"]
        reach = float(max(c.box_size_m[:2]))
    else:
        extent = c.size_ratio * hand_len
        yaw = lay.yaw if c.shape != "toy" else float(np.arctan2(lay.side[1], lay.side[0]) + np.pi / 2
                                                      + sc.rng.uniform(-0.4, 0.4))   # fingers across the toy
        lay = Layout(lay.start, lay.goal, lay.base_z, yaw, lay.side, lay.right, lay.far)
        info = add_shape(sc.spec, "object", c.shape, extent, c.object_rgb, seed + 5, pos=(*lay.start, lay.base_z), yaw=yaw)
        sc.object_bodies.append("object")
        prompt = _prompt(c, extent)
        sc.info["object"] = {"name": prompt, **info.to_json(), "size_ratio": c.size_ratio}
        reach = extent
    keep_out = [(lay.start, lay.goal, 0.5 * reach + 0.08), (lay.start, lay.start + 0.35 * lay.side, 0.12)]
    centre = 0.5 * (lay.start + lay.goal)
    skin = "skin"
    if c.idle_hand:
        away = -lay.side if c.approach != "front" else -lay.right
        sc.info["idle_hand"] = add_idle_hand(sc, centre, away, keep_out, skin)
    if c.distractors:
        sc.info["distractors"] = add_distractors(sc, c.distractors, centre, keep_out, hand_len, sc.table_height)
    model = sc.spec.compile()
    return sc, model, partial(script_wide, cond=c, layout=lay), prompt


def place_camera(sc: SceneSpec, model: mujoco.MjModel, c: Conditions, target: np.ndarray,
                 must_see: np.ndarray, margin: float = 0.06) -> dict:
    """Put the camera at ``c``'s elevation, azimuth and field of view, aimed at ``target`` (world), at the
    drawn distance or farther: moved back in 6 % steps until every point of ``must_see`` (N, 3, world)
    projects inside the image with ``margin`` (fraction of the size) to spare. Updates the compiled model's
    camera and ``sc.T_world_camera`` / ``sc.fovy_deg``; returns what was used."""
    el, az = np.radians(c.elevation_deg), np.radians(c.azimuth_deg)
    view = np.array([np.sin(az) * np.cos(el), -np.cos(az) * np.cos(el), np.sin(el)])
    sc.fovy_deg = c.fovy_deg
    K = sc.K
    dist = c.distance_m
    for _ in range(40):
        eye = target + dist * view
        T = look_at(eye, target)
        p = (must_see - T[:3, 3]) @ T[:3, :3]
        if np.all(p[:, 2] > 0.05):
            uv = project(K, p)
            mx, my = margin * sc.width, margin * sc.height
            if np.all((uv[:, 0] >= mx) & (uv[:, 0] <= sc.width - mx) & (uv[:, 1] >= my) & (uv[:, 1] <= sc.height - my)):
                break
        dist *= 1.06
    cid = model.camera("cam").id
    R_mj = T[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    model.cam_pos[cid] = eye
    model.cam_quat[cid] = quat(R_mj)
    model.cam_fovy[cid] = c.fovy_deg
    sc.T_world_camera = T
    return {"elevation_deg": c.elevation_deg, "azimuth_deg": c.azimuth_deg, "fovy_deg": c.fovy_deg,
            "distance_drawn_m": c.distance_m, "distance_m": round(float(dist), 4),
            "target": np.round(target, 4).tolist()}


def pose_xy(xy: np.ndarray, z: float, yaw: float) -> np.ndarray:
    """World pose standing at table point ``xy`` and height ``z``, turned ``yaw`` rad about z."""
    return make_T(rot_z(yaw), [float(xy[0]), float(xy[1]), z])
