"""What the tongs stage gives: per-frame state (:class:`TongsFrame`) and the whole result
(:class:`TongsResult`), with their JSON form.

Units: metres, radians, frames (bundle indices); ``T_world_tcp`` maps the tongs frame to the world.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

PHASES: tuple[str, ...] = ("initial", "picking", "manipulation", "placing", "target")


STATE_NAMES: tuple[str, ...] = ("x", "y", "z", "qw", "qx", "qy", "qz", "width")


@dataclass
class TongsFrame:
    """The tongs in one frame (a view of :class:`TongsResult`).

    Attributes:
        frame: bundle frame index.
        T_world_tcp: (4, 4) TCP pose in the world (m; axes of the tongs frame), or None.
        opening_width, d1, d2, d3: metres, NaN when unknown.
        phase: one of :data:`PHASES`; contact: inside a contact window.
        source: how the TCP was found ("ends", "layout", "interpolated", "none").
    """

    frame: int
    T_world_tcp: np.ndarray | None
    opening_width: float
    d1: float
    d2: float
    d3: float
    phase: str
    contact: bool
    source: str


@dataclass
class TongsResult:
    """Per-frame tongs state (length ``n_frames`` each) and what happened.

    Attributes:
        fps: frames per second.
        T_world_tcp: (4, 4) world pose of the TCP per frame (m), or None.
        tcp_source: "ends" (both end tags), "layout" (fallback from the visible tags), "interpolated", "none".
        opening_width: (N,) m, NaN when unknown; width_source: "fingers", "layout", "interpolated", "none".
        d1, d2, d3: (N,) m, NaN when a tag of the pair is not seen.
        object_world: (N, 3) world position of the first object tag seen (m), NaN rows when unseen.
        events: ``[{"frame": k, "type": "close" | "open"}]`` in time order.
        contact_windows: ``[[start, end], ...]`` inclusive frames closed on the object.
        grasp_widths: plateau width of each contact window (m).
        phases: per frame, one of :data:`PHASES`.
        warnings: what went wrong or was assumed, one line each.
    """

    fps: float
    T_world_tcp: list[np.ndarray | None]
    tcp_source: list[str]
    opening_width: np.ndarray
    width_source: list[str]
    d1: np.ndarray
    d2: np.ndarray
    d3: np.ndarray
    object_world: np.ndarray
    events: list[dict[str, Any]] = field(default_factory=list)
    contact_windows: list[list[int]] = field(default_factory=list)
    grasp_widths: list[float] = field(default_factory=list)
    phases: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    smoothing_window: int = 5

    @property
    def n_frames(self) -> int:
        return len(self.T_world_tcp)

    @property
    def valid(self) -> np.ndarray:
        """(N,) bool: frames with a TCP."""
        return np.array([T is not None for T in self.T_world_tcp], dtype=bool)

    def tcp_positions(self) -> np.ndarray:
        """(N, 3) TCP positions in the world (m), NaN rows where unknown."""
        out = np.full((self.n_frames, 3), np.nan)
        for k, T in enumerate(self.T_world_tcp):
            if T is not None:
                out[k] = T[:3, 3]
        return out

    def contact(self) -> np.ndarray:
        """(N,) bool: frames inside a contact window."""
        c = np.zeros(self.n_frames, dtype=bool)
        for s, e in self.contact_windows:
            c[s:e + 1] = True
        return c

    def frame(self, k: int) -> TongsFrame:
        """Frame ``k`` as a :class:`TongsFrame`."""
        return TongsFrame(k, self.T_world_tcp[k], float(self.opening_width[k]), float(self.d1[k]), float(self.d2[k]),
                          float(self.d3[k]), self.phases[k] if self.phases else "initial", bool(self.contact()[k]),
                          self.tcp_source[k])

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (lists; None for unknown values)."""
        def num(a):
            return [None if not np.isfinite(x) else round(float(x), 6) for x in a]
        return {"fps": self.fps,
                "T_world_tcp": [None if T is None else np.round(T, 6).tolist() for T in self.T_world_tcp],
                "tcp_source": list(self.tcp_source), "opening_width": num(self.opening_width),
                "width_source": list(self.width_source), "d1": num(self.d1), "d2": num(self.d2), "d3": num(self.d3),
                "events": list(self.events), "contact_windows": [list(w) for w in self.contact_windows],
                "grasp_widths": [round(float(w), 6) for w in self.grasp_widths], "phases": list(self.phases),
                "warnings": list(self.warnings)}


def _empty_result(n: int, fps: float, warnings: list[str]) -> TongsResult:
    nan = np.full(n, np.nan)
    return TongsResult(fps, [None] * n, ["none"] * n, nan.copy(), ["none"] * n, nan.copy(), nan.copy(), nan.copy(),
                       np.full((n, 3), np.nan), phases=["initial"] * n, warnings=list(warnings))
