"""The MuJoCo simulation of a plan JSON on the demonstration's scene, judged (the verdict of ``studio simulate``).

Both functions go through :func:`studio.service.simulation.simulate_for`, the one simulation path that REST,
the page and the CLI use, so an export's verdict is the studio's verdict to the last digit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


def simulate_json(bundle, extraction, plan: dict, task: str | None = None, video: str | Path | None = None,
                  use_truth: bool = False) -> dict[str, Any]:
    """Simulate the plan JSON in MuJoCo on the demonstration's estimated object (``use_truth``: the synthetic
    ground truth's) and judge it: the verdict of ``studio simulate --json`` (plus ``task_assumed`` when the
    bundle names no task and pick-and-place was assumed). ``video``: also write an mp4 there."""
    from studio.service.simulation import simulate_for

    return simulate_for(bundle, extraction, plan, task=task, use_truth=use_truth, video=video)


def simulated_run(bundle, extraction, plan: dict, task: str | None = None):
    """(the :class:`studio.sim.execute.SimRun` of the plan, the verdict JSON): :func:`simulate_json`'s scene and
    task, keeping MuJoCo's per-step record (measured arm joints, finger joints; 2 ms steps) for the bag exports."""
    from studio.service.simulation import simulate_for

    verdict = simulate_for(bundle, extraction, plan, task=task, keep_run=True)
    return verdict.pop("_run"), verdict
