"""From a dataset to a motion model and back to the robot: the demos' paths for
:func:`studio.dataset.generalize.generalize`, and the GMR mean planned and simulated like one demonstration.

In the object frame (``frame="object"``) each demo also gets its object's position at the grasp and the
target's after the release, estimated from its depth. Paths come from each demo's extraction in the work folder (``WORK/demos/<id>/extraction.json``, the layout
of ``studio batch``; reused when that demo's finished batch row has the inputs' current key, else extracted
now with the session's corrections). The GMR mean replaces the reference demo's grasp-point path (tongs:
the TCP's position, its orientation kept) on the reference's frames, with the reference's contact windows,
and goes through the same retargeting, IK, planning and simulation as any demonstration, in the
reference's scene (table, object).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Callable

import numpy as np

from studio.dataset.batch import cached_row, extract_demo, job_key, opened_demo, plan_and_simulate
from studio.dataset.folder import Demo, scan_dataset
from studio.dataset.generalize import DemoPath, MotionModel
from studio.dataset.stats import demo_path
from studio.errors import StudioError


def _extraction_json(demo: Demo, settings: dict, work: Path) -> dict:
    folder = work / "demos" / demo.id
    row = cached_row(demo, work, job_key(demo, settings))
    if row is not None and (folder / "extraction.json").exists():
        return json.loads((folder / "extraction.json").read_text())
    with opened_demo(demo, settings, folder) as (bundle, ann, st):
        extract_demo(bundle, ann, st, folder)
    return json.loads((folder / "extraction.json").read_text())


def _anchors(demo: Demo, settings: dict, work: Path) -> tuple[np.ndarray, np.ndarray]:
    """The demo's object position at the grasp and target after the release (:mod:`studio.dataset.object_frame`);
    the extraction comes from the stage cache."""
    from studio.dataset.object_frame import object_anchors

    folder = work / "demos" / demo.id
    with opened_demo(demo, settings, folder) as (bundle, ann, st):
        return object_anchors(bundle, extract_demo(bundle, ann, st, folder), demo.id)


def load_paths(dataset: str | Path, work: str | Path, task: str | None = None, exclude: tuple[str, ...] = (),
               settings: dict | None = None, on_demo: Callable[[str], None] | None = None, frame: str = "world"
               ) -> tuple[list[DemoPath], str | None, list[str]]:
    """(paths of the task's usable demos, the task, one line per demo left out and why); with
    ``frame="object"`` each path carries its object and target positions (from the depth)."""
    ds = scan_dataset(dataset)
    demos = [d for d in ds.select(task) if d.id not in exclude]
    task = task or (demos[0].task if demos else None)
    out, skipped = [], []
    for d in demos:
        try:
            ext = _extraction_json(d, settings or {}, Path(work))
        except StudioError as e:
            skipped.append(f"{d.id}: {e}")
            continue
        finally:
            if on_demo:
                on_demo(d.id)
        path = demo_path(ext)
        if not ext.get("contact_windows"):
            skipped.append(f"{d.id}: no contact window; draw one in the studio to include it")
        elif np.isfinite(path).all(axis=1).sum() < 2:
            skipped.append(f"{d.id}: no 3D grasp-point path; fix its hand box to include it")
        else:
            tongs = ext.get("tongs") or {}
            ap = tongs.get("opening_width") if isinstance(tongs, dict) else None
            ap_arr = None if ap is None else np.array([np.nan if a is None else a for a in ap], float)
            dp = DemoPath(d.id, path, ext["contact_windows"], float(ext["fps"]), ap_arr)
            if frame == "object":
                try:
                    dp.object_xyz, dp.target_xyz = _anchors(d, settings or {}, Path(work))
                except StudioError as e:
                    skipped.append(f"{d.id}: {e}")
                    continue
            out.append(dp)
    return out, task, skipped


def plan_model(model: MotionModel, dataset: str | Path, work: str | Path, settings: dict | None = None) -> dict:
    """Plan and simulate the model's mean path in the reference demo's scene; writes
    ``WORK/model/plan.json`` and ``verdict.json``; returns ``{"plan_valid", "success", "flags", "warnings"}``."""
    ds = scan_dataset(dataset)
    ref = next(d for d in ds.demos if d.id == model.reference)
    settings = settings or {}
    folder = Path(work) / "demos" / ref.id
    with opened_demo(ref, settings, folder) as (bundle, ann, st):
        ext = extract_demo(bundle, ann, st, folder)       # the stage cache makes this a lookup
        traj = np.full((ext.n_frames, 3), np.nan)
        k0 = model.first_frame
        n = min(len(model.mean), ext.n_frames - k0)
        traj[k0:k0 + n] = model.world_mean()[:n]        # the object frame's mean in the reference's scene
        tongs = ext.tongs
        if tongs and tongs.get("T_world_tcp"):
            tcp = []
            for k, T in enumerate(tongs["T_world_tcp"]):
                if T is not None and np.all(np.isfinite(traj[k])):
                    T = np.array(T, float)
                    T[:3, 3] = traj[k]
                tcp.append(None if T is None else np.asarray(T).tolist())
            tongs = {**tongs, "T_world_tcp": tcp}
        mean_ext = dataclasses.replace(ext, trajectory_world=traj, contact_windows=model.windows, tongs=tongs)
        row = {"plan_valid": None, "success": None, "flags": [], "warnings": []}
        plan_and_simulate(bundle, mean_ext, ann, settings, model.task or ref.task, Path(work) / "model", row)
    return row
