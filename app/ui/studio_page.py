"""The viser studio page: the panels of :mod:`app.ui` around one :class:`app.ui.controller.Controller`.

One :class:`StudioPage` draws on one target: a browser tab's ``viser.ClientHandle`` (``studio serve``: one
page per tab, built by :class:`app.ui.tabs.TabPages`, with its own session, frame, playback and threads),
or a whole ``viser.ViserServer`` (every browser then sees one shared page; tests and embedding). The page
is the :class:`app.ui.context.PageContext` its panels are built with (they never import this module). It has one timeline, the demonstration's frames: the video, the plots and the robot (at each
frame's plan time, :mod:`app.ui.timebase`) follow :attr:`frame`; :meth:`press` does what a key does
(:mod:`app.ui.keys`, called from ``static/studio-page.js`` through ``/api/page/keys``) and :meth:`open_at`
opens ``?session=ID&frame=N``. Widget callbacks only record what was asked and
queue work (edits through the controller; frame renders on the UI worker, where for each kind of job only
the newest runs), so they return at once and dragging a slider never queues up stale renders.

Panels (each its own module): video (:mod:`~app.ui.video_panel`), timeline plots
(:mod:`~app.ui.timeline_panel`), contact windows (:mod:`~app.ui.windows_panel`), detection settings
(:mod:`~app.ui.settings_panel`), box fixes (:mod:`~app.ui.boxes_panel`), camera calibration
(:mod:`~app.ui.camera_panel`), the 3D scene (:mod:`~app.ui.scene_panel`), the plan with its simulation
(:mod:`~app.ui.plan_panel`) and the grasp editor (:mod:`~app.ui.grasp_panel`). The plan and simulate stages
plug in through ``page.controller.stages`` (see :mod:`app.ui.controller`); they finish on their own threads
and redraw the plan and grasp panels through :meth:`StudioPage._on_plan_done`.
"""

from __future__ import annotations

import threading
import time
import traceback

import numpy as np
import viser

from app.ui.batching import gui_first
from app.ui.boxes_panel import BoxesPanel
from app.ui.camera_panel import CameraPanel
from app.ui.controller import Controller, Result, Session
from app.ui.grasp_panel import GraspPanel
from app.ui.keys import press
from app.ui.plan_panel import PlanPanel, PlanStages, PlanWorkers
from app.ui.scene_panel import ScenePanel
from app.ui.settings_panel import SettingsPanel
from app.ui.timeline_panel import TimelinePanel
from app.ui.video_panel import SPEEDS, VideoPanel
from app.ui.windows_panel import WindowsPanel
from studio.session import SessionStore

PLAN_WAIT_S = 0.08  # s a result waits for its re-plan, to be drawn with it in one update (a frame ~0.13 s)
PANEL_WIDTH = 520  # px: the control panel (docked right) holds the video and the plots, so make it wide
OPEN_WAIT_S = 3.0  # s a tab's page waits for its link (?session=ID&frame=N, from the page's script) before it
                   # opens its first session itself (a browser on viser's own port sends no link)
__all__ = ["StudioPage", "SPEEDS", "PANEL_WIDTH"]


class StudioPage:
    """The studio's panels and 3D scene on ``server``, showing sessions from ``store``.

    Public state read by tests, the API and benchmarks: ``session_id``, ``frame`` (requested),
    ``rendered_frame`` (last frame drawn), ``shown_version`` (annotations version of the result on screen),
    ``playing``, ``speed``, ``timings`` (ms), ``controller``.
    """

    def __init__(self, server: viser.ViserServer | viser.ClientHandle, store: SessionStore,
                 session_id: str | None = None, controller: Controller | None = None, tab: str | None = None,
                 plan_workers: PlanWorkers | None = None):
        self.server = server
        self.tab = tab
        self.store = store
        self._default_session = session_id
        self.controller = controller or Controller(store)
        self.worker = self.controller.ui
        self.stopped = threading.Event()   # set by close(): the panels' and the player's threads end
        self.frame = 0
        self.rendered_frame = -1
        self.shown_version = 0
        self.playing = False
        self.speed = 1.0
        self.timings: dict[str, float] = {}
        self._open_frame: tuple[str, int | None] | None = None   # (session, frame) asked for by open_at
        self._asked_open = False   # a session was asked for (a link, the dropdown, the API, the default)

        self._build_top()
        self.video = VideoPanel(self)
        self.boxes = BoxesPanel(self)  # right under the video: a box is fixed while looking at it
        self.timeline = TimelinePanel(self)
        self.windows = WindowsPanel(self)
        self.settings = SettingsPanel(self)
        self.camera = CameraPanel(self)
        self.scene3d = ScenePanel(self)
        self.plan_panel = PlanPanel(self)
        self.grasp = GraspPanel(self)
        self.plan_stages = PlanStages(self.controller, on_done=self._on_plan_done, workers=plan_workers)
        self.plan_stages.install()
        with self.server.gui.add_folder("Bundle", expand_by_default=False):
            self.facts = self.server.gui.add_markdown("")
        self.panels = [self.video, self.boxes, self.timeline, self.windows, self.settings, self.camera, self.scene3d,
                       self.plan_panel, self.grasp]

        c = self.controller
        c.session_views.append(self._on_session)
        c.annotation_views.append(self._on_annotations)
        c.views.append(self._on_result)
        c.message_views.append(self._show_message)
        c.session_list_views.append(self._refresh_session_list)
        self._player = threading.Thread(target=self._play_loop, name="studio-player", daemon=True)
        self._player.start()
        self._open_timer: threading.Timer | None = None
        if tab is None:
            self._open_default()
        else:   # a tab: its script names the link to open first (open_at); else the default after a moment
            self._open_timer = threading.Timer(OPEN_WAIT_S, self._open_default)
            self._open_timer.daemon = True
            self._open_timer.start()

    def _open_default(self) -> None:
        """Open the first session (the one asked for at start, else the store's first) unless one was asked."""
        if self._asked_open or self.stopped.is_set():
            return
        ids = self.store.ids()
        pick = self._default_session if self._default_session in ids else (ids[0] if ids else None)
        if pick is None:
            self.worker.submit("open", self._show_empty)
        else:
            self.open_session(pick)

    # -- construction ------------------------------------------------------------------------
    def _build_top(self) -> None:
        gui = self.server.gui
        if self.tab is not None:    # the tab's token for the page's script (app/ui/tabs.py)
            from app.ui.client_page import token_html

            self.tab_marker = gui.add_html(token_html(self.tab))
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(200, 60, 50))
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH)
        self.session_dropdown = gui.add_dropdown("Session", tuple(self.store.ids()) or ("(none)",),
                                                 hint="which demonstration this page shows")
        self.session_dropdown.on_update(self._on_session_dropdown)
        self.message = gui.add_markdown("", visible=False)
        self.history = gui.add_button_group("Edits", ("Undo", "Redo"), hint="undo / redo your last edit")
        self.history.on_click(lambda e: self.controller.undo() if e.target.value == "Undo" else self.controller.redo())
        self.status = gui.add_markdown("")

    # -- public ------------------------------------------------------------------------------
    @property
    def client(self) -> "viser.ClientHandle | None":
        """The browser tab this page draws on (None: the page is the whole server's)."""
        return self.server if isinstance(self.server, viser.ClientHandle) else None

    @property
    def session_id(self) -> str | None:
        s = self.controller.session
        return s.id if s is not None else None

    @property
    def session(self) -> Session | None:
        return self.controller.session

    @property
    def n_frames(self) -> int:
        s = self.controller.session
        return s.n_frames if s is not None else 0

    def open_session(self, session_id: str) -> None:
        """Show session ``session_id`` (loaded on the worker thread)."""
        self._asked_open = True
        self.controller.open(session_id)

    def set_frame(self, frame: int) -> None:
        """Show ``frame`` (clamped); rendered on the worker thread, newest request only."""
        n = self.n_frames
        self.frame = int(np.clip(int(frame), 0, max(0, n - 1)))
        self.request_render()

    def request_render(self) -> None:
        self.worker.submit("render", self._render)

    def toggle_play(self) -> None:
        self._set_playing(not self.playing)

    def press(self, action: str) -> None:
        """Do what a key does (:mod:`app.ui.keys`: ``play``, ``next``, ``window-start``, ``undo``, ...)."""
        press(self, action, self.windows.set_edge, self.controller.undo, self.controller.redo)

    def open_at(self, session_id: str | None, frame: int | None) -> None:
        """Show ``session_id`` (None: the shown one) at ``frame`` (None: its first), e.g. from
        ``?session=ID&frame=N``; the frame is applied once the session is loaded (clamped to its frames).
        A tab's first call (its script's, also for a link without a session) opens the first session when the
        link names none. Decided on the UI worker, after any open queued before (the default one after
        :data:`OPEN_WAIT_S`, say), so a session being loaded is not loaded twice nor its frame lost."""
        first = not self._asked_open
        self._asked_open = True          # the default open (a tab's timer) is not wanted any more

        def job() -> None:
            sid = session_id
            if sid is None and first and self.session_id is None:
                ids = self.store.ids()
                sid = self._default_session if self._default_session in ids else (ids[0] if ids else None)
                if sid is None:
                    self._show_empty()
                    return
            if sid is None or sid == self.session_id:
                if frame is not None:
                    self._set_playing(False)
                    self.set_frame(frame)
                return
            self._open_frame = (sid, frame)
            self.open_session(sid)

        self.worker.submit(f"open-at:{time.monotonic()}", job)

    def set_speed(self, speed: float) -> None:
        """Playback speed: a factor of the demonstration's fps."""
        self.speed = float(speed)

    def shown_image(self):
        """The video frame as the video panel shows it (RGB with overlays), or None."""
        return self.video.image.image

    def grasp_candidates(self, key: str | None):
        """The plan stages' grasp candidates for the extraction key ``key`` (None until computed)."""
        return self.plan_stages.candidates(key)

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until every queued save, pipeline run and render is done (True) or ``timeout`` s passed."""
        return self.controller.wait_idle(timeout)

    def close(self) -> None:
        """Stop the page's threads and release its session (a tab closed, or the server stops)."""
        self.stopped.set()
        if self._open_timer is not None:
            self._open_timer.cancel()
        self.playing = False
        self.plan_stages.close()
        self.controller.close()

    # -- callbacks (viser threads: queue and return) -----------------------------------------
    def _on_session_dropdown(self, event) -> None:
        if event.client is None:
            return
        sid = self.session_dropdown.value
        if sid != self.session_id and sid in self.store.ids():
            self.open_session(sid)

    def _set_playing(self, playing: bool) -> None:
        self.playing = bool(playing) and self.n_frames > 1
        self.video.set_playing(self.playing)
        self.plan_panel.set_playing(self.playing)

    # -- controller hooks (UI worker thread) -------------------------------------------------
    def _show_message(self, text: str | None) -> None:
        self.message.content = text or ""
        self.message.visible = bool(text)

    def _show_empty(self) -> None:
        self._on_session(None)
        self._show_message("No sessions yet. Upload a demonstration on the landing page, or start `studio serve` "
                           "with the sample.")

    def _refresh_session_list(self) -> None:
        ids = tuple(self.store.ids()) or ("(none)",)
        if tuple(self.session_dropdown.options) != ids:
            self.session_dropdown.options = ids
        if self.session_id in ids and self.session_dropdown.value != self.session_id:
            self.session_dropdown.value = self.session_id

    def _on_session(self, s: Session | None) -> None:
        t0 = time.perf_counter()
        self._set_playing(False)
        self.frame, self.rendered_frame, self.shown_version = 0, -1, 0
        want = self._open_frame
        if s is not None and want is not None and want[0] == s.id:   # (another session loading meanwhile
            self._open_frame = None                                  # keeps the link's frame for its own)
            if want[1] is not None:
                self.frame = int(np.clip(int(want[1]), 0, max(0, s.n_frames - 1)))
        self._refresh_session_list()
        for p in self.panels:
            p.on_session(s)
        if s is None:
            self.facts.content = ""
            self.status.content = ""
            return
        self.facts.content = self._facts_markdown(s)
        self._update_status()
        self._render()
        self.timings["open_ms"] = (time.perf_counter() - t0) * 1000

    def _on_annotations(self, ann: dict, shown: bool) -> None:
        with gui_first(self.server):  # one update; its GUI part applied at once (app/ui/batching.py)
            for p in self.panels:
                p.on_annotations(ann, shown)
            self._update_status()

    def _on_result(self, result: Result) -> None:
        t0 = time.perf_counter()
        plan = result.stages.get("plan") or {}
        if plan.get("pending"):  # a quick re-plan: draw the result with its plan, not "planning…" then the plan
            done = self.plan_stages.wait_plan(plan.get("_key"), PLAN_WAIT_S)
            if done is not None and self.controller.result is result:
                result.stages["plan"], result.stages["simulate"] = done
        with gui_first(self.server):  # the result, its plan when ready and the frame: one update, GUI first
            for p in self.panels:
                p.on_result(result)
            self.shown_version = result.version
            self._update_status()
            self._render()
        self.timings["result_views_ms"] = (time.perf_counter() - t0) * 1000
        plan = result.stages.get("plan") or {}
        if result.edit_at is not None and "_plan" in plan:
            result.timings.setdefault("edit_to_plan", round((time.monotonic() - result.edit_at) * 1000, 1))

    def _on_plan_done(self, key: str, plan: dict, sim: dict) -> None:
        """From a planning thread: a plan, its simulation or its grasp candidates are ready; redraw the plan
        and grasp panels (on the UI worker) if the shown result asked for that plan."""
        def draw():
            r = self.controller.result
            if r is None or (r.stages.get("plan") or {}).get("_key") != key:
                return
            t0 = time.perf_counter()
            with gui_first(self.server):
                self.plan_panel.on_result(r)
                self.grasp.on_result(r)
                self.timeline.on_plan(r)
            self.timings["plan_views_ms"] = (time.perf_counter() - t0) * 1000
            if r.edit_at is not None and not (r.stages.get("plan") or {}).get("pending"):
                r.timings.setdefault("edit_to_plan", round((time.monotonic() - r.edit_at) * 1000, 1))

        self.worker.submit(f"plan-done:{key[-16:]}", draw)

    def _update_status(self) -> None:
        s, r = self.controller.session, self.controller.result
        if s is None:
            self.status.content = ""
            return
        v = s.ann.get("version", 0)
        if r is None or r.session_id != s.id:
            state = "extracting… (the first run detects hands and objects in every frame)"
        elif r.version < v:
            state = f"updating… (showing v{r.version})"
        elif "extract" in r.errors:
            state = f"<span style='color:#c83c32'>**extraction failed**</span> (result v{r.version}; see Warnings)"
        else:
            t = r.timings.get("pipeline", r.timings.get("extract", 0.0))
            failed = [k for k in r.errors]
            state = f"up to date · result v{r.version} · pipeline {t:.0f} ms" + (
                f" · <span style='color:#c83c32'>{', '.join(failed)} failed</span>" if failed else "")
        hist = self.store.history(s.id) if self.store.exists(s.id) else {"undo": [], "redo": []}
        undo = f" · undo: *{hist['undo'][-1]}*" if hist["undo"] else ""
        redo = f" · redo: *{hist['redo'][-1]}*" if hist["redo"] else ""
        self.status.content = f"**v{v}** · {state}{undo}{redo}"

    def _facts_markdown(self, s: Session) -> str:
        m = s.bundle.summary(sample=5)
        rows = [("frames", m["frames"]), ("size", f"{m['width']} x {m['height']} px"), ("fps", m["fps"]),
                ("duration", f"{m['duration_s']} s"), ("depth", m["depth"] or "none"),
                ("depth coverage", "-" if m["depth_coverage"] is None else f"{100 * m['depth_coverage']:.1f} %"),
                ("camera position", f"{m['camera_position_m']} m"), ("camera pitch", f"{m['camera_pitch_deg']} deg"),
                ("object", m["object_prompt"]), ("task", m["task"] or "-"),
                ("ground truth", "yes" if m["ground_truth"] else "no")]
        return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)

    def _render(self) -> None:
        """Draw the requested frame in every panel (video, plot marker, 3D), as one atomic update."""
        s = self.controller.session
        if s is None:
            return
        t0 = time.perf_counter()
        i = int(np.clip(self.frame, 0, s.n_frames - 1))
        with self.server.atomic():
            for p in self.panels:
                p.on_frame(i)
        self.rendered_frame = i
        self.timings["render_ms"] = (time.perf_counter() - t0) * 1000
        self.timings.setdefault("first_render_ms", self.timings["render_ms"])

    # -- playback ----------------------------------------------------------------------------
    def _play_loop(self) -> None:
        next_t = time.monotonic()
        while not self.stopped.is_set():
            s = self.controller.session
            if not self.playing or s is None or s.n_frames < 2:
                self.stopped.wait(0.05)
                next_t = time.monotonic()
                continue
            period = 1.0 / (s.fps * self.speed)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self.stopped.wait(delay)
            elif delay < -0.25:  # far behind (slow render, or a pause): do not race to catch up
                next_t = time.monotonic()
            if not self.playing:
                continue
            try:
                self.set_frame((self.frame + 1) % s.n_frames)
            except Exception:
                print(f"studio ui: playback failed:\n{traceback.format_exc()}")
                self.playing = False
