"""Benchmark of grasp proposals on synthetic demonstrations: time per object, MuJoCo success, distance to
a geometrically valid grasp.

For each task and seed, the bundle (``out/bench/TASK_SEED_150`` as ``studio synth`` renders it; made when
missing) is given its ground-truth boxes, first contact frame and demonstrated grasp point (the tongs' TCP
for ``tongs``), and the best proposal is

- tested in MuJoCo on the true object (:mod:`studio.grasps.simcheck`: a free-floating gripper of the
  chosen geometry approaches from 10 cm back, closes with the Panda's force and lifts 10 cm, or turns the
  lid along its opening arc): the chosen grasp's own success, and "within 1 cm": the chosen grasp or one of
  the pool's candidates within 1 cm / 15 degrees of it succeeds (up to 8 neighbours tried, best first);
- compared with the set of geometrically valid grasp centres of the true object (object frame of
  ``T_world_object`` at frame 0):

  - ``box_open``: the handle bar's axis between its posts (``handle_in_lid`` in the closed lid; the bar lies
    along the hinge axis, box y); the closing axis should be square to the bar;
  - ``pick_place``: the plush toy's body, on its long axis: x within half the body's half-length, y = 0, z
    from 0.6 of the body's half-height to 8 mm under its top; the closing axis should be the toy's y
    (its narrow side);
  - ``tongs``: the cube's centre; the closing axis should be along a face normal;

  a grasp up to 12.5 mm deeper along its approach than a valid centre (the extremes at the pads' middle,
  where the proposals put them) counts as at it (see :func:`grasp_errors`).

Distances in metres, angles in degrees, times in milliseconds (wall clock and this process's CPU time,
medians of ``repeats`` runs per seed, then over seeds). The robustness figure: of the chosen grasp's
neighbours within 1 cm / 15 degrees in the pool (up to 8 per seed), how many succeed in MuJoCo.
"""

from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Iterable

import numpy as np

from studio.transforms import invert

TASKS = ("pick_place", "box_open", "tongs")


def _segment_box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Distance from ``p`` (3,) to the axis-aligned box [lo, hi] (a box may be flat or a segment)."""
    return float(np.linalg.norm(p - np.clip(p, lo, hi)))


def valid_grasp_reference(gt: dict, finger_width_m: float = 0.02) -> dict:
    """The valid grasp centres of the true object, in the object frame: {'lo', 'hi' (3,), 'closing' (3,)
    unit axis the grasp should close along ('box_open': the bar axis the closing should be square to),
    'kind', 'T_world_object' (frame 0)}."""
    task = gt["task"]
    info = gt["scene"]["object"]
    T = np.asarray(gt["T_world_object"][0], float)
    if task == "box_open":
        hinge, handle = np.asarray(info["hinge_in_box"], float), np.asarray(info["handle_in_lid"], float)
        W = float(info["size"][1])
        hl = min(0.11, W - 0.04)
        half = max(0.0, hl / 2 - 0.006 - finger_width_m / 2)
        c = hinge + handle                       # lid closed: lid frame = box frame shifted to the hinge
        return {"kind": "bar", "lo": c - [0, half, 0], "hi": c + [0, half, 0], "bar_axis": np.array([0.0, 1.0, 0.0]),
                "T_world_object": T}
    if task == "pick_place":
        s = float(info.get("scale", 1.0))
        bx, bz = 0.052 * s, 0.031 * s
        return {"kind": "body", "lo": np.array([-0.5 * bx, 0.0, 0.6 * bz]),
                "hi": np.array([0.5 * bx, 0.0, 2 * bz - 0.008]), "closing": np.array([0.0, 1.0, 0.0]),
                "T_world_object": T}
    cs = float(info["size"][0])
    c = np.array([0.0, 0.0, cs / 2])
    return {"kind": "cube", "lo": c, "hi": c, "T_world_object": T}


def grasp_errors(T_world_grasp: np.ndarray, ref: dict, depth_tolerance_m: float = 0.0125) -> tuple[float, float]:
    """(distance m from the grasp centre to the valid centres, closing-axis error in degrees).

    The valid centres hold the object's extremes at the grasp centre; a grasp deeper along its approach
    by up to ``depth_tolerance_m`` (the Panda's pad middle, where :mod:`studio.grasps.candidates` puts the
    extremes) holds the same section between its pads, so the distance is the smallest over the centre
    moved back along the approach by 0..``depth_tolerance_m``."""
    T_obj = invert(ref["T_world_object"])
    back = np.linspace(0.0, max(0.0, depth_tolerance_m), 6)
    ps = T_world_grasp[:3, 3][None, :] - back[:, None] * T_world_grasp[:3, 2][None, :]
    ps = ps @ T_obj[:3, :3].T + T_obj[:3, 3]
    c = T_obj[:3, :3] @ T_world_grasp[:3, 1]
    dist = min(_segment_box_distance(p, ref["lo"], ref["hi"]) for p in ps)
    if ref["kind"] == "bar":
        err = np.degrees(np.arcsin(min(1.0, abs(float(c @ ref["bar_axis"])))))
    elif ref["kind"] == "body":
        err = np.degrees(np.arccos(min(1.0, abs(float(c @ ref["closing"])))))
    else:
        err = np.degrees(np.arccos(min(1.0, float(np.max(np.abs(c))))))
    return dist, float(err)


def _demo_inputs(bundle, gt: dict) -> tuple[list, list, int, np.ndarray]:
    cf = int(gt["contact_windows"][0][0])
    if gt["task"] == "tongs" and gt.get("tongs"):
        cp = np.asarray(gt["tongs"]["T_world_tcp"][cf], float)[:3, 3]
    else:
        cp = np.asarray(gt["grasp_point_world"][cf], float)
    return gt["object_box"], gt["hand_box"], cf, cp


def bundle_path(data_dir: str | Path, task: str, seed: int, frames: int) -> Path:
    """Where the benchmark demonstration of ``task`` / ``seed`` is: ``data_dir/TASK_SEED_FRAMES`` (as
    ``studio bench perception`` renders them), else ``data_dir/TASK_SEED`` when that exists."""
    data_dir = Path(data_dir)
    full = data_dir / f"{task}_{seed}_{frames}"
    short = data_dir / f"{task}_{seed}"
    if not (full / "ground_truth.json").exists() and (short / "ground_truth.json").exists():
        return short
    return full


def sim_check_seed(res, gt: dict, gripper, neighbours: int = 8, max_distance_m: float = 0.01,
                   max_angle_deg: float = 15.0, all_neighbours: bool = False) -> dict:
    """MuJoCo check of one seed's proposals (:mod:`studio.grasps.simcheck`): the chosen grasp itself, then
    (when it fails, or always with ``all_neighbours``: a robustness figure) up to ``neighbours`` candidates
    of the pool within ``max_distance_m`` / ``max_angle_deg`` of it, best first, until one succeeds.
    Returns {'chosen_ok', 'chosen_cause', 'chosen_detail', 'within_ok', 'within_cause' (the cause of the
    last neighbour tried when none succeeds), 'n_tried', 'neighbours_ok', 'neighbours_tried'}."""
    from studio.grasps.simcheck import GraspSim

    if not res.candidates:
        return {"chosen_ok": False, "chosen_cause": "no_grasp", "chosen_detail": "no candidate",
                "within_ok": False, "within_cause": "no_grasp", "n_tried": 0, "neighbours_ok": 0,
                "neighbours_tried": 0}
    sim = GraspSim(gt, gripper)
    best = res.candidates[0]
    r = sim.run(best.T_world_grasp)
    out = {"chosen_ok": r.success, "chosen_cause": r.cause, "chosen_detail": r.detail, "within_ok": r.success,
           "within_cause": r.cause, "n_tried": 1, "neighbours_ok": 0, "neighbours_tried": 0}
    near = [c for c in res.near(best.T_world_grasp, max_distance_m, max_angle_deg)
            if not np.allclose(c.T_world_grasp, best.T_world_grasp)]
    for c in near[:neighbours]:
        if out["within_ok"] and not all_neighbours:
            break
        rn = sim.run(c.T_world_grasp)
        out["n_tried"] += 1
        out["neighbours_tried"] += 1
        out["neighbours_ok"] += int(rn.success)
        if not out["within_ok"]:
            out["within_cause"] = rn.cause
            out["within_ok"] = rn.success
    return out


def bench_grasps(seeds: Iterable[int], data_dir: str | Path, tasks: Iterable[str] = TASKS, frames: int = 150,
                 gripper=None, settings=None, repeats: int = 3, verbose: bool = True, sim: bool = True,
                 neighbours: int = 8) -> dict:
    """Time, geometric accuracy and MuJoCo success of :func:`studio.grasps.propose_grasps` on synthetic bundles.

    Bundles are read from (or rendered into) ``data_dir/TASK_SEED_FRAMES`` (see :func:`bundle_path`). Each
    proposal is run ``repeats`` times (the median wall and CPU times are kept). With ``sim``, the chosen
    grasp is tested in MuJoCo on the true object (:func:`sim_check_seed`). Returns {'runs': [per task and
    seed: task, seed, ms (wall), cpu_ms, distance_m, closing_err_deg, width_m, approach, n_candidates,
    warnings, and with ``sim`` chosen_ok, chosen_cause, within_ok, within_cause, n_tried], 'summary': per
    task and overall: n, median_ms, median_cpu_ms, median/max distance_m, within_1cm (geometric), median
    closing error, no_grasp, and with ``sim`` chosen_ok, within_ok (counts) and causes (chosen grasp's
    failures by cause)}.
    """
    from studio.grasps import GraspSettings, GripperGeometry, propose_grasps
    from studio.io import open_bundle
    from studio.synth import generate

    gripper = gripper or GripperGeometry.panda()
    settings = settings or GraspSettings()
    tasks = list(tasks)
    runs = []
    for task in tasks:
        for seed in seeds:
            path = bundle_path(data_dir, task, int(seed), frames)
            if not (path / "ground_truth.json").exists():
                generate(task, path, seed=int(seed), frames=frames)
            bundle = open_bundle(path)
            gt = bundle.ground_truth()
            ob, hb, cf, cp = _demo_inputs(bundle, gt)
            walls, cpus, res = [], [], None
            for _ in range(max(1, repeats)):
                t0, c0 = time.perf_counter(), time.process_time()
                res = propose_grasps(bundle, ob, hb, cf, cp, gripper, settings)
                walls.append(1000 * (time.perf_counter() - t0))
                cpus.append(1000 * (time.process_time() - c0))
            ref = valid_grasp_reference(gt, gripper.finger_width_m)
            rec = {"task": task, "seed": int(seed), "ms": statistics.median(walls), "cpu_ms": statistics.median(cpus),
                   "n_candidates": len(res.candidates), "warnings": list(res.warnings)}
            if res.candidates:
                best = res.candidates[0]
                d, err = grasp_errors(best.T_world_grasp, ref)
                rec.update(distance_m=d, closing_err_deg=err, width_m=best.width, approach=best.approach)
            else:
                rec.update(distance_m=None, closing_err_deg=None, width_m=None, approach=None)
            if sim:
                rec.update(sim_check_seed(res, gt, gripper, neighbours, all_neighbours=True))
            runs.append(rec)
            if verbose:
                dtxt = "no grasp" if rec["distance_m"] is None else \
                    f"{rec['distance_m'] * 1000:5.1f} mm, closing {rec['closing_err_deg']:4.1f} deg, " \
                    f"width {rec['width_m'] * 100:.1f} cm, {rec['approach']}"
                stxt = ""
                if sim:
                    stxt = f"  sim: chosen {rec['chosen_cause']}" + (
                        "" if rec["chosen_ok"] else f" ({rec['chosen_detail']})") + \
                        f"; within 1 cm {'ok' if rec['within_ok'] else 'none'}, neighbours " \
                        f"{rec['neighbours_ok']}/{rec['neighbours_tried']} succeed"
                print(f"{task:10s} seed {seed:3d}: {rec['ms']:6.1f} ms (cpu {rec['cpu_ms']:6.1f}) {dtxt}{stxt}"
                      + (f"  [{'; '.join(res.warnings)}]" if res.warnings else ""), flush=True)
    summary = {}
    for name in tasks + ["all"]:
        rs = [r for r in runs if name == "all" or r["task"] == name]
        if not rs:
            continue
        ds = [r["distance_m"] for r in rs if r["distance_m"] is not None]
        es = [r["closing_err_deg"] for r in rs if r["closing_err_deg"] is not None]
        s = {"n": len(rs), "median_ms": statistics.median(r["ms"] for r in rs),
             "median_cpu_ms": statistics.median(r["cpu_ms"] for r in rs),
             "median_distance_m": statistics.median(ds) if ds else None, "max_distance_m": max(ds) if ds else None,
             "within_1cm": sum(d <= 0.01 for d in ds) / len(rs),
             "median_closing_err_deg": statistics.median(es) if es else None,
             "no_grasp": sum(r["distance_m"] is None for r in rs)}
        if sim:
            causes: dict[str, int] = {}
            for r in rs:
                if not r["chosen_ok"]:
                    causes[r["chosen_cause"]] = causes.get(r["chosen_cause"], 0) + 1
            s.update(chosen_ok=sum(r["chosen_ok"] for r in rs), within_ok=sum(r["within_ok"] for r in rs),
                     causes=causes, neighbours_ok=sum(r["neighbours_ok"] for r in rs),
                     neighbours_tried=sum(r["neighbours_tried"] for r in rs))
        summary[name] = s
    if verbose:
        print()
        for name, s in summary.items():
            md = "-" if s["median_distance_m"] is None else f"{s['median_distance_m'] * 1000:.1f}"
            mx = "-" if s["max_distance_m"] is None else f"{s['max_distance_m'] * 1000:.1f}"
            line = f"{name:10s} n={s['n']:2d}  "
            if sim:
                cz = ", ".join(f"{k} {v}" for k, v in sorted(s["causes"].items())) or "none"
                line += (f"MuJoCo success: chosen {s['chosen_ok']}/{s['n']}, within 1 cm {s['within_ok']}/{s['n']} "
                         f"(chosen failures: {cz}; neighbours within 1 cm / 15 deg that succeed "
                         f"{s['neighbours_ok']}/{s['neighbours_tried']});  ")
            line += (f"proposal median {s['median_ms']:6.1f} ms wall, {s['median_cpu_ms']:6.1f} ms cpu;  geometric: "
                     f"distance median {md} mm, max {mx} mm, within 1 cm of a valid grasp {s['within_1cm']:.0%}, "
                     f"no grasp {s['no_grasp']}")
            print(line)
    return {"runs": runs, "summary": summary}


if __name__ == "__main__":   # pragma: no cover - manual use
    import sys

    args = [int(a) for a in sys.argv[2:]] or list(range(10))
    bench_grasps(args, sys.argv[1] if len(sys.argv) > 1 else "out/bench")
