"""The tongs' known tag layout (:class:`_Layout`): where each tag sits for an opening width, the consistency
test of measured tag poses against it, and :class:`_LayoutPredictor`, which predicts the image corners of
tags not found from those that were.

Tongs frame as in :mod:`studio.perception.tongs`; metres and radians.
"""

from __future__ import annotations

from typing import Any, Sequence

import cv2
import numpy as np

from studio.perception.tags import (
    TagDetection,
    tag_object_points,
)
from studio.perception.tongs.poses import _side_px
from studio.perception.tongs.settings import TongsSettings
from studio.transforms import invert, make_T


class _LayoutPredictor:
    """Image corners of the tongs' tags that were not found, from those that were and the known layout."""

    def __init__(self, st: TongsSettings, K: np.ndarray, dist: np.ndarray | None, size: float, wh: tuple[int, int]):
        self.lay = _Layout(st)
        self.K, self.dist = K, dist
        self.obj_pts = tag_object_points(size)
        self.w, self.h = wh
        self.a, self.a_frame = 0.1, -10 ** 9

    def missing_tags(self, dets: list[TagDetection], k: int,
                     only: set[int] | None = None) -> dict[int, tuple[np.ndarray, float]]:
        """Tongs tags not in ``dets`` (frame k): ``{id: (image points (M, 2) px, side px)}``; the points span
        the tag's corners over the half-angles the tongs may have (this frame's when both arms are seen,
        else around the last measured one, else 0-0.45 rad)."""
        P = {d.id: d.T_camera_tag for d in dets if d.id in self.lay.x and d.T_camera_tag is not None}
        missing = [i for i in self.lay.x if i not in P and (only is None or i in only)]
        if not P or not missing:
            return {}
        a = self.lay.fit_half_angle(P)
        if a is not None:
            self.a, self.a_frame = a, k
            angles = [a]
        elif k - self.a_frame <= 30:
            angles = list(self.a + np.linspace(-0.06, 0.06, 3))
        else:
            angles = list(np.linspace(-0.05, 0.45, 6))
        out: dict[int, list] = {}
        for aa in angles:
            Ts = [T @ invert(self.lay.T_ends_tag(i, aa)) for i, T in P.items()]
            T_c_ends = make_T(_mean_rotation([T[:3, :3] for T in Ts]), np.mean([T[:3, 3] for T in Ts], axis=0))
            for j in missing:
                T = T_c_ends @ self.lay.T_ends_tag(j, aa)
                pc = self.obj_pts @ T[:3, :3].T + T[:3, 3]
                if np.any(pc[:, 2] <= 0.02):
                    continue
                if self.dist is None:
                    uv = (pc[:, :2] / pc[:, 2:3]) * [self.K[0, 0], self.K[1, 1]] + [self.K[0, 2], self.K[1, 2]]
                else:
                    uv = cv2.projectPoints(pc, np.zeros(3), np.zeros(3), self.K, self.dist)[0].reshape(-1, 2)
                out.setdefault(j, []).append(uv)
        res = {}
        for j, uvs in out.items():
            pts = np.concatenate(uvs)
            if pts[:, 0].max() < 0 or pts[:, 1].max() < 0 or pts[:, 0].min() >= self.w or pts[:, 1].min() >= self.h:
                continue
            res[j] = (pts, _side_px(uvs[0]))
        return res


def _tag_pose(t: Any) -> tuple[int, np.ndarray | None, str]:
    """(id, T_camera_tag or None, depth status) of a TagDetection or a dict with "id" and "T_camera_tag"."""
    if isinstance(t, dict):
        T = t.get("T_camera_tag")
        return int(t["id"]), None if T is None else np.asarray(T, dtype=float), str(t.get("depth_status", ""))
    return (int(t.id), None if t.T_camera_tag is None else np.asarray(t.T_camera_tag, dtype=float),
            str(getattr(t, "depth_status", "")))


def _drop_inconsistent(P: dict[int, np.ndarray], lay: "_Layout", spread_deg: float) -> list[int]:
    """Tongs tags of one frame (world poses) that disagree with the others: a normal further than
    ``spread_deg`` from the one most tags share, or a distance to the tags on the same arm that the layout
    cannot explain (6 mm + 15 %, room for soft fingers bending). Returns the ids to drop."""
    ids = [i for i in P if i in lay.x]
    drop: set[int] = set()
    if len(ids) >= 3:
        c = np.cos(np.radians(spread_deg))
        ns = {i: P[i][:3, 2] for i in ids}
        votes = {i: sum(float(ns[i] @ ns[j]) > c for j in ids) for i in ids}
        best = max(votes.values())
        if best >= 2:
            drop |= {i for i in ids if float(ns[i] @ ns[max(votes, key=votes.get)]) <= c}
    for side in (1, -1):
        arm = [i for i in ids if lay.x[i][0] == side and i not in drop]
        if len(arm) < 2:
            continue
        bad = {i: 0 for i in arm}
        for a in range(len(arm)):
            for b in range(a + 1, len(arm)):
                i, j = arm[a], arm[b]
                expect = abs(lay.x[i][1] - lay.x[j][1])
                if abs(float(np.linalg.norm(P[i][:3, 3] - P[j][:3, 3])) - expect) > 0.006 + 0.15 * expect:
                    bad[i] += 1
                    bad[j] += 1
        for i, nb in bad.items():
            if nb and nb == len(arm) - 1 and len(arm) >= 3:   # at odds with every arm-mate, who agree
                drop.add(i)
        if len(arm) == 2 and all(bad.values()):
            drop.update(arm)   # two tags that disagree: neither can be trusted
    return sorted(drop)


def _unit(v: np.ndarray) -> np.ndarray | None:
    nv = float(np.linalg.norm(v))
    return v / nv if nv > 1e-9 else None


def _frame_from_axes(z: np.ndarray, x: np.ndarray) -> np.ndarray | None:
    z = _unit(z)
    if z is None:
        return None
    x = _unit(x - (x @ z) * z)
    if x is None:
        return None
    return np.column_stack([x, np.cross(z, x), z])


def _mean_rotation(Rs: Sequence[np.ndarray]) -> np.ndarray:
    """Chordal L2 mean of rotation matrices."""
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


class _Layout:
    """The tongs' tag layout: each arm turns about the hinge (z of the tongs frame) by the half-angle a."""

    def __init__(self, st: TongsSettings):
        self.st = st
        self.h = st.arm_half_width
        self.x: dict[int, tuple[int, float]] = {st.left_end: (1, st.end_tag_x), st.right_end: (-1, st.end_tag_x)}
        for i, x in zip(st.left_fingers, st.finger_tag_x):
            self.x[i] = (1, x)
        for i, x in zip(st.right_fingers, st.finger_tag_x):
            self.x[i] = (-1, x)

    def T_G_tag(self, i: int, a: float) -> np.ndarray:
        """Tag i in the hinge frame (origin at the hinge, in the tags' plane), arms open by a each."""
        s, x = self.x[i]
        c, sn = np.cos(s * a), np.sin(s * a)
        R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
        return make_T(R, R @ np.array([x, s * self.h, 0.0]))

    def T_G_ends(self, a: float) -> np.ndarray:
        """The end-tag midpoint frame (origin of the TCP offset) in the hinge frame."""
        x0 = self.st.end_tag_x
        return make_T(np.eye(3), [x0 * np.cos(a) - self.h * np.sin(a), 0.0, 0.0])

    def T_ends_tag(self, i: int, a: float) -> np.ndarray:
        return invert(self.T_G_ends(a)) @ self.T_G_tag(i, a)

    def half_angle_from_distance(self, d: float, x: float) -> float:
        """a from the distance d between facing tags at x from the hinge: d = 2 (x sin a + h cos a)."""
        R = float(np.hypot(x, self.h))
        return float(np.arcsin(np.clip(d / (2 * R), -1.0, 1.0)) - np.arctan2(self.h, x))

    def width(self, a: float) -> float:
        return float(2 * self.st.pad_x * np.sin(a))

    def half_angle_from_width(self, w: float) -> float:
        return float(np.arcsin(np.clip(w / (2 * self.st.pad_x), -1.0, 1.0)))

    def fit_half_angle(self, P: dict[int, np.ndarray]) -> float | None:
        """The half-angle that best explains the distances between every seen left and right tag (m), or None."""
        L = [i for i in P if i in self.x and self.x[i][0] > 0]
        Rr = [j for j in P if j in self.x and self.x[j][0] < 0]
        if not L or not Rr:
            return None
        pl = np.array([P[i][:3, 3] for i in L])
        pr = np.array([P[j][:3, 3] for j in Rr])
        d = np.linalg.norm(pl[:, None, :] - pr[None, :, :], axis=2).ravel()
        xi = np.repeat([self.x[i][1] for i in L], len(Rr))[:, None]
        xj = np.tile([self.x[j][1] for j in Rr], len(L))[:, None]
        h = self.h

        def cost(a: np.ndarray) -> np.ndarray:
            c, s = np.cos(a)[None, :], np.sin(a)[None, :]
            # left tag at R(a) (xi, h), right tag at R(-a) (xj, -h), in the hinge plane
            dx = (xi - xj) * c
            dy = (xi + xj) * s + 2 * h * c
            return ((np.sqrt(dx * dx + dy * dy) - d[:, None]) ** 2).sum(axis=0)

        a = np.linspace(-0.2, 0.8, 101)
        best = float(a[int(np.argmin(cost(a)))])
        for step in (0.001, 0.0001):
            a = best + step * np.arange(-10, 11)
            best = float(a[int(np.argmin(cost(a)))])
        return best
