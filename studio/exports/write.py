"""One export written to a file from the plan JSON and, where needed, the bundle and its extraction."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

from studio.exports.files import _video_to, _write_atomic, atomic_path
from studio.exports.formats import ExportError, check_format
from studio.exports.plan_files import _plan_arrays, plan_csv, plan_json_text, require_motion
from studio.exports.ros import joint_trajectory_yaml
from studio.exports.tongs import tongs_arrays

#: formats that need only the plan JSON (no bundle, no extraction)
PLAN_ONLY = ("json", "csv", "ros")


def _need_demo(fmt: str, bundle, extraction) -> None:
    if bundle is None or extraction is None:
        raise ExportError(f"the {fmt} export needs the bundle and its extraction (the demonstration's scene); run "
                          "'studio export BUNDLE' without --plan, or export json/csv/ros from a plan")


def write_export(fmt: str, out: str | Path, plan: dict | None = None, bundle=None, extraction=None,
                 task: str | None = None, include_gripper: bool = False, smoothing_window: int = 5,
                 on_step: Callable[[], None] | None = None, ros: int = 2) -> dict[str, Any]:
    """Write export ``fmt`` to ``out`` (atomically, mode 0666 through the umask) from the plan JSON and, where
    needed, the bundle and its extraction; returns facts about what was written (``path``, ``bytes``, and per
    format e.g. ``rows``, ``verdict``, ``topics``). ``npz`` needs only the extraction; ``mp4``, ``html``, ``mcap``,
    ``rosbag2`` and ``rrd`` need the bundle too. ``ros``: the ROS version of the ``ros`` YAML (2 or 1).
    ``rosbag2``: a bag folder at ``out``, or its zip when ``out`` ends in ``.zip``."""
    f = check_format(fmt)
    out = Path(out)
    info: dict[str, Any] = {"format": f.name}
    if f.name == "npz":
        if extraction is None:
            raise ExportError("the npz export needs the extraction (tongs state)")
        arrays = tongs_arrays(extraction.tongs if not isinstance(extraction, dict) else extraction.get("tongs"),
                              fps=None, smoothing_window=smoothing_window)
        from studio.perception.tongs import save_npz

        with atomic_path(out, ".npz") as tmp:
            save_npz(tmp, arrays)
        info["frames"] = int(len(arrays["times"]))
        return _done(info, out)
    if plan is None:
        raise ExportError(f"the {f.name} export needs a plan")
    if f.name == "json":
        _plan_arrays(plan)
        _write_atomic(out, plan_json_text(plan))
        return _done(info, out)
    require_motion(plan)
    _write_motion(f.name, out, plan, bundle, extraction, task, include_gripper, on_step, ros, info)
    return _done(info, out)


def _done(info: dict[str, Any], out: Path) -> dict[str, Any]:
    info["path"] = str(out)
    info["bytes"] = out.stat().st_size if out.is_file() else sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    return info


def _write_motion(fmt: str, out: Path, plan: dict, bundle, extraction, task: str | None, include_gripper: bool,
                  on_step: Callable[[], None] | None, ros: int, info: dict[str, Any]) -> None:
    """The exports of a plan with motion (all but json and npz); facts go into ``info``."""
    if fmt == "csv":
        text = plan_csv(plan)
        _write_atomic(out, text)
        info["rows"] = text.count("\n") - 1
    elif fmt == "ros":
        _write_atomic(out, joint_trajectory_yaml(plan, include_gripper=include_gripper, ros=ros))
        info["ros"] = ros
    elif fmt == "mp4":
        from studio.exports.simulation import simulate_json

        _need_demo(fmt, bundle, extraction)
        info["verdict"] = _video_to(out, lambda p: simulate_json(bundle, extraction, plan, task, video=p))
    elif fmt == "html":
        from studio.exports.html import scene_html, scene_html_for_demo

        html = scene_html(plan, on_step=on_step) if bundle is None else \
            scene_html_for_demo(bundle, extraction, plan, on_step=on_step)
        _write_atomic(out, html)
    elif fmt in ("mcap", "rosbag2"):
        from studio.exports.bag import write_bag

        _need_demo(fmt, bundle, extraction)
        info.update(write_bag(fmt, out, plan, bundle, extraction, task=task, on_step=on_step))
    elif fmt == "rrd":
        _need_demo(fmt, bundle, extraction)
        from studio.exports.rerun import write_rrd

        info.update(write_rrd(out, plan, bundle, extraction, task=task, on_step=on_step))
