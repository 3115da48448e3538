"""The rect-select -> pixel box mapping of app/ui/box_draw.py: round trips through projected 3D points for
several canvas aspects and an off-centre K with fx != fy; degenerate input is refused."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.ui.box_draw import (covering_fov, pixel_to_screen, ray_to_pixel, screen_rect_to_pixel_box,
                             screen_to_view_ray)

W, H = 640, 480
K_CENTRED = np.array([[583.07, 0, 319.5], [0, 583.07, 239.5], [0, 0, 1.0]])
K_OFF = np.array([[610.0, 0, 301.0], [0, 570.0, 262.0], [0, 0, 1.0]])  # off-centre, fx != fy


def _rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + math.sin(angle) * Kx + (1 - math.cos(angle)) * Kx @ Kx


def _screen_of_camera_point(P_cam, fov_y, aspect, R_camera_view=None):
    """Independent forward model: the viewer's pinhole (centred, vertical fov) seeing camera point P_cam."""
    R_camera_view = np.eye(3) if R_camera_view is None else R_camera_view
    P_view = R_camera_view.T @ P_cam
    h = math.tan(fov_y / 2)
    x, y = P_view[0] / P_view[2], P_view[1] / P_view[2]
    return (x / (h * aspect) + 1) / 2, (y / h + 1) / 2


@pytest.mark.parametrize("K", [K_CENTRED, K_OFF], ids=["centred", "off-centre"])
@pytest.mark.parametrize("aspect", [0.6, 916 / 1000, 4 / 3, 16 / 9, 2.4])
def test_round_trip_of_projected_points(K, aspect):
    rng = np.random.default_rng(0)
    fov = covering_fov(K, W, H, aspect)
    for _ in range(20):
        # two 3D points in the camera frame at different depths, inside the image
        pix = rng.uniform([20, 20], [W - 20, H - 20], size=(2, 2))
        z = rng.uniform(0.3, 2.0, size=2)
        P = np.array([np.linalg.solve(K, [u, v, 1.0]) * zi for (u, v), zi in zip(pix, z)])
        proj = np.array([(K @ p)[:2] / p[2] for p in P])  # pixels by K
        sa, sb = (_screen_of_camera_point(p, fov, aspect) for p in P)
        box = screen_rect_to_pixel_box(sa, sb, fov, aspect, K, W, H)
        want = [proj[:, 0].min(), proj[:, 1].min(), proj[:, 0].max(), proj[:, 1].max()]
        np.testing.assert_allclose(box, want, atol=1e-6)
        for p, uv in zip(P, proj):  # and the inverse
            np.testing.assert_allclose(pixel_to_screen(uv, fov, aspect, K), _screen_of_camera_point(p, fov, aspect),
                                       atol=1e-9)


def test_covering_fov_shows_the_whole_image():
    for K in (K_CENTRED, K_OFF):
        for aspect in (0.6, 1.0, 4 / 3, 2.0):
            fov = covering_fov(K, W, H, aspect)
            for corner in ((0, 0), (W, 0), (0, H), (W, H)):
                s, t = pixel_to_screen(corner, fov, aspect, K)
                assert 0.0 < s < 1.0 and 0.0 < t < 1.0, (aspect, corner, s, t)
    # a wide canvas and a centred K: the camera's own vertical fov (times the margin)
    f = covering_fov(K_CENTRED, W, H, 2.0, margin=1.0)
    assert abs(f - 2 * math.atan(max(239.5, 240.5) / 583.07)) < 1e-9


def test_rotated_viewer_goes_through_the_ray():
    """A viewer turned a little against the recording camera (same position): the corners are mapped as rays,
    so the box is the bounding box of the true pixels of the four screen corners."""
    R = _rot([0.3, 1.0, 0.2], math.radians(4))
    fov, aspect = covering_fov(K_OFF, W, H, 1.5), 1.5
    sa, sb = (0.3, 0.35), (0.6, 0.7)
    box = screen_rect_to_pixel_box(sa, sb, fov, aspect, K_OFF, W, H, R)
    corners = [(sa[0], sa[1]), (sb[0], sa[1]), (sb[0], sb[1]), (sa[0], sb[1])]
    pix = np.array([ray_to_pixel(R @ screen_to_view_ray(c, fov, aspect), K_OFF) for c in corners])
    np.testing.assert_allclose(box, [*pix.min(0), *pix.max(0)], atol=1e-9)
    # not the box of an unrotated viewer
    assert np.abs(np.subtract(box, screen_rect_to_pixel_box(sa, sb, fov, aspect, K_OFF, W, H))).max() > 5


def test_clipped_to_the_image_and_corner_order():
    fov, aspect = covering_fov(K_OFF, W, H, 1.2), 1.2
    a = pixel_to_screen((-40, 100), fov, aspect, K_OFF)
    b = pixel_to_screen((200, H + 30), fov, aspect, K_OFF)
    box = screen_rect_to_pixel_box(b, a, fov, aspect, K_OFF, W, H)  # corners in any order
    np.testing.assert_allclose(box, [0, 100, 200, H], atol=1e-6)


@pytest.mark.parametrize("args, match", [
    (((0.4, 0.4), (0.4, 0.6)), "no size"),
    (((0.4, 0.4), (0.6, 0.4)), "no size"),
    (((0.4, float("nan")), (0.6, 0.6)), "finite"),
])
def test_degenerate_rectangles(args, match):
    with pytest.raises(ValueError, match=match):
        screen_rect_to_pixel_box(*args, 1.0, 1.3, K_CENTRED, W, H)


def test_outside_or_tiny_or_bad_view():
    fov, aspect = covering_fov(K_CENTRED, W, H, 1.3), 1.3
    a, b = pixel_to_screen((-200, -200), fov, aspect, K_CENTRED), pixel_to_screen((-50, -20), fov, aspect, K_CENTRED)
    with pytest.raises(ValueError, match="outside"):
        screen_rect_to_pixel_box(a, b, fov, aspect, K_CENTRED, W, H)
    a, b = pixel_to_screen((100, 100), fov, aspect, K_CENTRED), pixel_to_screen((101, 150), fov, aspect, K_CENTRED)
    with pytest.raises(ValueError, match="less than"):
        screen_rect_to_pixel_box(a, b, fov, aspect, K_CENTRED, W, H)
    for fov_bad, asp in ((0.0, 1.3), (math.pi, 1.3), (1.0, 0.0), (1.0, float("inf"))):
        with pytest.raises(ValueError):
            screen_rect_to_pixel_box((0.2, 0.2), (0.6, 0.6), fov_bad, asp, K_CENTRED, W, H)
    with pytest.raises(ValueError, match="K must"):
        screen_rect_to_pixel_box((0.2, 0.2), (0.6, 0.6), 1.0, 1.3, np.zeros((3, 3)), W, H)
    with pytest.raises(ValueError, match="behind"):  # a viewer turned 120 degrees away
        screen_rect_to_pixel_box((0.4, 0.4), (0.6, 0.6), 1.0, 1.3, K_CENTRED, W, H, _rot([0, 1, 0], math.radians(120)))


def test_centred_view_puts_each_pixel_on_its_ray():
    """The frustum image: an off-centre principal point and fx != fy are undone, so a pixel lands where a
    centred square-pixel camera with focal fy sees the same ray (also on a resized image)."""
    import cv2 as _cv2

    from app.ui.draw import centred_view

    W, H = 640, 480
    K = np.array([[600.0 * 1.1, 0.0, 319.5 + 20.0], [0.0, 600.0, 239.5 - 12.0], [0.0, 0.0, 1.0]])
    for scale in (1.0, 0.5):
        w, h = int(W * scale), int(H * scale)
        img = np.zeros((h, w, 3), np.uint8)
        u, v = K[0, 2] + 88.0, K[1, 2] + 40.0           # full-resolution pixel of a test ray
        _cv2.circle(img, (round((u + 0.5) * scale - 0.5), round((v + 0.5) * scale - 0.5)), 2, (255, 255, 255), -1)
        out = centred_view(img, K, W, H)
        ys, xs = np.nonzero(out[..., 0] > 128)
        # where the ray (u - cx) / fx, (v - cy) / fy falls on a centred camera of focal fy
        ue = (W - 1) / 2 + (u - K[0, 2]) / K[0, 0] * K[1, 1]
        ve = (H - 1) / 2 + (v - K[1, 2])
        assert abs((xs.mean() + 0.5) / scale - 0.5 - ue) < 2.5 / scale and abs((ys.mean() + 0.5) / scale - 0.5 - ve) < 2.5 / scale
    centred = np.array([[600.0, 0, 319.5], [0, 600.0, 239.5], [0, 0, 1]])
    img = np.zeros((H, W, 3), np.uint8)
    assert centred_view(img, centred, W, H) is img
