"""Human-like timing for the synthetic hand: minimum-jerk profiles and pose interpolation.

Poses are 4x4 ``T_world_x`` matrices (metres). Times in seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def min_jerk(tau: np.ndarray | float) -> np.ndarray | float:
    """Minimum-jerk progress s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 for tau in [0, 1] (clipped)."""
    t = np.clip(tau, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t**2)


def interp_pose(T0: np.ndarray, T1: np.ndarray, s: float) -> np.ndarray:
    """Pose a fraction ``s`` of the way from ``T0`` to ``T1``: linear in position, slerp in rotation."""
    rots = Rotation.from_matrix(np.stack([T0[:3, :3], T1[:3, :3]]))
    T = np.eye(4)
    T[:3, :3] = Slerp([0.0, 1.0], rots)(float(np.clip(s, 0, 1))).as_matrix()
    T[:3, 3] = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    return T


@dataclass(frozen=True)
class Phase:
    """A named phase of the demonstration lasting ``duration`` seconds."""

    name: str
    duration: float


class Timeline:
    """Phases laid end to end and stretched to fill ``n_frames`` at ``fps``.

    ``at(frame)`` gives (phase name, progress in [0, 1] within that phase).
    """

    def __init__(self, phases: list[Phase], n_frames: int, fps: float):
        total = sum(p.duration for p in phases)
        scale = (n_frames - 1) / fps / total
        self.phases = [Phase(p.name, p.duration * scale) for p in phases]
        self.fps = fps
        self.starts = np.cumsum([0.0] + [p.duration for p in self.phases])

    def at(self, frame: int) -> tuple[str, float]:
        t = frame / self.fps
        k = int(np.searchsorted(self.starts, t, side="right") - 1)
        k = min(max(k, 0), len(self.phases) - 1)
        p = self.phases[k]
        return p.name, float(np.clip((t - self.starts[k]) / p.duration, 0.0, 1.0))

    def frames_of(self, name: str) -> tuple[int, int]:
        """First and last frame whose time falls into phase ``name``."""
        k = [p.name for p in self.phases].index(name)
        return int(np.ceil(self.starts[k] * self.fps)), int(np.floor(self.starts[k + 1] * self.fps))
