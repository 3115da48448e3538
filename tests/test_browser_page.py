"""The page in headless Chromium: a link to a session at a frame, the keys, the one timeline (video, plots and
robot on one axis), drag-and-drop upload and the export links on the landing page. Screenshots go to
``test-artifacts/``."""

from __future__ import annotations

import base64
import re
import time
import zipfile

import numpy as np
import pytest

from tests.test_browser import ARGS, ARTIFACTS, CHROMIUM, _free_port, _row, _shot, _wait, tab_page

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")]


@pytest.fixture(scope="module")
def studio(tmp_path_factory, synth_bundle):
    from app.serve import start
    from studio.session import SessionStore

    root = tmp_path_factory.mktemp("browser-page")
    store = SessionStore(root / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    store.create_from_bundle_folder("other", synth_bundle)
    for sid in ("pick", "other"):
        store.extraction(sid)    # the stage caches filled: a tab's page opens from them
    run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False, session_id="other")
    yield run
    run.stop()


@pytest.fixture(scope="module")
def browser():
    from playwright.sync_api import sync_playwright

    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        yield b
        b.close()


def _frame_shown(pg, f: int, timeout: float = 30.0, what: str = "") -> None:
    """Wait until the tab's page ``pg`` shows frame ``f`` (asked for and drawn)."""
    _wait(lambda: pg.frame == f and pg.rendered_frame == f, timeout,
          what or f"frame {f} shown (at {pg.frame}, drawn {pg.rendered_frame})")


def test_link_opens_the_session_at_the_frame_and_the_keys_drive_the_page(studio, browser):
    run, store = studio, studio.store
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    # a link to a session that does not exist: the one-line message on the page, which shows its first session
    page.goto(run.studio_url("nope", frame=3))
    page.wait_for_selector("#studio-page-message", timeout=30000)
    msg = page.inner_text("#studio-page-message")
    assert msg.startswith("This link cannot be opened:") and "nope" in msg and "Traceback" not in msg, msg
    pg = tab_page(run, page)
    _wait(lambda: pg.session_id == "other", 60, "the tab to show the server's first session")
    page.goto(run.studio_url("pick", frame=25, fixedDpr=0.6))
    page.wait_for_function("() => document.documentElement.dataset.studioKeys === 'ready'", timeout=30000)
    pg = tab_page(run, page)      # the reloaded tab is a new page
    _wait(lambda: pg.session_id == "pick", 60, "?session=pick to open the session")
    _frame_shown(pg, 25, 60)
    page.wait_for_selector("img[src^='blob:']", timeout=60000)
    assert "session=pick" in page.url and "frame=25" in page.url   # viser kept the link's parameters

    for key, frame in (("ArrowRight", 26), ("Shift+ArrowRight", 36), ("Shift+ArrowLeft", 26), ("ArrowLeft", 25)):
        page.keyboard.press(key)
        _frame_shown(pg, frame, 30, f"{key} -> frame {frame} (at {pg.frame})")
    # key -> frame drawn on the server, over 10 presses (printed; figures in docs/page.md)
    lat = []
    for _ in range(10):
        f = pg.frame
        t = time.monotonic()
        page.keyboard.press("ArrowRight")
        _frame_shown(pg, f + 1, 30)
        lat.append((time.monotonic() - t) * 1000)
        time.sleep(0.1)
    import os
    import statistics

    print(f"key -> frame drawn: median {statistics.median(lat):.0f} ms, max {max(lat):.0f} ms "
          f"(load {os.getloadavg()[0]:.1f})")
    pg.set_frame(25)
    _frame_shown(pg, 25)
    page.keyboard.press(" ")
    _wait(lambda: pg.playing, 20, "space to start playback")
    _wait(lambda: pg.frame > 26, 30, "playback to move on")
    page.keyboard.press(" ")
    _wait(lambda: not pg.playing, 20, "space to pause")

    # typing in a number box is typing, not a key of the page
    pg.set_frame(25)
    _frame_shown(pg, 25)
    box = _row(page, "Frame").locator("input.mantine-NumberInput-input").last
    box.click()
    sent = page.evaluate("() => document.documentElement.dataset.studioKeysSent || '0'")
    box.press("ArrowRight")
    box.press(" ")
    time.sleep(0.5)
    assert page.evaluate("() => document.documentElement.dataset.studioKeysSent || '0'") == sent
    assert pg.frame == 25 and not pg.playing
    box.evaluate("el => el.blur()")

    # [ and ] on the selected window; ctrl+z / ctrl+shift+z
    ann = store.patch("pick", {"contact_windows": [[30, 45]]})
    _wait(lambda: pg.session.ann["version"] == ann["version"], 20, "the page to see the windows")
    page.keyboard.press("[")
    _wait(lambda: store.annotations("pick")["contact_windows"] == [[25, 45]], 20, "[ to start the window at 25")
    page.keyboard.press("Shift+ArrowRight")
    page.keyboard.press("Shift+ArrowRight")
    _frame_shown(pg, 45)
    page.keyboard.press("ArrowRight")
    _frame_shown(pg, 46)
    page.keyboard.press("]")
    _wait(lambda: store.annotations("pick")["contact_windows"] == [[25, 46]], 20, "] to end the window at 46")
    page.keyboard.press("Control+z")
    _wait(lambda: store.annotations("pick")["contact_windows"] == [[25, 45]], 20, "ctrl+z to undo")
    page.keyboard.press("Control+Shift+z")
    _wait(lambda: store.annotations("pick")["contact_windows"] == [[25, 46]], 20, "ctrl+shift+z to redo")
    page.wait_for_function("() => document.body.innerText.includes('frames 25–46')", timeout=30000)
    _shot(page, "page_keys.png")
    page.close()


def test_one_timeline_poses_the_robot_at_each_frames_plan_time(studio, browser):
    from app.ui.plots import ROBOT_COLOR
    from app.ui.timebase import follow_spans, plan_anchors, robot_time_at

    from app.ui.plan_panel import PLAN_TIMEOUT_S
    from studio.service import plan_request, session_plan

    run = studio
    # the session's plan as the page plans it (the one planning service, the page's search limit): where
    # to link to
    ahead = session_plan(run.store, "pick", plan_request(run.store.annotations("pick"), timeout_s=PLAN_TIMEOUT_S)
                         .settings).json
    spans = follow_spans(ahead)
    assert spans, ahead.get("skills")
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.studio_url("pick", frame=spans[0][0]))
    pg = tab_page(run, page)
    _frame_shown(pg, spans[0][0], 60)
    pp = pg.plan_panel
    _wait(lambda: pp.plan is not None and follow_spans(pp.plan), 240, "the tab's plan with a follow span")
    assert pg.plan_stages.wait_idle(120) and pg.wait_idle(60)
    plan = pp.plan
    assert follow_spans(plan) == spans        # the page planned what the service planned
    anchors = plan_anchors(plan, pg.n_frames)
    page.wait_for_selector("img[src^='blob:']", timeout=60000)
    f0, f1 = spans[0]
    fmid = (f0 + f1) // 2
    for f in (f0, fmid, f1):
        pg.set_frame(f)
        _frame_shown(pg, f)
        _wait(lambda f=f: abs(float(pp.time.value) - round(robot_time_at(f, anchors), 2)) < 1e-6, 10,
              f"robot time of frame {f}")
    follow = next(s for s in plan["skills"] if s.get("event") == "follow")
    assert abs(robot_time_at(f0, anchors) - follow["time"][0]) < 1e-6   # frames followed = plan time followed
    assert abs(robot_time_at(f1, anchors) - follow["time"][1]) < 1e-6
    # the robot moves with the keys too, and the page shows the robot time beside the video's frame
    page.keyboard.press("Shift+ArrowRight")
    _frame_shown(pg, min(f1 + 10, pg.n_frames - 1))
    t = round(robot_time_at(pg.frame, anchors), 2)
    box = _row(page, "Robot time").locator("input.mantine-NumberInput-input").last
    page.wait_for_function("([el, t]) => Math.abs(parseFloat(el.value) - t) < 0.011", arg=[box.element_handle(), t],
                           timeout=30000)
    # the timeline plot carries the robot's strip: the follow span in the planned path's green
    img = pg.timeline.plot.image
    green = np.all(np.abs(img.astype(int) - np.array(ROBOT_COLOR)) < 8, axis=-1)
    xs = np.nonzero(green.any(axis=0))[0]
    p = pg.timeline.plot
    lo, hi = p.x0 + (f0 - 0.5) * p.dx, p.x0 + (f1 + 0.5) * p.dx   # a strip's bar spans its frames' cells
    assert len(xs) and abs(xs.min() - lo) <= 2 and abs(xs.max() - hi) <= 2, (xs.min(), xs.max(), lo, hi)
    _shot(page, "page_timeline.png", top="Timeline")
    page.close()


def _drop(page, selector: str, name: str, data: bytes) -> None:
    """Drop one file named ``name`` onto ``selector`` (a real DragEvent with a DataTransfer)."""
    page.evaluate("""([sel, name, b64]) => {
        const bytes = Uint8Array.from(atob(b64), c => c.charCodeAt(0));
        const dt = new DataTransfer();
        dt.items.add(new File([bytes], name));
        const el = document.querySelector(sel);
        el.dispatchEvent(new DragEvent("dragenter", {dataTransfer: dt, bubbles: true}));
        el.dispatchEvent(new DragEvent("dragover", {dataTransfer: dt, bubbles: true}));
        el.dispatchEvent(new DragEvent("drop", {dataTransfer: dt, bubbles: true, cancelable: true}));
    }""", [selector, name, base64.b64encode(data).decode()])


def test_landing_page_drop_upload_and_export_links(studio, browser, make_bundle, tmp_path):
    src = make_bundle(tmp_path / "small", frames=12)
    z = tmp_path / "dropped-demo.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                zf.write(p, str(p.relative_to(src)))
    page = browser.new_page(viewport={"width": 1100, "height": 760})
    page.goto(studio.url)
    page.wait_for_selector("tr[data-session='pick']", timeout=20000)
    links = page.locator("tr[data-session='pick'] td.exports a")
    hrefs = [links.nth(i).get_attribute("href") for i in range(links.count())]
    for fmt in ("mcap", "rosbag2", "rrd", "json", "mp4"):
        assert f"/api/sessions/pick/export/{fmt}" in hrefs, hrefs
    assert re.search(r"^/studio\?websocket=ws://[^&]+&session=pick", page.get_attribute(
        "tr[data-session='pick'] a.session-link", "href"))

    _drop(page, "#drop-zone", "notes.txt", b"hello")
    page.wait_for_function("() => document.getElementById('upload-status').innerText.includes('is not a "
                           "demonstration')", timeout=10000)
    _drop(page, "body", z.name, z.read_bytes())
    page.wait_for_selector("tr[data-session='dropped-demo']", timeout=60000)
    page.wait_for_function("() => document.getElementById('upload-status').innerText.includes("
                           "'Created session dropped-demo (12 frames)')", timeout=10000)
    assert "dropped-demo" in studio.store.ids()
    _shot(page, "landing_drop.png")
    _drop(page, "#drop-zone", "broken.zip", b"not a zip at all")
    page.wait_for_function("() => document.getElementById('upload-status').innerText.startsWith('Upload refused "
                           "(400)')", timeout=20000)
    msg = page.inner_text("#upload-status")
    assert "Traceback" not in msg and len(msg.splitlines()) == 1, msg
    _shot(page, "landing_drop_refused.png")
    page.close()
