"""One studio page per browser tab: a :class:`app.ui.studio_page.StudioPage` built for each viser client.

viser builds a client's own GUI and scene through ``client.gui`` / ``client.scene``
(:class:`viser.ClientHandle`); :class:`TabPages` builds one page there in ``server.on_client_connect`` and
closes it in ``on_client_disconnect``, so every tab has its own session, frame, playback, controller and
threads, and nothing of a tab outlives it. What tabs share is the data: the session store (a tab on a
session sees the edits another tab saved there, live through the store's events).

Which tab is which: viser does not tell the server a client's URL, so each page puts a random token into
its own GUI (an invisible ``<span data-studio-tab=...>``, :func:`app.ui.client_page.token_html`). The page's script
(``static/studio-page.js``) reads it from the DOM and names it in every call (``?tab=`` on the keys,
``{"tab": ...}`` on ``/api/page/open``), and :meth:`TabPages.page_for` finds the page. A token is a
capability of one tab (unguessable, 16 random bytes), dropped with the tab.

Threads: viser runs connect / disconnect callbacks on its thread pool; building a page takes ~0.1-0.5 s and
closing one joins its threads, so both happen there, never in viser's event loop. The tabs share one
planning and one simulation thread (:class:`app.ui.plan_panel.PlanWorkers`): on two cores tabs queue
their plans instead of racing, and the per-thread IK solver (~80 MB of native memory) exists once.
"""

from __future__ import annotations

import secrets
import threading
import time
from typing import Any, Callable

from studio.errors import StudioError

BUILD_WAIT_S = 60.0   # s a route naming a tab waits for the tab's page to be built (its token is sent first)


class TabNotFound(StudioError):
    """No open tab has this token (closed, reloaded, or from another server)."""


class NoTab(StudioError):
    """A page route without a tab, and not exactly one tab open."""


class TabPages:
    """The pages of a viser server's tabs, by client id and by token.

    ``make_page(client, token)`` builds one page (default: :class:`app.ui.studio_page.StudioPage` on the
    client, ``session_id`` its first session); ``page_hooks`` are called with each new page (benchmarks and
    tests add controller stages there). ``opened`` counts the pages built, ``closed`` the pages closed.
    """

    def __init__(self, server, store, session_id: str | None = None,
                 make_page: Callable[[Any, str], Any] | None = None):
        from app.ui.plan_panel import PlanWorkers

        self.server = server
        self.store = store
        self.session_id = session_id
        self.page_hooks: list[Callable[[Any], None]] = []
        self.opened = 0
        self.closed = 0
        self.plan_workers = PlanWorkers()         # one planning and one simulation thread for every tab
        self._make = make_page or self._studio_page
        self._pages: dict[int, Any] = {}
        self._tokens: dict[str, int] = {}
        self._building: dict[str, int] = {}       # token -> client id of a page being built
        self._gone: set[int] = set()              # clients that left while their page was being built
        self._order: list[int] = []               # client ids, oldest first
        self._cv = threading.Condition()
        self._stopped = False
        server.on_client_connect(self._connect)
        server.on_client_disconnect(self._disconnect)

    def _studio_page(self, client, token: str):
        from app.ui.studio_page import StudioPage

        return StudioPage(client, self.store, session_id=self.session_id, tab=token, plan_workers=self.plan_workers)

    # -- viser callbacks (viser's thread pool) -------------------------------------------------
    def _connect(self, client) -> None:
        cid = client.client_id
        token = secrets.token_hex(16)
        with self._cv:
            if self._stopped:
                return
            self._building[token] = cid   # the token reaches the browser before the page is done: wait for it
        page = None
        try:
            page = self._make(client, token)
            for hook in list(self.page_hooks):
                hook(page)
        finally:
            with self._cv:
                self._building.pop(token, None)
                keep = page is not None and not self._stopped and cid not in self._gone
                self._gone.discard(cid)
                if keep:
                    self._pages[cid] = page
                    self._tokens[token] = cid
                    self._order.append(cid)
                    self.opened += 1
                self._cv.notify_all()
        if page is not None and not keep:
            page.close()

    def _disconnect(self, client) -> None:
        cid = client.client_id
        with self._cv:
            if cid in self._building.values():
                self._gone.add(cid)         # _connect closes the page once it is built
                return
            page = self._pages.pop(cid, None)
            if page is None:
                return
            self._order.remove(cid)
            self._tokens = {t: c for t, c in self._tokens.items() if c != cid}
        page.close()
        with self._cv:
            self.closed += 1
            self._cv.notify_all()

    # -- lookups (any thread) ------------------------------------------------------------------
    def pages(self) -> list:
        """The open tabs' pages, oldest first."""
        with self._cv:
            return [self._pages[c] for c in self._order]

    def page_for(self, token: str | None):
        """The page of the tab with ``token``; without a token, the one open tab (else :class:`NoTab`)."""
        with self._cv:
            if token:
                end = time.monotonic() + BUILD_WAIT_S
                while str(token) in self._building and time.monotonic() < end:
                    self._cv.wait(end - time.monotonic())
                cid = self._tokens.get(str(token))
                if cid is None:
                    raise TabNotFound(f"no open studio tab {str(token)[:12]!r}… (closed or reloaded); reload the "
                                      "page")
                return self._pages[cid]
            n = len(self._order)
            if n == 1:
                return self._pages[self._order[0]]
        if n == 0:
            raise NoTab("no studio tab is open; open /studio in a browser")
        raise NoTab(f"{n} studio tabs are open: name one with ?tab= (the page's script sends its token)")

    def newest(self, timeout: float = 0.0):
        """The most recently connected tab's page, waiting up to ``timeout`` s for one (None: no tab)."""
        end = time.monotonic() + timeout
        with self._cv:
            while not self._order:
                left = end - time.monotonic()
                if left <= 0 or self._stopped:
                    return None
                self._cv.wait(left)
            return self._pages[self._order[-1]]

    def wait_count(self, n: int, timeout: float = 30.0) -> bool:
        """Block until exactly ``n`` tabs are open (True) or ``timeout`` s passed (False)."""
        end = time.monotonic() + timeout
        with self._cv:
            while len(self._order) != n:
                left = end - time.monotonic()
                if left <= 0:
                    return False
                self._cv.wait(left)
            return True

    # -- what the API reads of "the page" --------------------------------------------------------
    @property
    def current_session(self) -> str | None:
        """The newest tab's session (``/api/info``); without a tab, the session a new tab opens first."""
        p = self.newest()
        if p is not None:
            return p.session_id
        ids = self.store.ids()
        return self.session_id if self.session_id in ids else (ids[0] if ids else None)

    def open_session(self, session_id: str, token: str | None = None) -> int:
        """Show ``session_id`` in the tab with ``token``, or in every open tab; returns how many tabs."""
        pages = [self.page_for(token)] if token else self.pages()
        for p in pages:
            p.open_session(session_id)
        return len(pages)

    def close(self) -> None:
        """Close every tab's page (the server is stopping); tabs connecting afterwards get none."""
        with self._cv:
            self._stopped = True
            pages = list(self._pages.values())
            self._pages.clear()
            self._tokens.clear()
            self._order.clear()
            self._cv.notify_all()
        for p in pages:
            p.close()
        self.plan_workers.stop()
