"""The box-fix panel: type a hand or object box for the current frame; stored in
``annotations.box_overrides`` ({"hand" | "object": {frame: [x0, y0, x1, y1]}}, pixels).

A hand box replaces that frame's detection; object boxes are keyframes the object tracker starts from.
Both are inputs of the pipeline and survive every re-run (they are never written into detector output).

"Draw box in 3D view" moves the clicking browser's 3D view to the recording camera (position, orientation and
a field of view that shows the whole image) and waits for one rectangle dragged on the 3D canvas (viser's
rect-select); :mod:`app.ui.box_draw` maps it to image pixels, which are then set exactly as a typed box.
A second click while waiting cancels.
"""

from __future__ import annotations

import re
import threading

import numpy as np
import viser
import viser.transforms as vtf

from app.ui.box_draw import covering_fov, screen_rect_to_pixel_box
from app.ui.controller import frame_value
from app.ui.panel import Panel

KINDS = ("hand", "object")
DRAW_LABEL, CANCEL_LABEL = "Draw box in 3D view", "Cancel drawing"
MAX_VIEW_OFFSET_M = 0.02  # the 3D view must still sit this close to the recording camera when the box arrives


def parse_box(text: str) -> list[float]:
    """``"x0 y0 x1 y1"`` (spaces or commas, brackets allowed) -> 4 floats; ValueError with a hint otherwise."""
    parts = [p for p in re.split(r"[\s,;\[\]()]+", text.strip()) if p]
    try:
        box = [float(p) for p in parts]
    except ValueError:
        box = []
    if len(box) != 4:
        raise ValueError(f"type four pixel numbers 'x0 y0 x1 y1' (left top right bottom), got {text!r}")
    return box


def fmt_box(box) -> str:
    return " ".join(f"{v:.0f}" for v in box) if box is not None else "none"


class BoxesPanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Fix a box", expand_by_default=False)
        with self.folder:
            self.kind = gui.add_dropdown("Box", KINDS, initial_value="hand", hint="which box to fix on this frame")
            self.text = gui.add_text("x0 y0 x1 y1", initial_value="",
                                     hint="pixels of the full image: left top right bottom, e.g. 120 80 220 190")
            self.set_button = gui.add_button("Set box on this frame", icon=viser.Icon.CHECK)
            self.draw_button = gui.add_button(DRAW_LABEL, icon=viser.Icon.PENCIL,
                                              hint="look through the recording camera in the 3D view and drag the box there")
            self.clear_button = gui.add_button("Clear box on this frame", icon=viser.Icon.X)
            self.info = gui.add_markdown("")
        self.set_button.on_click(lambda _e: self._set())
        self.clear_button.on_click(lambda _e: self._clear())
        self.draw_button.on_click(lambda e: self.ctx.worker.submit("draw-box", lambda: self._draw_clicked(e.client)))
        self._lock = threading.Lock()
        self._drawing = None  # (client id, callback) while waiting for a rectangle
        self.last_drawn: list[float] | None = None  # the last drawn box, as mapped (before rounding)
        if self.ctx.client is None:   # a tab's own page closes with its tab
            self.server.on_client_disconnect(self._client_left)

    def _client_left(self, client) -> None:
        d = self._drawing
        if d is not None and d[0] == client.client_id:
            self.ctx.worker.submit("draw-box-left", self.cancel_drawing)

    # -- drawing a box in the 3D view -------------------------------------------------------
    @property
    def drawing(self) -> bool:
        """True while waiting for a rectangle dragged in the 3D view."""
        return self._drawing is not None

    def _draw_clicked(self, client) -> None:
        if self.drawing:
            self.cancel_drawing("**Drawing cancelled.**")
            return
        s = self.session
        if s is None:
            self.controller.show_message("**No box drawn:** open a session first.")
            return
        if client is None:
            return
        m = s.view_bundle.meta
        T = np.asarray(m.T_world_camera, dtype=np.float64)
        try:
            fov = covering_fov(m.K, m.width, m.height, client.camera.aspect)
        except (ValueError, AssertionError) as e:
            self.controller.show_message(f"**No box drawn:** {e}")
            return
        eye = T[:3, 3]
        with client.atomic():
            client.camera.position = tuple(eye)
            client.camera.look_at = tuple(eye + 0.5 * T[:3, 2])   # the optical axis (OpenCV +z)
            client.camera.up_direction = tuple(-T[:3, 1])          # image up (OpenCV -y)
            client.camera.fov = fov

        def on_rect(event) -> None:
            self.ctx.worker.submit("draw-box-rect", lambda: self._rect_arrived(event, on_rect))

        with self._lock:
            self._drawing = (client.client_id, on_rect)
            self.scene.on_rect_select()(on_rect)
        self.draw_button.label = CANCEL_LABEL
        kind = self.kind.value
        self.controller.show_message(
            f"**Drag a box over the {kind}** in the 3D view: it now looks through the recording camera "
            f"(frame {int(self.ctx.frame)}). Click *{CANCEL_LABEL}* to stop; *Reset view* (3D view) "
            "gives the orbit view back.")

    def cancel_drawing(self, message: str | None = None) -> None:
        """Stop waiting for a rectangle (removes the rect-select callback); ``message`` shown if given."""
        with self._lock:
            d, self._drawing = self._drawing, None
        if d is not None:
            self.scene.remove_rect_select_callback(d[1])
            self.draw_button.label = DRAW_LABEL
            if message:
                self.controller.show_message(message)

    def _rect_arrived(self, event, callback) -> None:
        with self._lock:
            d = self._drawing
        if d is None or d[1] is not callback:
            return  # cancelled meanwhile
        if event.client_id != d[0]:
            self.controller.show_message("**No box drawn:** draw it in the browser where you clicked "
                                         f"*{DRAW_LABEL}*.")
            return
        self.cancel_drawing()
        s = self.session
        if s is None:
            self.controller.show_message("**No box drawn:** the session was closed.")
            return
        m = s.view_bundle.meta
        T = np.asarray(m.T_world_camera, dtype=np.float64)
        cam = event.client.camera
        try:
            if float(np.linalg.norm(np.asarray(cam.position) - T[:3, 3])) > MAX_VIEW_OFFSET_M:
                raise ValueError(f"the 3D view moved away from the recording camera; click *{DRAW_LABEL}* again")
            R_camera_view = T[:3, :3].T @ vtf.SO3(np.asarray(cam.wxyz)).as_matrix()
            box = screen_rect_to_pixel_box(event.screen_min, event.screen_max, cam.fov, cam.aspect, m.K,
                                           m.width, m.height, R_camera_view)
        except ValueError as e:
            self.controller.show_message(f"**Box not set:** {e}")
            return
        self.last_drawn = box
        self.text.value = fmt_box(box)
        self._set()

    # -- typed boxes ---------------------------------------------------------------------------
    def _set(self) -> None:
        if self.session is None:
            self.controller.show_message("**Box not set:** open a session first.")
            return
        f, kind = int(self.ctx.frame), self.kind.value
        try:
            box = parse_box(self.text.value)
        except ValueError as e:
            self.controller.show_message(f"**Box not set:** {e}")
            return
        self.controller.edit({"box_overrides": {kind: {str(f): box}}}, label=f"{kind} box on frame {f}")

    def _clear(self) -> None:
        s = self.session
        if s is None:
            return
        f, kind = int(self.ctx.frame), self.kind.value
        if str(f) not in (s.ann.get("box_overrides") or {}).get(kind, {}):
            self.controller.show_message(f"Frame {f} has no {kind} box of yours to clear.")
            return
        self.controller.edit({"box_overrides": {kind: {str(f): None}}}, label=f"clear {kind} box on frame {f}")

    def on_session(self, session) -> None:
        self.cancel_drawing()

    def on_frame(self, frame: int) -> None:
        s = self.session
        if s is None:
            self.info.content = ""
            return
        over = s.ann.get("box_overrides") or {}
        r = self.result
        rows = []
        for kind in KINDS:
            mine = (over.get(kind) or {}).get(str(frame))
            det = frame_value(getattr(r.extraction, f"{kind}_boxes"), frame) if r is not None and r.extraction else None
            frames = sorted(int(k) for k in (over.get(kind) or {}))
            rows.append(f"| {kind} | {fmt_box(det)} | {fmt_box(mine) if mine else '–'} | "
                        f"{', '.join(map(str, frames)) or '–'} |")
        self.info.content = ("| on this frame | drawn | yours | your frames |\n|---|---|---|---|\n" + "\n".join(rows))

    def on_annotations(self, ann, shown) -> None:
        self.on_frame(self.ctx.frame)

    def on_result(self, result) -> None:
        self.on_frame(self.ctx.frame)
