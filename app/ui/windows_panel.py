"""The contact-window panel: the windows in use, a start/end slider per window, add, delete, reset.

User windows are annotations (``contact_windows``) and override the detected ones; with none
(``null``) the sliders show the detected windows, and moving one turns them all into user windows.
"Reset to detected" sets ``contact_windows`` back to null. Every change is saved at once; one drag is one
undo step (the store coalesces it).
"""

from __future__ import annotations

import time

import viser

from app.ui.panel import Panel, user_event
from app.ui.timebase import fmt_s

ADD_LENGTH_S = 0.5  # a window added at the current frame lasts this long (clipped at the next window)


def set_window_edge(windows: list[list[int]], frame: int, edge: str) -> tuple[list[list[int]], int]:
    """The windows with one window's start (``edge="start"``, key ``[``) or end (``"end"``, key ``]``) moved
    to ``frame``, and that window's index.

    The window moved (the *selected* window) is the one holding ``frame``; else for a start the next window
    after the frame (it grows back to it), for an end the previous one (it grows on to it), so a window
    never crosses a neighbour. Raises ``ValueError`` with the message to show when there is none.
    """
    ws = sorted([int(a), int(b)] for a, b in windows)
    f = int(frame)
    k = next((i for i, (a, b) in enumerate(ws) if a <= f <= b), None)
    if k is None and edge == "start":
        k = next((i for i, (a, _) in enumerate(ws) if a > f), None)
        if k is None:
            raise ValueError(f"no contact window starts after frame {f}; press ] to end the previous one there, "
                             "or add a window")
    elif k is None:
        k = next((i for i in range(len(ws) - 1, -1, -1) if ws[i][1] < f), None)
        if k is None:
            raise ValueError(f"no contact window ends before frame {f}; press [ to start the next one there, "
                             "or add a window")
    ws[k][0 if edge == "start" else 1] = f
    return ws, k


class WindowsPanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Contact windows")
        with self.folder:
            self.summary = gui.add_markdown("", order=0.0)
            self.add_button = gui.add_button("Add window at frame", icon=viser.Icon.PLUS, order=1000.0,
                                             hint="a new contact window starting at the current frame")
            self.delete_button = gui.add_button("Delete window at frame", icon=viser.Icon.TRASH, order=1001.0,
                                                hint="remove the window holding the current frame")
            self.reset_button = gui.add_button("Reset to detected", icon=viser.Icon.REFRESH, order=1002.0,
                                               hint="drop your windows and use the detected ones again")
        self.add_button.on_click(lambda e: self._add())
        self.delete_button.on_click(lambda e: self._delete())
        self.reset_button.on_click(lambda e: self.controller.edit({"contact_windows": None},
                                                                  label="reset windows to detected"))
        self.sliders: list = []
        self._dragging_until = 0.0  # the user moved a slider just now: do not move it from here

    # -- state -------------------------------------------------------------------------------
    def user_windows(self) -> list[list[int]] | None:
        s = self.session
        return None if s is None else s.ann.get("contact_windows")

    def shown_windows(self) -> list[list[int]]:
        """What the sliders show: the user's windows, else the detected ones of the newest result."""
        user = self.user_windows()
        if user is not None:
            return [list(w) for w in user]
        r = self.result
        return [list(w) for w in r.extraction.detected_contact_windows] if r is not None and r.extraction else []

    # -- widgets -----------------------------------------------------------------------------
    def _sync_sliders(self, force: bool = False) -> None:
        s = self.session
        windows = self.shown_windows() if s is not None else []
        hi = max(1, (s.n_frames - 1) if s is not None else 1)
        if len(windows) != len(self.sliders) or force:
            for h in self.sliders:
                h.remove()
            self.sliders = []
            with self.folder:
                for k, (a, b) in enumerate(windows):
                    h = self.gui.add_multi_slider(
                        f"Window {k + 1}", min=0, max=hi, step=1, initial_value=(int(min(a, hi)), int(min(b, hi))),
                        min_range=0, order=10.0 + k, hint="first and last frame of this contact (inclusive)")
                    h.on_update(lambda e, k=k: self._on_slider(e, k))
                    self.sliders.append(h)
        elif time.monotonic() >= self._dragging_until:
            for h, (a, b) in zip(self.sliders, windows):
                if tuple(int(v) for v in h.value) != (int(a), int(b)):
                    h.value = (int(a), int(b))  # fires on_update without a client: ignored
        self._update_summary()

    def _update_summary(self) -> None:
        s = self.session
        if s is None:
            self.summary.content = ""
            return
        r = self.result
        user = self.user_windows()
        used = user if user is not None else (r.extraction.contact_windows if r is not None and r.extraction else [])
        source = "yours" if user is not None else "detected"
        pending = r is None or r.version < s.ann.get("version", 0)
        lines = [f"**{len(used)} contact window{'s' if len(used) != 1 else ''} in use** ({source}"
                 + ("; updating…" if pending else "") + ")"]
        cues = {} if user is not None or r is None or r.extraction is None else {
            tuple(c["window"]): c for c in (r.extraction.signals.get("window_cues") or [])}
        for k, (a, b) in enumerate(used):
            c = cues.get((a, b))
            why = "" if c is None or c.get("confidence") is None else \
                f" · {c['kind']} by *{c['cue']}*, confidence {c['confidence']:.2f}"
            lines.append(f"{k + 1}. frames **{a}–{b}** ({fmt_s(a, s.fps)} – {fmt_s(b, s.fps)}){why}")
        if not used:
            lines.append("No contact found: add a window at the current frame, or change the detection settings.")
        extra = []
        if r is not None and r.extraction is not None:
            det = r.extraction.detected_contact_windows
            extra.append("detected: " + (", ".join(f"{a}–{b}" for a, b in det) if det else "none"))
        if s.gt and s.gt.get("contact_windows") is not None:
            extra.append("truth: " + (", ".join(f"{a}–{b}" for a, b in s.gt["contact_windows"]) or "none"))
        if extra:
            lines.append("\n" + " · ".join(extra))
        self.summary.content = "\n".join(lines)

    # -- events ------------------------------------------------------------------------------
    def _on_slider(self, event, k: int) -> None:
        if not user_event(event) or self.session is None:
            return
        self._dragging_until = time.monotonic() + 1.0
        windows = [[int(h.value[0]), int(h.value[1])] for h in self.sliders]
        self.controller.edit({"contact_windows": windows}, label=f"move window {k + 1}", coalesce=f"window-{k}",
                             shown=True)

    def _add(self) -> None:
        s = self.session
        if s is None:
            return
        f = int(self.ctx.frame)
        windows = self.shown_windows()
        if any(a <= f <= b for a, b in windows):
            self.controller.show_message(f"Frame {f} is inside a window already; move to a free frame to add one.")
            return
        nxt = min([a for a, _ in windows if a > f], default=s.n_frames)
        end = min(nxt - 1, f + max(1, int(round(ADD_LENGTH_S * s.fps))), s.n_frames - 1)
        self.controller.edit({"contact_windows": sorted(windows + [[f, end]])}, label=f"add window at {f}")

    def _delete(self) -> None:
        s = self.session
        if s is None:
            return
        f = int(self.ctx.frame)
        windows = self.shown_windows()
        keep = [w for w in windows if not (w[0] <= f <= w[1])]
        if len(keep) == len(windows):
            self.controller.show_message(f"No window holds frame {f}; move into the window to delete it.")
            return
        self.controller.edit({"contact_windows": keep}, label=f"delete window at {f}")

    def set_edge(self, edge: str) -> None:
        """Keys ``[`` / ``]``: the selected window's start / end at the current frame (see
        :func:`set_window_edge`) of the windows as stored (the user's, else the detected); one undo step."""
        if self.session is None:
            return
        f = int(self.ctx.frame)
        r = self.result
        detected = [list(w) for w in r.extraction.detected_contact_windows] if r is not None and r.extraction else []

        def make(ann: dict) -> tuple[dict, str]:   # on the save worker: sees the key pressed just before
            user = ann.get("contact_windows")
            windows, k = set_window_edge(user if user is not None else detected, f, edge)
            return {"contact_windows": windows}, f"window {k + 1} {edge} at frame {f}"

        self.controller.edit_from(make)

    # -- panel hooks -------------------------------------------------------------------------
    def on_session(self, session) -> None:
        self._sync_sliders(force=True)

    def on_annotations(self, ann, shown) -> None:
        if shown:
            self._update_summary()
        else:  # undo, REST, a refused edit: the stored value wins over a drag
            self._dragging_until = 0.0
            self._sync_sliders()

    def on_result(self, result) -> None:
        self._sync_sliders()
