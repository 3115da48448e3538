"""A session's computed results over REST: the extraction, the plan, the simulation and the exports, all
through the session service (:mod:`studio.service.planning`: cached by their inputs, shared with the page
and the CLI)."""

from __future__ import annotations

from fastapi import APIRouter, Response
from fastapi.responses import FileResponse, JSONResponse

from studio.session import SessionStore, validate_id


def _headers(r) -> dict[str, str]:
    return {"X-Studio-Cached": "1" if r.cached else "0", "X-Studio-Key": r.key, "X-Studio-Seconds": f"{r.seconds:.3f}"}


def result_routes(store: SessionStore) -> APIRouter:
    """``/api/sessions/{id}/extraction``, ``/plan``, ``/simulate`` and ``/export/{format}``."""
    router = APIRouter()

    @router.get("/api/sessions/{session_id}/extraction")
    def extraction(session_id: str) -> JSONResponse:
        run = store.extraction(validate_id(session_id))
        return JSONResponse(run.json, headers={"X-Studio-Cached": "1" if run.cached else "0",
                                               "X-Studio-Version": str(run.version),
                                               "X-Studio-Seconds": f"{run.seconds:.3f}"})

    @router.post("/api/sessions/{session_id}/plan")
    def plan(session_id: str) -> Response:
        from studio.exports import plan_json_text
        from studio.service.planning import session_plan

        r = session_plan(store, validate_id(session_id))
        return Response(plan_json_text(r.json), media_type="application/json", headers=_headers(r))

    @router.post("/api/sessions/{session_id}/simulate")
    def simulate(session_id: str) -> JSONResponse:
        from studio.service.planning import session_simulation

        r = session_simulation(store, validate_id(session_id))
        return JSONResponse(r.json, headers=_headers(r))

    @router.get("/api/sessions/{session_id}/export/{fmt}")
    def export(session_id: str, fmt: str, gripper: bool = False, ros: int = 2) -> FileResponse:
        from studio.exports import check_format
        from studio.service.planning import session_export

        f = check_format(fmt)
        store.info(validate_id(session_id))  # 404 for an unknown session before any work
        out = session_export(store, session_id, f.name, include_gripper=gripper, ros=ros)
        return FileResponse(out.path, media_type=out.media_type, filename=out.filename,
                            headers={"X-Studio-Cached": "1" if out.cached else "0", "Cache-Control": "no-cache"})

    return router
