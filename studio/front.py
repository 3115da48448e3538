"""The front door's functions: extract, plan, simulate and export one demonstration from Python.

``import studio`` exposes these (with :func:`studio.open_bundle`, :class:`studio.Settings` and
:class:`studio.StudioError`); each is a thin call into the module that does the work, so the CLI, the
server and a script run the same code. Frames and units are those of the modules called: world z up,
metres, radians, seconds; plans are joint positions (rad) over time (s).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

if TYPE_CHECKING:   # imported lazily at call time: `import studio` stays fast
    from studio.io.bundle import Bundle
    from studio.pipeline import Extraction
    from studio.planning.plan import Plan, PlanSettings
    from studio.settings import PerceptionSettings, Settings


def _bundle(bundle: "Bundle | str | Path") -> "Bundle":
    from studio.io import open_bundle

    return open_bundle(bundle) if isinstance(bundle, (str, Path)) else bundle


def extract(bundle: "Bundle | str | Path", settings: "Settings | PerceptionSettings | dict | None" = None,
            annotations: dict | None = None,
            on_progress: Callable[[str, int], None] | None = None) -> "Extraction":
    """Perception on a demonstration: hand and object boxes, tags, contact windows, the 3D grasp-point
    trajectory (world, m). ``settings``: a :class:`studio.Settings`, its perception part, a (partial)
    settings dict, or None for the defaults. ``annotations``: the user's edits that extraction reads
    (``contact_windows``, ``box_overrides``; see :mod:`studio.annotations`)."""
    from studio.pipeline import extract as run
    from studio.settings import parse_settings

    if isinstance(settings, dict):
        settings = parse_settings(settings)
    return run(_bundle(bundle), settings, annotations, on_progress=on_progress)


def _plan_settings(settings: "PlanSettings | dict | None") -> "PlanSettings":
    from pydantic import ValidationError

    from studio.errors import SettingsError
    from studio.planning.plan import PlanSettings

    if isinstance(settings, PlanSettings):
        return settings
    try:
        return PlanSettings.model_validate(settings or {})
    except ValidationError as e:
        what = "; ".join(f"{'.'.join(str(x) for x in er['loc'])}: {er['msg']}" for er in e.errors())
        raise SettingsError(f"invalid plan settings ({what}); see studio.planning.plan.PlanSettings for the fields") from None


def plan(bundle: "Bundle | str | Path", extraction: "Extraction", settings: "PlanSettings | dict | None" = None,
         user_grasps: dict | None = None) -> "Plan":
    """The robot plan of an extraction: retargeting, IK, free-space motions, timing and the validity
    report (:func:`studio.planning.plan.plan_extraction`). ``settings``: :class:`studio.planning.plan.PlanSettings` or a
    dict of its fields (``robot``, ``base_xy_yaw`` [x m, y m, yaw deg], ``speed`` in (0, 1], ...).
    ``user_grasps``: ``{"<window index>": 4x4 T_world_grasp}`` (world, m)."""
    from studio.planning.plan import plan_extraction

    return plan_extraction(_bundle(bundle), extraction, _plan_settings(settings), user_grasps)


def _plan_json(p: "Plan | dict", extraction: "Extraction | None" = None) -> dict[str, Any]:
    if isinstance(p, dict):
        return p
    from studio.exports import plan_json

    return plan_json(p, extraction)


def simulate(bundle: "Bundle | str | Path", extraction: "Extraction", plan: "Plan | dict", task: str | None = None,
             video: str | Path | None = None, use_truth: bool = False) -> dict[str, Any]:
    """Execute the plan in MuJoCo on the demonstration's estimated object and judge it: the verdict of
    ``studio simulate --json`` (``success``, ``reasons``, lift height m, place error m, ...). ``task``:
    None = the bundle's; ``video``: also write an mp4 there; ``use_truth``: the synthetic ground truth's
    object instead of the estimate."""
    from studio.exports import simulate_json

    return simulate_json(_bundle(bundle), extraction, _plan_json(plan, extraction), task, video=video,
                         use_truth=use_truth)


def export(plan: "Plan | dict | None", fmt: str, out: str | Path, bundle: "Bundle | str | Path | None" = None,
           extraction: "Extraction | None" = None, task: str | None = None,
           include_gripper: bool = False) -> dict[str, Any]:
    """Write the plan as ``fmt`` (``json``, ``csv``, ``ros``, ``npz``, ``mp4``, ``html``, ``mcap``, ``rosbag2``, ``rrd``; see ``studio
    export``) to ``out`` atomically; returns what was written (``path``, ``bytes``, ...). ``npz`` needs
    only the (tongs) extraction; ``mp4`` the bundle and extraction."""
    from studio.exports import write_export

    p = None if plan is None else _plan_json(plan, extraction)
    b = None if bundle is None else _bundle(bundle)
    return write_export(fmt, out, p, bundle=b, extraction=extraction, task=task, include_gripper=include_gripper)
