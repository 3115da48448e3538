"""Sending one update of the page as two batches: its GUI changes first, then its 3D scene changes.

Why: viser's browser client applies a batch that touches only the GUI at once, but a batch with any scene
message waits for the next 3D frame and is applied at its start; the GUI part of that batch then enters
the page only after the frame has been drawn and is painted with the frame after it. In software WebGL a
3D frame holds the page's main thread for 100-250 ms, so a mixed batch shows its text two frames after it
arrives. Sent GUI-first, the text enters the page as soon as it arrives and is painted with the very
frame that draws the scene changes (they arrive a moment later, before that frame starts): the panels'
numbers and the 3D view change together, one frame earlier.

This is the page's one adapter over viser internals (viser has no public hook to order a batch), kept in
this module only and written against the pinned ``viser==1.1.1``: the instance method ``queue_message`` of
the websocket server (a page of the whole server) or of a tab's websocket connection (a tab's own page,
``ClientHandle._websock_connection``), shadowed on the instance inside a block and restored after; its
message buffer's ``message_counter`` / ``generator_cursors`` (to wait until a batch was taken) and the
message class names in ``_GUI_ONLY``. :func:`missing_internals` lists what of that a viser lacks; ``tests/test_ui_imports.py``
fails when an upgrade changes them, and :func:`gui_first` then falls back to one plain ``server.atomic()``
batch (correct, one frame slower), never to an error.
"""

from __future__ import annotations

import contextlib
import threading
import time
from typing import Any, Iterator

_GUI_ONLY = {"GuiUpdateMessage", "GuiRemoveMessage", "GuiModalMessage", "GuiCloseModalMessage", "GuiPanelMessage",
             "GuiPanelRemoveMessage", "GuiSetPanelCollapsedMessage", "GuiSetPanelHeightMessage",
             "GuiSetPanelPositionMessage", "GuiSetPanelWidthMessage", "SetGuiPanelLabelMessage",
             "NotificationShowMessage", "NotificationUpdateMessage", "RemoveNotificationMessage"}
_locks: dict[int, threading.RLock] = {}   # per message handler: one held block at a time (the UI worker;
_locks_guard = threading.Lock()           # playback poses wait, in order); tabs do not wait for one another


def _lock_of(ws) -> threading.RLock:
    with _locks_guard:
        return _locks.setdefault(id(ws), threading.RLock())


def is_gui_only(message: Any) -> bool:
    """True for a message the browser applies without a 3D frame (the client's own rule: the GUI
    component messages and the GUI update / remove / panel / notification messages)."""
    name = type(message).__name__
    if name in _GUI_ONLY:
        return True
    try:
        from viser._messages import _CreateGuiComponentMessage

        return isinstance(message, _CreateGuiComponentMessage)
    except ImportError:  # pragma: no cover - another viser layout: keep the order
        return False


def _websock(server) -> Any:
    """The viser message handler behind ``server``: a ``ViserServer``'s websocket server, or a browser tab's
    (``ClientHandle``) websocket connection (read from the instance dict: a handle's compatibility shim
    answers unknown names with warnings)."""
    d = getattr(server, "__dict__", None) or {}
    return d.get("_websock_server") or d.get("_websock_connection")


def _buffer(ws) -> Any:
    """The message buffer ``ws`` queues into: the broadcast buffer of a server, the client's own of a tab."""
    get = getattr(ws, "get_message_buffer", None)
    return get() if callable(get) else None


def missing_internals(server) -> list[str]:
    """The viser internals :func:`gui_first` relies on that ``server`` does not have (empty: all there)."""
    import viser._messages as vm

    out = []
    ws = _websock(server)
    if ws is None:
        return ["ViserServer._websock_server"]
    if not callable(getattr(type(ws), "queue_message", None)):
        out.append("WebsockServer.queue_message")
    buf = _buffer(ws)
    if buf is None or not hasattr(buf, "message_counter") or not hasattr(buf, "generator_cursors"):
        out.append("WebsockServer.get_message_buffer().message_counter/generator_cursors")
    out += [f"viser._messages.{n}" for n in sorted(_GUI_ONLY) if not hasattr(vm, n)]
    if not hasattr(vm, "_CreateGuiComponentMessage"):
        out.append("viser._messages._CreateGuiComponentMessage")
    return out


_checked: dict[int, bool] = {}


def _usable(server) -> bool:
    key = id(server)
    if key not in _checked:
        _checked[key] = not missing_internals(server)
    return _checked[key]


def split_gui_scene(messages: list) -> tuple[list, list]:
    """(GUI-only messages, the others), each in its original order."""
    gui = [m for m in messages if is_gui_only(m)]
    rest = [m for m in messages if not is_gui_only(m)]
    return gui, rest


def _wait_taken(ws, timeout_s: float = 0.03) -> None:
    """Wait (at most ``timeout_s``) until every connected browser's sender has taken the messages queued so
    far into a window: messages queued after that go out in a websocket frame of their own (viser sends
    whatever is queued when its sender wakes, up to 128 messages)."""
    buf = _buffer(ws)
    if buf is None or not hasattr(buf, "generator_cursors"):
        return
    upto = buf.message_counter - 1
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        cursors = list(buf.generator_cursors.values())
        if all(c >= upto for c in cursors):
            return
        time.sleep(0.0005)


@contextlib.contextmanager
def gui_first(server) -> Iterator[None]:
    """Hold every broadcast message queued inside the block; on exit send the GUI-only ones as one atomic
    batch, flush, then the scene ones as another (see the module docstring). Re-entrant: an inner block
    joins the outer one. Without the internals it needs (:func:`missing_internals`): one atomic batch."""
    if not _usable(server):
        with server.atomic():
            yield
        return
    ws = _websock(server)
    with _lock_of(ws):
        if getattr(ws, "_studio_held", None) is not None:   # nested: the outer block sends
            yield
            return
        held: list = []
        had = "queue_message" in ws.__dict__                 # e.g. a benchmark's message tracer
        prev = ws.__dict__.get("queue_message")
        send = ws.queue_message
        ws._studio_held = held
        ws.queue_message = held.append
        try:
            yield
        finally:
            if had:
                ws.queue_message = prev
            else:
                del ws.queue_message
            ws._studio_held = None
            gui, scene = split_gui_scene(held)
            if gui:
                with server.atomic():
                    for m in gui:
                        send(m)
                if scene:
                    server.flush()
                    _wait_taken(ws)
            if scene:
                with server.atomic():
                    for m in scene:
                        send(m)
