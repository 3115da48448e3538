"""The dataset view of the server: sessions with their last batch row; an edit in the studio makes a
session stale, and the next batch re-runs exactly it. The landing page shows it as a sortable table."""

from __future__ import annotations

import shutil

import pytest
from fastapi.testclient import TestClient

from app.api import create_app
from studio.session import SessionStore
from test_dataset import small_demo


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    s = SessionStore(tmp_path_factory.mktemp("store") / "sessions")
    s.create_from_bundle_folder("pick-a", small_demo("pick_place", 0))
    s.create_from_bundle_folder("pick-b", small_demo("pick_place", 1))
    return s


@pytest.mark.slow
def test_dataset_view_batch_and_stale_edits(store):
    from studio.dataset.runner import run_batch
    from studio.dataset.view import BATCH_DIR

    c = TestClient(create_app(store))
    d = c.get("/api/dataset").json()
    assert [r["id"] for r in d["rows"]] == ["pick-a", "pick-b"] and not d["batched"]
    assert d["command"].startswith("studio batch ") and d["command"].endswith("--workers 2")
    r = c.get("/api/dataset/report")
    assert r.status_code == 404 and "studio batch" in r.json()["detail"]
    first = run_batch(store.root, store.root / BATCH_DIR, workers=1)
    assert first.run["jobs"] == 2
    d = c.get("/api/dataset").json()
    assert d["batched"] and d["report"] and d["counts"]["demos"] == 2
    assert all(r["batched"] and not r["stale"] and r["contact_windows"] for r in d["rows"])
    assert c.get("/api/dataset/report").text.startswith("<!doctype html>")
    # a correction in the studio: the contact window of pick-b set by hand
    assert c.patch("/api/sessions/pick-b/annotations", json={"contact_windows": [[15, 27]]}).status_code == 200
    rows = {r["id"]: r for r in c.get("/api/dataset").json()["rows"]}
    assert rows["pick-b"]["stale"] and not rows["pick-a"]["stale"]
    second = run_batch(store.root, store.root / BATCH_DIR, workers=1)
    assert second.run["jobs"] == 1
    rows = {r["id"]: r for r in c.get("/api/dataset").json()["rows"]}
    assert rows["pick-b"]["contact_windows"] == [[15, 27]] and not rows["pick-b"]["stale"]


def test_landing_page_has_the_sortable_dataset_table(store):
    c = TestClient(create_app(store))
    page = c.get("/").text
    assert 'id="dataset"' in page and 'class="sortable"' in page and "/api/dataset" in page
    for key in ("id", "task", "contact_windows", "plan_valid", "success", "flags"):
        assert f'data-key="{key}"' in page


def test_batch_of_a_store_ignores_its_batch_folder(store, tmp_path):
    from studio.dataset.folder import scan_dataset

    (store.root / "_batch").mkdir(exist_ok=True)
    ids = [d.id for d in scan_dataset(store.root).demos]
    assert "_batch" not in ids and {"pick-a", "pick-b"} <= set(ids)
    shutil.rmtree(tmp_path, ignore_errors=True)


@pytest.mark.slow
def test_the_landing_page_opens_a_task_in_the_generalisation_view(store):
    """The dataset view links each task's 3D generalisation view; the route starts it on its own viser
    server (reused on a second request) with the store's sessions, fitted in the object frame."""
    import urllib.request

    c = TestClient(create_app(store))
    assert "/api/dataset/generalize?task=" in c.get("/").text
    views = c.app.state.generalize
    try:
        r = c.get("/api/dataset/generalize", params={"task": "pick_place"}, follow_redirects=False)
        assert r.status_code == 303, r.text
        port = int(r.headers["location"].rsplit(":", 1)[1].strip("/"))
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=10) as page:
            assert page.status == 200
        _server, view = views._running
        assert view.wait_idle(120), view.error
        assert view.model.ids == ["pick-a", "pick-b"] and view.model.frame == "object"
        again = c.get("/api/dataset/generalize", params={"task": "pick_place"}, follow_redirects=False)
        assert again.headers["location"] == r.headers["location"]
    finally:
        views.close()
    assert views._running is None
