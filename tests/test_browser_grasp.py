"""In headless Chromium: edit the grasp in the studio's Grasp panel and see the plan follow.

Typing an offset from the contact point sets the window's user grasp: it is saved, re-planned and the
panel says the plan grasps from ``user``; Undo restores the proposal. The "Side" preset turns the grasp
horizontal. "Play robot" plays the one timeline: the robot and the object from the MuJoCo run move with the
video's frames (each at its plan time), starting within a second.
Screenshots: ``test-artifacts/studio_grasp_*.png``.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from app.ui.grasp_panel import GIZMO_SCALE

from test_browser import ARTIFACTS, _body_has, _wait_3d, _row, _wait, browser, studio, tab_page  # noqa: F401
from test_browser import CHROMIUM


def _plan_source(ctl) -> str | None:
    r = ctl.result
    p = (r.stages.get("plan") or {}) if r is not None else {}
    if p.get("pending") or p.get("error") or r.version != ctl.session.ann.get("version"):
        return None
    return ((p.get("grasp") or {}).get("windows") or [{}])[0].get("source")


def _screen_point(run, page, p_world) -> tuple[float, float]:
    """Where the world point ``p_world`` (m) is on the page (px), from the browser's viser camera (OpenCV
    convention: x right, y down, z forward; ``fov`` vertical)."""
    import viser.transforms as vtf

    cam = next(iter(run.viser_server.get_clients().values())).camera
    R = vtf.SO3(np.asarray(cam.wxyz, float)).as_matrix()
    pc = R.T @ (np.asarray(p_world, float) - np.asarray(cam.position, float))
    box = page.locator("canvas").first.bounding_box()
    f = box["height"] / 2 / np.tan(cam.fov / 2)
    return box["x"] + box["width"] / 2 + f * pc[0] / pc[2], box["y"] + box["height"] / 2 + f * pc[1] / pc[2]


def _shot(page, name: str, top: str | None = "Grasp") -> None:
    page.mouse.move(5, 5)
    if top is not None:
        page.get_by_text(top, exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    time.sleep(0.8)
    page.screenshot(path=str(ARTIFACTS / name))


def _pose(R, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def test_grasp_annotation_edits_keep_the_other_fields():
    from app.ui.grasp_panel import grasp_edit, placement, placement_edit, user_grasps

    T = _pose(np.diag([1.0, -1.0, -1.0]), [0.1, 0.2, 0.8])
    ann = {"version": 3, "grasp": None}
    e = grasp_edit(ann, 1, T)
    assert np.allclose(e["grasp"]["windows"]["1"], T)
    ann["grasp"] = e["grasp"]
    assert set(user_grasps(ann)) == {"1"}
    e2 = placement_edit(ann, base=[0.1, -0.5, 90], speed=0.4)
    ann.update(e2)
    assert placement(ann) == ([0.1, -0.5, 90.0], 0.4)
    assert set(user_grasps(ann)) == {"1"}  # the placement edit kept the grasp
    ann.update(grasp_edit(ann, 1, None))
    assert user_grasps(ann) == {} and placement(ann)[1] == 0.4  # the reset kept the placement
    ann.update(placement_edit(ann, base=None, speed=None))
    assert placement(ann) == (None, None)
    assert ann.get("grasp") is None or ann["grasp"] == {}
    assert "base_xy_yaw" in e2 and "speed" in e2 and "grasp" not in e2          # top-level annotations
    # a session of an earlier version kept them in the grasp annotation: read, and dropped by the next edit
    old = {"grasp": {"windows": {"0": T.tolist()}, "base_xy_yaw": [0.2, 0.5, -90.0], "speed": 0.3},
           "base_xy_yaw": None, "speed": None}
    assert placement(old) == ([0.2, 0.5, -90.0], 0.3)
    e3 = placement_edit(old, base=None)
    old.update(e3)
    assert placement(old) == (None, 0.3) and set(user_grasps(old)) == {"0"}


def test_plan_inputs_reject_bad_annotations_with_a_fix():
    from app.ui.plan_panel import plan_inputs
    from studio.errors import StudioError

    good = plan_inputs({"robot": "ur5", "grasp": {"windows": {"0": np.eye(4).tolist()}, "speed": 0.5}})
    assert good["robot"] == "ur5" and good["speed"] == 0.5 and set(good["user_grasps"]) == {"0"}
    with pytest.raises(StudioError, match="Use proposals"):
        plan_inputs({"grasp": {"windows": {"0": [[1, 2], [3, 4]]}}})
    with pytest.raises(StudioError, match="not orthonormal"):
        plan_inputs({"grasp": {"windows": {"0": (2 * np.eye(4)).tolist()}}})
    with pytest.raises(StudioError, match="speed scaling"):
        plan_inputs({"grasp": {"speed": 3}})
    with pytest.raises(StudioError, match="robot base"):
        plan_inputs({"grasp": {"base_xy_yaw": [0, 1]}})


def test_presets_and_grasp_in_use():
    from app.ui.grasp_panel import grasp_in_use, gripper_segments, preset_pose, score_colors

    T = _pose(np.eye(3), [0.3, 0.1, 0.8])  # approach along +z (up), closing along +y
    top = preset_pose(T, "top-down")
    assert np.allclose(top[:3, 2], [0, 0, -1]) and np.allclose(top[:3, 3], T[:3, 3])
    assert abs(top[:3, 1] @ [0, 1, 0]) > 0.99  # the closing heading is kept
    side = preset_pose(T, "side", base_xy=np.array([0.0, 0.1]))
    assert np.allclose(side[:3, 2], [1, 0, 0]) and abs(np.linalg.det(side[:3, :3]) - 1) < 1e-9
    with pytest.raises(ValueError):
        preset_pose(T, "sideways")
    # the user's grasp wins over the plan's proposal; the proposal over the planned pose at the close
    plan = {"times": [0.0, 1.0, 2.0], "ee_poses": [np.eye(4).tolist()] * 3,
            "skills": [{"skill": 1, "event": "close", "time": 1.0}],
            "grasp": {"windows": [{"source": "proposal", "T_world_grasp": top.tolist(), "score": 0.7}]}}
    got, source, info = grasp_in_use(plan, 0, {"grasp": {"windows": {"0": side.tolist()}}}, None)
    assert source == "user" and np.allclose(got, side) and info["score"] == 0.7
    got, source, _ = grasp_in_use(plan, 0, {"grasp": None}, None)
    assert source == "proposal" and np.allclose(got, top)
    plan["grasp"]["windows"][0] = {"source": "offset"}
    got, source, _ = grasp_in_use(plan, 0, {}, None)
    assert source == "offset" and np.allclose(got, np.eye(4))
    seg = gripper_segments(top, opening=0.08)
    assert seg.shape == (4, 2, 3) and np.isclose(np.linalg.norm(seg[0, 0] - seg[1, 0]), 0.08)
    cols = score_colors([0.2, 0.5, 0.9])
    assert cols[0, 0] > cols[0, 1] and cols[2, 1] > cols[2, 0]  # low red, high green


def test_playback_record_resamples_the_mujoco_run():
    from types import SimpleNamespace

    from app.ui.plan_panel import playback_record

    n = 1001  # 2 s at 2 ms
    t = np.linspace(0, 2.0, n)
    run = SimpleNamespace(t=t, q_arm=np.tile(t[:, None], (1, 7)), gripper_q=np.zeros((n, 2)),
                          object_pos=np.c_[t, t * 0, t * 0], object_quat=np.tile([1.0, 0, 0, 0], (n, 1)),
                          object_size=[0.05, 0.05, 0.05], task="pick_place", plan_end=1.5, lid_angle=None)
    rec = playback_record(run, hz=30)
    assert len(rec["t"]) == 61 and abs(rec["t"][-1] - 2.0) < 1e-6
    assert np.allclose(np.asarray(rec["q_arm"])[:, 0], rec["t"], atol=3e-3)
    assert np.allclose(np.asarray(rec["object_pos"])[:, 0], rec["t"], atol=3e-3) and "lid_angle" not in rec


@pytest.mark.browser
@pytest.mark.skipif(not CHROMIUM.exists(), reason="needs Debian's chromium at /usr/bin/chromium")
def test_grasp_edit_replans_and_undo_restores(studio, browser):  # noqa: F811
    run, store = studio, studio.store
    t0 = time.monotonic()
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    pg = tab_page(run, page)
    ctl = pg.controller
    assert ctl.wait_result(timeout=90) is not None
    assert pg.wait_idle(30) and pg.plan_stages.wait_idle(60)
    _wait(lambda: _plan_source(ctl) is not None, 60, "the first plan")
    print(f"planned {time.monotonic() - t0:.1f} s")
    before = _plan_source(ctl)
    assert before in ("proposal", "offset", "hand"), before     # "hand": the learned keypoints
    _body_has(page, f"plan grasps from {before}", timeout=30000)
    grasp = pg.grasp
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
    _wait_3d(page, 60)
    print(f"3d {time.monotonic() - t0:.1f} s")
    _shot(page, "studio_grasp_side.png")

    # 4. click a grasp candidate in 3D (the gizmo, drawn on top of everything, is hidden so it cannot take
    #    the click): that candidate becomes the user grasp
    assert pg.plan_stages.wait_idle(60) and pg.wait_idle(30)
    grasp.gizmo.visible = False
    k = len(grasp.candidates) - 1
    target = grasp.candidates[k].T_world_grasp.copy()
    time.sleep(1.0)
    x, y = _screen_point(run, page, target[:3, 3])
    v = store.annotations("pick")["version"]
    page.mouse.click(x, y)
    _wait(lambda: store.annotations("pick")["version"] > v, 15, f"the click on candidate {k + 1} at ({x:.0f}, {y:.0f})")
    assert store.history("pick")["undo"][-1] == f"grasp candidate {k + 1} of window 1"
    assert np.allclose(store.annotations("pick")["grasp"]["windows"]["0"], target, atol=1e-5)
    _wait(lambda: _plan_source(ctl) == "user" and grasp.gizmo.visible, 30, "the plan with the clicked candidate")
    print(f"candidate {time.monotonic() - t0:.1f} s")

    # 5. drag the gizmo's translation arrow along the grasp's x axis: saved on release as the user grasp
    assert pg.plan_stages.wait_idle(60) and pg.wait_idle(30)
    T0 = grasp.pose.copy()
    time.sleep(0.5)
    a = _screen_point(run, page, T0[:3, 3] + 0.75 * GIZMO_SCALE * T0[:3, 0])
    b = _screen_point(run, page, T0[:3, 3] + 0.75 * GIZMO_SCALE * T0[:3, 0] + 0.04 * T0[:3, 0])
    v = store.annotations("pick")["version"]
    page.mouse.move(*a)
    page.mouse.down()
    page.mouse.move(*b, steps=6)
    page.mouse.up()
    _wait(lambda: store.annotations("pick")["version"] > v, 15, "the dragged gizmo to be saved")
    assert store.history("pick")["undo"][-1] == "move grasp of window 1"
    T1 = np.asarray(store.annotations("pick")["grasp"]["windows"]["0"], float)
    d = T1[:3, 3] - T0[:3, 3]
    assert 0.005 < d @ T0[:3, 0] and np.linalg.norm(d - (d @ T0[:3, 0]) * T0[:3, 0]) < 0.005, d
    print(f"dragged {time.monotonic() - t0:.1f} s: moved {1000 * d @ T0[:3, 0]:.0f} mm along x")

    # 6. playback of the MuJoCo run on the one timeline: the robot moves within a second of pressing Play
    # (first the result of the drag's annotations: until it is shown, the plan stages may still be idle and the
    # previous plan's record on screen, which the new plan would then replace between Play and the check)
    assert ctl.wait_result(version=store.annotations("pick")["version"], timeout=60) is not None
    assert pg.plan_stages.wait_idle(60)
    _wait(lambda: (ctl.result.stages.get("simulate") or {}).get("_playback") is not None, 30, "the simulation")
    _wait(lambda: pg.plan_panel.playback is not None and pg.plan_panel.plan is not None
          and pg.plan_panel.plan.get("_key") == ctl.result.stages["plan"].get("_key"), 10,
          "the simulation record of the shown plan on screen")
    page.get_by_text("Plan", exact=True).first.evaluate("el => el.scrollIntoView({block: 'start'})")
    pg.set_frame(0)   # one timeline: "Play robot" plays the video's frames, the robot at each one's plan time
    _wait(lambda: pg.rendered_frame == 0, 20, "frame 0")
    t_play = time.monotonic()
    page.get_by_role("button", name="Play robot", exact=True).click(force=True, timeout=60000)
    t_clicked = time.monotonic()
    try:
        _wait(lambda: pg.plan_panel.first_played_at is not None, 20, "the playback to start")
    except AssertionError:
        pp = pg.plan_panel
        raise AssertionError(f"no pose while playing: press reached the server: {pp.play_started_at is not None}, "
                             f"playing {pg.playing}, frame {pg.frame}, drawn {pg.rendered_frame}, "
                             f"UI jobs pending {pg.worker.pending_any()}") from None
    pp = pg.plan_panel
    started = pp.first_played_at - pp.play_started_at  # from the press reaching the server to the first pose drawn
    print(f"click {t_clicked - t_play:.2f} s, press reached the server {pp.play_started_at - t_play:.2f} s after "
          f"the click began, first pose {started:.3f} s later")
    assert started < 1.0, f"playback started {started:.2f} s after Play reached the server"
    assert pg.plan_panel.pose_source == "simulation", (
        f"posed from {pp.pose_source}: record {'missing' if pp.playback is None else 'present'}, "
        f"result v{ctl.result.version}")
    time.sleep(1.5)
    page.get_by_role("button", name="Pause robot", exact=True).click(force=True, timeout=60000)
    from app.ui.timebase import plan_anchors, robot_time_at

    _wait(lambda: not pg.playing and pg.rendered_frame == pg.frame, 20, "the pause")
    f = pg.frame
    assert f > 0, f"playback did not move the frame (at {f})"
    t_robot = round(robot_time_at(f, plan_anchors(pp.plan, pg.n_frames)), 2)
    assert pp.time.value > 0 and abs(pp.time.value - t_robot) < 1e-6, (pp.time.value, t_robot, f)
    _shot(page, "studio_grasp_playback.png", top="Plan")
    page.close()
    # ~60-90 s on an otherwise idle machine; other browser tests sharing the 2 cores make it up to twice as slow
    assert time.monotonic() - t0 < 180
