"""One demonstration's batch job: (import ->) extract -> plan -> simulate, cached by its inputs.

A job writes its results into ``OUT/demos/<id>/`` (``extraction.json``, ``plan.json``, ``verdict.json``,
``row.json``; ``cache/`` holds the pipeline's stage cache, ``bundle/`` an imported recording) and returns
only its small summary row, so the batch's memory does not grow with the dataset. ``row.json`` carries
the key of the job's inputs (:func:`job_key`: bundle content, settings, the session's annotations, code
versions); a rerun whose key matches returns that row without work, so a rerun skips finished demos and
an interrupted batch resumes where it stopped. Every failure a demo can cause is caught into its row
(``ok`` False and a one-line ``error`` naming the fix); one broken demo never stops the others.

Rows are deterministic: the same inputs give the same row on any machine or Ray node (run-specific
figures, seconds and memory, are in ``row["run"]``, which the summary keeps apart).
"""

from __future__ import annotations

import hashlib
import json
import os
import time
import traceback
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Iterator

from studio.dataset.folder import Demo
from studio.errors import BundleError, StudioError

BATCH_VERSION = 1
ROW_FIELDS = ("id", "task", "kind", "ok", "frames", "contact_windows", "plan_valid", "success", "flags",
              "warnings", "error")


def _hash(*parts: Any) -> str:
    h = hashlib.sha256()
    for p in parts:
        h.update(json.dumps(p, sort_keys=True, default=str).encode())
    return h.hexdigest()[:24]


def deep_merge(base: dict, top: dict) -> dict:
    """``base`` with ``top`` merged in recursively (``top`` wins)."""
    out = dict(base)
    for k, v in (top or {}).items():
        out[k] = deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def demo_annotations(demo: Demo) -> dict:
    """The session's annotations (the user's corrections); {} for a plain bundle or recording."""
    if demo.kind != "session":
        return {}
    try:
        ann = json.loads((demo.path / "annotations.json").read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as e:
        raise StudioError(f"{demo.path / 'annotations.json'}: unreadable ({e}); undo the last edit in the studio "
                          "or delete the file to use the detections") from None
    if not isinstance(ann, dict):
        return {}
    from studio.annotations import migrate

    return migrate(ann)     # earlier files read as the store reads them (never rewritten here)


def _file_stats(p: Path) -> list:
    files = [p] if p.is_file() else sorted(x for x in p.rglob("*") if x.is_file())
    return [(str(x.relative_to(p.parent)), x.stat().st_size, int(x.stat().st_mtime)) for x in files[:64]]


def job_key(demo: Demo, settings: dict) -> str:
    """A hash of everything the demo's job depends on (raises StudioError/BundleError for a broken demo)."""
    from studio.io import open_bundle
    from studio.pipeline import RESULT_VERSION, bundle_fingerprint
    from studio.planning.plan import PLAN_VERSION

    if demo.problem:
        raise StudioError(demo.problem)
    if demo.kind == "recording":
        content: Any = _file_stats(demo.path)
    else:
        b = open_bundle(demo.bundle_path)
        try:
            content = bundle_fingerprint(b)
        finally:
            b.close()
    return _hash(BATCH_VERSION, RESULT_VERSION, PLAN_VERSION, demo.kind, content, settings, demo_annotations(demo))


def _row(demo: Demo, **kw: Any) -> dict:
    row = {"id": demo.id, "task": demo.task, "kind": demo.kind, "ok": False, "frames": None, "contact_windows": [],
           "plan_valid": None, "success": None, "flags": [], "warnings": [], "error": None}
    row.update(kw)
    return row


def error_row(demo: Demo, error: str) -> dict:
    """The row of a demo that could not be processed."""
    return _row(demo, flags=["error"], error=error)


def cached_row(demo: Demo, out: Path, key: str) -> dict | None:
    """The finished row of a job with the same inputs, or None."""
    try:
        row = json.loads((out / "demos" / demo.id / "row.json").read_text())
    except (OSError, ValueError):
        return None
    return row if isinstance(row, dict) and row.get("key") == key else None


def _write(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(obj))
    tmp.replace(path)


def _bundle_of(demo: Demo, folder: Path):
    from studio.io import open_bundle

    if demo.kind != "recording":
        return open_bundle(demo.bundle_path)
    from studio.io.recordings import import_recording

    dest = folder / "bundle"
    if not (dest / "meta.json").exists():
        import_recording(demo.path, dest)
    return open_bundle(dest)


@contextmanager
def opened_demo(demo: Demo, settings: dict, folder: Path) -> Iterator[tuple[Any, dict, Any]]:
    """(bundle seen through the session's camera override, annotations, studio Settings) of ``demo``;
    closes the bundle afterwards. ``folder`` receives an imported recording."""
    from studio.session import with_camera
    from studio.settings import parse_settings

    ann = demo_annotations(demo)
    st = parse_settings(deep_merge(settings.get("settings") or {}, ann.get("settings") or {}))
    base = _bundle_of(demo, folder)
    try:
        yield with_camera(base, ann.get("camera")), ann, st
    finally:
        base.close()


def extract_demo(bundle, ann: dict, st, folder: Path):
    """:func:`studio.pipeline.extract` with the session's edits and a stage cache in ``folder/cache``;
    writes ``folder/extraction.json``."""
    from studio.pipeline import StageCache, extract
    from studio.session import json_safe, pipeline_annotations

    ext = extract(bundle, st.perception, pipeline_annotations(ann), cache=StageCache(folder / "cache"),
                  frame_cache=False)
    _write(folder / "extraction.json", json_safe(ext.to_json()))
    return ext


def plan_settings_of(ann: dict, settings: dict):
    """The session's plan settings (robot, base, speed), else the batch's ``settings["plan"]``."""
    from studio.exports import plan_settings_from_annotations
    from studio.planning.plan import PlanSettings

    return plan_settings_from_annotations(ann) if ann else PlanSettings.model_validate(settings.get("plan") or {})


def plan_and_simulate(bundle, ext, ann: dict, settings: dict, task: str | None, folder: Path,
                      row: dict) -> dict:
    """Plan ``ext`` (retargeting, IK, OMPL, timing) and simulate it; write plan.json and verdict.json in
    ``folder``; fill ``row``'s plan_valid, success, flags and warnings. Returns the verdict."""
    from studio.exports import plan_json, simulate_json, user_grasps
    from studio.planning.plan import plan_extraction
    from studio.session import json_safe

    plan = plan_json(plan_extraction(bundle, ext, plan_settings_of(ann, settings), user_grasps(ann)), ext)
    _write(folder / "plan.json", json_safe(plan))
    row["plan_valid"] = bool(plan["validity"]["valid"])
    if not row["plan_valid"]:
        row["flags"].append("plan_invalid")
    row["warnings"] += [f"plan: {w}" for w in plan.get("warnings", [])]
    verdict = json_safe(simulate_json(bundle, ext, plan, task=task))
    _write(folder / "verdict.json", verdict)
    row["success"] = bool(verdict.get("success"))
    if not row["success"]:
        row["flags"].append("sim_failed")
        row["warnings"] += [f"simulation: {r}" for r in verdict.get("reasons", [])]
    if verdict.get("task_assumed"):
        row["warnings"].append(verdict["task_assumed"])
    return verdict


def _process(demo: Demo, settings: dict, folder: Path) -> dict:
    """extract -> plan -> simulate one demo; the row (raises StudioError for bad input)."""
    with opened_demo(demo, settings, folder) as (bundle, ann, st):
        task = demo.task or bundle.meta.task
        ext = extract_demo(bundle, ann, st, folder)
        row = _row(demo, task=task, ok=True, frames=ext.n_frames, contact_windows=ext.contact_windows,
                   warnings=list(ext.warnings))
        if not ext.contact_windows:
            row["flags"].append("no_contact")
            row["warnings"].append("no contact window was found: nothing to plan; draw one on the timeline in the "
                                   "studio (or fix the hand/object box) and run the batch again")
            return row
        plan_and_simulate(bundle, ext, ann, settings, task, folder, row)
        return row


def run_job(demo: Demo, settings: dict, out: str | Path, key: str) -> dict:
    """The demo's row: from ``row.json`` when its key matches, else processed now and written there.

    Never raises for anything the demo causes: bad input becomes ``error``; an unexpected exception too
    (its last traceback line, the full one in ``OUT/demos/<id>/error.txt``). ``row["run"]`` holds this
    run's figures (``seconds``, ``rss_mb`` of the process after the job, ``pid``, Ray ``node``, ``cached``,
    ``finished``: Unix time).
    """
    import psutil

    out = Path(out)
    folder = out / "demos" / demo.id
    saved = cached_row(demo, out, key)
    if saved is not None:
        saved["run"] = {**saved.get("run", {}), "cached": True}
        return saved
    t0 = time.perf_counter()
    try:
        row = _process(demo, settings, folder)
    except BundleError as e:
        row = error_row(demo, "; ".join(e.problems))
    except StudioError as e:
        row = error_row(demo, str(e))
    except Exception as e:  # a bug must not stop the batch: reported in the row, traceback kept on disk
        folder.mkdir(parents=True, exist_ok=True)
        (folder / "error.txt").write_text(traceback.format_exc())
        row = error_row(demo, f"internal error {type(e).__name__}: {e} (traceback in demos/{demo.id}/error.txt); "
                              "please report it")
    row["key"] = key
    _write(folder / "row.json", row)
    _forget_demo()
    row["run"] = {"seconds": round(time.perf_counter() - t0, 3), "pid": os.getpid(), "cached": False,
                  "finished": round(time.time(), 3),
                  "rss_mb": round(psutil.Process().memory_info().rss / 2**20, 1), "node": _ray_node()}
    return row


def _forget_demo() -> None:
    """Drop what the pipeline memoised for the demo just done (:mod:`studio.memo`: grasp proposals, base
    searches, hinge fits, ... kept for the studio's re-plans after an edit). In a batch every demo has
    inputs of its own, so no later demo can hit them, and they made a worker grow by ~7 MB a demo up to the
    memos' caps (docs/dataset.md); the one shared entry, the loaded robot, costs ~50 ms to load again.
    Then glibc is asked to return freed heap pages to the system (``malloc_trim``), so the worker's RSS
    measures what it holds, not what its allocator kept from the last demo's arrays."""
    import ctypes
    import gc

    from studio.memo import clear_all

    clear_all()
    gc.collect()
    try:
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    except (OSError, AttributeError):     # not glibc (macOS, musl): nothing to trim
        pass


def _ray_node() -> str | None:
    """The Ray node id this job runs on (None outside Ray)."""
    try:
        import ray

        return ray.get_runtime_context().get_node_id() if ray.is_initialized() else None
    except Exception:   # Ray missing or not in a worker: not needed for the result
        return None
