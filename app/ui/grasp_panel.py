"""The "Grasp" panel: see and edit where the robot grasps, per contact window.

In 3D (under ``/s/grasp``): a transform gizmo at the grasp in use of the selected contact window (at its
first contact point), with the gripper drawn on it; a small grey sphere at the demonstrated first contact
point; the top grasp candidates of that window (:func:`studio.grasps.propose_grasps`) drawn as small
grippers coloured by score (red = lowest, green = highest), each with a clickable sphere at its centre.

Edits (each one annotation edit through the controller: saved, one undo step, re-planned):

* dragging the gizmo (saved on release), an orientation preset (top-down: approach straight down keeping
  the closing direction's heading; side: horizontal approach from the robot base towards the grasp), the
  "Offset from contact" vector (the grasp centre minus the first contact point, metres), "Snap to object"
  (the nearest valid candidate, :func:`studio.grasps.snap`) and a click on a candidate set the window's
  user grasp (the plan's grasp source becomes ``user``);
* "Use proposals (reset)" drops the window's user grasp (the plan goes back to the best proposal, or the
  grasp offset when there is none).

Annotation format (``annotations["grasp"]``, a JSON object or null)::

    {"windows": {"<window index>": 4x4 T_world_grasp}}     world, metres; the end-effector frame of
                                                           studio.planning.retarget (z approach, y closing)

The robot base and speed scaling are the top-level annotations ``base_xy_yaw`` and ``speed`` (sessions of
an earlier version kept them in ``annotations["grasp"]``: :func:`studio.annotations.migrate` moves them).

The helpers at the top are pure (no viser) and unit-testable.
"""

from __future__ import annotations

import time
import traceback
from typing import Any

import numpy as np
import viser
import viser.transforms as vtf

from app.ui.panel import Panel, user_event
from studio.annotations import Annotations, migrate

GIZMO_SCALE = 0.12           # m
CANDIDATE_RADIUS = 0.007     # m, the clickable sphere at a candidate's centre
GRIPPER_COLOR = (240, 160, 20)
CONTACT_MARK_COLOR = (90, 90, 90)
_UNSET: Any = object()


# -- annotations ---------------------------------------------------------------------------------
def grasp_annotation(ann: dict | None) -> dict:
    """A copy of ``annotations["grasp"]`` in its current form (:func:`studio.annotations.migrate`) as a
    dict (``{}`` when null)."""
    g = migrate(ann or {}).get("grasp")
    return g if isinstance(g, dict) else {}


def user_grasps(ann: dict | None) -> dict[str, Any]:
    """The user's grasp per contact window: ``{str(window index): 4x4 T_world_grasp (list)}``."""
    return Annotations.load(ann).user_grasps


def placement(ann: dict | None) -> tuple[list[float] | None, float | None]:
    """The robot base ([x, y] m, yaw deg; None = default) and speed scaling (None = default) in ``ann``
    (:class:`studio.annotations.Annotations`: sessions of an earlier version, which kept them in
    ``annotations["grasp"]``, are migrated)."""
    a = Annotations.load(ann)
    return a.base_xy_yaw, a.speed


def placement_edit(ann: dict | None, base: Any = _UNSET, speed: Any = _UNSET) -> dict:
    """The annotation edit (fields for :meth:`Controller.edit`) setting the robot ``base`` ([x, y, yaw_deg]
    or None = default) and / or ``speed`` (or None = default): top-level ``base_xy_yaw`` / ``speed``; a copy
    that an unmigrated ``ann`` still keeps in ``annotations["grasp"]`` is dropped so that it cannot come back."""
    out: dict = {}
    raw = (ann or {}).get("grasp")
    g = dict(raw) if isinstance(raw, dict) else {}
    legacy = False
    for k, v in (("base_xy_yaw", base), ("speed", speed)):
        if v is _UNSET:
            continue
        out[k] = None if v is None else ([float(x) for x in v] if k == "base_xy_yaw" else float(v))
        legacy = g.pop(k, None) is not None or legacy
    if legacy:
        out["grasp"] = g or None
    return out


def grasp_edit(ann: dict | None, window: int, T_world_grasp: np.ndarray | None) -> dict:
    """The annotation edit setting (``T_world_grasp`` 4x4, world m) or dropping (None) the user grasp of
    contact window ``window`` (0-based), keeping everything else in ``annotations["grasp"]``."""
    g = grasp_annotation(ann)
    w = dict(g.get("windows") or {})
    if T_world_grasp is None:
        w.pop(str(window), None)
    else:
        w[str(window)] = np.round(np.asarray(T_world_grasp, float), 6).tolist()
    if w:
        g["windows"] = w
    else:
        g.pop("windows", None)
    return {"grasp": g or None}


# -- geometry ------------------------------------------------------------------------------------
def first_contact(extraction, window: int) -> np.ndarray | None:
    """The first finite grasp point (world, m) of contact window ``window``, or None."""
    if extraction is None or not 0 <= window < len(extraction.contact_windows):
        return None
    s, e = extraction.contact_windows[window]
    seg = np.asarray(extraction.trajectory_world[s:e + 1], float)
    ok = np.all(np.isfinite(seg), axis=1)
    return seg[int(np.argmax(ok))].copy() if ok.any() else None


def grasp_in_use(plan: dict | None, window: int, ann: dict | None, contact: np.ndarray | None
                 ) -> tuple[np.ndarray | None, str, dict]:
    """The grasp pose of contact window ``window`` (4x4, world m), its source ('user', 'proposal', 'offset'
    or 'none') and the plan's record of it: the user's grasp when set (shown at once, before the re-plan),
    else the plan's proposal, else the planned end-effector pose when the gripper closes (the offset)."""
    info: dict = {}
    if plan and not plan.get("pending") and not plan.get("error"):
        ws = ((plan.get("grasp") or {}).get("windows") or [])
        info = dict(ws[window]) if 0 <= window < len(ws) else {}
    user = user_grasps(ann).get(str(window))
    if user is not None:
        try:
            T = np.asarray(user, float)
            if T.shape == (4, 4) and np.all(np.isfinite(T)):
                return T, "user", info
        except (TypeError, ValueError):
            pass
    if info.get("T_world_grasp") is not None:
        return np.asarray(info["T_world_grasp"], float), info.get("source", "proposal"), info
    if plan and plan.get("times") and plan.get("ee_poses"):
        closes = [s for s in plan.get("skills") or [] if s.get("event") == "close" and s.get("skill") == window + 1]
        if closes:
            times = np.asarray(plan["times"], float)
            k = int(np.clip(np.searchsorted(times, float(closes[0]["time"])), 0, len(times) - 1))
            return np.asarray(plan["ee_poses"][k], float), info.get("source", "offset"), info
    if contact is not None:
        from studio.planning.retarget import top_down_rotation

        T = np.eye(4)
        T[:3, :3] = top_down_rotation(np.array([0.0, 1.0, 0.0]))
        T[:3, 3] = contact
        return T, "none", info
    return None, "none", info


def preset_pose(T_world_grasp: np.ndarray, preset: str, base_xy: np.ndarray | None = None) -> np.ndarray:
    """``T_world_grasp`` with its orientation replaced, position kept. ``preset``: 'top-down' (approach
    straight down, closing along the current closing axis' heading) or 'side' (horizontal approach from
    the robot base at ``base_xy`` (world m) towards the grasp; along +x without a base)."""
    from studio.planning.retarget import side_rotation, top_down_rotation

    T = np.asarray(T_world_grasp, float).copy()
    if preset == "top-down":
        closing = T[:3, 1]
        if np.linalg.norm(closing[:2]) < 1e-3:  # closing vertical: use the approach's heading instead
            closing = np.cross([0.0, 0.0, 1.0], T[:3, 2])
        T[:3, :3] = top_down_rotation(closing)
    elif preset == "side":
        d = T[:2, 3] - np.asarray(base_xy, float)[:2] if base_xy is not None else np.array([1.0, 0.0])
        if np.linalg.norm(d) < 1e-6:
            d = np.array([1.0, 0.0])
        T[:3, :3] = side_rotation(np.array([d[0], d[1], 0.0]))
    else:
        raise ValueError(f"unknown orientation preset {preset!r}; use 'top-down' or 'side'")
    return T


def gripper_segments(T_world_grasp: np.ndarray | None, opening: float = 0.08, finger_depth: float = 0.045,
                     tip: float = 0.01, stem: float = 0.05) -> np.ndarray:
    """A parallel-jaw gripper as 4 line segments (4, 2, 3): two fingers (``opening`` m apart along ee y,
    ``finger_depth`` long, tips ``tip`` beyond the grasp centre along the approach ee z), the palm bar
    and the wrist stem. In the grasp frame when ``T_world_grasp`` is None, else in the world."""
    h, z0 = opening / 2, tip - finger_depth
    seg = np.array([[[0, -h, tip], [0, -h, z0]], [[0, h, tip], [0, h, z0]], [[0, -h, z0], [0, h, z0]],
                    [[0, 0, z0], [0, 0, z0 - stem]]], float)
    if T_world_grasp is None:
        return seg
    T = np.asarray(T_world_grasp, float)
    return seg @ T[:3, :3].T + T[:3, 3]


def score_colors(scores) -> np.ndarray:
    """(N, 3) uint8 RGB from red (the lowest score of ``scores``) over yellow to green (the highest)."""
    s = np.asarray(scores, float).reshape(-1)
    if len(s) == 0:
        return np.zeros((0, 3), np.uint8)
    span = float(s.max() - s.min())
    u = (s - s.min()) / span if span > 1e-9 else np.ones_like(s)
    r = np.where(u < 0.5, 1.0, 2.0 * (1.0 - u))
    g = np.where(u < 0.5, 2.0 * u, 1.0)
    return (np.stack([r, g, 0.15 * np.ones_like(u)], 1) * 220).astype(np.uint8)


def pose_to_wxyz_position(T: np.ndarray) -> tuple[tuple[float, ...], tuple[float, ...]]:
    T = np.asarray(T, float)
    return tuple(float(v) for v in vtf.SO3.from_matrix(T[:3, :3]).wxyz), tuple(float(v) for v in T[:3, 3])


def wxyz_position_to_pose(wxyz, position) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = vtf.SO3(np.asarray(wxyz, float)).as_matrix()
    T[:3, 3] = np.asarray(position, float)
    return T


# -- the panel -----------------------------------------------------------------------------------
class GraspPanel(Panel):
    """See the module docstring. Public state (tests, benchmarks): ``window`` (selected, 0-based),
    ``shown_source`` (grasp source of the plan on screen), ``shown_plan_version`` (annotations version of
    the result whose plan is on screen), ``pose`` (the gizmo's 4x4), ``candidates`` (of the window)."""

    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Grasp", expand_by_default=True)
        with self.folder:
            self.info = gui.add_markdown("")
            self.window_choice = gui.add_dropdown("Grasp window", ("(none)",), hint="the contact window whose grasp "
                                                  "is shown and edited")
            self.offset = gui.add_vector3("Offset from contact", (0.0, 0.0, 0.0), step=0.005,
                                          hint="grasp centre minus the first contact point (world x, y, z in m); "
                                               "sets your grasp and re-plans")
            self.presets = gui.add_button_group("Orientation", ("Top-down", "Side"),
                                                hint="turn the grasp: straight down, or horizontal from the robot")
            self.snap_button = gui.add_button("Snap to object", icon=viser.Icon.MAGNET,
                                              hint="move the grasp to the nearest valid grasp candidate")
            self.reset_button = gui.add_button("Use proposals (reset)", icon=viser.Icon.REFRESH,
                                               hint="drop your grasp of this window: the best proposal is used")
            self.show_candidates = gui.add_checkbox("Show candidates", True,
                                                    hint="the top grasp candidates, coloured by score; click one")
            self.cand_info = gui.add_markdown("")
        self.window_choice.on_update(self._on_window)
        self.offset.on_update(self._on_offset)
        self.presets.on_click(lambda e: self._on_preset(e.target.value))
        self.snap_button.on_click(lambda _e: self.snap())
        self.reset_button.on_click(lambda _e: self.reset())
        self.show_candidates.on_update(lambda _e: self.ctx.worker.submit("grasp-view", self.refresh))
        self.window = 0
        self.pose: np.ndarray | None = None
        self.contact: np.ndarray | None = None
        self.shown_source: str | None = None
        self.shown_plan_version: int | None = None
        self.candidates: list = []
        self.cand_warnings: list[str] = []
        self._cand_key = None
        self._cand_nodes: list = []
        self._dragging = False
        self.edit_at: float | None = None  # monotonic time of the last grasp edit from this panel
        self.gizmo = None
        self._gripper = None
        self._contact_mark = None

    # -- 3D nodes ----------------------------------------------------------------------------
    def _ensure_nodes(self) -> None:
        if self.gizmo is not None:
            return
        self.gizmo = self.scene.add_transform_controls("/s/grasp/gizmo", scale=GIZMO_SCALE, line_width=2.0,
                                                       depth_test=False, visible=False)
        self.gizmo.on_update(self._on_gizmo)
        self._gripper = self.scene.add_line_segments("/s/grasp/gizmo/gripper", gripper_segments(None),
                                                     GRIPPER_COLOR, thickness=4.0, thickness_units="screen")
        self._contact_mark = self.scene.add_icosphere("/s/grasp/contact", radius=0.006, color=CONTACT_MARK_COLOR,
                                                      visible=False)

    def _clear_candidates(self) -> None:
        for h in self._cand_nodes:
            try:
                h.remove()
            except Exception:
                pass
        self._cand_nodes = []
        self._cand_key = None

    # -- state from the result ---------------------------------------------------------------
    def _plan(self) -> dict | None:
        r = self.result
        return (r.stages.get("plan") or None) if r is not None else None

    def _n_windows(self) -> int:
        r = self.result
        return len(r.extraction.contact_windows) if r is not None and r.extraction is not None else 0

    def _base_xy(self) -> np.ndarray | None:
        p = self._plan()
        if p and p.get("T_world_robot") is not None:
            return np.asarray(p["T_world_robot"], float)[:2, 3]
        return None

    # -- page hooks (UI worker) --------------------------------------------------------------
    def on_session(self, session) -> None:
        self.window, self.pose, self.contact = 0, None, None
        self.shown_source, self.shown_plan_version = None, None
        self.candidates, self.cand_warnings = [], []
        self._clear_candidates()
        self._ensure_nodes()
        self.gizmo.visible = False
        self._contact_mark.visible = False
        self.info.content = "" if session is None else "waiting for the plan…"
        self.cand_info.content = ""

    def on_annotations(self, ann, shown) -> None:
        # the controls only: the gizmo, contact mark and candidates move with the result that follows (a
        # scene change here would start a 3D frame, 100-250 ms in software WebGL, that the result then waits for)
        self.refresh(scene=False)

    def on_result(self, result) -> None:
        try:
            self.refresh()
        except Exception:
            print(f"studio ui: grasp view failed:\n{traceback.format_exc()}")

    def refresh(self, scene: bool = True) -> None:
        """Redraw from the shown result and annotations (UI worker); ``scene`` False: the GUI controls only."""
        s, r = self.session, self.result
        self._ensure_nodes()
        n = self._n_windows()
        if s is None or r is None or n == 0:
            self.pose, self.contact, self.candidates = None, None, []
            self.gizmo.visible = False
            self._contact_mark.visible = False
            self._clear_candidates()
            self.info.content = "" if s is None else ("no contact window: nothing to grasp" if r is not None
                                                      else "waiting for the extraction…")
            return
        ex = r.extraction
        options = tuple(f"{k + 1}: frames {a}–{b}" for k, (a, b) in enumerate(ex.contact_windows))
        if tuple(self.window_choice.options) != options:
            self.window_choice.options = options
        self.window = int(np.clip(self.window, 0, n - 1))
        if self.window_choice.value != options[self.window]:
            self.window_choice.value = options[self.window]
        plan = self._plan()
        self.contact = first_contact(ex, self.window)
        T, source, info = grasp_in_use(plan, self.window, s.ann, self.contact)
        if not self._dragging and T is not None:
            self.pose = T
            if scene:
                wxyz, pos = pose_to_wxyz_position(T)
                self.gizmo.wxyz, self.gizmo.position = wxyz, pos
                self.gizmo.visible = True
            if self.contact is not None:
                off = tuple(round(float(v), 4) for v in T[:3, 3] - self.contact)
                if tuple(round(float(v), 4) for v in self.offset.value) != off:
                    self.offset.value = off
        if self.contact is not None and scene:
            self._contact_mark.position = tuple(float(v) for v in self.contact)
            self._contact_mark.visible = True
        ready = plan is not None and not plan.get("pending") and not plan.get("error")
        if ready:
            self.shown_source = info.get("source")
            self.shown_plan_version = r.version
        self.info.content = self._info_markdown(plan, source, info, r, ex)
        if scene:
            self._draw_candidates(plan)

    def _info_markdown(self, plan, source, info, r, ex) -> str:
        a, b = ex.contact_windows[self.window]
        head = f"**Window {self.window + 1}** (frames {a}–{b}): "
        if plan is None or plan.get("pending"):
            return head + f"grasp **{source}** · re-planning…"
        if plan.get("error"):
            return head + f"grasp **{source}** · <span style='color:#c83c32'>no plan</span>: {plan['error']}"
        used = info.get("source", "?")
        score = f", score {float(info['score']):.2f}" if info.get("score") is not None else ""
        why = f" ({info['why']})" if info.get("why") else ""
        return head + f"plan grasps from **{used}**{score}{why} · plan of v{r.version}"

    def _draw_candidates(self, plan) -> None:
        per = self.ctx.grasp_candidates((plan or {}).get("_candidates_key"))
        if per is None:
            if self._cand_key is None:
                self.cand_info.content = "grasp candidates: computing…" if plan else ""
            return
        entry = per[self.window] if self.window < len(per) else {"candidates": [], "warnings": []}
        self.candidates, self.cand_warnings = list(entry["candidates"]), list(entry["warnings"])
        key = ((plan or {}).get("_candidates_key"), self.window, bool(self.show_candidates.value))
        if key == self._cand_key:
            return
        # the nodes already drawn are moved and recoloured in place (no remove + add per sphere); extras removed
        old, self._cand_nodes = list(self._cand_nodes), []
        self._cand_key = key
        grip_old = old[0] if old and getattr(old[0], "_cand_kind", None) == "grippers" else None
        spheres_old = [h for h in old if h is not grip_old]
        try:
            self._draw_candidate_nodes(grip_old, spheres_old)
        finally:
            used = set(map(id, self._cand_nodes))
            for h in old:
                if id(h) not in used:
                    try:
                        h.remove()
                    except Exception:
                        pass

    def _draw_candidate_nodes(self, grip_old, spheres_old: list) -> None:
        if not self.candidates:
            self.cand_info.content = "no grasp candidate for this window" + (
                f": {'; '.join(self.cand_warnings)}" if self.cand_warnings else "")
            return
        self.cand_info.content = (f"{len(self.candidates)} grasp candidates (colour = score: "
                                  "<span style='color:#dc2a08'>low</span> → <span style='color:#28b43c'>high</span>, "
                                  f"best {self.candidates[0].score:.2f}); click a sphere to use one")
        if not self.show_candidates.value:
            return
        cols = score_colors([c.score for c in self.candidates])
        # all the candidates' grippers as one line-segments node (one draw call: in software WebGL each node
        # costs a few ms per frame), coloured per segment; a clickable sphere per candidate
        segs, seg_cols = [], []
        for k, c in enumerate(self.candidates):
            seg = gripper_segments(c.T_world_grasp, opening=min(0.08, c.width + 0.02), finger_depth=0.03, stem=0.03)
            segs.append(np.asarray(seg, np.float32))
            seg_cols.append(np.broadcast_to(np.asarray(cols[k], np.uint8)[:3], (len(seg), 2, 3)))
        pts, pcols = np.concatenate(segs), np.ascontiguousarray(np.concatenate(seg_cols))
        with self.server.atomic():
            if grip_old is not None:
                grip_old.colors = pcols
                grip_old.points = pts
                grip = grip_old
            else:
                grip = self.scene.add_line_segments("/s/grasp/cands/grippers", pts, pcols, thickness=2.0,
                                                    thickness_units="screen")
                grip._cand_kind = "grippers"
            self._cand_nodes.append(grip)
            for k, c in enumerate(self.candidates):
                col = tuple(int(v) for v in cols[k])
                pos = tuple(float(v) for v in c.position)
                if k < len(spheres_old):  # its click handler chooses candidate k: still right
                    h = spheres_old[k]
                    h.color, h.position = col, pos
                else:
                    h = self.scene.add_icosphere(f"/s/grasp/cands/c{k}_handle", radius=CANDIDATE_RADIUS, color=col,
                                                 position=pos)
                    h.on_click(lambda _e, k=k: self.choose_candidate(k))
                self._cand_nodes.append(h)

    # -- edits (viser threads: queue and return) ---------------------------------------------
    def _set_grasp(self, T: np.ndarray | None, label: str, coalesce: str | None = None, shown: bool = False) -> None:
        s = self.session
        if s is None or self._n_windows() == 0:
            return
        if T is not None:   # the gizmo follows with the re-planned result (one 3D update, not two)
            self.pose = np.asarray(T, float)
        self.edit_at = time.monotonic()
        self.controller.edit(grasp_edit(s.ann, self.window, T), label=label, coalesce=coalesce, shown=shown)

    def _on_window(self, event) -> None:
        if not user_event(event):
            return
        opts = list(self.window_choice.options)
        if self.window_choice.value in opts:
            self.window = opts.index(self.window_choice.value)
            self._cand_key = None
            self.ctx.worker.submit("grasp-view", self.refresh)

    def _on_gizmo(self, event) -> None:
        phase = getattr(event, "phase", "end")
        if phase == "start":
            self._dragging = True
            return
        if phase != "end":
            return
        self._dragging = False
        T = wxyz_position_to_pose(self.gizmo.wxyz, self.gizmo.position)
        self._set_grasp(T, f"move grasp of window {self.window + 1}")

    def _on_offset(self, event) -> None:
        if not user_event(event) or self.pose is None or self.contact is None:
            return
        T = self.pose.copy()
        T[:3, 3] = self.contact + np.asarray(self.offset.value, float)
        self._set_grasp(T, f"grasp offset of window {self.window + 1}", coalesce=f"grasp-offset-{self.window}",
                        shown=True)

    def _on_preset(self, name: str) -> None:
        self.apply_preset("top-down" if name.lower().startswith("top") else "side")

    def apply_preset(self, preset: str) -> None:
        """Turn the selected window's grasp to ``preset`` ('top-down' or 'side'), position kept."""
        if self.pose is None:
            return
        self._set_grasp(preset_pose(self.pose, preset, self._base_xy()), f"{preset} grasp of window {self.window + 1}")

    def snap(self) -> None:
        """Move the selected window's grasp to the nearest valid candidate (:func:`studio.grasps.snap`)."""
        from studio.grasps import snap

        if self.pose is None:
            return
        c = snap(self.pose, self.candidates)
        if c is None:
            why = "; ".join(self.cand_warnings) or "none was found on the object's point cloud"
            self.controller.show_message(f"**Snap to object:** no grasp candidate for window {self.window + 1} ({why})")
            return
        self._set_grasp(c.T_world_grasp, f"snap grasp of window {self.window + 1}")

    def choose_candidate(self, k: int) -> None:
        """Use candidate ``k`` (0 = best) as the selected window's grasp."""
        if 0 <= k < len(self.candidates):
            self._set_grasp(self.candidates[k].T_world_grasp, f"grasp candidate {k + 1} of window {self.window + 1}")

    def reset(self) -> None:
        """Drop the selected window's user grasp: the plan uses the proposals again."""
        self._set_grasp(None, f"grasp of window {self.window + 1} from proposals")
