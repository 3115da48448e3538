"""Kinematics per phase (DeepClaw 2.0, Fig. 6): position, velocity and acceleration of the grasp point
(tongs demos: the tool-centre point), raw and after a centred mean filter, per demo and per task.

Quantities are scalars so demos can be overlaid: ``position`` = distance from the path's first observed
point (m), ``speed`` = |velocity| (m/s), ``acceleration`` = |acceleration| (m/s^2); velocity and acceleration
are central finite differences at the demo's frame rate (of the raw path, or of the mean-filtered one).
Frames without a 3D point are NaN (inner gaps are interpolated first, :func:`studio.dataset.phases.fill_gaps`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from studio.dataset.phases import PHASES, PhaseSettings, fill_gaps, mean_filter, split_phases

QUANTITIES = (("position", "m"), ("speed", "m/s"), ("acceleration", "m/s²"))


def demo_path(extraction: dict) -> np.ndarray:
    """(N, 3) world path of an extraction JSON: the tongs' TCP where found, else the grasp point; NaN gaps."""
    n = int(extraction["frames"])
    path = np.full((n, 3), np.nan)
    tongs = extraction.get("tongs") or {}
    tcp = tongs.get("T_world_tcp") if isinstance(tongs, dict) else None
    if tcp and any(T is not None for T in tcp):
        for k, T in enumerate(tcp[:n]):
            if T is not None:
                path[k] = np.asarray(T, float)[:3, 3]
        return path
    tr = extraction.get("trajectory") or {}
    for k, p in zip(tr.get("frames", []), tr.get("world", []), strict=False):
        path[int(k)] = p
    return path


def kinematics(path: np.ndarray, fps: float, filter_frames: int) -> dict[str, np.ndarray]:
    """position / speed / acceleration (see the module docstring), raw and ``_filtered``, each (N,)."""
    p = fill_gaps(path)
    out = {}
    for suffix, q in (("", p), ("_filtered", mean_filter(p, filter_frames))):
        ok = np.all(np.isfinite(q), axis=1)
        first = q[int(np.argmax(ok))] if ok.any() else np.zeros(3)
        v = np.gradient(q, 1.0 / fps, axis=0) if len(q) > 1 else np.zeros_like(q)
        a = np.gradient(v, 1.0 / fps, axis=0) if len(q) > 1 else np.zeros_like(q)
        out["position" + suffix] = np.linalg.norm(q - first, axis=1)
        out["speed" + suffix] = np.linalg.norm(v, axis=1)
        out["acceleration" + suffix] = np.linalg.norm(a, axis=1)
    return out


def demo_stats(extraction: dict, settings: PhaseSettings | None = None) -> dict:
    """Phases and kinematics of one demo (lists rounded for JSON)."""
    st = settings or PhaseSettings()
    fps = float(extraction.get("fps") or 30.0)
    path = demo_path(extraction)
    phases = split_phases(path, extraction.get("contact_windows") or [], fps, st)
    kin = kinematics(path, fps, st.mean_filter_frames)
    out = {"t": np.round(np.arange(len(path)) / fps, 4).tolist(), "fps": fps,
           "phases": {k: [int(a), int(b)] for k, (a, b) in phases.items()}}
    for k, v in kin.items():
        out[k] = [None if not np.isfinite(x) else round(float(x), 5) for x in v]
    return out


def _nanmax(v: list) -> float:
    a = np.array([np.nan if x is None else x for x in v], float)
    return float(np.nanmax(a)) if np.isfinite(a).any() else float("nan")


def _nanmean(v: list) -> float:
    a = np.array([np.nan if x is None else x for x in v], float)
    return float(np.nanmean(a)) if np.isfinite(a).any() else float("nan")


def phase_table(demos: list[dict]) -> dict[str, dict]:
    """Per phase over ``demos``: how many have it, mean duration (s), mean speed, mean of the per-demo peaks."""
    table = {}
    for ph in PHASES:
        durs, means, peaks, acc, accf = [], [], [], [], []
        for d in demos:
            a, b = d["phases"][ph]
            if b < a:
                continue
            durs.append((b - a + 1) / d["fps"])
            means.append(_nanmean(d["speed_filtered"][a:b + 1]))
            peaks.append(_nanmax(d["speed_filtered"][a:b + 1]))
            acc.append(_nanmax(d["acceleration"][a:b + 1]))
            accf.append(_nanmax(d["acceleration_filtered"][a:b + 1]))
        table[ph] = {"demos": len(durs), **{k: float(np.nanmean(v)) if np.isfinite(v).any() else float("nan")
                                            for k, v in (("duration_s", np.array(durs, float)),
                                                         ("mean_speed", np.array(means, float)),
                                                         ("peak_speed_filtered", np.array(peaks, float)),
                                                         ("peak_accel", np.array(acc, float)),
                                                         ("peak_accel_filtered", np.array(accf, float)))}}
    return table


def dataset_stats(out: str | Path, summary: dict, settings: PhaseSettings | None = None) -> dict[str, dict]:
    """Per task: ``{"demos": [demo stats + "id"], "phases": phase_table}`` from ``OUT/demos/<id>/extraction.json``
    of the demos that were processed."""
    by_task: dict[str, list[dict]] = {}
    for row in summary["demos"]:
        p = Path(out) / "demos" / row["id"] / "extraction.json"
        if not row["ok"] or not p.exists():
            continue
        d = demo_stats(json.loads(p.read_text()), settings)
        by_task.setdefault(row["task"] or "unknown", []).append({"id": row["id"], **d})
    return {t: {"demos": ds, "phases": phase_table(ds)} for t, ds in sorted(by_task.items())}
