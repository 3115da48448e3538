"""The five phases of a demonstration (DeepClaw 2.0): initial state, picking, manipulation, placing, target state.

Cut from the grasp-point (or tongs TCP) path and the contact windows, by rules that hold for geometric
reasons rather than fitted thresholds:

- initial state: from the first frame until the grasp point starts moving (its speed first exceeds
  ``rest_speed_mps``, a speed no hand at rest reaches through depth noise after the mean filter);
- picking: from there to the first contact (the reach and the grasp);
- manipulation: in contact, until the placing begins;
- placing: the end of the contact once the grasp point stays within ``place_radius_m`` of where it lets
  go (the last approach to the put-down pose and the release);
- target state: after the last contact (withdraw and rest).

Frames are indices into the demonstration; a phase is ``(start, end)`` inclusive, empty when end < start.
Positions are world metres, z up.
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

PHASES = ("initial", "picking", "manipulation", "placing", "target")


class PhaseSettings(BaseModel):
    """How phases are cut (see the module docstring)."""

    model_config = ConfigDict(extra="forbid")
    rest_speed_mps: float = Field(0.05, gt=0.0, description="speed above which the grasp point counts as moving")
    place_radius_m: float = Field(0.03, gt=0.0, description="distance from the release point within which the "
                                  "end of the contact counts as placing")
    mean_filter_frames: int = Field(5, ge=1, le=31, description="width of the centred moving average (frames)")


def fill_gaps(path: np.ndarray) -> np.ndarray:
    """``path`` (N, 3) with NaN rows inside the observed span linearly interpolated (outside left NaN)."""
    path = np.asarray(path, float).copy()
    ok = np.all(np.isfinite(path), axis=1)
    if ok.sum() < 2:
        return path
    idx = np.flatnonzero(ok)
    inside = np.arange(idx[0], idx[-1] + 1)
    for j in range(3):
        path[inside, j] = np.interp(inside, idx, path[idx, j])
    return path


def mean_filter(x: np.ndarray, frames: int) -> np.ndarray:
    """Centred moving average along axis 0 over ``frames`` (edges: the shorter window inside the data; NaN
    rows stay NaN and do not spread)."""
    x = np.asarray(x, float)
    if frames <= 1 or len(x) == 0:
        return x.copy()
    ok = np.isfinite(x).all(axis=tuple(range(1, x.ndim))) if x.ndim > 1 else np.isfinite(x)
    xs = np.where(ok.reshape((-1,) + (1,) * (x.ndim - 1)), x, 0.0)
    kernel = np.ones(frames)
    h = frames // 2
    w = np.convolve(ok.astype(float), kernel, mode="full")[h:h + len(x)]
    cols = xs.reshape(len(x), -1)
    s = np.stack([np.convolve(c, kernel, mode="full")[h:h + len(x)] for c in cols.T], axis=1).reshape(x.shape)
    out = s / np.maximum(w, 1e-12).reshape((-1,) + (1,) * (x.ndim - 1))
    out[~ok] = np.nan
    return out


def split_phases(path: np.ndarray, windows: list[list[int]], fps: float,
                 settings: PhaseSettings | None = None) -> dict[str, tuple[int, int]]:
    """The five phases of a demo (see the module docstring); without a contact window all is 'initial'."""
    st = settings or PhaseSettings()
    n = len(path)
    if not windows or n == 0:
        return {"initial": (0, n - 1), **{p: (n, n - 1) for p in PHASES[1:]}}
    s = max(0, min(int(windows[0][0]), n - 1))
    e = max(s, min(int(windows[-1][1]), n - 1))
    p = mean_filter(fill_gaps(path), st.mean_filter_frames)
    speed = np.linalg.norm(np.gradient(p, axis=0), axis=1) * fps if n > 1 else np.zeros(n)
    moving = np.flatnonzero(np.nan_to_num(speed[:s]) > st.rest_speed_mps)
    move = int(moving[0]) if moving.size else s
    release = p[e]
    place = e
    if np.all(np.isfinite(release)):
        near = np.linalg.norm(p[s:e + 1] - release, axis=1) <= st.place_radius_m
        far = np.flatnonzero(~near)          # NaN distances count as far
        place = s + (int(far[-1]) + 1 if far.size else 0)
    return {"initial": (0, move - 1), "picking": (move, s - 1), "manipulation": (s, place - 1),
            "placing": (place, e), "target": (e + 1, n - 1)}


def phase_labels(phases: dict[str, tuple[int, int]], n: int) -> list[str]:
    """The phase name of each of ``n`` frames."""
    out = ["initial"] * n
    for name, (a, b) in phases.items():
        for k in range(max(a, 0), min(b, n - 1) + 1):
            out[k] = name
    return out
