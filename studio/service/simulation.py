"""The one simulation path of a plan: REST (:func:`studio.service.planning.session_simulation`), the page
(``app.ui.plan_panel.PlanStages``) and ``studio simulate`` all call :func:`simulate_for`.

The scene is the demonstration's (:func:`studio.sim.demo.demo_object`: the table at the height perception
found, the object as estimated from the depth, or with ``use_truth`` the synthetic ground truth's), the
run and its verdict :func:`studio.sim.demo.simulate_plan`'s. World frame z up, metres; plan times in s.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from studio.errors import StudioError

TASKS = ("pick_place", "box_open", "tongs")


def simulate_for(bundle, extraction, plan, task: str | None = None, use_truth: bool = False,
                 video: str | Path | None = None, keep_run: bool = False) -> dict[str, Any]:
    """Simulate ``plan`` (a :class:`studio.planning.plan.Plan`, or its JSON: simulated as the JSON has it) of ``extraction`` (of ``bundle``,
    camera override applied) in MuJoCo and judge it: the verdict JSON of ``studio simulate --json`` with
    ``plan_valid`` and the first ten ``plan_problems`` (plus ``task_assumed`` when neither ``task`` nor the
    bundle names one and pick-and-place was assumed). ``video``: also write an mp4 there; ``keep_run``: the
    :class:`studio.sim.execute.SimRun` under ``_run`` (MuJoCo's per-step record, not JSON: the page plays it).

    Raises :class:`studio.exports.ExportError` for a task that cannot be simulated and
    :class:`studio.exports.ExportNotAvailable` without a table plane (nothing to build the scene on)."""
    from studio.exports import ExportError, ExportNotAvailable
    from studio.exports.plan_files import plan_from_json
    from studio.sim.demo import demo_object, simulate_plan

    # always the plan as its JSON has it (positions to 1e-6 rad): a plan simulated from REST's cached JSON, the
    # page's Plan and the CLI's run the very same numbers, so the three verdicts agree to the last digit
    p = plan_from_json(plan if isinstance(plan, dict) else plan.to_json())
    t = task or bundle.meta.task
    assumed = t is None
    t = t or "pick_place"
    if t not in TASKS:
        raise ExportError(f"task {t!r} cannot be simulated; use {', '.join(TASKS)}")
    if extraction.table_height is None:
        raise ExportNotAvailable("no table plane was found in the depth, so the scene cannot be built; check depth")
    T0, size, place, extra = demo_object(bundle, extraction, use_truth=use_truth)
    verdict = simulate_plan(p, t, extraction.table_height, T0, size, place, extra, video=video, keep_run=keep_run)
    verdict["plan_valid"] = p.valid
    verdict["plan_problems"] = p.validity.get("problems", [])[:10]
    if assumed:
        verdict["task_assumed"] = "the bundle's meta.json names no task: simulated as pick_place"
    return verdict


def require_task(task: str | None) -> str:
    """``task`` when it can be simulated, else a :class:`StudioError` saying how to name one (the CLI's rule:
    it assumes nothing)."""
    if task not in TASKS:
        raise StudioError(f"the bundle's meta.json names no task: pass --task {'|'.join(TASKS)}")
    return task
