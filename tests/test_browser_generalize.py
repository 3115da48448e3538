"""In headless Chromium: the generalisation view (``studio generalize DATASET --view``) shows every demo,
the GMR mean and the far demo marked; unticking a demo's checkbox in the browser refits the model off the
UI thread (the mean changes). Screenshots: ``test-artifacts/generalize_view.png``, ``generalize_refit.png``."""

from __future__ import annotations

import time

import numpy as np
import pytest
from test_browser import (ARTIFACTS, _body_has, _free_port, _wait, _wait_3d, browser, pytestmark,  # noqa: F401
                          )

from studio.dataset.generalize import DemoPath, GeneralizeSettings


@pytest.fixture(scope="module")
def view():
    from app.generalize.serve import start_generalize, stop_generalize
    from studio.dataset.synthetic import shifted_demos

    demos, _ = shifted_demos(5, 0.06, 0.003, seed=41)
    far = demos[3]       # carried 12 cm off to the side: in the object frame too, it is not the same motion
    demos[3] = DemoPath(far.id, far.path + np.array([0.0, 0.12, 0.05]), far.windows, far.fps,
                        object_xyz=far.object_xyz, target_xyz=far.target_xyz)
    server, v = start_generalize(demos, GeneralizeSettings(frame="object", max_components=8), "pick_place",
                                 port=_free_port())
    yield server, v
    stop_generalize(server, v)


def _label_of(page, demo_id: str):
    return page.locator("label", has_text=demo_id)


def test_view_shows_demos_mean_and_the_far_demo(view, browser):  # noqa: F811
    server, v = view
    assert v.wait_idle(90), v.error
    assert v.model.outliers == ["synthetic-3"], v.model.distances
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.goto(f"http://127.0.0.1:{server.get_port()}/")
    _wait(lambda: len(server.get_clients()) > 0, 20, "the browser to connect to viser")
    _body_has(page, "BIC chose", timeout=60000)
    _body_has(page, "synthetic-3 ⚠ far", timeout=60000)  # the checkbox of the far demo says so
    text = page.evaluate("document.body.innerText")
    assert all(f"synthetic-{i}" in text for i in range(5)), text
    _wait_3d(page, 90)
    time.sleep(1.5)
    page.mouse.move(5, 5)
    page.screenshot(path=str(ARTIFACTS / "generalize_view.png"))
    mean0, fits0 = v.model.world_mean().copy(), v.fits

    _label_of(page, "synthetic-1").first.click()            # untick a demo: the model refits without it
    _wait(lambda: v.fits > fits0 and "synthetic-1" not in v.model.ids, 60, "the refit without synthetic-1")
    assert v.wait_idle(60)
    mean1 = v.model.world_mean()
    n = min(len(mean0), len(mean1))
    assert np.abs(mean1[:n] - mean0[:n]).max() > 1e-4 or len(mean0) != len(mean1)
    _body_has(page, "excluded", timeout=60000)
    _body_has(page, "4 demos in the object frame", timeout=60000)

    fits1 = v.fits
    _label_of(page, "synthetic-3").first.click()            # and the far one: nothing is flagged any more
    _wait(lambda: v.fits > fits1 and "synthetic-3" not in v.model.ids, 60, "the refit without the far demo")
    assert v.wait_idle(60) and v.model.outliers == []
    _body_has(page, "3 demos in the object frame", timeout=60000)
    time.sleep(1.0)
    page.screenshot(path=str(ARTIFACTS / "generalize_refit.png"))
    page.close()


def test_a_newer_request_supersedes_the_running_fit(view):
    """Requests made while a fit runs: only the newest is drawn (the others are cancelled or skipped)."""
    _server, v = view
    assert v.wait_idle(90)
    for i in range(5):
        v.set_included(f"synthetic-{i}", True)
    v.set_included("synthetic-0", False)
    v.set_included("synthetic-0", True)
    v.set_included("synthetic-4", False)
    assert v.wait_idle(90), v.error
    assert sorted(v.model.ids) == [f"synthetic-{i}" for i in range(4)]
    assert v.model.outliers == ["synthetic-3"]
