"""What object detection gives per frame (:class:`ObjectDetection`: a box in pixels [x0, y0, x1, y1], a score,
its source) and the error of an unusable imported file."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from studio.errors import StudioError

SOURCES = ("color", "depth", "tag", "tracked", "imported", "user", "interpolated")


MEASURED_SOURCES = ("color", "depth", "tag", "imported", "user")


class ObjectResultsError(StudioError):
    """An imported detection file cannot be used; the message names the file, the problem and the fix."""


@dataclass
class ObjectDetection:
    """The object in one frame.

    box: (4,) float ``[x0, y0, x1, y1]`` full-resolution pixels, end exclusive (visible extent).
    score: confidence in [0, 1] (user keyframes 1; tracked and interpolated frames lower).
    source: "color", "depth", "tag", "tracked", "imported", "user" or "interpolated".
    mask: with ``keep_masks``, a full-resolution bool array over the box (row r, column c is pixel
        ``(floor(x0) + c, floor(y0) + r)``) marking the object's pixels; else None.
    """

    box: np.ndarray
    score: float
    source: str
    mask: np.ndarray | None = None

    def to_json(self) -> dict[str, Any]:
        return {"box": [round(float(v), 2) for v in self.box], "score": round(float(self.score), 4),
                "source": self.source}
