"""``studio bench robot``: plan and simulate synthetic demonstrations end to end, count successes.

Per task (pick_place, box_open): seeds 0..N-1 through the whole studio (perception -> retargeting ->
planning -> MuJoCo), then ``--robust`` more seeds with a random grasp-point offset of up to 3 cm added
to the perceived trajectory (the depth noise is the renderer's, varied by seed). Prints successes,
failure causes, planning time (median, ms) and the simulation's real-time factor (median).
"""

from __future__ import annotations

import os
from collections import Counter
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")

TASKS = ("pick_place", "box_open")


def run_one(bundle_path: Path, offset: np.ndarray | None = None, use_truth: bool = False, robot: str = "panda") -> dict:
    """Extract, plan and simulate one bundle; returns the verdict plus plan figures."""
    from studio.io import open_bundle
    from studio.pipeline import extract
    from studio.plan import PlanSettings, plan_extraction
    from studio.simulate import demo_object, simulate_plan

    b = open_bundle(bundle_path)
    ext = extract(b)
    if offset is not None:
        ext.trajectory_world = ext.trajectory_world + offset
    plan = plan_extraction(b, ext, PlanSettings(robot=robot))
    try:
        T0, size, place, extra = demo_object(b, ext, use_truth=use_truth)
    except Exception as e:     # the object was never seen clearly
        return {"success": False, "reasons": [str(e)], "plan_ms": plan.timing["total_ms"], "plan_valid": plan.valid}
    v = simulate_plan(plan, b.meta.task, ext.table_height, T0, size, place, extra)
    v["plan_ms"] = plan.timing["total_ms"]
    v["plan_valid"] = plan.valid
    v["windows"] = ext.contact_windows
    return v


def _cause(v: dict) -> str:
    if not v.get("reasons"):
        return "ok"
    r = v["reasons"][0]
    for key in ("never grasped", "lifted only", "dropped", "from the demonstrated place", "lid open only", "pushed",
                "never released", "no contact", "never seen"):
        if key in r:
            return key
    return r[:40]


def bench_robot(seeds: int = 5, robust: int = 20, frames: int = 150, data: str | Path = "out/bench",
                use_truth: bool = False) -> dict:
    from rich.console import Console
    from rich.table import Table

    from studio.bench.perception import ensure_bundles

    rng = np.random.default_rng(2026)
    out = {}
    t = Table(title=f"studio bench robot (Panda, {'ground-truth' if use_truth else 'perceived'} object)")
    for c in ("task", "runs", "successes", "failure causes", "plan ms (median)", "sim x real time (median)"):
        t.add_column(c)
    for task in TASKS:
        for label, n, jitter in (("5 seeds", seeds, False), (f"{robust} seeds, offset <= 3 cm", robust, True)):
            if n <= 0:
                continue
            start = 0 if not jitter else 100
            bundles = ensure_bundles(data, start + n, frames, (task,))
            rows = []
            for s in range(start, start + n):
                off = None
                if jitter:
                    d = rng.normal(size=3)
                    off = d / np.linalg.norm(d) * rng.uniform(0.0, 0.03)
                rows.append(run_one(bundles[(task, s)], off, use_truth))
            ok = sum(bool(r.get("success")) for r in rows)
            causes = Counter(_cause(r) for r in rows if not r.get("success"))
            plan_ms = np.median([r["plan_ms"] for r in rows])
            rtf = [r["sim"]["real_time_factor"] for r in rows if "sim" in r]
            t.add_row(f"{task} ({label})", str(n), f"{ok}/{n}", ", ".join(f"{k}: {v}" for k, v in causes.items()) or "-",
                      f"{plan_ms:.0f}", f"{np.median(rtf):.0f}" if rtf else "-")
            out[f"{task}/{label}"] = {"runs": n, "successes": ok, "causes": dict(causes), "plan_ms": float(plan_ms)}
    Console(width=max(160, Console().width)).print(t)
    print("targets: 5/5 per task on seeds 0-4; >= 90% with offsets; planning a 10 s demonstration <= 250 ms; "
          "simulation >= 50x real time")
    return out
