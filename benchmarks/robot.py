"""``studio bench robot``: plan and simulate synthetic demonstrations end to end, count successes.

Per task (pick_place, box_open): seeds 0..N-1 through the whole studio (perception -> retargeting ->
planning -> MuJoCo), then ``--robust`` more seeds (100, 101, ...) with a random grasp-point offset of up
to 3 cm added to the trajectory (the depth noise is the renderer's, varied by seed). Prints successes,
failure causes, planning time (median, ms) and the simulation's real-time factor (median).

Two layers, so the robot side can be judged on its own:

- ``truth_perception``: the synthetic ground truth's contact windows, grasp-point trajectory, hand and
  object boxes and table height replace perception's (:func:`truth_extraction`); grasp proposals still
  run on the rendered depth.
- perceived (default): the pipeline's :func:`studio.pipeline.extract`.

``use_truth`` (independently) builds the simulated object from the ground truth instead of the depth.

``--moves``: the seeds again with the whole demonstration moved on the table (:class:`MovedBundle`: its
camera pose and ground truth moved, so perception's 3D output moves with it), so the default base no longer
suits it and the base search (:mod:`studio.robot.placement`) must find one; ``--fixed-base`` is the
comparison. ``--wide-demos N``: the grasp demonstrations among the wide distribution's first N test
demonstrations already rendered (rigid cups, cubes, bottles; boxes of other sizes, handle places, on risers).

Figures (before and after issue 12's robot work, moved and wide scenes): docs/robot.md. Earlier, measured
2026-12-14 (default base at y = 0.40): seeds 0-4 pick 5/5, box 5/5 perceived and with ground-truth
perception; seeds 100-119 with offsets <= 3 cm: pick 20/20, box 17/20 perceived (the 3 failures with
perception's contact window far from the truth's), 20/20 with ground-truth perception.
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS = ("pick_place", "box_open")

#: the demonstration moved on the table (x m, y m, yaw deg about the workspace centre at the origin), so
#: the default robot base is no longer placed for it: the base search has to find one
MOVES = {"far -x": (-0.30, -0.05, 0.0), "towards the camera": (0.05, -0.15, 0.0), "turned 90": (0.0, -0.05, 90.0),
         "-x, turned -45": (-0.20, 0.0, -45.0)}


def move_T(move: tuple[float, float, float]) -> np.ndarray:
    """``T_world'_world`` (4x4) of a move (x m, y m, yaw deg): a turn about world z, then a shift."""
    from studio.transforms import make_T, rot_z

    x, y, yaw = move
    return make_T(rot_z(np.radians(yaw)), [x, y, 0.0])


class MovedBundle:
    """A bundle whose whole demonstration stands elsewhere on the table: its camera pose and its ground
    truth's world poses and points moved by ``T`` (4x4, rigid, about world z; the table height stays).
    Frames, depth and pixels are the original bundle's (what a camera moved with the scene would see)."""

    def __init__(self, bundle, T: np.ndarray):
        import dataclasses

        self._b = bundle
        self.T = np.asarray(T, float)
        self.meta = dataclasses.replace(bundle.meta, T_world_camera=self.T @ np.asarray(bundle.meta.T_world_camera))

    def __getattr__(self, name):
        return getattr(self._b, name)

    def __len__(self) -> int:
        return len(self._b)

    def ground_truth(self) -> dict | None:
        import copy

        gt = copy.deepcopy(self._b.ground_truth())
        if gt is None:
            return None
        for key in ("T_world_object", "T_world_hand", "T_world_tcp"):
            if gt.get(key):
                gt[key] = [None if T is None else (self.T @ np.asarray(T, float)).tolist() for T in gt[key]]
        for key in ("grasp_point_world", "end_tag_center_world"):
            if gt.get(key):
                gt[key] = [None if p is None else (self.T[:3, :3] @ np.asarray(p, float) + self.T[:3, 3]).tolist()
                           for p in gt[key]]
        return gt


def move_extraction(ext, T: np.ndarray):
    """A perceived extraction moved with :class:`MovedBundle`'s ``T``: the grasp-point trajectory and the
    tongs' tool-centre poses (the boxes are pixels; the table height stays)."""
    import copy

    out = copy.copy(ext)
    out.trajectory_world = ext.trajectory_world @ T[:3, :3].T + T[:3, 3]
    if ext.tongs and ext.tongs.get("T_world_tcp"):
        out.tongs = dict(ext.tongs)
        out.tongs["T_world_tcp"] = [None if M is None else (T @ np.asarray(M, float)).tolist()
                                    for M in ext.tongs["T_world_tcp"]]
    return out


def truth_extraction(bundle):
    """An :class:`studio.pipeline.Extraction` made of a synthetic bundle's ground truth: contact windows,
    grasp point per frame (world, m), hand/object boxes (px) and the table height (m)."""
    from studio.errors import StudioError
    from studio.pipeline import Extraction

    gt = bundle.ground_truth()
    if gt is None:
        raise StudioError(f"{bundle.path} has no ground_truth.json: truth perception needs a synthetic bundle")
    n = int(gt["frames"])
    traj = np.array([[np.nan] * 3 if p is None else p for p in gt["grasp_point_world"]], float)
    wins = [[int(s), int(e)] for s, e in gt["contact_windows"]]
    phase = [str(p) for p in gt.get("phase", ["unknown"] * n)]
    return Extraction(n_frames=n, fps=float(gt["fps"]), hand=[None] * n, hand_boxes=list(gt["hand_box"]),
                      object_boxes=list(gt["object_box"]), object_sources=["truth"] * n, tags=None,
                      contact_windows=wins, detected_contact_windows=wins, signals={}, trajectory_world=traj,
                      phase=phase, table_height=float(gt["table_height"]), warnings=[], tongs=None)


def run_one(bundle_path: Path, offset: np.ndarray | None = None, use_truth: bool = False, robot: str = "panda",
            truth_perception: bool = False, video: str | Path | None = None, keep_run: bool = False,
            move: tuple[float, float, float] | None = None, base_search: bool = True) -> dict:
    """Extract (or take the ground truth), plan and simulate one bundle; returns the verdict plus plan
    figures (``keep_run``: also the plan and the :class:`studio.sim.execute.SimRun` under ``_plan``/``_run``).
    ``move``: the demonstration moved on the table first (:data:`MOVES`); ``base_search`` False plans
    from the fixed default base (the comparison)."""
    from studio.io import open_bundle
    from studio.planning.plan import PlanSettings, plan_extraction
    from studio.sim.demo import demo_object, simulate_plan

    b0 = open_bundle(bundle_path)
    T_move = None if move is None or not any(move) else move_T(move)
    b = b0 if T_move is None else MovedBundle(b0, T_move)
    if truth_perception:
        ext = truth_extraction(b)
    else:
        from studio.pipeline import extract

        ext = extract(b0)
        if T_move is not None:
            ext = move_extraction(ext, T_move)
    if offset is not None:
        ext.trajectory_world = ext.trajectory_world + offset
    plan = plan_extraction(b, ext, PlanSettings(robot=robot, base_search={"enabled": base_search}))
    try:
        T0, size, place, extra = demo_object(b, ext, use_truth=use_truth)
    except Exception as e:     # the object was never seen clearly
        return {"success": False, "reasons": [str(e)], "plan_ms": plan.timing["total_ms"], "plan_valid": plan.valid,
                "plan_problem": _first_problem(plan), "never_seen": True}
    v = simulate_plan(plan, b.meta.task, ext.table_height, T0, size, place, extra, video=video, keep_run=keep_run)
    v["plan_ms"] = plan.timing["total_ms"]
    v["plan_cpu_ms"] = plan.timing.get("cpu_ms")
    v["plan_valid"] = plan.valid
    v["plan_problem"] = _first_problem(plan)
    v["windows"] = ext.contact_windows
    v["base"] = plan.validity.get("base", {}).get("base_xy_yaw")
    gt = None if truth_perception else b.ground_truth()
    if gt is not None:
        v["window_overlap"] = window_overlap(ext.contact_windows, gt["contact_windows"])
    if keep_run:
        v["_plan"] = plan
    return v


def _first_problem(plan) -> str | None:
    """The plan's first blocking problem as ``kind: cause`` (None for a valid plan)."""
    for p in plan.validity.get("problems", []):
        if p.get("kind") in ("gripper", "unreachable", "collision", "segment", "empty"):
            return f"{p['kind']}: {str(p.get('cause', ''))[:70]}"
    return None if plan.valid else "invalid"


def window_overlap(found: list[list[int]], truth: list[list[int]]) -> float:
    """How well perceived contact windows cover the true ones: the smallest, over the true windows, of the
    best intersection-over-union (frames, inclusive ends) with any perceived window; 0 if none."""
    def iou(a, b) -> float:
        inter = min(a[1], b[1]) - max(a[0], b[0]) + 1
        union = max(a[1], b[1]) - min(a[0], b[0]) + 1
        return max(inter, 0) / max(union, 1)

    if not truth:
        return 1.0 if not found else 0.0
    return round(min(max((iou(f, t) for f in found), default=0.0) for t in truth), 3)


#: below this :func:`window_overlap` a failure is put down to perception's contact windows
WINDOW_OVERLAP_MIN = 0.6

CAUSES = ("never grasped", "lifted only", "dropped", "from the demonstrated place", "lid open only", "pushed",
          "never released", "off the demonstrated path", "released early", "unstable", "no contact", "never seen")


def _cause(v: dict) -> str:
    if not v.get("reasons"):
        return "ok"
    r = v["reasons"][0]
    prefix = ("perceived contact window off: " if v.get("window_overlap") is not None
              and v["window_overlap"] < WINDOW_OVERLAP_MIN else "")
    for key in CAUSES:
        if key in r:
            return prefix + key
    return prefix + r[:40]


def wide_grasp_bundles(task: str, demos: int) -> dict[tuple[str, int], Path]:
    """The wide distribution's TEST demonstrations of ``task`` (:mod:`benchmarks.wide`, seeds 2000..)
    among the first ``demos`` that are already rendered in its cache and are grasps (a push or a pass has
    nothing for the robot to do: no window is the right answer there, judged by ``bench perception``)."""
    import json

    from benchmarks.wide import bundle_path, demo_list

    out = {}
    for t, seed in demo_list(demos):
        p = bundle_path(t, seed)
        if t != task or not (p / "ground_truth.json").is_file():
            continue
        gt = json.loads((p / "ground_truth.json").read_text())
        if gt.get("interaction", "grasp") == "grasp" and gt.get("contact_windows"):
            out[(t, seed)] = p
    return out


def _conditions(bundle_path: Path) -> list[str]:
    import json

    try:
        return list(json.loads((Path(bundle_path) / "ground_truth.json").read_text()).get("conditions", {})
                    .get("names", []))
    except (OSError, ValueError):
        return []


def _bundles(data: str | Path, seeds, frames: int, task: str) -> dict[tuple[str, int], Path]:
    """The benchmark demonstrations of ``task`` for ``seeds``, rendered when missing (~20 s each)."""
    from benchmarks.perception import ensure_bundle

    return {(task, seed): ensure_bundle(Path(data) / f"{task}_{seed}_{frames}", task, seed, frames) for seed in seeds}


def bench_robot(seeds: int = 5, robust: int = 20, frames: int = 150, data: str | Path = "out/bench",
                use_truth: bool = False, truth_perception: bool = False, tasks: tuple[str, ...] = TASKS,
                verbose: bool = True, moves: tuple[str, ...] = (), base_search: bool = True, wide: int = 0) -> dict:
    """Plan and simulate ``seeds`` seeds per task, ``robust`` more with grasp-point offsets, and the
    ``seeds`` seeds again with the demonstration moved by each of ``moves`` (names of :data:`MOVES`), and
    the grasp demonstrations among the first ``wide`` wide test demonstrations already rendered
    (:func:`wide_grasp_bundles`); prints a table and returns the figures per group."""
    from rich.console import Console
    from rich.table import Table

    out = {}
    src = "ground-truth perception" if truth_perception else "perceived"
    t = Table(title=f"studio bench robot (Panda, {src}, {'ground-truth' if use_truth else 'perceived'} object, "
                    f"base {'searched' if base_search else 'fixed default'})")
    for c in ("task", "runs", "successes", "failure causes", "plan ms wall / CPU (median)", "sim x real time wall / CPU (median)"):
        t.add_column(c)
    for task in tasks:
        groups = [(f"{seeds} seeds", seeds, False, None), (f"{robust} seeds, offset <= 3 cm", robust, True, None)]
        groups += [(f"{seeds} seeds, moved {m}", seeds, False, MOVES[m]) for m in moves]
        for label, n, jitter, move in groups:
            if n <= 0:
                continue
            start = 0 if not jitter else 100
            bundles = _bundles(data, range(start, start + n), frames, task)
            rows = []
            for s in range(start, start + n):
                off = None
                if jitter:      # the same offset for a seed in every run (and both layers)
                    rng = np.random.default_rng([2026, s])
                    d = rng.normal(size=3)
                    off = d / np.linalg.norm(d) * rng.uniform(0.0, 0.03)
                r = run_one(bundles[(task, s)], off, use_truth, truth_perception=truth_perception, move=move,
                            base_search=base_search)
                r["seed"] = s
                rows.append(r)
                if verbose:
                    print(f"{task} seed {s}{'' if move is None else ' ' + label.split(', ', 1)[1]}: "
                      f"{'ok' if r.get('success') else 'FAIL'} base {r.get('base')}"
                          f"{'' if off is None else f' offset {np.round(off * 100, 1).tolist()} cm'}"
                          f"{'' if r.get('success') else ' - ' + '; '.join(r.get('reasons', [])[:2])}"
                      f"{' [' + ', '.join(r['conditions']) + ']' if r.get('conditions') else ''}"
                          f"{'' if r.get('success') or r.get('window_overlap') is None else ' (contact window overlap with the truth %.2f)' % r['window_overlap']}",
                          flush=True)
            ok = sum(bool(r.get("success")) for r in rows)
            causes = Counter(_cause(r) for r in rows if not r.get("success"))
            plan_ms = np.median([r["plan_ms"] for r in rows])
            rtf = [r["sim"]["real_time_factor"] for r in rows if "sim" in r]
            crtf = [r["sim"].get("cpu_real_time_factor") for r in rows if "sim" in r and r["sim"].get("cpu_real_time_factor")]
            cpu = [r["plan_cpu_ms"] for r in rows if r.get("plan_cpu_ms") is not None]
            t.add_row(f"{task} ({label})", str(n), f"{ok}/{n}", ", ".join(f"{k}: {v}" for k, v in causes.items()) or "-",
                      f"{plan_ms:.0f} / {np.median(cpu):.0f}" if cpu else f"{plan_ms:.0f}",
                      (f"{np.median(rtf):.0f}" + (f" / {np.median(crtf):.0f}" if crtf else "")) if rtf else "-")
            out[f"{task}/{label}"] = {"runs": n, "successes": ok, "causes": dict(causes), "plan_ms": float(plan_ms),
                                      "plan_cpu_ms": float(np.median(cpu)) if cpu else None,
                                      "per_seed": {r["seed"]: {"success": bool(r.get("success")), "cause": _cause(r),
                                                               "window_overlap": r.get("window_overlap"),
                                                               "reasons": r.get("reasons", []), "base": r.get("base"),
                                                               "conditions": r.get("conditions")}
                                                  for r in rows}}
    if t.row_count:
        Console(width=max(160, Console().width)).print(t)
    if wide:
        out["wide"] = bench_wide(wide, tasks, use_truth=use_truth, base_search=base_search, verbose=verbose)
    try:        # the figures next to the demonstrations, for the record
        import json

        name = (f"robot_bench_{'truth' if truth_perception else 'perceived'}_{seeds}_{robust}"
                f"{'_moved' if moves else ''}{f'_wide{wide}' if wide else ''}{'' if base_search else '_fixed'}.json")
        (Path(data) / name).write_text(json.dumps(out, indent=1, default=str))
    except OSError:
        pass
    print("targets: 5/5 per task on seeds 0-4; >= 90% with offsets; planning a 10 s demonstration <= 250 ms; "
          "simulation >= 50x real time")
    return out


#: what a failed wide demonstration is put down to, first match of its verdict's first reason
FAILURE_NAMES = (("never grasped", "not grasped"), ("lid open only", "lid shut"), ("pushed", "box pushed"),
                 ("dropped", "slipped"), ("lifted only", "not lifted"), ("from the demonstrated place", "placed off"),
                 ("never released", "never released"), ("off the demonstrated path", "off the path"))


def failure_name(v: dict, perceived: bool) -> str:
    """One name for why a run failed (``ok`` when it did not): perception's window off the truth's, the plan
    invalid and why, never seen, not grasped, slipped, not lifted, lid shut, box pushed, placed off; an
    object wider than the gripper opens says so first (a physical limit, not a planning fault)."""
    if v.get("success"):
        return "ok"
    if perceived and not v.get("windows"):
        return "no contact window perceived"
    if perceived and v.get("window_overlap") is not None and v["window_overlap"] < WINDOW_OVERLAP_MIN:
        return "perceived window off the truth's (overlap < 0.6)"
    if v.get("never_seen"):
        return "object never seen without the hand"
    if str(v.get("plan_problem") or "").startswith("gripper"):
        return "wider than the gripper (the plan says so)"
    if not v.get("plan_valid", True):
        return f"plan invalid ({v.get('plan_problem') or 'see validity'})"
    reasons = v.get("reasons", [])
    wide = "wider than the gripper: " if any("wider than the gripper" in r for r in reasons) else ""
    first = " ".join(reasons[:2])
    for key, name in FAILURE_NAMES:
        if key in first:
            return wide + name
    return wide + (reasons[0][:50] if reasons else "failed")


def wide_bundles(demos: int, tasks: tuple[str, ...] = TASKS) -> dict[tuple[str, int], Path]:
    """The grasp demonstrations of ``tasks`` among the first ``demos`` wide test demonstrations already rendered
    (:func:`wide_grasp_bundles` per task)."""
    out: dict[tuple[str, int], Path] = {}
    for task in tasks:
        out.update(wide_grasp_bundles(task, demos))
    return out


def bench_wide(demos: int, tasks: tuple[str, ...] = TASKS, use_truth: bool = True, base_search: bool = True,
               verbose: bool = True) -> dict:
    """Both layers on the wide distribution's TEST grasp demonstrations (seeds 2000..; the tuning seeds
    1000-1199 are never used here): ground-truth contact windows and trajectory (the robot's own failures),
    then perception end to end; the simulated object is the ground truth's (``use_truth``). Prints success per
    named condition, worst first, and every failure by name; returns the per-demo rows and the figures."""
    from rich.console import Console
    from rich.table import Table

    bundles = wide_bundles(demos, tasks)
    rows: list[dict] = []
    for (task, seed), path in sorted(bundles.items()):
        row: dict = {"task": task, "seed": seed, "conditions": [task] + _conditions(path),
                     "narrowest_m": truth_narrowest_m(path, task)}
        row["fits"] = row["narrowest_m"] is None or row["narrowest_m"] <= panda_opening_m()
        for layer, truth_p in (("truth", True), ("perceived", False)):
            try:
                v = run_one(path, None, use_truth, truth_perception=truth_p, base_search=base_search)
            except Exception as e:       # a broken demo is one named row, never a stop
                v = {"success": False, "reasons": [f"error: {e}"[:80]]}
            row[layer] = {"success": bool(v.get("success")), "failure": failure_name(v, not truth_p),
                          "reasons": v.get("reasons", [])[:2], "plan_cpu_ms": v.get("plan_cpu_ms"),
                          "window_overlap": v.get("window_overlap")}
        rows.append(row)
        if verbose:
            print(f"{task} {seed}: truth {row['truth']['failure']}; perceived {row['perceived']['failure']} "
                  f"[{', '.join(row['conditions'][1:])}]", flush=True)
    names = sorted({c for r in rows for c in r["conditions"]})
    per = {}
    for c in names:
        rs = [r for r in rows if c in r["conditions"]]
        per[c] = {"demos": len(rs), "truth": sum(r["truth"]["success"] for r in rs),
                  "perceived": sum(r["perceived"]["success"] for r in rs)}
    t = Table(title=f"studio bench robot --wide-demos {demos}: wide TEST grasps, Panda, MuJoCo verdict (worst first)")
    for col in ("condition", "demos", "ground-truth windows", "perceived end to end"):
        t.add_column(col)
    order = sorted(per, key=lambda c: (per[c]["perceived"] / per[c]["demos"], per[c]["truth"] / per[c]["demos"], c))
    for c in order:
        f = per[c]
        t.add_row(c, str(f["demos"]), f"{f['truth']}/{f['demos']} ({100 * f['truth'] / f['demos']:.0f} %)",
                  f"{f['perceived']}/{f['demos']} ({100 * f['perceived'] / f['demos']:.0f} %)")
    con = Console(width=max(160, Console().width))
    con.print(t)
    con.print(fit_summary(rows))
    for layer in ("truth", "perceived"):
        causes = Counter(r[layer]["failure"] for r in rows if not r[layer]["success"])
        con.print(f"failures, {'ground-truth windows' if layer == 'truth' else 'perceived end to end'}: "
                  + ("; ".join(f"{k}: {n} ({', '.join(str(r['seed']) for r in rows if r[layer]['failure'] == k)})"
                               for k, n in causes.most_common()) or "none"))
    return {"rows": rows, "conditions": per, "fit_summary": fit_summary(rows)}


def panda_opening_m() -> float:
    """The Panda's opening between its finger pads (m), as the grasps and the plan use it."""
    from studio.grasps import GripperGeometry

    return float(GripperGeometry.panda().max_opening_m)


def truth_narrowest_m(bundle_path: Path, task: str) -> float | None:
    """The ground truth's narrowest horizontal section of a pick's object (m: the smaller footprint side of
    its ``scene.object.size``, a mug's body without its handle), None for a box (its handle is grasped)."""
    import json

    if task != "pick_place":
        return None
    try:
        size = json.loads((Path(bundle_path) / "ground_truth.json").read_text())["scene"]["object"]["size"]
        return round(float(min(size[0], size[1])), 4)
    except (OSError, ValueError, KeyError, TypeError, IndexError):
        return None


def fit_summary(rows: list[dict]) -> str:
    """Success over all demonstrations and over those whose object fits the Panda's opening (the truth's
    narrowest section), per task and layer; the ones beyond the gripper named with their widths."""
    lines = []
    for task in sorted({r["task"] for r in rows}):
        rs = [r for r in rows if r["task"] == task]
        fit = [r for r in rs if r.get("fits", True)]
        parts = []
        for layer, name in (("truth", "ground-truth windows"), ("perceived", "perceived")):
            ok_all = sum(r[layer]["success"] for r in rs)
            ok_fit = sum(r[layer]["success"] for r in fit)
            parts.append(f"{name} {ok_all}/{len(rs)} of all, {ok_fit}/{len(fit)} of those that fit the gripper")
        beyond = [f"{r['seed']} ({100 * r['narrowest_m']:.1f} cm)" for r in rs if not r.get("fits", True)]
        lines.append(f"{task}: " + "; ".join(parts) + (f"; beyond the gripper's {100 * panda_opening_m():.0f} cm: "
                                                       + ", ".join(beyond) if beyond else ""))
    return "\n".join(lines)
