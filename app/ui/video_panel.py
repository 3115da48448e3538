"""The video panel: the current frame with what perception found drawn on it, and the playback controls.

Drawn on the frame: the detected hand (orange, labelled with the detector that made it) and object (blue)
boxes (thicker, labelled "yours" where the user fixed the box on this frame), the hand's 21 keypoints and
skeleton when the detector gives them (green: placed in 3D by their own depth, yellow: inferred, white:
2D only), the ground truth dashed and thin (optional, synthetic bundles), AprilTag
corners with ids, and the reprojection overlay: the table plane's 10 cm grid and the 3D grasp-point
trajectory drawn back through the (possibly edited) camera, which shows a bad calibration at a glance.
A bar along the bottom is red while the frame is inside a contact window in use.
"""

from __future__ import annotations

import json

import numpy as np
import viser

from app.ui import HAND_COLOR, OBJECT_COLOR, draw_contact_bar, in_windows
from app.ui.controller import frame_value
from app.ui.draw import ReprojectionLayer, draw_dashed_box, draw_hand_keypoints, draw_tags, overlay_boxes
from app.ui.panel import Panel, user_event
from app.ui.timebase import fmt_s, plan_anchors, robot_time_at

SPEEDS = {"0.25x": 0.25, "0.5x": 0.5, "1x": 1.0, "2x": 2.0, "4x": 4.0}
__all__ = ["VideoPanel", "SPEEDS", "fmt_s"]


class VideoPanel(Panel):
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Video")
        with self.folder:
            self.image = gui.add_image(np.zeros((120, 160, 3), np.uint8), format="jpeg", jpeg_quality=85)
            self.status = gui.add_markdown("")
            self.frame_slider = gui.add_slider("Frame", min=0, max=1, step=1, initial_value=0,
                                               hint="frame shown in the video, the plots and the 3D view")
            self.frame_slider.on_update(self._on_frame_slider)
            self.play_button = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY, hint="play / pause")
            self.play_button.on_click(lambda _e: self.ctx.toggle_play())
            self.speed = gui.add_dropdown("Speed", tuple(SPEEDS), initial_value="1x")
            self.speed.on_update(lambda _e: self.ctx.set_speed(SPEEDS[self.speed.value]))
            self.show_detections = gui.add_checkbox("Detections", True, hint="detected hand and object boxes")
            self.show_truth = gui.add_checkbox("Ground truth", False, hint="true boxes, dashed (synthetic bundles)")
            self.show_tags = gui.add_checkbox("Tags", True, hint="AprilTag corners and ids (tongs bundles)")
            self.show_reprojection = gui.add_checkbox(
                "Reprojection", True, hint="the table grid and the 3D trajectory drawn back through the camera: "
                                           "they slide off the table and the hand when the calibration is wrong")
            for h in (self.show_detections, self.show_truth, self.show_tags, self.show_reprojection):
                h.on_update(lambda _e: self.ctx.request_render())
        self.last_overlays: list[str] = []  # labels drawn on the last frame (tests read it)
        self._layer_cache: tuple | None = None
        self._anchors: tuple | None = None   # (plan key, anchors) of the shown plan (app/ui/timebase.py)

    def _layer(self, s, r, b) -> ReprojectionLayer:
        """The reprojection overlay for the shown camera and result (cached: built once per change)."""
        key = (r.version, json.dumps(s.ann.get("camera"), sort_keys=True), bool(self.show_truth.value), s.id)
        if self._layer_cache is None or self._layer_cache[0] != key:
            ex = r.extraction
            center = np.nanmedian(ex.trajectory_world, axis=0) if np.isfinite(ex.trajectory_world).any() else None
            truth = None
            if self.show_truth.value and s.gt and s.gt.get("grasp_point_world"):
                truth = np.array([p if p is not None else [np.nan] * 3 for p in s.gt["grasp_point_world"]], float)
            layer = ReprojectionLayer((b.meta.height, b.meta.width), b.meta.K, b.meta.T_world_camera,
                                      ex.trajectory_world, ex.phase, ex.table_height, center, truth)
            self._layer_cache = (key, layer)
        return self._layer_cache[1]

    def _on_frame_slider(self, event) -> None:
        if user_event(event):
            self.ctx.set_frame(int(self.frame_slider.value))

    def set_playing(self, playing: bool) -> None:
        self.play_button.label = "Pause" if playing else "Play"
        self.play_button.icon = viser.Icon.PLAYER_PAUSE if playing else viser.Icon.PLAYER_PLAY

    def on_session(self, session) -> None:
        self.show_truth.visible = bool(session is not None and session.gt)
        if session is None:
            self.status.content = ""
            return
        self.frame_slider.max = max(1, session.n_frames - 1)
        self.frame_slider.value = 0

    def draw(self, frame: int) -> np.ndarray | None:
        """The annotated video frame ``frame`` (RGB), or None without a session."""
        s = self.session
        if s is None:
            return None
        b = s.view_bundle
        rgb = b.color(frame)
        r = self.result
        ex = r.extraction if r is not None else None
        img = rgb
        labels: list[str] = []
        if ex is not None and self.show_reprojection.value:
            img = self._layer(s, r, b).draw(img, frame)
            labels.append("reprojection")
        if self.show_truth.value and s.gt:
            for key, color in (("hand_box", HAND_COLOR), ("object_box", OBJECT_COLOR)):
                box = frame_value(s.gt.get(key), frame)
                if box is not None:
                    img = draw_dashed_box(img, box, color, thickness=1)
                    labels.append(f"{key} (truth)")
        if ex is not None and self.show_tags.value and ex.tags:
            tags = frame_value(ex.tags, frame) or []
            if tags:
                img = draw_tags(img, tags)
                labels += [f"tag {t.get('id')}" for t in tags]
        if ex is not None and self.show_detections.value:
            img = self._detections(img, s, ex, frame, labels)
        windows = r.windows if r is not None else (s.ann.get("contact_windows") or [])
        img = draw_contact_bar(img, bool(in_windows(frame, windows)), frame, s.n_frames)
        self.last_overlays = labels
        return img

    @staticmethod
    def _detections(img: np.ndarray, s, ex, frame: int, labels: list[str]) -> np.ndarray:
        """``img`` with the frame's detected boxes (the hand's labelled with its detector) and the hand's
        keypoints; their labels are appended to ``labels``."""
        over = (s.ann.get("box_overrides") or {})
        boxes = []
        hb = frame_value(ex.hand_boxes, frame)
        fixed = str(frame) in (over.get("hand") or {})
        det = frame_value(getattr(ex, "hand", None), frame)
        if hb is not None:
            who = getattr(det, "detector", None)
            boxes.append((hb, HAND_COLOR, "hand (yours)" if fixed else f"hand ({who})" if who else "hand",
                          4 if fixed else 2))
        if det is not None and getattr(det, "keypoints", None) is not None and not fixed:
            hp = getattr(ex, "handpose", None)
            p3 = frame_value(hp.pose3d, frame) if hp is not None else None
            img = draw_hand_keypoints(img, det.keypoints, None if p3 is None else p3.source)
            labels.append("hand keypoints")
        ob = frame_value(ex.object_boxes, frame)
        ofixed = str(frame) in (over.get("object") or {})
        if ob is not None:
            src = frame_value(ex.object_sources, frame)
            lab = "object (yours)" if ofixed else ("object" + (f" ({src})" if src and src != "detected" else ""))
            boxes.append((ob, OBJECT_COLOR, lab, 4 if ofixed else 2))
        labels += [b[2] for b in boxes]
        return overlay_boxes(img, boxes)

    def on_frame(self, frame: int) -> None:
        s = self.session
        if s is None:
            return
        img = self.draw(frame)
        r = self.result
        windows = r.windows if r is not None else (s.ann.get("contact_windows") or [])
        contact = bool(in_windows(frame, windows))
        phase = ""
        if r is not None and r.extraction is not None:
            phase = f" · {frame_value(r.extraction.phase, frame)}"
        self.image.image = img
        self.status.content = (f"frame **{frame}** / {s.n_frames - 1} · {fmt_s(frame, s.fps)}"
                               + self._robot_time(r, s.n_frames, frame) + " · "
                               + ("<span style='color:#e61e28'>**in contact**</span>" if contact else "no contact")
                               + phase)
        if int(self.frame_slider.value) != frame:
            self.frame_slider.value = frame  # fires on_update without a client: ignored

    def _robot_time(self, r, n_frames: int, frame: int) -> str:
        """`` · robot 3.20 s``: the plan's time at ``frame`` on the one timeline ("" without a plan)."""
        plan = (r.stages.get("plan") if r is not None else None) or {}
        if plan.get("pending") or plan.get("error") or "times" not in plan:
            return ""
        key = (plan.get("_key"), n_frames)
        if self._anchors is None or self._anchors[0] != key:
            self._anchors = (key, plan_anchors(plan, n_frames))
        return f" · robot {robot_time_at(frame, self._anchors[1]):.2f} s"
