"""A bundle's ``meta.json``: :class:`BundleMeta` and :func:`parse_meta`, which lists every problem of a meta
(each naming the field and the fix) instead of stopping at the first.

Frames and units: ``K`` (3x3 pixels), ``T_world_camera`` (4x4: OpenCV optical-frame camera coordinates to
world, z up, m), ``depth_scale`` (m per depth unit), ``tag_size`` / ``tag_sizes`` (m, per tag id).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from studio.transforms import is_rigid


@dataclass(frozen=True)
class BundleMeta:
    """Everything in ``meta.json``.

    K: (3, 3) colour intrinsics in pixels. depth_scale: metres per depth unit (0.001 for mm).
    T_world_camera: (4, 4) camera optical frame -> world (z up), metres.
    """

    fps: float
    width: int
    height: int
    K: np.ndarray
    depth_scale: float
    T_world_camera: np.ndarray
    object_prompt: str
    task: str | None = None
    distortion: list[float] | None = None
    tag_size: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)
    tag_sizes: dict[int, float] | None = None     # per tag id (m), beats tag_size (studio.perception.tag_sizes)

    def to_json(self) -> dict[str, Any]:
        """The ``meta.json`` dictionary (plain lists, no numpy)."""
        out: dict[str, Any] = {
            "fps": float(self.fps),
            "width": int(self.width),
            "height": int(self.height),
            "K": np.asarray(self.K, dtype=float).tolist(),
            "depth_scale": float(self.depth_scale),
            "T_world_camera": np.asarray(self.T_world_camera, dtype=float).tolist(),
            "object_prompt": self.object_prompt,
        }
        if self.task is not None:
            out["task"] = self.task
        if self.distortion is not None:
            out["distortion"] = list(self.distortion)
        if self.tag_size is not None:
            out["tag_size"] = float(self.tag_size)
        if self.tag_sizes:
            out["tag_sizes"] = {str(int(k)): float(v) for k, v in sorted(self.tag_sizes.items())}
        out.update(self.extra)
        return out


def _number(d: dict, key: str, problems: list[str], kind=float) -> Any:
    v = d.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        problems.append(f"meta.json: '{key}' must be a number, got {v!r}; set it, e.g. \"{key}\": 30")
        return None
    if kind is int and float(v) != int(v):
        problems.append(f"meta.json: '{key}' must be a whole number of pixels, got {v!r}")
        return None
    return kind(v)


REQUIRED = ("fps", "width", "height", "K", "depth_scale", "T_world_camera", "object_prompt")
KNOWN = {*REQUIRED, "task", "distortion", "tag_size", "tag_sizes"}


def parse_meta(d: Any) -> tuple[BundleMeta | None, list[str]]:
    """Validate a ``meta.json`` dictionary. Returns (meta or None, problems): every problem found, each
    naming the field and the fix (one pass of checks per concern: numbers, K, T_world_camera, the rest)."""
    if not isinstance(d, dict):
        return None, ["meta.json: must hold a JSON object {\"fps\": ..., \"K\": ..., ...}"]
    problems = [f"meta.json: '{key}' is missing; add it (see README, 'Demonstration bundle')"
                for key in REQUIRED if key not in d]
    if problems:
        return None, problems
    fps, width, height, depth_scale = _scalars(d, problems)
    K = _intrinsics(d["K"], problems)
    T = _extrinsics(d["T_world_camera"], problems)
    prompt = d.get("object_prompt")
    if not isinstance(prompt, str) or not prompt.strip():
        problems.append("meta.json: 'object_prompt' must be a non-empty text such as \"green stuffed toy\"")
    distortion, tag_size, tag_sizes, task = _optional(d, problems)
    if problems:
        return None, problems
    meta = BundleMeta(
        fps=fps, width=width, height=height, K=K, depth_scale=depth_scale, T_world_camera=T,
        object_prompt=prompt.strip(), task=task, distortion=distortion,
        tag_size=float(tag_size) if tag_size is not None else None,
        extra={k: v for k, v in d.items() if k not in KNOWN}, tag_sizes=tag_sizes,
    )
    return meta, []


def _scalars(d: dict, problems: list[str]) -> tuple:
    """(fps, width px, height px, depth_scale m per unit), each None when it is bad (the problem added)."""
    fps = _number(d, "fps", problems)
    if fps is not None and not (fps > 0 and np.isfinite(fps)):
        problems.append(f"meta.json: 'fps' must be > 0, got {fps}; set the camera's frame rate, e.g. 30")
    width = _number(d, "width", problems, int)
    height = _number(d, "height", problems, int)
    for name, v in (("width", width), ("height", height)):
        if v is not None and v <= 0:
            problems.append(f"meta.json: '{name}' must be > 0 pixels, got {v}")
    depth_scale = _number(d, "depth_scale", problems)
    if depth_scale is not None and not (depth_scale > 0 and np.isfinite(depth_scale)):
        problems.append(f"meta.json: 'depth_scale' must be > 0 metres per unit, got {depth_scale}; use 0.001 for millimetres")
    return fps, width, height, depth_scale


def _intrinsics(value: Any, problems: list[str]) -> np.ndarray:
    """``K`` (3x3, pixels) as an array; a problem added when it is not a pinhole matrix."""
    try:
        K = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        K = np.zeros(0)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)):
        problems.append(f"meta.json: 'K' must be a 3x3 matrix [[fx,0,cx],[0,fy,cy],[0,0,1]], got shape {K.shape}")
    elif K[0, 0] <= 0 or K[1, 1] <= 0:
        problems.append(f"meta.json: 'K' focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}; check the calibration")
    elif not np.allclose(K[2], [0, 0, 1]):
        problems.append("meta.json: 'K' last row must be [0, 0, 1]")
    return K


def _extrinsics(value: Any, problems: list[str]) -> np.ndarray:
    """``T_world_camera`` (4x4, m) as an array; a problem added when it is not a rigid transform."""
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4):
        problems.append(f"meta.json: 'T_world_camera' must be a 4x4 matrix, got shape {T.shape}")
    elif not is_rigid(T, tol=1e-3):
        problems.append(
            "meta.json: 'T_world_camera' is not a rigid transform (rotation not orthonormal with det +1, "
            "or last row not [0,0,0,1]); re-export the extrinsic calibration"
        )
    return T


def _optional(d: dict, problems: list[str]) -> tuple:
    """(distortion, tag_size m, tag_sizes {id: m}, task) of the optional fields, problems added."""
    distortion = d.get("distortion")
    if distortion is not None:
        try:
            distortion = [float(x) for x in distortion]
        except (TypeError, ValueError):
            problems.append("meta.json: 'distortion' must be a list of numbers (OpenCV k1 k2 p1 p2 [k3 ...])")
    tag_size = d.get("tag_size")
    if tag_size is not None and (isinstance(tag_size, bool) or not isinstance(tag_size, (int, float)) or tag_size <= 0):
        problems.append(f"meta.json: 'tag_size' must be a positive length in metres, got {tag_size!r}")
    tag_sizes = _parse_tag_sizes(d.get("tag_sizes"), problems)
    task = d.get("task")
    if task is not None and not isinstance(task, str):
        problems.append("meta.json: 'task' must be a text such as \"pick_place\"")
    return distortion, tag_size, tag_sizes, task


def _parse_tag_sizes(v: Any, problems: list[str]) -> dict[int, float] | None:
    """``meta.json``'s ``tag_sizes`` (``{"10": 0.034}``: tag id -> black square in metres), or None; each
    bad entry is added to ``problems`` with the fix."""
    if v is None:
        return None
    fix = 'give the black square of each tag id in metres, e.g. "tag_sizes": {"10": 0.034}'
    if not isinstance(v, dict):
        problems.append(f"meta.json: 'tag_sizes' must map tag ids to sizes; {fix}")
        return None
    out: dict[int, float] = {}
    for k, size in v.items():
        ok_id = isinstance(k, str) and k.strip().isdigit()
        ok_size = isinstance(size, (int, float)) and not isinstance(size, bool) and 0 < size <= 1
        if not (ok_id and ok_size):
            problems.append(f"meta.json: 'tag_sizes' entry {k!r}: {size!r} is not a tag id and a size in metres "
                            f"(0 < size <= 1); {fix}")
            continue
        out[int(k)] = float(size)
    return out or None
