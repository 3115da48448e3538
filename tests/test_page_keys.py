"""The page's keys and links through the routes the page's script calls (a real StudioPage, no browser; the
browser side is in tests/test_browser_page.py): /api/page/keys/{action}, /api/page/open, /studio."""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from app.ui.windows_panel import set_window_edge

STATIC = Path(__file__).resolve().parents[1] / "static"


def _wait(cond, timeout=30.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.02)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def page_client(store):
    import contextlib
    import io

    import viser

    from app.api import create_app
    from app.ui.studio_page import StudioPage

    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    pg = StudioPage(server, store)
    assert pg.controller.wait_result(timeout=60) is not None
    client = TestClient(create_app(store, pg, viser_port=int(server.get_port())))
    yield pg, client
    pg.close()
    server.stop()


def test_set_window_edge_moves_the_selected_window_and_never_crosses_a_neighbour():
    ws = [[5, 10], [20, 30]]
    assert set_window_edge(ws, 7, "start") == ([[7, 10], [20, 30]], 0)    # inside: that window
    assert set_window_edge(ws, 15, "start") == ([[5, 10], [15, 30]], 1)   # in a gap: the next one grows back
    assert set_window_edge(ws, 15, "end") == ([[5, 15], [20, 30]], 0)     # ... or the previous one grows on
    assert set_window_edge(ws, 25, "end") == ([[5, 10], [20, 25]], 1)
    with pytest.raises(ValueError, match=r"no contact window starts after frame 31; press \]"):
        set_window_edge(ws, 31, "start")
    with pytest.raises(ValueError, match=r"no contact window ends before frame 2; press \["):
        set_window_edge(ws, 2, "end")
    assert ws == [[5, 10], [20, 30]]  # not changed in place


def test_the_script_and_the_page_know_the_same_key_actions():
    from app.ui.keys import ACTIONS

    js = (STATIC / "studio-page.js").read_text()
    listed = re.search(r"const ACTIONS = \[([^\]]*)\]", js).group(1)
    assert [a.strip().strip('"') for a in listed.split(",")] == list(ACTIONS)


def test_keys_step_play_and_undo_through_the_route(page_client, store):
    pg, client = page_client
    n = pg.n_frames
    assert n == 20

    def key(action):
        r = client.post(f"/api/page/keys/{action}")
        assert r.status_code == 200, r.text
        return r.json()

    assert key("next")["frame"] == 1
    assert key("next10")["frame"] == 11
    assert key("next10")["frame"] == n - 1          # clamped, no wrap-around
    assert key("prev10")["frame"] == n - 11
    pg.set_frame(0)
    assert key("prev")["frame"] == 0
    assert key("play")["playing"] is True
    _wait(lambda: pg.frame > 0, 10, "playback to move the frame")
    assert key("next")["playing"] is False          # a step pauses playback
    r = client.post("/api/page/keys/jump")
    assert r.status_code == 404 and "use one of: play, prev" in r.json()["detail"]

    # [ and ] on the selected window, then undo / redo: each one undo step with its label
    ann = store.patch("demo", {"contact_windows": [[5, 10]]})
    _wait(lambda: pg.session.ann["version"] == ann["version"], 10, "the page to see the windows")
    pg.set_frame(3)
    key("window-start")
    _wait(lambda: store.annotations("demo")["contact_windows"] == [[3, 10]], 10, "[ to start the window at 3")
    pg.set_frame(14)
    key("window-end")
    _wait(lambda: store.annotations("demo")["contact_windows"] == [[3, 14]], 10, "] to end the window at 14")
    assert store.history("demo")["undo"][-1] == "window 1 end at frame 14"
    key("undo")
    _wait(lambda: store.annotations("demo")["contact_windows"] == [[3, 10]], 10, "undo")
    key("redo")
    _wait(lambda: store.annotations("demo")["contact_windows"] == [[3, 14]], 10, "redo")
    # [ then ] at once: the second sees the first's edit (computed on the save worker, in order)
    ann = store.patch("demo", {"contact_windows": [[5, 10]]})
    _wait(lambda: pg.session.ann["version"] == ann["version"], 10, "the page to see the windows")
    pg.set_frame(2)
    key("window-start")
    pg.set_frame(13)
    key("window-end")
    _wait(lambda: store.annotations("demo")["contact_windows"] == [[2, 13]], 10, "[ and ] back to back")
    assert store.history("demo")["undo"][-2:] == ["window 1 start at frame 2", "window 1 end at frame 13"]
    pg.set_frame(18)
    key("window-start")       # nothing starts after 18: a message on the page, no edit
    _wait(lambda: "no contact window starts after frame 18" in (pg.controller.message or ""), 10, "the message")
    assert store.annotations("demo")["contact_windows"] == [[2, 13]]


def test_open_at_a_frame_and_bad_links(page_client, store):
    pg, client = page_client
    r = client.post("/api/page/open", json={"session": "demo", "frame": "12"})
    assert r.status_code == 200, r.text
    _wait(lambda: pg.frame == 12 and pg.rendered_frame == 12, 20, "frame 12 shown")
    r = client.post("/api/page/open", json={"session": "demo", "frame": "twelve"})
    assert r.status_code == 422 and "frame must be a whole number" in r.json()["detail"]
    r = client.post("/api/page/open", json={"session": "nope", "frame": 1})
    assert r.status_code == 404 and "nope" in r.json()["detail"]
    r = client.post("/api/page/open", json={"frame": 99})     # the shown session, clamped to its last frame
    assert r.status_code == 200
    _wait(lambda: pg.frame == pg.n_frames - 1, 10, "the last frame")
    assert client.get("/api/page").json()["frame"] == pg.n_frames - 1


def test_studio_route_serves_viser_client_with_the_page_script(page_client):
    pg, client = page_client
    r = client.get("/studio?session=demo&frame=3", follow_redirects=False)
    assert r.status_code == 307
    loc = r.headers["location"]
    assert "session=demo" in loc and "frame=3" in loc and "websocket=ws" in loc
    r = client.get(loc)
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert r.text.count('<script src="/static/studio-page.js"></script></head>') == 1
    assert "Viser client" in r.text and len(r.text) > 100_000   # viser's own built client, inline
    assert client.get("/static/studio-page.js").status_code == 200


def test_page_routes_without_a_page_say_so(store):
    from app.api import create_app

    client = TestClient(create_app(store, None, viser_port=None))
    r = client.post("/api/page/keys/play")
    assert r.status_code == 503 and "studio serve" in r.json()["detail"]
