"""DeepClaw-style state-action arrays of a tongs result (:func:`state_action_arrays`) and their atomic ``.npz``
file (:func:`save_npz`).

State: TCP position (m, world), orientation quaternion w, x, y, z (world), opening width (m); actions are
the time derivatives of the smoothed states (per second); times in seconds.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from studio.io.atomic import atomic_file
from studio.perception.tongs.result import PHASES, STATE_NAMES, TongsResult
from studio.perception.tongs.state import _derivative, _nan_mean_filter


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    q = Rotation.from_matrix(R).as_quat()   # x, y, z, w
    return np.array([q[3], q[0], q[1], q[2]])


def state_action_arrays(result: TongsResult, fps: float | None = None,
                        smoothing_window: int | None = None) -> dict[str, np.ndarray]:
    """DeepClaw-style state-action arrays of a :class:`TongsResult`.

    Returns a dict of arrays (N = frames):
        ``states`` (N, 8): TCP position x, y, z (world, m), TCP orientation as a unit quaternion
        **w, x, y, z** (world; sign kept continuous from frame to frame), opening width (m); NaN where unknown.
        ``states_smoothed`` (N, 8): centred mean filter over ``smoothing_window`` frames (DeepClaw; default
        the result's, i.e. ``TongsSettings.smoothing_window``; quaternions renormalised).
        ``actions`` (N, 8): time derivatives of ``states_smoothed``, per second (m/s, 1/s).
        ``angular_velocity`` (N, 3): world-frame angular velocity of the TCP (rad/s) from the smoothed
        quaternions. ``times`` (N,) s; ``valid`` (N,) bool (a full state); ``phase_ids`` (N,) int8 into
        ``phase_names``; ``contact`` (N,) bool; ``d1``, ``d2``, ``d3`` (N,) m; ``event_frames``,
        ``event_types`` (0 = close, 1 = open); ``contact_windows`` (W, 2) inclusive frames;
        ``state_names``.
    """
    fps = float(fps or result.fps)
    win = int(smoothing_window or result.smoothing_window)
    n = result.n_frames
    states = np.full((n, 8), np.nan)
    prev = None
    for k, T in enumerate(result.T_world_tcp):
        if T is None:
            continue
        q = _quat_wxyz(T[:3, :3])
        if prev is not None and q @ prev < 0:
            q = -q
        prev = q
        states[k, :3] = T[:3, 3]
        states[k, 3:7] = q
    states[:, 7] = result.opening_width
    sm = _nan_mean_filter(states, win)
    qn = np.linalg.norm(sm[:, 3:7], axis=1, keepdims=True)
    sm[:, 3:7] = sm[:, 3:7] / np.where(qn > 0, qn, np.nan)
    actions = _derivative(sm, fps)
    # angular velocity: omega = 2 dq/dt * conj(q) (vector part), world frame
    q, dq = sm[:, 3:7], actions[:, 3:7]
    w0, v0 = q[:, :1], q[:, 1:]
    dw, dv = dq[:, :1], dq[:, 1:]
    omega = 2 * (w0 * dv - dw * v0 - np.cross(dv, v0))
    phase_ids = np.array([PHASES.index(p) if p in PHASES else 0 for p in (result.phases or ["initial"] * n)],
                         dtype=np.int8)
    ev = result.events
    return {
        "states": states, "states_smoothed": sm, "actions": actions, "angular_velocity": omega,
        "times": np.arange(n, dtype=float) / fps, "valid": np.all(np.isfinite(states), axis=1),
        "phase_ids": phase_ids, "phase_names": np.array(PHASES), "contact": result.contact(),
        "d1": np.asarray(result.d1, float), "d2": np.asarray(result.d2, float), "d3": np.asarray(result.d3, float),
        "event_frames": np.array([e["frame"] for e in ev], dtype=np.int64),
        "event_types": np.array([0 if e["type"] == "close" else 1 for e in ev], dtype=np.int8),
        "contact_windows": np.array(result.contact_windows, dtype=np.int64).reshape(-1, 2),
        "state_names": np.array(STATE_NAMES),
    }


def save_npz(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Write ``arrays`` to ``path`` (.npz, compressed) atomically (:func:`studio.io.atomic.atomic_file`). Arrays must not be object arrays (they load with ``allow_pickle=False``)."""
    path = Path(path)
    with atomic_file(path, fsync=False) as f:
        np.savez_compressed(f, **{k: np.asarray(v) for k, v in arrays.items()})
    return path
