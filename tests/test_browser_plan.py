"""In headless Chromium: the studio's Plan panel shows the plan's validity and the simulation verdict, and the
3D view the robot with the planned end-effector path. Screenshot: ``test-artifacts/studio_plan.png``."""

from __future__ import annotations

import time

from test_browser import (ARTIFACTS, _body_has, _canvas_drawn, _wait, browser, pytestmark,  # noqa: F401
                                studio)


def test_plan_and_verdict_in_the_browser(studio, browser):  # noqa: F811
    run = studio
    t0 = time.monotonic()
    r = run.controller.result
    assert "plan" in r.stages and "simulate" in r.stages, r.errors
    assert run.page.wait_idle(30)
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    _body_has(page, "Plan (panda)", timeout=30000)
    _body_has(page, "Simulation (task", timeout=30000)
    _body_has(page, "lift height")
    end = time.monotonic() + 40
    while not _canvas_drawn(page):
        assert time.monotonic() < end, "no 3D frame after 40 s"
        time.sleep(0.1)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()
    time.sleep(2.0)  # the robot meshes arrive after the first frame
    page.mouse.move(5, 5)
    page.get_by_text("Plan", exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "studio_plan.png"))
    page.close()
    assert time.monotonic() - t0 < 90  # ~35-60 s under software WebGL (the robot meshes)
