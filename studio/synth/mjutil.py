"""Small helpers for building MuJoCo scenes with ``mujoco.MjSpec``.

Frames: MuJoCo world (z up, metres). Quaternions are MuJoCo's (w, x, y, z).
"""

from __future__ import annotations

import mujoco
import numpy as np


def quat(R: np.ndarray) -> np.ndarray:
    """MuJoCo quaternion (w, x, y, z) of a 3x3 rotation matrix."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.asarray(R, dtype=float).reshape(9))
    return q


def add_material(spec: mujoco.MjSpec, name: str, image: np.ndarray | None = None, rgba=(1, 1, 1, 1),
                 specular: float = 0.2, shininess: float = 0.2, texrepeat=(1, 1), reflectance: float = 0.0) -> str:
    """Add a material (optionally with a 2D texture from an RGB uint8 image). Returns its name."""
    mat = spec.add_material(name=name, rgba=list(rgba), specular=specular, shininess=shininess,
                            reflectance=reflectance)
    if image is not None:
        img = np.ascontiguousarray(image, dtype=np.uint8)
        tex = spec.add_texture(name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, width=img.shape[1],
                               height=img.shape[0], nchannel=3)
        tex.data = img.tobytes()
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_tex"
        mat.texrepeat = list(texrepeat)
    return name


def add_quad_mesh(spec: mujoco.MjSpec, name: str, half_x: float, half_y: float, thickness: float = 0.0005) -> str:
    """A thin box mesh whose top face (+z, at z = 0) maps a whole texture: image column -> +x, image row 0 -> +y.

    Used for printed markers: the texture's top edge lies along +y, its left edge along -x.
    """
    hx, hy, t = half_x, half_y, thickness
    verts = np.array([
        [-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0],
        [-hx, -hy, -t], [hx, -hy, -t], [hx, hy, -t], [-hx, hy, -t],
    ], dtype=float)
    faces = np.array([
        [0, 1, 2], [0, 2, 3],            # top
        [4, 6, 5], [4, 7, 6],            # bottom
        [0, 4, 5], [0, 5, 1], [1, 5, 6], [1, 6, 2], [2, 6, 7], [2, 7, 3], [3, 7, 4], [3, 4, 0],
    ])
    # v = 0 is the image's first row in MuJoCo's texture lookup: top face row 0 at +y.
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0], [0, 1], [1, 1], [1, 0], [0, 0]], dtype=float)
    mesh = spec.add_mesh(name=name)
    mesh.uservert = verts.reshape(-1).tolist()
    mesh.userface = faces.reshape(-1).tolist()
    mesh.usertexcoord = uv.reshape(-1).tolist()
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
    return name


def geom_ids_of_bodies(model: mujoco.MjModel, body_ids: set[int]) -> np.ndarray:
    """Ids of every geom attached to one of ``body_ids``."""
    return np.array([g for g in range(model.ngeom) if int(model.geom_bodyid[g]) in body_ids], dtype=int)


def subtree_bodies(model: mujoco.MjModel, root_body: int) -> set[int]:
    """The body ``root_body`` and all its descendants."""
    out = {root_body}
    for b in range(model.nbody):
        p = b
        while p > 0:
            if p == root_body:
                out.add(b)
                break
            p = int(model.body_parentid[p])
    return out


def min_distance(model: mujoco.MjModel, data: mujoco.MjData, geoms_a, geoms_b, distmax: float = 0.02) -> float:
    """Smallest signed distance (m) between any geom of ``geoms_a`` and any of ``geoms_b`` (negative = overlap).

    Returns ``distmax`` when every pair is farther apart than that. Needs up-to-date kinematics.
    """
    best = distmax
    for a in geoms_a:
        for b in geoms_b:
            d = mujoco.mj_geomDistance(model, data, int(a), int(b), distmax, None)
            if d < best:
                best = d
    return float(best)
