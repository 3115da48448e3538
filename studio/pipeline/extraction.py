"""The result of an extraction (:class:`Extraction`) and its JSON form (what ``studio extract`` writes and
the session store keeps as ``extraction.json``; ``RESULT_VERSION`` is bumped when that form changes).

Frames: boxes in pixels ``[x0, y0, x1, y1]``; the trajectory in world coordinates (m); tag poses
``T_camera_tag`` (m); ``timing`` in seconds (see :mod:`studio.pipeline.timing`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from studio.perception.hands import HandDetection

RESULT_VERSION = 1


@dataclass
class Extraction:
    """The result of :func:`extract`; ``to_json()`` is what ``studio extract`` writes."""

    n_frames: int
    fps: float
    hand: list[HandDetection | None]
    hand_boxes: list[list[float] | None]
    object_boxes: list[list[float] | None]
    object_sources: list[str | None]
    tags: list[list[dict]] | None
    contact_windows: list[list[int]]
    detected_contact_windows: list[list[int]]
    signals: dict
    trajectory_world: np.ndarray
    phase: list[str]
    table_height: float | None
    warnings: list[str]
    timing: dict = field(default_factory=dict)
    tongs: dict | None = None
    handpose: Any = None        # studio.perception.handpose.stage.HandPoses when the hands have keypoints

    def to_json(self) -> dict:
        traj_frames = [k for k in range(self.n_frames) if np.all(np.isfinite(self.trajectory_world[k]))]
        return {
            "version": RESULT_VERSION,
            "frames": self.n_frames,
            "fps": self.fps,
            "contact_windows": self.contact_windows,
            "detected_contact_windows": self.detected_contact_windows,
            "trajectory": {"frames": traj_frames,
                           "world": [np.round(self.trajectory_world[k], 5).tolist() for k in traj_frames],
                           "phase": [self.phase[k] for k in traj_frames]},
            "hand_boxes": self.hand_boxes,
            "hand_detectors": [None if h is None else (getattr(h, "detector", None) or "user") for h in self.hand],
            "object_boxes": self.object_boxes,
            "object_sources": self.object_sources,
            "tags": self.tags,
            "tongs": self.tongs,
            "handpose": None if self.handpose is None else self.handpose.to_json(),
            "signals": self.signals,
            "table_height": self.table_height,
            "warnings": self.warnings,
            "timing": self.timing,
        }


def _box_list(b) -> list[float] | None:
    return None if b is None else [round(float(x), 2) for x in b]
