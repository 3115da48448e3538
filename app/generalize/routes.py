"""``studio serve``'s way into the generalisation view: ``GET /api/dataset/generalize?task=T&frame=F`` reads
the task's sessions (their extractions from the store's last batch, ``<store>/_batch``, when current; else
extracted now), starts the view on its own viser server beside the studio's (one view at a time; asking
again for the same task, frame and demos reuses it) and redirects the browser there. The landing page's
dataset view links it per task. :meth:`GeneralizeViews.close` (called by ``studio serve`` on shutdown)
joins the fitting thread and stops the viser server.
"""

from __future__ import annotations

import threading
from typing import Literal

from fastapi import APIRouter, Request
from fastapi.responses import RedirectResponse

from studio.session import SessionStore


class GeneralizeViews:
    """The one running generalisation view of a session store (started on demand)."""

    def __init__(self, store: SessionStore):
        self.store = store
        self._lock = threading.Lock()
        self._key: tuple | None = None
        self._running: tuple | None = None       # (viser server, GeneralizeView)

    def open(self, task: str | None, frame: str, host: str, bind: str = "127.0.0.1") -> str:
        """The URL (on ``host``) of the view of ``task``'s sessions in ``frame``, served on ``bind`` (started,
        or the running one reused)."""
        from app.generalize.serve import start_generalize, stop_generalize
        from studio.dataset.generalize import GeneralizeSettings
        from studio.dataset.model_plan import load_paths
        from studio.dataset.view import BATCH_DIR

        paths, task, skipped = load_paths(self.store.root, self.store.root / BATCH_DIR, task, frame=frame)
        key = (task, frame, tuple((p.id, p.path.tobytes()) for p in paths))
        with self._lock:
            if self._running is None or key != self._key:
                if self._running is not None:
                    stop_generalize(*self._running)
                self._running = start_generalize(paths, GeneralizeSettings(frame=frame), task, host=bind, port=0,
                                                 notes=[f"left out {s}" for s in skipped])
                self._key = key
            return f"http://{host}:{self._running[0].get_port()}/"

    def close(self) -> None:
        with self._lock:
            if self._running is not None:
                from app.generalize.serve import stop_generalize

                stop_generalize(*self._running)
                self._running = None


def _bind_address(request: Request) -> str:
    """The address the studio's web server listens on (the view listens there too); 127.0.0.1 when it is
    not an address (a test client's name)."""
    import socket

    server = request.scope.get("server") or ("127.0.0.1", 0)
    try:
        socket.inet_pton(socket.AF_INET6 if ":" in str(server[0]) else socket.AF_INET, str(server[0]))
        return str(server[0])
    except OSError:
        return "127.0.0.1"


def generalize_routes(views: GeneralizeViews) -> APIRouter:
    """The route above, served from ``views``."""
    router = APIRouter()

    @router.get("/api/dataset/generalize")
    def generalize_view(request: Request, task: str | None = None,
                        frame: Literal["world", "object"] = "object") -> RedirectResponse:
        host = request.url.hostname or "127.0.0.1"
        return RedirectResponse(views.open(task, frame, host, _bind_address(request)), status_code=303)

    return router
