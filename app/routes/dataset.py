"""``/api/dataset``: the store's sessions as one dataset, with each session's last ``studio batch`` row."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter
from fastapi.exceptions import HTTPException
from fastapi.responses import FileResponse

from studio.session import SessionStore


def dataset_routes(store: SessionStore) -> APIRouter:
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
