"""The base of the studio page's panels.

A panel builds its widgets in ``__init__`` and is then told, always on the page's UI worker thread:

* :meth:`Panel.on_session` a session was opened (or closed: None);
* :meth:`Panel.on_annotations` the annotations changed (``shown``: the widgets already show the change,
  e.g. a slider the user is dragging; do not move it back);
* :meth:`Panel.on_result` a new pipeline result (:class:`app.ui.controller.Result`) is ready;
* :meth:`Panel.on_frame` the shown frame changed (or must be redrawn), inside one ``server.atomic()``.

A panel is built with a :class:`app.ui.context.PageContext` (``self.ctx``), not with the page class:
widget callbacks run on viser's threads and only call ``self.controller.edit(...)`` or context methods
that queue work.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from app.ui.context import PageContext
    from app.ui.controller import Result, Session


def user_event(event: Any) -> bool:
    """True for a change a browser made; False for one made from Python (``handle.value = ...``)."""
    return getattr(event, "client", None) is not None


class Panel:
    def __init__(self, ctx: "PageContext"):
        self.ctx = ctx
        self.server = ctx.server
        self.gui = ctx.server.gui
        self.scene = ctx.server.scene
        self.controller = ctx.controller

    @property
    def session(self) -> "Session | None":
        return self.controller.session

    @property
    def result(self) -> "Result | None":
        r = self.controller.result
        s = self.controller.session
        return r if r is not None and s is not None and r.session_id == s.id else None

    def on_session(self, session: "Session | None") -> None:
        pass

    def on_annotations(self, ann: dict, shown: bool) -> None:
        pass

    def on_result(self, result: "Result") -> None:
        pass

    def on_frame(self, frame: int) -> None:
        pass
