"""The studio's REST API and landing page (FastAPI).

Routes::

    GET    /                                   landing page (static/index.html): sessions, links into the studio
    GET    /api/info                           {"version", "viser_port", "current_session"}
    GET    /api/sessions                       [session info, ...]
    GET    /api/sessions/{id}                  session info + annotations
    DELETE /api/sessions/{id}                  remove the session (204)
    POST   /api/sessions/{id}/open             show this session in the viser studio
    GET    /api/sessions/{id}/annotations      annotations (ETag: "<version>")
    PATCH  /api/sessions/{id}/annotations      merge fields (see SessionStore.patch); optional If-Match: "<version>"

Errors a user can cause (:class:`studio.errors.StudioError`) become a 4xx with ``{"detail": message}``.
Routes are plain ``def`` so FastAPI runs the (file-touching) store calls in its thread pool.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from fastapi import Body, FastAPI, Header, Request, Response
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

import studio
from studio.errors import BundleError, StudioError
from studio.session import (AnnotationError, InvalidSessionId, SessionExists, SessionNotFound, SessionStore,
                            VersionConflict, validate_id)

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"


class StudioView(Protocol):
    """What the API needs from the viser page (``app.ui.studio_page.StudioPage``)."""

    session_id: str | None

    def open_session(self, session_id: str) -> None: ...


def _status(e: StudioError) -> int:
    if isinstance(e, InvalidSessionId):
        return 400
    if isinstance(e, SessionNotFound):
        return 404
    if isinstance(e, SessionExists):
        return 409
    if isinstance(e, VersionConflict):  # only raised for a stale If-Match
        return 412
    if isinstance(e, (AnnotationError, BundleError)):
        return 422
    return 400


def _if_match_version(value: str | None) -> int | None:
    if value is None or value.strip() == "*":
        return None
    v = value.strip().removeprefix("W/").strip('"')
    try:
        return int(v)
    except ValueError:
        raise AnnotationError(f"If-Match must be a version number such as \"3\" (from the ETag), got {value!r}") from None


def create_app(store: SessionStore, studio_view: StudioView | None = None, viser_port: int | None = None) -> FastAPI:
    """The FastAPI app serving ``store``. ``studio_view`` (optional) is told which session to show."""
    app = FastAPI(title="studio", version=studio.__version__, docs_url="/api/docs", openapi_url="/api/openapi.json")

    @app.exception_handler(StudioError)
    def _studio_error(_request: Request, e: StudioError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=_status(e))

    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/api/info")
    def info() -> dict[str, Any]:
        return {"version": studio.__version__, "viser_port": viser_port,
                "current_session": studio_view.session_id if studio_view is not None else None}

    @app.get("/api/sessions")
    def list_sessions() -> list[dict[str, Any]]:
        return [s.to_json() for s in store.list()]

    @app.get("/api/sessions/{session_id}")
    def get_session(session_id: str) -> dict[str, Any]:
        return store.get(validate_id(session_id))

    @app.delete("/api/sessions/{session_id}", status_code=204)
    def delete_session(session_id: str) -> Response:
        store.delete(validate_id(session_id))
        return Response(status_code=204)

    @app.post("/api/sessions/{session_id}/open")
    def open_session(session_id: str) -> dict[str, Any]:
        store.info(validate_id(session_id))  # 404 before touching the page
        if studio_view is not None:
            studio_view.open_session(session_id)
        return {"session": session_id, "viser_port": viser_port}

    @app.get("/api/sessions/{session_id}/annotations")
    def get_annotations(session_id: str, response: Response) -> dict[str, Any]:
        ann = store.annotations(validate_id(session_id))
        response.headers["ETag"] = f'"{ann.get("version", 0)}"'
        return ann

    @app.patch("/api/sessions/{session_id}/annotations")
    def patch_annotations(session_id: str, response: Response, fields: Any = Body(...),
                          if_match: str | None = Header(default=None)) -> dict[str, Any]:
        ann = store.patch(validate_id(session_id), fields, base_version=_if_match_version(if_match))
        response.headers["ETag"] = f'"{ann["version"]}"'
        return ann

    return app
