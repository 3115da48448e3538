"""The 3D scene: the recording camera (with the current frame), the depth as a coloured point cloud, the
table plane, the grasp-point trajectory coloured by phase (approach, contact, transfer, withdraw), the
current grasp point, the hand and object boxes lifted to 3D (box corners at the grasp depth / the object's
depth, with rays from the camera) and the AprilTag frames of the current frame.

Everything is in the world frame (z up, metres), seen through the camera override when there is one.
"""

from __future__ import annotations

import threading

import numpy as np
import viser
import viser.transforms as vtf

from app.ui import (FREE_COLOR, HAND_COLOR, OBJECT_COLOR, camera_fov_aspect, depth_to_world_points, fit_image,
                    pose_wxyz_position)
from app.ui.controller import frame_value
from app.ui.draw import (PHASE_COLORS, TRUTH_COLOR, box_depth, box_segments, centred_view, lift_box, phase_color,
                         phase_segments)
from app.ui.panel import Panel

# every 6th depth pixel (107 x 80 points at 640 x 480), each drawn 6 mm wide: looks like the 4th-pixel cloud,
# and in software WebGL a 3D frame with it takes ~70-85 ms instead of ~85-135 ms (19 k points)
CLOUD_STRIDE = 6
CLOUD_POINT_SIZE_M = 0.006
REVEAL_DELAY_S = 1.0  # the 3D content appears this long after a browser connects
FRUSTUM_IMAGE_WIDTH = 320
VIEW_AZIMUTH_DEG, VIEW_ELEVATION_DEG = 40.0, 50.0  # initial viewer camera, relative to the recording camera


class ScenePanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.scene.set_up_direction("+z")
        # No shadow maps: every frame would render the scene once more per shadow-casting light. In software
        # WebGL (SwiftShader, 916 x 1000 px canvas) that was ~1/3 of a ~300 ms frame (measured under load), and a change is drawn
        # over several frames, so an edit waited for it ~2-3 times before its result showed.
        self.scene.configure_default_lights(True, cast_shadow=False)
        # No environment map (image-based lighting): the default lights light the scene. Sampling the HDRI per
        # pixel for every standard-material mesh (robot, spheres) was ~40 % of a software-WebGL frame.
        self.scene.configure_environment_map(None)
        self.folder = gui.add_folder("3D view", expand_by_default=False)
        with self.folder:
            legend = " ".join(f"<span style='color:rgb{c}'>■</span> {p}" for p, c in PHASE_COLORS.items() if p != "none")
            self.legend = gui.add_markdown(f"Trajectory: {legend}")
            self.show_cloud = gui.add_checkbox("Point cloud", True)
            self.show_traj = gui.add_checkbox("Grasp trajectory", True)
            self.show_boxes = gui.add_checkbox("Boxes in 3D", True, hint="hand and object boxes lifted to their depth")
            self.show_tags = gui.add_checkbox("Tag frames", True)
            self.show_truth = gui.add_checkbox("Ground-truth trajectory", False)
            self.reset_view = gui.add_button("Reset view", icon=viser.Icon.CAMERA)
        self.show_cloud.on_update(lambda _e: self._visible("cloud", self.show_cloud.value))
        self.show_traj.on_update(lambda _e: self._visible("trajectory", self.show_traj.value))
        self.show_truth.on_update(lambda _e: self._visible("truth", self.show_truth.value))
        self.show_boxes.on_update(lambda _e: self.ctx.request_render())
        self.show_tags.on_update(lambda _e: self.ctx.request_render())
        self.reset_view.on_click(lambda _e: self.ctx.worker.submit("view", self.reset_viewer))
        self.nodes: dict[str, object] = {}
        self._camera_key = None
        self._cloud_key = None
        # Everything hangs under /s, hidden until a browser has connected: a browser that connects while
        # the 3D content is visible builds (compiles, in software WebGL) all of it before it paints the
        # panel, which made the page ~1.3 s slower to show its controls and video (measured under load). Hidden again when the
        # last browser leaves.
        self.root = self.scene.add_frame("/s", show_axes=False, visible=False)
        self.scene.add_frame("/s/world", axes_length=0.1, axes_radius=0.003)
        if self.ctx.client is not None:   # a tab's own page: its browser is connecting now
            threading.Timer(REVEAL_DELAY_S, self._reveal, (True,)).start()
        else:
            self.server.on_client_connect(lambda _c: threading.Timer(REVEAL_DELAY_S, self._reveal, (True,)).start())
            self.server.on_client_disconnect(lambda _c: self._reveal(False) if not self.server.get_clients() else None)

    # -- helpers -----------------------------------------------------------------------------
    def _reveal(self, visible: bool) -> None:
        self.ctx.worker.submit("reveal-3d", lambda: setattr(self.root, "visible", bool(visible)))

    def _visible(self, key: str, visible: bool) -> None:
        node = self.nodes.get(key)
        if node is not None:
            node.visible = bool(visible)

    def _clear(self) -> None:
        for node in self.nodes.values():
            node.remove()
        self.nodes.clear()
        self._camera_key = self._cloud_key = None

    def center(self) -> np.ndarray:
        """A point in the middle of the action (world, m): the trajectory's median, else the first depth's."""
        r, s = self.result, self.session
        if r is not None and r.extraction is not None and np.isfinite(r.extraction.trajectory_world).any():
            return np.nanmedian(r.extraction.trajectory_world, axis=0)
        b = s.view_bundle
        if s.gt and s.gt.get("grasp_point_world"):
            g = np.array([p if p is not None else [np.nan] * 3 for p in s.gt["grasp_point_world"]], float)
            if np.isfinite(g).any():
                return np.nanmean(g, axis=0)
        d = b.depth(0) if b.has_depth else None
        if d is not None:
            pts, _ = depth_to_world_points(d, b.color(0), b.meta.K, b.meta.T_world_camera, stride=16)
            if len(pts):
                return np.median(pts, axis=0)
        T = b.meta.T_world_camera
        return T[:3, 3] + 0.5 * T[:3, 2]

    def reset_viewer(self) -> None:
        """Viewer camera beside and above the recording camera, so both the frustum and the scene show."""
        s = self.session
        if s is None:
            return
        T = s.view_bundle.meta.T_world_camera
        center = self.center()
        d = T[:3, 3] - center
        horiz = np.hypot(d[0], d[1])
        dist = 1.5 * float(np.linalg.norm(d))
        az = np.arctan2(d[1], d[0]) + np.radians(VIEW_AZIMUTH_DEG) if horiz > 1e-6 else 0.0
        el = np.radians(VIEW_ELEVATION_DEG)
        eye = center + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        if self.ctx.client is not None:
            clients = [self.ctx.client]
        else:   # the whole server's page: browsers connecting later start there too
            self.server.initial_camera.position = tuple(eye)
            self.server.initial_camera.look_at = tuple(center)
            clients = list(self.server.get_clients().values())
        for client in clients:
            client.camera.position = tuple(eye)
            client.camera.look_at = tuple(center)

    def _place_camera(self) -> None:
        s = self.session
        m = s.view_bundle.meta
        key = (np.asarray(m.K).tobytes(), np.asarray(m.T_world_camera).tobytes())
        if key == self._camera_key and "camera" in self.nodes:
            return
        self._camera_key = key
        fov, aspect = camera_fov_aspect(m.K, m.width, m.height)
        wxyz, pos = pose_wxyz_position(m.T_world_camera)
        cam = self.nodes.get("camera")
        if cam is None:
            self.nodes["camera"] = self.scene.add_camera_frustum(
                "/s/camera", fov=fov, aspect=aspect, scale=0.08, thickness=0.002, color=(40, 40, 40), wxyz=wxyz,
                position=pos, image=np.zeros((2, 2, 3), np.uint8), format="jpeg")
        else:
            cam.fov, cam.aspect, cam.wxyz, cam.position = fov, aspect, wxyz, pos

    # -- panel hooks -------------------------------------------------------------------------
    def on_session(self, session) -> None:
        self._clear()
        if session is None:
            return
        self._place_camera()
        self.nodes["cloud"] = self.scene.add_point_cloud(
            "/s/cloud", points=np.zeros((1, 3), np.float32), colors=np.zeros((1, 3), np.uint8), point_size=CLOUD_POINT_SIZE_M,
            point_shape="square", visible=self.show_cloud.value)
        self._table(session.gt.get("table_height") if session.gt else None)
        if session.gt and session.gt.get("grasp_point_world"):
            g = np.array([p if p is not None else [np.nan] * 3 for p in session.gt["grasp_point_world"]], np.float32)
            seg, _ = phase_segments(g, ["none"] * len(g))
            if len(seg):
                self.nodes["truth"] = self.scene.add_line_segments(
                    "/s/truth", seg, TRUTH_COLOR, thickness=2.0, thickness_units="screen", visible=self.show_truth.value)
        self.reset_viewer()

    def _table(self, height) -> None:
        """The table plane as a 1.2 m grid of line segments (5 cm cells, 25 cm sections) at ``height`` m.

        (Line segments, not viser's shader grid: in software WebGL the grid's full-screen shader slowed the
        page's first paint by about 2 s.)"""
        c = self.center()
        z = float(height) if height is not None else float(c[2]) - 0.05
        half, cell = 0.6, 0.05
        ticks = np.arange(-half, half + 1e-9, cell)
        segs, cols = [], []
        for k, t in enumerate(ticks):
            major = k % 5 == 0
            color = (150, 150, 150) if major else (205, 205, 205)
            segs.append([[c[0] + t, c[1] - half, z], [c[0] + t, c[1] + half, z]])
            segs.append([[c[0] - half, c[1] + t, z], [c[0] + half, c[1] + t, z]])
            cols += [[color, color], [color, color]]
        pts, col = np.asarray(segs, np.float32), np.asarray(cols, np.uint8)
        node = self.nodes.get("table")
        if node is None:
            self.nodes["table"] = self.scene.add_line_segments("/s/table", pts, col, thickness=1.0,
                                                               thickness_units="screen")
        else:
            node.points, node.colors = pts, col

    def on_annotations(self, ann, shown) -> None:
        if self.session is not None:
            self._place_camera()

    def on_result(self, result) -> None:
        ex = result.extraction
        if ex is None:
            return
        self._place_camera()
        if ex.table_height is not None:
            self._table(ex.table_height)
        seg, col = phase_segments(ex.trajectory_world, ex.phase)
        node = self.nodes.get("trajectory")
        if len(seg) == 0:
            if node is not None:
                node.visible = False
            return
        if node is None:
            self.nodes["trajectory"] = self.scene.add_line_segments(
                "/s/trajectory", seg, col, thickness=4.0, thickness_units="screen", visible=self.show_traj.value)
        else:
            node.points, node.colors = seg, col
            node.visible = self.show_traj.value
        if "grasp_point" not in self.nodes:
            self.nodes["grasp_point"] = self.scene.add_icosphere("/s/grasp_point", radius=0.01, color=FREE_COLOR,
                                                                 position=(0.0, 0.0, 0.0), visible=False)

    def on_frame(self, frame: int) -> None:
        s = self.session
        if s is None:
            return
        b = s.view_bundle
        rgb = b.color(frame)
        cam = self.nodes.get("camera")
        if cam is not None:
            shown = self.ctx.shown_image()
            shown = shown if shown is not None else rgb
            # (viser draws a frustum's image centred: an off-centre principal point is moved to the centre)
            cam.image = fit_image(centred_view(shown, b.meta.K, b.meta.width, b.meta.height), FRUSTUM_IMAGE_WIDTH)
        depth = b.depth(frame) if b.has_depth else None
        cloud = self.nodes.get("cloud")
        key = (s.id, frame, self._camera_key)
        if cloud is not None and depth is not None and key != self._cloud_key:  # not again for a new result
            pts, cols = depth_to_world_points(depth, rgb, b.meta.K, b.meta.T_world_camera, stride=CLOUD_STRIDE)
            if len(pts):
                cloud.points, cloud.colors = pts, cols
                self._cloud_key = key
        r = self.result
        ex = r.extraction if r is not None else None
        gp = self.nodes.get("grasp_point")
        if gp is not None and ex is not None:
            p = ex.trajectory_world[frame]
            gp.visible = bool(np.all(np.isfinite(p)))
            if gp.visible:
                gp.position = tuple(float(v) for v in p)
                gp.color = phase_color(ex.phase[frame])
        self._boxes3d(frame, b, depth, ex)
        self._tags(frame, b, ex)

    def _boxes3d(self, frame, b, depth, ex) -> None:
        """The hand box at the grasp point's depth and the object box at its near surface, as rectangles in
        3D, with thin rays from the camera through their corners."""
        rects, rect_cols, rays = [], [], []
        if ex is not None and self.show_boxes.value:
            T = b.meta.T_world_camera
            for kind, color in (("hand", HAND_COLOR), ("object", OBJECT_COLOR)):
                box = frame_value(getattr(ex, f"{kind}_boxes"), frame)
                if box is None:
                    continue
                z = None
                if kind == "hand":
                    p = ex.trajectory_world[frame]
                    if np.all(np.isfinite(p)):
                        z = float((np.asarray(p) - T[:3, 3]) @ T[:3, 2])
                    else:
                        z = box_depth(depth, box, 0.5)
                else:
                    z = box_depth(depth, box)
                if z is None or z <= 0:
                    continue
                corners = lift_box(box, z, b.meta.K, T)
                seg = box_segments(corners, T[:3, 3])
                rects.append(seg[:4])
                rect_cols.append(np.array([color] * 4, np.uint8))
                rays.append(seg[4:])
        self._segments("boxes3d", rects, rect_cols, 3.0)
        self._segments("rays3d", rays, [np.array([(150, 150, 150)] * len(r), np.uint8) for r in rays], 1.0)

    def _segments(self, key: str, segs: list, cols: list, thickness: float) -> None:
        node = self.nodes.get(key)
        if not segs:
            if node is not None:
                node.visible = False
            return
        pts = np.concatenate(segs).astype(np.float32)
        c = np.repeat(np.concatenate(cols)[:, None, :], 2, axis=1)
        if node is None:
            self.nodes[key] = self.scene.add_line_segments(f"/s/{key}", pts, c, thickness=thickness,
                                                           thickness_units="screen")
        else:
            node.points, node.colors, node.visible = pts, c, True

    def _tags(self, frame, b, ex) -> None:
        tags = (frame_value(ex.tags, frame) or []) if ex is not None and ex.tags and self.show_tags.value else []
        T_wc = np.asarray(b.meta.T_world_camera)
        wxyzs, positions = [], []
        for t in tags:
            Tct = t.get("T_camera_tag")
            if Tct is None:
                continue
            Tw = T_wc @ np.asarray(Tct, dtype=float)
            wxyzs.append(vtf.SO3.from_matrix(Tw[:3, :3]).wxyz)
            positions.append(Tw[:3, 3])
        node = self.nodes.get("tags")
        if not wxyzs:
            if node is not None:
                node.visible = False
            return
        w, p = np.array(wxyzs, np.float32), np.array(positions, np.float32)
        if node is None:
            self.nodes["tags"] = self.scene.add_batched_axes("/s/tags", w, p, axes_length=0.03, axes_radius=0.0015)
        else:
            node.batched_wxyzs, node.batched_positions, node.visible = w, p, True
