"""In headless Chromium: edit the grasp in the studio's Grasp panel and see the plan follow.

Typing an offset from the contact point sets the window's user grasp: it is saved, re-planned and the
panel says the plan grasps from ``user``; Undo restores the proposal. The "Side" preset turns the grasp
horizontal. "Play robot" animates the robot and the object from the MuJoCo run within a second.
Screenshots: ``test-artifacts/studio_grasp_*.png``.
"""

from __future__ import annotations

import time

import numpy as np

from test_browser import (ARTIFACTS, _body_has, _canvas_drawn, _row, _wait, browser, pytestmark,  # noqa: F401
                          studio)


def _plan_source(ctl) -> str | None:
    r = ctl.result
    p = (r.stages.get("plan") or {}) if r is not None else {}
    if p.get("pending") or p.get("error") or r.version != ctl.session.ann.get("version"):
        return None
    return ((p.get("grasp") or {}).get("windows") or [{}])[0].get("source")


def _shot(page, name: str, top: str | None = "Grasp") -> None:
    page.mouse.move(5, 5)
    if top is not None:
        page.get_by_text(top, exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    time.sleep(0.8)
    page.screenshot(path=str(ARTIFACTS / name))


def test_grasp_edit_replans_and_undo_restores(studio, browser):  # noqa: F811
    run, store, ctl = studio, studio.store, studio.controller
    t0 = time.monotonic()
    assert run.page.wait_idle(30) and run.page.plan_stages.wait_idle(60)
    _wait(lambda: _plan_source(ctl) is not None, 60, "the first plan")
    print(f"planned {time.monotonic() - t0:.1f} s")
    before = _plan_source(ctl)
    assert before in ("proposal", "offset"), before
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    _body_has(page, f"plan grasps from {before}", timeout=30000)
    grasp = run.page.grasp
    _wait(lambda: len(grasp.candidates) > 0, 30, "the grasp candidates")
    assert "grasp candidates" in grasp.cand_info.content
    print(f"opened {time.monotonic() - t0:.1f} s")

    # 1. type an offset from the contact point (z + 2 cm): saved as the user grasp, re-planned
    contact = grasp.contact.copy()
    p0 = grasp.pose[:3, 3].copy()
    z = round(float(p0[2] - contact[2]) + 0.02, 3)
    v = store.annotations("pick")["version"]
    box = _row(page, "Offset from contact").locator("input").nth(2)
    box.fill(str(z), force=True, timeout=60000)  # force: actionability checks wait for frames a busy software-WebGL page is slow to paint
    box.press("Enter")
    print(f"typed {time.monotonic() - t0:.1f} s")
    _wait(lambda: store.annotations("pick")["version"] > v and store.annotations("pick")["grasp"] is not None, 10,
          "the typed offset to be saved")
    T = np.asarray(store.annotations("pick")["grasp"]["windows"]["0"], float)
    assert abs(T[2, 3] - (contact[2] + z)) < 1e-3, (T[:3, 3], contact, z)
    print(f"saved {time.monotonic() - t0:.1f} s")
    _wait(lambda: _plan_source(ctl) == "user", 30, "the re-plan with the user grasp")
    print(f"planned {time.monotonic() - t0:.1f} s")
    _body_has(page, "plan grasps from user", timeout=20000)
    r = ctl.result
    assert r.stages["plan"]["grasp"]["windows"][0]["why"] == "set in the studio"
    print(f"offset {time.monotonic() - t0:.1f} s")

    # 2. undo: the grasp annotation goes back, the plan grasps from the proposal again
    page.get_by_role("button", name="Undo").click(force=True, timeout=60000)
    _wait(lambda: store.annotations("pick")["grasp"] is None, 10, "the undo")
    _wait(lambda: _plan_source(ctl) == before, 30, "the plan to use the proposal again")
    _body_has(page, f"plan grasps from {before}", timeout=20000)
    _body_has(page, "redo: grasp offset of window 1")
    print(f"undo {time.monotonic() - t0:.1f} s")

    # 3. the side preset: a horizontal approach (ee z in the table plane)
    v = store.annotations("pick")["version"]
    page.get_by_role("button", name="Side").click(force=True, timeout=60000)
    _wait(lambda: store.annotations("pick")["version"] > v and store.annotations("pick")["grasp"] is not None, 10,
          "the side preset to be saved")
    T = np.asarray(store.annotations("pick")["grasp"]["windows"]["0"], float)
    assert abs(T[2, 2]) < 1e-6 and abs(np.linalg.norm(T[:3, 2]) - 1) < 1e-6, T
    _wait(lambda: _plan_source(ctl) == "user", 30, "the re-plan with the side grasp")
    _body_has(page, "plan grasps from user", timeout=20000)
    assert store.history("pick")["undo"][-1] == "side grasp of window 1"

    print(f"side {time.monotonic() - t0:.1f} s")
    end = time.monotonic() + 60
    while not _canvas_drawn(page):
        assert time.monotonic() < end, "no 3D frame after 60 s"
        time.sleep(0.1)
    close = page.locator(".mantine-Notification-closeButton")
    if close.count():
        close.first.click()
    print(f"3d {time.monotonic() - t0:.1f} s")
    _shot(page, "studio_grasp_side.png")

    # 4. playback of the MuJoCo run: the robot-time slider moves within a second of pressing Play
    assert run.page.plan_stages.wait_idle(60)
    _wait(lambda: (ctl.result.stages.get("simulate") or {}).get("_playback") is not None, 30, "the simulation")
    _wait(lambda: run.page.plan_panel.playback is not None, 10, "the simulation record on screen")
    page.get_by_text("Plan", exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    t_play = time.monotonic()
    page.get_by_role("button", name="Play robot", exact=True).click(force=True, timeout=60000)
    t_clicked = time.monotonic()
    _wait(lambda: run.page.plan_panel.first_played_at is not None, 10, "the playback to start")
    pp = run.page.plan_panel
    started = pp.first_played_at - pp.play_started_at  # from the press reaching the server to the first pose drawn
    print(f"click {t_clicked - t_play:.2f} s, press reached the server {pp.play_started_at - t_play:.2f} s after "
          f"the click began, first pose {started:.3f} s later")
    assert started < 1.0, f"playback started {started:.2f} s after Play reached the server"
    assert run.page.plan_panel.pose_source == "simulation"
    time.sleep(1.5)
    page.get_by_role("button", name="Pause robot", exact=True).click(force=True, timeout=60000)
    assert run.page.plan_panel.time.value > 0.5
    _shot(page, "studio_grasp_playback.png", top="Plan")
    page.close()
    # ~60-90 s on an otherwise idle machine; other browser tests sharing the 2 cores make it up to twice as slow
    assert time.monotonic() - t0 < 180
