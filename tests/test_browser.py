"""End to end in headless Chromium: the viser studio on a small synthetic demonstration, and the landing page.

Edits made in the browser (threshold, a contact window, a box fix, undo) go through the studio's controller
to the session store and a re-extraction, and the page shows the new result. Screenshots go to
``test-artifacts/`` (gitignored); timings to ``test-artifacts/browser_timings.json``.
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
        time.sleep(0.03)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture(scope="module")
def studio(tmp_path_factory, synth_bundle):
    """The studio (viser + FastAPI) on free ports over a copy of the shared 60-frame synthetic pick-and-place."""
    from app.serve import start
    from studio.session import SessionStore

    root = tmp_path_factory.mktemp("browser")
    store = SessionStore(root / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    # the box-overlap contact model: the threshold edit below must be able to remove every window (the 3D
    # model, the default, does not depend on the box threshold; tests/test_contact3d.py covers it)
    store.patch("pick", {"settings": {"perception": {"contact": {"model": "boxes"}}}})
    store.extraction("pick")     # the stage cache filled: a tab's page opens from it
    run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False)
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
        png = page.screenshot(clip={"x": 250, "y": 150, "width": 500, "height": 500}, timeout=15000)
    except PlaywrightTimeout:
        return False
    img = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)
    return img is not None and float(img.std()) > 8.0 and len(np.unique(img.reshape(-1, 3)[::97], axis=0)) > 20


def _wait_3d(page, timeout: float = 60.0) -> None:
    """Wait for the first 3D frame (assert within ``timeout`` s), then close a notification over the view."""
    end = time.monotonic() + timeout
    while not _canvas_drawn(page):
        assert time.monotonic() < end, f"no 3D frame after {timeout:.0f} s"
        time.sleep(0.1)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()


def tab_page(run, page, timeout: float = 60.0):
    """The server-side page (:class:`app.ui.studio_page.StudioPage`) of the browser tab ``page``: each tab
    has its own (app/ui/tabs.py), found by the token it put into the tab's GUI."""
    page.wait_for_selector("[data-studio-tab]", state="attached", timeout=timeout * 1000)
    return run.page_for(page.get_attribute("[data-studio-tab]", "data-studio-tab"))


def _row(page, label: str):
    """The control row whose label is exactly ``label``."""
    return page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=re.compile(f"^{re.escape(label)}$")))


def _set_number(page, label: str, value) -> None:
    """Type ``value`` into the number box of the slider ``label`` and press Enter."""
    box = _row(page, label).locator("input.mantine-NumberInput-input").last
    box.fill(str(value))
    box.press("Enter")


def _open_folder(page, title: str) -> None:
    page.get_by_text(title, exact=True).first.click()
    time.sleep(0.3)


def _body_has(page, text: str, timeout: float = 15000) -> None:
    try:
        page.wait_for_function("(t) => document.body.innerText.includes(t)", arg=text, timeout=timeout)
    except Exception:
        page.screenshot(path=str(ARTIFACTS / "failed.png"))
        raise AssertionError(f"the page never showed {text!r}; it shows:\n{page.evaluate('document.body.innerText')}")


def _shot(page, name: str, top: str | None = None) -> None:
    """Screenshot into test-artifacts/ (mouse moved off the panel so no tooltip hides anything); with ``top``,
    the panel is scrolled so that the folder titled ``top`` is at its top."""
    page.mouse.move(5, 5)
    if top is not None:
        page.get_by_text(top, exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    time.sleep(0.5)  # let the last image blobs paint
    page.screenshot(path=str(ARTIFACTS / name))


def test_studio_edits_in_the_browser(studio, browser):
    run, store = studio, studio.store
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    t0 = time.monotonic()
    page.goto(run.viser_url)     # viser's own port: no page script, the tab opens its first session itself
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    TIMINGS["connected_s"] = time.monotonic() - t0
    pg = tab_page(run, page)
    ctl = pg.controller
    page.wait_for_selector("img[src^='blob:']", timeout=20000)  # the video frame in the panel
    TIMINGS["video_frame_s"] = time.monotonic() - t0
    _body_has(page, "up to date")
    end = time.monotonic() + 60
    while True:  # a screenshot under software WebGL can take seconds: time from when the good one was asked
        ts = time.monotonic()
        if _canvas_drawn(page):
            TIMINGS["first_3d_frame_s"] = ts - t0
            break
        assert ts < end, "no 3D frame after 60 s"
        time.sleep(0.05)
    close = page.locator(".mantine-Notification-closeButton")  # "software WebGL" notice: hide for screenshots
    if close.count():
        close.first.click()
    ex = ctl.result.extraction
    detected = ex.detected_contact_windows
    assert detected, "the pipeline found no contact window in the synthetic demonstration"
    a, b = detected[0]
    _body_has(page, f"frames {a}–{b}")
    _body_has(page, "(detected)")
    _shot(page, "studio_open.png")

    # 1. the threshold, typed into its number box -> saved -> re-extracted -> the windows change: above the
    #    highest overlap there is no contact at all (robust to changes of the detectors)
    top = max(v for v in ex.signals["overlap"] if v is not None and v == v)
    thr = round(min(0.95, top + 0.05), 2)
    _open_folder(page, "Detection settings")
    v = store.annotations("pick")["version"]
    t1 = time.monotonic()
    _set_number(page, "Threshold", thr)
    _wait(lambda: ctl.result is not None and ctl.result.version > v
          and ctl.result.settings.perception.contact.threshold == thr, 20, "the threshold's re-extraction")
    assert ctl.result.extraction.detected_contact_windows == []
    _body_has(page, "detected: none")
    _body_has(page, "0 contact windows in use")
    TIMINGS["threshold_to_screen_s"] = time.monotonic() - t1
    _shot(page, "studio_threshold.png", top="Timeline")
    _open_folder(page, "Detection settings")  # fold it again

    # 2. contact windows: add one at frame 10, then drag its end thumb -> user windows ("yours")
    _set_number(page, "Frame", "10")
    _wait(lambda: pg.rendered_frame == 10, 10, "frame 10")
    page.get_by_role("button", name="Add window at frame").click()
    _wait(lambda: store.annotations("pick")["contact_windows"] is not None, 10, "the added window")
    (s0, e0), = store.annotations("pick")["contact_windows"]
    assert s0 == 10 and e0 > 10
    _body_has(page, f"frames {s0}–{e0}")
    thumbs = page.locator(".multi-slider .multi-slider-thumb")
    _wait(lambda: thumbs.count() >= 2, 10, "the window's slider")
    assert pg.wait_idle(20)
    v = store.annotations("pick")["version"]
    bb = thumbs.nth(1).bounding_box()
    track = page.locator(".multi-slider .multi-slider-track").first.bounding_box()
    page.mouse.move(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)
    page.mouse.down()
    page.mouse.move(track["x"] + track["width"] * 0.6, bb["y"] + bb["height"] / 2, steps=8)
    page.mouse.up()
    _wait(lambda: store.annotations("pick")["version"] > v, 10, "the moved window to be saved")
    time.sleep(0.3)
    assert pg.wait_idle(20)
    (s, e), = store.annotations("pick")["contact_windows"]
    assert s == 10 and 30 <= e <= 42 and ctl.result.windows == [[s, e]], (s, e)
    assert store.history("pick")["undo"][-1] == "move window 1"
    _body_has(page, f"frames {s}–{e}")
    _body_has(page, "(yours)")
    _shot(page, "studio_window_moved.png", top="Timeline")

    # 3. a box fix on frame 30: typed, set, drawn as "hand (yours)"
    _set_number(page, "Frame", "30")
    _wait(lambda: pg.rendered_frame == 30, 10, "frame 30")
    _open_folder(page, "Fix a box")
    box = _row(page, "x0 y0 x1 y1").locator("input").first
    box.fill("200 120 330 260")
    _wait(lambda: pg.boxes.text.value == "200 120 330 260", 10, "the typed box to reach the server")
    page.get_by_role("button", name="Set box on this frame").click()
    _wait(lambda: (store.annotations("pick")["box_overrides"].get("hand") or {}).get("30") is not None, 10,
          "the box override to be saved")
    _wait(lambda: ctl.result.extraction.hand_boxes[30] == [200.0, 120.0, 330.0, 260.0]
          and "hand (yours)" in pg.video.last_overlays, 20, "the box to be drawn")
    assert pg.wait_idle(20)
    _body_has(page, "200 120 330 260")
    _shot(page, "studio_box_fix.png", top="Video")

    # 4. undo the box fix
    page.get_by_role("button", name="Undo").click()
    _wait(lambda: not (store.annotations("pick")["box_overrides"].get("hand") or {}), 10, "the undo")
    _wait(lambda: ctl.result.version == store.annotations("pick")["version"]
          and "hand (yours)" not in pg.video.last_overlays, 20, "the undone box to disappear")
    assert ctl.result.extraction.hand_boxes[30] != [200.0, 120.0, 330.0, 260.0]
    _body_has(page, "redo: hand box on frame 30")
    _shot(page, "studio_undo.png", top="Video")
    page.close()


def test_landing_page_upload(studio, browser, make_bundle, tmp_path):
    import zipfile

    src = make_bundle(tmp_path / "small", frames=12)
    z = tmp_path / "small-demo.zip"
    with zipfile.ZipFile(z, "w", zipfile.ZIP_DEFLATED) as zf:
        for p in sorted(src.rglob("*")):
            if p.is_file():
                zf.write(p, str(p.relative_to(src)))
    page = browser.new_page(viewport={"width": 1100, "height": 700})
    page.goto(studio.url)
    page.wait_for_selector("tr[data-session='pick']", timeout=10000)
    page.set_input_files("#upload-file", str(z))
    page.get_by_role("button", name="Upload").click()
    page.wait_for_selector("tr[data-session='small-demo']", timeout=20000)
    _body_has(page, "Created session small-demo (12 frames)")
    assert "small-demo" in studio.store.ids()
    _shot(page, "landing_upload.png")
    # a refused upload says why
    bad = tmp_path / "notes.zip"
    bad.write_bytes(b"not a zip")
    page.set_input_files("#upload-file", str(bad))
    page.get_by_role("button", name="Upload").click()
    _body_has(page, "Upload refused (400)")
    _shot(page, "landing_refused.png")
    row = page.locator("tr[data-session='pick']")
    assert "pick_place" in row.inner_text() and "60" in row.inner_text()
    # headless Chromium draws WebGL with SwiftShader: the studio link asks viser for a lower resolution
    assert "fixedDpr=0.6" in page.get_attribute("#studio-link", "href")
    assert page.evaluate("() => softwareWebGL()") is True
    row.get_by_role("button", name="Open").click()
    # the studio at /studio (viser's client with the page's keys) opens the session in this tab
    page.wait_for_url(re.compile(rf"http://127\.0\.0\.1:{studio.port}/studio\?websocket=ws://127\.0\.0\.1:"
                                 rf"{studio.viser_port}&session=pick&fixedDpr=0\.6"), timeout=10000)
    page.close()


def test_write_timings():
    (ARTIFACTS / "browser_timings.json").write_text(json.dumps(TIMINGS, indent=2))
    print(TIMINGS)
