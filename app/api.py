"""The studio's REST API and landing page (FastAPI).

Routes::

    GET    /                                   landing page (static/index.html): sessions, upload, links
    GET    /api/info                           {"version", "viser_port", "current_session", "limits"}
    GET    /api/sessions                       [session info, ...]
    POST   /api/sessions                       multipart upload (field ``file``: a zipped bundle, a ROS 1 .bag or
                                               an .mcap; optional ``id``, ``object_prompt``, ``color_topic``,
                                               ``depth_topic``) -> 201 {"id", "session"}
    GET    /api/sessions/{id}                  session info + annotations + undo/redo labels
    DELETE /api/sessions/{id}                  remove the session (204)
    POST   /api/sessions/{id}/open?tab=T       show this session in tab T of the studio (no tab: in every tab)
    GET    /api/sessions/{id}/annotations      annotations (ETag: "<version>")
    PATCH  /api/sessions/{id}/annotations      merge fields (see SessionStore.patch); optional If-Match: "<version>"
    POST   /api/sessions/{id}/undo             take back the newest edit -> annotations (409: nothing to undo)
    POST   /api/sessions/{id}/redo             apply the newest undone edit again -> annotations (409: none)
    GET    /api/sessions/{id}/history          {"undo": [labels], "redo": [labels]}
    GET    /api/sessions/{id}/extraction       the extraction of the current annotations (JSON; computed now
                                               unless the studio page or an earlier call left it in the cache;
                                               header X-Studio-Cached: 1 / 0)
    POST   /api/sessions/{id}/plan             plan the current extraction and annotations (robot, grasps) ->
                                               the plan JSON as 'studio plan --out' writes it (cached by its
                                               inputs in <id>/cache/export/; X-Studio-Cached, X-Studio-Key)
    POST   /api/sessions/{id}/simulate         simulate that plan in MuJoCo -> the verdict JSON (cached)
    GET    /api/dataset                        the sessions as a dataset: each with its last 'studio batch' row
                                               (flags, contact windows, plan validity, success) and ``stale``
                                               when edited since (studio.dataset.view)
    GET    /api/dataset/report                 the batch's report.html (404 with the command until it ran)
    GET    /api/dataset/generalize?task=T&frame=object|world   the task's generalisation view (303 to it)
    GET    /studio                             the 3D studio: viser's client + static/studio-page.js (keys,
                                               ?session=ID&frame=N); adds ?websocket= for viser's port
    GET    /api/page?tab=T                     {"session", "frame", "playing", "keys": {action: key}} of tab T
    POST   /api/page/keys/{action}?tab=T       do what a key does in tab T (app/ui/keys.py: play, prev, next,
                                               prev10, next10, window-start, window-end, undo, redo)
    POST   /api/page/open                      {"tab": T, "session": id|null, "frame": N|null}: tab T shows it
                                               at that frame (T: the token the tab's page put into its GUI,
                                               app/ui/tabs.py; without one, the only open tab)
    GET    /api/sessions/{id}/export/{format}  download: json | csv | ros | npz | mp4 | html | mcap | rosbag2
                                               | rrd (see studio.exports.FORMATS; file name <id>-plan.json,
                                               ...); ros?gripper=1 adds the gripper's own trajectory,
                                               ros?ros=1 writes ROS 1 field names; 404 lists the formats,
                                               409 when it does not apply (npz without tongs, empty plan)

Safe by default: the server binds 127.0.0.1 (``app.serve``); ids are validated (no path escapes); uploads are
limited in size (413), and zips in unpacked size and entry count; entries with ``..``, absolute paths or
symbolic links are refused (400); a malformed upload is a 4xx with a message and leaves nothing behind
(unpacked into a temp folder, validated with ``open_bundle``, then renamed).

Errors a user can cause (:class:`studio.errors.StudioError`) become a 4xx with ``{"detail": message}``
(:func:`status_of`). Routes that touch files are plain ``def`` (FastAPI runs them in its thread pool). The
routes live in :mod:`app.routes`, one router per concern; :func:`create_app` composes them.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol

from fastapi import FastAPI, Request
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles

import studio
from app.routes.dataset import dataset_routes
from app.routes.page import PageUnavailable, current_session, page_routes
from app.routes.results import result_routes
from app.routes.sessions import session_routes
from app.routes.uploads import UPLOAD_PATH, UploadSizeLimit, upload_routes
from app.ui.keys import UnknownKeyAction
from app.ui.tabs import NoTab, TabNotFound
from studio.errors import BundleError, RecordingError, SettingsError, StudioError
from studio.exports import FORMATS, ExportNotAvailable, UnknownFormat
from studio.pipeline import start_workers
from studio.session import (AnnotationError, InvalidSessionId, NothingToUndo, SessionExists, SessionNotFound,
                            SessionStore, UploadError, UploadLimits, UploadTooLarge, VersionConflict)

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
__all__ = ["create_app", "status_of", "PageUnavailable", "StudioView", "UPLOAD_PATH", "STATIC_DIR"]

# the HTTP status of each kind of user error, most specific first (a StudioError not listed: 400)
_STATUS: tuple[tuple[tuple[type, ...], int], ...] = (
    ((InvalidSessionId,), 400),
    ((SessionNotFound, UnknownFormat, UnknownKeyAction, TabNotFound), 404),
    ((PageUnavailable,), 503),
    ((ExportNotAvailable, SessionExists, NothingToUndo, NoTab), 409),
    ((VersionConflict,), 412),      # only raised for a stale If-Match
    ((UploadTooLarge,), 413),
    ((UploadError,), 400),
    ((AnnotationError, BundleError, RecordingError, SettingsError), 422),
)


class StudioView(Protocol):
    """What the API needs of what drives the pages (:class:`app.ui.tabs.TabPages`, or one
    :class:`app.ui.studio_page.StudioPage`): see :mod:`app.routes.page`."""

    def open_session(self, session_id: str) -> Any: ...


def status_of(e: StudioError) -> int:
    """The HTTP status of a user error (:data:`_STATUS`)."""
    for kinds, code in _STATUS:
        if isinstance(e, kinds):
            return code
    return 400


def _info_routes(app: FastAPI, studio_view, viser_port: int | None, limits: UploadLimits) -> None:
    @app.get("/", include_in_schema=False)
    def index() -> FileResponse:
        return FileResponse(STATIC_DIR / "index.html", media_type="text/html", headers={"Cache-Control": "no-cache"})

    if STATIC_DIR.is_dir():
        app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")

    @app.get("/api/info")
    def info() -> dict[str, Any]:
        return {"version": studio.__version__, "viser_port": viser_port,
                "current_session": current_session(studio_view),
                "limits": {"max_upload_bytes": limits.max_upload_bytes,
                           "max_unpacked_bytes": limits.max_unpacked_bytes, "max_entries": limits.max_entries},
                "export_formats": {f.name: f.description for f in FORMATS.values()}}


def create_app(store: SessionStore, studio_view: StudioView | None = None, viser_port: int | None = None,
               limits: UploadLimits | None = None) -> FastAPI:
    """The FastAPI app serving ``store``. ``studio_view`` (optional) drives the studio's pages (the tabs'
    :class:`app.ui.tabs.TabPages`, or one page); ``limits`` bound uploads (default
    :class:`studio.session.UploadLimits`)."""
    limits = limits or UploadLimits()
    start_workers()     # the pipeline's worker process, warm by the first extraction (studio.pipeline)
    app = FastAPI(title="studio", version=studio.__version__, docs_url="/api/docs", openapi_url="/api/openapi.json")
    app.add_middleware(UploadSizeLimit, limit=limits.max_upload_bytes)

    @app.exception_handler(StudioError)
    def _studio_error(_request: Request, e: StudioError) -> JSONResponse:
        return JSONResponse({"detail": str(e)}, status_code=status_of(e))

    _info_routes(app, studio_view, viser_port, limits)
    app.include_router(session_routes(store))
    app.include_router(upload_routes(store, limits))
    app.include_router(result_routes(store))
    app.include_router(dataset_routes(store))
    app.include_router(page_routes(store, studio_view, viser_port))
    from app.generalize.routes import GeneralizeViews, generalize_routes

    app.state.generalize = GeneralizeViews(store)     # GET /api/dataset/generalize: the 3D generalisation view
    app.include_router(generalize_routes(app.state.generalize))
    return app
