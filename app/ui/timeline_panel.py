"""The timeline panel: the contact signal over time, the 3D contact cues with each window's deciding cue and
confidence (:mod:`app.ui.cue_plot`), the tongs' opening width and d1..d3, quality flags, the "robot" strip
(the frames the plan follows the hand on) and the pipeline's warnings. Every plot shares the page's one time
axis (the demonstration's frames; :mod:`app.ui.timebase` maps the robot's plan onto it): its marker is the
shown frame, the robot in 3D is at that frame's plan time.

Plots are images (:mod:`app.ui.plots`): drawn once per result, then only the frame marker is added per
frame. While a contact-window edit is being computed the "yours" strip already shows the edited windows.
"""

from __future__ import annotations

import numpy as np

from app.ui.cue_plot import cue_plot, cue_summary
from app.ui.draw import quality_flags
from app.ui.panel import Panel
from app.ui.plots import FLAG_LABELS, contact_plot, tongs_plot
from app.ui.timebase import follow_spans


def tongs_series(tongs) -> dict | None:
    """``{"opening width": [...], "d1": ..., "d2": ..., "d3": ...}`` (m) from an extraction's ``tongs``
    (a dict like ``TongsResult.to_json()`` or an object with those attributes), or None."""
    if tongs is None:
        return None
    get = (lambda k: tongs.get(k)) if isinstance(tongs, dict) else (lambda k: getattr(tongs, k, None))
    out = {}
    for key, name in (("opening_width", "opening width"), ("d1", "d1"), ("d2", "d2"), ("d3", "d3")):
        v = get(key)
        if v is not None:
            out[name] = [None if x is None else float(x) for x in np.asarray(v, dtype=object).tolist()]
    return out or None


class TimelinePanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Timeline")
        with self.folder:
            self.contact_image = gui.add_image(np.full((40, 480, 3), 255, np.uint8), format="jpeg", jpeg_quality=92)
            self.flags_text = gui.add_markdown("")
            self.cue_image = gui.add_image(np.full((40, 480, 3), 255, np.uint8), format="jpeg", jpeg_quality=92,
                                           visible=False)
            self.cue_text = gui.add_markdown("")
            self.tongs_image = gui.add_image(np.full((40, 480, 3), 255, np.uint8), format="jpeg", jpeg_quality=92,
                                            visible=False)
            self.warnings = gui.add_markdown("")
        self.plot = None
        self.tongs = None
        self.cues = None
        self.timings: dict[str, float] = {}

    def on_session(self, session) -> None:
        self.plot = self.tongs = self.cues = None
        self.cue_image.visible = False
        self.cue_text.content = ""
        self.flags_text.content = ""
        self.warnings.content = ""
        self.tongs_image.visible = False
        if session is not None:
            self._draw_plot(None, session.ann)

    def _draw_plot(self, result, ann) -> None:
        import time

        s = self.session
        if s is None:
            return
        t0 = time.perf_counter()
        ex = result.extraction if result is not None else None
        truth = s.gt.get("contact_windows") if s.gt else None
        user = ann.get("contact_windows")
        st = (result.settings.perception.contact if result is not None and result.settings is not None else None)
        threshold = st.threshold if st is not None else 0.3
        flags = None
        if ex is not None:
            flags = quality_flags(ex.hand_boxes, ex.object_boxes, ex.trajectory_world)
        used = user if user is not None else (ex.contact_windows if ex is not None else [])
        self.plot = contact_plot(s.n_frames, s.fps, ex.signals.get("overlap") if ex is not None else None, threshold,
                                 ex.signals.get("overlap_windows") if ex is not None else None,
                                 ex.detected_contact_windows if ex is not None else [], used, user is not None,
                                 truth, flags, robot=self._robot_spans(result))
        self.timings["plot_ms"] = (time.perf_counter() - t0) * 1000
        if flags is not None:
            parts = [f"{FLAG_LABELS[k]}: **{int(v.sum())}**" for k, v in flags.items()]
            self.flags_text.content = "Frames flagged · " + " · ".join(parts)

    @staticmethod
    def _robot_spans(result) -> list[tuple[int, int]] | None:
        """The frames the plan follows the hand on (the "robot" strip), or None without a plan."""
        plan = (result.stages.get("plan") if result is not None else None) or {}
        if plan.get("pending") or plan.get("error") or "times" not in plan:
            return None
        return follow_spans(plan)

    def on_plan(self, result) -> None:
        """A plan arrived after its result was drawn: the robot strip follows it."""
        self._draw_plot(result, result.annotations)
        self.on_frame(self.ctx.frame)

    def on_annotations(self, ann, shown) -> None:
        r = self.result
        if r is not None and ann.get("contact_windows") != r.annotations.get("contact_windows"):
            self._draw_plot(r, ann)  # show the edited windows before the new result arrives
            self.on_frame(self.ctx.frame)

    def on_result(self, result) -> None:
        s = self.session
        self._draw_plot(result, result.annotations)
        ex = result.extraction
        self._draw_cues(result)
        series = tongs_series(getattr(ex, "tongs", None)) if ex is not None else None
        if series:
            self.tongs = tongs_plot(s.n_frames, s.fps, series, result.windows)
            self.tongs_image.visible = True
        else:
            self.tongs = None
            self.tongs_image.visible = False
        lines = []
        for name, msg in result.errors.items():
            lines.append(f"- **{name} failed:** {msg}")
        for w in (ex.warnings if ex is not None else []):
            lines.append(f"- {w}")
        self.warnings.content = ("**Warnings**\n\n" + "\n".join(lines)) if lines else ""

    def _draw_cues(self, result) -> None:
        """The 3D model's cues and per-window cue / confidence (hidden for the box model)."""
        ex = result.extraction
        st = result.settings.perception.contact if result.settings is not None else None
        sig = ex.signals if ex is not None else {}
        self.cues = cue_plot(self.session.n_frames, self.session.fps, sig, st.touch_m if st else 0.02,
                             st.release_m if st else 0.035) if sig.get("gap_m") is not None else None
        self.cue_image.visible = self.cues is not None
        summary = cue_summary(sig) if self.cues is not None else ""
        self.cue_text.content = ("**Contacts (3D model)**\n\n" + summary) if summary else ""

    def on_frame(self, frame: int) -> None:
        if self.plot is not None:
            self.contact_image.image = self.plot.at(frame)
        if self.cues is not None:
            self.cue_image.image = self.cues.at(frame)
        if self.tongs is not None:
            self.tongs_image.image = self.tongs.at(frame)
