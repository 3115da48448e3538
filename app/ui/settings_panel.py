"""The detection-settings panel: the perception parameters a user tunes most, each change saved at once
into ``annotations.settings`` (a partial :class:`studio.settings.Settings`) and followed by a re-extraction.

Only the stages that depend on a setting re-run (the stage cache): the threshold, median window, overlap
mode and refinement re-run the contact stage in milliseconds; a detector change re-runs detection.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

from app.ui.panel import Panel, user_event
from studio.settings import PerceptionSettings, parse_settings


@dataclass(frozen=True)
class Field:
    label: str
    path: tuple[str, str]                     # (section, field) under settings.perception
    kind: str                                 # slider | dropdown | checkbox
    options: dict[str, Any]
    hint: str
    to_setting: Callable[[Any], Any] = lambda v: v
    from_setting: Callable[[Any], Any] = lambda v: v


FIELDS = (
    Field("Threshold", ("contact", "threshold"), "slider", {"min": 0.05, "max": 0.95, "step": 0.01},
          "box overlap above which a frame is in contact", float, float),
    Field("Median window", ("contact", "median_window"), "slider", {"min": 1, "max": 31, "step": 2},
          "rolling-median window (frames) that keeps only sustained contact", int, int),
    Field("Overlap", ("contact", "overlap"), "dropdown", {"options": ("hand", "iou", "min")},
          "hand = intersection over the hand box, iou = over the union, min = over the smaller box"),
    Field("Refine ends", ("contact", "refine"), "checkbox", {},
          "move each window's ends to where the hand closes and opens",
          lambda v: "hand_shape" if v else "none", lambda v: v == "hand_shape"),
    Field("Smoothing window", ("trajectory", "smoothing_window"), "slider", {"min": 1, "max": 31, "step": 2},
          "Savitzky-Golay window (frames) of the 3D trajectory; 1 = none", int, int),
    Field("Hand detector", ("hands", "detector"), "dropdown",
          {"options": ("auto", "learned", "builtin", "imported", "mediapipe")},
          "auto: learned (fused with depth) when its models are installed, else builtin; learned: MediaPipe Hands' "
          "models; builtin: skin colour + depth; imported: a results file; mediapipe: a .task model you have"),
    Field("Object detector", ("objects", "detector"), "dropdown", {"options": ("builtin", "imported", "tag")},
          "builtin: prompt colour + depth + tracking; tag: the object's AprilTag; imported: a results file"),
)


def setting_value(perception: PerceptionSettings, path: tuple[str, str]) -> Any:
    return getattr(getattr(perception, path[0]), path[1])


class SettingsPanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        defaults = PerceptionSettings()
        self.handles: dict[tuple[str, str], Any] = {}
        self.folder = gui.add_folder("Detection settings", expand_by_default=False)
        with self.folder:
            for f in FIELDS:
                init = f.from_setting(setting_value(defaults, f.path))
                if f.kind == "slider":
                    h = gui.add_slider(f.label, initial_value=init, hint=f.hint, **f.options)
                elif f.kind == "dropdown":
                    h = gui.add_dropdown(f.label, f.options["options"], initial_value=init, hint=f.hint)
                else:
                    h = gui.add_checkbox(f.label, bool(init), hint=f.hint)
                h.on_update(lambda e, f=f: self._on_change(e, f))
                self.handles[f.path] = h
            self.defaults = gui.add_button("Default settings", hint="drop your detection settings")
            self.defaults.on_click(lambda _e: self.controller.edit({"settings": {"perception": None}},
                                                                   label="default settings"))

    def _on_change(self, event, f: Field) -> None:
        if not user_event(event) or self.session is None:
            return
        value = f.to_setting(self.handles[f.path].value)
        section, name = f.path
        shown = f"{value:.2f}" if isinstance(value, float) else str(value)
        self.controller.edit({"settings": {"perception": {section: {name: value}}}},
                             label=f"{f.label.lower()} {shown}", coalesce=f"setting-{section}-{name}", shown=True)

    def show(self, ann: dict) -> None:
        """Set the widgets from ``ann``'s settings (from Python: no edit is made)."""
        try:
            perception = parse_settings(ann.get("settings") or {}).perception
        except Exception:
            return
        for f in FIELDS:
            v = f.from_setting(setting_value(perception, f.path))
            h = self.handles[f.path]
            if h.value != v:
                h.value = v

    def on_session(self, session) -> None:
        if session is not None:
            self.show(session.ann)

    def on_annotations(self, ann, shown) -> None:
        if not shown:
            self.show(ann)
