"""The studio's controller: edit -> session store -> pipeline (on a worker) -> views. No viser in here.

One direction of flow::

    widget callback ──edit()──> save worker: store.patch (atomic, one undo step) ──store event┐
    REST / another process ───────────────────────────────────────────> store event ─────────┤
                                                                                             v
    views <──UI worker: result── compute thread: extract (+ stages), newest request only <── request

* :meth:`Controller.edit` / :meth:`~Controller.undo` / :meth:`~Controller.redo` only queue work and return
  at once (viser callbacks must be fast). The store write happens on a save worker thread (an fsync that
  stalls never stalls drawing); views update on the UI worker thread (both
  :class:`app.ui.worker.LatestWorker`).
* Every change of the shown session's annotations, wherever it came from, reaches
  :meth:`Controller._on_store_event`, which updates ``annotation_views`` at once (text, sliders) and asks the
  compute thread for a new result.
* The compute thread waits ``debounce_s`` for the requests to settle, then runs
  :meth:`studio.session.SessionStore.extract` on the session's bundle (frames decoded once per session, the
  stage cache in ``sessions/<id>/cache/``: a threshold edit re-runs only the contact stage) and then each of
  :attr:`Controller.stages`. A result whose request was overtaken by a newer one is dropped, never drawn.
* Results are handed to :attr:`Controller.views` on the UI worker thread.

Hooks for later stages (planning, simulation)::

    def plan(extraction, annotations, settings, previous):   # ``previous``: earlier stages' outputs (optional)
        return {"path": ...}
    controller.stages.append(plan)             # results land in result.stages["plan"] (fn.__name__, or
                                               # an attribute ``stage_name``); errors in result.errors
    controller.views.append(lambda result: draw(result.stages.get("plan")))

A stage is called on the compute thread as ``fn(extraction, annotations, settings)`` (plus ``previous=`` when
it declares that parameter) and returns a dict; it should cache its own work by a hash of its inputs.
"""

from __future__ import annotations

import inspect
import threading
import time
import traceback
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from app.ui.worker import LatestWorker
from studio.errors import StudioError
from studio.session import SessionStore, with_camera

Stage = Callable[..., dict]
PRELOAD_MAX_FRAMES = 3000


@dataclass
class Session:
    """The shown session: its bundle as stored (frames decoded once), ground truth, current annotations."""

    id: str
    bundle: Any
    gt: dict | None
    ann: dict
    n_frames: int
    fps: float

    @property
    def view_bundle(self):
        """The bundle seen through the annotations' camera override (K, T_world_camera)."""
        return with_camera(self.bundle, self.ann.get("camera"))


@dataclass
class Result:
    """One pipeline result for one version of a session's annotations.

    ``extraction``: :class:`studio.pipeline.Extraction` (the previous one when this run failed: see
    ``errors["extract"]``); ``bundle``: the bundle with the camera override it was computed on;
    ``stages``: outputs of :attr:`Controller.stages` by name; ``timings`` in ms (``extract``, ``stages``,
    ``queued``: from the request to the start of the run).
    """

    session_id: str
    version: int
    annotations: dict
    settings: Any
    bundle: Any
    extraction: Any
    stages: dict[str, dict] = field(default_factory=dict)
    errors: dict[str, str] = field(default_factory=dict)
    timings: dict[str, float] = field(default_factory=dict)
    requested_at: float = 0.0
    edit_at: float | None = None

    @property
    def windows(self) -> list[list[int]]:
        """The contact windows in use (the user's, else the detected)."""
        return self.extraction.contact_windows if self.extraction is not None else []


@dataclass
class _Request:
    session_id: str
    version: int
    ann: dict
    at: float
    edit_at: float | None


def _stage_name(fn: Stage) -> str:
    return getattr(fn, "stage_name", None) or getattr(fn, "__name__", "stage")


def _wants_previous(fn: Stage) -> bool:
    try:
        return "previous" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


class Controller:
    """Edits, the session store, the pipeline worker and the views of one studio page (see module doc).

    Public state (read on any thread): ``session`` (:class:`Session` or None), ``result`` (the newest
    :class:`Result` shown), ``busy`` (a run in progress), ``dropped`` (results dropped as overtaken),
    ``message`` (the last error an edit caused, or None).
    """

    def __init__(self, store: SessionStore, ui: LatestWorker | None = None, debounce_s: float = 0.02):
        self.store = store
        self.ui = ui or LatestWorker("studio-ui")
        self.saver = LatestWorker("studio-save")  # store writes (fsync can stall): never on the UI thread
        self.debounce_s = float(debounce_s)
        self.stages: list[Stage] = []
        self.views: list[Callable[[Result], None]] = []
        self.annotation_views: list[Callable[[dict, bool], None]] = []   # (annotations, shown_already)
        self.session_views: list[Callable[[Session | None], None]] = []
        self.message_views: list[Callable[[str | None], None]] = []
        self.session_list_views: list[Callable[[], None]] = []            # sessions created or deleted
        self.session: Session | None = None
        self.result: Result | None = None
        self.busy = False
        self.dropped = 0
        self.runs = 0
        self.message: str | None = None
        self._tls = threading.local()
        self._cv = threading.Condition()
        self._want: _Request | None = None
        self._pending_ann: tuple | None = None
        self._stopped = False
        self._preloaded: tuple[str, int] | None = None
        self._last_edit_at: float | None = None
        self._json_job: tuple | None = None  # (session id, run) whose extraction.json is written after drawing
        self._extraction_memo: tuple | None = None  # (session id, extraction key, run) of the last extraction
        self._preloader: threading.Thread | None = None
        self._unsubscribe = store.subscribe(self._on_store_event)
        self._thread = threading.Thread(target=self._compute_loop, name="studio-compute", daemon=True)
        self._thread.start()

    # -- sessions ----------------------------------------------------------------------------
    def open(self, session_id: str | None) -> None:
        """Show ``session_id`` (None: nothing); loaded on the UI worker."""
        self.ui.submit("open", lambda: self._open(session_id))

    def _open(self, session_id: str | None) -> None:
        old = self.session
        self.session, self.result = None, None
        if old is not None:
            old.bundle.close()
        if session_id is None:
            self._emit_session(None)
            return
        try:
            bundle = self.store.open_bundle(session_id)
            gt = bundle.ground_truth()
            ann = self.store.annotations(session_id)
        except StudioError as e:
            self._emit_session(None)
            self.show_message(f"**Session `{session_id}` cannot be opened:** {e}")
            return
        self.session = Session(session_id, bundle, gt, ann, len(bundle), float(bundle.meta.fps))
        self.show_message(None)
        self._emit_session(self.session)
        self._request(session_id, ann, None)

    def _emit_session(self, s: Session | None) -> None:
        for fn in list(self.session_views):
            fn(s)

    def show_message(self, text: str | None) -> None:
        """Show (None: hide) a message about the last edit or the session, on the UI worker."""
        self.message = text

        def show():
            for fn in list(self.message_views):
                fn(text)

        if self.ui.on_thread():
            show()
        else:
            self.ui.submit("message", show)

    # -- edits -------------------------------------------------------------------------------
    def edit(self, fields: dict, label: str | None = None, coalesce: str | None = None, shown: bool = False) -> None:
        """Save ``fields`` (a :meth:`SessionStore.patch`) on the UI worker, then re-run the pipeline.

        ``coalesce``: edits with the same key in quick succession (a slider drag) are one undo step, and a
        pending save under that key is replaced by the newer one. ``shown``: the widgets already show the
        new value (a slider the user moved): they are not moved back.
        """
        session = self.session
        if session is None:
            return
        t = time.monotonic()
        self._last_edit_at = t
        key = f"save:{coalesce}" if coalesce else f"save:{t}"
        self.saver.submit(key, lambda: self._save(session.id, fields, label, coalesce, shown, t))

    def edit_from(self, make: Callable[[dict], tuple[dict, str]]) -> None:
        """Like :meth:`edit`, with the fields computed on the save worker from the session's stored
        annotations, after every edit queued before: ``make(annotations) -> (fields, label)``; a
        ``ValueError`` it raises is shown as the message and nothing is saved. For edits relative to the
        current value (the ``[`` / ``]`` keys) that must see the edit made a moment before."""
        session = self.session
        if session is None:
            return
        t = time.monotonic()
        self._last_edit_at = t

        def job():
            try:
                fields, label = make(self.store.annotations(session.id))
            except ValueError as e:
                self.show_message(str(e))
                return
            except StudioError as e:
                self.show_message(f"**Not saved:** {e}")
                return
            self._save(session.id, fields, label, None, False, t)

        self.saver.submit(f"save:{t}", job)

    def undo(self) -> None:
        """Undo the newest edit of the shown session (queued)."""
        self._step(True)

    def redo(self) -> None:
        """Redo the newest undone edit of the shown session (queued)."""
        self._step(False)

    def _step(self, undo: bool) -> None:
        session = self.session
        if session is None:
            return
        t = time.monotonic()
        self._last_edit_at = t

        def job():
            if self.session is None or self.session.id != session.id:
                return
            self._tls.edit_at = t
            try:
                (self.store.undo if undo else self.store.redo)(session.id)
            except StudioError as e:
                self.show_message(str(e))
            finally:
                self._tls.edit_at = None

        self.saver.submit(f"step:{t}", job)

    def _save(self, session_id: str, fields: dict, label, coalesce, shown: bool, t: float) -> None:
        if self.session is None or self.session.id != session_id:
            return
        self._tls.shown, self._tls.edit_at = shown, t
        try:
            self.store.patch(session_id, fields, label=label, coalesce=coalesce)
            if self.message:
                self.show_message(None)
        except StudioError as e:
            self.show_message(f"**Not saved:** {e}")
            ann = self.store.annotations(session_id)  # put the widgets back to what is stored
            self._queue_annotations(ann, False, force=True)
        finally:
            self._tls.shown, self._tls.edit_at = False, None

    def _on_store_event(self, event: str, session_id: str, ann: dict | None) -> None:
        """Store listener (any thread): follow the shown session's edits, deletion, new sessions."""
        if event in ("created", "deleted"):
            for fn in list(self.session_list_views):
                self.ui.submit(f"session-list:{id(fn)}", fn)
        s = self.session
        if s is None or session_id != s.id:
            if event == "created" and s is None:
                self.open(session_id)
            return
        if event == "deleted":
            ids = [i for i in self.store.ids() if i != session_id]
            self.open(ids[0] if ids else None)
            return
        if event != "patched" or ann is None:
            return
        if self.saver.on_thread():  # an edit of this page: the widgets may show it already
            edit_at = getattr(self._tls, "edit_at", None)
            shown = bool(getattr(self._tls, "shown", False))
        else:  # REST or another thread: the widgets must follow
            edit_at, shown = time.monotonic(), False
        self._queue_annotations(ann, shown)
        self._request(session_id, ann, edit_at)

    def _queue_annotations(self, ann: dict, shown: bool, force: bool = False) -> None:
        """Show ``ann`` in the annotation views on the UI worker (the newest pending one; widgets are moved
        unless every pending change was ``shown``)."""
        with self._cv:
            if self._pending_ann is not None:
                shown = shown and self._pending_ann[1]
                force = force or self._pending_ann[2]
            self._pending_ann = (ann, shown, force)

        def apply():
            with self._cv:
                pending, self._pending_ann = self._pending_ann, None
            if pending is not None:
                self._apply_annotations(*pending)

        self.ui.submit("annotations", apply)

    def _apply_annotations(self, ann: dict, shown: bool, force: bool = False) -> None:
        s = self.session
        if s is None:
            return
        if not force and ann.get("version", 0) < s.ann.get("version", 0):
            return  # stale
        s.ann = ann
        for fn in list(self.annotation_views):
            fn(ann, shown)

    # -- the compute thread ------------------------------------------------------------------
    def _request(self, session_id: str, ann: dict, edit_at: float | None) -> None:
        with self._cv:
            w = self._want
            if w is not None and w.session_id == session_id and w.version > ann.get("version", 0):
                return
            self._want = _Request(session_id, int(ann.get("version", 0)), ann, time.monotonic(), edit_at)
            self._cv.notify_all()

    def _compute_loop(self) -> None:
        while True:
            with self._cv:
                while self._want is None and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                while True:  # debounce: let a burst of requests settle
                    want = self._want
                    left = self.debounce_s - (time.monotonic() - want.at)
                    if left <= 0:
                        break
                    self._cv.wait(left)
                    if self._stopped:
                        return
                self._want = None
                self.busy = True
            try:
                result = self._run(want)
            except Exception:
                print(f"studio: pipeline run failed:\n{traceback.format_exc()}")
                result = None
            with self._cv:
                overtaken = self._want is not None and self._want.session_id == want.session_id
                s = self.session
                if result is not None and s is not None and s.id == want.session_id:
                    if overtaken:
                        self.dropped += 1
                    else:
                        self.ui.submit("result", lambda r=result: self._show(r))
                self.busy = False
                self._cv.notify_all()

    def _run(self, want: _Request) -> Result | None:
        s = self.session
        if s is None or s.id != want.session_id:
            return None
        t0 = time.perf_counter()
        key = (s.id, id(s.bundle))
        if self._preloaded != key:
            self._preloaded = key
            cold = not any(self.store.cache_dir(s.id).glob("hands-*.pkl")) if self.store.exists(s.id) else True
            if cold:  # the detectors will read every frame: decode them all first, in parallel
                from studio.pipeline import preload

                preload(s.bundle)
            else:  # stages come from the cache: show the page first, keep depth in memory meanwhile
                self._start_depth_preload(s)
        ann = want.ann
        settings = None
        errors: dict[str, str] = {}
        run = None
        reused = False
        try:
            settings = self.store.settings(s.id, ann)
            # an edit that changes no input of the extraction (a grasp, the robot, its base or speed) keeps
            # the shown extraction: straight to planning
            ex_key = self.store.extraction_key(with_camera(s.bundle, ann.get("camera")), settings, ann)
            memo = self._extraction_memo
            if memo is not None and memo[:2] == (s.id, ex_key):
                run, reused = memo[2], True
            else:
                run = self.store.extract(s.id, bundle=s.bundle, ann=ann, preload=False, write_json=False)
                self._extraction_memo = (s.id, ex_key, run)
            extraction = run.extraction
        except StudioError as e:
            errors["extract"] = str(e)
            extraction = self.result.extraction if self.result is not None and self.result.session_id == s.id else None
        except Exception as e:  # a bug: keep the page alive, say what failed
            print(f"studio: extraction failed:\n{traceback.format_exc()}")
            errors["extract"] = f"internal error in the extraction: {e!r}"
            extraction = self.result.extraction if self.result is not None and self.result.session_id == s.id else None
        t1 = time.perf_counter()
        outputs: dict[str, dict] = {}
        if extraction is not None and "extract" not in errors:
            for fn in list(self.stages):
                name = _stage_name(fn)
                try:
                    kw = {"previous": dict(outputs)} if _wants_previous(fn) else {}
                    outputs[name] = fn(extraction, ann, settings, **kw)
                except StudioError as e:
                    errors[name] = str(e)
                except Exception as e:
                    print(f"studio: stage {name} failed:\n{traceback.format_exc()}")
                    errors[name] = f"internal error in {name}: {e!r}"
        t2 = time.perf_counter()
        self.runs += 1
        res = Result(session_id=s.id, version=want.version, annotations=ann, settings=settings,
                     bundle=with_camera(s.bundle, ann.get("camera")), extraction=extraction, stages=outputs,
                     errors=errors, requested_at=want.at, edit_at=want.edit_at,
                     timings={"queued": round((time.monotonic() - want.at) * 1000 - (t2 - t0) * 1000, 1),
                              "extract": round((t1 - t0) * 1000, 1), "stages": round((t2 - t1) * 1000, 1)})
        if run is not None and not reused:
            res.timings["pipeline"] = round(run.seconds * 1000, 1)
            self._json_job = (s.id, run)
        elif reused:
            res.timings["pipeline"] = 0.0
            res.timings["extraction_reused"] = 1.0
        return res

    def _start_depth_preload(self, s: Session) -> None:
        """Decode every depth frame into the bundle's depth cache on a low-key background thread (a
        re-extraction reads depth in and around the contact windows). Only for bundles up to
        :data:`PRELOAD_MAX_FRAMES` frames (about 0.6 MB per 640x480 frame)."""
        b = s.bundle
        n = len(b)
        if not b.has_depth or n > PRELOAD_MAX_FRAMES:
            return
        b.cache_size = max(b.cache_size, n)

        def run():
            for k in range(n):
                if self._stopped or self.session is not s:
                    return
                try:
                    b.depth_raw(k)
                except Exception:
                    return
                time.sleep(0.001)  # yield: the page stays responsive

        self._preloader = threading.Thread(target=run, name="studio-depth-preload", daemon=True)
        self._preloader.start()

    def _show(self, result: Result) -> None:
        s = self.session
        if s is None or s.id != result.session_id:
            return
        if self.result is not None and self.result.session_id == result.session_id \
                and self.result.version > result.version:
            return
        self.result = result
        for fn in list(self.views):
            try:
                fn(result)
            except Exception:
                print(f"studio: a view failed:\n{traceback.format_exc()}")
        if result.edit_at is not None:
            result.timings["edit_to_view"] = round((time.monotonic() - result.edit_at) * 1000, 1)
        job = self._json_job
        if job is not None and job[1].version == result.version:
            self._json_job = None
            sid, run = job
            self.saver.submit("save-extraction", lambda: self.store.save_extraction(sid, run))

    # -- waiting (tests, benchmarks) ---------------------------------------------------------
    def wait_result(self, version: int | None = None, timeout: float = 30.0) -> Result | None:
        """Block until a result for ``version`` (default: the session's current version) is shown."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            s, r = self.session, self.result
            want = version if version is not None else (s.ann.get("version") if s is not None else None)
            if r is not None and s is not None and r.session_id == s.id and want is not None and r.version >= want:
                if self.ui.wait_idle(max(0.01, end - time.monotonic())):
                    return self.result
            time.sleep(0.01)
        return None

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until no save, pipeline run or view update is pending (True), or ``timeout`` s passed."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if not self.saver.wait_idle(max(0.01, end - time.monotonic())):
                return False
            if not self.ui.wait_idle(max(0.01, end - time.monotonic())):
                return False
            with self._cv:
                if self._want is not None or self.busy:
                    self._cv.wait(min(0.05, max(0.0, end - time.monotonic())))
                    continue
            if self.saver.wait_idle(max(0.01, end - time.monotonic())) and \
                    self.ui.wait_idle(max(0.01, end - time.monotonic())):
                with self._cv:
                    if self._want is None and not self.busy and not self.saver.pending_any():
                        return True
        return False

    def close(self) -> None:
        """Stop the compute thread and the UI worker; release the bundle."""
        self._unsubscribe()
        with self._cv:
            self._stopped = True
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(10.0)
        if self._preloader is not None:
            self._preloader.join(5.0)
        self.saver.stop()
        self.ui.stop()
        if self.session is not None:
            self.session.bundle.close()


def frame_value(seq: Any, i: int) -> Any:
    """``seq[i]`` when ``seq`` is a list long enough, else None (ground-truth and result lists)."""
    if isinstance(seq, (list, tuple, np.ndarray)) and 0 <= i < len(seq):
        return seq[i]
    return None
