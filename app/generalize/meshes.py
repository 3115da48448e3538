"""Triangle meshes for the generalisation view: the GMR mean's covariance tube and a Gaussian's ellipsoid.

World metres. Both are drawn at ``sigmas`` standard deviations (2: about 86 % of a 2D cross-section's
mass, 74 % of a 3D Gaussian's). Written here with numpy because each is a few lines and viser only takes
vertices and faces (no mesh library is needed for a sweep of ellipses or a deformed sphere).
"""

from __future__ import annotations

import numpy as np


def _frames(path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit normals per point, perpendicular to the path's tangent, turning smoothly along it."""
    t = np.gradient(path, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    n1 = np.empty_like(path)
    ref = np.array([0.0, 0.0, 1.0]) if abs(t[0, 2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    prev = np.cross(t[0], ref)
    for i in range(len(path)):           # parallel transport: project the previous normal off the tangent
        v = prev - t[i] * (prev @ t[i])
        if np.linalg.norm(v) < 1e-9:
            v = np.cross(t[i], ref)
        n1[i] = prev = v / np.linalg.norm(v)
    return n1, np.cross(t, n1)


def tube_mesh(mean: np.ndarray, cov: np.ndarray, sigmas: float = 2.0, sides: int = 16
              ) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (T*sides, 3), faces (2*(T-1)*sides, 3)): at each time step the ellipse of ``cov``'s
    cross-section perpendicular to the mean path (its 2x2 covariance in the normal plane), ``sigmas`` wide."""
    mean, cov = np.asarray(mean, float), np.asarray(cov, float)
    n1, n2 = _frames(mean)
    ang = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    circle = np.stack([np.cos(ang), np.sin(ang)], axis=1)                    # (S, 2)
    verts = np.empty((len(mean), sides, 3))
    for i in range(len(mean)):
        N = np.stack([n1[i], n2[i]], axis=1)                                 # (3, 2)
        c2 = N.T @ cov[i] @ N
        w, V = np.linalg.eigh(0.5 * (c2 + c2.T))
        L = V * np.sqrt(np.maximum(w, 0.0))                                  # (2, 2): unit circle -> 1 sigma
        verts[i] = mean[i] + sigmas * (circle @ L.T) @ N.T
    T, S = len(mean), sides
    i, j = np.meshgrid(np.arange(T - 1), np.arange(S), indexing="ij")
    a, b = i * S + j, i * S + (j + 1) % S
    c, d = a + S, b + S
    faces = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    return verts.reshape(-1, 3), faces.astype(np.int32)


def ellipsoid_mesh(mean: np.ndarray, cov: np.ndarray, sigmas: float = 2.0, rings: int = 10, segments: int = 16
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of the ``sigmas`` ellipsoid of a 3D Gaussian: a UV sphere mapped through the
    covariance's principal axes."""
    th = np.linspace(0.0, np.pi, rings + 1)
    ph = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    unit = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    w, V = np.linalg.eigh(0.5 * (np.asarray(cov, float) + np.asarray(cov, float).T))
    verts = np.asarray(mean, float) + sigmas * (unit * np.sqrt(np.maximum(w, 0.0))) @ V.T
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = i * segments + j, i * segments + (j + 1) % segments
    c, d = a + segments, b + segments
    faces = np.concatenate([np.stack([a, c, b], -1).reshape(-1, 3), np.stack([b, c, d], -1).reshape(-1, 3)])
    return verts, faces.astype(np.int32)
