"""What an import writes and where: the :class:`ImportReport`, the checked destination folder, the camera pose."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from studio.errors import RecordingError, SettingsError
from studio.transforms import is_rigid, look_at


#: Default ``T_world_camera`` (camera optical frame -> world, z up, metres) when the recording does not
#: say where the camera was: 0.6 m above the table plane (world z = 0) and 0.6 m behind the world
#: origin, pitched 45 degrees down, looking at the origin. A guess so that "up" is roughly right;
#: set the real extrinsics in meta.json or in the studio.
DEFAULT_T_WORLD_CAMERA: np.ndarray = look_at(np.array([0.0, -0.6, 0.6]), np.array([0.0, 0.0, 0.0]))


@dataclass
class ImportReport:
    """What :func:`import_recording` wrote.

    path: the bundle folder. frames: frames written. messages: human-readable lines saying which topics
    were chosen and why, how frames were paired and dropped, and what was assumed.
    """

    path: Path
    frames: int
    messages: list[str]
    color_topic: str = ""
    depth_topic: str | None = None
    info_topic: str = ""
    fps: float = 0.0
    dropped: int = 0


def _destination(out: str | Path, src: Path) -> Path:
    """The bundle folder to write; refuses to replace anything that is not a bundle."""
    p = Path(out).expanduser()
    if p.resolve() == src.resolve() or src.resolve() in p.resolve().parents:
        raise RecordingError(f"--out {p}: is the recording itself or inside it; write the bundle elsewhere")
    if p.exists():
        if not p.is_dir():
            raise RecordingError(f"--out {p}: is a file; give a folder for the bundle")
        if any(p.iterdir()) and not (p / "meta.json").exists():
            raise RecordingError(f"--out {p}: is a non-empty folder that is not a bundle; give a new folder")
    return p


def _check_pose(T_world_camera: Any) -> np.ndarray | None:
    if T_world_camera is None:
        return None
    try:
        T = np.asarray(T_world_camera, dtype=float)
    except (TypeError, ValueError):
        T = np.zeros(0)
    if T.shape != (4, 4) or not is_rigid(T, tol=1e-3):
        raise SettingsError("T_world_camera must be a rigid 4x4 transform (camera optical frame -> world, metres)")
    return T


def _ms(ns: float) -> str:
    return f"{ns / 1e6:.1f} ms"

