"""In headless Chromium: the studio's Plan panel shows the plan's validity and the simulation verdict, and the
3D view the robot with the planned end-effector path. Screenshot: ``test-artifacts/studio_plan.png``."""

from __future__ import annotations

import time

from test_browser import (ARTIFACTS, _body_has, _wait_3d, _wait, browser, pytestmark,  # noqa: F401
                          studio, tab_page)


def test_plan_and_verdict_in_the_browser(studio, browser):  # noqa: F811
    run = studio
    t0 = time.monotonic()
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    pg = tab_page(run, page)
    r = pg.controller.wait_result(timeout=90)
    assert r is not None and "plan" in r.stages and "simulate" in r.stages, r.errors if r else "no result"
    _body_has(page, "Plan (panda)", timeout=30000)
    _body_has(page, "Simulation (task", timeout=30000)
    _body_has(page, "lift height")
    _wait_3d(page, 40)
    time.sleep(2.0)  # the robot meshes arrive after the first frame
    page.mouse.move(5, 5)
    page.get_by_text("Plan", exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    time.sleep(0.5)
    page.screenshot(path=str(ARTIFACTS / "studio_plan.png"))
    page.close()
    assert time.monotonic() - t0 < 90  # ~35-60 s under software WebGL (the robot meshes)


def _plan_of(pg, pred, timeout: float = 60.0) -> dict:
    """The tab's shown result's plan once ``pred(plan)`` holds (the plan stage done)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        r = pg.controller.result
        p = (r.stages.get("plan") or {}) if r is not None else {}
        if p.get("times") and not p.get("pending") and pred(p):
            return p
        time.sleep(0.05)
    raise AssertionError(f"no plan as expected after {timeout} s; last: {sorted(p)}")


def _type(page, label: str, value: float, nth: int = 0) -> None:
    row = page.locator("div.mantine-Flex-root", has=page.locator("label", has_text=label))
    box = row.locator("input.mantine-NumberInput-input").nth(nth)
    box.fill(f"{value:.4f}", force=True)
    box.press("Enter")


def test_robot_base_and_speed_typed_in_the_browser_replan(studio, browser):  # noqa: F811
    """Typing the robot base's y and the speed scaling in the Plan panel stores them as the session's
    top-level annotations, re-plans from the new base (the plan's T_world_robot) and slows the plan."""
    run = studio
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    pg = tab_page(run, page)
    assert pg.controller.wait_result(timeout=90) is not None
    assert pg.wait_idle(30) and pg.plan_stages.wait_idle(120)
    p0 = _plan_of(pg, lambda p: True)
    T0, d0 = p0["T_world_robot"], p0["times"][-1]
    _body_has(page, "Plan (panda)", timeout=30000)
    y = round(T0[1][3] + 0.03, 4)
    _type(page, "Base x y yaw", y, nth=1)
    p1 = _plan_of(pg, lambda p: abs(p["T_world_robot"][1][3] - y) < 1e-6)
    ann = run.store.annotations(pg.controller.session.id)
    assert ann["base_xy_yaw"] is not None and abs(ann["base_xy_yaw"][1] - y) < 1e-6
    assert abs(p1["T_world_robot"][0][3] - T0[0][3]) < 1e-6               # x kept
    _type(page, "Speed scaling", 0.3)
    p2 = _plan_of(pg, lambda p: abs(p["T_world_robot"][1][3] - y) < 1e-6 and p["times"][-1] > 1.2 * d0)
    assert run.store.annotations(pg.controller.session.id)["speed"] == 0.3
    _body_has(page, f"{p2['times'][-1]:.2f} s", timeout=15000)             # the Plan panel shows the new duration
    page.close()
    run.store.patch(pg.controller.session.id, {"base_xy_yaw": None, "speed": None}, label="test: placement back")
