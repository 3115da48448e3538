"""The studio page's routes: ``/studio`` (viser's client with the page's script, :mod:`app.ui.client_page`)
and ``/api/page/...``, which the script calls for its own tab (keys, ``?session=ID&frame=N``).

``view`` is what drives pages: an :class:`app.ui.tabs.TabPages` (``studio serve``: one page per browser tab;
a route names its tab with ``?tab=TOKEN`` or ``{"tab": TOKEN}``, the token the tab's page put into its own
GUI), or one :class:`app.ui.studio_page.StudioPage` shared by every browser (tests, embedding), or None
(an API-only app: the routes answer 503).
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Request, Response

from studio.errors import StudioError
from studio.session import AnnotationError, SessionStore, validate_id


class PageUnavailable(StudioError):
    """This server has no studio page to drive (an API-only app)."""


def page_of(view, tab: str | None):
    """The page a request is for: the tab's (``view`` a :class:`app.ui.tabs.TabPages`), or the one page."""
    if view is not None and hasattr(view, "page_for"):
        return view.page_for(tab)
    if view is None or not hasattr(view, "press"):
        raise PageUnavailable("this server runs without the 3D studio page; start it with 'studio serve'")
    return view


def current_session(view) -> str | None:
    """The session ``/api/info`` reports: the newest tab's, or the one page's (None without a page)."""
    if view is None:
        return None
    if hasattr(view, "current_session"):
        return view.current_session
    return getattr(view, "session_id", None)


def frame_arg(value) -> int | None:
    """A ``frame`` parameter as a frame index (None: not given), or an :class:`AnnotationError` with an example."""
    if value is None or value == "":
        return None
    try:
        if isinstance(value, bool):
            raise ValueError
        f = int(str(value).strip())
    except ValueError:
        raise AnnotationError(f"frame must be a whole number of frames from 0, e.g. ?frame=40; got {value!r}") from None
    if f < 0:
        raise AnnotationError(f"frame must be 0 or more, e.g. ?frame=40; got {f}")
    return f


def _state(p) -> dict[str, Any]:
    return {"session": p.session_id, "frame": int(p.frame), "playing": bool(p.playing)}


def page_routes(store: SessionStore, view, viser_port: int | None) -> APIRouter:
    """``/studio``, ``/api/sessions/{id}/open`` and ``/api/page/...`` for ``view`` (see the module doc)."""
    from fastapi.responses import HTMLResponse, RedirectResponse

    from app.ui.client_page import studio_client_html, websocket_url
    from app.ui.keys import ACTIONS

    router = APIRouter()

    @router.get("/studio", include_in_schema=False)
    def studio_page(request: Request) -> Response:
        if "websocket" not in request.query_params:
            if viser_port is None:
                raise PageUnavailable("this server runs without the 3D studio page; start it with 'studio serve'")
            params = dict(request.query_params)
            params["websocket"] = websocket_url(request.url.hostname or "127.0.0.1", viser_port)
            return RedirectResponse(request.url.include_query_params(**params), status_code=307)
        return HTMLResponse(studio_client_html(), headers={"Cache-Control": "no-cache"})

    @router.post("/api/sessions/{session_id}/open")
    def open_session(session_id: str, tab: str | None = None) -> dict[str, Any]:
        """Show the session in the tab ``tab`` (without one: in every open tab)."""
        store.info(validate_id(session_id))  # 404 before touching a page
        tabs = 0
        if view is not None and hasattr(view, "page_for"):
            tabs = view.open_session(session_id, tab)
        elif view is not None:
            view.open_session(session_id)
            tabs = 1
        return {"session": session_id, "viser_port": viser_port, "tabs": tabs}

    @router.get("/api/page")
    def page_state(tab: str | None = None) -> dict[str, Any]:
        return {**_state(page_of(view, tab)), "keys": ACTIONS}

    @router.post("/api/page/keys/{action}")
    def page_key(action: str, tab: str | None = None) -> dict[str, Any]:
        p = page_of(view, tab)
        p.press(action)
        return {"action": action, **_state(p)}

    @router.post("/api/page/open")
    def page_open(body: dict[str, Any] = Body(...)) -> dict[str, Any]:
        body = body if isinstance(body, dict) else {}
        p = page_of(view, body.get("tab"))
        sid = body.get("session")
        try:
            if sid is not None:
                store.info(validate_id(str(sid)))   # 404 naming the session before touching the page
            frame = frame_arg(body.get("frame"))
        except StudioError:
            p.open_at(None, None)   # a tab waiting for its link shows its first session meanwhile
            raise
        p.open_at(sid, frame)
        return {"session": sid or p.session_id, "frame": frame}

    return router
