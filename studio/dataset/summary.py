"""The batch's summary: ``OUT/summary.json``, ``OUT/summary.csv`` beside it, ``OUT/run.json``.

``summary.json`` is a pure function of the inputs (the same bit for bit on one machine or a Ray cluster)::

    {"version": 1, "demos": [{"id", "task", "kind", "ok", "frames", "contact_windows", "plan_valid",
                               "success", "flags", "warnings", "error"}, ...],      sorted by id
     "tasks": {task: [id, ...]}, "counts": {"demos", "ok", "errors", "success", "no_contact"},
     "warnings": [dataset-level lines, e.g. mixed tasks or an empty folder]}

``run.json`` holds what differs between runs: wall seconds, workers, demos per second, per-demo seconds,
process id and resident memory (MB) of the worker that ran it, and whether it came from the cache.
"""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

from studio.dataset.batch import ROW_FIELDS

SUMMARY_VERSION = 1


def summary_json(rows: list[dict], warnings: list[str]) -> dict[str, Any]:
    """The summary object of ``rows`` (run-specific fields dropped, sorted by id)."""
    demos = [{k: r.get(k) for k in ROW_FIELDS} for r in sorted(rows, key=lambda r: r["id"])]
    tasks: dict[str, list[str]] = {}
    for d in demos:
        tasks.setdefault(d["task"] or "unknown", []).append(d["id"])
    counts = {"demos": len(demos), "ok": sum(bool(d["ok"]) for d in demos),
              "errors": sum(d["error"] is not None for d in demos), "success": sum(d["success"] is True for d in demos),
              "no_contact": sum("no_contact" in d["flags"] for d in demos)}
    return {"version": SUMMARY_VERSION, "demos": demos, "tasks": dict(sorted(tasks.items())), "counts": counts,
            "warnings": list(warnings)}


def summary_csv(summary: dict) -> str:
    """One line per demo; lists joined with ' | ', windows as 's-e'."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(ROW_FIELDS)
    for d in summary["demos"]:
        cells = []
        for k in ROW_FIELDS:
            v = d.get(k)
            if k == "contact_windows":
                v = " ".join(f"{s}-{e}" for s, e in v or [])
            elif isinstance(v, list):
                v = " | ".join(map(str, v))
            cells.append("" if v is None else v)
        w.writerow(cells)
    return buf.getvalue()


def _write_text(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_summary(out: str | Path, rows: list[dict], warnings: list[str], run: dict | None = None) -> dict:
    """Write summary.json, summary.csv (and run.json with ``run``: the run's figures); return the summary."""
    out = Path(out)
    s = summary_json(rows, warnings)
    _write_text(out / "summary.json", json.dumps(s, indent=1) + "\n")
    _write_text(out / "summary.csv", summary_csv(s))
    if run is not None:
        per_demo = {r["id"]: r.get("run", {}) for r in sorted(rows, key=lambda r: r["id"])}
        _write_text(out / "run.json", json.dumps({**run, "demos": per_demo}, indent=1) + "\n")
    return s
