"""What a session's annotations say about planning: the user's grasps, robot, robot base and speed."""

from __future__ import annotations

from typing import Any

import numpy as np

from studio.export.formats import ExportError


def _grasp_annotation(ann: dict) -> dict:
    g = ann.get("grasp")
    return g if isinstance(g, dict) else {}


def user_grasps(ann: dict) -> dict[str, list] | None:
    """The user's grasps in the annotations, in :func:`studio.plan.plan_extraction`'s form ``{"<window
    index>": 4x4 T_world_grasp}`` (world, m): ``annotations["grasp"]["windows"]`` as the studio's Grasp panel
    writes it (each value a 4x4, or ``{"T_world_grasp": 4x4}``), or the same mapping directly under
    ``grasp``. None when there is none; a malformed pose raises :class:`ExportError`."""
    g = _grasp_annotation(ann)
    w = g["windows"] if isinstance(g.get("windows"), dict) else {k: v for k, v in g.items() if str(k).isdigit()}
    out = {}
    for k, v in w.items():
        if not str(k).isdigit():
            continue
        if isinstance(v, dict):
            v = v.get("T_world_grasp")
        try:
            T = np.asarray(v, float)
        except (TypeError, ValueError):
            T = np.zeros(0)
        R = T[:3, :3] if T.shape == (4, 4) else None
        if R is None or not np.all(np.isfinite(T)) or not np.allclose(R.T @ R, np.eye(3), atol=1e-3) \
                or np.linalg.det(R) < 0:
            raise ExportError(f"the grasp of contact window {int(k) + 1} is not a rigid 4x4 pose (world, m); reset "
                              "it in the Grasp panel or PATCH annotations with a valid pose")
        out[str(int(k))] = T.tolist()
    return out or None


def plan_settings_from_annotations(ann: dict):
    """The :class:`studio.plan.PlanSettings` of a session's annotations: ``robot``, the robot base
    ``base_xy_yaw`` ([x, y] m on the table top, yaw deg) and the ``speed`` scaling, read top-level or from
    ``annotations["grasp"]`` (where the studio's Plan panel keeps them); the defaults otherwise (those of
    ``studio plan``). Bad values raise :class:`ExportError` naming the fix."""
    from pydantic import ValidationError

    from studio.plan import PlanSettings

    g = _grasp_annotation(ann)
    kw: dict[str, Any] = {"robot": ann.get("robot") or "panda"}
    base = ann.get("base_xy_yaw") if ann.get("base_xy_yaw") is not None else g.get("base_xy_yaw")
    speed = ann.get("speed") if ann.get("speed") is not None else g.get("speed")
    if base is not None:
        kw["base_xy_yaw"] = base
    if speed is not None:
        kw["speed"] = speed
    try:
        return PlanSettings(**kw)
    except ValidationError as e:
        what = "; ".join(f"{'.'.join(str(x) for x in er['loc'])}: {er['msg']}" for er in e.errors())
        raise ExportError(f"the robot base or speed in the annotations is invalid ({what}); the base is [x, y] m "
                          "and yaw deg, the speed in (0, 1]: fix them in the Plan panel") from None

