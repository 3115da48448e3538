"""Planning and simulation in the studio: two controller stages and the "Plan" panel.

* :class:`PlanStages` gives the controller two stages, ``plan`` (:func:`studio.plan.plan_extraction` with the
  session's robot, ``annotations["robot"]``) and ``simulate`` (:func:`studio.simulate.demo_object` +
  :func:`studio.simulate.simulate_plan` on the estimated object, never the ground truth). Both cache their
  last output by a hash of their inputs, so an edit that does not change the extraction costs nothing.
* :class:`PlanPanel` shows the robot dropdown (an annotation edit), the validity report and the simulation
  verdict as markdown, and in 3D (under ``/s/plan``) the planned end-effector path (green), the waypoints
  with problems (red, labelled with the cause) and the robot (``/s/robot``, :class:`viser.extras.ViserUrdf`)
  posed at the "Robot time" slider's time; "Play plan" animates it in real time.
"""

from __future__ import annotations

import hashlib
import threading
import time
import traceback

import numpy as np
import viser
import viser.transforms as vtf

from app.ui.panel import Panel, user_event
from studio.errors import StudioError

ROBOT_CHOICES = ("panda", "ur5")
PATH_COLOR = (40, 180, 60)
PROBLEM_COLOR = (220, 40, 40)
PLAN_TIMEOUT_S = 0.3  # per free-space search: keeps a re-plan after an edit well under a second


def _extraction_key(extraction, bundle, robot: str) -> str:
    h = hashlib.sha256()
    h.update(robot.encode())
    h.update(repr(extraction.table_height).encode())
    h.update(repr(extraction.contact_windows).encode())
    h.update(np.ascontiguousarray(extraction.trajectory_world, float).tobytes())
    h.update(repr(extraction.object_boxes).encode())
    h.update(repr(extraction.hand_boxes).encode())
    h.update(repr(getattr(bundle.meta, "T_world_camera", None)).encode())
    h.update(str(id(bundle)).encode())
    return h.hexdigest()


class PlanStages:
    """The ``plan`` and ``simulate`` stages of one controller (the bundle is the controller's shown session).

    Planning can take seconds on an unusual contact window, so a new plan is computed on its own thread (newest
    request only) and never holds up the extraction: the stages return at once, ``{"pending": True}`` while
    it runs, the finished outputs when their inputs did not change. When a computation finishes, its outputs
    are written into the controller's current result (when that result asked for them) and ``on_done(key,
    plan, verdict)`` is called (the panel draws them)."""

    def __init__(self, controller, on_done=None):
        from app.ui.worker import LatestWorker

        self.controller = controller
        self.on_done = on_done
        self._cache: dict[str, tuple[dict, dict]] = {}  # key -> (plan output, simulate output); newest few
        self._lock = threading.Lock()
        self._worker = LatestWorker(name="studio-plan")

    def _bundle(self):
        s = self.controller.session
        if s is None:
            raise StudioError("no session is shown")
        return s, s.view_bundle

    def _compute(self, key: str, bundle, extraction, robot: str) -> tuple[dict, dict]:
        from studio.plan import PlanSettings, plan_extraction
        from studio.simulate import demo_object, simulate_plan

        t0 = time.perf_counter()
        try:
            plan = plan_extraction(bundle, extraction, PlanSettings(robot=robot, timeout_s=PLAN_TIMEOUT_S))
        except StudioError as e:
            return {"error": str(e), "_key": key}, {"error": f"no plan: {e}", "_key": key}
        out = plan.to_json()
        out.update({"_plan": plan, "_key": key, "_seconds": round(time.perf_counter() - t0, 3)})
        t1 = time.perf_counter()
        try:
            T0, size, place, extra = demo_object(bundle, extraction, use_truth=False)
            sim = simulate_plan(plan, bundle.meta.task or "pick_place", extraction.table_height, T0, size, place, extra)
        except StudioError as e:
            sim = {"error": str(e)}
        sim.update({"_key": key, "_seconds": round(time.perf_counter() - t1, 3)})
        return out, sim

    def _job(self, key: str, bundle, extraction, robot: str) -> None:
        try:
            out, sim = self._compute(key, bundle, extraction, robot)
        except Exception as e:
            print(f"studio: planning failed:\n{traceback.format_exc()}")
            out, sim = {"error": f"internal error in planning: {e!r}", "_key": key}, {"error": "no plan", "_key": key}
        with self._lock:
            self._cache[key] = (out, sim)
            while len(self._cache) > 8:
                self._cache.pop(next(iter(self._cache)))
        r = self.controller.result
        if r is not None and (r.stages.get("plan") or {}).get("_key") == key:
            r.stages["plan"], r.stages["simulate"] = out, sim
        if self.on_done is not None:
            self.on_done(key, out, sim)

    def plan(self, extraction, annotations, settings, previous=None) -> dict:
        s, bundle = self._bundle()
        robot = (annotations or {}).get("robot") or "panda"
        key = s.id + _extraction_key(extraction, bundle, robot) + repr((annotations or {}).get("grasp"))
        with self._lock:
            done = self._cache.get(key)
        if done is not None:
            return done[0]
        self._worker.submit("plan", lambda: self._job(key, bundle, extraction, robot))
        return {"pending": True, "robot": robot, "_key": key}

    def simulate(self, extraction, annotations, settings, previous=None) -> dict:
        p = (previous or {}).get("plan") or {}
        with self._lock:
            done = self._cache.get(p.get("_key"))
        return done[1] if done is not None else {"pending": True, "_key": p.get("_key")}

    def wait_idle(self, timeout: float = 30.0) -> bool:
        return self._worker.wait_idle(timeout)

    def close(self, timeout: float = 60.0) -> None:
        """Drop queued plans and wait for the running one (MuJoCo and OMPL must not run at interpreter exit)."""
        self._worker.stop(timeout)

    def install(self) -> None:
        self.controller.stages.append(self.plan)
        self.controller.stages.append(self.simulate)


def _fmt(v, unit: str = "", scale: float = 1.0, digits: int = 1) -> str:
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    return f"{float(v) * scale:.{digits}f}{unit}"


def validity_markdown(plan: dict | None, error: str | None = None) -> str:
    if error:
        return f"**Plan failed:** {error}"
    if not plan or plan.get("pending"):
        return "planning…"
    if plan.get("error"):
        return f"**Plan failed:** {plan['error']}"
    v = plan.get("validity") or {}
    t = plan.get("times") or [0.0]
    head = (f"**Plan ({plan.get('robot')}):** " + ("<span style='color:#28b43c'>**valid**</span>" if v.get("valid")
            else "<span style='color:#c83c32'>**not valid**</span>") + f" · {len(t)} samples · {t[-1]:.2f} s")
    probs = v.get("problems") or []
    if not probs:
        return head
    rows = [f"| {p.get('frame', '–')} | {p.get('kind', '')} | {p.get('cause', '')} | {p.get('fix', '')} |"
            for p in probs[:8]]
    more = f"\n\n… and {len(probs) - 8} more" if len(probs) > 8 else ""
    return head + "\n\n| frame | kind | cause | fix |\n|---|---|---|---|\n" + "\n".join(rows) + more


def verdict_markdown(v: dict | None, error: str | None = None) -> str:
    if error:
        return f"**Simulation failed:** {error}"
    if not v or v.get("pending"):
        return "simulating…"
    if v.get("error"):
        return f"**Simulation:** not run: {v['error']}"
    ok = ("<span style='color:#28b43c'>**success**</span>" if v.get("success")
          else "<span style='color:#c83c32'>**failure**</span>")
    rows = [("lift height", _fmt(v.get("lift_height"), " cm", 100)),
            ("place error", _fmt(v.get("place_error"), " cm", 100)),
            ("lid angle", _fmt(v.get("lid_angle_deg"), " deg")),
            ("box pushed", _fmt(v.get("box_pushed"))),
            ("real-time factor", _fmt((v.get("sim") or {}).get("real_time_factor"), " x"))]
    reasons = v.get("reasons") or []
    text = f"**Simulation (task {v.get('task', '?')}):** {ok}\n\n| | |\n|---|---|\n" + "\n".join(
        f"| {k} | {x} |" for k, x in rows)
    if reasons:
        text += "\n\n" + "\n".join(f"- {r}" for r in reasons)
    return text


class PlanPanel(Panel):
    def __init__(self, page):
        super().__init__(page)
        gui = self.gui
        self.folder = gui.add_folder("Plan", expand_by_default=True)
        with self.folder:
            self.robot = gui.add_dropdown("Robot", ROBOT_CHOICES, initial_value="panda",
                                          hint="the robot the demonstration is planned for (re-plans)")
            self.time = gui.add_slider("Robot time", min=0.0, max=1.0, step=0.02, initial_value=0.0,
                                       hint="plan time (s) the robot in 3D is shown at")
            self.play = gui.add_button("Play plan", icon=viser.Icon.PLAYER_PLAY)
            self.show_robot = gui.add_checkbox("Show robot", True)
            self.validity = gui.add_markdown("planning…")
            self.verdict = gui.add_markdown("simulating…")
        self.robot.on_update(self._on_robot)
        self.time.on_update(lambda _e: self.page.worker.submit("robot-pose", self._pose))
        self.play.on_click(lambda _e: self._toggle_play())
        self.show_robot.on_update(lambda _e: self._robot_visible())
        self.plan: dict | None = None
        self._urdf = None
        self._urdf_name: str | None = None
        self._robot_model = None
        self._playing = False
        self._stopped = page._stopped
        self._player = threading.Thread(target=self._play_loop, name="studio-plan-player", daemon=True)
        self._player.start()

    # -- callbacks ---------------------------------------------------------------------------
    def _on_robot(self, event) -> None:
        if not user_event(event) or self.session is None:
            return
        if self.robot.value != (self.session.ann.get("robot") or "panda"):
            self.controller.edit({"robot": self.robot.value}, label=f"robot {self.robot.value}")

    def _toggle_play(self) -> None:
        self._playing = not self._playing
        self.play.label = "Pause plan" if self._playing else "Play plan"

    def _play_loop(self) -> None:
        period = 0.05
        while not self._stopped.is_set():
            self._stopped.wait(period)
            if not self._playing or not self.plan:
                continue
            t_end = float(self.time.max)
            t = float(self.time.value) + period
            self.time.value = 0.0 if t > t_end + 1e-9 else round(t, 3)  # fires on_update -> _pose

    def _robot_visible(self) -> None:
        if self._urdf is not None:
            self._urdf.show_visual = bool(self.show_robot.value)

    # -- page hooks (UI worker) --------------------------------------------------------------
    def on_session(self, session) -> None:
        self.plan = None
        self._playing = False
        self.validity.content = "planning…" if session is not None else ""
        self.verdict.content = "simulating…" if session is not None else ""
        if session is not None:
            self.robot.value = session.ann.get("robot") if session.ann.get("robot") in ROBOT_CHOICES else "panda"

    def on_annotations(self, ann, shown) -> None:
        r = ann.get("robot") or "panda"
        if r in ROBOT_CHOICES and self.robot.value != r:
            self.robot.value = r
        if self.plan is not None and self.plan.get("robot") != r:
            self.validity.content = f"re-planning for {r}…"
            self.verdict.content = "simulating…"

    def on_result(self, result) -> None:
        try:
            self._draw_result(result)
        except Exception:
            print(f"studio ui: plan view failed:\n{traceback.format_exc()}")

    def on_plan_done(self, key: str, plan: dict, sim: dict) -> None:
        """From the planning thread: draw ``plan`` if the shown result asked for it (on the UI worker)."""
        def draw():
            r = self.result
            if r is not None and (r.stages.get("plan") or {}).get("_key") == key:
                self.on_result(r)
        self.page.worker.submit("plan-done", draw)

    def _draw_result(self, result) -> None:
        plan = result.stages.get("plan")
        sim = result.stages.get("simulate")
        self.validity.content = validity_markdown(plan, result.errors.get("plan"))
        self.verdict.content = verdict_markdown(sim, result.errors.get("simulate"))
        if plan is None or plan.get("pending") or plan.get("error") or "times" not in plan:
            return
        if self.plan is not None and self.plan.get("_key") == plan.get("_key"):
            return  # same plan: the 3D is up to date
        self.plan = plan
        times = np.asarray(plan["times"], float)
        self.time.max = float(max(times[-1], 0.02)) if len(times) else 1.0
        if self.time.value > self.time.max:
            self.time.value = 0.0
        ee = np.asarray(plan["ee_poses"], float)
        if len(ee) >= 2:
            pts = ee[:, :3, 3]
            seg = np.stack([pts[:-1], pts[1:]], 1)
            self.scene.add_line_segments("/s/plan/path", seg, colors=PATH_COLOR, line_width=3.0)
        self._draw_problems(plan, result)
        self._load_robot(plan)
        self._pose()

    def _draw_problems(self, plan, result) -> None:
        for h in getattr(self, "_problem_handles", []):
            h.remove()
        self._problem_handles = []
        ex = result.extraction
        traj = None if ex is None else np.asarray(ex.trajectory_world, float)
        ee = np.asarray(plan["ee_poses"], float)
        for i, p in enumerate((plan.get("validity") or {}).get("problems") or []):
            pos = None
            f = p.get("frame")
            if traj is not None and f is not None and 0 <= f < len(traj) and np.all(np.isfinite(traj[f])):
                pos = traj[f]
            elif len(ee):
                pos = ee[min(int(p.get("index") or 0), len(ee) - 1), :3, 3]
            if pos is None:
                continue
            pos = np.asarray(pos, float) + np.array([0.0, 0.0, 0.004 * i])
            self._problem_handles.append(self.scene.add_icosphere(
                f"/s/plan/problem_{i}", radius=0.012, color=PROBLEM_COLOR, position=tuple(pos)))
            self._problem_handles.append(self.scene.add_label(
                f"/s/plan/problem_{i}_label", f"{p.get('kind', 'problem')} (frame {f}): {p.get('cause', '')}"[:90],
                position=tuple(pos + np.array([0.0, 0.0, 0.03 + 0.03 * i]))))

    def _load_robot(self, plan) -> None:
        from studio.robot.models import load_robot

        name = plan.get("robot") or "panda"
        T = np.asarray(plan["T_world_robot"], float) if plan.get("T_world_robot") is not None else np.eye(4)
        if self._urdf_name != name:
            from viser.extras import ViserUrdf

            self._urdf = None  # re-adding the /s/robot frame below removes the old robot's nodes
            self._robot_model = load_robot(name, T_world_robot=T)
            self._base = self.scene.add_frame("/s/robot", show_axes=False, wxyz=vtf.SO3.from_matrix(T[:3, :3]).wxyz,
                                 position=T[:3, 3])
            self._urdf = ViserUrdf(self.server, self._robot_model.urdf_path, root_node_name="/s/robot")
            self._urdf_name = name
            self._robot_visible()
        else:  # move the base frame; re-adding it would remove the robot's meshes
            self._base.wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
            self._base.position = T[:3, 3]

    def _pose(self) -> None:
        plan, urdf, model = self.plan, self._urdf, self._robot_model
        if plan is None or urdf is None or model is None or not plan.get("times"):
            return
        times = np.asarray(plan["times"], float)
        q = np.asarray(plan["positions"], float)
        g = np.asarray(plan["gripper"], float)
        t = float(self.time.value)
        k = int(np.clip(np.searchsorted(times, t), 0, len(times) - 1))
        values = dict(zip(plan["joint_names"], q[k]))
        gs = model.gripper
        gk = float(g[k]) if len(g) else 0.0
        for j, o, c in zip(gs.joints, gs.open, gs.closed):
            values[j] = o + (c - o) * gk
        names = urdf.get_actuated_joint_names()
        cfg = np.array([values.get(n, 0.0) for n in names], float)
        with self.server.atomic():
            urdf.update_cfg(cfg)
