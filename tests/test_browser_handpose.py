"""Headless Chromium: the hand's keypoints and skeleton on the video, with the detector that made the box.

The session's hands come through the imported-results path (the synthetic hand's true keypoints with 2 px
noise, as a landmark detector would give them), so the extraction lifts them to 3D and the video panel
draws them coloured measured / inferred. Screenshot: ``test-artifacts/studio_hand_keypoints.png``.
"""

from __future__ import annotations

import json
import time

import numpy as np
import pytest

from tests.test_browser import ARGS, ARTIFACTS, CHROMIUM, _free_port, _wait, tab_page

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")]


def _keypoint_file(path, gt: dict) -> None:
    rng = np.random.default_rng(5)
    frames = []
    for k in range(gt["frames"]):
        if gt["hand_box"][k] is None:
            continue
        uv = np.asarray(gt["hand_keypoints_px"][k]) + rng.normal(0, 2.0, (21, 2))
        frames.append({"frame": k, "box": gt["hand_box"][k], "handedness": "right", "keypoints": uv.tolist()})
    path.write_text(json.dumps({"frames": frames}))


@pytest.fixture(scope="module")
def studio_kp(tmp_path_factory, synth_bundle):
    from app.serve import start
    from studio.io import open_bundle
    from studio.session import SessionStore

    root = tmp_path_factory.mktemp("browser-handpose")
    store = SessionStore(root / "sessions")
    store.create_from_bundle_folder("pick", synth_bundle)
    _keypoint_file(root / "hands.json", open_bundle(synth_bundle).ground_truth())
    store.patch("pick", {"settings": {"perception": {"hands": {"detector": "imported",
                                                                "imported_path": str(root / "hands.json")}}}})
    store.extraction("pick")     # the stage cache filled: the tab's page opens from it
    run = start(root / "sessions", port=_free_port(), viser_port=_free_port(), sample=False)
    yield run
    run.stop()


def test_keypoints_and_detector_drawn_on_the_video(studio_kp):
    from playwright.sync_api import sync_playwright

    run = studio_kp
    ARTIFACTS.mkdir(exist_ok=True)
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=ARGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 1000})
            page.goto(run.viser_url)
            _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
            pg = tab_page(run, page)
            r = pg.controller.wait_result(timeout=90)
            assert r is not None, "the tab's first extraction did not finish"
            ex = r.extraction
            assert ex.handpose is not None
            w = ex.contact_windows[0]
            frame = (w[0] + w[1]) // 2
            pg.set_frame(frame)
            _wait(lambda: pg.wait_idle(1) and "hand keypoints" in pg.video.last_overlays, 20, "keypoints drawn")
            assert "hand (imported)" in pg.video.last_overlays
            src = ex.handpose.pose3d[frame].source
            assert (src == 1).sum() >= 10            # most of a hand in view is measured in depth
            page.wait_for_selector("img[src^='blob:']", timeout=20000)
            time.sleep(1.0)
            page.mouse.move(5, 5)
            page.screenshot(path=str(ARTIFACTS / "studio_hand_keypoints.png"))
            img = page.locator("img[src^='blob:']").first
            img.screenshot(path=str(ARTIFACTS / "studio_hand_keypoints_video.png"))
        finally:
            browser.close()
