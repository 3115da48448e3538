"""``/api/sessions/{id}`` and its annotations: read, edit (with ``If-Match``), undo / redo, delete."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Header, Response

from studio.session import AnnotationError, SessionStore, validate_id


def if_match_version(value: str | None) -> int | None:
    """The version an ``If-Match`` header names (``"3"``, ``W/"3"``); None for none or ``*``."""
    if value is None or value.strip() == "*":
        return None
    v = value.strip().removeprefix("W/").strip('"')
    try:
        return int(v)
    except ValueError:
        raise AnnotationError(f"If-Match must be a version number such as \"3\" (from the ETag), got {value!r}") from None


def _with_etag(response: Response, ann: dict[str, Any]) -> dict[str, Any]:
    response.headers["ETag"] = f'"{ann.get("version", 0)}"'
    return ann


def session_routes(store: SessionStore) -> APIRouter:
    """The session routes over ``store`` (the list, one session, its annotations and history)."""
    router = APIRouter()

    @router.get("/api/sessions")
    def list_sessions() -> list[dict[str, Any]]:
        return [s.to_json() for s in store.list()]

    @router.get("/api/sessions/{session_id}")
    def get_session(session_id: str) -> dict[str, Any]:
        return store.get(validate_id(session_id))

    @router.delete("/api/sessions/{session_id}", status_code=204)
    def delete_session(session_id: str) -> Response:
        store.delete(validate_id(session_id))
        return Response(status_code=204)

    @router.get("/api/sessions/{session_id}/annotations")
    def get_annotations(session_id: str, response: Response) -> dict[str, Any]:
        return _with_etag(response, store.annotations(validate_id(session_id)))

    @router.patch("/api/sessions/{session_id}/annotations")
    def patch_annotations(session_id: str, response: Response, fields: Any = Body(...),
                          if_match: str | None = Header(default=None)) -> dict[str, Any]:
        ann = store.patch(validate_id(session_id), fields, base_version=if_match_version(if_match), label="REST edit")
        return _with_etag(response, ann)

    @router.post("/api/sessions/{session_id}/undo")
    def undo(session_id: str, response: Response) -> dict[str, Any]:
        return _with_etag(response, store.undo(validate_id(session_id)))

    @router.post("/api/sessions/{session_id}/redo")
    def redo(session_id: str, response: Response) -> dict[str, Any]:
        return _with_etag(response, store.redo(validate_id(session_id)))

    @router.get("/api/sessions/{session_id}/history")
    def history(session_id: str) -> dict[str, Any]:
        return store.history(validate_id(session_id))

    return router
