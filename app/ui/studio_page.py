"""The viser studio page: video with boxes, timeline controls, contact windows, and the 3D scene.

One :class:`StudioPage` drives one ``viser.ViserServer``; every connected browser sees the same (global)
state: the selected session, the current frame, play/pause. viser callbacks only record what was asked
and hand the work to one worker thread (:class:`LatestWorker`: per kind of job only the newest runs), so
they return at once and dragging a slider never queues up stale renders.

Contact-window edits are written through :class:`studio.session.SessionStore`; edits that arrive from
elsewhere (the REST API, another tab) come back through the store's listener and move the sliders.
Setting a slider's value from Python fires its ``on_update`` with ``event.client is None``: those
events are ignored, which breaks the feedback loop.
"""

from __future__ import annotations

import threading
import time
import traceback
from typing import Any, Callable

import numpy as np
import viser

from app.ui import (CONTACT_COLOR, FREE_COLOR, HAND_COLOR, OBJECT_COLOR, camera_fov_aspect, depth_to_world_points,
                    draw_boxes, draw_contact_bar, fit_image, in_windows, pose_wxyz_position, trajectory_segments)
from studio.errors import StudioError
from studio.session import SessionStore

SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
CLOUD_STRIDE = 4
FRUSTUM_IMAGE_WIDTH = 320
PANEL_WIDTH = 500  # px: the control panel (docked right) holds the video, so make it wide
VIEW_AZIMUTH_DEG, VIEW_ELEVATION_DEG = 40.0, 50.0  # initial viewer camera, relative to the recording camera
SAVE_QUIET_S = 0.3  # a dragged contact window is saved once its slider rests this long (one version per drag)


class LatestWorker:
    """One background thread running submitted jobs in order; per key only the newest pending job runs."""

    def __init__(self, name: str = "studio-ui"):
        self._jobs: dict[str, Callable[[], Any]] = {}
        self._cv = threading.Condition()
        self._busy = False
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def submit(self, key: str, fn: Callable[[], Any]) -> None:
        """Queue ``fn``; a job still pending under ``key`` is replaced."""
        with self._cv:
            self._jobs.pop(key, None)
            self._jobs[key] = fn
            self._cv.notify_all()

    def pending(self, key: str) -> bool:
        with self._cv:
            return key in self._jobs

    def wait_idle(self, timeout: float = 10.0) -> bool:
        """Block until no job is pending or running (True), or ``timeout`` s passed (False)."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._jobs or self._busy:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
        return True

    def stop(self, timeout: float = 5.0) -> None:
        with self._cv:
            self._stopped = True
            self._jobs.clear()
            self._cv.notify_all()
        if threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            with self._cv:
                while not self._jobs and not self._stopped:
                    self._cv.wait()
                if self._stopped:
                    return
                key = next(iter(self._jobs))
                fn = self._jobs.pop(key)
                self._busy = True
            try:
                fn()
            except Exception:  # a failing job must not kill the worker
                print(f"studio ui: job {key!r} failed:\n{traceback.format_exc()}")
            finally:
                with self._cv:
                    self._busy = False
                    self._cv.notify_all()


def _fmt_s(frame: int, fps: float) -> str:
    return f"{frame / fps:.2f} s"


class StudioPage:
    """The studio's panels and 3D scene on ``server``, showing sessions from ``store``.

    Public state read by tests and the API: ``session_id``, ``frame`` (requested), ``rendered_frame``
    (last frame drawn), ``playing``, ``speed``, ``timings`` (ms).
    """

    def __init__(self, server: viser.ViserServer, store: SessionStore, session_id: str | None = None):
        self.server = server
        self.store = store
        self.worker = LatestWorker()
        self._tls = threading.local()
        self._stopped = threading.Event()

        self.session_id: str | None = None
        self.bundle = None
        self.gt: dict | None = None
        self.ann: dict | None = None
        self.n_frames = 0
        self.fps = 30.0
        self.frame = 0
        self.rendered_frame = -1
        self.playing = False
        self.speed = 1.0
        self.timings: dict[str, float] = {}
        self._grasp: np.ndarray | None = None
        self._window_sliders: list = []
        self._draft_windows: list | None = None  # slider values being dragged, not saved yet
        self._save_timer: threading.Timer | None = None
        self._window_widgets: list = []
        self._scene_nodes: dict[str, Any] = {}

        self._build_gui()
        self._unsubscribe = store.subscribe(self._on_store_event)
        self._player = threading.Thread(target=self._play_loop, name="studio-player", daemon=True)
        self._player.start()
        ids = store.ids()
        pick = session_id if session_id in ids else (ids[0] if ids else None)
        if pick is not None:
            self.open_session(pick)
        else:
            self.worker.submit("open", self._show_empty)

    # -- construction ------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui, scene = self.server.gui, self.server.scene
        gui.configure_theme(control_width="large", show_share_button=False, brand_color=(200, 60, 50))
        gui.main_panel.dock_right()
        gui.main_panel.set_width(PANEL_WIDTH)
        scene.set_up_direction("+z")
        scene.add_frame("/world", axes_length=0.1, axes_radius=0.003)

        self.session_dropdown = gui.add_dropdown("Session", tuple(self.store.ids()) or ("(none)",),
                                                 hint="which demonstration this page shows")
        self.session_dropdown.on_update(self._on_session_dropdown)
        self.message = gui.add_markdown("", visible=False)

        self.video_folder = gui.add_folder("Video")
        with self.video_folder:
            self.image = gui.add_image(np.zeros((120, 160, 3), np.uint8), format="jpeg", jpeg_quality=85)
            self.status = gui.add_markdown("")
            self.frame_slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0,
                                               hint="frame shown in the video and the 3D view")
            self.frame_slider.on_update(self._on_frame_slider)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, hint="play / pause the demonstration")
            self.play_button.on_click(self._on_play)
            self.speed_dropdown = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x")
            self.speed_dropdown.on_update(self._on_speed)
            self.show_boxes = gui.add_checkbox("Boxes", True, hint="hand and object boxes on the video")
            self.show_boxes.on_update(lambda _e: self.request_render())

        self.windows_folder = gui.add_folder("Contact windows")
        with self.windows_folder:
            self.windows_text = gui.add_markdown("")
        self.scene_folder = gui.add_folder("3D view", expand_by_default=False)
        with self.scene_folder:
            self.show_cloud = gui.add_checkbox("Point cloud", True)
            self.show_cloud.on_update(lambda _e: self._set_visible("cloud", self.show_cloud.value))
            self.show_traj = gui.add_checkbox("Grasp trajectory", True)
            self.show_traj.on_update(lambda _e: self._set_visible("trajectory", self.show_traj.value))
            self.reset_view = gui.add_button("Reset view", icon=viser.Icon.CAMERA)
            self.reset_view.on_click(lambda _e: self.worker.submit("view", self._reset_view))
        self.facts_folder = gui.add_folder("Bundle", expand_by_default=False)
        with self.facts_folder:
            self.facts = gui.add_markdown("")

    # -- public ------------------------------------------------------------------------------
    def open_session(self, session_id: str) -> None:
        """Show session ``session_id`` (loaded on the worker thread)."""
        self.worker.submit("open", lambda: self._open(session_id))

    def set_frame(self, frame: int) -> None:
        """Show frame ``frame`` (clamped); moves the slider for every client."""
        f = int(np.clip(frame, 0, max(0, self.n_frames - 1)))
        self.frame = f
        self.frame_slider.value = f  # fires _on_frame_slider (client None), which requests the render
        self.request_render()

    def request_render(self) -> None:
        self.worker.submit("render", self._render)

    def wait_idle(self, timeout: float = 10.0) -> bool:
        return self.worker.wait_idle(timeout)

    def close(self) -> None:
        """Stop the player and the worker; release the bundle."""
        self._stopped.set()
        self._unsubscribe()
        self.worker.stop()
        self._player.join(2.0)
        if self.bundle is not None:
            self.bundle.close()

    # -- callbacks (fast: record and hand over) -----------------------------------------------
    def _on_session_dropdown(self, event) -> None:
        if event.client is None:
            return
        sid = self.session_dropdown.value
        if sid != self.session_id and sid in self.store.ids():
            self.open_session(sid)

    def _on_frame_slider(self, _event) -> None:
        self.frame = int(self.frame_slider.value)
        self.request_render()

    def _on_play(self, _event) -> None:
        self._set_playing(not self.playing)

    def _set_playing(self, playing: bool) -> None:
        self.playing = bool(playing) and self.n_frames > 1
        self.play_button.label = "Pause" if self.playing else "Play"
        self.play_button.icon = viser.Icon.PLAYER_PAUSE if self.playing else viser.Icon.PLAYER_PLAY

    def _on_speed(self, _event) -> None:
        self.speed = SPEEDS.get(self.speed_dropdown.value, 1.0)

    def _on_window_slider(self, event) -> None:
        """A user drags a window: preview at once, save when the slider rests (debounced)."""
        if event.client is None:  # set from Python (store sync): not a user edit
            return
        windows = sorted([int(a), int(b)] for a, b in (h.value for h in self._window_sliders))
        sid = self.session_id
        self._draft_windows = windows
        self.worker.submit("preview-windows", self._preview_windows)
        if self._save_timer is not None:
            self._save_timer.cancel()
        self._save_timer = threading.Timer(
            SAVE_QUIET_S, lambda: self.worker.submit("save-windows", lambda: self._save({"contact_windows": windows}, sid)))
        self._save_timer.daemon = True
        self._save_timer.start()

    def _on_add_window(self, _event) -> None:
        if self.ann is None or self.n_frames == 0:
            return
        s = self.frame
        e = min(self.n_frames - 1, s + max(1, round(self.fps / 2)))
        windows = [list(w) for w in self.ann["contact_windows"]] + [[s, e]]
        sid = self.session_id
        self.worker.submit("save-windows", lambda: self._save({"contact_windows": windows}, sid))

    def _on_remove_window(self, _event) -> None:
        if self.ann is None or not self.ann["contact_windows"]:
            return
        ws = [list(w) for w in self.ann["contact_windows"]]
        hit = [k for k, (s, e) in enumerate(ws) if s <= self.frame <= e]
        ws.pop(hit[0] if hit else len(ws) - 1)
        sid = self.session_id
        self.worker.submit("save-windows", lambda: self._save({"contact_windows": ws}, sid))

    def _on_store_event(self, event: str, session_id: str, ann: dict | None) -> None:
        """Store listener (any thread): refresh the session list; follow edits of the shown session."""
        self.worker.submit("session-list", self._refresh_session_list)
        if session_id != self.session_id:
            return
        if event == "deleted":
            self.worker.submit("open", self._open_any)
        elif event == "patched" and ann is not None and not getattr(self._tls, "own_save", False):
            # an edit from elsewhere (REST API, another process): move the sliders too
            self.worker.submit("sync-annotations", lambda: self._apply_annotations(ann, move_sliders=True))

    # -- worker-thread jobs ------------------------------------------------------------------
    def _save(self, fields: dict, session_id: str | None) -> None:
        if session_id is None or session_id != self.session_id:
            return
        self._tls.own_save = True
        try:
            ann = self.store.patch(session_id, fields)
        except StudioError as e:
            self._draft_windows = None
            self._show_message(f"**Not saved:** {e}")
            ann = self.store.annotations(session_id)
            self._apply_annotations(ann, move_sliders=True)
            return
        finally:
            self._tls.own_save = False
        if "contact_windows" in fields and fields["contact_windows"] == self._draft_windows:
            self._draft_windows = None
        self._show_message(None)
        self._apply_annotations(ann, move_sliders=False)

    def _windows(self) -> list:
        """Contact windows to draw: the one being dragged, else the saved ones."""
        if self._draft_windows is not None:
            return self._draft_windows
        return self.ann["contact_windows"] if self.ann else []

    def _preview_windows(self) -> None:
        self._update_windows_text()
        self._draw_trajectory()
        self.request_render()

    def _show_message(self, text: str | None) -> None:
        self.message.content = text or ""
        self.message.visible = bool(text)

    def _show_empty(self) -> None:
        self._clear_session()
        self._show_message("No sessions yet. Start `studio serve` with the sample, or add a session "
                           "folder under the sessions directory.")

    def _open_any(self) -> None:
        ids = self.store.ids()
        if ids:
            self._open(ids[0])
        else:
            self._show_empty()

    def _refresh_session_list(self) -> None:
        ids = tuple(self.store.ids()) or ("(none)",)
        if tuple(self.session_dropdown.options) != ids:
            self.session_dropdown.options = ids
        if self.session_id in ids and self.session_dropdown.value != self.session_id:
            self.session_dropdown.value = self.session_id

    def _clear_session(self) -> None:
        self._set_playing(False)
        if self._save_timer is not None:
            self._save_timer.cancel()
        self._draft_windows = None
        if self.bundle is not None:
            self.bundle.close()
        self.bundle, self.gt, self.ann, self.session_id = None, None, None, None
        self.n_frames, self.rendered_frame, self._grasp = 0, -1, None
        for node in self._scene_nodes.values():
            node.remove()
        self._scene_nodes.clear()
        for w in self._window_widgets:
            w.remove()
        self._window_widgets, self._window_sliders = [], []
        self.windows_text.content = ""
        self.facts.content = ""
        self.status.content = ""

    def _open(self, session_id: str) -> None:
        t0 = time.perf_counter()
        self._clear_session()
        try:
            bundle = self.store.open_bundle(session_id)
            gt = bundle.ground_truth()
            ann = self.store.annotations(session_id)
        except StudioError as e:
            self._show_message(f"**Session `{session_id}` cannot be opened:** {e}")
            return
        self._show_message(None)
        self.session_id, self.bundle, self.gt, self.ann = session_id, bundle, gt, ann
        self.n_frames, self.fps = len(bundle), float(bundle.meta.fps)
        self._refresh_session_list()
        grasp = (gt or {}).get("grasp_point_world")
        if grasp and len(grasp) == self.n_frames:
            self._grasp = np.array([p if p is not None else [np.nan] * 3 for p in grasp], dtype=np.float64)

        self.frame = 0
        self.frame_slider.max = max(1, self.n_frames - 1)
        self.frame_slider.value = 0
        self._build_scene()
        self._build_windows()
        self.facts.content = self._facts_markdown()
        self._reset_view()
        self._render()
        self.timings["open_ms"] = (time.perf_counter() - t0) * 1000

    def _build_scene(self) -> None:
        scene, b = self.server.scene, self.bundle
        m = b.meta
        fov, aspect = camera_fov_aspect(m.K, m.width, m.height)
        wxyz, pos = pose_wxyz_position(m.T_world_camera)
        n = self._scene_nodes
        n["camera"] = scene.add_camera_frustum("/camera", fov=fov, aspect=aspect, scale=0.08, thickness=0.002,
                                               color=(40, 40, 40), wxyz=wxyz, position=pos,
                                               image=np.zeros((2, 2, 3), np.uint8), format="jpeg")
        n["cloud"] = scene.add_point_cloud("/cloud", points=np.zeros((1, 3), np.float32),
                                           colors=np.zeros((1, 3), np.uint8), point_size=0.004,
                                           point_shape="square", visible=self.show_cloud.value)
        table_z = float((self.gt or {}).get("table_height", 0.0) or 0.0)
        center = self._scene_center()
        n["table"] = scene.add_grid("/table", width=1.2, height=1.2, cell_size=0.05, section_size=0.25,
                                    position=(float(center[0]), float(center[1]), table_z - 0.001),
                                    cell_color=(210, 210, 210), section_color=(160, 160, 160))
        if self._grasp is not None:
            self._draw_trajectory()
            n["grasp_point"] = scene.add_icosphere("/grasp_point", radius=0.01, color=FREE_COLOR,
                                                   position=tuple(np.nan_to_num(self._grasp[0])))
            scene.add_label("/grasp_point/label", "grasp point (ground truth)",
                                               position=(0.0, 0.0, 0.02), font_screen_scale=0.8)

    def _draw_trajectory(self) -> None:
        if self._grasp is None:
            return
        seg, col = trajectory_segments(self._grasp, self._windows())
        if len(seg) == 0:
            return
        self._scene_nodes["trajectory"] = self.server.scene.add_line_segments(
            "/trajectory", seg, col, thickness=4.0, thickness_units="screen", visible=self.show_traj.value)

    def _scene_center(self) -> np.ndarray:
        if self._grasp is not None and np.isfinite(self._grasp).any():
            return np.nanmean(self._grasp, axis=0)
        b = self.bundle
        d = b.depth(0) if b.has_depth else None
        if d is not None:
            pts, _ = depth_to_world_points(d, b.color(0), b.meta.K, b.meta.T_world_camera, stride=16)
            if len(pts):
                return np.median(pts, axis=0)
        T = b.meta.T_world_camera
        return T[:3, 3] + 0.5 * T[:3, 2]

    def _reset_view(self) -> None:
        """Viewer camera beside and above the recording camera, so both the frustum and the scene show."""
        if self.bundle is None:
            return
        T = self.bundle.meta.T_world_camera
        center = self._scene_center()
        d = T[:3, 3] - center
        horiz = np.hypot(d[0], d[1])
        dist = 1.5 * float(np.linalg.norm(d))
        az = np.arctan2(d[1], d[0]) + np.radians(VIEW_AZIMUTH_DEG) if horiz > 1e-6 else 0.0
        el = np.radians(VIEW_ELEVATION_DEG)
        eye = center + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        self.server.initial_camera.position = tuple(eye)
        self.server.initial_camera.look_at = tuple(center)
        for client in self.server.get_clients().values():
            client.camera.position = tuple(eye)
            client.camera.look_at = tuple(center)

    def _build_windows(self) -> None:
        gui = self.server.gui
        for w in self._window_widgets:
            w.remove()
        self._window_widgets, self._window_sliders = [], []
        windows = self.ann["contact_windows"] if self.ann else []
        hi = max(1, self.n_frames - 1)
        with self.windows_folder:
            for k, (s, e) in enumerate(windows):
                h = gui.add_multi_slider(f"Window {k + 1}", min=0, max=hi, step=1,
                                         initial_value=(int(min(s, hi)), int(min(e, hi))), min_range=0,
                                         hint="first and last frame of this contact (inclusive); saved when you let go")
                h.on_update(self._on_window_slider)
                self._window_sliders.append(h)
                self._window_widgets.append(h)
            add = gui.add_button("Add window at frame", icon=viser.Icon.PLUS)
            add.on_click(self._on_add_window)
            rem = gui.add_button("Remove window at frame", icon=viser.Icon.TRASH)
            rem.on_click(self._on_remove_window)
            self._window_widgets += [add, rem]
        self._update_windows_text()

    def _update_windows_text(self) -> None:
        windows = self._windows()
        src = "ground truth" if self.gt else "none"
        state = "**unsaved**" if self._draft_windows is not None else f"saved, v{self.ann['version'] if self.ann else 0}"
        lines = [f"Inclusive frame ranges ({state}; defaults: {src}). Drag a slider to edit."]
        if not windows:
            lines.append("\nNo contact windows yet: add one at the current frame.")
        for k, (s, e) in enumerate(windows):
            lines.append(f"\n{k + 1}. frames **{s}–{e}** ({_fmt_s(s, self.fps)} – {_fmt_s(e, self.fps)})")
        self.windows_text.content = "".join(lines)

    def _apply_annotations(self, ann: dict, move_sliders: bool) -> None:
        """Show new annotations: text, trajectory colours, contact bar; sliders when the edit came from elsewhere."""
        if self.ann is not None and ann.get("version", 0) < self.ann.get("version", 0):
            return  # stale
        self.ann = ann
        windows = ann["contact_windows"]
        if len(windows) != len(self._window_sliders):
            self._build_windows()
        elif move_sliders:
            for h, (s, e) in zip(self._window_sliders, windows):
                h.value = (int(s), int(e))  # fires on_update with client None: ignored
        self._update_windows_text()
        self._draw_trajectory()
        self.request_render()

    def _facts_markdown(self) -> str:
        s = self.bundle.summary(sample=5)
        rows = [("frames", s["frames"]), ("size", f"{s['width']} x {s['height']} px"), ("fps", s["fps"]),
                ("duration", f"{s['duration_s']} s"), ("depth", s["depth"] or "none"),
                ("depth coverage", "-" if s["depth_coverage"] is None else f"{100 * s['depth_coverage']:.1f} %"),
                ("camera position", f"{s['camera_position_m']} m"), ("camera pitch", f"{s['camera_pitch_deg']} deg"),
                ("object", s["object_prompt"]), ("task", s["task"] or "-"),
                ("ground truth", "yes" if s["ground_truth"] else "no")]
        return "| | |\n|---|---|\n" + "\n".join(f"| {k} | {v} |" for k, v in rows)

    def _set_visible(self, key: str, visible: bool) -> None:
        node = self._scene_nodes.get(key)
        if node is not None:
            node.visible = bool(visible)

    def _gt_at(self, key: str, i: int):
        seq = (self.gt or {}).get(key)
        if isinstance(seq, list) and i < len(seq):
            return seq[i]
        return None

    def _render(self) -> None:
        """Draw the requested frame: video with boxes, frustum image, point cloud, grasp marker."""
        b = self.bundle
        if b is None:
            return
        t0 = time.perf_counter()
        i = int(np.clip(self.frame, 0, self.n_frames - 1))
        rgb = b.color(i)
        contact = bool(in_windows(i, self._windows()))
        boxes = []
        if self.show_boxes.value and self.gt:
            boxes = [(self._gt_at("hand_box", i), HAND_COLOR, "hand (ground truth)"),
                     (self._gt_at("object_box", i), OBJECT_COLOR, "object (ground truth)", True)]
        img = draw_contact_bar(draw_boxes(rgb, boxes), contact, i, self.n_frames)
        depth = b.depth(i) if b.has_depth else None
        pts = cols = None
        if depth is not None:
            pts, cols = depth_to_world_points(depth, rgb, b.meta.K, b.meta.T_world_camera, stride=CLOUD_STRIDE)
        status = (f"frame **{i}** / {self.n_frames - 1} · {_fmt_s(i, self.fps)} · "
                  + ("<span style='color:#e61e28'>**in contact**</span>" if contact else "no contact"))
        with self.server.atomic():
            self.image.image = img
            cam = self._scene_nodes.get("camera")
            if cam is not None:
                cam.image = fit_image(img, FRUSTUM_IMAGE_WIDTH)
            cloud = self._scene_nodes.get("cloud")
            if cloud is not None and pts is not None and len(pts):
                cloud.points = pts
                cloud.colors = cols
            gp = self._scene_nodes.get("grasp_point")
            if gp is not None and self._grasp is not None and np.all(np.isfinite(self._grasp[i])):
                gp.position = tuple(self._grasp[i])
                gp.color = CONTACT_COLOR if contact else FREE_COLOR
            self.status.content = status
        self.rendered_frame = i
        self.timings["render_ms"] = (time.perf_counter() - t0) * 1000
        self.timings.setdefault("first_render_ms", self.timings["render_ms"])

    # -- playback ----------------------------------------------------------------------------
    def _play_loop(self) -> None:
        next_t = time.monotonic()
        while not self._stopped.is_set():
            if not self.playing or self.n_frames < 2:
                self._stopped.wait(0.05)
                next_t = time.monotonic()
                continue
            period = 1.0 / (self.fps * self.speed)
            next_t += period
            delay = next_t - time.monotonic()
            if delay > 0:
                self._stopped.wait(delay)
            elif delay < -0.25:  # far behind (slow render, or a pause): do not race to catch up
                next_t = time.monotonic()
            if not self.playing:
                continue
            try:
                self.set_frame((self.frame + 1) % self.n_frames)
            except Exception:
                print(f"studio ui: playback failed:\n{traceback.format_exc()}")
                self.playing = False
