"""Planning and simulation in the studio: two controller stages and the "Plan" panel.

* :class:`PlanStages` gives the controller two stages, ``plan`` and ``simulate``, both through the session
  service (:func:`studio.service.planning.plan_for`, :func:`studio.service.simulation.simulate_for`: the one
  path REST and the CLI use too; the simulation on the estimated object, never the ground truth). The plan's settings come from the annotations (:func:`plan_inputs`):
  the robot (``annotations["robot"]``), the user's grasp per contact window, the robot base pose and the
  speed scaling (see :mod:`app.ui.grasp_panel` for where those live). Both stages cache their outputs by a
  hash of their inputs, so an edit that does not change them costs nothing.
  Planning, and then simulating, run on two threads (:class:`PlanWorkers`, newest request per page; shared
  by the tabs of a server): a plan is drawn as
  soon as it is ready, without waiting for its simulation, and a slow simulation never holds up the next
  plan. The grasp candidates of each contact window (for the grasp panel) are computed once per
  extraction on the simulation thread.
* :class:`PlanPanel` shows the robot dropdown, the robot base (x, y in m, yaw in deg) and speed scaling (all
  annotation edits), the validity report and the simulation verdict as markdown, and in 3D (under
  ``/s/plan``) the planned end-effector path (green), the waypoints with problems (red, labelled with the
  cause) and the robot (``/s/robot``, :class:`viser.extras.ViserUrdf`) at the page's one timeline: the
  shown demonstration frame is mapped to the plan's time (:mod:`app.ui.timebase`: the robot follows the
  hand's frames inside contact windows, free motions are stretched between) and "Robot time" shows it.
  With "Show" = simulation the robot and the object (``/s/simobj``: the box, with its lid for
  ``box_open``) are posed from the MuJoCo record (:func:`playback_record`); with "plan", the robot from
  the plan. "Play robot" plays the one timeline (the same as the video's Play).

Frames: world z up, metres; yaw in degrees about world z; times in seconds from the plan's start.
"""

from __future__ import annotations

import copy
import hashlib
import threading
import time
import traceback

import numpy as np
import viser
import viser.transforms as vtf

from app.ui.panel import Panel, user_event
from app.ui.timebase import plan_anchors, robot_time_at
from studio.errors import StudioError

ROBOT_CHOICES = ("panda", "ur5")
PATH_COLOR = (40, 180, 60)
PROBLEM_COLOR = (220, 40, 40)
OBJECT_SIM_COLOR = (60, 115, 205)
ROBOT_COLOR = (0.86, 0.86, 0.88, 1.0)  # the simple robot (collision shapes)
PLAN_TIMEOUT_S = 0.3  # per free-space search: keeps a re-plan after an edit well under a second
PLAYBACK_HZ = 30.0    # the MuJoCo record is kept at this rate for the robot-time slider
N_CANDIDATES = 8      # grasp candidates per contact window shown in the grasp panel
SIM_DELAY_S = 0.3     # a plan's simulation starts this long after the plan was drawn (newest plan only)


def _extraction_key(extraction, bundle, robot: str) -> str:
    """What the plan and the grasp candidates depend on of the extraction and the bundle (its folder and the
    camera, override included): the same for every tab showing the session, so tabs share the work."""
    h = hashlib.sha256()
    h.update(robot.encode())
    h.update(repr(extraction.table_height).encode())
    h.update(repr(extraction.contact_windows).encode())
    h.update(np.ascontiguousarray(extraction.trajectory_world, float).tobytes())
    h.update(repr(extraction.object_boxes).encode())
    h.update(repr(extraction.hand_boxes).encode())
    h.update(repr(getattr(bundle.meta, "T_world_camera", None)).encode())
    h.update(repr(getattr(bundle.meta, "K", None)).encode())
    h.update(str(getattr(bundle, "root", id(bundle))).encode())
    return h.hexdigest()


def _check_pose(T, where: str) -> np.ndarray:
    """``T`` as a 4x4 rigid transform, else a :class:`StudioError` naming ``where`` and the fix."""
    try:
        M = np.asarray(T, float)
    except (TypeError, ValueError):
        M = None
    if M is None or M.shape != (4, 4) or not np.all(np.isfinite(M)):
        raise StudioError(f"{where} must be a 4x4 pose (world, m); press 'Use proposals (reset)' in the Grasp panel")
    R = M[:3, :3]
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-3) or np.linalg.det(R) < 0:
        raise StudioError(f"{where} has a rotation that is not orthonormal; press 'Use proposals (reset)' in the "
                          "Grasp panel")
    return M


def plan_inputs(annotations: dict | None) -> dict:
    """What the plan depends on in the annotations: ``robot``, ``base_xy_yaw`` ([x, y] m + yaw deg, or None
    = the default at the table's edge), ``speed`` (0..1, or None = the default), ``user_grasps``
    (``{str(window index): 4x4 T_world_grasp}``). Bad values raise :class:`StudioError` saying how to fix."""
    from studio.annotations import Annotations

    a = Annotations.load(annotations)       # sessions of earlier versions migrated
    robot = a.robot or "panda"
    base, speed = a.base_xy_yaw, a.speed
    if base is not None:
        try:
            base = [float(v) for v in base]
        except (TypeError, ValueError):
            base = None
        if base is None or len(base) != 3 or not np.all(np.isfinite(base)):
            raise StudioError("the robot base must be x, y (m) and yaw (deg); press 'Default base' in the Plan panel")
    if speed is not None:
        try:
            speed = float(speed)
        except (TypeError, ValueError):
            speed = -1.0
        if not 0.0 < speed <= 1.0:
            raise StudioError(f"the speed scaling must be in (0, 1], got {speed}; set it in the Plan panel")
    grasps = {str(k): _check_pose(T, f"the grasp of contact window {int(k) + 1}").tolist()
              for k, T in a.user_grasps.items()}
    return {"robot": robot, "base_xy_yaw": base, "speed": speed, "user_grasps": grasps}


def playback_record(run, hz: float = PLAYBACK_HZ) -> dict:
    """The MuJoCo record of a :class:`studio.sim.execute.SimRun` at ``hz`` for the robot-time slider:
    ``t`` (s, 0 = plan start), ``q_arm`` (rad, the robot's arm joints), ``gripper_q`` (per gripper joint),
    ``object_pos`` (world m) and ``object_quat`` (w, x, y, z) of the object (the box base for box_open),
    ``lid_angle`` (rad, box_open only), ``object_size`` (m)."""
    t = np.asarray(run.t, float)
    if len(t) == 0:
        return {}
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / hz)
    k = np.clip(np.searchsorted(t, grid), 0, len(t) - 1)
    out = {"t": grid.round(4).tolist(), "q_arm": np.asarray(run.q_arm, float)[k].round(5).tolist(),
           "gripper_q": np.asarray(run.gripper_q, float)[k].round(5).tolist(),
           "object_pos": np.asarray(run.object_pos, float)[k].round(5).tolist(),
           "object_quat": np.asarray(run.object_quat, float)[k].round(5).tolist(),
           "object_size": [float(v) for v in run.object_size], "task": run.task, "plan_end": float(run.plan_end)}
    if run.lid_angle is not None:
        out["lid_angle"] = np.asarray(run.lid_angle, float)[k].round(5).tolist()
    return out


class PlanWorkers:
    """The two threads pages plan and simulate on (newest job per key): one pair shared by every tab of a
    server (:class:`app.ui.tabs.TabPages`), so tabs queue behind one another on the 2 cores instead of racing,
    and the per-thread solvers (the IK solver's placo robot, ~80 MB of native memory) exist once, not per tab."""

    def __init__(self):
        from app.ui.worker import LatestWorker
        from studio.memo import Memo

        self.plan = LatestWorker(name="studio-plan")
        self.sim = LatestWorker(name="studio-simulate")
        # finished work by its inputs' key, for every page on these threads: a second tab on a session (or a
        # reload) shows the plan, verdict and grasp candidates the first computed instead of computing them
        # again (the keys hold the session, the extraction's content, the camera and the plan inputs)
        self.plans, self.sims, self.candidates = Memo(8), Memo(8), Memo(4)
        self.reused = 0   # plans, simulations and candidate sets taken from another page

    def stop(self, timeout: float = 60.0) -> None:
        self.plan.stop(timeout)
        self.sim.stop(timeout)


class PlanStages:
    """The ``plan`` and ``simulate`` stages of one controller (the bundle is the controller's shown session).

    The stages return at once: ``{"pending": True}`` while a plan (or its simulation) runs, the finished
    outputs when their inputs did not change. When a plan finishes it is written into the controller's
    current result (when that result asked for it) and ``on_done(key, plan, sim)`` is called (``sim``
    pending); when its simulation finishes, again with the verdict (``sim["_playback"]``: the record for
    the robot-time slider). :meth:`candidates` gives the grasp candidates of an extraction."""

    def __init__(self, controller, on_done=None, workers: "PlanWorkers | None" = None):
        self.controller = controller
        self.on_done = on_done
        self._owned = workers is None         # own threads, stopped by close(); else shared by the tabs
        workers = workers or PlanWorkers()
        self._workers = workers
        self._k = f"{id(self):x}:"             # this page's job keys on the (shared) workers
        self._cache: dict[str, tuple[dict, dict]] = {}  # key -> (plan output, simulate output); newest few
        self._cands: dict[str, list] = {}                # candidates key -> per window list of GraspCandidate
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)     # notified whenever a plan or simulation is stored
        self._worker = workers.plan
        self._sim_worker = workers.sim
        self._sim_stop = threading.Event()

    def _bundle(self):
        s = self.controller.session
        if s is None:
            raise StudioError("no session is shown")
        return s, s.view_bundle

    def _store(self, key: str, out: dict, sim: dict) -> None:
        with self._lock:
            self._cache[key] = (out, sim)
            while len(self._cache) > 8:
                self._cache.pop(next(iter(self._cache)))
            self._done.notify_all()
        r = self.controller.result
        if r is not None and (r.stages.get("plan") or {}).get("_key") == key:
            r.stages["plan"], r.stages["simulate"] = out, sim
        if self.on_done is not None:
            self.on_done(key, out, sim)

    def _plan_job(self, key: str, ckey: str, bundle, extraction, inputs: dict, annotations: dict) -> None:
        from pydantic import ValidationError

        from studio.service.planning import plan_for, plan_request

        out = self._workers.plans.get(key)
        if out is not None:      # another tab planned these inputs
            self._workers.reused += 1
            self._store(key, out, {"pending": True, "_key": key})
            self._sim_worker.submit(self._k + "candidates",
                                    lambda: self._candidates_job(ckey, bundle, extraction, inputs["robot"]))
            self._sim_worker.submit(self._k + "simulate", lambda: self._sim_job(key, out, bundle, extraction))
            return
        t0 = time.perf_counter()
        try:   # the session planning service's path (REST's too), with the page's shorter search limit
            plan = plan_for(bundle, extraction, plan_request(annotations, timeout_s=PLAN_TIMEOUT_S))
        except ValidationError as e:
            out = {"error": "invalid plan settings: " + "; ".join(x["msg"] for x in e.errors()), "_key": key}
            self._store(key, out, {"error": f"no plan: {out['error']}", "_key": key})
            return
        except StudioError as e:
            self._store(key, {"error": str(e), "_key": key}, {"error": f"no plan: {e}", "_key": key})
            return
        except Exception as e:
            print(f"studio: planning failed:\n{traceback.format_exc()}")
            self._store(key, {"error": f"internal error in planning: {e!r}", "_key": key},
                        {"error": "no plan", "_key": key})
            return
        out = plan.to_json()
        out.update({"_plan": plan, "_key": key, "_candidates_key": ckey, "_inputs": inputs,
                    "_seconds": round(time.perf_counter() - t0, 3)})
        self._workers.plans.put(key, out)
        self._store(key, out, {"pending": True, "_key": key})
        self._sim_worker.submit(self._k + "candidates", lambda: self._candidates_job(ckey, bundle, extraction, inputs["robot"]))
        self._sim_worker.submit(self._k + "simulate", lambda: self._sim_job(key, out, bundle, extraction))

    def _sim_job(self, key: str, out: dict, bundle, extraction) -> None:
        from studio.service.simulation import simulate_for

        # let the plan reach the browser first: the simulation's stepping loop holds the GIL and a CPU
        # core for a second or so, which slowed the plan's drawing and sending by hundreds of ms
        if self._sim_stop.wait(SIM_DELAY_S):
            return
        with self._lock:
            done = self._cache.get(key)
        if done is None or not done[1].get("pending"):
            return  # dropped from the cache meanwhile, or simulated already
        r = self.controller.result
        if r is not None and (r.stages.get("plan") or {}).get("_key") not in (key, None):
            return  # a newer plan is shown: simulate that one (this one is simulated if it is shown again)
        shared = self._workers.sims.get(key)
        if shared is not None:   # another tab simulated this plan
            self._workers.reused += 1
            self._store(key, out, shared)
            return
        t1 = time.perf_counter()
        try:   # the session service's simulation (REST's and the CLI's too), keeping MuJoCo's record
            sim = simulate_for(bundle, extraction, out["_plan"], keep_run=True)
            sim["_playback"] = playback_record(sim.pop("_run"))
        except StudioError as e:
            sim = {"error": str(e)}
        except Exception as e:
            print(f"studio: simulation failed:\n{traceback.format_exc()}")
            sim = {"error": f"internal error in the simulation: {e!r}"}
        sim.update({"_key": key, "_seconds": round(time.perf_counter() - t1, 3)})
        self._workers.sims.put(key, sim)
        self._store(key, out, sim)

    def _candidates_job(self, ckey: str, bundle, extraction, robot: str) -> None:
        from studio.grasps import GripperGeometry, propose_grasps

        with self._lock:
            if ckey in self._cands:
                return
        shared = self._workers.candidates.get(ckey)
        if shared is not None:   # another tab computed them
            self._workers.reused += 1
            self._candidates_done(ckey, shared)
            return
        gripper = GripperGeometry.ur() if robot.startswith("ur") else GripperGeometry.panda()
        per_window = []
        for s, e in extraction.contact_windows:
            seg = np.asarray(extraction.trajectory_world[s:e + 1], float)
            ok = np.all(np.isfinite(seg), axis=1)
            contact = seg[int(np.argmax(ok))] if ok.any() else None
            try:
                res = propose_grasps(bundle, extraction.object_boxes, extraction.hand_boxes, s, contact, gripper,
                                     top=N_CANDIDATES)
                per_window.append({"candidates": list(res.candidates), "warnings": list(res.warnings)})
            except Exception as exc:
                per_window.append({"candidates": [], "warnings": [f"grasp proposals failed: {exc}"]})
        self._workers.candidates.put(ckey, per_window)
        self._candidates_done(ckey, per_window)

    def _candidates_done(self, ckey: str, per_window: list) -> None:
        with self._lock:
            self._cands[ckey] = per_window
            while len(self._cands) > 4:
                self._cands.pop(next(iter(self._cands)))
        r = self.controller.result
        p = (r.stages.get("plan") or {}) if r is not None else {}
        if self.on_done is not None and p.get("_candidates_key") == ckey:
            self.on_done(p.get("_key"), p, r.stages.get("simulate") or {})

    def candidates(self, ckey: str | None) -> list[dict] | None:
        """Per contact window ``{"candidates": [GraspCandidate, ...], "warnings": [...]}`` of the extraction
        with key ``ckey`` (a plan output's ``_candidates_key``), or None while they are computed."""
        with self._lock:
            return self._cands.get(ckey) if ckey else None

    def plan(self, extraction, annotations, settings, previous=None) -> dict:
        s, bundle = self._bundle()
        inputs = plan_inputs(annotations)
        ckey = s.id + _extraction_key(extraction, bundle, inputs["robot"])
        key = ckey + repr(sorted(inputs.items()))
        with self._lock:
            done = self._cache.get(key)
        if done is not None:
            if done[1].get("pending") and not done[0].get("error") and "_plan" in done[0]:
                out = done[0]  # planned, its simulation skipped while a newer plan was shown
                self._sim_worker.submit(self._k + "simulate", lambda: self._sim_job(key, out, bundle, extraction))
            return done[0]
        ann = copy.deepcopy(annotations or {})
        self._worker.submit(self._k + "plan", lambda: self._plan_job(key, ckey, bundle, extraction, inputs, ann))
        return {"pending": True, "robot": inputs["robot"], "_key": key}

    def wait_plan(self, key: str | None, timeout: float) -> tuple[dict, dict] | None:
        """Block up to ``timeout`` s until the plan with ``key`` is stored; (plan output, simulate output),
        or None (still running, or unknown key). Lets the page draw a result and its plan in one update when the plan is
        quick (the browser applies each update at the start of a 3D frame, ~130 ms in software WebGL)."""
        if not key:
            return None
        end = time.monotonic() + max(0.0, timeout)
        with self._done:
            while True:
                done = self._cache.get(key)
                if done is not None:
                    return done
                left = end - time.monotonic()
                if left <= 0 or self._sim_stop.is_set():
                    return None
                self._done.wait(left)

    def simulate(self, extraction, annotations, settings, previous=None) -> dict:
        p = (previous or {}).get("plan") or {}
        with self._lock:
            done = self._cache.get(p.get("_key"))
        return done[1] if done is not None else {"pending": True, "_key": p.get("_key")}

    def wait_idle(self, timeout: float = 30.0) -> bool:
        """Block until this page's plans, simulations and candidates are done (True) or ``timeout`` s passed."""
        end = time.monotonic() + timeout
        k = self._k
        return self._worker.wait_idle(timeout, k) and self._sim_worker.wait_idle(max(0.01, end - time.monotonic()), k) \
            and self._worker.wait_idle(max(0.01, end - time.monotonic()), k)

    def close(self, timeout: float = 60.0) -> None:
        """Drop this page's queued plans and wait for its running ones (MuJoCo and OMPL must not run at
        interpreter exit); threads of its own are stopped, shared ones go on for the other tabs."""
        self._sim_stop.set()
        if self._owned:
            self._workers.stop(timeout)
            return
        for w in (self._worker, self._sim_worker):
            w.drop(self._k)
        end = time.monotonic() + timeout
        for w in (self._worker, self._sim_worker):
            w.wait_idle(max(0.01, end - time.monotonic()), self._k)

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
    def __init__(self, ctx):
        super().__init__(ctx)
        gui = self.gui
        self.folder = gui.add_folder("Plan", expand_by_default=True)
        with self.folder:
            self.robot = gui.add_dropdown("Robot", ROBOT_CHOICES, initial_value="panda",
                                          hint="the robot the demonstration is planned for (re-plans)")
            self.base = gui.add_vector3("Base x y yaw", (0.0, 0.0, 0.0), step=0.01,
                                        hint="robot base on the table top: x, y (m, world) and yaw (deg about z); "
                                             "re-plans")
            self.default_base = gui.add_button("Default base", icon=viser.Icon.HOME,
                                               hint="the robot base back at its default place at the table's edge")
            self.speed = gui.add_slider("Speed scaling", min=0.1, max=1.0, step=0.05, initial_value=0.6,
                                        hint="fraction of the robot's velocity and acceleration limits (re-plans)")
            self.time = gui.add_number("Robot time", initial_value=0.0, step=0.01, disabled=True,
                                       hint="the plan's time (s) at the shown frame of the one timeline: the "
                                            "robot follows the hand's frames inside contact windows")
            self.source = gui.add_dropdown("Show", ("simulation", "plan"), initial_value="simulation",
                                           hint="pose the robot and object from the MuJoCo run, or the robot from "
                                                "the plan")
            self.play = gui.add_button("Play robot", icon=viser.Icon.PLAYER_PLAY,
                                       hint="play the one timeline: video, plots and robot together")
            self.show_robot = gui.add_checkbox("Show robot", True)
            self.detailed = gui.add_checkbox("Detailed robot", False,
                                             hint="the robot's visual meshes (134k triangles for the Panda: slow "
                                                  "without a GPU) instead of its simple collision shapes")
            self.validity = gui.add_markdown("planning…")
            self.verdict = gui.add_markdown("simulating…")
        self.robot.on_update(self._on_robot)
        self.base.on_update(self._on_base)
        self.default_base.on_click(lambda _e: self._edit_placement(base=None, label="default robot base"))
        self.speed.on_update(self._on_speed)
        self.source.on_update(lambda _e: self.ctx.worker.submit("robot-pose", self._pose))
        self.play.on_click(lambda _e: self.toggle_play())
        self.show_robot.on_update(lambda _e: self._robot_visible())
        self.detailed.on_update(lambda _e: self.ctx.worker.submit("robot-detail", self._reload_robot))
        self.plan: dict | None = None
        self.playback: dict | None = None
        self.pose_source: str | None = None  # what the robot in 3D was last posed from: 'simulation' / 'plan'
        self.played_at: float | None = None  # monotonic time of the last pose drawn while playing
        self.first_played_at: float | None = None  # ... of the first one after "Play robot"
        self.play_started_at: float | None = None  # ... of the press
        self._urdf = None
        self._urdf_name: str | None = None
        self._urdf_detailed = False
        self._robot_model = None
        self._simobj: dict[str, object] = {}
        self._simobj_key = None
        self._anchors = plan_anchors(None, 0)   # (frames, robot times) of the shown plan (app/ui/timebase.py)

    # -- callbacks ---------------------------------------------------------------------------
    def _on_robot(self, event) -> None:
        if not user_event(event) or self.session is None:
            return
        if self.robot.value != (self.session.ann.get("robot") or "panda"):
            self.controller.edit({"robot": self.robot.value}, label=f"robot {self.robot.value}")

    def _edit_placement(self, label: str, shown: bool = False, **kw) -> None:
        from app.ui.grasp_panel import placement_edit

        s = self.session
        if s is None:
            return
        self.controller.edit(placement_edit(s.ann, **kw), label=label, shown=shown,
                             coalesce=label if shown else None)

    def _on_base(self, event) -> None:
        if not user_event(event):
            return
        x, y, yaw = (float(v) for v in self.base.value)
        self._edit_placement(base=[round(x, 4), round(y, 4), round(yaw, 2)], label="move robot base", shown=True)

    def _on_speed(self, event) -> None:
        if not user_event(event):
            return
        self._edit_placement(speed=round(float(self.speed.value), 3), label="robot speed", shown=True)

    def toggle_play(self) -> None:
        """Start / pause the page's one timeline (the robot moves with the video's frames)."""
        if not self.ctx.playing:
            self.play_started_at = time.monotonic()
            self.played_at = self.first_played_at = None
        self.ctx.toggle_play()

    def set_playing(self, playing: bool) -> None:
        """The page started or paused playback: the button says what a press does."""
        self.play.label = "Pause robot" if playing else "Play robot"
        if not playing:
            self.play_started_at = None

    @property
    def playing(self) -> bool:
        return bool(self.ctx.playing)

    def _robot_visible(self) -> None:
        if self._urdf is not None:
            if self._urdf_detailed:
                self._urdf.show_visual = bool(self.show_robot.value)
            else:
                self._urdf.show_collision = bool(self.show_robot.value)

    def _reload_robot(self) -> None:
        if self.plan is not None and self._urdf_detailed != bool(self.detailed.value):
            self._urdf_name = None
            self._load_robot(self.plan)
            self._pose()

    # -- page hooks (UI worker) --------------------------------------------------------------
    def on_session(self, session) -> None:
        self.plan = None
        self.playback = None
        self._anchors = plan_anchors(None, 0)
        self.time.value = 0.0
        self._remove_simobj()
        self.validity.content = "planning…" if session is not None else ""
        self.verdict.content = "simulating…" if session is not None else ""
        if session is not None:
            self.robot.value = session.ann.get("robot") if session.ann.get("robot") in ROBOT_CHOICES else "panda"
            self._show_placement(session.ann)

    def _show_placement(self, ann: dict) -> None:
        from app.ui.grasp_panel import placement

        base, speed = placement(ann)
        if base is not None and len(base) == 3:
            self.base.value = tuple(float(v) for v in base)
        elif self.plan is not None and self.plan.get("T_world_robot") is not None:
            T = np.asarray(self.plan["T_world_robot"], float)
            self.base.value = (round(float(T[0, 3]), 4), round(float(T[1, 3]), 4),
                               round(float(np.degrees(np.arctan2(T[1, 0], T[0, 0]))), 2))
        try:
            self.speed.value = float(speed) if speed is not None else 0.6
        except (TypeError, ValueError):
            pass

    def on_annotations(self, ann, shown) -> None:
        r = ann.get("robot") or "panda"
        if r in ROBOT_CHOICES and self.robot.value != r:
            self.robot.value = r
        if not shown:
            self._show_placement(ann)
        if self.plan is not None and self.plan.get("robot") != r:
            self.validity.content = f"re-planning for {r}…"
            self.verdict.content = "simulating…"

    def on_result(self, result) -> None:
        try:
            self._draw_result(result)
        except Exception:
            print(f"studio ui: plan view failed:\n{traceback.format_exc()}")

    def _draw_result(self, result) -> None:
        plan = result.stages.get("plan")
        sim = result.stages.get("simulate")
        self.validity.content = validity_markdown(plan, result.errors.get("plan"))
        self.verdict.content = verdict_markdown(sim, result.errors.get("simulate"))
        if plan is None or plan.get("pending") or plan.get("error") or "times" not in plan:
            return
        pb = (sim or {}).get("_playback") if (sim or {}).get("_key") == plan.get("_key") else None
        new_plan = self.plan is None or self.plan.get("_key") != plan.get("_key")
        if pb is None and not new_plan:
            pb = self.playback  # a result of the same plan whose simulation was still pending: keep the record
        if not new_plan and pb is self.playback:
            return  # same plan and record: the 3D is up to date
        self.plan, self.playback = plan, pb
        self._anchors = plan_anchors(plan, self.session.n_frames if self.session is not None else 0)
        self.time.value = round(robot_time_at(self.ctx.frame, self._anchors), 2)
        if new_plan:
            ee = np.asarray(plan["ee_poses"], float)
            if len(ee) >= 2:
                pts = ee[:, :3, 3]
                seg = np.stack([pts[:-1], pts[1:]], 1).astype(np.float32)
                self._draw_path(seg)
            self._draw_problems(plan, result)
            self._load_robot(plan)
            if self.session is not None:
                self._show_placement(self.session.ann)
        self._pose()

    def _draw_path(self, seg: np.ndarray) -> None:
        """The planned end-effector path (world, m; ``seg`` (N, 2, 3)): the existing node updated in place
        (one message, no remove + add of the node), else added."""
        h = getattr(self, "_path", None)
        cols = np.broadcast_to(np.asarray(PATH_COLOR, np.uint8), seg.shape).copy()
        if h is not None and not getattr(h._impl, "removed", False):
            try:
                with self.server.atomic():
                    h.colors = cols
                    h.points = seg
                    h.visible = True
                return
            except RuntimeError:
                pass  # removed meanwhile (a session change): add it again
        self._path = self.scene.add_line_segments("/s/plan/path", seg, colors=cols, thickness=3.0,
                                                  thickness_units="screen")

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
                f"/s/plan/problem_{i}_label",
                (f"{p.get('kind', 'problem')}" + (f" (frame {f})" if f is not None else "")
                 + f": {p.get('cause', '')}")[:90],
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
            # the collision shapes unless asked for detail: software WebGL draws the Panda's 134k visual
            # triangles at ~2 frames per second, which made every edit take seconds to show
            detailed = bool(self.detailed.value)
            self._urdf = ViserUrdf(self.server, self._robot_model.urdf_path, root_node_name="/s/robot",
                                   load_meshes=detailed, load_collision_meshes=not detailed,
                                   collision_mesh_color_override=ROBOT_COLOR)
            self._urdf_detailed = detailed
            self._urdf_name = name
            self._robot_visible()
        else:  # move the base frame; re-adding it would remove the robot's meshes
            self._base.wxyz = vtf.SO3.from_matrix(T[:3, :3]).wxyz
            self._base.position = T[:3, 3]

    def _pose(self) -> None:
        t0 = time.perf_counter()
        plan, urdf, model = self.plan, self._urdf, self._robot_model
        if plan is None or urdf is None or model is None or not plan.get("times"):
            return
        t = robot_time_at(self.ctx.frame, self._anchors)
        values: dict[str, float] = {}
        pb = self.playback
        if self.source.value == "simulation" and pb and pb.get("t"):
            k = int(np.clip(np.searchsorted(np.asarray(pb["t"]), t), 0, len(pb["t"]) - 1))
            values.update(zip(plan["joint_names"], pb["q_arm"][k]))
            values.update(zip(model.gripper.joints, pb["gripper_q"][k]))
            source = "simulation"
        else:
            times = np.asarray(plan["times"], float)
            k = int(np.clip(np.searchsorted(times, t), 0, len(times) - 1))
            values.update(zip(plan["joint_names"], np.asarray(plan["positions"], float)[k]))
            g = np.asarray(plan["gripper"], float)
            gk = float(g[k]) if len(g) else 0.0
            for j, o, c in zip(model.gripper.joints, model.gripper.open, model.gripper.closed):
                values[j] = o + (c - o) * gk
            source = "plan"
            k = None
        names = urdf.get_actuated_joint_names()
        cfg = np.array([values.get(n, 0.0) for n in names], float)
        with self.server.atomic():
            urdf.update_cfg(cfg)
            self._pose_object(k if source == "simulation" else None)
        self.pose_source = source
        self.ctx.timings["robot_pose_ms"] = (time.perf_counter() - t0) * 1000
        if self.play_started_at is not None and self.ctx.playing:
            self.played_at = time.monotonic()
            if self.first_played_at is None:
                self.first_played_at = self.played_at
                self.ctx.timings["play_start_ms"] = (self.played_at - self.play_started_at) * 1000

    def _remove_simobj(self) -> None:
        f = self._simobj.get("frame")
        if f is not None:
            f.remove()  # its children (box, hinge, lid) go with it
        self._simobj, self._simobj_key = {}, None

    def _pose_object(self, k: int | None) -> None:
        """The simulated object at record step ``k`` (hidden without a record or when showing the plan)."""
        pb = self.playback
        if k is None or not pb or not pb.get("object_pos"):
            for h in self._simobj.values():
                h.visible = False
            return
        L, W, H = (float(v) for v in pb["object_size"])
        key = (L, W, H, pb.get("task"))
        if key != self._simobj_key:
            self._remove_simobj()
            self._simobj = {"frame": self.scene.add_frame("/s/simobj", show_axes=False)}
            box_open = pb.get("task") == "box_open" and pb.get("lid_angle") is not None
            if box_open:  # an open box (the walls) and the lid hinged at its -x top edge
                self._simobj["base"] = self.scene.add_box("/s/simobj/base", color=OBJECT_SIM_COLOR,
                                                          dimensions=(L, W, H * 0.9), position=(0.0, 0.0, H * 0.45),
                                                          opacity=0.85)
                self._simobj["hinge"] = self.scene.add_frame("/s/simobj/hinge", show_axes=False,
                                                             position=(-L / 2, 0.0, H))
                self._simobj["lid"] = self.scene.add_box("/s/simobj/hinge/lid", color=(205, 80, 60),
                                                         dimensions=(L + 0.008, W + 0.008, 0.01),
                                                         position=(L / 2, 0.0, 0.005))
            else:
                self._simobj["base"] = self.scene.add_box("/s/simobj/base", color=OBJECT_SIM_COLOR,
                                                          dimensions=(L, W, H), position=(0.0, 0.0, H / 2))
            self._simobj_key = key
        f = self._simobj["frame"]
        f.visible = True
        f.position = tuple(float(v) for v in pb["object_pos"][k])
        f.wxyz = tuple(float(v) for v in pb["object_quat"][k])
        if "hinge" in self._simobj:
            a = float(pb["lid_angle"][k])
            self._simobj["hinge"].wxyz = tuple(vtf.SO3.from_y_radians(-a).wxyz)  # about -y: opens upward

    def on_frame(self, frame: int) -> None:
        """The one timeline moved: the robot (and simulated object) at the plan's time of ``frame``."""
        if self.plan is None:
            return
        t = round(robot_time_at(frame, self._anchors), 2)
        if float(self.time.value) != t:
            self.time.value = t
        self._pose()
