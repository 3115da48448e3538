"""A standalone 3D replay of a plan: viser's single-file client with the recorded scene (opens from ``file://``)."""

from __future__ import annotations

import contextlib
import io
import socket
from typing import Callable

import numpy as np

from studio.exports.plan_files import _plan_arrays


def demo_point_cloud(bundle, frame: int = 0, stride: int = 4, max_points: int = 40_000
                     ) -> tuple[np.ndarray, np.ndarray]:
    """World points (P, 3) m and their RGB colours (P, 3) uint8 from frame ``frame``'s depth, every
    ``stride``-th pixel (``T_world_camera`` maps the camera's optical frame to the world)."""
    d = bundle.depth(frame)
    if d is None:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8)
    rgb = bundle.color(frame)
    K, T = bundle.meta.K, bundle.meta.T_world_camera
    v, u = np.mgrid[0:d.shape[0]:stride, 0:d.shape[1]:stride]
    z = d[v, u].astype(float)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    pc = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    pw = pc @ T[:3, :3].T + T[:3, 3]
    col = rgb[v, u] if rgb.shape[:2] == d.shape[:2] else np.full((len(pw), 3), 160, np.uint8)
    if len(pw) > max_points:
        keep = np.linspace(0, len(pw) - 1, max_points).astype(int)
        pw, col = pw[keep], col[keep]
    return pw.astype(np.float32), np.asarray(col, np.uint8)


def side_view(base: np.ndarray, centre: np.ndarray, towards: np.ndarray | None = None,
              distance: float = 1.3, height: float = 0.8) -> np.ndarray:
    """A camera position (world, m) looking at ``centre`` from the side of the robot base -> ``centre`` line
    (so the arm does not hide the work), ``distance`` m away and ``height`` m up; on the side of ``towards``
    (e.g. the demonstration camera) when given."""
    d = np.asarray(centre, float) - np.asarray(base, float)
    d[2] = 0.0
    n = np.linalg.norm(d)
    d = d / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    side = np.array([-d[1], d[0], 0.0])
    if towards is not None and np.dot(np.asarray(towards, float) - centre, side) < 0:
        side = -side
    return np.asarray(centre, float) + distance * side - 0.3 * distance * d + np.array([0.0, 0.0, height])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def scene_html(plan: dict, table_height: float | None = None, demo_path: np.ndarray | None = None,
               points: np.ndarray | None = None, colors: np.ndarray | None = None,
               camera_position: np.ndarray | None = None, look_at: np.ndarray | None = None,
               rate_hz: float = 20.0, title: str | None = None,
               on_step: Callable[[], None] | None = None) -> str:
    """A standalone HTML replay of the plan: viser's single-file web client (from the installed viser
    package) with the serialized scene embedded (base64), which viser's client plays back on a timeline
    with play/pause and speed. Opens from ``file://`` without any server or network.

    The scene (world frame, z up, m): the table top (``table_height``; default the robot base height), the
    demonstration's points over the table (``points`` (P, 3) with ``colors`` (P, 3) uint8), the demonstrated hand/TCP path
    (``demo_path`` (N, 3), orange), the planned end-effector path (green), the frames with plan problems (red), a
    label with the plan's validity, and the robot (its URDF meshes)
    moving through the plan, sampled at ``rate_hz`` on the plan's clock (joints interpolated linearly, the
    gripper from its 0..1 command). ``camera_position`` / ``look_at``: the initial view (default: :func:`side_view` of the middle of the robot
    base, the planned path and the demonstration path).
    A viser server runs on a free local port only while the scene is recorded. ``on_step()`` is called per
    recorded sample (progress).
    """
    import viser
    import viser.transforms as vtf
    from viser.extras import ViserUrdf

    from studio.robot.models import load_robot

    names, t, q, g = _plan_arrays(plan)
    T_wr = np.asarray(plan["T_world_robot"], float) if plan.get("T_world_robot") is not None else np.eye(4)
    table = float(T_wr[2, 3] if table_height is None else table_height)
    model = load_robot(str(plan.get("robot") or "panda"), T_world_robot=T_wr)
    with contextlib.redirect_stdout(io.StringIO()):
        server = viser.ViserServer(host="127.0.0.1", port=_free_port(), label="studio export", verbose=False)
    try:
        sc = server.scene
        sc.set_up_direction("+z")
        ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
        ee_pts = ee[:, :3, 3] if len(ee) else np.zeros((0, 3))
        demo_full = np.zeros((0, 3)) if demo_path is None else np.asarray(demo_path, float).reshape(-1, 3)
        demo = demo_full[np.all(np.isfinite(demo_full), axis=1)]
        xy = np.concatenate([T_wr[None, :2, 3], ee_pts[:, :2], demo[:, :2]])
        lo, hi = xy.min(0) - 0.25, xy.max(0) + 0.25
        sc.add_box("/table", color=(196, 170, 130), dimensions=(float(hi[0] - lo[0]), float(hi[1] - lo[1]), 0.02),
                   position=(float((lo[0] + hi[0]) / 2), float((lo[1] + hi[1]) / 2), table - 0.0101))
        if points is not None and len(points):   # the work space only: over the table, not walls or floor
            pts = np.asarray(points, np.float32).reshape(-1, 3)
            cols = np.asarray(colors if colors is not None else np.full((len(pts), 3), 160), np.uint8).reshape(-1, 3)
            keep = (np.all(pts[:, :2] >= lo, axis=1) & np.all(pts[:, :2] <= hi, axis=1)
                    & (pts[:, 2] > table - 0.03) & (pts[:, 2] < table + 0.8))
            if keep.any():
                sc.add_point_cloud("/demo/points", pts[keep], cols[keep], point_size=0.004)
        if len(demo) >= 2:
            sc.add_line_segments("/demo/path", np.stack([demo[:-1], demo[1:]], 1), colors=(240, 140, 20),
                                 thickness=3.0, thickness_units="screen")
        if len(ee_pts) >= 2:
            sc.add_line_segments("/plan/path", np.stack([ee_pts[:-1], ee_pts[1:]], 1), colors=(40, 180, 60),
                                 thickness=3.0, thickness_units="screen")
        v = plan.get("validity") or {}
        for i, prob in enumerate(v.get("problems") or []):   # problems at demonstration frames: red, as in the studio
            f = prob.get("frame")
            if isinstance(f, int) and 0 <= f < len(demo_full) and np.all(np.isfinite(demo_full[f])):
                pos = demo_full[f] + np.array([0.0, 0.0, 0.004 * i])
                sc.add_icosphere(f"/plan/problem_{i}", radius=0.012, color=(220, 40, 40), position=tuple(pos))
        label = title or (f"{plan.get('robot')} plan: {'valid' if v.get('valid') else 'NOT valid'}, "
                          f"{t[-1]:.1f} s" + (f", {len(v.get('problems') or [])} problem(s)" if v.get("problems") else ""))
        sc.add_label("/plan/label", label, position=(float(T_wr[0, 3]), float(T_wr[1, 3]), table + 1.0))
        sc.add_frame("/robot", show_axes=False, wxyz=vtf.SO3.from_matrix(T_wr[:3, :3]).wxyz, position=T_wr[:3, 3])
        urdf = ViserUrdf(server, model.urdf_path, root_node_name="/robot")
        centre = np.concatenate([ee_pts, demo, T_wr[None, :3, 3]]).mean(0) if len(ee_pts) or len(demo) else T_wr[:3, 3]
        if look_at is not None:
            centre = np.asarray(look_at, float)
        if camera_position is None:
            camera_position = side_view(T_wr[:3, 3], centre)
        server.initial_camera.position = tuple(float(x) for x in camera_position)
        server.initial_camera.look_at = tuple(float(x) for x in centre)
        joint_names = urdf.get_actuated_joint_names()
        gs = model.gripper

        def cfg_at(tk: float) -> np.ndarray:
            values = {n: float(np.interp(tk, t, q[:, i])) for i, n in enumerate(names)}
            gk = float(np.interp(tk, t, g))
            for j, o, c in zip(gs.joints, gs.open, gs.closed, strict=True):
                values[j] = o + (c - o) * gk
            for j, val in model.fixed_joints.items():
                values.setdefault(j, val)
            return np.array([values.get(n, 0.0) for n in joint_names], float)

        urdf.update_cfg(cfg_at(0.0))
        serializer = server.get_scene_serializer()
        dt = 1.0 / float(rate_hz)
        n_steps = int(np.floor(float(t[-1]) * rate_hz + 1e-9)) + 1
        for k in range(n_steps):
            if k:
                urdf.update_cfg(cfg_at(min(k * dt, float(t[-1]))))
            serializer.insert_sleep(dt)
            if on_step is not None:
                on_step()
        return serializer.as_html()
    finally:
        with contextlib.redirect_stdout(io.StringIO()):
            server.stop()


def scene_html_for_demo(bundle, extraction, plan: dict, rate_hz: float = 20.0,
                        on_step: Callable[[], None] | None = None) -> str:
    """:func:`scene_html` with the demonstration's first frame as points, its trajectory and table height,
    seen from the side of the robot that the demonstration camera was on."""
    pts, cols = demo_point_cloud(bundle, 0)
    traj = np.asarray(extraction.trajectory_world, float) if extraction is not None else None
    T_wr = np.asarray(plan.get("T_world_robot") or np.eye(4), float)
    ok = traj is not None and bool(np.all(np.isfinite(traj), axis=1).any())
    ref = traj[np.all(np.isfinite(traj), axis=1)].mean(0) if ok else T_wr[:3, 3]
    centre = 0.5 * (ref + T_wr[:3, 3]) + np.array([0.0, 0.0, 0.15])
    position = side_view(T_wr[:3, 3], centre, towards=np.asarray(bundle.meta.T_world_camera, float)[:3, 3])
    th = None if extraction is None else extraction.table_height
    return scene_html(plan, th, traj, pts, cols, camera_position=position, look_at=centre, rate_hz=rate_hz,
                      on_step=on_step)


