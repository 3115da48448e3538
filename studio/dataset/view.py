"""The dataset view of a session store: every session with its latest batch row, and whether the user
changed it since (then the next ``studio batch`` re-runs it).

A session store is a dataset (:mod:`studio.dataset.folder`); its batch output lives in ``<store>/_batch``
(ignored as a demo: names starting with ``_`` are never session ids). Nothing here runs a batch.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from studio.dataset.batch import ROW_FIELDS, job_key
from studio.dataset.folder import DatasetError, scan_dataset
from studio.errors import StudioError

BATCH_DIR = "_batch"


def batch_command(root: Path) -> str:
    """The command that (re)runs the store's batch."""
    return f"studio batch {root} --out {root / BATCH_DIR} --workers 2"


def dataset_view(root: str | Path) -> dict[str, Any]:
    """``{"rows": [...], "counts", "warnings", "batched": bool, "report": bool, "command"}``; each row has the
    summary fields plus ``batched`` (in the last batch) and ``stale`` (its inputs changed since)."""
    root = Path(root)
    out = root / BATCH_DIR
    summary: dict = {"demos": [], "counts": {}, "warnings": []}
    if (out / "summary.json").exists():
        try:
            summary = json.loads((out / "summary.json").read_text())
        except ValueError:
            pass
    done = {d["id"]: d for d in summary.get("demos", [])}
    try:
        demos = scan_dataset(root).demos
    except DatasetError:
        demos = []
    rows = []
    for demo in demos:
        row = dict(done.get(demo.id) or {k: None for k in ROW_FIELDS})
        row.update(id=demo.id, task=row.get("task") or demo.task, batched=demo.id in done, stale=False)
        row["flags"] = list(row.get("flags") or [])
        row["warnings"] = list(row.get("warnings") or [])
        if row["batched"]:
            try:
                saved = json.loads((out / "demos" / demo.id / "row.json").read_text()).get("key")
            except (OSError, ValueError):
                saved = None
            try:
                row["stale"] = saved is not None and saved != job_key(demo, {})
            except StudioError:
                row["stale"] = False
        rows.append(row)
    return {"rows": rows, "counts": summary.get("counts", {}), "warnings": summary.get("warnings", []),
            "batched": bool(done), "report": (out / "report.html").exists(), "command": batch_command(root)}
