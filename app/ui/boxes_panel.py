"""The box-fix panel: type a hand or object box for the current frame; stored in
``annotations.box_overrides`` ({"hand" | "object": {frame: [x0, y0, x1, y1]}}, pixels).

A hand box replaces that frame's detection; object boxes are keyframes the object tracker starts from.
Both are inputs of the pipeline and survive every re-run (they are never written into detector output).
"""

from __future__ import annotations

import re

import viser

from app.ui.controller import frame_value
from app.ui.panel import Panel

KINDS = ("hand", "object")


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
    def __init__(self, page):
        super().__init__(page)
        gui = self.gui
        self.folder = gui.add_folder("Fix a box", expand_by_default=False)
        with self.folder:
            self.kind = gui.add_dropdown("Box", KINDS, initial_value="hand", hint="which box to fix on this frame")
            self.text = gui.add_text("x0 y0 x1 y1", initial_value="",
                                     hint="pixels of the full image: left top right bottom, e.g. 120 80 220 190")
            self.set_button = gui.add_button("Set box on this frame", icon=viser.Icon.CHECK)
            self.clear_button = gui.add_button("Clear box on this frame", icon=viser.Icon.X)
            self.info = gui.add_markdown("")
        self.set_button.on_click(lambda _e: self._set())
        self.clear_button.on_click(lambda _e: self._clear())

    def _set(self) -> None:
        if self.session is None:
            return
        f, kind = int(self.page.frame), self.kind.value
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
        f, kind = int(self.page.frame), self.kind.value
        if str(f) not in (s.ann.get("box_overrides") or {}).get(kind, {}):
            self.controller.show_message(f"Frame {f} has no {kind} box of yours to clear.")
            return
        self.controller.edit({"box_overrides": {kind: {str(f): None}}}, label=f"clear {kind} box on frame {f}")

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
        self.on_frame(self.page.frame)

    def on_result(self, result) -> None:
        self.on_frame(self.page.frame)
