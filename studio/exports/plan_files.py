"""The plan as JSON (what ``studio plan --out`` writes) and as CSV, and the checks every plan export makes.

Units: seconds (plan clock, 0 = plan start), radians (URDF units, m for prismatic joints), gripper 0 open .. 1 closed.
"""

from __future__ import annotations

import csv
import io
import json
from typing import Any

import numpy as np

from studio.exports.formats import ExportError, ExportNotAvailable


# -- numbers as text ---------------------------------------------------------------------------------
def _num(v: float) -> str:
    """A float as the shortest text that reads back to the same value, always with a decimal point
    (YAML 1.1 reads ``1e-05`` as a string; ``0.00001`` is a float in YAML, CSV and JSON)."""
    return np.format_float_positional(float(v), unique=True, trim="0")


# -- the plan JSON -----------------------------------------------------------------------------------
def plan_json(plan, extraction=None) -> dict[str, Any]:
    """What ``studio plan --out`` writes: ``plan.to_json()`` with the extraction's warnings first."""
    out = plan.to_json()
    if extraction is not None:
        out["warnings"] = list(extraction.warnings) + list(out["warnings"])
    return out


def plan_json_text(out: dict) -> str:
    """The plan JSON as text, byte for byte what ``studio plan --out`` writes."""
    return json.dumps(out)


def _plan_arrays(plan: dict) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """(joint names, times (M,) s, positions (M, n), gripper (M,)) of a plan JSON, checked."""
    if not isinstance(plan, dict) or not all(k in plan for k in ("joint_names", "times", "positions", "gripper")):
        raise ExportError("not a plan: a plan JSON has joint_names, times, positions and gripper; write one with "
                          "'studio plan BUNDLE --out plan.json'")
    names = [str(n) for n in plan["joint_names"]]
    try:
        t = np.asarray(plan["times"], float).reshape(-1)
        q = np.asarray(plan["positions"], float).reshape(len(t), -1) if len(t) else np.zeros((0, len(names)))
        g = np.asarray(plan["gripper"], float).reshape(-1)
    except (TypeError, ValueError):
        raise ExportError("the plan's times, positions or gripper are not numbers of matching lengths") from None
    if q.shape[1] != len(names) or len(g) != len(t):
        raise ExportError(f"the plan is inconsistent: {len(t)} times, positions {q.shape}, {len(g)} gripper values "
                          f"for {len(names)} joints")
    if len(t) == 0:
        raise ExportNotAvailable("the plan has no samples (no contact window to plan); add a contact window")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(q)) and np.all(np.isfinite(g))):
        raise ExportError("the plan contains NaN or infinite values")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise ExportError("the plan's times must be strictly increasing")
    return names, t, q, g


def plan_from_json(plan: dict):
    """A :class:`studio.planning.plan.Plan` from its JSON (e.g. a cached one) for :func:`studio.sim.demo.simulate_plan`."""
    from studio.planning.plan import Plan

    names, t, q, g = _plan_arrays(plan)
    T = plan.get("T_world_robot")
    ee = np.asarray(plan.get("ee_poses") or np.zeros((0, 4, 4)), float)
    return Plan(robot=str(plan.get("robot") or "panda"), joint_names=names, times=t, positions=q, gripper=g,
                ee_poses=ee, validity=dict(plan.get("validity") or {}), warnings=list(plan.get("warnings") or []),
                skills=list(plan.get("skills") or []), timing=dict(plan.get("timing") or {}),
                T_world_robot=None if T is None else np.asarray(T, float), grasp=plan.get("grasp"))


# -- CSV -----------------------------------------------------------------------------------------------
def plan_csv(plan: dict) -> str:
    """The plan's joint positions as CSV: header ``time,<joint names>,gripper``, one row per plan sample.

    ``time`` in s from the plan start, joints in rad (URDF units), ``gripper`` 0 open .. 1 closed. Numbers are
    written so that they read back to exactly the plan JSON's values.
    """
    names, t, q, g = _plan_arrays(plan)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["time", *names, "gripper"])
    for k in range(len(t)):
        w.writerow([_num(t[k]), *(_num(v) for v in q[k]), _num(g[k])])
    return buf.getvalue()


def read_plan_csv(text: str) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray]:
    """Parse :func:`plan_csv` text: (joint names, times (M,), positions (M, n), gripper (M,))."""
    rows = list(csv.reader(io.StringIO(text)))
    if not rows or len(rows[0]) < 2 or rows[0][0] != "time" or rows[0][-1] != "gripper":
        raise ExportError("not a plan CSV: the header must be time,<joint names>,gripper")
    data = np.array([[float(x) for x in r] for r in rows[1:] if r], float).reshape(-1, len(rows[0]))
    return rows[0][1:-1], data[:, 0], data[:, 1:-1], data[:, -1]



def require_motion(plan: dict) -> None:
    """Raise :class:`ExportNotAvailable` when the plan follows no contact window (it only holds the robot at
    home: no window, or no 3D grasp point in any): nothing to export as motion or to simulate."""
    _plan_arrays(plan)
    if len(plan["times"]) < 2 or not plan.get("skills"):
        raise ExportNotAvailable("the plan follows no contact window (none was found or set, or it has no 3D grasp "
                                 "point), so there is no motion to export or simulate; add a contact window on the "
                                 "timeline or fix the hand box, then plan again")

