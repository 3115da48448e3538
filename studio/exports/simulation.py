"""The MuJoCo simulation of a plan JSON on the demonstration's scene, judged (the verdict of ``studio simulate``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from studio.exports.formats import ExportError, ExportNotAvailable
from studio.exports.plan_files import plan_from_json


def simulate_json(bundle, extraction, plan: dict, task: str | None = None, video: str | Path | None = None,
                  use_truth: bool = False) -> dict[str, Any]:
    """Simulate the plan JSON in MuJoCo on the demonstration's estimated object (``use_truth``: the synthetic
    ground truth's) and judge it: the verdict of ``studio simulate --json`` (plus ``task_assumed`` when the
    bundle names no task and pick-and-place was assumed). ``video``: also write an mp4 there."""
    from studio.sim.demo import demo_object, simulate_plan

    p = plan_from_json(plan)
    t = task or bundle.meta.task
    assumed = t is None
    t = t or "pick_place"
    if t not in ("pick_place", "box_open", "tongs"):
        raise ExportError(f"task {t!r} cannot be simulated; use pick_place, box_open or tongs")
    if extraction.table_height is None:
        raise ExportNotAvailable("no table plane was found in the depth, so the scene cannot be built; check depth")
    T0, size, place, extra = demo_object(bundle, extraction, use_truth=use_truth)
    verdict = simulate_plan(p, t, extraction.table_height, T0, size, place, extra, video=video)
    verdict["plan_valid"] = p.valid
    verdict["plan_problems"] = p.validity.get("problems", [])[:10]
    if assumed:
        verdict["task_assumed"] = "the bundle's meta.json names no task: simulated as pick_place"
    return verdict




def simulated_run(bundle, extraction, plan: dict, task: str | None = None):
    """(the :class:`studio.sim.execute.SimRun` of the plan, the verdict JSON): :func:`simulate_json`'s scene and
    task, keeping MuJoCo's per-step record (measured arm joints, finger joints; 2 ms steps) for the bag exports."""
    from studio.sim.demo import demo_object, simulate_plan

    p = plan_from_json(plan)
    t = task or bundle.meta.task or "pick_place"
    if t not in ("pick_place", "box_open", "tongs"):
        raise ExportError(f"task {t!r} cannot be simulated; use pick_place, box_open or tongs")
    if extraction.table_height is None:
        raise ExportNotAvailable("no table plane was found in the depth, so the scene cannot be built; check depth")
    T0, size, place, extra = demo_object(bundle, extraction)
    verdict = simulate_plan(p, t, extraction.table_height, T0, size, place, extra, keep_run=True)
    return verdict.pop("_run"), verdict
