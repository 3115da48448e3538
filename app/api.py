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
    POST   /api/sessions/{id}/open             show this session in the viser studio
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
    GET    /api/page                           {"session", "frame", "playing", "keys": {action: key}}
    POST   /api/page/keys/{action}             do what a key does (app/ui/keys.py: play, prev, next, prev10,
                                               next10, window-start, window-end, undo, redo)
    POST   /api/page/open                      {"session": id|null, "frame": N|null}: show it at that frame
    GET    /api/sessions/{id}/export/{format}  download: json | csv | ros | npz | mp4 | html | mcap | rosbag2
                                               | rrd (see studio.exports.FORMATS; file name <id>-plan.json,
                                               ...); ros?gripper=1 adds the gripper's own trajectory,
                                               ros?ros=1 writes ROS 1 field names; 404 lists the formats,
                                               409 when it does not apply (npz without tongs, empty plan)

Safe by default: the server binds 127.0.0.1 (``app.serve``); ids are validated (no path escapes); uploads are
limited in size (413), and zips in unpacked size and entry count; entries with ``..``, absolute paths or
symbolic links are refused (400); a malformed upload is a 4xx with a message and leaves nothing behind
(unpacked into a temp folder, validated with ``open_bundle``, then renamed).

Errors a user can cause (:class:`studio.errors.StudioError`) become a 4xx with ``{"detail": message}``.
Routes that touch files are plain ``def`` (FastAPI runs them in its thread pool).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Protocol

from fastapi import APIRouter, Body, FastAPI, Header, Request, Response
from fastapi.exceptions import HTTPException
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.concurrency import run_in_threadpool

import studio
from app.ui.keys import UnknownKeyAction
from studio.errors import BundleError, RecordingError, SettingsError, StudioError
from studio.exports import FORMATS, ExportNotAvailable, UnknownFormat
from studio.pipeline import start_workers
from studio.session import (AnnotationError, InvalidSessionId, NothingToUndo, SessionExists, SessionNotFound,
                            SessionStore, UploadError, UploadLimits, UploadTooLarge, VersionConflict, validate_id)

STATIC_DIR = Path(__file__).resolve().parents[1] / "static"
UPLOAD_PATH = "/api/sessions"
FORM_FIELDS = ("id", "object_prompt", "color_topic", "depth_topic")


class StudioView(Protocol):
    """What the API needs from the viser page (``app.ui.studio_page.StudioPage``)."""

    session_id: str | None

    def open_session(self, session_id: str) -> None: ...


def _status(e: StudioError) -> int:
    if isinstance(e, InvalidSessionId):
        return 400
    if isinstance(e, (SessionNotFound, UnknownFormat, UnknownKeyAction)):
        return 404
    if isinstance(e, PageUnavailable):
        return 503
    if isinstance(e, ExportNotAvailable):
        return 409
    if isinstance(e, (SessionExists, NothingToUndo)):
        return 409
    if isinstance(e, VersionConflict):  # only raised for a stale If-Match
        return 412
    if isinstance(e, UploadTooLarge):
        return 413
    if isinstance(e, UploadError):
        return 400
    if isinstance(e, (AnnotationError, BundleError, RecordingError, SettingsError)):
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


class _BodyTooLarge(Exception):
    pass


class UploadSizeLimit:
    """ASGI middleware: a ``POST /api/sessions`` body larger than ``limit`` bytes is refused with 413, at once
    when ``Content-Length`` says so, else as soon as that many bytes have arrived (nothing is spooled past it)."""

    def __init__(self, app, limit: int):
        self.app = app
        self.limit = int(limit)

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or scope["method"] != "POST" or scope["path"].rstrip("/") != UPLOAD_PATH:
            return await self.app(scope, receive, send)
        headers = dict(scope.get("headers") or [])
        try:
            declared = int(headers.get(b"content-length", b"-1"))
        except ValueError:
            declared = -1
        if declared > self.limit:
            return await self._refuse(send)
        received = 0

        async def limited_receive():
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.limit:
                    raise _BodyTooLarge()
            return message

        scope.setdefault("state", {})["upload_limit"] = self.limit
        await self.app(scope, limited_receive, send)

    async def _refuse(self, send) -> None:
        body = json.dumps({"detail": f"the upload is larger than the limit of {self.limit} bytes; "
                                     "upload a shorter demonstration or raise the limit"}).encode()
        await send({"type": "http.response.start", "status": 413,
                    "headers": [(b"content-type", b"application/json"), (b"content-length", str(len(body)).encode()),
                                (b"connection", b"close")]})
        await send({"type": "http.response.body", "body": body})


def create_app(store: SessionStore, studio_view: StudioView | None = None, viser_port: int | None = None,
               limits: UploadLimits | None = None) -> FastAPI:
    """The FastAPI app serving ``store``. ``studio_view`` (optional) is told which session to show;
    ``limits`` bound uploads (default :class:`studio.session.UploadLimits`)."""
    limits = limits or UploadLimits()
    start_workers()     # the pipeline's worker process, warm by the first extraction (studio.pipeline)
    app = FastAPI(title="studio", version=studio.__version__, docs_url="/api/docs", openapi_url="/api/openapi.json")
    app.add_middleware(UploadSizeLimit, limit=limits.max_upload_bytes)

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
                "current_session": studio_view.session_id if studio_view is not None else None,
                "limits": {"max_upload_bytes": limits.max_upload_bytes,
                           "max_unpacked_bytes": limits.max_unpacked_bytes, "max_entries": limits.max_entries},
                "export_formats": {f.name: f.description for f in FORMATS.values()}}

    @app.get("/api/sessions")
    def list_sessions() -> list[dict[str, Any]]:
        return [s.to_json() for s in store.list()]

    @app.post("/api/sessions", status_code=201)
    async def upload_session(request: Request) -> JSONResponse:
        ctype = request.headers.get("content-type", "")
        if not ctype.startswith("multipart/form-data"):
            raise UploadError("send the demonstration as multipart/form-data with a 'file' field (a zipped bundle, "
                              "a .bag or a .mcap)")
        try:
            form = await request.form(max_files=1, max_fields=len(FORM_FIELDS), max_part_size=64 * 1024)
        except _BodyTooLarge:
            raise UploadTooLarge(f"the upload is larger than the limit of {limits.max_upload_bytes} bytes; upload a "
                                 "shorter demonstration or raise the limit") from None
        except HTTPException as e:
            raise UploadError(f"malformed multipart upload: {e.detail}") from None
        try:
            upload = form.get("file")
            if upload is None or isinstance(upload, str) or not hasattr(upload, "file"):
                raise UploadError("the upload has no 'file' field; send the zipped bundle, .bag or .mcap as 'file'")
            extra = {k: form.get(k) for k in FORM_FIELDS}
            for k, v in extra.items():
                if v is not None and not isinstance(v, str):
                    raise UploadError(f"form field {k!r} must be text")
            sid = (extra["id"] or "").strip() or None
            if sid is not None:
                validate_id(sid)
            info = await run_in_threadpool(
                store.create_from_upload, upload.file, upload.filename or "", sid, limits,
                (extra["object_prompt"] or "").strip() or None, extra["color_topic"], extra["depth_topic"])
        finally:
            await form.close()
        return JSONResponse({"id": info.id, "session": info.to_json()}, status_code=201,
                            headers={"Location": f"/api/sessions/{info.id}"})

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
        ann = store.patch(validate_id(session_id), fields, base_version=_if_match_version(if_match), label="REST edit")
        response.headers["ETag"] = f'"{ann["version"]}"'
        return ann

    @app.post("/api/sessions/{session_id}/undo")
    def undo(session_id: str, response: Response) -> dict[str, Any]:
        ann = store.undo(validate_id(session_id))
        response.headers["ETag"] = f'"{ann["version"]}"'
        return ann

    @app.post("/api/sessions/{session_id}/redo")
    def redo(session_id: str, response: Response) -> dict[str, Any]:
        ann = store.redo(validate_id(session_id))
        response.headers["ETag"] = f'"{ann["version"]}"'
        return ann

    @app.get("/api/sessions/{session_id}/history")
    def history(session_id: str) -> dict[str, Any]:
        return store.history(validate_id(session_id))

    @app.get("/api/sessions/{session_id}/extraction")
    def extraction(session_id: str) -> JSONResponse:
        run = store.extraction(validate_id(session_id))
        return JSONResponse(run.json, headers={"X-Studio-Cached": "1" if run.cached else "0",
                                               "X-Studio-Version": str(run.version),
                                               "X-Studio-Seconds": f"{run.seconds:.3f}"})

    def _headers(r) -> dict[str, str]:
        return {"X-Studio-Cached": "1" if r.cached else "0", "X-Studio-Key": r.key,
                "X-Studio-Seconds": f"{r.seconds:.3f}"}

    @app.post("/api/sessions/{session_id}/plan")
    def plan(session_id: str) -> Response:
        from studio.exports import plan_json_text, session_plan

        r = session_plan(store, validate_id(session_id))
        return Response(plan_json_text(r.json), media_type="application/json", headers=_headers(r))

    @app.post("/api/sessions/{session_id}/simulate")
    def simulate(session_id: str) -> JSONResponse:
        from studio.exports import session_simulation

        r = session_simulation(store, validate_id(session_id))
        return JSONResponse(r.json, headers=_headers(r))

    @app.get("/api/sessions/{session_id}/export/{fmt}")
    def export(session_id: str, fmt: str, gripper: bool = False, ros: int = 2) -> FileResponse:
        from studio.exports import check_format, session_export

        f = check_format(fmt)
        store.info(validate_id(session_id))  # 404 for an unknown session before any work
        out = session_export(store, session_id, f.name, include_gripper=gripper, ros=ros)
        return FileResponse(out.path, media_type=out.media_type, filename=out.filename,
                            headers={"X-Studio-Cached": "1" if out.cached else "0", "Cache-Control": "no-cache"})

    app.include_router(_dataset_routes(store))
    app.include_router(page_routes(store, studio_view, viser_port))
    from app.generalize.routes import GeneralizeViews, generalize_routes

    app.state.generalize = GeneralizeViews(store)     # GET /api/dataset/generalize: the 3D generalisation view
    app.include_router(generalize_routes(app.state.generalize))
    return app


class PageUnavailable(StudioError):
    """This server has no studio page to drive (an API-only app)."""


def _page(view):
    if view is None or not hasattr(view, "press"):
        raise PageUnavailable("this server runs without the 3D studio page; start it with 'studio serve'")
    return view


def _frame_arg(value) -> int | None:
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


def page_routes(store: SessionStore, view, viser_port: int | None) -> APIRouter:
    """The studio page's routes: ``/studio`` (viser's client with the page's script, app/ui/client_page.py)
    and ``/api/page/...`` that the script calls (keys, ``?session=ID&frame=N``)."""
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

    @router.get("/api/page")
    def page_state() -> dict[str, Any]:
        p = _page(view)
        return {"session": p.session_id, "frame": int(p.frame), "playing": bool(p.playing), "keys": ACTIONS}

    @router.post("/api/page/keys/{action}")
    def page_key(action: str) -> dict[str, Any]:
        p = _page(view)
        p.press(action)
        return {"action": action, "session": p.session_id, "frame": int(p.frame), "playing": bool(p.playing)}

    @router.post("/api/page/open")
    def page_open(body: dict[str, Any] = Body(...)) -> dict[str, Any]:
        p = _page(view)
        sid = body.get("session") if isinstance(body, dict) else None
        if sid is not None:
            store.info(validate_id(str(sid)))   # 404 naming the session before touching the page
        frame = _frame_arg(body.get("frame") if isinstance(body, dict) else None)
        p.open_at(sid, frame)
        return {"session": sid or p.session_id, "frame": frame}

    return router


def _dataset_routes(store: SessionStore) -> APIRouter:
    """``/api/dataset``: the store's sessions as one dataset, with each session's last ``studio batch`` row."""
    router = APIRouter()

    @router.get("/api/dataset")
    def dataset() -> dict[str, Any]:
        from studio.dataset.view import dataset_view

        return dataset_view(store.root)

    @router.get("/api/dataset/report")
    def dataset_report() -> FileResponse:
        from studio.dataset.view import BATCH_DIR, batch_command

        path = store.root / BATCH_DIR / "report.html"
        if not path.is_file():
            raise HTTPException(404, detail=f"no batch report yet; run '{batch_command(store.root)}'")
        return FileResponse(path, media_type="text/html", headers={"Cache-Control": "no-cache"})

    return router
