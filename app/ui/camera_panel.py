"""The camera panel: the recording camera's pose ``T_world_camera`` and intrinsics ``K``, editable.

Edits are stored as an annotation override (``annotations.camera``), never written into ``meta.json``; the
pipeline gets a bundle whose meta is ``dataclasses.replace(bundle.meta, K=..., T_world_camera=...)``
(:func:`studio.session.with_camera`). The video's reprojection overlay (table grid, trajectory) and the
table plane's tilt shown here tell at a glance whether the calibration is right: the fitted table should
be level (tilt near 0 degrees) and the grid should lie on it.

Orientation is edited as roll, pitch, yaw in degrees (``viser.transforms.SO3`` convention:
R = Rz(yaw) Ry(pitch) Rx(roll)) of the camera's optical frame in the world.
"""

from __future__ import annotations

import json

import numpy as np
import viser
import viser.transforms as vtf

from app.ui.panel import Panel, user_event


def pose_to_fields(T: np.ndarray) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(position m, (roll, pitch, yaw) degrees) of a 4x4 ``T_world_camera``."""
    rpy = vtf.SO3.from_matrix(np.asarray(T)[:3, :3]).as_rpy_radians()
    pos = tuple(round(float(v), 4) for v in np.asarray(T)[:3, 3])
    return pos, tuple(round(float(np.degrees(a)), 2) for a in (rpy.roll, rpy.pitch, rpy.yaw))


def fields_to_pose(position, rpy_deg) -> np.ndarray:
    """The 4x4 ``T_world_camera`` of a position (m) and roll, pitch, yaw (degrees)."""
    r = [float(np.radians(a)) for a in rpy_deg]
    T = np.eye(4)
    T[:3, :3] = vtf.SO3.from_rpy_radians(r[0], r[1], r[2]).as_matrix()
    T[:3, 3] = [float(v) for v in position]
    return T


def table_tilt_deg(bundle, frames: int = 2) -> tuple[float, float] | None:
    """(tilt of the fitted table plane from horizontal in degrees, its height m) with ``bundle``'s camera."""
    from studio.perception.geometry import table_plane

    if not bundle.has_depth:
        return None
    n = len(bundle)
    idx = np.linspace(0, n - 1, min(frames, n)).astype(int)
    plane = table_plane([bundle.depth(int(i)) for i in idx], bundle.meta.K, bundle.meta.T_world_camera)
    if plane is None:
        return None
    tilt = float(np.degrees(np.arccos(min(1.0, abs(float(plane.normal[2]))))))
    return tilt, float(plane.height)


class CameraPanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Camera calibration", expand_by_default=False)
        with self.folder:
            self.position = gui.add_vector3("Position (m)", (0.0, 0.0, 0.0), step=0.005,
                                            hint="camera optical centre in the world, metres")
            self.rpy = gui.add_vector3("Roll pitch yaw (deg)", (0.0, 0.0, 0.0), step=0.5,
                                       hint="orientation of the camera's optical frame in the world")
            self.focal = gui.add_vector2("Focal fx fy (px)", (500.0, 500.0), step=1.0, min=(1.0, 1.0))
            self.center = gui.add_vector2("Centre cx cy (px)", (320.0, 240.0), step=1.0)
            self.reset = gui.add_button("Reset to the bundle's calibration", icon=viser.Icon.REFRESH)
            self.info = gui.add_markdown("")
        for h in (self.position, self.rpy, self.focal, self.center):
            h.on_update(self._on_change)
        self.reset.on_click(lambda _e: self.controller.edit({"camera": None}, label="reset camera"))
        self._tilt_key: str | None = None

    def _on_change(self, event) -> None:
        if not user_event(event) or self.session is None:
            return
        T = fields_to_pose(self.position.value, self.rpy.value)
        fx, fy = self.focal.value
        cx, cy = self.center.value
        K = [[float(fx), 0.0, float(cx)], [0.0, float(fy), float(cy)], [0.0, 0.0, 1.0]]
        self.controller.edit({"camera": {"K": K, "T_world_camera": T.tolist()}}, label="camera calibration",
                             coalesce="camera", shown=True)

    def show(self, session) -> None:
        meta = session.view_bundle.meta
        pos, rpy = pose_to_fields(meta.T_world_camera)
        K = np.asarray(meta.K)
        for h, v in ((self.position, pos), (self.rpy, rpy), (self.focal, (float(K[0, 0]), float(K[1, 1]))),
                     (self.center, (float(K[0, 2]), float(K[1, 2])))):
            if tuple(round(float(a), 4) for a in h.value) != tuple(round(float(a), 4) for a in v):
                h.value = v

    def _update_info(self) -> None:
        s = self.session
        if s is None:
            self.info.content = ""
            return
        key = json.dumps(s.ann.get("camera"), sort_keys=True)
        if key == self._tilt_key:
            return
        self._tilt_key = key
        tilt = table_tilt_deg(s.view_bundle)
        src = "**your override** (meta.json unchanged)" if s.ann.get("camera") else "the bundle's meta.json"
        if tilt is None:
            self.info.content = f"Calibration from {src}. No table plane found in the depth."
            return
        warn = " — **check the pose**: the table should be level" if tilt[0] > 3.0 else ""
        self.info.content = (f"Calibration from {src}.\n\nTable plane: tilt **{tilt[0]:.1f}°** from horizontal, "
                             f"height {tilt[1]:.3f} m{warn}.")

    def on_session(self, session) -> None:
        self._tilt_key = None
        self.info.content = ""
        if session is not None:
            self.show(session)  # the table tilt follows with the first result (it reads depth frames)

    def on_annotations(self, ann, shown) -> None:
        s = self.session
        if s is not None and not shown:
            self.show(s)

    def on_result(self, result) -> None:
        self._update_info()
