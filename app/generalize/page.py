"""The 3D generalisation view (viser): every demo's grasp-point path, the GMR mean with its covariance tube,
the mixture's Gaussians as ellipsoids; a checkbox per demo excludes it and the model refits live.

World frame z up, metres. In the object frame (:mod:`studio.dataset.object_frame`) every path is shown in
the reference demo's scene: its path relative to its own object and target, put back at the reference's
(so the spread seen is the spread the model learns). Tube and ellipsoids are drawn at 2 sigma.

Fitting runs on one thread of its own, never on viser's callback thread: a checkbox only records the demo
set and bumps a generation counter; the fit in progress polls it (:func:`studio.dataset.generalize.generalize`'s
``cancel``) and stops, and only the newest fit is drawn. A demo far from the others (the rule of
:mod:`studio.dataset.generalize`: RMS DTW distance to the GMR mean above median + 3.5 scaled MADs and 2 cm) is
drawn red with a label, marked in its checkbox and in the distance table.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import viser

from app.generalize.meshes import ellipsoid_mesh, tube_mesh
from studio.dataset.generalize import DemoPath, FitCancelled, GeneralizeSettings, MotionModel, generalize
from studio.dataset.object_frame import origin_curve
from studio.errors import StudioError

FAR = "⚠ far"
PALETTE = [(31, 119, 180), (44, 160, 44), (148, 103, 189), (23, 190, 207), (188, 189, 34), (140, 86, 75),
           (227, 119, 194), (127, 127, 127), (255, 187, 120), (152, 223, 138)]
FAR_COLOR, MEAN_COLOR, OFF_COLOR = (220, 30, 30), (255, 130, 0), (190, 190, 190)


class GeneralizeView:
    """The view of ``demos`` on ``server``. State read by tests: ``model`` (newest fit drawn), ``included``,
    ``fits`` (fits drawn), ``cancelled`` (fits stopped for a newer one), ``error`` (the last fit's problem)."""

    def __init__(self, server: viser.ViserServer, demos: list[DemoPath], settings: GeneralizeSettings | None = None,
                 task: str | None = None, notes: list[str] | None = None):
        self.server, self.demos, self.task, self.notes = server, demos, task, list(notes or [])
        self.settings = settings or GeneralizeSettings()
        self.included = {d.id: True for d in demos}
        self.model: MotionModel | None = None
        self.fits = self.cancelled = 0
        self.error: str | None = None
        self._gen = self._drawn = 0
        self._lock = threading.Lock()
        self._wake, self._stop = threading.Event(), threading.Event()
        self._nodes: list = []
        self._camera_set = False
        server.scene.set_up_direction("+z")
        self._build_gui()
        self._thread = threading.Thread(target=self._loop, name="generalize-fit", daemon=True)
        self._thread.start()
        self.request_fit()

    # -- GUI ---------------------------------------------------------------------------------------------
    def _build_gui(self) -> None:
        gui = self.server.gui
        gui.add_markdown(f"**Generalisation** · task `{self.task or '?'}` · {len(self.demos)} demos")
        self.status = gui.add_markdown("Fitting…")
        anchored = all(d.object_xyz is not None for d in self.demos)
        self.frame = gui.add_dropdown("Frame", ("world", "object") if anchored else ("world",),
                                      initial_value=self.settings.frame if anchored else "world",
                                      hint="object: paths relative to the object at the grasp, then the target")
        self.frame.on_update(lambda _e: self._set_frame(self.frame.value))
        self.checkboxes = {}
        with gui.add_folder("Demos (untick to exclude)"):
            for d in self.demos:
                cb = gui.add_checkbox(d.id, True, hint="include this demo in the fit")
                cb.on_update(lambda _e, i=d.id, c=cb: self.set_included(i, bool(c.value)))
                self.checkboxes[d.id] = cb
        self.table = gui.add_markdown("")
        if self.notes:
            gui.add_markdown("\n".join(f"- {n}" for n in self.notes))

    def set_included(self, demo_id: str, on: bool) -> None:
        """Include or exclude a demo and refit (returns at once)."""
        with self._lock:
            self.included[demo_id] = on
        self.request_fit()

    def _set_frame(self, frame: str) -> None:
        with self._lock:
            self.settings = self.settings.model_copy(update={"frame": frame})
        self.request_fit()

    def request_fit(self) -> None:
        """Ask for a fit of the included demos; a fit in progress is cancelled."""
        with self._lock:
            self._gen += 1
        self.status.content = "Fitting…"
        self._wake.set()

    def wait_idle(self, timeout: float = 60.0) -> bool:
        """True once the newest requested fit is drawn (or failed)."""
        end = time.monotonic() + timeout
        while self._drawn != self._gen and time.monotonic() < end:
            time.sleep(0.05)
        return self._drawn == self._gen

    def close(self) -> None:
        """Stop the fitting thread (a fit in progress is cancelled) and join it."""
        self._stop.set()
        self._wake.set()
        self._thread.join(30.0)

    # -- fitting thread ----------------------------------------------------------------------------------
    def _loop(self) -> None:
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                return
            with self._lock:
                gen, st = self._gen, self.settings
                demos = [d for d in self.demos if self.included[d.id]]
            try:
                model = generalize(demos, st, self.task, cancel=lambda g=gen: self._gen != g or self._stop.is_set())
            except FitCancelled:
                self.cancelled += 1
                continue
            except StudioError as e:
                model, self.error = None, str(e)
            except Exception as e:  # a bug must not kill the thread: shown, the view stays usable
                model, self.error = None, f"internal error {type(e).__name__}: {e}"
            if gen != self._gen:
                continue
            if model is not None:
                self.error = None
                self.model = model
                self.fits += 1
            self._draw(model, st)
            self._drawn = gen

    # -- drawing -----------------------------------------------------------------------------------------
    def _shown_path(self, d: DemoPath, model: MotionModel | None, frame: str) -> np.ndarray:
        first, p = d.observed()
        if frame == "object" and model is not None and model.object_xyz is not None:
            p = p - d.origins(first, len(p)) + origin_curve(len(p), d.windows, model.object_xyz, model.target_xyz,
                                                             first)
        return p

    def _draw(self, model: MotionModel | None, st: GeneralizeSettings) -> None:
        scene = self.server.scene
        for h in self._nodes:
            h.remove()
        self._nodes = []
        far = set(model.outliers) if model else set()
        with self.server.atomic():
            for i, d in enumerate(self.demos):
                p = self._shown_path(d, model, st.frame)
                on = self.included[d.id]
                color = FAR_COLOR if d.id in far else (PALETTE[i % len(PALETTE)] if on else OFF_COLOR)
                self._nodes.append(scene.add_spline_catmull_rom(f"/gen/demos/{i}", p[::2], color=color,
                                                                thickness=0.004 if on else 0.002))
                if d.id in far:
                    self._nodes.append(scene.add_label(f"/gen/far/{i}", f"{FAR}: {d.id}", position=p[len(p) // 2]))
            if model is not None:
                self._draw_model(model)
        self._update_gui(model)

    def _draw_model(self, model: MotionModel) -> None:
        scene = self.server.scene
        mean = model.world_mean()
        self._nodes.append(scene.add_spline_catmull_rom("/gen/mean", mean, color=MEAN_COLOR, thickness=0.008))
        v, f = tube_mesh(mean[::2], model.cov[::2])
        self._nodes.append(scene.add_mesh_simple("/gen/tube", v, f, color=MEAN_COLOR, opacity=0.25, side="double",
                                                 cast_shadow=False, receive_shadow=False))
        origins = model.origins()
        for k, (m, c) in enumerate(zip(model.means, model.covariances, strict=True)):
            frame = int(np.clip(round(m[0] * model.fps), 0, len(origins) - 1))
            v, f = ellipsoid_mesh(m[1:4] + origins[frame], c[1:4, 1:4])
            self._nodes.append(scene.add_mesh_simple(f"/gen/gaussians/{k}", v, f, color=(80, 160, 255), opacity=0.3,
                                                     cast_shadow=False, receive_shadow=False))
        if model.frame == "object":
            for name, xyz, col in (("object", model.object_xyz, (0, 170, 0)), ("target", model.target_xyz, (0, 90, 200))):
                self._nodes.append(scene.add_icosphere(f"/gen/{name}", radius=0.012, color=col, position=xyz))
                self._nodes.append(scene.add_label(f"/gen/{name}_label", f"reference {name}", position=xyz))
        if not self._camera_set:          # once: later fits keep the user's view
            c = mean.mean(axis=0)
            self.server.initial_camera.look_at = c
            self.server.initial_camera.position = c + np.array([0.10, -0.60, 0.42])
            self.server.scene.add_grid("/gen/grid", width=0.8, height=0.8, cell_size=0.05, section_size=0.25,
                                       position=(c[0], c[1], float(np.min(mean[:, 2])) - 0.02))
            self._camera_set = True

    def _update_gui(self, model: MotionModel | None) -> None:
        n_on = sum(self.included.values())
        if model is None:
            self.status.content = f"**Not fitted** ({n_on} demos included): {self.error}"
        else:
            self.status.content = (f"{len(model.ids)} demos in the {model.frame} frame, aligned by {model.align} onto "
                                   f"`{model.reference}`; BIC chose **{model.n_components}** Gaussians; mean "
                                   f"σ {np.mean(np.sqrt(np.trace(model.cov, axis1=1, axis2=2) / 3)) * 1000:.1f} mm "
                                   f"(fit {self.fits})")
        rows = ["| demo | RMS DTW to mean | |", "|---|---|---|"]
        for d in self.demos:
            dist = model.distances.get(d.id) if model else None
            mark = FAR if model and d.id in model.outliers else ("excluded" if not self.included[d.id] else "")
            rows.append(f"| {d.id} | {'' if dist is None else f'{dist * 100:.1f} cm'} | {mark} |")
            self.checkboxes[d.id].label = f"{d.id} {FAR}" if mark == FAR else d.id
        self.table.content = "\n".join(rows)
