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
    assert r.json()["annotations"]["contact_windows"] is None  # detected windows until the user sets some
    assert r.json()["history"] == {"undo": [], "redo": []}


def test_patch_merges(client, store):
    r = client.get("/api/sessions/demo/annotations")
    assert r.status_code == 200 and r.headers["etag"] == '"1"'
    a = {"perception": {"contact": {"threshold": 0.4}}}
    r = client.patch("/api/sessions/demo/annotations", json={"contact_windows": [[2, 4]], "settings": a})
    assert r.status_code == 200, r.text
    r = client.patch("/api/sessions/demo/annotations", json={"settings": {"perception": {"trajectory": {"smoothing_window": 5}}}})
    ann = r.json()
    assert ann["version"] == 3 and ann["contact_windows"] == [[2, 4]]
    assert ann["settings"] == {"perception": {"contact": {"threshold": 0.4}, "trajectory": {"smoothing_window": 5}}}
    assert ann["robot"] == "panda" and r.headers["etag"] == '"3"'
    assert store.annotations("demo") == ann


def test_if_match(client):
    assert client.patch("/api/sessions/demo/annotations", json={"robot": "ur5"}, headers={"If-Match": '"1"'}).status_code == 200
    r = client.patch("/api/sessions/demo/annotations", json={"robot": "panda"}, headers={"If-Match": '"1"'})
    assert r.status_code == 412 and "version 2" in r.json()["detail"]


@pytest.mark.parametrize("body", [{"nope": 1}, {"contact_windows": [[9, 3]]}, {"contact_windows": [[0, 99]]}, [1, 2],
                                  {"robot": "r2d2"}, {"settings": {"perception": {"contact": {"threshold": 3}}}},
                                  {"box_overrides": {"hand": {"2": [9, 9, 1, 1]}}}, {"camera": {"K": 1}}])
def test_bad_patch_is_422(client, body):
    r = client.patch("/api/sessions/demo/annotations", json=body)
    assert r.status_code == 422
    assert isinstance(r.json()["detail"], str) and r.json()["detail"]


def test_unknown_is_404(client):
    for method, url in (("get", "/api/sessions/nope"), ("get", "/api/sessions/nope/annotations"),
                        ("delete", "/api/sessions/nope"), ("post", "/api/sessions/nope/open"),
                        ("post", "/api/sessions/nope/undo"), ("post", "/api/sessions/nope/redo"),
                        ("get", "/api/sessions/nope/history"), ("get", "/api/sessions/nope/extraction")):
        r = getattr(client, method)(url)
        assert r.status_code == 404, (method, url)
        assert "nope" in r.json()["detail"]
    assert client.patch("/api/sessions/nope/annotations", json={"robot": "ur5"}).status_code == 404


@pytest.mark.parametrize("bad", ["%2E%2E", "..%2Fdemo", "%2E%2E%2F%2E%2E%2Fetc", ".hidden", "a.b", "-x", "x" * 65,
                                 "%20"])
def test_bad_ids_and_traversal_are_4xx(client, bad, store):
    for url in (f"/api/sessions/{bad}", f"/api/sessions/{bad}/annotations", f"/api/sessions/{bad}/history",
                f"/api/sessions/{bad}/extraction"):
        r = client.get(url)
        assert 400 <= r.status_code < 500, (url, r.status_code)
    for url in (f"/api/sessions/{bad}/undo", f"/api/sessions/{bad}/redo", f"/api/sessions/{bad}/open"):
        r = client.post(url)
        assert 400 <= r.status_code < 500, (url, r.status_code)
    r = client.delete(f"/api/sessions/{bad}")
    assert 400 <= r.status_code < 500
    assert store.ids() == ["demo"]
    assert sorted(p.name for p in store.root.iterdir()) == ["demo"]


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


# -- undo / redo ---------------------------------------------------------------------------------------
def test_undo_redo_endpoints(client, store):
    assert client.post("/api/sessions/demo/undo").status_code == 409
    assert client.patch("/api/sessions/demo/annotations", json={"contact_windows": [[2, 4]]}).status_code == 200
    assert client.patch("/api/sessions/demo/annotations", json={"robot": "ur5"}).status_code == 200
    assert client.get("/api/sessions/demo/history").json() == {"undo": ["REST edit", "REST edit"], "redo": []}
    r = client.post("/api/sessions/demo/undo")
    assert r.status_code == 200 and r.json()["robot"] == "panda" and r.json()["contact_windows"] == [[2, 4]]
    assert r.headers["etag"] == '"4"'
    r = client.post("/api/sessions/demo/undo")
    assert r.json()["contact_windows"] is None
    assert client.post("/api/sessions/demo/undo").status_code == 409
    r = client.post("/api/sessions/demo/redo")
    assert r.json()["contact_windows"] == [[2, 4]]
    assert client.get("/api/sessions/demo/history").json()["redo"] == ["REST edit"]
    assert store.annotations("demo") == r.json()


# -- uploads ---------------------------------------------------------------------------------------------
def _zip_folder(folder, zpath, prefix="", extra=()):
    import zipfile

    with zipfile.ZipFile(zpath, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                zf.write(p, prefix + str(p.relative_to(folder)))
        for name, data, *tweak in extra:
            info = zipfile.ZipInfo(name)
            if tweak:
                tweak[0](info)
            zf.writestr(info, data)
    return zpath


def _post(client, path, name=None, **fields):
    with open(path, "rb") as f:
        return client.post("/api/sessions", files={"file": (name or path.name, f, "application/octet-stream")},
                           data=fields)


def _leftovers(store):
    """Anything in the store besides complete sessions (temp folders, half-written bundles)."""
    return sorted(p.name for p in store.root.iterdir() if p.name not in store.ids())


def test_upload_zipped_bundle(client, store, bundle_dir, tmp_path):
    z = _zip_folder(bundle_dir, tmp_path / "my demo.zip")
    r = _post(client, z)
    assert r.status_code == 201, r.text
    sid = r.json()["id"]
    assert sid == "my-demo" and r.json()["session"]["frames"] == 20 and r.headers["location"] == f"/api/sessions/{sid}"
    assert sid in [s["id"] for s in client.get("/api/sessions").json()]
    assert store.open_bundle(sid).color(3).shape == (120, 160, 3)
    assert (store.bundle_path(sid) / "meta.json").is_file() and not (store.path(sid) / "unpacked").exists()
    # the same name again: a fresh id; an explicit id that exists: 409
    assert _post(client, z).json()["id"] == "my-demo-2"
    r = _post(client, z, id="demo")
    assert r.status_code == 409 and "exists" in r.json()["detail"]
    assert _leftovers(store) == []


def test_upload_zip_of_a_folder_with_an_explicit_id(client, store, bundle_dir, tmp_path):
    z = _zip_folder(bundle_dir, tmp_path / "b.zip", prefix="recording_01/", extra=[("__MACOSX/._x", b"junk")])
    r = _post(client, z, id="take-1")
    assert r.status_code == 201, r.text
    assert r.json()["id"] == "take-1" and store.info("take-1").frames == 20


def _symlink(info):
    import stat

    info.external_attr = (stat.S_IFLNK | 0o777) << 16


@pytest.mark.parametrize("entry, status, message", [
    (("../evil.txt", b"x"), 400, "'..'"),
    (("color/../../evil.txt", b"x"), 400, "'..'"),
    (("/tmp/evil.txt", b"x"), 400, "absolute"),
    (("color/link.png", b"/etc/passwd", _symlink), 400, "symbolic link"),
])
def test_upload_refuses_unsafe_entries(client, store, bundle_dir, tmp_path, entry, status, message):
    z = _zip_folder(bundle_dir, tmp_path / "bad.zip", extra=[entry])
    r = _post(client, z)
    assert r.status_code == status and message in r.json()["detail"], r.text
    assert store.ids() == ["demo"] and _leftovers(store) == []
    assert not (store.root.parent / "evil.txt").exists() and not (store.root / "evil.txt").exists()


def test_upload_zip_bomb_and_entry_limits(store, tmp_path, view):
    import zipfile

    from studio.session import UploadLimits

    c = TestClient(create_app(store, view, limits=UploadLimits(max_upload_bytes=1 << 20,
                                                               max_unpacked_bytes=4 << 20, max_entries=50)))
    bomb = tmp_path / "bomb.zip"
    with zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as zf:
        zf.writestr("meta.json", b"{}")
        zf.writestr("color/000000.png", b"\0" * (64 << 20))  # 64 MB of zeros in ~64 KB
    assert bomb.stat().st_size < (1 << 20)
    r = _post(c, bomb)
    assert r.status_code == 413 and "unpacks to" in r.json()["detail"]
    many = tmp_path / "many.zip"
    with zipfile.ZipFile(many, "w") as zf:
        for k in range(60):
            zf.writestr(f"color/{k:06d}.png", b"x")
    r = _post(c, many)
    assert r.status_code == 413 and "entries" in r.json()["detail"]
    big = tmp_path / "big.zip"
    big.write_bytes(b"PK\x03\x04" + b"\1" * (2 << 20))
    r = _post(c, big)
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    assert c.get("/api/info").json()["limits"]["max_upload_bytes"] == 1 << 20
    assert store.ids() == ["demo"] and _leftovers(store) == []


@pytest.mark.parametrize("name, data, status, message", [
    ("bundle.zip", b"this is not a zip at all", 400, "not a zip"),
    ("notes.txt", b"hello", 400, "not a zipped bundle"),
    ("truncated.zip", b"PK\x03\x04\x14\x00\x00\x00\x08\x00", 400, "zip"),
    ("rec.bag", b"#ROSBAG V2.0\n" + b"\0" * 64, 422, "bag"),
    ("rec.mcap", b"not an mcap", 422, "MCAP"),
])
def test_upload_malformed_files(client, store, tmp_path, name, data, status, message):
    p = tmp_path / name
    p.write_bytes(data)
    r = _post(client, p)
    assert r.status_code == status, r.text
    assert message.lower() in r.json()["detail"].lower()
    assert store.ids() == ["demo"] and _leftovers(store) == []


def test_upload_a_bundle_that_fails_validation(client, store, bundle_dir, tmp_path):
    import json
    import shutil

    bad = tmp_path / "bad_bundle"
    shutil.copytree(bundle_dir, bad)
    meta = json.loads((bad / "meta.json").read_text())
    meta["K"] = [[0, 0, 80], [0, 0, 60], [0, 0, 1]]
    (bad / "meta.json").write_text(json.dumps(meta))
    (bad / "depth" / "000003.png").unlink()
    r = _post(client, _zip_folder(bad, tmp_path / "bad.zip"))
    assert r.status_code == 422
    assert "focal" in r.json()["detail"] and "depth" in r.json()["detail"]
    r = _post(client, _zip_folder(tmp_path / "nothing", tmp_path / "empty.zip", extra=[("readme.txt", b"hi")]))
    assert r.status_code == 400 and "no bundle" in r.json()["detail"]
    assert store.ids() == ["demo"] and _leftovers(store) == []


def test_upload_bad_requests(client, store):
    assert client.post("/api/sessions", json={"file": "x"}).status_code == 400
    r = client.post("/api/sessions", data={"id": "x"}, files={"other": ("a.zip", b"PK", "application/zip")})
    assert r.status_code == 400 and "'file'" in r.json()["detail"]
    r = client.post("/api/sessions", data={"id": "../x"}, files={"file": ("a.zip", b"PK\x03\x04", "application/zip")})
    assert r.status_code == 400 and "invalid session id" in r.json()["detail"]
    assert _leftovers(store) == []


# -- extraction ------------------------------------------------------------------------------------------
def test_extraction_endpoint(synth_store):
    import json

    c = TestClient(create_app(synth_store))
    r = c.get("/api/sessions/pick/extraction")
    assert r.status_code == 200, r.text
    assert r.headers["x-studio-cached"] == "0"
    data = json.loads(r.text, parse_constant=lambda x: pytest.fail(f"non-JSON number {x}"))
    assert data["frames"] == 60 and len(data["hand_boxes"]) == 60 and len(data["signals"]["overlap"]) == 60
    assert data["contact_windows"] == data["detected_contact_windows"] and data["contact_windows"]
    assert (synth_store.cache_dir("pick") / "extraction.json").is_file()
    assert any(p.suffix == ".pkl" for p in synth_store.cache_dir("pick").iterdir())  # stage cache of the session
    r2 = c.get("/api/sessions/pick/extraction")
    assert r2.headers["x-studio-cached"] == "1" and r2.json() == data
    # an edit changes the inputs: computed again (the detectors come from the stage cache)
    assert c.patch("/api/sessions/pick/annotations", json={"contact_windows": [[5, 20]]}).status_code == 200
    r3 = c.get("/api/sessions/pick/extraction")
    assert r3.headers["x-studio-cached"] == "0" and r3.json()["contact_windows"] == [[5, 20]]
    assert r3.json()["detected_contact_windows"] == data["detected_contact_windows"]
    assert float(r3.headers["x-studio-seconds"]) >= 0


# -- the controller and the viser page's Python side, without a browser ---------------------------------
class _UserEvent:
    """What viser passes to on_update for an edit made in a browser (``client`` set)."""

    client = object()
    client_id = 1


def _viser_server():
    import socket

    import viser

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return viser.ViserServer(host="127.0.0.1", port=port, verbose=False)


@pytest.fixture
def page(store):
    from app.ui.studio_page import StudioPage

    server = _viser_server()
    pg = StudioPage(server, store)
    assert pg.controller.wait_result(timeout=60) is not None
    yield pg
    pg.close()
    server.stop()


def test_controller_newest_edit_wins_and_never_blocks(store):
    import threading
    import time

    from app.ui.controller import Controller

    c = Controller(store, debounce_s=0.0)
    seen = []
    gate = threading.Event()

    def slow_stage(extraction, annotations, settings):
        gate.wait(5)
        return {"version": annotations["version"]}

    def plan(extraction, annotations, settings, previous):
        return {"after": previous["slow_stage"]["version"]}

    c.stages += [slow_stage, plan]
    c.views.append(lambda r: seen.append(r.version))
    c.open("demo")
    gate.set()
    assert c.wait_result(timeout=60) is not None
    gate.clear()
    took = []
    for k in range(6):  # six edits while the pipeline is stuck in the slow stage (blocked up to 5 s)
        t0 = time.perf_counter()
        c.edit({"robot": ("ur5", "panda")[k % 2]}, label="robot")
        took.append(time.perf_counter() - t0)
        time.sleep(0.05)
    assert not gate.is_set() and max(took) < 2.0, took  # edit() only queues: none waited for the stuck stage
    gate.set()
    r = c.wait_result(timeout=60)
    assert c.wait_idle(30)
    r = c.result
    assert r.version == 7 == store.annotations("demo")["version"]
    assert r.stages["slow_stage"] == {"version": 7} and r.stages["plan"] == {"after": 7}
    assert seen == sorted(seen) and seen[-1] == 7
    assert len(seen) < 7 and c.dropped + len(seen) <= c.runs  # overtaken runs were not drawn
    c.close()


def test_controller_reports_stage_errors(store):
    from app.ui.controller import Controller
    from studio.errors import StudioError

    c = Controller(store)

    def plan(extraction, annotations, settings):
        raise StudioError("no reachable grasp; move the object")

    c.stages.append(plan)
    c.open("demo")
    r = c.wait_result(timeout=60)
    assert r.errors == {"plan": "no reachable grasp; move the object"} and r.extraction is not None
    c.close()


def test_page_opens_and_renders(page):
    assert page.session_id == "demo" and page.n_frames == 20 and page.rendered_frame == 0
    assert page.video.frame_slider.max == 19
    page.set_frame(7)
    assert page.wait_idle(10) and page.rendered_frame == 7
    assert page.video.image.image.shape == (120, 160, 3)
    assert "frame **7**" in page.video.status.content
    assert page.timeline.contact_image.image.shape[1] == 720
    assert "up to date" in page.status.content
    page.set_frame(99)  # clamped
    assert page.wait_idle(10) and page.rendered_frame == 19


def test_page_follows_external_edits(page, store):
    store.patch("demo", {"contact_windows": [[2, 9]]})
    assert page.wait_idle(10)
    assert [h.value for h in page.windows.sliders] == [(2, 9)] and page.controller.session.ann["version"] == 2
    assert store.annotations("demo")["version"] == 2  # moving the slider from Python did not save again
    assert page.controller.result.windows == [[2, 9]] and page.shown_version == 2
    store.patch("demo", {"contact_windows": [[1, 3], [10, 15]]})
    assert page.wait_idle(10)
    assert [h.value for h in page.windows.sliders] == [(1, 3), (10, 15)]
    assert "frames **10–15**" in page.windows.summary.content and "(yours" in page.windows.summary.content
    store.patch("demo", {"settings": {"perception": {"contact": {"threshold": 0.55}}}})
    assert page.wait_idle(10) and page.settings.handles[("contact", "threshold")].value == 0.55


def test_page_saves_a_drag_as_one_undo_step(page, store):
    store.patch("demo", {"contact_windows": [[5, 12]]})
    assert page.wait_idle(10)
    h = page.windows.sliders[0]
    v0 = store.annotations("demo")["version"]
    for end in range(13, 19):  # a drag: six updates in quick succession
        h._impl.value = (5, end)
        page.windows._on_slider(_UserEvent(), 0)
    assert page.wait_idle(10)
    ann = store.annotations("demo")
    assert ann["contact_windows"] == [[5, 18]] and ann["version"] > v0
    assert store.history("demo")["undo"][-1] == "move window 1"
    assert page.controller.result.windows == [[5, 18]]
    page.controller.undo()
    assert page.wait_idle(10)
    assert store.annotations("demo")["contact_windows"] == [[5, 12]] and page.windows.sliders[0].value == (5, 12)


def test_page_add_delete_reset_windows(page, store):
    page.set_frame(15)
    page.windows._add()
    assert page.wait_idle(10)
    wins = store.annotations("demo")["contact_windows"]
    assert [15, 19] in wins and len(page.windows.sliders) == len(wins)
    page.windows._delete()
    assert page.wait_idle(10)
    assert [15, 19] not in store.annotations("demo")["contact_windows"]
    page.windows.reset_button._impl.update_cb[0](_UserEvent())
    assert page.wait_idle(10)
    assert store.annotations("demo")["contact_windows"] is None
    assert "(detected" in page.windows.summary.content


def test_page_settings_box_override_and_camera(page, store):
    import numpy as np

    thr = page.settings.handles[("contact", "threshold")]
    thr._impl.value = 0.6
    page.settings._on_change(_UserEvent(), next(f for f in __import__("app.ui.settings_panel", fromlist=["FIELDS"]).FIELDS
                                                if f.path == ("contact", "threshold")))
    assert page.wait_idle(10)
    assert store.annotations("demo")["settings"]["perception"]["contact"]["threshold"] == 0.6
    assert page.controller.result.settings.perception.contact.threshold == 0.6
    page.set_frame(4)
    page.boxes.kind.value = "hand"
    page.boxes.text.value = "10, 20, 60, 70"
    page.boxes._set()
    assert page.wait_idle(10)
    assert store.annotations("demo")["box_overrides"] == {"hand": {"4": [10.0, 20.0, 60.0, 70.0]}}
    assert page.controller.result.extraction.hand_boxes[4] == [10.0, 20.0, 60.0, 70.0]
    assert "hand (yours)" in page.video.last_overlays
    page.boxes.text.value = "1 2 3"
    page.boxes._set()
    assert page.wait_idle(10) and "four pixel numbers" in page.message.content
    page.controller.undo()
    assert page.wait_idle(10) and store.annotations("demo")["box_overrides"] == {}
    assert "hand (yours)" not in page.video.last_overlays
    # camera: an override, the bundle's meta.json untouched
    x, y, z = page.camera.position.value
    page.camera.position._impl.value = (x, y, z + 0.1)
    page.camera._on_change(_UserEvent())
    assert page.wait_idle(30)
    cam = store.annotations("demo")["camera"]
    assert cam is not None and abs(cam["T_world_camera"][2][3] - (z + 0.1)) < 1e-6
    assert np.allclose(page.controller.result.bundle.meta.T_world_camera, cam["T_world_camera"])
    assert store.open_bundle("demo").meta.T_world_camera[2, 3] == pytest.approx(z, abs=1e-4)
    assert "your override" in page.camera.info.content


def test_page_switches_when_session_deleted(page, store, bundle_dir):
    store.create_from_bundle_folder("other", bundle_dir)
    assert page.wait_idle(10) and "other" in page.session_dropdown.options
    store.delete("demo")
    assert page.wait_idle(20) and page.session_id == "other"
    store.delete("other")
    assert page.wait_idle(20) and page.session_id is None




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


def test_contact_plot_and_marker():
    import numpy as np

    from app.ui.plots import contact_plot, tongs_plot

    n = 50
    overlap = [None] * 5 + [0.1 * (k % 10) for k in range(45)]
    flags = {"no_hand": np.arange(n) < 5, "no_object": np.zeros(n, bool), "no_3d": np.zeros(n, bool),
             "jump": np.zeros(n, bool)}
    p = contact_plot(n, 30.0, overlap, 0.3, [[10, 20]], [[11, 19]], [[12, 30]], True, [[10, 22]], flags)
    assert p.image.dtype == np.uint8 and p.image.shape[1] == 720
    a, b = p.at(0), p.at(49)
    assert not np.array_equal(a, b) and np.array_equal(p.at(None), p.image)
    assert p.x(0) < p.x(25) < p.x(49)
    t = tongs_plot(n, 30.0, {"opening width": [0.05] * n, "d1": [None] * n}, [[5, 9]])
    assert t.image.shape[1] == 720


def test_reprojection_lands_on_the_projected_points():
    import numpy as np

    from app.ui.draw import ReprojectionLayer, world_to_pixels
    from studio.transforms import look_at

    K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])
    T = look_at(np.array([0.0, -0.6, 0.6]), np.zeros(3))
    traj = np.c_[np.linspace(-0.1, 0.1, 20), np.zeros(20), np.full(20, 0.05)]
    traj[7] = np.nan
    uv, ok = world_to_pixels(traj, K, T)
    assert ok.sum() == 19 and np.all((uv[ok] > 0) & (uv[ok] < 320))
    img = np.zeros((240, 320, 3), np.uint8)
    layer = ReprojectionLayer(img.shape[:2], K, T, traj, ["contact"] * 20, 0.0, np.zeros(3))
    out = layer.draw(img, frame=3)
    u, v = np.round(uv[3]).astype(int)
    assert out[v, u].any() and img.sum() == 0
    assert len(layer.grid) > 10  # the table grid is drawn too


def test_quality_flags_and_box_parsing():
    import numpy as np

    from app.ui.boxes_panel import parse_box
    from app.ui.camera_panel import fields_to_pose, pose_to_fields
    from app.ui.draw import quality_flags
    from studio.transforms import look_at

    hand = [None, [0, 0, 10, 10], [1, 0, 11, 10], [60, 60, 70, 70], [61, 60, 71, 70]]
    obj = [[5, 5, 20, 20]] * 4 + [None]
    traj = np.array([[0, 0, 0], [0, 0, 0], [np.nan] * 3, [0, 0, 0], [0, 0, 0]], float)
    f = quality_flags(hand, obj, traj)
    assert f["no_hand"].tolist() == [True, False, False, False, False]
    assert f["no_object"].tolist() == [False, False, False, False, True]
    assert f["no_3d"].tolist() == [False, False, True, False, False]
    assert f["jump"].tolist() == [False, False, False, True, False]
    assert parse_box("[10, 20, 30.5, 40]") == [10.0, 20.0, 30.5, 40.0]
    with pytest.raises(ValueError, match="four"):
        parse_box("1 2 3")
    T = look_at(np.array([0.2, -0.6, 0.7]), np.zeros(3))
    pos, rpy = pose_to_fields(T)
    assert np.allclose(fields_to_pose(pos, rpy), T, atol=1e-3)


def test_json_safe():
    import numpy as np

    from studio.session import json_safe

    assert json_safe({"a": [np.float32(1.5), float("nan"), np.array([1, 2]), (np.int64(3), None)], 2: np.bool_(True)}) \
        == {"a": [1.5, None, [1, 2], [3, None]], "2": True}


def test_gui_first_sends_an_updates_gui_part_before_its_scene_part():
    from app.ui.batching import gui_first, is_gui_only

    server = _viser_server()
    try:
        md = server.gui.add_markdown("before")
        node = server.scene.add_icosphere("/probe", radius=0.01, position=(0.0, 0.0, 0.0))
        ws = server._websock_server
        sent: list = []
        orig = ws.queue_message

        def record(m):
            sent.append(m)
            orig(m)

        ws.queue_message = record          # like a message tracer: gui_first must keep it working
        with gui_first(server):
            node.position = (0.1, 0.0, 0.0)       # queued first ...
            md.content = "after"                  # ... shown first
            with gui_first(server):               # nested blocks join the outer one
                node.position = (0.2, 0.0, 0.0)
            assert sent == []                     # held until the block ends
        kinds = [is_gui_only(m) for m in sent]
        assert kinds[0] is True and True not in kinds[1:], [type(m).__name__ for m in sent]
        assert len(sent) >= 2
        assert ws.queue_message is record         # the tracer is back in place
        del ws.queue_message
        with gui_first(server):
            md.content = "again"
        assert "queue_message" not in ws.__dict__  # nothing left patched
    finally:
        server.stop()
