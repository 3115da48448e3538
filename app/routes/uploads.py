"""``POST /api/sessions``: a new session from an upload (a zipped bundle, a ROS 1 ``.bag`` or an ``.mcap``),
and the ASGI middleware that bounds the upload's size before any of it is spooled."""

from __future__ import annotations

import json

from fastapi import APIRouter, Request
from fastapi.exceptions import HTTPException
from fastapi.responses import JSONResponse
from starlette.concurrency import run_in_threadpool

from studio.session import SessionStore, UploadError, UploadLimits, UploadTooLarge, validate_id

UPLOAD_PATH = "/api/sessions"
FORM_FIELDS = ("id", "object_prompt", "color_topic", "depth_topic")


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


def _form_fields(form) -> tuple:
    """(the uploaded file, the form's text fields) of an upload form, or an :class:`UploadError` naming the fix."""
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
    extra["id"] = sid
    return upload, extra


def upload_routes(store: SessionStore, limits: UploadLimits) -> APIRouter:
    router = APIRouter()

    @router.post("/api/sessions", status_code=201)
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
            upload, extra = _form_fields(form)
            info = await run_in_threadpool(
                store.create_from_upload, upload.file, upload.filename or "", extra["id"], limits,
                (extra["object_prompt"] or "").strip() or None, extra["color_topic"], extra["depth_topic"])
        finally:
            await form.close()
        return JSONResponse({"id": info.id, "session": info.to_json()}, status_code=201,
                            headers={"Location": f"/api/sessions/{info.id}"})

    return router
