"""What a panel of the studio page may use: the :class:`PageContext` protocol.

Panels are built with a context, never with the page class: the page (:mod:`app.ui.studio_page`) imports
the panels, panels never import the page, and a panel reaches a sibling's state only through what the
context offers (:meth:`PageContext.shown_image`, :meth:`PageContext.grasp_candidates`, the shared frame
and time axis). The import graph of ``app/ui`` has no cycle (``tests/test_ui_imports.py``).

Threads: the attributes are read on any thread; the methods only record a request and queue work on the
page's UI worker, so viser callbacks may call them and return at once.
"""

from __future__ import annotations

import threading
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    import numpy as np
    import viser

    from app.ui.controller import Controller
    from app.ui.worker import LatestWorker


class PageContext(Protocol):
    """The page as its panels see it.

    ``server``: what the panels draw on (``server.gui``, ``server.scene``, ``atomic()``, ``flush()``): a
    browser tab's ``viser.ClientHandle`` (one page per tab) or the whole ``viser.ViserServer``; ``client``:
    that tab's handle, None for a whole-server page (server-wide hooks such as ``on_client_connect`` and
    ``initial_camera`` exist only then);
    ``controller``: edits, the session and the newest result; ``worker``: the UI worker thread (per key
    only the newest job runs); ``frame``: the demonstration frame on the one timeline (index, 0-based);
    ``timings``: measured ms, read by tests and benchmarks; ``stopped``: set when the page closes (panel
    threads end on it).
    """

    server: "viser.ViserServer | viser.ClientHandle"
    client: "viser.ClientHandle | None"
    controller: "Controller"
    worker: "LatestWorker"
    frame: int
    playing: bool
    timings: dict[str, float]
    stopped: threading.Event

    def set_frame(self, frame: int) -> None:
        """Show ``frame`` (clamped) on the one timeline: video, plots, 3D and the robot."""

    def request_render(self) -> None:
        """Redraw the current frame in every panel (newest request only)."""

    def toggle_play(self) -> None:
        """Start or pause playback of the one timeline."""

    def set_speed(self, speed: float) -> None:
        """Playback speed, a factor of the demonstration's fps (1.0 = real time)."""

    def shown_image(self) -> "np.ndarray | None":
        """The video frame as the video panel shows it (RGB, with its overlays), or None."""

    def grasp_candidates(self, key: str | None) -> Any:
        """The grasp candidates per contact window computed for the plan key ``key`` (None: not yet)."""
