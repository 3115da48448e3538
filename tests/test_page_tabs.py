"""The tab registry (app/ui/tabs.py) and the page routes that name a tab, without a browser: a tab's page
is found by its token (also while it is still being built), keys go to that tab only, a closed tab's page is
closed, and the API says what to do when no tab or several are meant. The browser side is
tests/test_browser_tabs.py."""

from __future__ import annotations

import threading
from types import SimpleNamespace

import pytest
from fastapi.testclient import TestClient


class FakeServer:
    """The two hooks TabPages registers on a viser server, called by hand."""

    def __init__(self):
        self.connect, self.disconnect = [], []

    def on_client_connect(self, cb):
        self.connect.append(cb)

    def on_client_disconnect(self, cb):
        self.disconnect.append(cb)


class FakePage:
    """What the routes use of a page: press, open_at, open_session, the frame and session."""

    def __init__(self, client, token, started: threading.Event | None = None, release=None):
        self.client, self.tab = client, token
        self.session_id, self.frame, self.playing, self.closed = "demo", 0, False, False
        if started is not None:
            started.set()
            release.wait(10)

    def press(self, action):
        self.frame += {"next": 1, "prev": -1}.get(action, 0)

    def open_at(self, session, frame):
        self.session_id = session or self.session_id
        self.frame = frame if frame is not None else self.frame

    def open_session(self, session):
        self.session_id = session

    def close(self):
        self.closed = True


@pytest.fixture
def tabs(store):
    from app.ui.tabs import TabPages

    t = TabPages(FakeServer(), store, make_page=FakePage)
    yield t
    t.close()


def _connect(tabs, cid: int):
    tabs.server.connect[0](SimpleNamespace(client_id=cid))
    return tabs.pages()[-1]


def test_each_tab_has_its_page_and_keys_go_to_it(tabs, store):
    from app.api import create_app

    r = TestClient(create_app(store, tabs)).post("/api/page/keys/next")
    assert r.status_code == 409 and "no studio tab is open" in r.json()["detail"]
    a, b = _connect(tabs, 1), _connect(tabs, 2)
    assert a is not b and a.tab != b.tab and len(a.tab) == 32
    api = TestClient(create_app(store, tabs))
    assert api.post(f"/api/page/keys/next?tab={a.tab}").json()["frame"] == 1
    assert api.post(f"/api/page/keys/next?tab={a.tab}").json()["frame"] == 2
    assert b.frame == 0                                   # the other tab did not move
    r = api.post("/api/page/open", json={"tab": b.tab, "session": "demo", "frame": 7})
    assert r.status_code == 200 and b.frame == 7 and a.frame == 2
    # no tab named while two are open: a 409 saying how to name one; an unknown tab: a 404 saying reload
    r = api.post("/api/page/keys/next")
    assert r.status_code == 409 and "?tab=" in r.json()["detail"]
    r = api.post("/api/page/keys/next?tab=0123456789abcdef")
    assert r.status_code == 404 and "reload the page" in r.json()["detail"]
    assert api.get("/api/info").json()["current_session"] == "demo"
    # a closed tab's page is closed and forgotten; then one tab is left and needs no name
    tabs.server.disconnect[0](SimpleNamespace(client_id=1))
    assert a.closed and tabs.pages() == [b] and tabs.closed == 1
    assert api.post(f"/api/page/keys/next?tab={a.tab}").status_code == 404
    assert api.post("/api/page/keys/next").json()["frame"] == 8
    r = api.post("/api/sessions/demo/open")
    assert r.status_code == 200 and r.json()["tabs"] == 1


def test_a_tab_being_built_is_waited_for_and_one_that_left_meanwhile_is_closed(store):
    from app.ui.tabs import TabPages

    started, release = threading.Event(), threading.Event()
    made: list[FakePage] = []
    tokens: list[str] = []

    def make(client, token):
        tokens.append(token)      # the token is known (and in the browser) before the page is built
        made.append(FakePage(client, token, started, release))
        return made[-1]

    tabs = TabPages(FakeServer(), store, make_page=make)
    builder = threading.Thread(target=tabs.server.connect[0], args=(SimpleNamespace(client_id=5),))
    builder.start()
    assert started.wait(10)
    token = tokens[0]
    found: list = []
    finder = threading.Thread(target=lambda: found.append(tabs.page_for(token)))
    finder.start()                      # the token is in the browser before the page is done: page_for waits
    release.set()
    builder.join(10)
    finder.join(10)
    assert found == [made[0]]

    # the browser leaves while its page is built: the page is closed once built, never registered
    started.clear()
    release.clear()
    builder = threading.Thread(target=tabs.server.connect[0], args=(SimpleNamespace(client_id=6),))
    builder.start()
    assert started.wait(10)
    tabs.server.disconnect[0](SimpleNamespace(client_id=6))
    release.set()
    builder.join(10)
    assert made[1].closed and tabs.pages() == [made[0]]
    tabs.close()
    assert made[0].closed and tabs.pages() == []
