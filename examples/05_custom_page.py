"""05 - serve a custom viser page: the demonstration's point cloud, its camera and a frame slider.

The studio's page is built the same way (viser scene + GUI handles); this shows the pieces on their own:
back-project a depth frame into the world (pixel [u, v] with depth z -> camera optical frame ->
``T_world_camera``), draw the points and the camera frustum, and redraw when the slider moves. It serves
on a free port and runs until Ctrl-C; with ``--test`` it starts, checks the page answers, and exits.

    python examples/05_custom_page.py [BUNDLE] [--test]
"""

from __future__ import annotations

import socket
import sys
import urllib.request

import numpy as np
import viser
import viser.transforms as vtf

import studio
from _demo import demo_bundle


def world_points(bundle, k: int, stride: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Frame ``k``'s depth pixels (every ``stride``-th) as world points (m) and their RGB colours."""
    depth, rgb, K, T = bundle.depth(k), bundle.color(k), bundle.meta.K, bundle.meta.T_world_camera
    v, u = np.mgrid[0:depth.shape[0]:stride, 0:depth.shape[1]:stride]
    z = depth[v, u]
    ok = np.isfinite(z)
    u, v, z = u[ok], v[ok], z[ok]
    cam = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    return (cam @ T[:3, :3].T + T[:3, 3]).astype(np.float32), rgb[v, u]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


bundle = studio.open_bundle(demo_bundle())
server = viser.ViserServer(host="127.0.0.1", port=free_port(), verbose=False)
T = bundle.meta.T_world_camera
K = bundle.meta.K
server.scene.add_camera_frustum("/camera", fov=float(2 * np.arctan2(bundle.meta.height / 2, K[1, 1])),
                                aspect=bundle.meta.width / bundle.meta.height, scale=0.08,
                                wxyz=vtf.SO3.from_matrix(T[:3, :3]).wxyz, position=T[:3, 3])
slider = server.gui.add_slider("frame", min=0, max=len(bundle) - 1, step=1, initial_value=0)


def show(k: int) -> None:
    points, colours = world_points(bundle, k)
    server.scene.add_point_cloud("/points", points=points, colors=colours, point_size=0.004)


slider.on_update(lambda _event: show(int(slider.value)))
show(0)
url = f"http://127.0.0.1:{server.get_port()}"
print(f"serving {url} ({len(bundle)} frames); Ctrl-C stops")
try:
    if "--test" in sys.argv:
        with urllib.request.urlopen(url, timeout=10) as r:
            print("page answers:", r.status)
    else:
        server.sleep_forever()
finally:
    server.stop()
