"""The page's keyboard shortcuts: what each key does, and the action names the browser sends.

viser has no key events, so the served page carries a small script (``static/studio-page.js``, loaded by
:mod:`app.ui.client_page`) that listens for these keys (never while typing in an input, a text area, a
select or an editable element) and sends the action's name to ``POST /api/page/keys/{action}``
(:func:`app.api.page_routes`), which calls :func:`press`. The table here and the script's table are the
same list; ``tests/test_page_keys.py`` checks that.

=====================  ====================  =====================================================
key                    action                what it does
=====================  ====================  =====================================================
space                  ``play``              play / pause the one timeline (video, plots, robot)
left / right           ``prev`` / ``next``   one frame back / on (pauses playback)
shift + left / right   ``prev10``/``next10`` ten frames back / on
``[`` / ``]``          ``window-start`` /    the selected contact window starts / ends at this frame
                       ``window-end``        (:func:`app.ui.windows_panel.set_window_edge`)
ctrl+z / ctrl+shift+z  ``undo`` / ``redo``   undo / redo the last edit (also cmd on a Mac, ctrl+y)
=====================  ====================  =====================================================
"""

from __future__ import annotations

from typing import Callable, Protocol

from studio.errors import StudioError

STEPS = {"prev": -1, "next": 1, "prev10": -10, "next10": 10}
ACTIONS: dict[str, str] = {
    "play": "space: play / pause",
    "prev": "left: one frame back",
    "next": "right: one frame on",
    "prev10": "shift+left: ten frames back",
    "next10": "shift+right: ten frames on",
    "window-start": "[: the selected window starts at this frame",
    "window-end": "]: the selected window ends at this frame",
    "undo": "ctrl+z: undo",
    "redo": "ctrl+shift+z: redo",
}


class UnknownKeyAction(StudioError):
    """A key action the page does not know."""


class KeyTarget(Protocol):
    """What :func:`press` drives (the studio page)."""

    frame: int
    playing: bool

    def set_frame(self, frame: int) -> None: ...

    def toggle_play(self) -> None: ...


def press(page: KeyTarget, action: str, set_edge: Callable[[str], None], undo: Callable[[], None],
          redo: Callable[[], None]) -> None:
    """Do what key ``action`` (a name of :data:`ACTIONS`) does on ``page``; queued work only, returns at once.

    ``set_edge("start" | "end")``: the windows panel's edit; ``undo`` / ``redo``: the controller's.
    """
    if action not in ACTIONS:
        raise UnknownKeyAction(f"unknown key action {action!r}; use one of: {', '.join(ACTIONS)}")
    if action == "play":
        page.toggle_play()
    elif action in STEPS:
        if page.playing:
            page.toggle_play()   # a step means "look at this frame": stop moving on
        page.set_frame(int(page.frame) + STEPS[action])
    elif action == "window-start":
        set_edge("start")
    elif action == "window-end":
        set_edge("end")
    elif action == "undo":
        undo()
    else:
        redo()
