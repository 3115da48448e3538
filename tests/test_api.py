"""The REST API (FastAPI TestClient) over a store with one small session."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.api import create_app


class FakeView:
    def __init__(self):
        self.session_id = None
        self.opened = []

    def open_session(self, sid):
        self.opened.append(sid)
        self.session_id = sid


@pytest.fixture
def view():
    return FakeView()


@pytest.fixture
def client(store, view):
    return TestClient(create_app(store, view, viser_port=9999))


def test_landing_page_and_info(client):
    r = client.get("/")
    assert r.status_code == 200 and "text/html" in r.headers["content-type"]
    assert "/api/sessions" in r.text
    assert client.get("/static/style.css").status_code == 200
    assert client.get("/api/info").json()["viser_port"] == 9999


def test_list_and_get(client):
    r = client.get("/api/sessions")
    assert r.status_code == 200
    (s,) = r.json()
    assert s["id"] == "demo" and s["frames"] == 20 and s["ground_truth"] is True and s["task"] == "pick_place"
    r = client.get("/api/sessions/demo")
    assert r.status_code == 200
    assert r.json()["annotations"]["contact_windows"] == [[5, 12]]


def test_patch_merges(client, store):
    r = client.get("/api/sessions/demo/annotations")
    assert r.status_code == 200 and r.headers["etag"] == '"1"'
    r = client.patch("/api/sessions/demo/annotations", json={"contact_windows": [[2, 4]], "settings": {"a": 1}})
    assert r.status_code == 200, r.text
    r = client.patch("/api/sessions/demo/annotations", json={"settings": {"b": 2}})
    ann = r.json()
    assert ann["version"] == 3 and ann["settings"] == {"a": 1, "b": 2} and ann["contact_windows"] == [[2, 4]]
    assert ann["robot"] == "panda" and r.headers["etag"] == '"3"'
    assert store.annotations("demo") == ann


def test_if_match(client):
    assert client.patch("/api/sessions/demo/annotations", json={"robot": "ur5"}, headers={"If-Match": '"1"'}).status_code == 200
    r = client.patch("/api/sessions/demo/annotations", json={"robot": "panda"}, headers={"If-Match": '"1"'})
    assert r.status_code == 412 and "version 2" in r.json()["detail"]


@pytest.mark.parametrize("body", [{"nope": 1}, {"contact_windows": [[9, 3]]}, {"contact_windows": [[0, 99]]}, [1, 2],
                                  {"robot": "r2d2"}])
def test_bad_patch_is_422(client, body):
    r = client.patch("/api/sessions/demo/annotations", json=body)
    assert r.status_code == 422
    assert isinstance(r.json()["detail"], str) and r.json()["detail"]


def test_unknown_is_404(client):
    for method, url in (("get", "/api/sessions/nope"), ("get", "/api/sessions/nope/annotations"),
                        ("delete", "/api/sessions/nope"), ("post", "/api/sessions/nope/open")):
        r = getattr(client, method)(url)
        assert r.status_code == 404, (method, url)
        assert "nope" in r.json()["detail"]
    assert client.patch("/api/sessions/nope/annotations", json={"robot": "ur5"}).status_code == 404


@pytest.mark.parametrize("bad", ["%2E%2E", "..%2Fdemo", "%2E%2E%2F%2E%2E%2Fetc", ".hidden", "a.b", "-x", "x" * 65,
                                 "%20"])
def test_bad_ids_and_traversal_are_4xx(client, bad, store):
    for url in (f"/api/sessions/{bad}", f"/api/sessions/{bad}/annotations"):
        r = client.get(url)
        assert 400 <= r.status_code < 500, (url, r.status_code)
    r = client.delete(f"/api/sessions/{bad}")
    assert 400 <= r.status_code < 500
    assert store.ids() == ["demo"]


def test_bad_id_message(client):
    r = client.get("/api/sessions/a.b")
    assert r.status_code == 400 and "invalid session id" in r.json()["detail"]


def test_open_and_delete(client, view, store):
    r = client.post("/api/sessions/demo/open")
    assert r.status_code == 200 and view.opened == ["demo"]
    assert client.get("/api/info").json()["current_session"] == "demo"
    assert client.delete("/api/sessions/demo").status_code == 204
    assert client.get("/api/sessions").json() == []
    assert client.get("/api/sessions/demo").status_code == 404


# -- the viser page's Python side, without a browser -------------------------------------------------
class _UserEvent:
    """What viser passes to on_update for an edit made in a browser (``client`` set)."""

    client = object()
    client_id = 1


@pytest.fixture
def page(store):
    import socket

    import viser

    from app.ui.studio_page import StudioPage

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = viser.ViserServer(host="127.0.0.1", port=port, verbose=False)
    pg = StudioPage(server, store)
    assert pg.wait_idle(15)
    yield pg
    pg.close()
    server.stop()


def test_page_opens_and_renders(page):
    assert page.session_id == "demo" and page.n_frames == 20 and page.rendered_frame == 0
    assert page.frame_slider.max == 19 and len(page._window_sliders) == 1
    page.set_frame(7)
    assert page.wait_idle(5) and page.rendered_frame == 7
    assert page.image.image.shape == (120, 160, 3)
    assert "in contact" in page.status.content  # frame 7 is inside the ground-truth window 5-12
    page.set_frame(99)  # clamped
    assert page.wait_idle(5) and page.rendered_frame == 19


def test_page_follows_external_edits(page, store):
    store.patch("demo", {"contact_windows": [[2, 9]]})
    assert page.wait_idle(5)
    assert page._window_sliders[0].value == (2, 9) and page.ann["version"] == 2
    assert store.annotations("demo")["version"] == 2  # moving the slider from Python did not save again
    store.patch("demo", {"contact_windows": [[1, 3], [10, 15]]})
    assert page.wait_idle(5)
    assert [h.value for h in page._window_sliders] == [(1, 3), (10, 15)]
    assert "10–15" in page.windows_text.content


def test_page_saves_a_drag_once(page, store):
    import time

    from app.ui.studio_page import SAVE_QUIET_S

    h = page._window_sliders[0]
    for end in range(13, 19):  # a drag: six updates in quick succession
        h._impl.value = (5, end)
        page._on_window_slider(_UserEvent())
        time.sleep(0.02)
    assert page.wait_idle(5)
    assert "unsaved" in page.windows_text.content and store.annotations("demo")["version"] == 1
    time.sleep(SAVE_QUIET_S + 0.3)
    assert page.wait_idle(5)
    ann = store.annotations("demo")
    assert ann["version"] == 2 and ann["contact_windows"] == [[5, 18]]
    assert page.ann == ann and "unsaved" not in page.windows_text.content


def test_page_add_and_remove_window(page, store):
    page.set_frame(15)
    page._on_add_window(_UserEvent())
    assert page.wait_idle(5)
    assert store.annotations("demo")["contact_windows"] == [[5, 12], [15, 19]]
    assert len(page._window_sliders) == 2
    page.set_frame(8)
    page._on_remove_window(_UserEvent())
    assert page.wait_idle(5)
    assert store.annotations("demo")["contact_windows"] == [[15, 19]] and len(page._window_sliders) == 1


def test_page_switches_when_session_deleted(page, store, bundle_dir):
    store.create_from_bundle_folder("other", bundle_dir)
    assert page.wait_idle(5) and "other" in page.session_dropdown.options
    store.delete("demo")
    assert page.wait_idle(10) and page.session_id == "other"
    store.delete("other")
    assert page.wait_idle(10) and page.session_id is None and page.message.visible


# -- pure drawing helpers of app.ui ------------------------------------------------------------------
def test_trajectory_segments_colour_by_contact():
    import numpy as np

    from app.ui import CONTACT_COLOR, FREE_COLOR, trajectory_segments

    pts = np.c_[np.arange(6.0), np.zeros(6), np.zeros(6)]
    pts[4] = np.nan
    seg, col = trajectory_segments(pts, [[1, 3]])
    assert seg.shape == (3, 2, 3)  # 5 segments, the two touching the NaN point dropped
    assert [tuple(c[0]) for c in col] == [FREE_COLOR, CONTACT_COLOR, CONTACT_COLOR]


def test_depth_to_world_points_inverts_projection():
    import numpy as np

    from app.ui import depth_to_world_points
    from studio.transforms import apply, invert, look_at, project

    K = np.array([[100.0, 0, 40], [0, 100.0, 30], [0, 0, 1]])
    T_wc = look_at(np.array([0.3, -0.5, 0.8]), np.zeros(3))
    depth = np.full((60, 80), 0.9, np.float32)
    depth[:10] = np.nan
    rgb = np.zeros((60, 80, 3), np.uint8)
    pts, cols = depth_to_world_points(depth, rgb, K, T_wc, stride=4)
    assert len(pts) == 12 * 20 and cols.shape == (len(pts), 3)
    uv = project(K, apply(invert(T_wc), pts))
    assert np.allclose(uv / 4, np.round(uv / 4), atol=1e-4)  # back onto the sampled pixel grid


def test_draw_box_leaves_input_alone():
    import numpy as np

    from app.ui import HAND_COLOR, draw_box

    img = np.zeros((50, 60, 3), np.uint8)
    out = draw_box(img, [10, 10, 30, 40], HAND_COLOR, "hand")
    assert img.sum() == 0 and out.sum() > 0
    assert tuple(out[25, 10]) == HAND_COLOR
    assert draw_box(img, None, HAND_COLOR).sum() == 0 and draw_box(img, [5, 5, 5, 9], HAND_COLOR).sum() == 0


# -- app.serve ----------------------------------------------------------------------------------------
def _listening_socket():
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    return s


def test_start_refuses_a_busy_port(store):
    from app.serve import ServeError, start

    with _listening_socket() as busy:
        with pytest.raises(ServeError, match="in use"):
            start(store.root, port=busy.getsockname()[1], viser_port=0, sample=False)


def test_cli_serve_busy_port_exits_2(store, capsys):
    from app.cli import main

    with _listening_socket() as busy:
        rc = main(["serve", "--sessions", str(store.root), "--port", str(busy.getsockname()[1]), "--no-sample"])
    assert rc == 2
    assert "in use" in capsys.readouterr().err


def test_start_serves_and_reports_the_real_viser_port(store):
    import httpx

    from app.serve import start

    with _listening_socket() as taken, _listening_socket() as web:
        viser_port = taken.getsockname()[1]
        port = web.getsockname()[1]
        web.close()  # free again: uvicorn takes it
        run = start(store.root, port=port, viser_port=viser_port, sample=False)
        try:
            assert run.viser_port != viser_port  # viser moved on by itself; we report where
            r = httpx.get(f"{run.url}api/info", timeout=5)
            assert r.json()["viser_port"] == run.viser_port and r.json()["current_session"] == "demo"
            assert httpx.get(run.viser_url, timeout=5).status_code == 200
        finally:
            run.stop()
    assert not run.thread.is_alive()
