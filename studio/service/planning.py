"""The one planning and export service of a session: REST (``app/routes/results.py``), the page
(``app.ui.plan_panel.PlanStages``) and the CLI (``studio plan`` / ``simulate``) plan here, and simulate
through :func:`studio.service.simulation.simulate_for`.

- :func:`plan_request` reads what a plan depends on from a session's annotations (one reader:
  :class:`studio.annotations.Annotations`), :func:`plan_for` plans an extraction for it (the one call of
  :func:`studio.planning.plan.plan_extraction`). The page keeps its own in-memory cache and a shorter search
  ``timeout_s`` (an override of the request); REST and the CLI use the defaults of ``studio plan``.
- Session-level results, cached: the plan, the simulation and every export format of a session are kept in
  ``<session>/cache/export/`` keyed by a hash of exactly their inputs (the extraction's key, the robot, the
  user's grasps, the plan settings, the code versions), so the REST API, the CLI and the UI reuse one
  another's work and an edit that changes nothing costs nothing (:func:`session_plan`,
  :func:`session_simulation`, :func:`session_export`).
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from studio.errors import StudioError
from studio.exports.annotations import plan_settings_from_annotations, user_grasps
from studio.exports.files import _video_to, _write_atomic
from studio.exports.formats import EXPORT_VERSION, ExportNotAvailable, check_format, export_filename
from studio.exports.plan_files import plan_json, plan_json_text, require_motion
from studio.exports.write import write_export
from studio.hashing import cache_key
from studio.service.simulation import simulate_for

CACHE_SUBDIR = "export"
CACHE_KEEP = 6  # newest files kept per kind in a session's export cache


_session_locks: dict[tuple[str, str], threading.Lock] = {}
_session_locks_guard = threading.Lock()


def _session_lock(store, session_id: str) -> threading.Lock:
    with _session_locks_guard:
        return _session_locks.setdefault((str(store.root), session_id), threading.Lock())


def _hash(*parts: Any) -> str:
    """An export cache key: :func:`studio.hashing.cache_key` (24 hex characters, as before)."""
    return cache_key(*parts, length=24)


# -- the plan of a session's annotations: the one path REST, the page and the CLI plan through ------------
@dataclass(frozen=True)
class PlanRequest:
    """What a plan depends on besides the bundle and its extraction: the :class:`studio.planning.plan.PlanSettings`
    (robot, robot base ``base_xy_yaw`` [x m, y m, yaw deg], ``speed``, search limits) and the user's grasp
    per contact window (``{"<window index>": 4x4 T_world_grasp}``, world, m; None = the proposals)."""

    settings: Any  # studio.planning.plan.PlanSettings
    user_grasps: dict[str, list] | None


def plan_request(annotations: dict | None, **overrides: Any) -> PlanRequest:
    """The plan request of a session's annotations (:func:`plan_settings_from_annotations`,
    :func:`user_grasps`); ``overrides``: settings fields the caller sets itself (the page's shorter
    ``timeout_s``). Bad values raise :class:`studio.exports.ExportError` naming the fix."""
    from studio.planning.plan import PlanSettings

    ann = annotations or {}
    st = plan_settings_from_annotations(ann)
    if overrides:
        st = PlanSettings.model_validate({**st.model_dump(), **overrides})
    return PlanRequest(st, user_grasps(ann))


def plan_for(bundle, extraction, request: PlanRequest):
    """The :class:`studio.planning.plan.Plan` of ``extraction`` (of ``bundle``, camera override applied) for
    ``request``: the one call of :func:`studio.planning.plan.plan_extraction` for sessions (REST through
    :func:`session_plan`, the page through ``app.ui.plan_panel.PlanStages``)."""
    from studio.planning.plan import plan_extraction

    return plan_extraction(bundle, extraction, request.settings, request.user_grasps)


@dataclass
class SessionInputs:
    """What a session's plan depends on, and the key of it."""

    annotations: dict
    extraction_key: str
    plan_settings: Any  # studio.planning.plan.PlanSettings
    user_grasps: dict | None
    plan_key: str


def session_inputs(store, session_id: str, plan_settings=None) -> SessionInputs:
    """The session's current plan inputs and their key (opens the bundle lazily: no frames decoded)."""
    from studio.planning.plan import PLAN_VERSION
    from studio.service.ids import with_camera

    ann = store.annotations(session_id)
    st = plan_settings or plan_settings_from_annotations(ann)
    request = PlanRequest(st, user_grasps(ann))
    bundle = with_camera(store.open_bundle(session_id), ann.get("camera"))
    try:
        ekey = store.extraction_key(bundle, store.settings(session_id, ann), ann)
    finally:
        bundle.close()
    grasps = request.user_grasps
    key = _hash("plan", EXPORT_VERSION, PLAN_VERSION, ekey, st.model_dump(), grasps)
    return SessionInputs(ann, ekey, st, grasps, key)


def _cache_dir(store, session_id: str) -> Path:
    d = store.cache_dir(session_id) / CACHE_SUBDIR
    d.mkdir(parents=True, exist_ok=True)
    return d


def _prune(folder: Path, prefix: str, keep: int = CACHE_KEEP) -> None:
    files = sorted((p for p in folder.glob(f"{prefix}-*") if p.is_file()), key=lambda p: p.stat().st_mtime,
                   reverse=True)
    for p in files[keep:]:
        with contextlib.suppress(OSError):
            p.unlink()


@dataclass
class CachedResult:
    """A session result: its JSON, the inputs' key, whether it came from the cache, and compute seconds."""

    json: dict
    key: str
    cached: bool
    seconds: float
    path: Path | None = None


class _Work:
    """The session's bundle and extraction, opened / computed on first use and closed at the end."""

    def __init__(self, store, session_id: str, inputs: SessionInputs):
        self.store, self.sid, self.inputs = store, session_id, inputs
        self._bundle = None
        self._extraction = None

    @property
    def bundle(self):
        from studio.service.ids import with_camera

        if self._bundle is None:
            self._base = self.store.open_bundle(self.sid)
            self._bundle = with_camera(self._base, self.inputs.annotations.get("camera"))
        return self._bundle

    @property
    def extraction(self):
        if self._extraction is None:
            _ = self.bundle
            self._extraction = self.store.extract(self.sid, bundle=self._base, ann=self.inputs.annotations,
                                                  preload=False).extraction
        return self._extraction

    def close(self) -> None:
        if self._bundle is not None:
            self._base.close()


def _read_json(path: Path) -> dict | None:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


@contextlib.contextmanager
def _state_errors():
    """A plain :class:`StudioError` from planning or simulating a session (no table plane, the object never
    seen alone, ...) is about the session's state: re-raised as :class:`ExportNotAvailable` (HTTP 409)."""
    try:
        yield
    except StudioError as e:
        if type(e) is StudioError:
            raise ExportNotAvailable(str(e)) from None
        raise



def _plan_locked(work: _Work, folder: Path) -> CachedResult:
    key = work.inputs.plan_key
    path = folder / f"plan-{key}.json"
    saved = _read_json(path)
    if saved is not None:
        return CachedResult(saved, key, True, 0.0, path)
    t0 = time.perf_counter()
    with _state_errors():
        plan = plan_for(work.bundle, work.extraction, PlanRequest(work.inputs.plan_settings, work.inputs.user_grasps))
    out = plan_json(plan, work.extraction)
    _write_atomic(path, plan_json_text(out))
    _prune(folder, "plan")
    return CachedResult(out, key, False, time.perf_counter() - t0, path)


def session_plan(store, session_id: str, plan_settings=None) -> CachedResult:
    """The plan of the session's current extraction and annotations (robot, robot base, speed and the
    user's grasps: :func:`plan_settings_from_annotations`, :func:`user_grasps`): from ``cache/export/plan-<key>.json``
    when its inputs' key matches, else computed now (the extraction's stages come from the pipeline cache)."""
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            return _plan_locked(work, _cache_dir(store, session_id))
    finally:
        work.close()


def _sim_key(plan_key: str, task: str | None) -> str:
    return _hash("simulate", EXPORT_VERSION, plan_key, task)


def session_simulation(store, session_id: str, video: bool = False, plan_settings=None) -> CachedResult:
    """The MuJoCo verdict of the session's plan (:func:`studio.service.simulation.simulate_for`, on the
    estimated object), cached as
    ``cache/export/simulate-<key>.json``; with ``video`` also ``simulate-<key>.mp4`` (``result.path``)."""
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            folder = _cache_dir(store, session_id)
            plan = _plan_locked(work, folder)
            key = _sim_key(plan.key, None)
            jpath, vpath = folder / f"simulate-{key}.json", folder / f"simulate-{key}.mp4"
            saved = _read_json(jpath)
            if saved is not None and (not video or vpath.is_file()):
                return CachedResult(saved, key, True, 0.0, vpath if video else None)
            require_motion(plan.json)   # an empty plan is a clear 409, not a simulator error
            t0 = time.perf_counter()
            with _state_errors():
                if video:
                    verdict = _video_to(vpath, lambda p: simulate_for(work.bundle, work.extraction, plan.json,
                                                                      video=p))
                    verdict["video"] = vpath.name
                else:
                    verdict = simulate_for(work.bundle, work.extraction, plan.json)
            from studio.service.ids import json_safe

            verdict = json_safe(verdict)
            _write_atomic(jpath, json.dumps(verdict))
            _prune(folder, "simulate", 2 * CACHE_KEEP)
            return CachedResult(verdict, key, False, time.perf_counter() - t0, vpath if video else None)
    finally:
        work.close()


@dataclass
class ExportFile:
    """A written export: the file, the download name, its media type, and whether it came from the cache."""

    path: Path
    filename: str
    media_type: str
    cached: bool


def session_export(store, session_id: str, fmt: str, plan_settings=None, include_gripper: bool = False,
                   ros: int = 2) -> ExportFile:
    """Export ``fmt`` (:data:`FORMATS`) of the session's current state into ``cache/export/`` (reused while
    its inputs do not change) and return where it is; the download name is ``<session>-<suffix>``.
    ``include_gripper``: the ``ros`` export adds the gripper's own trajectory; ``ros``: its ROS version (2, 1).
    ``rosbag2`` is served as a zip of the bag folder."""
    f = check_format(fmt)
    name = export_filename(session_id, f.name)
    if f.name == "mp4":
        r = session_simulation(store, session_id, video=True, plan_settings=plan_settings)
        return ExportFile(r.path, name, f.media_type, r.cached)
    inputs = session_inputs(store, session_id, plan_settings)
    work = _Work(store, session_id, inputs)
    try:
        with _session_lock(store, session_id):
            folder = _cache_dir(store, session_id)
            if f.name == "npz":
                settings = store.settings(session_id, inputs.annotations)
                key = _hash("npz", EXPORT_VERSION, inputs.extraction_key, settings.perception.tongs.smoothing_window)
                path = folder / f"npz-{key}.npz"
                if path.is_file():
                    return ExportFile(path, name, f.media_type, True)
                run = store.extraction(session_id)   # JSON is enough (cached after the first extraction)
                write_export("npz", path, extraction=run.json,
                             smoothing_window=settings.perception.tongs.smoothing_window)
                _prune(folder, "npz")
                return ExportFile(path, name, f.media_type, False)
            plan = _plan_locked(work, folder)
            if f.name == "json":   # the plan as it is, valid or not (its validity report says why)
                return ExportFile(plan.path, name, f.media_type, plan.cached)
            require_motion(plan.json)
            grip = include_gripper and f.name == "ros"
            version = ros if f.name == "ros" else 2
            key = _hash(f.name, EXPORT_VERSION, plan.key, grip, version)
            path = folder / f"{f.name}-{key}.{f.suffix.rsplit('.', 1)[-1]}"
            if path.is_file():
                return ExportFile(path, name, f.media_type, True)
            demo = f.name in ("html", "mcap", "rosbag2", "rrd")
            with _state_errors():
                write_export(f.name, path, plan.json, bundle=work.bundle if demo else None,
                             extraction=work.extraction if demo else None, include_gripper=grip, ros=version)
            _prune(folder, f.name)
            return ExportFile(path, name, f.media_type, False)
    finally:
        work.close()
