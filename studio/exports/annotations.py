"""What a session's annotations say about planning: the user's grasps, robot, robot base and speed (read
through :class:`studio.annotations.Annotations`)."""

from __future__ import annotations

from typing import Any

import numpy as np

from studio.exports.formats import ExportError


def user_grasps(ann: dict) -> dict[str, list] | None:
    """The user's grasps in the annotations, in :func:`studio.planning.plan.plan_extraction`'s form ``{"<window
    index>": 4x4 T_world_grasp}`` (world, m): ``annotations["grasp"]["windows"]`` (earlier forms migrated by
    :class:`studio.annotations.Annotations`). None when there is none; a malformed pose raises
    :class:`ExportError`."""
    from studio.annotations import Annotations

    out = {}
    for k, v in Annotations.load(ann).user_grasps.items():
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
    """The :class:`studio.planning.plan.PlanSettings` of a session's annotations (:class:`studio.annotations.Annotations`):
    ``robot``, the robot base ``base_xy_yaw`` ([x, y] m on the table top, yaw deg) and the ``speed``
    scaling; the defaults otherwise (those of ``studio plan``). Bad values raise :class:`ExportError` naming
    the fix."""
    from pydantic import ValidationError

    from studio.annotations import Annotations
    from studio.planning.plan import PlanSettings

    a = Annotations.load(ann)
    kw: dict[str, Any] = {"robot": a.robot or "panda"}
    if a.base_xy_yaw is not None:
        kw["base_xy_yaw"] = a.base_xy_yaw
    if a.speed is not None:
        kw["speed"] = a.speed
    try:
        return PlanSettings(**kw)
    except ValidationError as e:
        what = "; ".join(f"{'.'.join(str(x) for x in er['loc'])}: {er['msg']}" for er in e.errors())
        raise ExportError(f"the robot base or speed in the annotations is invalid ({what}); the base is [x, y] m "
                          "and yaw deg, the speed in (0, 1]: fix them in the Plan panel") from None
