"""End to end in headless Chromium: the viser studio and the landing page on a small test bundle.

Screenshots go to ``test-artifacts/`` (gitignored); timings to ``test-artifacts/browser_timings.json``.
"""

from __future__ import annotations

import json
import re
import socket
import time
from pathlib import Path

import numpy as np
import pytest

CHROMIUM = Path("/usr/bin/chromium")
ARTIFACTS = Path(__file__).resolve().parents[1] / "test-artifacts"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")]
TIMINGS: dict[str, float] = {}


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(cond, timeout=10.0, what="condition"):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def studio(tmp_path_factory, make_bundle):
    """The studio (viser + FastAPI) on free ports over one 30-frame 320x240 session ``demo``."""
    from app.serve import start
    from studio.session import SessionStore

    root = tmp_path_factory.mktemp("browser")
    src = make_bundle(root / "src", frames=30, width=320, height=240)
    SessionStore(root / "sessions").create_from_bundle_folder("demo", src)
    run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False)
    assert run.page.wait_idle(15)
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


def _canvas_drawn(page) -> bool:
    """True once the 3D view (left of the control panel) shows more than a blank background."""
    import cv2

    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:  # SwiftShader on a busy machine can make one screenshot slow
        png = page.screenshot(clip={"x": 300, "y": 150, "width": 600, "height": 600}, timeout=15000)
    except PlaywrightTimeout:
        return False
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img is not None and float(img.std()) > 8.0 and len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 20


def test_studio_page(studio, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    t0 = time.monotonic()
    page.goto(studio.viser_url)
    _wait(lambda: len(studio.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    TIMINGS["connected_s"] = time.monotonic() - t0
    page.wait_for_selector("img[src^='blob:']", timeout=20000)  # the video frame in the panel
    TIMINGS["video_frame_s"] = time.monotonic() - t0
    _wait(lambda: _canvas_drawn(page), 45, "the first 3D frame")
    TIMINGS["first_3d_frame_s"] = time.monotonic() - t0
    close = page.locator(".mantine-Notification-closeButton")  # "software WebGL" notice: hide for screenshots
    if close.count():
        close.first.click()
    page.screenshot(path=str(ARTIFACTS / "studio_frame0.png"))
    assert studio.page.session_id == "demo" and studio.page.rendered_frame == 0

    # the frame slider: fill its number box, press Enter -> the server renders that frame
    row = page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=re.compile(r"^Frame$")))
    box = row.locator("input.mantine-NumberInput-input").last
    t1 = time.monotonic()
    box.fill("17")
    box.press("Enter")
    _wait(lambda: studio.page.frame == 17 and studio.page.rendered_frame == 17, 10, "frame 17 to render")
    TIMINGS["slider_to_render_s"] = time.monotonic() - t1
    page.wait_for_function("() => document.body.innerText.includes('frame 17')", timeout=10000)
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "studio_frame17.png"))

    # play / pause
    page.get_by_role("button", name="Play").click()
    _wait(lambda: studio.page.playing, 5, "playback to start")
    start_frame = studio.page.frame
    _wait(lambda: studio.page.frame != start_frame, 5, "playback to advance")
    page.get_by_role("button", name="Pause").click()
    _wait(lambda: not studio.page.playing, 5, "playback to stop")

    # an edit through the REST API moves the contact-window slider in the browser
    import httpx

    r = httpx.patch(f"{studio.url}api/sessions/demo/annotations", json={"contact_windows": [[3, 24]]})
    assert r.status_code == 200, r.text
    thumbs = page.locator(".multi-slider .multi-slider-thumb")
    page.wait_for_function(
        "() => { const t = document.querySelectorAll('.multi-slider .multi-slider-thumb');"
        " return t.length == 2 && Math.abs(parseFloat(t[1].style.left) - 24 / 29 * 100) < 0.5; }", timeout=10000)

    # dragging a contact-window thumb in the browser is saved to the session store
    version = studio.store.annotations("demo")["version"]
    bb = thumbs.nth(1).bounding_box()
    track = page.locator(".multi-slider .multi-slider-track").first.bounding_box()
    page.mouse.move(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)
    page.mouse.down()
    page.mouse.move(track["x"] + track["width"] * 0.5, bb["y"] + bb["height"] / 2, steps=10)
    page.mouse.up()
    _wait(lambda: studio.store.annotations("demo")["version"] > version, 10, "the dragged window to be saved")
    time.sleep(0.6)
    studio.page.wait_idle(5)
    # (saved once the slider rests; how many rests a drag has depends on the machine's speed: counted in
    # tests/test_api.py::test_page_saves_a_drag_once with synthetic events)
    s, e = studio.store.annotations("demo")["contact_windows"][0]
    assert s == 3 and 10 <= e <= 19, (s, e)
    assert studio.page.ann["contact_windows"] == [[s, e]]
    page.wait_for_function(f"() => document.body.innerText.includes('frames {s}–{e}')", timeout=10000)
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "studio_window_edit.png"))
    page.close()


def test_landing_page(studio, browser):
    page = browser.new_page(viewport={"width": 1100, "height": 600})
    page.goto(studio.url)
    page.wait_for_selector("tr[data-session='demo']", timeout=10000)
    row = page.locator("tr[data-session='demo']")
    assert "pick_place" in row.inner_text() and "30" in row.inner_text()
    page.screenshot(path=str(ARTIFACTS / "landing.png"))
    row.get_by_role("button", name="Open").click()
    page.wait_for_url(f"http://127.0.0.1:{studio.viser_port}/**", timeout=10000)
    page.close()


def test_write_timings():
    (ARTIFACTS / "browser_timings.json").write_text(json.dumps(TIMINGS, indent=2))
    print(TIMINGS)
