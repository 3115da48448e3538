"""In headless Chromium: "Draw box in 3D view" puts the 3D view at the recording camera, a rectangle dragged
on the 3D canvas with the mouse becomes the current frame's hand box (mapped through app/ui/box_draw.py, set
as a typed box is) and the pipeline re-runs with it; a second click cancels. Screenshots:
``test-artifacts/studio_draw_box_drag.png`` (while dragging), ``studio_draw_box.png`` (after)."""

from __future__ import annotations

import time

import cv2
import numpy as np

from app.ui.box_draw import pixel_to_screen, screen_rect_to_pixel_box
from test_browser import (ARTIFACTS, _body_has, _wait_3d, _open_folder, _set_number, _wait, browser,  # noqa: F401
                          pytestmark, studio, tab_page)

FRAME = 20
TARGET = (250.0, 150.0, 390.0, 300.0)  # the pixel box the drag aims at


def _scene_canvas(page):
    """Bounding box (page CSS px) of the 3D view's WebGL canvas: the largest canvas on the page."""
    boxes = [b for b in (c.bounding_box() for c in page.locator("canvas").all()) if b]
    return max(boxes, key=lambda b: b["width"] * b["height"])


def _at_camera(client, T) -> bool:
    cam = client.camera
    return (np.linalg.norm(np.asarray(cam.position) - T[:3, 3]) < 1e-3
            and np.linalg.norm(np.asarray(cam.look_at) - (T[:3, 3] + 0.5 * T[:3, 2])) < 1e-3)


def test_draw_a_box_with_the_mouse(studio, browser):  # noqa: F811
    run, store = studio, studio.store
    page = browser.new_page(viewport={"width": 1440, "height": 1000})
    page.goto(run.viser_url)
    _wait(lambda: len(run.viser_server.get_clients()) > 0, 20, "the browser to connect to viser")
    pg = tab_page(run, page)      # the tab's own page: its scene is the tab's (client.scene)
    ctl = pg.controller
    assert ctl.wait_result(timeout=90) is not None and pg.wait_idle(30)
    sid = ctl.session.id
    _body_has(page, "up to date", timeout=30000)
    _wait_3d(page, 60)
    _set_number(page, "Frame", str(FRAME))
    _wait(lambda: pg.rendered_frame == FRAME, 10, "frame 20")
    _open_folder(page, "Fix a box")
    boxes = pg.boxes
    client, = run.viser_server.get_clients().values()
    meta = ctl.session.view_bundle.meta
    T, K = np.asarray(meta.T_world_camera), np.asarray(meta.K)

    # 1. a second click cancels
    page.get_by_role("button", name="Draw box in 3D view").click()
    _wait(lambda: boxes.drawing, 10, "the panel to wait for a rectangle")
    _body_has(page, "Drag a box over the hand")
    page.get_by_role("button", name="Cancel drawing").click()
    _wait(lambda: not boxes.drawing, 10, "the cancel")
    _body_has(page, "Drawing cancelled")
    assert not pg.server.scene._scene_pointer_cb  # the rect-select callback is gone

    # 2. draw: the view moves to the recording camera ...
    v0 = store.annotations(sid)["version"]
    page.get_by_role("button", name="Draw box in 3D view").click()
    _wait(lambda: boxes.drawing and _at_camera(client, T), 10, "the 3D view at the recording camera")
    _body_has(page, "Drag a box over the hand")
    time.sleep(1.5)  # the client applies the pose and fov and echoes them back
    fov, aspect = client.camera.fov, client.camera.aspect
    cb = _scene_canvas(page)
    assert abs(cb["width"] / cb["height"] - aspect) < 0.01, (cb, aspect)
    # ... and shows the frame as the recording camera saw it: the canvas region where the image should be
    # looks like the frame (the frustum's image at the camera) far better than a region shifted by 1/8 image
    page.mouse.move(5, 5)
    time.sleep(0.5)
    shot = cv2.imdecode(np.frombuffer(page.screenshot(), np.uint8), cv2.IMREAD_GRAYSCALE).astype(np.float32)

    def region(x0, y0, x1, y1):
        (s0, t0), (s1, t1) = (pixel_to_screen(p, fov, aspect, K) for p in ((x0, y0), (x1, y1)))
        a = (int(cb["x"] + s0 * cb["width"]), int(cb["y"] + t0 * cb["height"]))
        b = (int(cb["x"] + s1 * cb["width"]), int(cb["y"] + t1 * cb["height"]))
        return cv2.resize(shot[a[1]:b[1], a[0]:b[0]], (160, 120), interpolation=cv2.INTER_AREA)

    frame = cv2.cvtColor(np.asarray(pg.video.image.image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    ref = cv2.resize(frame, (160, 120), interpolation=cv2.INTER_AREA)

    def ncc(a, b):
        a, b = a - a.mean(), b - b.mean()
        return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-9))

    w, h = meta.width, meta.height
    good = ncc(region(0, 0, w, h), ref)
    shifted = ncc(region(w / 8, h / 8, w + w / 8, h + h / 8), ref)
    assert good > 0.8 and good > shifted + 0.1, (good, shifted)

    # 3. ... a rectangle dragged on the canvas with the mouse
    (s0, t0), (s1, t1) = (pixel_to_screen(p, fov, aspect, K) for p in (TARGET[:2], TARGET[2:]))
    x0, y0 = round(cb["x"] + s0 * cb["width"]), round(cb["y"] + t0 * cb["height"])
    x1, y1 = round(cb["x"] + s1 * cb["width"]), round(cb["y"] + t1 * cb["height"])
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move((x0 + x1) / 2, (y0 + y1) / 2, steps=5)
    page.mouse.move(x1, y1, steps=5)
    time.sleep(0.4)
    page.screenshot(path=str(ARTIFACTS / "studio_draw_box_drag.png"))
    page.mouse.up()
    _wait(lambda: (store.annotations(sid)["box_overrides"].get("hand") or {}).get(str(FRAME)) is not None, 15,
          "the drawn box to be saved")
    got = store.annotations(sid)["box_overrides"]["hand"][str(FRAME)]
    # what viser reports for those mouse positions, mapped: s = (x_canvas + 0.5) / canvas width
    smin = ((x0 - cb["x"] + 0.5) / cb["width"], (y0 - cb["y"] + 0.5) / cb["height"])
    smax = ((x1 - cb["x"] + 0.5) / cb["width"], (y1 - cb["y"] + 0.5) / cb["height"])
    want = screen_rect_to_pixel_box(smin, smax, fov, aspect, K, w, h)
    assert np.abs(np.subtract(got, want)).max() <= 3.0, (got, want)
    assert np.abs(np.subtract(got, TARGET)).max() <= 4.0, (got, TARGET)
    assert store.history(sid)["undo"][-1] == f"hand box on frame {FRAME}"  # the typed path's edit label
    assert store.annotations(sid)["version"] > v0
    assert not boxes.drawing and not pg.server.scene._scene_pointer_cb
    assert boxes.text.value == " ".join(f"{v:.0f}" for v in got)
    # the re-run used it
    _wait(lambda: ctl.result is not None and ctl.result.version == store.annotations(sid)["version"]
          and ctl.result.extraction.hand_boxes[FRAME] == got and "hand (yours)" in pg.video.last_overlays,
          30, "the re-run with the drawn box")
    assert pg.wait_idle(20)
    _body_has(page, " ".join(f"{v:.0f}" for v in got))
    _body_has(page, "Draw box in 3D view")
    page.mouse.move(5, 5)
    time.sleep(0.8)
    page.screenshot(path=str(ARTIFACTS / "studio_draw_box.png"))

    # 4. a rectangle outside the image: a clear message, nothing stored
    n_undo = len(store.history(sid)["undo"])
    page.get_by_role("button", name="Draw box in 3D view").click()
    _wait(lambda: boxes.drawing, 10, "drawing again")
    time.sleep(0.5)
    page.mouse.move(cb["x"] + 4, cb["y"] + 4)
    page.mouse.down()
    page.mouse.move(cb["x"] + 24, cb["y"] + 20, steps=4)
    page.mouse.up()
    _body_has(page, "Box not set:")
    _body_has(page, "outside the 640x480 image")
    assert len(store.history(sid)["undo"]) == n_undo and not boxes.drawing

    # 5. the object box the same way (the kind chosen in the panel)
    boxes.kind.value = "object"
    page.get_by_role("button", name="Draw box in 3D view").click()
    _wait(lambda: boxes.drawing, 10, "drawing the object box")
    _body_has(page, "Drag a box over the object")
    time.sleep(0.5)
    page.mouse.move(x0, y0)
    page.mouse.down()
    page.mouse.move(x1, y1, steps=6)
    page.mouse.up()
    _wait(lambda: (store.annotations(sid)["box_overrides"].get("object") or {}).get(str(FRAME)) is not None, 15,
          "the drawn object box to be saved")
    assert store.annotations(sid)["box_overrides"]["object"][str(FRAME)] == got
    assert store.history(sid)["undo"][-1] == f"object box on frame {FRAME}"
    _wait(lambda: ctl.result is not None and ctl.result.version == store.annotations(sid)["version"], 30,
          "the re-run with the object box")
    page.close()
    boxes.kind.value = "hand"
    store.patch(sid, {"box_overrides": {"hand": {str(FRAME): None}, "object": {str(FRAME): None}}},
                label="test: drawn boxes off")
